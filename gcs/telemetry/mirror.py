"""A mirror of the vehicle's onboard estimates and change events, off the MAVLink stream.

The wire format is the contract's (``gcs.contract.estimates``): per axis and publish,
a NAMED_VALUE_FLOAT per parameter and its ``.sd``, closed by ``<axis>.st``; change
events as CHANGE STATUSTEXTs. The values and sigmas with the ``.st``'s time form one
``AxisEstimate`` (its ``condition`` and ``fit_error`` are not sent and are NaN). A set
with a value or sigma missing (a lost packet) is skipped and counted, never
half-filled from an older publish. A later CHANGE text with the same axis and onset
refines the event (the motor named once isolation is done), and replaces it.

This runs on the link's receive thread: malformed input (NaN, unknown names, negative
sigmas, garbled CHANGE texts) is counted and dropped, never raised; a subscriber's
exception is logged and counted, and does not stop the others.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.contract.estimates import (
    CHANGE_PREFIX,
    EXCITATION_NAME,
    parse_estimate_name,
    status_name,
)
from gcs.contract.estimates import parse_change as parse_change_text
from gcs.estimator.model import AXES, AxisEstimate, RegressionModel
from gcs.telemetry.subscribers import Subscribers

PENDING_PER_AXIS = 8
"""Publishes of one axis kept open at once; older unfinished ones are dropped."""
MAX_EVENTS = 1000
REBOOT_S = 1.0
"""An estimate this much older than the one held is from a restarted vehicle clock,
not a late packet: it starts the axis afresh."""


@dataclass(frozen=True)
class RemoteChangeEvent:
    """A change the vehicle's onboard detector reported.

    axis:            "roll", "pitch" or "yaw".
    onset_t:         onset time, s (vehicle time, as printed: 0.01 s resolution).
    motor:           the motor isolated (1..4), None while not known.
    relative_change: the change of its effectiveness as a fraction (-0.30: 30 % less),
                     None while not known.
    text:            the STATUSTEXT it was parsed from (the latest refinement).
    """

    axis: str
    onset_t: float
    motor: int | None
    relative_change: float | None
    text: str

    def __post_init__(self) -> None:
        if self.axis not in AXES:
            raise ValueError(f"unknown axis {self.axis!r}; expected one of {AXES}")
        if not math.isfinite(self.onset_t):
            raise ValueError("onset_t must be finite")
        if self.motor is not None and self.motor not in (1, 2, 3, 4):
            raise ValueError(f"motor must be 1..4 or None, got {self.motor!r}")
        if self.relative_change is not None and not math.isfinite(self.relative_change):
            raise ValueError("relative_change must be finite or None")

    @property
    def key(self) -> tuple[str, float]:
        """What identifies the event across refinements: (axis, onset at 0.01 s)."""
        return self.axis, round(self.onset_t, 2)


def parse_change(text: str) -> RemoteChangeEvent | None:
    """The event a CHANGE STATUSTEXT describes, or None if it does not parse."""
    fields = parse_change_text(text)
    if fields is None:
        return None
    return RemoteChangeEvent(fields.axis, fields.onset_t, fields.motor,
                             fields.relative_change, text.strip())


def _refine(old: RemoteChangeEvent, new: RemoteChangeEvent) -> RemoteChangeEvent:
    """``new``, keeping what ``old`` knew and ``new`` does not say ("?")."""
    return RemoteChangeEvent(
        new.axis,
        new.onset_t,
        new.motor if new.motor is not None else old.motor,
        new.relative_change if new.relative_change is not None else old.relative_change,
        new.text,
    )


@dataclass(frozen=True)
class MirrorStats:
    """Counts of what the mirror took in and what it dropped.

    received: valid NAMED_VALUE_FLOATs; estimates: AxisEstimates formed; incomplete:
    publishes skipped for a missing value or sigma; stale: complete estimates older
    than the one held; garbage: malformed names, values or CHANGE texts; events: new
    or refined change events; subscriber_errors: exceptions raised by subscribers.
    """

    received: int
    estimates: int
    incomplete: int
    stale: int
    garbage: int
    events: int
    subscriber_errors: int


@dataclass(frozen=True)
class ExcitationReport:
    """The vehicle's excitation: ``on``, and ``t`` (s, vehicle time) the phase zero of
    the multisine in the reported motor commands (on) or when it stopped (off)."""

    on: bool
    t: float


Update = AxisEstimate | RemoteChangeEvent | ExcitationReport


class OnboardMirror:
    """The vehicle's latest onboard ``AxisEstimate`` per axis, and its change events.

    ``add`` / ``add_statustext`` are the pure core (numbers in, estimates out);
    ``attach(link)`` feeds them from a link's NAMED_VALUE_FLOAT and STATUSTEXT.
    Subscribers get every new ``AxisEstimate`` and every new or refined
    ``RemoteChangeEvent`` (one callback for both; tell them apart by type).
    """

    def __init__(self, model: RegressionModel, link: Any = None) -> None:
        self.model = model
        self._owner: dict[str, tuple[str, int]] = {}  # "Br" -> ("roll", index)
        for axis in model.axes:
            for i, p in enumerate(axis.parameters):
                self._owner[p] = (axis.axis, i)
        self._lock = threading.Lock()
        # axis -> time_boot_ms -> ({index: value}, {index: sigma})
        self._pending: dict[str, dict[int, tuple[dict[int, float], dict[int, float]]]] = {
            a.axis: {} for a in model.axes
        }
        self._latest: dict[str, AxisEstimate] = {}
        self._events: deque[RemoteChangeEvent] = deque(maxlen=MAX_EVENTS)
        self._subscribers: Subscribers[Update] = Subscribers()
        self._counts = dict.fromkeys(
            ("received", "estimates", "incomplete", "stale", "garbage", "events"), 0)
        self._excitation: ExcitationReport | None = None
        self._unsubscribe: Callable[[], Any] | None = None
        if link is not None:
            self.attach(link)

    # -- reading -----------------------------------------------------------------------
    def latest(self) -> dict[str, AxisEstimate]:
        """The newest complete estimate of each axis heard from so far."""
        with self._lock:
            return dict(self._latest)

    @property
    def events(self) -> list[RemoteChangeEvent]:
        """Change events in the order first reported, each at its latest refinement."""
        with self._lock:
            return list(self._events)

    @property
    def stats(self) -> MirrorStats:
        with self._lock:
            return MirrorStats(**self._counts, subscriber_errors=self._subscribers.errors)

    def subscribe(self, callback: Callable[[Update], Any]) -> Callable[[], None]:
        """Call ``callback(update)`` for each new estimate or event; returns unsubscribe.
        Callbacks run on the thread that fed the mirror (the link's receive thread)."""
        return self._subscribers.subscribe(callback)

    def reset(self) -> None:
        """Forget everything the vehicle said (it rebooted: its onboard estimator starts
        again, and its events are numbered and timed afresh); the counters stay."""
        with self._lock:
            for pending in self._pending.values():
                pending.clear()
            self._latest.clear()
            self._events.clear()
            self._excitation = None

    # -- the link --------------------------------------------------------------------------
    def attach(self, link: Any) -> None:
        """Feed the mirror from ``link`` (``link.subscribe(callback) -> unsubscribe``)."""
        self.detach()
        self._unsubscribe = link.subscribe(self.on_message)

    def detach(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def on_message(self, msg: Any) -> None:
        """A link callback: NAMED_VALUE_FLOAT and STATUSTEXT in, everything else ignored."""
        try:
            kind = msg.get_type()
            if kind == "NAMED_VALUE_FLOAT":
                self.add(msg.name, msg.value, msg.time_boot_ms)
            elif kind == "STATUSTEXT":
                self.add_statustext(msg.text)
        except Exception:  # the receive thread must survive anything
            self._count("garbage")

    # -- the core --------------------------------------------------------------------------
    @property
    def excitation(self) -> ExcitationReport | None:
        """What the vehicle last said of its excitation (None: nothing yet)."""
        with self._lock:
            return self._excitation

    def add(self, name: Any, value: Any, time_boot_ms: Any) -> AxisEstimate | None:
        """One NAMED_VALUE_FLOAT. Returns the estimate it completed, if it was a ``.st``."""
        if _ascii(name) == EXCITATION_NAME:
            self._add_excitation(value, time_boot_ms)
            return None
        parsed = self._parse(name, value, time_boot_ms)
        if parsed is None:
            self._count("garbage")
            return None
        kind, axis, index, number, t_ms = parsed
        estimate = None
        with self._lock:
            self._counts["received"] += 1
            pending = self._pending[axis]
            if kind != "status":
                if t_ms not in pending:
                    while len(pending) >= PENDING_PER_AXIS:
                        del pending[min(pending)]
                        self._counts["incomplete"] += 1
                    pending[t_ms] = ({}, {})
                pending[t_ms][0 if kind == "value" else 1][index] = number
                return None
            values, sigmas = pending.pop(t_ms, ({}, {}))
            for older in [t for t in pending if t < t_ms]:
                del pending[older]
                self._counts["incomplete"] += 1
            parameters = self.model.axis(axis).parameters
            n = len(parameters)
            if len(values) != n or len(sigmas) != n:
                self._counts["incomplete"] += 1
                return None
            previous = self._latest.get(axis)
            t = t_ms / 1000.0
            if previous is not None and previous.t - REBOOT_S <= t < previous.t:
                self._counts["stale"] += 1  # late: older than the estimate held
                return None
            # (more than REBOOT_S older: the vehicle's clock started again)
            estimate = AxisEstimate(
                axis=axis,
                t=t,
                parameters=parameters,
                values=np.array([values[i] for i in range(n)]),
                sigmas=np.array([sigmas[i] for i in range(n)]),
                status=status_name(number),
                condition=math.nan,
                fit_error=math.nan,
            )
            self._latest[axis] = estimate
            self._counts["estimates"] += 1
        self._notify(estimate)
        return estimate

    def _parse(
        self, name: Any, value: Any, time_boot_ms: Any
    ) -> tuple[str, str, int, float, int] | None:
        """(kind, axis, parameter index, number, time) of a valid name/value, else None."""
        name = _ascii(name)
        if not isinstance(name, str) or isinstance(value, bool):
            return None
        try:
            number = float(value)
            t_ms = int(time_boot_ms)
        except (TypeError, ValueError, OverflowError):
            return None
        if t_ms < 0 or t_ms != time_boot_ms:
            return None
        kind, name = parse_estimate_name(name.split("\x00", 1)[0])
        if kind == "status":
            if name not in self._pending or status_name(number) is None:
                return None
            return "status", name, -1, number, t_ms
        owner = self._owner.get(name)
        if owner is None or math.isnan(number):
            return None
        if kind == "value" and not math.isfinite(number):
            return None
        if kind == "sigma" and number < 0:
            return None  # inf is honest ("the data cannot tell"); negative is not a sigma
        return kind, owner[0], owner[1], number, t_ms

    def add_statustext(self, text: Any) -> RemoteChangeEvent | None:
        """One STATUSTEXT. CHANGE texts become events (new or refined); others are
        not ours and are ignored. Returns the event it created or refined."""
        if isinstance(text, bytes | bytearray):
            text = bytes(text).split(b"\x00", 1)[0].decode("ascii", errors="replace")
        if not isinstance(text, str) or not text.startswith(CHANGE_PREFIX):
            return None
        event = parse_change(text)
        if event is None or event.axis not in self._pending:
            self._count("garbage")
            return None
        with self._lock:
            for i, old in enumerate(self._events):
                if old.key == event.key:
                    event = _refine(old, event)
                    if event == old:
                        return None  # re-sent unchanged: nothing new to tell
                    self._events[i] = event
                    break
            else:
                self._events.append(event)
            self._counts["events"] += 1
        self._notify(event)
        return event

    def _add_excitation(self, value: Any, time_boot_ms: Any) -> None:
        try:
            on, t_ms = float(value), int(time_boot_ms)
        except (TypeError, ValueError, OverflowError):
            self._count("garbage")
            return
        if on not in (0.0, 1.0) or t_ms < 0:
            self._count("garbage")
            return
        report = ExcitationReport(on == 1.0, t_ms / 1000.0)
        with self._lock:
            if report == self._excitation:
                return
            self._excitation = report
        self._notify(report)

    def _count(self, what: str) -> None:
        with self._lock:
            self._counts[what] += 1

    def _notify(self, update: Update) -> None:
        self._subscribers.notify(update)


def _ascii(name: Any) -> Any:
    """A NAMED_VALUE_FLOAT name as text (its bytes cut at the first NUL)."""
    if isinstance(name, bytes | bytearray):
        return bytes(name).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return name.split("\x00", 1)[0] if isinstance(name, str) else name
