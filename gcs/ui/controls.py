"""The operator's controls, per browser tab: the token gate, toggles that show the
vehicle's state, and hold-to-confirm for the dangerous actions.

Token gate (``TokenGate``, one per dashboard, shared by its tabs): a tab's controls
stay locked until it unlocks with the operator token, or any operator's token of the
users file (field + "Unlock"; its actions are then on record by that person's name).
A viewer's token does not unlock and is not counted as a guess; a tab a viewer opened
from the network says so ("VIEWING as anna (viewer)"). A wrong token
says so with the count of tries left, and goes on the operator log; the lockout is the
REST API's (``gcs.server.http_guard.GuardLimits``: 5 wrong tries within 60 s lock every
tab out for 30 s, twice as long each time after), through a ``FailureLimiter`` the
station shares with the REST server, with the time left shown. The token field is
masked: viser's text input has no password mode (viser 1.1: ``add_text`` takes label,
value, multiline, disabled, visible, hint), so the panel's own HTML carries a style
that draws the field's characters as dots (``-webkit-text-security: disc``, Chromium
and WebKit), and the field is cleared after every try in any browser. Every callback
re-checks the lock: a disabled control is only a display, viser does not refuse
events from it.

Toggles: "Excitation" and "Adaptive NDI" are checkboxes that show the vehicle's
``EXC_ENABLE`` / ``FTR_ADAPT`` as the station last read them (``Snapshot.vehicle``),
not what was last clicked: a click asks the vehicle, and the box follows the
vehicle's answer.

What the vehicle offers: an action the vehicle lacks (``Snapshot.vehicle.actions``:
no NDI to push into on ArduPilot, no multisine of ours on PX4...) stays disabled even
when unlocked, and the panel says why under "Not on this vehicle".

Hold-to-confirm (``HoldToConfirm``) for a fault, a push and adaptive mode on. viser's
widgets report clicks, not a held button, so "hold" is a second, deliberate press:
the first press shows what will happen and arms a countdown (``arm_s``, 3-2-1, the
Confirm button disabled and counting); then Confirm is live for ``window_s``, its
label counting down; a press then sends, a press during the countdown is refused (a
double-click never confirms), and after the window it lapses (``TIMED OUT``: nothing
was sent; on the operator log). Cancel withdraws. Confirm and Cancel sit above what
they confirm (a push plan's table is long), so the button is on screen while it is live.

Words: an outcome says what happened (``motor 2 cut to 70 %: the vehicle confirmed``),
``REFUSED`` only when something refused, ``TIMED OUT`` when nobody confirmed in time; a
new request clears the last outcome, so an old word never sits under a live Confirm.
Several vehicles (``several``, set by the dashboard while the station serves more than
one): the panel acts on the vehicle its tab looks at (``follow``), named above the
controls; a confirm names it too, and carries the session it was offered for: confirming
it after the tab turned to another vehicle is refused (nothing sent, on the offered
vehicle's operator log), so an action never lands on a vehicle the operator is not
looking at. viser runs callbacks on a thread pool, so a click made while the panel showed
one vehicle may be handled after the tab's turn to another: every action (the toggles,
clear fault, and the requests that open a confirm) goes to the vehicle whose state the
panel last drew (``show``, with its "Acting on vehicle N"), and one arriving after the
panel followed another vehicle but before it drew that vehicle is refused, naming both
(nothing sent; on the operator log of the vehicle the click was meant for).

No control carries a hover hint: a tooltip opens over the control above it (it covered
"Lock controls"); what the boxes mean is written beside them.
"""

from __future__ import annotations

import asyncio
import hmac
import math
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from gcs.contract import parameters as P
from gcs.server.http_guard import FailureLimiter, GuardLimits
from gcs.server.state import Refusal
from gcs.server.users import OPERATOR, Credentials, Person
from gcs.ui import format as fmt

MOTORS = (1, 2, 3, 4)
SOURCES = ("station", "onboard")


def on_client_value(handle: Any, callback: Callable[[Any, Any], None]) -> None:
    """``callback(event, value)`` on a worker thread for each change a client makes to
    ``handle``, ``value`` being what the client sent. viser stores a client's value, then
    queues plain callbacks on its thread pool: by the time one runs the dashboard may have
    set the widget again from a snapshot, and reading ``handle.value`` there would act on
    the dashboard's value, not the operator's. An async callback runs in the message's own
    handler right after the value is stored, so it reads the operator's, and hands the
    work to a thread (never awaited: an action may wait seconds for the vehicle, and the
    tab's other messages must not wait behind it)."""

    def told(done: Any) -> None:
        if done.exception() is not None:  # as viser's own pool says it: never silent
            traceback.print_exception(done.exception())

    async def read_then_hand_off(event: Any) -> None:
        value = event.target.value
        asyncio.get_running_loop().run_in_executor(
            None, callback, event, value).add_done_callback(told)

    handle.on_update(read_then_hand_off)


def token_matches(entered: str, token: str) -> bool:
    """Whether ``entered`` is the operator token (constant-time; an empty token never
    matches)."""
    if not token or not isinstance(entered, str):
        return False
    return hmac.compare_digest(entered.encode("utf-8"), token.encode("utf-8"))


# -- the token gate (pure, clock passed in) ---------------------------------------------
@dataclass(frozen=True)
class GateAnswer:
    ok: bool
    message: str
    locked_out_s: float | None = None
    person: Person | None = None  # whose operator token unlocked (ok only)


class TokenGate:
    """Checks tokens, counts wrong ones, locks out after too many (module docstring).

    ``token``: the operator token, or the station's ``Credentials`` (any operator's
    token unlocks; a viewer's is refused without counting as a guess). ``limiter``: the
    station's wrong-token lockout, shared with the REST API (else one of ``limits``, on
    the clock that ``check`` is given); the dashboard's loopback tabs count as one
    client, ``key``; a tab from the network counts as its address (``check``'s key)."""

    def __init__(self, token: str | Credentials, limiter: FailureLimiter | None = None, *,
                 limits: GuardLimits | None = None, key: str = "dashboard") -> None:
        if isinstance(token, str):
            if not token:
                raise ValueError("the dashboard needs a non-empty operator token")
            self._token = token
            self.credentials = None
        else:
            self._token = ""
            self.credentials = token
        self._now = 0.0
        self.limiter = limiter if limiter is not None else FailureLimiter(
            limits, clock=lambda: self._now)
        self.limits = self.limiter.limits
        self.key = key
        self._lock = threading.Lock()

    @property
    def max_tries(self) -> int:
        return self.limits.failures

    def locked_out(self, now: float, key: str | None = None) -> float | None:
        """Seconds of lockout left (None: not locked out)."""
        with self._lock:
            self._now = now
            left = self.limiter.retry_after_s(key or self.key)
        return left if left > 0 else None

    def _whose(self, entered: str) -> Person | None:
        if self.credentials is not None:
            return self.credentials.identify(entered)
        return Person(None, OPERATOR) if token_matches(entered, self._token) else None

    def check(self, entered: str, now: float, key: str | None = None) -> GateAnswer:
        key = key or self.key
        with self._lock:
            self._now = now
            left = self.limiter.retry_after_s(key)
            if left > 0:
                return GateAnswer(False, f"too many wrong tokens: locked out, try again in "
                                         f"{math.ceil(left):.0f} s", left)
            if not entered:
                return GateAnswer(False, "enter the operator token, then press Unlock")
            person = self._whose(entered)
            if person is not None and not person.can_act:  # not a guess: not counted
                return GateAnswer(False, f"{person.describe()} opens the views, not the "
                                         "controls: they need an operator token")
            if person is not None:
                self.limiter.succeeded(key)
                return GateAnswer(True, "unlocked", person=person)
            lock_s = self.limiter.failed(key)
            if lock_s:
                return GateAnswer(False, f"wrong token: {self.max_tries} wrong tries, locked "
                                         f"out for {lock_s:.0f} s", lock_s)
            tries = self.limiter.failures(key)
            return GateAnswer(False, f"wrong token ({tries} of {self.max_tries} tries within "
                                     f"{self.limits.window_s:.0f} s; then locked out for "
                                     f"{self.limits.lock_s:.0f} s)")


# -- hold-to-confirm (pure, clock passed in) ---------------------------------------------
@dataclass(frozen=True)
class ConfirmView:
    """What the confirm area shows: ``state`` idle / arming / ready, what for, the
    seconds left in that state, and the bar's fill (0..1)."""

    state: str
    payload: Any
    seconds_left: float
    fill: float


@dataclass(frozen=True)
class ConfirmOutcome:
    payload: Any
    message: str


class HoldToConfirm:
    """idle -> (request) arming -> after ``arm_s`` ready -> (confirm) idle with the
    payload; ready -> after ``window_s`` idle (lapsed); any -> (cancel) idle. A
    confirm while arming is refused and changes nothing."""

    def __init__(self, arm_s: float = 3.0, window_s: float = 10.0) -> None:
        if not arm_s >= 0 or not window_s > 0:
            raise ValueError("arm_s >= 0 and window_s > 0")
        self.arm_s = float(arm_s)
        self.window_s = float(window_s)
        self._payload: Any = None
        self._since = -math.inf
        self.lapsed: Any = None
        """The payload of the last request that lapsed unconfirmed (taken by ``take_lapsed``)."""

    def request(self, payload: Any, now: float) -> None:
        if payload is None:
            raise ValueError("a confirmation needs a payload")
        self._payload = payload
        self._since = now
        self.lapsed = None

    def view(self, now: float) -> ConfirmView:
        if self._payload is None:
            return ConfirmView("idle", None, 0.0, 0.0)
        elapsed = now - self._since
        if elapsed < self.arm_s:
            return ConfirmView("arming", self._payload, self.arm_s - elapsed,
                               elapsed / self.arm_s if self.arm_s else 1.0)
        left = self.arm_s + self.window_s - elapsed
        if left <= 0:
            self.lapsed, self._payload = self._payload, None
            return ConfirmView("idle", None, 0.0, 0.0)
        return ConfirmView("ready", self._payload, left, left / self.window_s)

    def confirm(self, now: float) -> ConfirmOutcome:
        v = self.view(now)
        if v.state == "arming":
            return ConfirmOutcome(None, f"not yet: hold on, Confirm is live in "
                                        f"{math.ceil(v.seconds_left):.0f} s")
        if v.state == "idle":
            return ConfirmOutcome(None, "nothing to confirm (cancelled or timed out)")
        self._payload = None
        return ConfirmOutcome(v.payload, "confirmed")

    def cancel(self) -> Any:
        """Withdraw; returns what was pending (None if nothing)."""
        payload, self._payload = self._payload, None
        return payload

    def take_lapsed(self) -> Any:
        lapsed, self.lapsed = self.lapsed, None
        return lapsed


# -- words -------------------------------------------------------------------------------
def plan_table(rows: Any) -> str:
    """Markdown table of a push plan's rows (``PlanRow``): now, after ± 2σ, change, and
    whether the row is sent (left out: why)."""
    lines = ["| parameter | now | after push ± 2σ | change | sent |", "|---|---|---|---|---|"]
    for r in rows:
        before = "?" if r.before is None else fmt.value(r.before)
        change = fmt.percent(r.relative_change, 1)
        sent = "yes" if r.included else "no: " + ", ".join(r.flags)
        lines.append(f"| {r.name} | {before} | {fmt.pm(r.after, r.sigma)} | {change} | {sent} |")
    return "\n".join(lines)


def readback_table(readback: Any) -> str:
    """Markdown table of a push's read-back: expected, read, match, in the plan's order."""
    lines = ["| parameter | expected | read back | match |", "|---|---|---|---|"]
    for row in readback:
        read = row.get("read")
        match = "yes" if row.get("match") else "**NO**"
        lines.append(f"| {row.get('name')} | {fmt.value(row.get('expected'), 6)} | "
                     f"{fmt.value(read, 6) if read is not None else 'no answer'} | {match} |")
    return "\n".join(lines)


@dataclass(frozen=True)
class _Pending:
    action: str  # "fault" | "push" | "adaptive"
    arg: Any
    what: str  # in words, for the confirm button
    session: Any = None  # the vehicle's session it was offered for


def _flag_label(name: str, param: str, value: bool | None) -> str:
    """The toggle's label (``?`` while the vehicle's ``param`` is not known)."""
    return f"{name} ?" if value is None else name


TOKEN_MASK_HTML = (
    '<span class="gcs-token-mask"></span><style>'
    "div:has(> .gcs-token-mask) + div input{-webkit-text-security:disc;"
    "text-security:disc;font-family:monospace}</style>")
"""Draws the token field's characters as dots (the field follows this element)."""


class OperatorControls:
    """One browser tab's operator controls (module docstring)."""

    def __init__(self, gui: Any, session: Any, who: str, gate: TokenGate, *,
                 clock: Callable[[], float] = time.monotonic,
                 confirm: HoldToConfirm | None = None,
                 notify: Callable[[str, str], None] | None = None,
                 order: float = 1.0, gate_key: str | None = None,
                 who_for: Callable[[Person | None], str] | None = None,
                 viewer: Person | None = None) -> None:
        self.session = session
        self.who = who
        self._who_locked = who
        self._who_for = who_for  # who acts once a person's token unlocked the tab
        self._gate_key = gate_key  # the lockout's client: this tab's address
        self._locked_text = (
            f"**VIEWING** as {fmt.esc(viewer.describe())}: the controls need an operator "
            "token." if viewer is not None and not viewer.can_act
            else "**LOCKED**: enter the operator token.")
        self.gate = gate
        self._clock = clock
        self._notify = notify
        self._lock = threading.Lock()
        self._unlocked = False
        self._busy: str | None = None
        self._confirm = confirm or HoldToConfirm()
        self._vehicle: Any = None
        # the session whose state the panel last drew (``show``); its tab shows it at once
        self._shown_session: Any = session
        self._fault_scale = P.default(P.FAIL_MOT_SCALE)
        self._fault_note: str | None = None
        self._fault_motor: int | None = None
        self._shown_confirm: tuple | None = None
        self._offered: dict[str, dict] = {}  # action -> {"available", "reason"}
        self.several = False  # the station serves several vehicles: name it in confirms

        with gui.add_folder("Operator", order=order):
            # which vehicle every action here goes to (the one this tab looks at)
            self.vehicle_text = gui.add_markdown("", visible=False)
            self._vehicle_label = ""
            self.lock_text = gui.add_markdown(self._locked_text)
            gui.add_html(TOKEN_MASK_HTML)
            self.token = gui.add_text("Operator token", "")
            self.unlock = gui.add_button("Unlock", color="blue")
            self.gate_text = gui.add_html("")
            self.lock_button = gui.add_button("Lock controls", visible=False)
            self.boxes_note = gui.add_html(
                '<div style="font-size:0.75em;color:#495057">The boxes show the vehicle\'s '
                "EXC_ENABLE and FTR_ADAPT; a click asks the vehicle (adaptive on needs a "
                "confirm).</div>")
            self.excitation = gui.add_checkbox(
                _flag_label("Excitation", P.EXC_ENABLE, None), False, disabled=True)
            self.adaptive = gui.add_checkbox(
                _flag_label("Adaptive NDI", P.FTR_ADAPT, None), False, disabled=True)
            self.fault_motor = gui.add_dropdown("Fault motor", tuple(str(m) for m in MOTORS),
                                                initial_value="1", disabled=True)
            self.fault = gui.add_button("Inject fault…", color="orange", disabled=True)
            self.clear = gui.add_button("Clear fault", disabled=True)
            self.push_source = gui.add_dropdown("Push source", SOURCES,
                                                initial_value="station", disabled=True)
            self.review_push = gui.add_button("Review push…", disabled=True)
            self.countdown = gui.add_progress_bar(0.0, visible=False, color="orange")
            self.confirm_button = gui.add_button("Confirm", color="red", visible=False,
                                                 disabled=True)
            self.cancel = gui.add_button("Cancel", visible=False, disabled=True)
            self.prompt = gui.add_markdown("", visible=False)
            self.result = gui.add_markdown("")
            self.not_offered = gui.add_markdown("", visible=False)
        self.controls = (self.excitation, self.adaptive, self.fault_motor, self.fault,
                         self.clear, self.push_source, self.review_push, self.cancel)
        self._action_of = {id(self.excitation): "excitation", id(self.adaptive): "adaptive",
                           id(self.fault_motor): "fault", id(self.fault): "fault",
                           id(self.clear): "fault", id(self.push_source): "push",
                           id(self.review_push): "push"}

        self.unlock.on_click(lambda _e: self.enter_token(str(self.token.value)))
        self.lock_button.on_click(lambda _e: self.lock())
        on_client_value(self.excitation, self._excitation_clicked)
        on_client_value(self.adaptive, self._adaptive_clicked)
        self.fault.on_click(lambda _e: self.request_fault(int(self.fault_motor.value)))
        self.clear.on_click(lambda _e: self.clear_fault())
        self.review_push.on_click(lambda _e: self.request_push(str(self.push_source.value)))
        self.confirm_button.on_click(lambda _e: self.confirm_pending())
        self.cancel.on_click(lambda _e: self.cancel_pending())

    # -- the token gate ----------------------------------------------------------------
    @property
    def unlocked(self) -> bool:
        with self._lock:
            return self._unlocked

    def acting_as(self) -> str | None:
        """Who this tab acts as, or None while locked."""
        return self.who if self.unlocked else None

    def enter_token(self, entered: str) -> bool:
        """Try ``entered``: unlock, or say why not (a wrong token, a lockout)."""
        answer = self.gate.check(entered, self._clock(), self._gate_key)
        self.token.value = ""  # never leave a token on screen
        if not answer.ok and entered:
            note = getattr(self.session, "note_operator", None)
            if note is not None:
                try:
                    note(self.who, "operator token", answer.message)
                except Exception:  # the log failed: the refusal stands
                    pass
        if not answer.ok:
            self.gate_text.content = (
                f'<b class="gcs-gate-refused" style="color:{fmt.LEVEL_COLORS["alarm"]}">'
                f"{fmt.esc(answer.message)}</b>")
            return False
        with self._lock:
            if self._who_for is not None:
                self.who = self._who_for(answer.person)
            self._unlocked = True
            self._set_enabled(True)
            self.lock_text.content = f"**UNLOCKED**: actions are recorded as `{self.who}`."
            self.token.visible = False
            self.unlock.visible = False
            self.gate_text.content = ""
            self.lock_button.visible = True
        return True

    def lock(self) -> None:
        with self._lock:
            self._unlocked = False
            self._confirm.cancel()
            self._set_enabled(False)
            self.who = self._who_locked
            self.lock_text.content = self._locked_text
            self.token.visible = True
            self.unlock.visible = True
            self.lock_button.visible = False
        self._show_confirm(force=True)

    def _set_enabled(self, on: bool) -> None:
        """Controls live when unlocked, except the actions the vehicle lacks."""
        for handle in self.controls:
            action = self._action_of.get(id(handle))
            offered = action is None or self._offered.get(action, {}).get("available", True)
            want = not (on and offered)
            if handle.disabled != want:
                handle.disabled = want

    def _check_unlocked(self) -> bool:
        if self.unlocked:
            return True
        self._show_result(False, "locked: enter the operator token first")
        return False

    # -- which vehicle -------------------------------------------------------------------
    def follow(self, session: Any) -> None:
        """Act on ``session`` from now on (the tab turned to another vehicle). A confirm
        still open stays on screen and is refused if pressed (``confirm_pending``)."""
        with self._lock:
            self.session = session
            self._offered = {}  # the next snapshot says what this vehicle offers
            self._vehicle = None
        self._vehicle_label = ""

    def _target(self, action: str) -> Any:
        """The session an action goes to: the one whose state the panel last drew. None
        (refused: said here, naming both vehicles, and on the log of the one shown) when
        the panel has followed another vehicle and not drawn it yet."""
        with self._lock:
            shown, following = self._shown_session, self.session
        if shown is following:
            return shown
        now = self.vehicle_words(following) or "another vehicle"
        text = fmt.turned_refusal(action, shown, following,
                                  outcome="nothing was sent (ask again on the vehicle you mean)")
        self._show_result(False, text)
        note = getattr(shown, "note_operator", None)
        if note is not None:
            try:
                note(self.who, action, text, {"turned_to": now}, Refusal.INVALID)
            except Exception:  # the log failed: the refusal stands
                pass
        return None

    def vehicle_words(self, session: Any = None) -> str | None:
        """``vehicle 2 (bravo)``: the vehicle of ``session`` (default this panel's), or
        None for a session that cannot say."""
        return fmt.vehicle_words(session if session is not None else self.session)

    # -- the vehicle's state in, at each snapshot ----------------------------------------
    def show(self, snap: Any, session: Any = None) -> None:
        """Toggles and labels from the vehicle's state, and which vehicle it is: ``snap``
        of ``session`` (default the one followed); a snapshot of a vehicle the panel no
        longer follows is not drawn. Actions go to the session drawn (``_target``)."""
        with self._lock:
            following = self.session
        if session is None:
            session = following
        if session is not following:
            return  # the tab turned to another vehicle meanwhile
        identity = getattr(session, "identity", None)
        if callable(identity):
            which = identity()
            label = f"Acting on **vehicle {which['sysid']}**" + (
                f" ({fmt.esc(which['name'])})" if which.get("name") else "")
            if label != self._vehicle_label:
                self._vehicle_label = self.vehicle_text.content = label
                self.vehicle_text.visible = True
        vehicle = snap.vehicle
        self._fault_scale = P.value_or_default(snap.params, P.FAIL_MOT_SCALE)
        offered = dict(getattr(vehicle, "actions", None) or {})
        with self._lock:
            busy = self._busy
            self._vehicle = vehicle
            foreign = getattr(vehicle, "autopilot", None) not in (None, "contract")
            self._fault_note = getattr(vehicle, "fault_note", None) if foreign else None
            if offered != self._offered:
                self._offered = offered
                self._set_enabled(self._unlocked)
                lacking = [(a, o.get("reason", "")) for a, o in offered.items()
                           if not o.get("available", True)]
                self.not_offered.content = "**Not on this vehicle**\n\n" + "\n".join(
                    f"- *{fmt.esc(a)}*: {fmt.esc(why)}" for a, why in lacking)
                self.not_offered.visible = bool(lacking)
        if busy != "excitation":
            self._set_box(self.excitation, vehicle.excitation,
                          _flag_label("Excitation", P.EXC_ENABLE, vehicle.excitation))
        if busy != "adaptive":
            self._set_box(self.adaptive, vehicle.adaptive,
                          _flag_label("Adaptive NDI", P.FTR_ADAPT, vehicle.adaptive))
        faults = tuple(vehicle.injected_faults)
        label = ("Clear fault (motor " + ", ".join(map(str, faults)) + ")") if faults \
            else "Clear fault"
        if self.clear.label != label:
            self.clear.label = label
        with self._lock:
            if self.session is session:  # drawn: actions go to it from now on
                self._shown_session = session

    @staticmethod
    def _set_box(box: Any, value: bool | None, label: str) -> None:
        want = bool(value)
        if box.value != want:
            box.value = want  # server-side: its callback sees no client and ignores it
        if box.label != label:
            box.label = label

    def _vehicle_flag(self, name: str) -> bool:
        with self._lock:
            vehicle = self._vehicle
        return bool(getattr(vehicle, name, None)) if vehicle is not None else False

    def _excitation_clicked(self, event: Any, value: Any = None) -> None:
        """A click on the box; ``value``: what the client sent (``on_client_value``)."""
        if event.client is None:
            return  # the dashboard set it from the vehicle's state
        wanted = bool(self.excitation.value if value is None else value)
        session = self._target("excitation") if self._check_unlocked() else None
        if session is None:
            self.excitation.value = self._vehicle_flag("excitation")
            return
        result = self._run("excitation", lambda: session.set_excitation(wanted, self.who))
        if result is None or not result.ok:  # refused: back to what the vehicle has
            self.excitation.value = self._vehicle_flag("excitation")

    def _adaptive_clicked(self, event: Any, value: Any = None) -> None:
        if event.client is None:
            return
        wanted = bool(self.adaptive.value if value is None else value)
        self.adaptive.value = self._vehicle_flag("adaptive")
        if not self._check_unlocked():
            return
        if wanted:
            self.request_adaptive()
        else:
            self.set_adaptive_off()

    # -- actions -------------------------------------------------------------------------
    def set_excitation(self, on: bool) -> None:
        session = self._target("excitation") if self._check_unlocked() else None
        if session is not None:
            self._run("excitation", lambda: session.set_excitation(on, self.who))

    def clear_fault(self) -> None:
        session = self._target("clear fault") if self._check_unlocked() else None
        if session is not None:
            self._run("clear fault", lambda: session.clear_fault(self.who))

    def set_adaptive_off(self) -> None:
        session = self._target("adaptive") if self._check_unlocked() else None
        if session is not None:
            self._run("adaptive", lambda: session.set_adaptive(False, self.who))

    def request_fault(self, motor: int) -> None:
        if motor not in MOTORS:
            self._show_result(False, f"motor must be 1..4, got {motor!r}")
            return
        what = (f"**Fault on motor {motor}?** {self._fault_note}." if self._fault_note else
                f"**Cut motor {motor} to {100 * self._fault_scale:.0f} % of its "
                "effectiveness?**")
        self._ask(_Pending("fault", motor, f"cut motor {motor}"),
                  f"{what} The vehicle flies with the fault until it is cleared.")

    def request_adaptive(self) -> None:
        self._ask(_Pending("adaptive", True, "adaptive on"),
                  "**Adaptive mode ON (FTR_ADAPT = 1)?** The onboard estimates will drive "
                  "the NDI.")

    def request_push(self, source: str) -> None:
        session = self._target("push") if self._check_unlocked() else None
        if session is None:
            return
        try:
            plan = session.plan_push(source)
        except ValueError as exc:
            self._show_result(False, f"push: {exc}")
            return
        problems = "".join(f"\n\n⚠ {p}" for p in plan.problems)
        self._ask(_Pending("push", plan.id, f"push plan {plan.id}", session),
                  f"**Push plan {plan.id} ({source}) to the NDI?** The rows marked *sent* "
                  f"go, staged and committed together, then read back.\n\n"
                  f"{plan_table(plan.rows)}{problems}")

    def confirm_pending(self) -> None:
        if not self._check_unlocked():
            return
        with self._lock:
            outcome = self._confirm.confirm(self._clock())
        self._show_confirm(force=True)
        pending = outcome.payload
        if pending is None:
            self._show_result(False, outcome.message)
            return
        who, session = self.who, self.session
        if pending.session is not None and pending.session is not session:
            self._refuse_elsewhere(pending, who)
            return
        if pending.action == "fault":
            self._fault_motor = pending.arg
            self._run("fault", lambda: session.inject_fault(pending.arg, who, confirm=True))
        elif pending.action == "adaptive":
            self._run("adaptive", lambda: session.set_adaptive(True, who, confirm=True))
        else:
            self._run("push", lambda: session.push_plan(pending.arg, who, confirm=True))

    def _refuse_elsewhere(self, pending: _Pending, who: str) -> None:
        """Refuse a confirm offered for another vehicle than the one the tab now looks
        at: said here, and on the operator log of the vehicle it was offered for."""
        offered = self.vehicle_words(pending.session) or "another vehicle"
        now = self.vehicle_words() or "another vehicle"
        text = (f"{pending.what}: offered for {offered}, but this tab now looks at {now}; "
                f"nothing was sent (ask again on the vehicle you mean)")
        self._show_result(False, text)
        note = getattr(pending.session, "note_operator", None)
        if note is not None:
            try:
                note(who, pending.action, text, {"what": pending.what, "confirm": True},
                     Refusal.INVALID)
            except Exception:  # the log failed: the refusal stands
                pass

    def cancel_pending(self) -> None:
        with self._lock:
            was = self._confirm.cancel()
        self._show_confirm(force=True)
        if was is not None:
            self._show_result(False, f"{was.what}: cancelled")

    def tick(self) -> None:
        """Run the confirm countdown (the dashboard's update thread, about 10 Hz)."""
        self._show_confirm()
        with self._lock:
            lapsed = self._confirm.take_lapsed()
        if lapsed is not None:
            text = (f"{lapsed.what}: not confirmed within {self._confirm.window_s:.0f} s, "
                    "withdrawn; nothing was sent")
            self._show_outcome("timeout", text)
            note = getattr(lapsed.session or self.session, "note_operator", None)
            if note is not None:
                try:
                    note(self.who, lapsed.action, text, {"what": lapsed.what},
                         Refusal.UNCONFIRMED)
                except Exception:
                    pass

    def pending_view(self) -> ConfirmView:
        with self._lock:
            return self._confirm.view(self._clock())

    # -- internals -------------------------------------------------------------------------
    def _ask(self, pending: _Pending, prompt: str) -> None:
        """Open a confirm for ``pending`` on the vehicle the panel shows (``pending``'s
        session when it was chosen already: the push plan's)."""
        if not self._check_unlocked():
            return
        session = pending.session or self._target(pending.action)
        if session is None:
            return
        self.result.content = ""  # the last outcome is not this request's
        pending = replace(pending, session=session)
        words = self.vehicle_words(session) if self.several else None
        if words is not None:
            pending = replace(pending, what=f"{pending.what} on {words}")
            prompt = f"**On {fmt.esc(words)}:** {prompt}"
        with self._lock:
            self._confirm.request(pending, self._clock())
            self.prompt.content = (
                f"{prompt}\n\nConfirm goes live after a {self._confirm.arm_s:.0f} s countdown "
                f"and stays live for {self._confirm.window_s:.0f} s.")
        self._show_confirm(force=True)

    def _show_confirm(self, force: bool = False) -> None:
        view = self.pending_view()
        key = (view.state, math.ceil(view.seconds_left), round(view.fill, 1))
        if not force and key == self._shown_confirm:
            return
        self._shown_confirm = key
        shown = view.state != "idle"
        if not shown:
            self.prompt.visible = self.countdown.visible = False
            self.confirm_button.visible = self.cancel.visible = False
            return
        what = view.payload.what
        if view.state == "arming":
            label = f"Confirm {what}: wait {math.ceil(view.seconds_left):.0f}…"
            disabled = True
            self.countdown.color = "gray"
        else:
            label = f"CONFIRM {what.upper()} ({math.ceil(view.seconds_left):.0f} s)"
            disabled = False
            self.countdown.color = "red"
        self.countdown.value = 100.0 * view.fill
        self.confirm_button.label = label
        self.confirm_button.disabled = disabled
        self.prompt.visible = self.countdown.visible = True
        self.confirm_button.visible = self.cancel.visible = True

    def _run(self, action: str, call: Callable[[], Any]) -> Any:
        """Make one session call (one at a time per tab); show and return its result
        (None if it did not run)."""
        with self._lock:
            if self._busy is not None:
                busy = True
            else:
                busy, self._busy = False, action
        if busy:
            self._show_result(False, f"{action}: another action is still in progress")
            return None
        self.result.content = f"{action}: sending…"
        try:
            result = call()
        except Exception as exc:  # a session bug must not kill the panel
            self._show_result(False, f"{action}: failed ({exc})")
            return None
        finally:
            with self._lock:
                self._busy = None
        text = f"{result.action}: {result.message}"
        detail = result.detail if isinstance(result.detail, dict) else {}
        if result.ok and action == "fault":
            text = (f"fault: motor {self._fault_motor} cut to "
                    f"{100 * self._fault_scale:.0f} % of its effectiveness; the vehicle "
                    "confirmed")
        elif result.ok and action == "clear fault":
            text = "clear fault: every motor back to full effectiveness; the vehicle confirmed"
        readback = detail.get("readback")
        after = detail.get("after")
        if readback:
            text += "\n\nread back from the vehicle:\n\n" + readback_table(readback)
        elif result.ok and isinstance(after, dict) and after:
            text += "\n\nread back from the vehicle:\n\n" + readback_table(
                [{"name": k, "expected": v, "read": v, "match": True}
                 for k, v in sorted(after.items())])
        self._show_result(result.ok, text)
        return result

    def _show_result(self, ok: bool, text: str) -> None:
        self._show_outcome("ok" if ok else "refused", text)

    OUTCOME_WORDS = {"ok": "DONE", "refused": "REFUSED", "timeout": "TIMED OUT"}

    def _show_outcome(self, kind: str, text: str) -> None:
        """``kind``: ``ok`` (it happened), ``refused`` or ``timeout`` (nobody confirmed)."""
        self.result.content = f"**{self.OUTCOME_WORDS[kind]}** {text}"
        if self._notify is not None:
            self._notify(text.split("\n", 1)[0], kind)

    def report(self, ok: bool, text: str) -> None:
        """Show another panel's outcome (the alarms', the export's) here."""
        self._show_result(ok, text)
