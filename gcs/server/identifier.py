"""The live identification of a vehicle from its recent telemetry.

The station keeps the last ``BUFFER_S`` of samples (a ring of arrays, so keeping them
costs the receive thread one row copy a sample) and every ``PERIOD_S``, once it has
``MIN_S`` of them, runs the identification of ``gcs.estimator.identify`` on them in
the station's worker process (``gcs.server.worker``): the excitation found in the data,
each axis's band, the actuator with its uncertainty, each axis's fit, what it leaves
undetermined and how well it explains data it did not see. The session takes the
answer (``on_result``) to compensate the identified actuator in its live estimator,
to place its bins, and to judge a vehicle that flies no multisine of ours by what its
data hold.

``identify_buffer`` is what the worker runs: the same front end and identification as
``gcs estimate`` (``gcs.estimate``), so the live station and the post-flight estimate
find the same actuator on the same data.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.estimator.actuator import NO_ACTUATOR, Actuator
from gcs.estimator.identify import Identification, identify

BUFFER_S = 120.0
"""Seconds of samples the identification sees (a pilot's sweeps of every axis)."""
PERIOD_S = 5.0
MIN_S = 15.0
"""Samples needed before the first identification."""
MAX_RATE_HZ = 1000.0
MAX_GAP_S = 0.1


def identify_buffer(t: np.ndarray, signals: np.ndarray, frame: str,
                    prior: dict | None = None, fixed: dict | None = None) -> Identification:
    """The identification of raw samples (t, signals (N, 7)) of a ``frame`` vehicle;
    ``prior`` / ``fixed``: an actuator record (``Actuator.to_dict``) to take as a prior
    or to use as it is. Raises ValueError for a record it cannot use."""
    from gcs.controller.frames import geometry
    from gcs.estimator.model import model_for
    from gcs.estimator.preprocess import preprocess_record

    if t.size < 2:
        raise ValueError("too few samples to identify")
    tau, xs, accel, _, _, _ = preprocess_record(t, signals, NO_ACTUATOR, MAX_GAP_S)
    if tau.size < 2:
        raise ValueError("too few usable samples to identify")
    period = float(np.median(np.diff(tau)))
    return identify(tau, xs, accel, period, model_for(frame),
                    geometry(frame).torque_directions(),
                    prior=Actuator.from_dict(prior) if prior else None,
                    fixed=Actuator.from_dict(fixed) if fixed else None)


class SampleRing:
    """The last ``seconds`` of samples at up to ``MAX_RATE_HZ`` (thread-safe)."""

    def __init__(self, seconds: float = BUFFER_S, max_rate_hz: float = MAX_RATE_HZ) -> None:
        self.seconds = float(seconds)
        capacity = int(seconds * max_rate_hz * 1.1) + 16
        self._t = np.zeros(capacity)
        self._signals = np.zeros((capacity, 7))
        self._next = 0
        self._count = 0
        self._lock = threading.Lock()

    def add(self, t: float, signals) -> None:
        with self._lock:
            i = self._next
            self._t[i] = t
            self._signals[i] = signals
            self._next = (i + 1) % self._t.size
            self._count = min(self._count + 1, self._t.size)

    def clear(self) -> None:
        with self._lock:
            self._next = self._count = 0

    def latest(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the samples of the last ``seconds``, oldest first."""
        with self._lock:
            n, cap, end = self._count, self._t.size, self._next
            order = (np.arange(end - n, end) % cap) if n else np.zeros(0, dtype=int)
            t, signals = self._t[order], self._signals[order]
        if t.size:
            keep = t >= t[-1] - self.seconds
            t, signals = t[keep], signals[keep]
        return t, signals

    @property
    def span_s(self) -> float:
        with self._lock:
            if self._count < 2:
                return 0.0
            last = self._t[(self._next - 1) % self._t.size]
            first = self._t[(self._next - self._count) % self._t.size]
            return float(last - first)


class LiveIdentifier:
    """The periodic identification (module docstring). ``add`` per sample (the
    receive thread); ``start`` / ``stop`` the thread that runs the jobs; ``latest``
    the last answer (None yet); ``on_result(identification)`` on every answer, on the
    identifier's thread."""

    def __init__(self, frame: str, worker: Any, on_result: Callable[[Identification], None],
                 prior: Actuator | None = None, fixed: Actuator | None = None,
                 period_s: float = PERIOD_S, min_s: float = MIN_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.frame = frame
        self.ring = SampleRing()
        self._worker = worker
        self._on_result = on_result
        self._prior, self._fixed = prior, fixed
        self.period_s, self.min_s = float(period_s), float(min_s)
        self._clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.latest: Identification | None = None
        self.runs = 0
        self.failures = 0
        self.last_problem: str | None = None

    def add(self, t: float, signals) -> None:
        self.ring.add(t, signals)

    def restart(self, frame: str | None = None) -> None:
        """Forget the samples and the answer (a new vehicle, a reboot, another frame)."""
        if frame is not None:
            self.frame = frame
        self.ring.clear()
        self.latest = None

    def start(self) -> LiveIdentifier:
        self._thread = threading.Thread(target=self._loop, daemon=True,
                                        name="session-identifier")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def run_once(self) -> Identification | None:
        """One identification of what the ring holds now (None: too little, or the
        worker could not answer)."""
        if self.ring.span_s < self.min_s:
            return None
        t, signals = self.ring.latest()
        payload = {"t": t, "signals": signals, "frame": self.frame,
                   "prior": self._prior.to_dict() if self._prior else None,
                   "fixed": self._fixed.to_dict() if self._fixed else None}
        try:
            result = self._worker.call("identify", payload, self._stop.is_set, 60.0)
        except ValueError as exc:
            self.failures += 1
            self.last_problem = str(exc)
            return None
        if result is None:
            return None
        self.runs += 1
        self.latest = result
        self.last_problem = None
        self._on_result(result)
        return result

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.run_once()
            except Exception as exc:  # noqa: BLE001 - the station carries on, and says so
                self.failures += 1
                self.last_problem = f"identification failed: {exc}"
