"""Telemetry to samples for a third-party autopilot: each body-rate message paired with
the motor command it flew under (``gcs.contract.autopilots``, ``pairing = "hold"``).

Pure (no sockets, no threads, no clock): pymavlink messages in, ``Sample`` s out.

ArduPilot and PX4 sample their rates and motors at their own times, not in one control
tick as the contract's vehicle does. As the offline readers do (``gcs.logs.binary``),
a rate sample at vehicle time t takes the latest motor command at or before t
(zero-order hold: the motors hold their command until the next):

- rates: the dialect's rate message (``RateMessage``): its time field scaled to us,
  its gyro fields scaled to rad/s; the primary IMU only (instance 0, where the message
  names one). Of the dialect's rate messages the station uses the first it hears in
  the dialect's order of preference (ArduPilot: RAW_IMU before SCALED_IMU before
  ATTITUDE), and keeps to it: two rate streams interleaved would be two sensors.
- motors: the dialect's motor message (``MotorMessage``), port 0, the channels the
  vehicle's frame parameters name (``VehicleFrame.channels``) in our motor order. A
  32-bit ``time_usec`` (SERVO_OUTPUT_RAW) is unwrapped against the latest rate time
  (commands before the first rate sample wait for it, the last ``MOTOR_HISTORY``);
- reordering: a rate sample waits until the newest vehicle time is ``max_reorder_s``
  past it, so a motor command sent just after it (same instant) is still seen;
- a rate sample with no motor command at or before it, or only one older than
  ``max_hold_s``, is dropped (``dropped_unpaired``): the motors' state is not known;
- a value out of range (rates beyond ``MAX_RATE_RAD_S``, motors outside
  ``PWM_RANGE_US``, not finite) is refused (``rejected_values``); a rate sample at the
  time of one already held or emitted is a duplicate, one before the last emitted late;
- a rate time more than ``reboot_jump_s`` behind the newest (a reboot) starts a new
  stream (``resets``): what is held is dropped, and time starts again.

Bad input is counted, never raised.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from gcs.contract.autopilots import (
    MOTOR_MESSAGES,
    RATE_MESSAGES,
    Autopilot,
    VehicleFrame,
)
from gcs.estimator.model import MAX_RATE_RAD_S, PWM_RANGE_US
from gcs.telemetry.samples import SERVO_TIME_MODULUS, AssemblerStats, Sample

_US_PER_S = 1_000_000
MOTOR_HISTORY = 256
"""Motor commands kept for the hold (seconds of them at any autopilot's rate)."""


class HeldSampleAssembler:
    """Rate messages paired with the held motor command (module docstring).

    ``add_message(msg)`` returns the samples that became final, oldest first;
    ``flush()`` ends a stream. Single-threaded: the caller serializes calls.
    """

    def __init__(self, autopilot: Autopilot, frame: VehicleFrame, *,
                 max_reorder_s: float = 0.03, max_hold_s: float = 0.25,
                 reboot_jump_s: float = 1.0) -> None:
        if frame.frame is None:
            raise ValueError(f"no samples without a known frame: {frame.problem}")
        for name, value in (("max_reorder_s", max_reorder_s), ("max_hold_s", max_hold_s),
                            ("reboot_jump_s", reboot_jump_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.autopilot = autopilot
        self.frame = frame
        self._rates = tuple(RATE_MESSAGES[n] for n in autopilot.rate_messages)
        self._motors = tuple(MOTOR_MESSAGES[n] for n in autopilot.motor_messages)
        self._channels = frame.channels
        self._reorder_us = round(max_reorder_s * _US_PER_S)
        self._hold_us = round(max_hold_s * _US_PER_S)
        self._reboot_us = round(reboot_jump_s * _US_PER_S)
        self._counts = dict.fromkeys(AssemblerStats.__dataclass_fields__, 0)
        self.rate_message: str | None = None
        self.motor_message: str | None = None
        self._clear()

    def _clear(self) -> None:
        self._pending: dict[int, np.ndarray] = {}  # rate time us -> (3,) rates
        self._motor_t: deque[int] = deque(maxlen=MOTOR_HISTORY)
        self._motor_u: deque[np.ndarray] = deque(maxlen=MOTOR_HISTORY)
        self._unresolved: deque[tuple[int, np.ndarray]] = deque(maxlen=MOTOR_HISTORY)
        self._newest_us: int | None = None
        self._last_emitted_us: int | None = None

    @property
    def stats(self) -> AssemblerStats:
        return AssemblerStats(**self._counts)

    # -- input -------------------------------------------------------------------------
    def add_message(self, msg) -> list[Sample]:
        """A pymavlink message: a rate or motor message of the dialect; others ignored."""
        kind = msg.get_type()
        rate = next((r for r in self._rates if r.name == kind), None)
        if rate is not None:
            return self._add_rate(rate, msg)
        motor = next((m for m in self._motors if m.name == kind), None)
        if motor is not None:
            self._add_motor(motor, msg)
        return []

    def flush(self) -> list[Sample]:
        """End of stream: pair every held rate sample now."""
        return self._release(final=True)

    # -- internals ---------------------------------------------------------------------
    def _add_rate(self, rate, msg) -> list[Sample]:
        if self.rate_message is None:
            self.rate_message = rate.name
        elif rate.name != self.rate_message:
            return []  # another of the dialect's rate streams: not mixed in
        if rate.instance_field is not None and getattr(msg, rate.instance_field, 0) != 0:
            return []  # a secondary IMU
        try:
            t_us = int(getattr(msg, rate.time_field)) * rate.time_scale_us
            rates = np.array([float(getattr(msg, f)) for f in rate.fields]) * rate.scale_rad_s
        except (TypeError, ValueError, AttributeError):
            self._counts["rejected_values"] += 1
            return []
        if t_us < 0 or not np.all(np.isfinite(rates)) or np.any(np.abs(rates) > MAX_RATE_RAD_S):
            self._counts["rejected_values"] += 1
            return []
        out = []
        if self._newest_us is not None and t_us < self._newest_us - self._reboot_us:
            out = self._release(final=True)  # the vehicle's clock started again
            self._counts["dropped_unpaired"] += len(self._pending)
            self._counts["resets"] += 1
            # commands already on the new clock (just before this sample) are kept
            kept = [(t, u) for t, u in zip(self._motor_t, self._motor_u, strict=True)
                    if 0 <= t_us - t <= self._hold_us]
            self._clear()
            for t, u in kept:
                self._hold(t, u)
        last = self._last_emitted_us
        if t_us in self._pending or t_us == last:
            self._counts["dropped_duplicate"] += 1
            return out
        if last is not None and t_us < last:
            self._counts["dropped_late"] += 1
            return out
        self._pending[t_us] = rates
        first = self._newest_us is None
        self._newest_us = t_us if first else max(self._newest_us, t_us)
        if first and self._unresolved:  # commands that came before any rate time
            waiting, self._unresolved = list(self._unresolved), deque(maxlen=MOTOR_HISTORY)
            for raw_t, u in waiting:
                self._hold(self._unwrap(raw_t), u)
        return out + self._release(final=False)

    def _add_motor(self, motor, msg) -> None:
        if self.motor_message is None:
            self.motor_message = motor.name
        elif motor.name != self.motor_message:
            return
        if motor.port_field is not None and getattr(msg, motor.port_field, 0) != 0:
            return
        try:
            raw_t = int(getattr(msg, motor.time_field))
            u = np.array([motor.channel(msg, c) for c in self._channels], dtype=float)
        except (TypeError, ValueError, AttributeError):
            self._counts["rejected_values"] += 1
            return
        if (raw_t < 0 or not np.all(np.isfinite(u)) or np.any(u < PWM_RANGE_US[0])
                or np.any(u > PWM_RANGE_US[1])):
            self._counts["rejected_values"] += 1
            return
        if motor.time_bits == 32 and self._newest_us is None:
            self._unresolved.append((raw_t, u))  # no rate time to unwrap against yet
            return
        self._hold(self._unwrap(raw_t) if motor.time_bits == 32 else raw_t, u)

    def _hold(self, t_us: int, u: np.ndarray) -> None:
        """Keep a motor command, in time order."""
        if self._motor_t and t_us <= self._motor_t[-1]:
            if t_us == self._motor_t[-1]:
                self._counts["dropped_duplicate"] += 1
                return
            # out of order: insert in place (rare; bounded by the history)
            if len(self._motor_t) == MOTOR_HISTORY:
                self._motor_t.popleft()
                self._motor_u.popleft()
            index = bisect.bisect_left(self._motor_t, t_us)
            self._motor_t.insert(index, t_us)
            self._motor_u.insert(index, u)
            return
        self._motor_t.append(t_us)
        self._motor_u.append(u)

    def _unwrap(self, t32: int) -> int:
        """The time ``k * 2**32 + t32`` nearest the newest rate time."""
        ref = self._newest_us
        assert ref is not None
        base = ref - ref % SERVO_TIME_MODULUS + t32 % SERVO_TIME_MODULUS
        candidates = (base - SERVO_TIME_MODULUS, base, base + SERVO_TIME_MODULUS)
        return min((c for c in candidates if c >= 0), key=lambda c: abs(c - ref))

    def _release(self, final: bool) -> list[Sample]:
        newest = self._newest_us
        if newest is None:
            return []
        due = sorted(t for t in self._pending if final or newest - t > self._reorder_us)
        out = []
        for t_us in due:
            rates = self._pending.pop(t_us)
            index = bisect.bisect_right(self._motor_t, t_us) - 1
            if index < 0 or t_us - self._motor_t[index] > self._hold_us:
                self._counts["dropped_unpaired"] += 1
                continue
            out.append(Sample(t_us / _US_PER_S,
                              np.concatenate((rates, self._motor_u[index]))))
            self._last_emitted_us = t_us
        self._counts["emitted"] += len(out)
        return out
