"""The session's change events, each with a life: detected, revised, cleared,
acknowledged.

Both estimators report changes: the station's own (``ChangeEvent`` s, refined in place
as motor isolation gathers evidence) and the vehicle's (CHANGE STATUSTEXTs, refined by
later texts with the same axis and onset). ``EventLog`` gives each one an id, counts
its revisions, and hands every new event and every revision to ``record`` (the
recording keeps them all, not only the first version).

A motor's loss stays active until the same source reports that motor's effectiveness
coming back (a recovery), which clears it. An operator acknowledges an event by id;
acknowledging says "seen", it clears nothing. Which kind a change is:

- ``loss``: a motor's effectiveness fell;
- ``recovery``: a motor with an active loss (from the same source) came back;
- ``gain``: a motor's effectiveness rose with no loss to come back from;
- ``change``: the model changed with no single motor to blame.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import replace

from gcs.server.state import ChangeReport

MAX_EVENTS = 500


def _kind(motor: int | None, relative_change: float | None, recovering: bool) -> str:
    if motor is None or relative_change is None:
        return "change"
    if relative_change < 0:
        return "loss"
    return "recovery" if recovering else "gain"


def describe(report: ChangeReport) -> str:
    """The event in words: ``roll: motor 2 effectiveness -29 %``, ``roll: motor 2
    recovered (+41 %)``, ``roll: model changed at t = 12.3 s, no single motor``."""
    if report.motor is None:
        return f"{report.axis}: model changed at t = {report.onset_t:.1f} s, no single motor"
    if report.relative_change is None:
        return f"{report.axis}: motor {report.motor} effectiveness changed"
    pct = f"{100 * report.relative_change:+.0f} %"
    if report.kind == "recovery":
        return f"{report.axis}: motor {report.motor} recovered ({pct})"
    return f"{report.axis}: motor {report.motor} effectiveness {pct}"


class EventLog:
    """Change events of one session (thread-safe; see the module docstring).

    ``report(source, key, axis, onset_t, motor, relative_change)`` adds or revises the
    event ``key`` of ``source`` (any hashable that stays the same across refinements)
    and returns its ``ChangeReport`` if anything changed (else None).
    """

    def __init__(self, record: Callable[[ChangeReport], None],
                 clock: Callable[[], float]) -> None:
        self._record = record
        self._clock = clock
        self._lock = threading.Lock()
        self._events: OrderedDict[int, ChangeReport] = OrderedDict()
        self._ids: dict[tuple[str, Hashable], int] = {}
        self._next_id = 1

    def report(self, source: str, key: Hashable, axis: str, onset_t: float,
               motor: int | None, relative_change: float | None) -> ChangeReport | None:
        changed: list[ChangeReport] = []
        with self._lock:
            event_id = self._ids.get((source, key))
            old = self._events.get(event_id) if event_id is not None else None
            if old is not None and (old.motor, old.relative_change) == (motor, relative_change):
                return None
            # a recovery stays one as it is refined, although the loss it cleared is
            # no longer active (read as a gain, it vanished between two polls)
            recovering = motor is not None and any(
                e.kind == "loss" and e.source == source and e.motor == motor
                and e.id != event_id and (e.active or e.cleared_by == event_id)
                for e in self._events.values())
            kind = _kind(motor, relative_change, recovering)
            if old is None:
                event_id = self._next_id
                self._next_id += 1
                self._ids[(source, key)] = event_id
                new = ChangeReport(source, axis, onset_t, motor, relative_change, "",
                                   id=event_id, kind=kind, detected_wall_s=self._clock())
            else:
                new = replace(old, motor=motor, relative_change=relative_change, kind=kind,
                              revision=old.revision + 1)
            new = replace(new, text=describe(new))
            self._events[event_id] = new
            changed.append(new)
            if kind == "recovery":
                for e in list(self._events.values()):
                    if (e.active and e.kind == "loss" and e.source == source
                            and e.motor == motor and e.id != event_id):
                        cleared = replace(e, active=False, cleared_by=event_id)
                        self._events[e.id] = cleared
                        changed.append(cleared)
            while len(self._events) > MAX_EVENTS:
                gone, _ = self._events.popitem(last=False)
                self._ids = {k: v for k, v in self._ids.items() if v != gone}
        for report in changed:
            self._record(report)
        return new

    def acknowledge(self, event_id: int, who: str) -> ChangeReport:
        """Mark an event seen by ``who`` (KeyError for an unknown id)."""
        with self._lock:
            event = self._events[event_id]
            if event.acknowledged_by is None:
                event = replace(event, acknowledged_by=who)
                self._events[event_id] = event
            else:
                return event
        self._record(event)
        return event

    def events(self) -> tuple[ChangeReport, ...]:
        """Every event kept, oldest first, each at its latest revision."""
        with self._lock:
            return tuple(self._events.values())
