"""The sample front end: what every estimator does to a raw sample before eq. 20.

A raw sample (t in s; p, q, r in rad/s; u1..u4 in us, ``gcs.estimator.model.SIGNALS``)
goes through four stages, in this order:

1. screening: finite, in physical range (``MAX_RATE_RAD_S``, ``PWM_RANGE_US``), and
   later than the last accepted sample; anything else is counted and dropped, never
   raised (a bad packet must not stop a live loop);
2. the actuator ``exp(-s delay) / (1 + s lag)`` on the motor columns, on the real
   sample times (``gcs.estimator.actuator``), restarted after a gap over ``max_gap_s``;
3. settling: for the actuator's settling time after a start or a gap the motors' state
   is a guess, and the sample is kept out of the fit;
4. the six-point least-squares slope of the rates (eq. 19) with the other signals
   through the matched filter, referred to the window's centroid
   (``gcs.estimator.derivative``); restarted after a gap. With the jw derivative the
   settled sample goes to the transform as it is.

One implementation, three drivers (``gcs.estimator.kernels``: ``front_step``, inlined
into each): ``Preprocessor`` takes a sample a call (the live ``FourierRegression`` and
``ChangeDetectingEstimator``), ``ftr_batch`` runs it inside its compiled pipeline, and
``preprocess_record`` runs it over a whole record (the RLS baseline offline, the
actuator's identification). So the live, change-detecting and batch estimators see the
same aligned samples to the last bit.
"""

from __future__ import annotations

import numpy as np

from gcs.estimator.actuator import Actuator
from gcs.estimator.derivative import N_RATES, N_SIGNALS, AlignedSample
from gcs.estimator.model import MAX_RATE_RAD_S, PWM_RANGE_US

HISTORY_START = 16
"""Samples the delay's history holds at first (it doubles when a long delay at a high
rate needs more)."""


def _kernels():
    """The just-in-time kernels (numba imported on first use): the live path's."""
    from gcs.estimator import kernels

    return kernels


def _record_kernels():
    """The kernels over a whole record: compiled ahead of time if built, so a new
    ``gcs estimate`` need not start numba (``ahead.record_kernels``)."""
    from gcs.estimator import ahead

    return ahead.record_kernels()


def front_settings(actuator: Actuator, max_gap_s: float, k=None) -> np.ndarray:
    """The kernels' float settings (``CF_*``) with the front end's slots filled: the
    actuator, its settling time, the gap that restarts, the screening's limits."""
    k = k or _kernels()
    if not max_gap_s > 0:
        raise ValueError(f"max_gap_s must be positive, got {max_gap_s}")
    cf = np.zeros(k.CF_SIZE)
    cf[k.CF_MAX_GAP] = max_gap_s
    cf[k.CF_DELAY] = actuator.delay_s
    cf[k.CF_LAG] = actuator.lag_s
    cf[k.CF_SETTLING] = actuator.settling_time_s
    cf[k.CF_MAX_RATE] = MAX_RATE_RAD_S
    cf[k.CF_PWM_LO], cf[k.CF_PWM_HI] = PWM_RANGE_US
    cf[k.CF_FIT_FROM] = -np.inf  # the batch pipeline's: every aligned sample is fitted
    return cf


class FrontState:
    """The front end's state between calls, as the kernels keep it: float and integer
    slots (``FS_*`` / ``IS_*``: the batch pipeline uses further slots of the same
    arrays), the actuator's last input and output, the delay's history, the slope's
    window."""

    def __init__(self, k=None) -> None:
        k = k or _kernels()
        self.k = k
        self.fs = np.zeros(k.FS_SIZE)
        self.ist = np.zeros(k.IS_SIZE, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next sample starts the actuator and the slope afresh
        (the counters stay)."""
        k = self.k
        accepted, rejected = int(self.ist[k.IS_ACCEPTED]), int(self.ist[k.IS_REJECTED])
        self.fs[:] = 0.0
        self.fs[k.FS_LAST_RAW_T] = -np.inf
        self.ist[:] = 0
        self.ist[k.IS_ACCEPTED], self.ist[k.IS_REJECTED] = accepted, rejected
        self.act_v, self.act_x = np.zeros(4), np.zeros(4)
        self.hist_t, self.hist_u = np.zeros(HISTORY_START), np.zeros((HISTORY_START, 4))
        self.slope_t, self.slope_y = np.zeros(6), np.zeros((6, N_SIGNALS))

    @property
    def accepted(self) -> int:
        return int(self.ist[self.k.IS_ACCEPTED])

    @property
    def rejected(self) -> int:
        return int(self.ist[self.k.IS_REJECTED])

    def grow_history(self) -> None:
        """The delay's history is full: double it, oldest first."""
        k = self.k
        head, count = int(self.ist[k.IS_HIST_HEAD]), int(self.ist[k.IS_HIST_N])
        cap = self.hist_t.size
        order = (head + np.arange(count)) % cap
        hist_t, hist_u = np.zeros(2 * cap), np.zeros((2 * cap, 4))
        hist_t[:count], hist_u[:count] = self.hist_t[order], self.hist_u[order]
        self.hist_t, self.hist_u = hist_t, hist_u
        self.ist[k.IS_HIST_HEAD] = 0

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The state as the kernels take it, in their argument order."""
        return (self.fs, self.ist, self.act_v, self.act_x, self.hist_t, self.hist_u,
                self.slope_t, self.slope_y)


class Preprocessor:
    """The front end a sample at a time (module docstring).

    ``update(t, signals)`` returns the aligned sample the raw one completed, or None;
    ``code`` then says what came of it (``kernels.FRONT_*``: rejected, unsettled,
    filling the slope window, ready) and, from unsettled on, ``actuated`` holds the
    sample through the actuator. Never raises on a bad sample: it is counted in
    ``rejected_samples``.
    """

    def __init__(self, actuator: Actuator, max_gap_s: float, slope6: bool = True) -> None:
        k = _kernels()
        self._k = k
        self.actuator = actuator
        self.max_gap_s = float(max_gap_s)
        self.slope6 = bool(slope6)
        self._cf = front_settings(actuator, self.max_gap_s, k)
        self.state = FrontState(k)
        self._row = np.zeros((1, N_SIGNALS))
        self.actuated = np.zeros(N_SIGNALS)
        self._xs = np.zeros(N_SIGNALS)
        self._accel = np.zeros(N_RATES)
        self.code = k.FRONT_REJECTED

    @property
    def accepted_samples(self) -> int:
        return self.state.accepted

    @property
    def rejected_samples(self) -> int:
        return self.state.rejected

    @property
    def settled(self) -> bool:
        """The last sample was accepted and its motors' state is known."""
        return self.code >= self._k.FRONT_FILLING

    @property
    def accepted(self) -> bool:
        """The last sample passed the screening."""
        return self.code >= self._k.FRONT_UNSETTLED

    def reset(self) -> None:
        """Start afresh with the next sample (as after a gap); the counters stay."""
        self.state.reset()

    def update(self, t: float, signals) -> AlignedSample | None:
        signals = np.asarray(signals, dtype=float)
        if signals.shape != (N_SIGNALS,):
            self.state.ist[self._k.IS_REJECTED] += 1
            self.code = self._k.FRONT_REJECTED
            return None
        self._row[0] = signals
        k, state = self._k, self.state
        while True:
            code, tau = k.front_sample(float(t), self._row, self.slope6, self._cf,
                                       *state.arrays(), self.actuated, self._xs, self._accel)
            if code != k.FRONT_FULL:
                break
            state.grow_history()
        self.code = code
        if code != k.FRONT_READY:
            return None
        return AlignedSample(tau, self._xs.copy(), self._accel.copy())


def preprocess_record(t: np.ndarray, signals: np.ndarray, actuator: Actuator,
                      max_gap_s: float, slope6: bool = True,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """The front end over a whole record: ``(tau (K,), signals (K, 7), accel (K, 3),
    raw_index (K,), accepted, rejected)``, the aligned samples ``Preprocessor`` would
    give one by one (``raw_index[k]``: the raw sample that completed the k-th)."""
    k = _record_kernels()
    t = np.ascontiguousarray(t, dtype=float)
    signals = np.ascontiguousarray(signals, dtype=float)
    if signals.ndim != 2 or signals.shape != (t.size, N_SIGNALS):
        raise ValueError(f"signals must be (N, {N_SIGNALS}) matching t")
    cf = front_settings(actuator, float(max_gap_s), k)
    state = FrontState(k)
    n = t.size
    tau, xs, accel = np.empty(n), np.empty((n, N_SIGNALS)), np.empty((n, N_RATES))
    raw = np.empty(n, dtype=np.int64)
    written, i = 0, 0
    while i < n:
        count, i = k.front_run(t, signals, i, n, bool(slope6), cf, *state.arrays(),
                               tau[written:], xs[written:], accel[written:], raw[written:])
        written += count
        if i < n:
            state.grow_history()
    return (tau[:written], xs[:written], accel[:written], raw[:written], state.accepted,
            state.rejected)


def latest_accepted_before(t: np.ndarray, signals: np.ndarray, i: int,
                           chunk: int = 16_384) -> float:
    """The screening's state at raw index ``i``: the time of the latest sample before it
    that the front end accepts (-inf if none); in chunks."""
    k = _record_kernels()
    cf = front_settings(Actuator(), 1.0, k)
    state = FrontState(k)
    t = np.ascontiguousarray(t, dtype=float)
    signals = np.ascontiguousarray(signals, dtype=float)
    size = min(int(i), chunk)
    out = (np.empty(size), np.empty((size, N_SIGNALS)), np.empty((size, N_RATES)),
           np.empty(size, dtype=np.int64))
    for i0 in range(0, int(i), chunk):
        k.front_run(t, signals, i0, min(int(i), i0 + chunk), False, cf, *state.arrays(), *out)
    return float(state.fs[k.FS_LAST_RAW_T])
