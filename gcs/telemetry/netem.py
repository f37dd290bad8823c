"""A degraded link on loopback: a UDP relay that delays, jitters, reorders and drops
datagrams, for rehearsing and testing what a real radio does (the paper's serial link
lost 2 % of its packets and buffered about a second).

``LinkEmulator(listen_port, forward_port)`` takes datagrams sent to
``127.0.0.1:listen_port`` (a vehicle's ``udpout``) and sends each on to
``127.0.0.1:forward_port`` (a station's ``udpin``) after ``delay_s`` plus a uniform
``jitter_s`` (so a later datagram may overtake an earlier one), unless it is dropped
with ``drop_probability``. Answers from the station go back to the last sender the
same way (its own delay, jitter and drops: ``reply_*``). The counts of what was
forwarded and dropped in each direction are kept, so a test can compare what the
station reports with what really happened. One thread; ``stop()`` ends it.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from dataclasses import dataclass


@dataclass
class Direction:
    """One direction's impairments and counts."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    drop_probability: float = 0.0
    forwarded: int = 0
    dropped: int = 0

    def __post_init__(self) -> None:
        if self.delay_s < 0 or self.jitter_s < 0 or not 0 <= self.drop_probability < 1:
            raise ValueError("delay and jitter >= 0, drop probability in [0, 1)")


class LinkEmulator:
    """See the module docstring. ``uplink``: vehicle -> station; ``downlink``: back."""

    def __init__(self, listen_port: int, forward_port: int, *, delay_s: float = 0.0,
                 jitter_s: float = 0.0, drop_probability: float = 0.0,
                 reply_delay_s: float | None = None, reply_jitter_s: float | None = None,
                 reply_drop_probability: float = 0.0, seed: int = 0,
                 host: str = "127.0.0.1") -> None:
        self.uplink = Direction(delay_s, jitter_s, drop_probability)
        self.downlink = Direction(delay_s if reply_delay_s is None else reply_delay_s,
                                  jitter_s if reply_jitter_s is None else reply_jitter_s,
                                  reply_drop_probability)
        self._rng = random.Random(seed)
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind((host, listen_port))
        self._station_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._station_side.bind((host, 0))
        self._station = (host, forward_port)
        self._vehicle: tuple[str, int] | None = None
        self._queue: list[tuple[float, int, socket.socket, tuple[str, int], bytes]] = []
        self._order = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="link-emulator", daemon=True)

    def start(self) -> LinkEmulator:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for s in (self._vehicle_side, self._station_side):
            s.close()

    def __enter__(self) -> LinkEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def uplink_loss_percent(self) -> float:
        total = self.uplink.forwarded + self.uplink.dropped
        return 100.0 * self.uplink.dropped / total if total else 0.0

    def _schedule(self, direction: Direction, out: socket.socket, to: tuple[str, int],
                  data: bytes) -> None:
        if direction.drop_probability and self._rng.random() < direction.drop_probability:
            direction.dropped += 1
            return
        due = time.monotonic() + direction.delay_s + self._rng.uniform(0, direction.jitter_s)
        heapq.heappush(self._queue, (due, self._order, out, to, data))
        self._order += 1
        direction.forwarded += 1

    def _run(self) -> None:
        sockets = [self._vehicle_side, self._station_side]
        while not self._stop.is_set():
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, out, to, data = heapq.heappop(self._queue)
                try:
                    out.sendto(data, to)
                except OSError:
                    pass  # the far end is not there (yet): the datagram is lost
            wait = 0.01 if not self._queue else max(0.0, min(0.01, self._queue[0][0] - now))
            try:
                ready, _, _ = select.select(sockets, [], [], wait)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data, sender = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self._vehicle_side:
                    self._vehicle = sender
                    self._schedule(self.uplink, self._station_side, self._station, data)
                elif self._vehicle is not None:
                    self._schedule(self.downlink, self._vehicle_side, self._vehicle, data)
