"""Telemetry to estimator samples: pair HIGHRES_IMU with SERVO_OUTPUT_RAW by vehicle time.

Pure (no sockets, no threads, no clock): numbers in, ``Sample`` s out.

Each control tick the vehicle sends (docs/architecture.md §5)

- HIGHRES_IMU: ``time_usec`` (uint64, us since boot) and the gyro p, q, r (rad/s, FRD);
- SERVO_OUTPUT_RAW: the same tick's time modulo 2**32 (its ``time_usec`` is uint32 and
  wraps every 71.6 min) and the motor commands u1..u4 (PWM us).

``SampleAssembler`` joins the two halves of a tick into one ``Sample`` (t in seconds,
signals in ``gcs.estimator.model.SIGNALS`` order) and hands the samples out in strictly
increasing time order, robust to what a UDP link does to packets:

- the servo time is unwrapped against the latest IMU time (the candidate
  ``k * 2**32 + time_usec`` nearest it); a servo half that arrives before any IMU
  waits, unresolved, for the first IMU time;
- reordering: a completed pair is held until the newest vehicle time seen is more than
  ``max_reorder_s`` past it, and until no unpaired half older than it is still waiting,
  so packets (halves or whole ticks) shuffled within that window come out sorted.
  Every sample is that much late: the default 0.02 s (two ticks at 100 Hz) gives a
  vehicle-to-subscriber latency of 31 ms p50 / 32 ms p95 on loopback at 100 Hz,
  0.05 s gave 60 ms (``bench/link.py``); a packet later than the window is dropped;
- a half whose partner has not arrived when the newest vehicle time is more than
  ``max_wait_s`` past it is dropped (``dropped_unpaired``);
- a half at the time of the last emitted sample, or at a time already held, is a
  duplicate (``dropped_duplicate``); one before the last emitted sample is late
  (``dropped_late``);
- a non-finite value, a rate beyond ``MAX_RATE_RAD_S``, a motor command outside
  ``PWM_RANGE_US`` or a negative time is refused (``rejected_values``);
- a vehicle time more than ``reboot_jump_s`` (1 s) behind the newest one (a vehicle
  reboot) or more than ``max_jump_s`` (5 s) ahead of it (a clock jump) is not believed
  at once: one corrupt or spoofed packet must not move the clock for good. Such halves
  are held until ``jump_confirm`` IMU halves in a row agree on the new time (within
  ``reboot_jump_s`` of each other); then completed pairs are emitted, waiting halves
  dropped as unpaired, the state cleared (``resets``) and the held halves taken as the
  start of a new stream. An IMU half on the old clock before that refutes the jump:
  the IMU halves that claimed it are dropped (``rejected_jumps``).
  Samples are strictly increasing between resets; after one, time starts again.

Drop and reject counters count messages (halves); ``emitted`` counts samples.
Bad input is counted, never raised: the live loop must not stop on a bad packet.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs.estimator.model import MAX_RATE_RAD_S, PWM_RANGE_US, RATE_SIGNALS, SIGNALS

N_SIGNALS = len(SIGNALS)
N_RATES = len(RATE_SIGNALS)
N_MOTORS = N_SIGNALS - N_RATES
SERVO_TIME_MODULUS = 2**32
"""SERVO_OUTPUT_RAW.time_usec is uint32: the vehicle's time in us modulo this."""

_US_PER_S = 1_000_000


@dataclass(frozen=True)
class Sample:
    """One control tick as the estimators consume it.

    t_s:     vehicle time, seconds since boot (HIGHRES_IMU.time_usec * 1e-6).
    signals: (7,) float64, read-only, in ``SIGNALS`` order: p, q, r (rad/s, FRD body
             rates), u1..u4 (motor commands, PWM us).
    """

    t_s: float
    signals: np.ndarray

    def __post_init__(self) -> None:
        t_s = float(self.t_s)
        signals = np.array(self.signals, dtype=np.float64)
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {self.t_s!r}")
        if signals.shape != (N_SIGNALS,):
            raise ValueError(f"signals must have shape ({N_SIGNALS},), got {signals.shape}")
        if not np.all(np.isfinite(signals)):
            raise ValueError("signals must be finite")
        signals.setflags(write=False)
        object.__setattr__(self, "t_s", t_s)
        object.__setattr__(self, "signals", signals)

    @property
    def rates_rad_s(self) -> np.ndarray:
        """p, q, r (rad/s), a read-only view."""
        return self.signals[:N_RATES]

    @property
    def motors_us(self) -> np.ndarray:
        """u1..u4 (PWM us), a read-only view."""
        return self.signals[N_RATES:]


@dataclass(frozen=True)
class AssemblerStats:
    """What the assembler did so far (drops and rejects count messages, not samples)."""

    emitted: int = 0
    dropped_unpaired: int = 0
    dropped_late: int = 0
    dropped_duplicate: int = 0
    rejected_values: int = 0
    resets: int = 0
    rejected_jumps: int = 0

    @property
    def dropped(self) -> int:
        """Every message that did not make it into a sample."""
        return (self.dropped_unpaired + self.dropped_late + self.dropped_duplicate
                + self.rejected_values + self.rejected_jumps)


class SampleAssembler:
    """Pairs IMU and servo halves by vehicle time into time-ordered ``Sample`` s.

    ``add_imu`` / ``add_servo`` (numbers) or ``add_message`` (a pymavlink message)
    return the samples that became final, oldest first; ``flush()`` ends a stream.
    Single-threaded: the caller serializes calls.
    """

    def __init__(self, max_wait_s: float = 0.05, max_reorder_s: float = 0.02,
                 *, reboot_jump_s: float = 1.0, max_jump_s: float = 5.0,
                 jump_confirm: int = 5) -> None:
        for name, value in (("max_wait_s", max_wait_s), ("max_reorder_s", max_reorder_s),
                            ("reboot_jump_s", reboot_jump_s)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if reboot_jump_s <= max(max_wait_s, max_reorder_s):
            raise ValueError("reboot_jump_s must exceed max_wait_s and max_reorder_s")
        if not (math.isfinite(max_jump_s) and max_jump_s > reboot_jump_s):
            raise ValueError("max_jump_s must be finite and exceed reboot_jump_s")
        if not (isinstance(jump_confirm, int) and jump_confirm >= 1):
            raise ValueError("jump_confirm is a count of halves, at least 1")
        self._jump_us = round(max_jump_s * _US_PER_S)
        self._jump_confirm = jump_confirm
        self.max_wait_s = float(max_wait_s)
        self.max_reorder_s = float(max_reorder_s)
        self.reboot_jump_s = float(reboot_jump_s)
        self._wait_us = round(max_wait_s * _US_PER_S)
        self._reorder_us = round(max_reorder_s * _US_PER_S)
        self._reboot_us = round(reboot_jump_s * _US_PER_S)
        self._counts = dict.fromkeys(AssemblerStats.__dataclass_fields__, 0)
        self._clear()

    def _clear(self) -> None:
        self._imu: dict[int, np.ndarray] = {}  # time_us -> (3,) rates awaiting a servo half
        self._servo: dict[int, np.ndarray] = {}  # unwrapped time_us -> (4,) motors
        self._unresolved: list[tuple[int, np.ndarray]] = []  # servo halves before any IMU
        self._ready: dict[int, np.ndarray] = {}  # time_us -> (7,) completed, held back
        self._newest_us: int | None = None
        self._jumped: list[tuple[int, tuple, bool]] = []  # held: time, half, on the clock
        self._latest_imu_us: int | None = None
        self._last_emitted_us: int | None = None

    @property
    def stats(self) -> AssemblerStats:
        """A snapshot of the counters."""
        return AssemblerStats(**self._counts)

    @property
    def pending(self) -> int:
        """Halves and completed pairs currently held."""
        return len(self._imu) + len(self._servo) + len(self._unresolved) + len(self._ready)

    # -- input -------------------------------------------------------------------------

    def add_imu(self, time_usec: int, gyro_xyz: Sequence[float]) -> list[Sample]:
        """One HIGHRES_IMU: ``time_usec`` (us since boot), ``gyro_xyz`` p, q, r (rad/s)."""
        rates = _vector(gyro_xyz, N_RATES)
        if (not _is_time(time_usec) or rates is None
                or np.any(np.abs(rates) > MAX_RATE_RAD_S)):
            self._counts["rejected_values"] += 1
            return []
        t_us = int(time_usec)
        out, held = self._check_clock(t_us, ("imu", time_usec, rates))
        if held:
            return out
        if self._admit(t_us, self._imu):
            self._latest_imu_us = t_us if self._latest_imu_us is None else max(
                self._latest_imu_us, t_us)
            self._imu[t_us] = rates
            self._pair(t_us)
            if self._unresolved:
                pending, self._unresolved = self._unresolved, []
                for t32, motors in pending:
                    self._place_servo(self._unwrap(t32), motors)
        out += self._release()
        return out

    def add_servo(self, time_usec_uint32: int, servo_us: Sequence[float]) -> list[Sample]:
        """One SERVO_OUTPUT_RAW: ``time_usec`` mod 2**32 and servo1..4 (PWM us)."""
        motors = _vector(servo_us, N_MOTORS)
        if (not _is_time(time_usec_uint32) or time_usec_uint32 >= SERVO_TIME_MODULUS
                or motors is None or np.any(motors < PWM_RANGE_US[0])
                or np.any(motors > PWM_RANGE_US[1])):
            self._counts["rejected_values"] += 1
            return []
        t32 = int(time_usec_uint32)
        if self._latest_imu_us is None:
            # Nothing to unwrap against yet (start of stream, or just after a reset): held
            # until the first IMU time, then unwrapped against it.
            self._hold_unresolved(t32, motors)
            return []
        t_us = self._unwrap(t32)
        out, held = self._check_clock(t_us, ("servo", t32, motors))
        if held:
            return out
        self._place_servo(t_us, motors)
        return out + self._release()

    def add_message(self, msg) -> list[Sample]:
        """A pymavlink HIGHRES_IMU or SERVO_OUTPUT_RAW message; other types are ignored."""
        kind = msg.get_type()
        if kind == "HIGHRES_IMU":
            return self.add_imu(msg.time_usec, (msg.xgyro, msg.ygyro, msg.zgyro))
        if kind == "SERVO_OUTPUT_RAW":
            return self.add_servo(msg.time_usec, (msg.servo1_raw, msg.servo2_raw,
                                                  msg.servo3_raw, msg.servo4_raw))
        return []

    def flush(self) -> list[Sample]:
        """End of stream: emit every completed pair, drop (count) every waiting half."""
        out = self._emit(sorted(self._ready))
        self._counts["dropped_unpaired"] += (len(self._imu) + len(self._servo)
                                             + len(self._unresolved))
        self._imu.clear()
        self._servo.clear()
        self._unresolved.clear()
        return out

    def reset(self) -> None:
        """Forget everything held (counters are kept)."""
        self._clear()

    # -- internals ---------------------------------------------------------------------

    def _hold_unresolved(self, t32: int, motors: np.ndarray) -> None:
        """Keep a servo half until the first IMU time; expire it like any half (a stream
        with no HIGHRES_IMU at all must not grow without bound)."""
        if any(t == t32 for t, _ in self._unresolved):
            self._counts["dropped_duplicate"] += 1
            return
        self._unresolved.append((t32, motors))
        newest = max(self._unresolved, key=lambda h: _wrapped_diff(h[0], t32))[0]
        kept = [h for h in self._unresolved if _wrapped_diff(newest, h[0]) <= self._wait_us]
        self._counts["dropped_unpaired"] += len(self._unresolved) - len(kept)
        self._unresolved = kept

    def _unwrap(self, t32: int) -> int:
        """The time ``k * 2**32 + t32`` nearest the latest IMU time."""
        ref = self._latest_imu_us
        assert ref is not None
        base = ref - ref % SERVO_TIME_MODULUS + t32
        candidates = (base - SERVO_TIME_MODULUS, base, base + SERVO_TIME_MODULUS)
        return min((c for c in candidates if c >= 0), key=lambda c: abs(c - ref))

    def _check_clock(self, t_us: int, half: tuple) -> tuple[list[Sample], bool]:
        """(samples, held): whether the half at ``t_us`` jumps the clock (module
        docstring). Only IMU halves, whose time is whole, decide a jump; a servo half's
        time is unwrapped against the IMU's, so while a jump is pending it waits with
        it. A confirmed jump resets and replays the held halves; a refuted one drops the
        IMU halves that claimed it and replays the servo halves as they are."""
        is_imu = half[0] == "imu"
        newest = self._newest_us
        on_clock = newest is None or -self._reboot_us <= t_us - newest <= self._jump_us
        if on_clock and not self._jumped:
            return [], False
        if on_clock and is_imu:  # the clock holds: the jump was a stray
            refuted, self._jumped = self._jumped, []
            out = []
            for _, (kind, stamp, values), waited_on_clock in refuted:
                if kind == "servo" and waited_on_clock:
                    out += self.add_servo(stamp, values)  # it only waited with the claim
                else:
                    self._counts["rejected_jumps"] += 1
            return out, False
        claims = [t for t, h, _ in self._jumped if h[0] == "imu"]
        if is_imu and claims and abs(t_us - claims[0]) > self._reboot_us:
            self._counts["rejected_jumps"] += len(claims)  # the claims disagree
            self._jumped = [j for j in self._jumped if j[1][0] != "imu"]
        self._jumped.append((t_us, half, on_clock))
        if sum(h[0] == "imu" for _, h, _ in self._jumped) < self._jump_confirm:
            return [], True
        held, self._jumped = self._jumped, []
        if self._last_emitted_us is None:  # an old "stream" that never emitted a sample
            self._counts["rejected_jumps"] += len(self._ready)  # was no stream: drop it
            out = []
        else:
            out = self._emit(sorted(self._ready))
        self._counts["dropped_unpaired"] += (len(self._imu) + len(self._servo)
                                             + len(self._unresolved))
        self._counts["resets"] += 1
        self._clear()
        for _, (kind, stamp, values), _ in held:
            out += (self.add_imu(stamp, values) if kind == "imu"
                    else self.add_servo(stamp, values))
        return out, True

    def _admit(self, t_us: int, halves: dict[int, np.ndarray]) -> bool:
        """Duplicate / late checks for a half at ``t_us``; True if it may be stored."""
        last = self._last_emitted_us
        if t_us in halves or t_us in self._ready or (last is not None and t_us == last):
            self._counts["dropped_duplicate"] += 1
            return False
        if last is not None and t_us < last:
            self._counts["dropped_late"] += 1
            return False
        self._newest_us = t_us if self._newest_us is None else max(self._newest_us, t_us)
        return True

    def _place_servo(self, t_us: int, motors: np.ndarray) -> None:
        if self._admit(t_us, self._servo):
            self._servo[t_us] = motors
            self._pair(t_us)

    def _pair(self, t_us: int) -> None:
        if t_us in self._imu and t_us in self._servo:
            self._ready[t_us] = np.concatenate((self._imu.pop(t_us), self._servo.pop(t_us)))

    def _release(self) -> list[Sample]:
        newest = self._newest_us
        if newest is None:
            return []
        # Halves whose partner is overdue are dropped.
        for halves in (self._imu, self._servo):
            for t_us in [t for t in halves if newest - t > self._wait_us]:
                del halves[t_us]
                self._counts["dropped_unpaired"] += 1
        # A completed pair is final once the reorder window has passed it and no older
        # half is still waiting for its partner.
        oldest_half = min(min(self._imu, default=newest + 1), min(self._servo, default=newest + 1))
        due = sorted(t for t in self._ready if newest - t > self._reorder_us and t < oldest_half)
        return self._emit(due)

    def _emit(self, times: list[int]) -> list[Sample]:
        out = [Sample(t_us / _US_PER_S, self._ready.pop(t_us)) for t_us in times]
        if times:
            self._last_emitted_us = times[-1]
            self._counts["emitted"] += len(times)
        return out


def _wrapped_diff(a: int, b: int) -> int:
    """a - b for uint32 times, in [-2**31, 2**31)."""
    half = SERVO_TIME_MODULUS // 2
    return (a - b + half) % SERVO_TIME_MODULUS - half


def _is_time(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 0


def _vector(values: Sequence[float], n: int) -> np.ndarray | None:
    """``values`` as a finite (n,) float64 array, or None."""
    try:
        v = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        return None
    return v
