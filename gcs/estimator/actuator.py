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

from collections import deque

import numpy as np

from gcs.estimator.model import MOTOR_SIGNALS, SIGNAL_INDEX

_FIRST_MOTOR = SIGNAL_INDEX[MOTOR_SIGNALS[0]]
MOTOR_COLUMNS = slice(_FIRST_MOTOR, _FIRST_MOTOR + len(MOTOR_SIGNALS))  # u1..u4, adjacent
assert [SIGNAL_INDEX[m] for m in MOTOR_SIGNALS] == list(range(MOTOR_COLUMNS.start,
                                                              MOTOR_COLUMNS.stop))


def check_actuator(delay_s: float, lag_s: float) -> None:
    """Refuse a delay or lag that is negative or not finite (ValueError)."""
    if not (np.isfinite(delay_s) and np.isfinite(lag_s) and delay_s >= 0 and lag_s >= 0):
        raise ValueError(f"actuator delay and lag must be finite and >= 0, got "
                         f"{delay_s}, {lag_s}")


def _lag_coefficients(h: np.ndarray | float, lag_s: float):
    a = np.exp(-h / lag_s)
    return a, 1.0 - a, 1.0 - lag_s * (1.0 - a) / h


def actuator_batch(t: np.ndarray, signals: np.ndarray, delay_s: float,
                   lag_s: float) -> np.ndarray:
    """The motor columns of ``signals`` (N, 7) through the actuator response, on the
    strictly increasing times ``t``; a new array."""
    check_actuator(delay_s, lag_s)
    t = np.asarray(t, dtype=float)
    out = np.array(signals, dtype=float)
    cols = MOTOR_COLUMNS
    if delay_s > 0 and t.size:
        for c in range(cols.start, cols.stop):
            out[:, c] = np.interp(t - delay_s, t, out[:, c])
    if lag_s > 0 and t.size > 1:
        a, one_minus_a, gain_new = _lag_coefficients(np.diff(t), lag_s)
        u = out[:, cols]
        drive = one_minus_a[:, None] * u[:-1] + gain_new[:, None] * np.diff(u, axis=0)
        x = np.empty_like(u)
        x[0] = u[0]
        # A recursion with time-varying coefficients: a plain loop over rows of 4.
        prev = x[0].copy()
        for k in range(a.size):
            prev = a[k] * prev + drive[k]
            x[k + 1] = prev
        out[:, cols] = x
    return out


class ActuatorModel:
    """``actuator_batch`` one sample at a time (the same numbers, to rounding).

    ``update(t, signals)`` takes samples in increasing time order (the caller rejects
    the rest) and returns a compensated copy.
    """

    def __init__(self, delay_s: float = 0.0, lag_s: float = 0.0) -> None:
        check_actuator(delay_s, lag_s)
        self.delay_s = float(delay_s)
        self.lag_s = float(lag_s)
        self.reset()

    @property
    def identity(self) -> bool:
        return self.delay_s == 0 and self.lag_s == 0

    def reset(self) -> None:
        # (t, motors) back to the last sample at or before t - delay, for the interpolation
        self._history: deque[tuple[float, np.ndarray]] = deque()
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None  # t, v, x

    def update(self, t: float, signals: np.ndarray) -> np.ndarray:
        out = np.array(signals, dtype=float)
        if self.identity:
            return out
        cols = MOTOR_COLUMNS
        v = self._delayed(float(t), out[cols])
        if self.lag_s > 0 and self._last is not None:
            t_prev, v_prev, x_prev = self._last
            a, one_minus_a, gain_new = _lag_coefficients(t - t_prev, self.lag_s)
            x = a * x_prev + (one_minus_a * v_prev + gain_new * (v - v_prev))
        else:
            x = v
        self._last = (float(t), v, x)
        out[cols] = x
        return out

    def _delayed(self, t: float, motors: np.ndarray) -> np.ndarray:
        if self.delay_s == 0:
            return motors.copy()
        history = self._history
        history.append((t, motors.copy()))
        target = t - self.delay_s
        while len(history) > 1 and history[1][0] <= target:
            history.popleft()
        t0, u0 = history[0]
        if target <= t0:  # before the record starts, or exactly on a sample
            return u0.copy()
        t1, u1 = history[1]
        return u0 + (target - t0) / (t1 - t0) * (u1 - u0)
