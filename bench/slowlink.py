"""A slow, lossy link on loopback UDP, for the benches and tests of ``gcs onboard``.

    companion --udpout--> [front port]  SlowLink  [back socket] --> station (udpin)
              <---------------------- replies <------------------

Every datagram, either way, is delivered ``delay_s`` (+ up to ``jitter_s``) after it
arrived, or dropped with probability ``drop``: the paper's serial link (about 1 s of
buffer delay, 2 % lost). Replies from the station go back to whoever last sent to the
front port. Bounded: at most ``max_queued`` datagrams wait (more are dropped and
counted), and the relay's thread stops by itself after ``lifetime_s`` or on ``close``.
``observe(stage, direction, data, wall_time)`` is called for each datagram as it
arrives (stage ``"in"``) and as it is delivered (``"out"``); direction ``"down"`` is
towards the station, ``"up"`` towards the companion.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from collections.abc import Callable

MAX_DATAGRAM = 65535


class SlowLink:
    def __init__(self, target_port: int, *, delay_s: float = 1.0, jitter_s: float = 0.0,
                 drop: float = 0.02, seed: int = 0, max_queued: int = 50_000,
                 lifetime_s: float = 600.0,
                 observe: Callable[[str, str, bytes, float], None] | None = None) -> None:
        if delay_s < 0 or jitter_s < 0 or not 0 <= drop < 1:
            raise ValueError("delay, jitter >= 0 and drop in [0, 1)")
        self.target = ("127.0.0.1", int(target_port))
        self.delay_s, self.jitter_s, self.drop = float(delay_s), float(jitter_s), float(drop)
        self.max_queued = int(max_queued)
        self.lifetime_s = float(lifetime_s)
        self.observe = observe
        self._rng = random.Random(seed)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self._peer: tuple[str, int] | None = None  # the companion's address
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="slow-link")
        self.counts = {"down": 0, "up": 0, "dropped": 0, "overflow": 0, "delivered": 0}

    def start(self) -> SlowLink:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.front.close()
        self.back.close()

    def __enter__(self) -> SlowLink:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _take(self, direction: str, data: bytes, now: float) -> None:
        self.counts[direction] += 1
        if self.observe is not None:
            self.observe("in", direction, data, time.time())
        if self._rng.random() < self.drop:
            self.counts["dropped"] += 1
            return
        if len(self._queue) >= self.max_queued:
            self.counts["overflow"] += 1
            return
        due = now + self.delay_s + (self._rng.uniform(0, self.jitter_s) if self.jitter_s else 0)
        heapq.heappush(self._queue, (due, self._seq, direction, data))
        self._seq += 1

    def _loop(self) -> None:
        end = time.monotonic() + self.lifetime_s
        while not self._stop.is_set() and time.monotonic() < end:
            now = time.monotonic()
            wait = 0.05 if not self._queue else min(0.05, max(0.0, self._queue[0][0] - now))
            readable, _, _ = select.select([self.front, self.back], [], [], wait)
            now = time.monotonic()
            for sock in readable:
                try:
                    data, sender = sock.recvfrom(MAX_DATAGRAM)
                except OSError:
                    continue
                if sock is self.front:
                    self._peer = sender
                    self._take("down", data, now)
                else:
                    self._take("up", data, now)
            while self._queue and self._queue[0][0] <= time.monotonic():
                _, _, direction, data = heapq.heappop(self._queue)
                try:
                    if direction == "down":
                        self.back.sendto(data, self.target)
                    elif self._peer is not None:
                        self.front.sendto(data, self._peer)
                    else:
                        continue
                except OSError:
                    continue
                self.counts["delivered"] += 1
                if self.observe is not None:
                    self.observe("out", direction, data, time.time())
