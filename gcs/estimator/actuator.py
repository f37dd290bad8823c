"""The known actuator between a reported motor command and the torque it makes.

Telemetry reports the command a control tick computed; a zero-order hold applies it
until the next tick (half a period late on average) and the motors follow with a
first-order lag (~30 ms). The regression of eqs. 4-6 holds for the PWM the motors
actually deliver, so the motor columns are passed through the response::

    exp(-s * delay) / (1 + s * lag)

before anything else, in the time domain: the delay by linear interpolation at
``t - delay`` (held at the first value before the record starts), then the lag exactly
for an input linear between samples, on the real sample times::

    x_k = a x_{k-1} + (1 - a) v_{k-1} + (v_k - v_{k-1}) (1 - lag (1 - a) / h),
    a = exp(-h / lag),  h = t_k - t_{k-1}

starting in steady state (x_0 = v_0). B then keeps its meaning as the steady-state
effectiveness and the motors' phase lag is not mistaken for damping.

The start is a guess: the motors' real state when the record begins (or resumes after
a gap longer than ``max_gap_s``, a lost link) is unknown, and x_0 = v_0 is wrong by
however far the motors were from steady state. That error decays as exp(-t / lag);
samples within ``settling_time_s`` (the delay plus five lags, 0.7 % of the error left)
of a start are not settled and are kept out of the fit. It matters in a ringing
flight: a record starting in a 400 us limit cycle carries a 60 rad/s^2 equation error
in its first samples, which with lam = 0.999 biased both roll terms by 23 % for
seconds (measured on a simulated learning flight), while the fit is within 1 % without
them.

Why the time domain and not a per-bin factor: the equation then holds at every
frequency, not only at the estimation bins. A vehicle ringing outside the excitation
band (an over-gained NDI's limit cycle at 3-5 Hz, Figs. 8-9) leaks into the bins
through the finite window; with a per-bin factor that leaked content would carry the
bin's phase lag instead of its own (48 vs 17 degrees for a 50 ms motor at 3.5 and
1 Hz) and bias the fit toward the controller's inverse. Measured on a simulated
learning flight ringing at 0.8 rad/s: Br scattered between -0.04 and -0.14 with the
per-bin factor, within 10 % of -0.095 from 6 s on with this one.

``ActuatorModel`` is the streaming form; ``actuator_batch`` gives the same numbers
for a whole record. Rates are untouched. Pure numpy.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from gcs.estimator.model import MOTOR_SIGNALS, SIGNAL_INDEX

_FIRST_MOTOR = SIGNAL_INDEX[MOTOR_SIGNALS[0]]
MOTOR_COLUMNS = slice(_FIRST_MOTOR, _FIRST_MOTOR + len(MOTOR_SIGNALS))  # u1..u4, adjacent
assert [SIGNAL_INDEX[m] for m in MOTOR_SIGNALS] == list(range(MOTOR_COLUMNS.start,
                                                              MOTOR_COLUMNS.stop))


SETTLING_LAGS = 5.0  # exp(-5) = 0.7 % of the start's error left


def settling_time_s(delay_s: float, lag_s: float) -> float:
    """Time after a start (or a restart after a gap) before the output is settled."""
    return delay_s + SETTLING_LAGS * lag_s


def check_actuator(delay_s: float, lag_s: float) -> None:
    """Refuse a delay or lag that is negative or not finite (ValueError)."""
    if not (np.isfinite(delay_s) and np.isfinite(lag_s) and delay_s >= 0 and lag_s >= 0):
        raise ValueError(f"actuator delay and lag must be finite and >= 0, got "
                         f"{delay_s}, {lag_s}")


def _lag_coefficients(h: np.ndarray | float, lag_s: float):
    a = np.exp(-h / lag_s)
    return a, 1.0 - a, 1.0 - lag_s * (1.0 - a) / h


def _segment_starts(t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Index of the first sample of each run without a gap over ``max_gap_s``."""
    return np.concatenate(([0], np.nonzero(np.diff(t) > max_gap_s)[0] + 1)) if t.size else \
        np.zeros(0, dtype=int)


def actuator_batch(t: np.ndarray, signals: np.ndarray, delay_s: float,
                   lag_s: float, max_gap_s: float = np.inf) -> np.ndarray:
    """The motor columns of ``signals`` (N, 7) through the actuator response, on the
    strictly increasing times ``t``, restarting after each gap over ``max_gap_s``;
    a new array (``settled_mask`` tells which rows are usable)."""
    check_actuator(delay_s, lag_s)
    t = np.asarray(t, dtype=float)
    out = np.array(signals, dtype=float)
    starts = _segment_starts(t, max_gap_s)
    for i0, i1 in zip(starts, np.append(starts[1:], t.size), strict=True):
        out[i0:i1, MOTOR_COLUMNS] = _segment_response(t[i0:i1], out[i0:i1, MOTOR_COLUMNS],
                                                      delay_s, lag_s)
    return out


def settled_mask(t: np.ndarray, delay_s: float, lag_s: float,
                 max_gap_s: float = np.inf) -> np.ndarray:
    """Rows of ``actuator_batch`` at least ``settling_time_s`` after their start."""
    t = np.asarray(t, dtype=float)
    starts = _segment_starts(t, max_gap_s)
    if t.size == 0:
        return np.zeros(0, dtype=bool)
    start_of = t[starts][np.searchsorted(starts, np.arange(t.size), side="right") - 1]
    return t - start_of >= settling_time_s(delay_s, lag_s)


def _segment_response(t: np.ndarray, u: np.ndarray, delay_s: float,
                      lag_s: float) -> np.ndarray:
    u = np.array(u, dtype=float)
    if delay_s > 0 and t.size:
        for c in range(u.shape[1]):
            u[:, c] = np.interp(t - delay_s, t, u[:, c])
    if lag_s > 0 and t.size > 1:
        a, one_minus_a, gain_new = _lag_coefficients(np.diff(t), lag_s)
        drive = one_minus_a[:, None] * u[:-1] + gain_new[:, None] * np.diff(u, axis=0)
        x = np.empty_like(u)
        x[0] = u[0]
        # A recursion with time-varying coefficients: a compiled loop over rows of 4.
        from gcs.estimator.kernels import lag_recursion

        lag_recursion(np.ascontiguousarray(a), np.ascontiguousarray(drive), x)
        u = x
    return u


class ActuatorModel:
    """``actuator_batch`` one sample at a time (the same numbers, to rounding).

    ``update(t, signals)`` takes samples in increasing time order (the caller rejects
    the rest) and returns a compensated copy; ``settled`` then tells whether that copy
    is usable (``settled_mask``).
    """

    def __init__(self, delay_s: float = 0.0, lag_s: float = 0.0,
                 max_gap_s: float = np.inf) -> None:
        check_actuator(delay_s, lag_s)
        self.delay_s = float(delay_s)
        self.lag_s = float(lag_s)
        self.max_gap_s = float(max_gap_s)
        self._settling_s = settling_time_s(self.delay_s, self.lag_s)
        self.reset()

    @property
    def identity(self) -> bool:
        return self.delay_s == 0 and self.lag_s == 0

    def reset(self) -> None:
        # (t, motors) back to the last sample at or before t - delay, for the interpolation
        self._history: deque[tuple[float, list[float]]] = deque()
        self._last: tuple[float, list[float], list[float]] | None = None  # t, v, x
        self._start_t: float | None = None
        self.settled = False

    def update(self, t: float, signals: np.ndarray) -> np.ndarray:
        out = np.array(signals, dtype=float)
        t = float(t)
        if self._last is not None and t - self._last[0] > self.max_gap_s:
            self.reset()
        if self._start_t is None:
            self._start_t = t
        self.settled = t - self._start_t >= self._settling_s
        if self.identity:
            return out
        # Four motors: plain floats beat numpy's per-call overhead here (the live path).
        v = self._delayed(t, out[MOTOR_COLUMNS].tolist())
        if self.lag_s > 0 and self._last is not None:
            t_prev, v_prev, x_prev = self._last
            h = t - t_prev
            a = math.exp(-h / self.lag_s)
            one_minus_a = 1.0 - a
            gain_new = 1.0 - self.lag_s * one_minus_a / h
            x = [a * xp + (one_minus_a * vp + gain_new * (vn - vp))
                 for xp, vp, vn in zip(x_prev, v_prev, v, strict=True)]
        else:
            x = v
        self._last = (t, v, x)
        out[MOTOR_COLUMNS] = x
        return out

    def _delayed(self, t: float, motors: list[float]) -> list[float]:
        if self.delay_s == 0:
            return motors
        history = self._history
        history.append((t, motors))
        target = t - self.delay_s
        while len(history) > 1 and history[1][0] <= target:
            history.popleft()
        t0, u0 = history[0]
        if target <= t0:  # before the record starts, or exactly on a sample
            return u0
        t1, u1 = history[1]
        frac = (target - t0) / (t1 - t0)
        return [a + frac * (b - a) for a, b in zip(u0, u1, strict=True)]
