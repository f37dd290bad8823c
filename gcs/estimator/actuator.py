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

One description, ``Actuator`` (delay, lag, and where each value came from), travels
from the settings through the contract and the estimators' configuration to a session's
``settings.json`` and ``gcs estimate``. The response itself is applied once, by the
sample front end every estimator shares (``gcs.estimator.preprocess``). Rates are
untouched. Pure numpy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

SETTLING_LAGS = 5.0  # exp(-5) = 0.7 % of the start's error left
SOURCES = ("default", "configured", "session", "identified")
"""Where an actuator value came from: the built-in default (the contract's simulated
vehicle, or none offline), the operator's setting or flag, a recorded session's
settings, or the data (with its standard error)."""


def settling_time_s(delay_s: float, lag_s: float) -> float:
    """Time after a start (or a restart after a gap) before the output is settled."""
    return delay_s + SETTLING_LAGS * lag_s


def check_actuator(delay_s: float, lag_s: float) -> None:
    """Refuse a delay or lag that is negative or not finite (ValueError)."""
    if not (np.isfinite(delay_s) and np.isfinite(lag_s) and delay_s >= 0 and lag_s >= 0):
        raise ValueError(f"actuator delay and lag must be finite and >= 0, got "
                         f"{delay_s}, {lag_s}")


@dataclass(frozen=True)
class Actuator:
    """The response ``exp(-s * delay_s) / (1 + s * lag_s)`` from a reported motor command
    to the PWM the motors deliver (module docstring), and where each value came from
    (``SOURCES``); ``delay_sd_s`` / ``lag_sd_s`` are the standard errors of identified
    values (None otherwise)."""

    delay_s: float = 0.0
    lag_s: float = 0.0
    delay_from: str = "default"
    lag_from: str = "default"
    delay_sd_s: float | None = None
    lag_sd_s: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay_s", float(self.delay_s))
        object.__setattr__(self, "lag_s", float(self.lag_s))
        check_actuator(self.delay_s, self.lag_s)
        for name in ("delay_from", "lag_from"):
            if getattr(self, name) not in SOURCES:
                raise ValueError(f"{name} must be one of {SOURCES}, got {getattr(self, name)!r}")
        for name in ("delay_sd_s", "lag_sd_s"):
            sd = getattr(self, name)
            if sd is not None and not (np.isfinite(sd) and sd >= 0):
                raise ValueError(f"{name} must be a finite standard error >= 0, got {sd}")

    @property
    def identity(self) -> bool:
        """No compensation: the commands are taken as delivered."""
        return self.delay_s == 0.0 and self.lag_s == 0.0

    @property
    def settling_time_s(self) -> float:
        return settling_time_s(self.delay_s, self.lag_s)

    def from_source(self, source: str) -> Actuator:
        """The same values, both said to come from ``source`` (a session's recorded
        actuator read back is ``"session"``)."""
        return Actuator(self.delay_s, self.lag_s, source, source, self.delay_sd_s,
                        self.lag_sd_s)

    def describe(self) -> str:
        """``lag 30 ms (configured), delay 5.0 ms (default)``; identified values with
        their 2-sigma bound."""
        def part(name: str, value: float, source: str, sd: float | None) -> str:
            bound = f" ±{2e3 * sd:.1f}" if sd is not None else ""
            return f"{name} {1e3 * value:.1f}{bound} ms ({source})"

        return ", ".join((part("lag", self.lag_s, self.lag_from, self.lag_sd_s),
                          part("delay", self.delay_s, self.delay_from, self.delay_sd_s)))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Actuator:
        """The inverse of ``to_dict`` (ValueError for a record that is not one)."""
        if not isinstance(data, dict):
            raise ValueError(f"an actuator record must be an object, got {data!r}")
        known = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        try:
            return cls(**known)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"not an actuator record: {exc}") from None


NO_ACTUATOR = Actuator()
"""Commands taken as delivered (a log of unknown origin, before identification)."""
