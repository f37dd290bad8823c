"""Telling a vehicle reboot (power cycle, brown-out, watchdog) from what the link carries.

Pure (no sockets, no threads, no clock of its own): the link hands in each message's
time since boot and its arrival time; ``RebootDetector.add`` returns a ``Reboot`` the
moment the evidence holds.

What counts as evidence
-----------------------
A vehicle's time since boot restarts when it boots, and nothing else makes it go back
by much. The clocks read (``BOOT_CLOCKS``) are the fields that carry time since boot:
HIGHRES_IMU / RAW_IMU ``time_usec``, ATTITUDE, ATTITUDE_QUATERNION, SCALED_IMU*,
SYSTEM_TIME, LOCAL_POSITION_NED and GLOBAL_POSITION_INT ``time_boot_ms``. One
reading beyond ``UNIX_EPOCH_S`` is a Unix time (MAVLink allows either in ``time_usec``),
not a boot clock, and is not read. SERVO_OUTPUT_RAW's uint32 ``time_usec`` wraps every
71.6 min and is not read either. All of them are one clock, the vehicle's.

A reboot is then, all three together:

1. the boot clock goes back by more than ``reorder_s`` (a packet overtaken on the
   way is a few milliseconds old, never a quarter of a second), or by any amount after
   a silence (in a silence the clock moves on: one behind it is no packet overtaken,
   and a vehicle rebooted a moment after its boot is back by less than that);
2. confirmed: the next boot-clock message (of any type) carries on from the new time,
   not from the old one. One packet (corrupt, spoofed, delayed in a radio's buffer)
   cannot restart the clock: the next reading on the old clock refutes it;
3. after a silence: no boot-clock message for at least ``min_silence_s`` before the
   first one on the new clock, and the new time since boot no longer than that
   silence (plus ``slack_s``): the vehicle cannot have been up longer than it has been
   gone. A vehicle is quiet while it boots (its bootloader, its sensors' start-up:
   seconds for an autopilot, a process start for ``gcs sim``).

What does not count, and why:

- a packet reordered or late: (1) and (2) fail;
- a lost link that comes back without a reboot: the clock has gone on meanwhile
  (forward, by about the silence; a jump further ahead than the silence allows is
  believed once the next message confirms it, as after a silence at ``--speed``);
- a replayed log that loops (``gcs replay`` sent again at once): the clock goes back
  with no silence before it, (3) fails. It is counted in ``clock_restarts``: the
  clock restarted, but nothing says the vehicle did. A replay started again after a
  pause, from a log that begins at boot, looks like a reboot to anyone, and is one;
- HEARTBEAT and SYS_STATUS carry no time, and the MAVLink sequence number (8 bits)
  resynchronizes after any silence: neither tells a reboot on its own;
- a parameter list of another length is the station's to re-read
  (``gcs.server.session``), not a reboot by itself.

With the reboot known, everything the vehicle held in memory (parameters, injected
faults, the flown model, the onboard estimator's state) is unknown until re-read:
the session does that (``gcs.server.session``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

BOOT_CLOCKS: dict[str, tuple[str, float]] = {
    "HIGHRES_IMU": ("time_usec", 1e-6),
    "RAW_IMU": ("time_usec", 1e-6),
    "ATTITUDE": ("time_boot_ms", 1e-3),
    "ATTITUDE_QUATERNION": ("time_boot_ms", 1e-3),
    "SCALED_IMU": ("time_boot_ms", 1e-3),
    "SCALED_IMU2": ("time_boot_ms", 1e-3),
    "SCALED_IMU3": ("time_boot_ms", 1e-3),
    "SYSTEM_TIME": ("time_boot_ms", 1e-3),
    "LOCAL_POSITION_NED": ("time_boot_ms", 1e-3),
    "GLOBAL_POSITION_INT": ("time_boot_ms", 1e-3),
}
"""Message type -> (field, seconds per unit) of the fields that carry time since boot."""
UNIX_EPOCH_S = 1e8
"""A "time since boot" past this (three years) is a Unix time, not a boot clock."""
REORDER_S = 0.25
MIN_SILENCE_S = 0.5
SLACK_S = 1.0


def boot_time_s(msg: Any) -> float | None:
    """The vehicle's time since boot (s) that ``msg`` carries, or None (not a boot
    clock, not a number, a Unix time)."""
    try:
        field, scale = BOOT_CLOCKS[msg.get_type()]
        t = float(getattr(msg, field)) * scale
    except (KeyError, AttributeError, TypeError, ValueError):
        return None
    if not math.isfinite(t) or t < 0.0 or t >= UNIX_EPOCH_S:
        return None
    return t


@dataclass(frozen=True)
class Reboot:
    """One reboot as the link saw it.

    number:      1 for the first reboot this link saw, then 2, ...
    detected_s:  when it was confirmed, on the caller's clock (arrival time).
    message:     the message type whose clock went back first.
    before_s:    the vehicle's time since boot last heard before it (s).
    after_s:     its time since boot in the first message after it (s).
    silence_s:   how long the vehicle's clock was not heard before that (s).
    """

    number: int
    detected_s: float
    message: str
    before_s: float
    after_s: float
    silence_s: float

    def describe(self) -> str:
        """The evidence in words: ``time since boot went back from 812.4 s to 0.0 s
        (ATTITUDE) after 2.3 s of silence``."""
        return (f"time since boot went back from {self.before_s:.1f} s to "
                f"{self.after_s:.1f} s ({self.message}) after {self.silence_s:.1f} s of "
                "silence")


class RebootDetector:
    """Reads one vehicle's boot clock message by message (module docstring); not
    thread-safe (the link calls it under its own lock)."""

    def __init__(self, reorder_s: float = REORDER_S, min_silence_s: float = MIN_SILENCE_S,
                 slack_s: float = SLACK_S) -> None:
        for name, value in (("reorder_s", reorder_s), ("min_silence_s", min_silence_s),
                            ("slack_s", slack_s)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.reorder_s = float(reorder_s)
        self.min_silence_s = float(min_silence_s)
        self.slack_s = float(slack_s)
        self.reboots = 0
        self.clock_restarts = 0
        """The clock went back and carried on, with no silence before it: not a reboot."""
        self.refuted = 0
        """Single readings off the clock that the next reading did not confirm."""
        self._newest: tuple[float, float] | None = None  # (boot time, arrival)
        # a reading off the clock, waiting for the next one: (kind, boot time, arrival)
        self._pending: tuple[str, float, float] | None = None

    @property
    def clock_heard_s(self) -> float | None:
        """When (the caller's clock) the vehicle's boot clock was last read going on as
        it was: None before any reading. A reading off the clock (a reboot to confirm,
        a stray) does not count: until the next one, whether the vehicle is the same
        boot is in doubt."""
        return None if self._newest is None else self._newest[1]

    def reset(self) -> None:
        """Forget the clock (another vehicle): the next reading starts it afresh."""
        self._newest = None
        self._pending = None

    def add(self, kind: str, t_s: float, arrival_s: float) -> Reboot | None:
        """One boot-clock reading ``t_s`` of message ``kind`` that arrived at
        ``arrival_s`` (any clock, seconds); the ``Reboot`` when this reading confirms
        one, else None."""
        newest = self._newest
        if newest is None:
            self._newest = (t_s, arrival_s)
            return None
        # behind the clock after a silence: whatever its size, not the clock going on
        # (in a silence the clock moves ahead; a vehicle rebooted a moment after its
        # boot is back by less than ``reorder_s``)
        restarted = t_s < newest[0] and arrival_s - newest[1] >= self.min_silence_s
        if not restarted and self._on_clock(t_s, arrival_s, *newest):
            if self._pending is not None:  # a stray reading: the clock went on
                self.refuted += 1
                self._pending = None
            if t_s > newest[0]:
                self._newest = (t_s, arrival_s)
            return None
        pending = self._pending
        if pending is None or not self._on_clock(t_s, arrival_s, pending[1], pending[2]):
            if pending is not None:
                self.refuted += 1
            self._pending = (kind, t_s, arrival_s)  # off both clocks: the new one to check
            return None
        # confirmed: the clock is now the pending reading's
        self._pending = None
        first_kind, first_t, first_arrival = pending
        self._newest = (max(first_t, t_s), arrival_s)
        if first_t > newest[0]:
            return None  # a jump ahead (after a silence, a fast simulation): believed
        silence = first_arrival - newest[1]
        if silence >= self.min_silence_s and first_t <= silence + self.slack_s:
            self.reboots += 1
            return Reboot(self.reboots, arrival_s, first_kind, newest[0], first_t, silence)
        self.clock_restarts += 1
        return None

    def _on_clock(self, t_s: float, arrival_s: float, clock_t: float,
                  clock_arrival: float) -> bool:
        """Whether ``t_s`` carries on from the clock reading (``clock_t`` heard at
        ``clock_arrival``): no more than ``reorder_s`` behind it, no further ahead than
        the time since (plus ``slack_s``)."""
        elapsed = max(0.0, arrival_s - clock_arrival)
        return clock_t - self.reorder_s <= t_s <= clock_t + elapsed + self.slack_s
