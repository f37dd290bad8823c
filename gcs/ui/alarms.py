"""The alarm list: every change event with its life, and acknowledgement.

One row per change event (``gcs.server.state.ChangeReport``): when it was detected
(the station's wall clock) and when the change began (vehicle time), which estimator
saw it (``station`` or ``onboard``), the axis, the motor, the change, its kind
(``loss``, ``recovery``, ``gain``, ``change``) and its state: ``active`` (red until
acknowledged), ``acknowledged`` (by whom: still in force, seen: amber), ``cleared`` (by
which later event, e.g. the motor's recovery: grey). A recovery is good news, not an
alarm: its row is blue information (``recovered``), it needs no acknowledgement and the
strip does not count it (``event_level``, ``is_alarm``: one rule for the list, the
strip and the REST API). Rows are newest first and keep their place when their state
changes (an acknowledge does not reorder the list); every unacknowledged alarm is
listed, and at most ``MAX_ROWS`` in all (the rest counted).

Under the list, the axes whose changes the list may not name (``watch_notes``): an
axis the station cannot use, or whose motor terms are poorly determined, would see a
motor's change there go unnamed, so the list says so instead of staying silent.

Acknowledging is an operator action: it needs this tab unlocked (the token), goes
through ``session.acknowledge_event(id, who)`` (recorded with who did it) and clears
nothing.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from gcs.ui import format as fmt
from gcs.ui.verdicts import style_of

MAX_ROWS = 12
STATE_LEVEL = {"active": "alarm", "acknowledged": "warn", "cleared": "off",
               "recovered": "info"}


def is_alarm(event: Any) -> bool:
    """Whether ``event`` is an alarm (a recovery is information)."""
    return event.kind != "recovery"


def event_state(event: Any) -> str:
    """``active``, ``acknowledged``, ``cleared``, or ``recovered`` for a recovery."""
    return "recovered" if not is_alarm(event) else event.state


def event_level(event: Any) -> str:
    """The level (``format.LEVELS``) an event is shown at, on every surface."""
    return STATE_LEVEL.get(event_state(event), "off")


def alarm_counts(events: Iterable[Any]) -> tuple[int, int, int]:
    """(alarms in force, of which not acknowledged, recoveries): a cleared loss is not
    in force, an acknowledged one is not new, a recovery is not an alarm."""
    events = list(events)
    force = [e for e in events if is_alarm(e) and e.state != "cleared"]
    return (len(force), sum(1 for e in force if e.state == "active"),
            sum(1 for e in events if not is_alarm(e)))


@dataclass(frozen=True)
class AlarmRow:
    id: int
    wall: str
    vehicle_t: str
    source: str
    axis: str
    motor: str
    change: str
    kind: str
    state: str
    state_text: str
    text: str


def alarm_row(event: Any) -> AlarmRow:
    state = event_state(event)
    if state == "recovered":
        state_text = "recovered (information)"
    elif state == "acknowledged":
        state_text = f"acknowledged by {event.acknowledged_by}"
    elif state == "cleared":
        state_text = "cleared" + (f" by #{event.cleared_by}" if event.cleared_by else "")
        if event.acknowledged_by:
            state_text += f" (ack. {event.acknowledged_by})"
    else:
        state_text = "ACTIVE"
    return AlarmRow(
        id=int(event.id), wall=fmt.wall_clock(event.detected_wall_s),
        vehicle_t=fmt.vehicle_time(event.onset_t, 2), source=event.source, axis=event.axis,
        motor="—" if event.motor is None else str(event.motor),
        change=fmt.percent(event.relative_change), kind=event.kind, state=state,
        state_text=state_text, text=event.text)


def alarm_rows(events: Iterable[Any], limit: int = MAX_ROWS) -> tuple[list[AlarmRow], int]:
    """The rows to list, newest first (a row keeps its place as its state changes),
    and how many more were left out (never an unacknowledged alarm)."""
    ordered = sorted(events, key=lambda e: -e.id)
    keep = max(limit, 0)
    shown = [e for k, e in enumerate(ordered) if k < keep or e.state == "active" and is_alarm(e)]
    return [alarm_row(e) for e in shown], len(ordered) - len(shown)


def unacknowledged(events: Iterable[Any]) -> list[Any]:
    """Alarms in force nobody has acknowledged yet, newest first (not recoveries)."""
    return sorted((e for e in events if e.state == "active" and is_alarm(e)),
                  key=lambda e: -(e.detected_wall_s or 0.0))


def watch_notes(model: Any, verdicts: Callable[[str], Any]) -> list[str]:
    """Per axis whose motor changes the station may not name: why (``verdicts(axis)``:
    the station's verdict on it)."""
    notes = []
    for axis_model in model.axes:
        verdict = verdicts(axis_model.axis)
        if verdict is None:
            continue
        style = style_of(verdict)
        motor = [p for p in axis_model.motor_parameters if p in verdict.poorly_determined]
        if not style.usable:
            notes.append(f"{axis_model.axis}: {style.word}: a motor's change there is not "
                         "judged until the estimates are usable")
        elif motor:
            terms = ", ".join(f"{p} ±{100 * verdict.poorly_determined[p]:.0f} %"
                              if verdict.poorly_determined[p] < 1e6 else f"{p} ±∞"
                              for p in motor)
            notes.append(f"{axis_model.axis}: motor terms poorly determined ({terms} at "
                         "2σ): a change of these may go unnamed")
    return notes


def alarms_html(rows: Sequence[AlarmRow], more: int = 0, notes: Sequence[str] = ()) -> str:
    """The list as a compact HTML table (its columns fit the control panel: the vehicle
    time and the full text are on hover), with ``notes`` (``watch_notes``) under it."""
    foot = "".join(f'<div class="gcs-alarm-watch" style="color:{fmt.LEVEL_COLORS["warn"]}">'
                   f"{fmt.esc(n)}</div>" for n in notes)
    if not rows:
        return ('<div class="gcs-alarms" style="font-size:0.72em"><div style="color:#868e96">'
                f"no change alarms</div>{foot}</div>")
    head = ("<tr>" + "".join(f'<th style="text-align:left;padding:0 4px 0 0">{h}</th>' for h in
                             ("#", "time", "src", "axis", "m", "change", "kind",
                              "state")) + "</tr>")
    body = []
    for r in rows:
        color = fmt.LEVEL_COLORS[STATE_LEVEL.get(r.state, "off")]
        weight = "700" if r.state == "active" else "400"
        cells = (f"#{r.id}", r.wall, r.source, r.axis, r.motor, r.change, r.kind)
        body.append(f'<tr class="gcs-alarm gcs-alarm-{r.state}" data-id="{r.id}" '
                    f'title="{fmt.esc(r.text)}; change began at t = {fmt.esc(r.vehicle_t)}" '
                    f'style="color:{color};font-weight:{weight}">'
                    + "".join(f'<td style="padding:0 4px 0 0;white-space:nowrap">{fmt.esc(c)}'
                              "</td>" for c in cells)
                    + '<td class="gcs-alarm-state" style="white-space:normal;'
                      f'overflow-wrap:anywhere">{fmt.esc(r.state_text)}</td></tr>')
    tail = (f'<div style="color:#868e96">{more} older alarms not listed (all are in the '
            "session's events)</div>" if more else "")
    return ('<div class="gcs-alarms" style="font-size:0.72em">'
            '<table style="border-collapse:collapse;width:100%">'
            + head + "".join(body) + "</table>" + tail + foot + "</div>")


def choice_label(event: Any) -> str:
    return f"#{event.id} {event.text} ({event.source})"


class AlarmPanel:
    """One browser tab's alarm list and acknowledge controls.

    ``who()`` is the operator this tab acts as, or None while it is locked;
    ``report(ok, text)`` shows an action's outcome to the operator.

    With several vehicles an acknowledgement goes to the vehicle whose list the panel
    last drew (event ids are each vehicle's own: #3 of vehicle 1 is not #3 of vehicle
    2). viser hands a click to its thread pool, so one made on vehicle 1's list can
    arrive after the tab turned to vehicle 2: before vehicle 2's list is drawn it is
    refused, naming both; a list of the vehicle the tab has left is never drawn.
    """

    NONE = "(no unacknowledged alarm)"

    def __init__(self, gui: Any, session: Any, who: Callable[[], str | None],
                 report: Callable[[bool, str], None], order: float = 5.0) -> None:
        self.session = session  # the vehicle followed
        self._drawn = session  # the vehicle whose list is on screen (and in _choices)
        self._who = who
        self._report = report
        self._lock = threading.Lock()
        self._shown_html: str | None = None
        self._choices: dict[str, int] = {}
        with gui.add_folder("Alarms", order=order):
            self.table = gui.add_html(alarms_html([]))
            self.choice = gui.add_dropdown("Alarm", (self.NONE,), initial_value=self.NONE)
            self.acknowledge = gui.add_button("Acknowledge", color="yellow")
            self.acknowledge_all = gui.add_button("Acknowledge all active")
        self.acknowledge.on_click(lambda _e: self.acknowledge_selected())
        self.acknowledge_all.on_click(lambda _e: self.acknowledge_every())

    def follow(self, session: Any) -> None:
        """Acknowledge on ``session`` once its list is drawn (the tab looks at another
        vehicle): the next ``show`` of its events draws it."""
        with self._lock:
            self.session = session
            self._shown_html = None

    def show(self, events: Sequence[Any], table_html: str, session: Any = None) -> None:
        """Refresh from the snapshot's events (``table_html`` made once for all tabs) of
        ``session`` (default the vehicle followed): one of a vehicle the panel no
        longer follows is not drawn."""
        with self._lock:
            if session is None:
                session = self.session
            elif session is not self.session:
                return  # the tab turned meanwhile: the next show draws the new list
        if table_html != self._shown_html:
            self.table.content = table_html
            self._shown_html = table_html
        pending = unacknowledged(events)
        choices = {choice_label(e): e.id for e in pending}
        with self._lock:
            if choices == self._choices and session is self._drawn:
                return
            self._choices, self._drawn = choices, session
        options = tuple(choices) or (self.NONE,)
        current = self.choice.value
        self.choice.options = options
        self.choice.value = current if current in choices else options[0]

    def _drawn_list(self, action: str) -> tuple[Any, dict[str, int]] | None:
        """The vehicle whose list is on screen and its choices; None (refused, and said)
        when the tab turned to another vehicle and has not drawn its list yet."""
        with self._lock:
            drawn, following, choices = self._drawn, self.session, dict(self._choices)
        if drawn is not following:
            self._report(False, fmt.turned_refusal(action, drawn, following,
                                                   "the alarms of ",
                                                   "nothing was acknowledged"))
            return None
        return drawn, choices

    def acknowledge_selected(self) -> None:
        drawn = self._drawn_list("acknowledge")
        if drawn is None:
            return
        session, choices = drawn
        event_id = choices.get(str(self.choice.value))
        if event_id is None:
            self._report(False, "acknowledge: no unacknowledged alarm selected")
            return
        self._acknowledge([event_id], session)

    def acknowledge_every(self) -> None:
        drawn = self._drawn_list("acknowledge all")
        if drawn is None:
            return
        session, choices = drawn
        if not choices:
            self._report(False, "acknowledge: no unacknowledged alarm")
            return
        self._acknowledge(list(choices.values()), session)

    def _acknowledge(self, ids: Sequence[int], session: Any) -> None:
        who = self._who()
        if who is None:
            self._report(False, "locked: enter the operator token to acknowledge alarms")
            return
        done, failed = [], []
        for event_id in ids:
            try:
                result = session.acknowledge_event(event_id, who)
            except Exception as exc:  # a session bug must not kill the panel
                failed.append(f"#{event_id}: {exc}")
                continue
            (done if result.ok else failed).append(
                f"#{event_id}" if result.ok else f"#{event_id}: {result.message}")
        if done:
            self._report(not failed, "acknowledged " + ", ".join(done)
                         + (f"; refused {', '.join(failed)}" if failed else ""))
        else:
            self._report(False, "acknowledge refused: " + "; ".join(failed))
