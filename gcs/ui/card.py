"""The test card panel: the card's current step, its criterion, the time-to-accuracy
countdown per term, the next action waiting for the operator's confirmation, every
step's outcome; start, confirm, skip, abort.

It reads the card service's status (``gcs.card.service.CardService.status``), not the
snapshot: the card's own state machine is the source. Acting needs the tab unlocked
(``acting_as()`` of the operator controls); the confirmation of a push or a fault
is the dashboard's hold-to-confirm (a first press arms a countdown, a second press
while live confirms), as for the operator controls' own dangerous actions.

With several vehicles each flies its own card (``gcs.card.service.VehicleCards``): the
panel shows and acts on the card of the vehicle its tab looks at (``follow``), and says
which. As for the operator controls, an action goes to the card the panel last drew: one
arriving after the tab turned to another vehicle and before the panel drew that
vehicle's card is refused (nothing done), and a confirm armed for one vehicle's card is
withdrawn when the tab turns.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

from gcs.ui import format as fmt
from gcs.ui.controls import HoldToConfirm

STATE_COLORS = {"passed": "ok", "failed": "alarm", "aborted": "alarm", "skipped": "warn",
                "running": "info", "awaiting confirmation": "warn"}


def _color(state: str) -> str:
    return fmt.LEVEL_COLORS.get(STATE_COLORS.get(state, ""), "#495057")


def _duration(seconds: float | None) -> str:
    return "" if seconds is None else f"{seconds:.1f} s"


def failing_checks(step: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The running step's checks that fail now, as (name, what is seen, what would make
    it pass): the pre-flight's, from its live figures."""
    figures = step.get("figures") or {}
    return [(name, str(f.get("seen", "")), str(f["fix"])) for name, f in figures.items()
            if isinstance(f, dict) and f.get("ok") is False and f.get("fix")]


def card_html(status: dict[str, Any]) -> str:
    """The panel's text: run, current step and criterion, forecast, steps."""
    e = fmt.esc
    run = status.get("run")
    parts = []
    if run is None:
        card = status.get("default_card") or {}
        parts.append(f'<div class="gcs-card-state">No card running. Default card: '
                     f'<b>{e(card.get("name", "?"))}</b> '
                     f'({len(card.get("steps", []))} steps)</div>')
    else:
        parts.append(f'<div class="gcs-card-state">Card <b>{e(run["card"])}</b>: '
                     f'<b style="color:{_color(run["state"])}">{e(run["state"].upper())}</b>'
                     '</div>')
        step = run.get("current_step")
        if step is not None and run["state"] == "running":
            parts.append(f'<div class="gcs-card-step">Step {step["index"] + 1} of '
                         f'{len(run["steps"])}: <b>{e(step["name"])}</b> '
                         f'({e(step["state"])})<br><span class="gcs-card-criterion">'
                         f'{e(step["criterion"])}</span></div>')
            failing = failing_checks(step)
            if failing:
                parts.append(f'<div class="gcs-card-failing" style="color:{_color("failed")}">'
                             "<b>Not passing yet:</b><br>" + "<br>".join(
                                 f"{e(name)}: {e(seen)}. To pass: {e(fix)}"
                                 for name, seen, fix in failing) + "</div>")
        if run.get("awaiting_confirmation"):
            color = _color("awaiting confirmation")
            parts.append(f'<div class="gcs-card-pending" style="color:{color}">'
                         f'<b>Needs your confirmation:</b> {e(run["awaiting_confirmation"])}'
                         '</div>')
        elif run["state"] == "running":
            upcoming = [r for r in run["steps"][(run.get("current") or 0):]
                        if r.get("needs_confirmation") and r["state"] in ("pending", "running")]
            if upcoming:
                r = upcoming[0]
                parts.append(f'<div class="gcs-card-next">Next to confirm: step '
                             f'{r["index"] + 1} ({e(r["name"])})</div>')
    lines = [p for p in status.get("prediction", []) if p.get("text")]
    if lines:
        parts.append('<div class="gcs-card-forecast"><b>Time to accuracy</b><br>' + "<br>".join(
            f'<span class="gcs-card-term">{e(p["text"])}</span>' for p in lines) + "</div>")
        advice = {a for p in lines if p.get("state") == "unreachable" for a in p["advice"]}
        if advice:
            parts.append("<div>Would reach it: " + "; ".join(e(a) for a in sorted(advice))
                         + "</div>")
    if run is not None:
        rows = "".join(
            f'<tr class="gcs-card-row"><td>{r["index"] + 1}</td><td>{e(r["name"])}</td>'
            f'<td style="color:{_color(r["state"])}">{e(r["state"])}</td>'
            f'<td>{_duration(r["duration_s"])}</td>'
            f'<td>{e(r["message"][:160])}</td></tr>' for r in run["steps"])
        parts.append('<table class="gcs-card-steps" style="font-size:0.8em">'
                     "<tr><th>#</th><th>step</th><th>state</th><th>time</th><th>outcome</th>"
                     f"</tr>{rows}</table>")
    return ('<div class="gcs-card" style="font-size:0.85em;line-height:1.35">'
            + "".join(parts) + "</div>")


NO_CARDS = {"run": None, "prediction": [], "default_card": {"name": "none for this vehicle",
                                                            "steps": []}}
"""What the panel shows for a vehicle without test cards."""


class CardPanel:
    """One tab's card panel over ``cards`` (a ``CardService``: the card of the vehicle
    the tab looks at; None: that vehicle has none). ``vehicle()``: the vehicle's name in
    words (``vehicle 2 (bravo)``), or None while the station serves one."""

    def __init__(self, gui: Any, cards: Any, acting_as: Callable[[], str | None],
                 report: Callable[[bool, str], None], *, confirm: HoldToConfirm,
                 clock: Callable[[], float], order: float = 1.5,
                 vehicle: Callable[[], str | None] | None = None) -> None:
        self.cards = cards
        self._drawn = cards  # the cards the panel last drew: actions go to them
        self._vehicle = vehicle or (lambda: None)
        self._acting_as = acting_as
        self._report = report
        self._confirm = confirm
        self._clock = clock
        self._lock = threading.Lock()
        self._shown: tuple | None = None
        with gui.add_folder("Test card", order=order):
            self.text = gui.add_html(card_html(self._status(cards)))
            self.start = gui.add_button("Start default card", color="blue")
            self.confirm = gui.add_button("Confirm…", color="red", visible=False)
            self.skip = gui.add_button("Skip step", visible=False)
            self.abort = gui.add_button("Abort card", color="orange", visible=False)
        self.start.on_click(lambda _e: self.start_card())
        self.confirm.on_click(lambda _e: self.press_confirm())
        self.skip.on_click(lambda _e: self._act("skip", lambda cards, who: cards.skip(who)))
        self.abort.on_click(lambda _e: self.abort_card())

    def start_card(self) -> None:
        """Start the default card (its button)."""
        self._act("start", lambda cards, who: cards.start(who).card.name
                  and f"card started by {who}{self._on()}")

    def abort_card(self) -> None:
        """Abort the card running (its button)."""
        self._act("abort", lambda cards, who: cards.abort(who))

    @staticmethod
    def _status(cards: Any) -> dict[str, Any]:
        return NO_CARDS if cards is None else cards.status()

    def _on(self) -> str:
        words = self._vehicle()
        return "" if words is None else f" on {words}"

    def follow(self, cards: Any) -> None:
        """Show and act on ``cards`` (the tab turned to another vehicle): a confirm armed
        for the card left behind is withdrawn; the next ``show`` draws the new card."""
        with self._lock:
            self.cards = cards
            self._confirm.cancel()
            self._shown = None

    def _target(self, what: str) -> Any:
        """The cards an action goes to (those the panel last drew), or None: refused,
        and said, when there are none or the tab turned and the panel has not drawn the
        new vehicle's card yet."""
        with self._lock:
            drawn, following = self._drawn, self.cards
        if drawn is not following:
            self._report(False, fmt.turned_refusal(
                f"card {what}", getattr(drawn, "session", None),
                getattr(following, "session", None), "the card of ", "nothing was done"))
            return None
        if drawn is None:
            self._report(False, f"card {what}: {self._vehicle() or 'this vehicle'} has no "
                                "test cards")
        return drawn

    def _act(self, what: str, call: Callable[[Any, str], str]) -> None:
        who = self._acting_as()
        if who is None:
            self._report(False, f"card {what}: locked: enter the operator token first")
            return
        cards = self._target(what)
        if cards is None:
            return
        try:
            message = call(cards, who)
        except ValueError as exc:
            self._report(False, f"card {what}: {exc}")
            return
        self._report(True, message)
        self.show()

    def press_confirm(self) -> None:
        """First press: arm the countdown; a press while live: confirm."""
        who = self._acting_as()
        if who is None:
            self._report(False, "card confirm: locked: enter the operator token first")
            return
        cards = self._target("confirm")
        if cards is None:
            return
        run = cards.status().get("run") or {}
        pending = run.get("awaiting_confirmation")
        with self._lock:
            view = self._confirm.view(self._clock())
            if view.state == "idle":
                if pending is None:
                    self._report(False, "card confirm: nothing waits for a confirmation")
                    return
                self._confirm.request(pending, self._clock())
                outcome = None
            else:
                outcome = self._confirm.confirm(self._clock())
        if outcome is not None:
            if outcome.payload is None:
                self._report(False, f"card confirm: {outcome.message}")
            else:
                self._act("confirm", lambda cards, who: cards.confirm(who))
        self.show()

    def show(self, statuses: dict | None = None) -> None:
        """Refresh from the card service (the dashboard's threads, and each action).
        ``statuses``: the card's status and page by service, shared by the tabs drawn in
        one pass, so twenty tabs read a vehicle's card once, not twenty times."""
        with self._lock:
            cards = self.cards
        shared = statuses.get(id(cards)) if statuses is not None else None
        if shared is None:
            status = self._status(cards)
            shared = (status, card_html(status))
            if statuses is not None:
                statuses[id(cards)] = shared
        status, html = shared
        run = status.get("run")
        running = run is not None and run["state"] == "running"
        pending = run.get("awaiting_confirmation") if run else None
        with self._lock:
            view = self._confirm.view(self._clock())
            if pending is None and view.state != "idle":
                self._confirm.cancel()
                view = self._confirm.view(self._clock())
        if view.state == "arming":
            label = f"Confirm {view.payload}: wait {math.ceil(view.seconds_left):.0f}…"
        elif view.state == "ready":
            label = f"CONFIRM ({math.ceil(view.seconds_left):.0f} s)"
        else:
            label = "Confirm…"
        key = (html, running, pending is not None, label, view.state)
        with self._lock:
            if cards is not self.cards:
                return  # the tab turned meanwhile: the next show draws the new card
            self._drawn = cards
            if key == self._shown:
                return
            self._shown = key
        self.text.content = html
        self.start.visible = not running and cards is not None
        self.skip.visible = self.abort.visible = running
        self.confirm.visible = pending is not None
        self.confirm.label = label
        self.confirm.disabled = view.state == "arming"
