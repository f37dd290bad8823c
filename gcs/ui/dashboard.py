"""The operator's dashboard (viser): 3D attitude, estimates with ±2σ bands, controls.

What the operator sees, top to bottom in the control panel:

- a status line: the link in words (green when up, red when not), vehicle time,
  samples, and the active change events in words
  (``roll: motor 2 effectiveness -29 % (onboard)``);
- the operator controls (per browser tab): locked until that tab enters the operator
  token; excitation on/off, inject a fault (motor 1-4, confirmed), clear the fault,
  push the model (station or onboard: review the diff, confirm, see the values read
  back), the adaptive mode FTR_ADAPT (confirmed when switching on);
- per axis (roll, pitch, yaw) a uPlot of the motor-effectiveness estimates over the
  last ``plot_window_s`` of vehicle time, station solid and onboard dashed, each with
  its ±2σ band, and a table of the latest values ± 2σ and status per source.

The 3D view shows the vehicle as arms, a nose marker and four rotors; a rotor's
colour follows its command (dark at 1000 us, bright at 2000 us) and turns red when a
change event names that motor with lost effectiveness.

Frames, stated once: the vehicle reports ZYX Euler angles (roll phi, pitch theta, yaw
psi, rad) of the FRD body frame (x forward, y right, z down) in the NED world frame,
``R_ned_frd = Rz(psi) Ry(theta) Rx(phi)``. viser's world is z-up; the dashboard's world
is x north, y west, z up (``W``), and the model is drawn in the body's FLU frame (x
forward, y left, z up). Both conversions are the same 180° turn about x,
``D = diag(1, -1, -1)``, so ``R_w_flu = D R_ned_frd D``; as a quaternion (wxyz) that
conjugation keeps w and x and negates y and z.

Threads: ``StationSession`` calls ``_on_snapshot`` on its publisher thread; it only
stores the latest snapshot (never blocks) and wakes the dashboard thread, which pushes
the live view (status, attitude, rotors) of each new snapshot at once and the plots and
tables at most at ``update_rate_hz`` (repeated updates collapse to the latest).
viser runs GUI callbacks in its thread pool, so per-client state sits behind a lock,
and a session call (which waits for the vehicle) is made outside it. Memory stays flat:
the plots are a bounded window of the session's bounded history.

The pure pieces (``token_matches``, ``Confirmation``, ``attitude_wxyz``, ``event_text``,
``plot_data``, ...) hold the logic and are tested without a browser.
"""

from __future__ import annotations

import hmac
import html
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from gcs.contract import parameters as P
from gcs.controller.frames import geometry
from gcs.controller.rotations import quaternion_from_euler
from gcs.estimator.model import AXES, AxisEstimate, RegressionModel, model_for

SOURCES = ("station", "onboard")
MOTORS = (1, 2, 3, 4)
ARM_LENGTH_M = 0.225  # half the paper's 0.45 m frame diameter
PARAMETER_COLORS = ((28, 126, 214), (240, 140, 0), (55, 178, 77), (174, 62, 201))
LINK_UP_COLOR = "#2b8a3e"
LINK_DOWN_COLOR = "#c92a2a"
MOTOR_FAILED_RGB = (230, 30, 30)
MOTOR_IDLE_RGB = (60, 60, 70)  # 1000 us
MOTOR_FULL_RGB = (120, 230, 255)  # 2000 us
MOTOR_UNKNOWN_RGB = (150, 150, 150)


# -- pure pieces ------------------------------------------------------------------------
def token_matches(entered: str, token: str) -> bool:
    """Whether ``entered`` is the operator token (constant-time; an empty token never
    matches)."""
    if not token or not isinstance(entered, str):
        return False
    return hmac.compare_digest(entered.encode("utf-8"), token.encode("utf-8"))


class Confirmation:
    """A two-step confirmation that lapses: ``arm(payload)`` asks, ``confirm()`` within
    ``timeout_s`` returns the payload once; after ``cancel()`` or the timeout it
    returns None. Time is passed in (seconds, any monotonic clock)."""

    def __init__(self, timeout_s: float = 10.0) -> None:
        if not timeout_s > 0:
            raise ValueError("timeout_s must be positive")
        self.timeout_s = float(timeout_s)
        self._payload: Any = None
        self._deadline = -math.inf

    def arm(self, payload: Any, now: float) -> None:
        if payload is None:
            raise ValueError("a confirmation needs a payload")
        self._payload = payload
        self._deadline = now + self.timeout_s

    def pending(self, now: float) -> Any:
        """The payload awaiting confirmation, or None (nothing asked, or lapsed)."""
        if self._payload is not None and now > self._deadline:
            self.cancel()
        return self._payload

    def confirm(self, now: float) -> Any:
        """The payload, once, if it is confirmed in time (None otherwise)."""
        return self.withdraw(now)

    def withdraw(self, now: float) -> Any:
        """Take back what was asked: the payload it was for (None if nothing, or lapsed)."""
        payload = self.pending(now)
        self.cancel()
        return payload

    def cancel(self) -> None:
        self._payload = None
        self._deadline = -math.inf


def attitude_wxyz(attitude_rad: Sequence[float] | None) -> np.ndarray:
    """The drawn model's orientation in the dashboard's world, ``R_w_flu = D R_ned_frd D``
    (module docstring) as a unit wxyz quaternion; level when the attitude is unknown or
    not finite."""
    if attitude_rad is None or not all(math.isfinite(a) for a in attitude_rad):
        return np.array([1.0, 0.0, 0.0, 0.0])
    w, x, y, z = quaternion_from_euler(*attitude_rad)  # R_ned_frd
    q = np.array([w, x, -y, -z])
    if q[0] < 0:  # one of the two equal quaternions, w >= 0
        q = -q
    return q / np.linalg.norm(q)


def event_text(event: Any) -> str:
    """A change event in words: ``roll: motor 2 effectiveness -29 % (onboard)``."""
    if event.motor is None:
        what = f"model changed at t = {event.onset_t:.1f} s, no single motor"
    elif event.relative_change is None or not math.isfinite(event.relative_change):
        what = f"motor {event.motor} effectiveness changed"
    else:
        what = f"motor {event.motor} effectiveness {100 * event.relative_change:+.0f} %"
    return f"{event.axis}: {what} ({event.source})"


def active_events(events: Iterable[Any]) -> list[Any]:
    """The latest event of each (source, axis), newest first: a later event of the
    same estimator and axis supersedes an earlier one (e.g. the recovery after a
    cleared fault)."""
    latest: dict[tuple[str, str], Any] = {}
    for e in events:
        key = (e.source, e.axis)
        if key not in latest or e.onset_t >= latest[key].onset_t:
            latest[key] = e
    return sorted(latest.values(), key=lambda e: e.onset_t, reverse=True)


def failed_motors(events: Iterable[Any]) -> set[int]:
    """Motors an active event names with lost (or unknown) effectiveness."""
    newest: dict[int, Any] = {}
    for e in active_events(events):
        if e.motor is not None and (e.motor not in newest
                                    or e.onset_t > newest[e.motor].onset_t):
            newest[e.motor] = e
    return {m for m, e in newest.items()
            if e.relative_change is None or not e.relative_change >= 0}


def motor_color(command_us: float | None, failed: bool = False) -> tuple[int, int, int]:
    """A rotor's RGB: red when failed, else dark (1000 us) to bright (2000 us)."""
    if failed:
        return MOTOR_FAILED_RGB
    if command_us is None or not math.isfinite(command_us):
        return MOTOR_UNKNOWN_RGB
    f = min(1.0, max(0.0, (command_us - 1000.0) / 1000.0))
    return tuple(round(a + f * (b - a)) for a, b in zip(MOTOR_IDLE_RGB, MOTOR_FULL_RGB,
                                                         strict=True))


def _column(values: Sequence[float | None] | None, n: int) -> np.ndarray:
    if values is None:
        return np.full(n, np.nan)
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def plot_data(history: dict[str, list], parameters: Sequence[str],
              max_points: int = 300) -> tuple[np.ndarray, ...]:
    """uPlot data for ``parameters`` from ``StationSession.history``: ``(t, then for
    each source and parameter: value, value - 2σ, value + 2σ)``, NaN where missing,
    at most ``max_points`` rows (evenly thinned, the newest kept)."""
    t = np.asarray(history.get("t", []), dtype=float)
    n = len(t)
    keep = np.arange(n)
    if n > max_points:
        keep = np.linspace(0, n - 1, max_points).round().astype(int)
    out = [t[keep]]
    for source in SOURCES:
        for p in parameters:
            value = _column(history.get(f"{source}.{p}"), n)[keep]
            sd = _column(history.get(f"{source}.{p}.sd"), n)[keep]
            sd[~np.isfinite(sd)] = np.nan
            out += [value, value - 2 * sd, value + 2 * sd]
    return tuple(out)


def plot_range(data: Sequence[np.ndarray], current: tuple[float, float] | None = None,
               margin: float = 0.1) -> tuple[float, float]:
    """The y range of a plot: the finite values of ``data[1:]`` plus ``margin``, rounded
    out to a round step; ``current`` is kept while the values fit in it and fill at
    least 40 % of it (so the axis does not jitter with every update).

    Why not uPlot's autoscale: the data travel as float64 arrays, so a gap is NaN (not
    JavaScript's null), and one NaN makes uPlot's auto range NaN and the plot empty. A
    locked y range draws the same data, gaps included.
    """
    ys = np.concatenate([np.asarray(a, dtype=float) for a in data[1:]]) if len(data) > 1 \
        else np.empty(0)
    ys = ys[np.isfinite(ys)]
    if ys.size == 0:
        return current if current is not None else (-1.0, 1.0)
    lo, hi = float(ys.min()), float(ys.max())
    if current is not None:
        c_lo, c_hi = current
        if c_lo <= lo and hi <= c_hi and (hi - lo) >= 0.4 * (c_hi - c_lo):
            return current
    span = max(hi - lo, 1e-3 * max(abs(lo), abs(hi)), 1e-12)
    step = 10.0 ** math.floor(math.log10(span)) / 2
    return (math.floor((lo - margin * span) / step) * step,
            math.ceil((hi + margin * span) / step) * step)


def _scales(y_range: tuple[float, float]) -> dict:
    # x is flight time in seconds, not Unix time; y locked (see ``plot_range``).
    return {"x": {"time": False}, "y": {"auto": False, "range": tuple(y_range)}}


def plot_series(parameters: Sequence[str]) -> tuple[tuple[dict, ...], tuple[dict, ...]]:
    """uPlot ``series`` and ``bands`` matching ``plot_data``: the band of each estimate
    fills between its +2σ (upper) and -2σ (lower) series."""
    series: list[dict] = [{"label": "vehicle time [s]"}]
    bands: list[dict] = []
    for source in SOURCES:
        onboard = source == "onboard"
        for k, p in enumerate(parameters):
            r, g, b = PARAMETER_COLORS[k % len(PARAMETER_COLORS)]
            value = {"label": f"{source} {p}", "stroke": f"rgb({r},{g},{b})",
                     "width": 1.5 if onboard else 2.0, "points": {"show": False}}
            if onboard:
                value["dash"] = (6.0, 4.0)
            edge = {"label": f"{source} {p} ±2σ", "stroke": f"rgba({r},{g},{b},0.35)",
                    "width": 0.5, "points": {"show": False}}
            value_index = len(series)
            series += [value, dict(edge), dict(edge)]
            bands.append({"series": (value_index + 2, value_index + 1),
                          "fill": f"rgba({r},{g},{b},{0.10 if onboard else 0.16})"})
    return tuple(series), tuple(bands)


def _pm(value: float, sigma: float) -> str:
    two_sigma = f"{2 * sigma:.2g}" if math.isfinite(sigma) else "∞"
    return f"{value:.4g} ± {two_sigma}"


def estimate_table(axis_model: Any, station: AxisEstimate | None,
                   onboard: AxisEstimate | None, verdicts: Sequence[Any] = (None, None)) -> str:
    """Markdown table of one axis's latest estimates (value ± 2σ) and the verdict per
    source (the estimator's status where no verdict is given)."""
    cols = [("station", station), ("onboard", onboard)]
    lines = ["| | station | onboard |", "|---|---|---|"]
    for p in axis_model.parameters:
        cells = []
        for _, est in cols:
            if est is None or p not in est.parameters:
                cells.append("—")
            else:
                cells.append(_pm(est.named()[p], est.named_sigmas()[p]))
        lines.append(f"| {p} | {cells[0]} | {cells[1]} |")
    status = ["—" if est is None else (verdict.word if verdict is not None
                                       else est.status.replace("_", " "))
              for (_, est), verdict in zip(cols, verdicts, strict=True)]
    lines.append(f"| verdict | {status[0]} | {status[1]} |")
    return "\n".join(lines)


def plan_table(rows: Sequence[Any]) -> str:
    """Markdown table of a push plan's rows (``PlanRow``): now, after ± 2σ, change, and
    whether the row is sent (left out: why)."""
    lines = ["| parameter | now | after push ± 2σ | change | sent |", "|---|---|---|---|---|"]
    for r in rows:
        before = "?" if r.before is None else f"{r.before:.4g}"
        change = "—" if r.relative_change is None else f"{100 * r.relative_change:+.1f} %"
        sent = "yes" if r.included else "no: " + ", ".join(r.flags)
        lines.append(f"| {r.name} | {before} | {_pm(r.after, r.sigma)} | {change} | {sent} |")
    return "\n".join(lines)


def status_html(snapshot: Any | None) -> str:
    """The status line: link (green/red), vehicle time, samples, active events."""
    if snapshot is None:
        return f'<b style="color:{LINK_DOWN_COLOR}">● no data from the station yet</b>'
    color = LINK_UP_COLOR if snapshot.link.connected else LINK_DOWN_COLOR
    t = snapshot.vehicle_time_s
    parts = [f'<b style="color:{color}">● {html.escape(snapshot.link.describe())}</b>',
             "vehicle t " + ("—" if t is None else f"{t:.1f} s"),
             f"{snapshot.samples} samples"]
    line = " · ".join(parts)
    events = active_events(snapshot.events)
    if not events:
        return line + "<br>no change events"
    words = "".join(f'<br><b style="color:{LINK_DOWN_COLOR}">⚠ {html.escape(event_text(e))}'
                    "</b>" for e in events[:6])
    return line + words


# -- per-client operator controls -------------------------------------------------------
@dataclass(frozen=True)
class _Pending:
    action: str  # "fault" | "push" | "adaptive"
    arg: Any


class OperatorPanel:
    """One browser tab's operator controls: locked until that tab's token field holds
    the operator token; dangerous actions go through a ``Confirmation``. Every callback
    re-checks the lock (a disabled control is only a display: viser does not refuse
    events from it)."""

    def __init__(self, gui: Any, session: Any, who: str, token: str, *,
                 clock: Callable[[], float] = time.monotonic, confirm_timeout_s: float = 10.0,
                 fault_scale: Callable[[], float] = lambda: P.default(P.FAIL_MOT_SCALE),
                 notify: Callable[[str, str, bool], None] | None = None,
                 order: float = 1.0) -> None:
        self.session = session
        self.who = who
        self._token = token
        self._clock = clock
        self._fault_scale = fault_scale
        self._notify = notify
        self._lock = threading.Lock()
        self._unlocked = False
        self._busy = False
        self._confirmation = Confirmation(confirm_timeout_s)

        with gui.add_folder("Operator controls", order=order):
            self.lock_text = gui.add_markdown("**LOCKED**: enter the operator token.")
            self.token = gui.add_text("Operator token", "", hint="unlocks this tab's controls")
            self.lock_button = gui.add_button("Lock controls", visible=False)
            self.excitation_on = gui.add_button("Excitation on", disabled=True)
            self.excitation_off = gui.add_button("Excitation off", disabled=True)
            self.fault_motor = gui.add_dropdown("Fault motor", tuple(str(m) for m in MOTORS),
                                                initial_value="1", disabled=True)
            self.fault = gui.add_button("Inject fault…", color="orange", disabled=True)
            self.clear = gui.add_button("Clear fault", disabled=True)
            self.push_source = gui.add_dropdown("Push source", SOURCES,
                                                initial_value="station", disabled=True)
            self.review_push = gui.add_button("Review push…", disabled=True)
            self.adaptive_on = gui.add_button("Adaptive on…", disabled=True)
            self.adaptive_off = gui.add_button("Adaptive off", disabled=True)
            self.prompt = gui.add_markdown("", visible=False)
            self.confirm = gui.add_button("Confirm", color="red", visible=False, disabled=True)
            self.cancel = gui.add_button("Cancel", visible=False, disabled=True)
            self.result = gui.add_markdown("")
        self.controls = (self.excitation_on, self.excitation_off, self.fault_motor, self.fault,
                         self.clear, self.push_source, self.review_push, self.adaptive_on,
                         self.adaptive_off, self.confirm, self.cancel)

        self.token.on_update(lambda _e: self.enter_token(self.token.value))
        self.lock_button.on_click(lambda _e: self.lock())
        self.excitation_on.on_click(lambda _e: self.set_excitation(True))
        self.excitation_off.on_click(lambda _e: self.set_excitation(False))
        self.fault.on_click(lambda _e: self.request_fault(int(self.fault_motor.value)))
        self.clear.on_click(lambda _e: self.clear_fault())
        self.review_push.on_click(lambda _e: self.request_push(str(self.push_source.value)))
        self.adaptive_on.on_click(lambda _e: self.request_adaptive())
        self.adaptive_off.on_click(lambda _e: self.set_adaptive_off())
        self.confirm.on_click(lambda _e: self.confirm_pending())
        self.cancel.on_click(lambda _e: self.cancel_pending())

    # -- the token gate ----------------------------------------------------------------
    @property
    def unlocked(self) -> bool:
        with self._lock:
            return self._unlocked

    def enter_token(self, entered: str) -> bool:
        """Unlock this panel if ``entered`` is the operator token (a wrong one changes
        nothing)."""
        if not token_matches(entered, self._token):
            return False
        with self._lock:
            self._unlocked = True
            self._set_enabled(True)
            self.lock_text.content = f"**UNLOCKED**: actions are recorded as `{self.who}`."
            self.token.visible = False
            self.lock_button.visible = True
        self.token.value = ""  # do not leave the token on screen
        return True

    def lock(self) -> None:
        with self._lock:
            self._unlocked = False
            self._confirmation.cancel()
            self._show_prompt(None)
            self._set_enabled(False)
            self.lock_text.content = "**LOCKED**: enter the operator token."
            self.token.visible = True
            self.lock_button.visible = False

    def _set_enabled(self, on: bool) -> None:
        for handle in self.controls:
            handle.disabled = not on

    # -- actions -------------------------------------------------------------------------
    def set_excitation(self, on: bool) -> None:
        self._run("excitation", lambda: self.session.set_excitation(on, self.who))

    def clear_fault(self) -> None:
        self._run("clear fault", lambda: self.session.clear_fault(self.who))

    def set_adaptive_off(self) -> None:
        self._run("adaptive", lambda: self.session.set_adaptive(False, self.who))

    def request_fault(self, motor: int) -> None:
        if motor not in MOTORS:
            self._show_result(False, f"motor must be 1..4, got {motor!r}")
            return
        scale = self._fault_scale()
        self._ask(_Pending("fault", motor),
                  f"**confirm: cut motor {motor} to {100 * scale:.0f} %?**",
                  f"Confirm: cut motor {motor}")

    def request_adaptive(self) -> None:
        self._ask(_Pending("adaptive", True),
                  "**confirm: adaptive mode ON (FTR_ADAPT = 1)?** The onboard estimates "
                  "will drive the NDI.", "Confirm: adaptive on")

    def request_push(self, source: str) -> None:
        if not self._check_unlocked():
            return
        try:
            plan = self.session.plan_push(source)
        except ValueError as exc:
            self._show_result(False, f"push: {exc}")
            return
        self._ask(_Pending("push", plan.id),
                  f"**confirm: push plan {plan.id} ({source})?** Review:\n\n"
                  f"{plan_table(plan.rows)}", f"Confirm: push plan {plan.id}")

    def confirm_pending(self) -> None:
        if not self._check_unlocked():
            return
        with self._lock:
            pending = self._confirmation.confirm(self._clock())
            self._show_prompt(None)
        if pending is None:
            self._show_result(False, "nothing to confirm (cancelled or timed out)")
            return
        who, session = self.who, self.session
        if pending.action == "fault":
            self._run("fault", lambda: session.inject_fault(pending.arg, who, confirm=True))
        elif pending.action == "adaptive":
            self._run("adaptive", lambda: session.set_adaptive(True, who, confirm=True))
        else:
            self._run("push", lambda: session.push_plan(pending.arg, who, confirm=True))

    def cancel_pending(self) -> None:
        with self._lock:
            was = self._confirmation.withdraw(self._clock())
            self._show_prompt(None)
        if was is not None:
            self._show_result(False, f"{was.action}: cancelled")

    def tick(self) -> None:
        """Lapse an unconfirmed request after the timeout (called by the dashboard's
        update thread)."""
        with self._lock:
            if not self.prompt.visible:
                return
            if self._confirmation.pending(self._clock()) is not None:
                return
            self._show_prompt(None)
        self._show_result(False, "not confirmed in time: cancelled")

    # -- internals -------------------------------------------------------------------------
    def _check_unlocked(self) -> bool:
        if self.unlocked:
            return True
        self._show_result(False, "locked: enter the operator token first")
        return False

    def _ask(self, pending: _Pending, prompt: str, confirm_label: str) -> None:
        if not self._check_unlocked():
            return
        with self._lock:
            self._confirmation.arm(pending, self._clock())
            self.confirm.label = confirm_label
            self._show_prompt(prompt + f"\n\n(cancels itself after "
                                       f"{self._confirmation.timeout_s:.0f} s)")

    def _show_prompt(self, text: str | None) -> None:
        """Show or hide the confirmation area (caller holds the lock)."""
        shown = text is not None
        if shown:
            self.prompt.content = text
        self.prompt.visible = shown
        self.confirm.visible = shown
        self.cancel.visible = shown

    def _run(self, action: str, call: Callable[[], Any]) -> None:
        if not self._check_unlocked():
            return
        with self._lock:
            if self._busy:
                busy = True
            else:
                busy, self._busy = False, True
        if busy:
            self._show_result(False, f"{action}: another action is still in progress")
            return
        self.result.content = f"{action}: sending…"
        try:
            result = call()
        except Exception as exc:  # a session bug must not kill the panel
            self._show_result(False, f"{action}: failed ({exc})")
            return
        finally:
            with self._lock:
                self._busy = False
        text = f"{result.action}: {result.message}"
        after = result.detail.get("after") if isinstance(result.detail, dict) else None
        if result.ok and isinstance(after, dict) and after:
            text += "\n\nread back from the vehicle:\n\n| parameter | value |\n|---|---|\n"
            text += "\n".join(f"| {k} | {v:.4g} |" for k, v in sorted(after.items()))
        self._show_result(result.ok, text)

    def _show_result(self, ok: bool, text: str) -> None:
        self.result.content = ("**OK** " if ok else "**REFUSED** ") + text
        if self._notify is not None:
            self._notify(text.split("\n", 1)[0], "ok" if ok else "refused", ok)


# -- the dashboard ----------------------------------------------------------------------------
class Dashboard:
    """The viser dashboard of one ``StationSession`` (see the module docstring).

    ``start()`` serves it on ``host:port`` (127.0.0.1 by default; port 0 picks a free
    one; viser moves on to the next free port if ``port`` is taken) and returns self;
    ``url`` is where to point a browser (the port actually bound); ``stop()`` ends it.
    """

    def __init__(self, session: Any, operator_token: str, host: str = "127.0.0.1",
                 port: int = 8080, *, update_rate_hz: float = 5.0, plot_window_s: float = 60.0,
                 max_plot_points: int = 300, confirm_timeout_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, verbose: bool = False) -> None:
        if not isinstance(operator_token, str) or not operator_token:
            raise ValueError("the dashboard needs a non-empty operator token")
        if not (0 < update_rate_hz <= 10):
            raise ValueError("update_rate_hz must be in (0, 10]")
        if not plot_window_s > 0 or max_plot_points < 2:
            raise ValueError("plot_window_s must be positive and max_plot_points >= 2")
        self.session = session
        self.host = host
        self.port = int(port)
        self.update_rate_hz = float(update_rate_hz)
        self.plot_window_s = float(plot_window_s)
        self.max_plot_points = int(max_plot_points)
        self.confirm_timeout_s = float(confirm_timeout_s)
        self.model: RegressionModel = getattr(session, "model", None) or model_for("plus")
        self._token = operator_token
        self._clock = clock
        self._verbose = verbose
        self._lock = threading.Lock()
        self._latest: Any = None
        self._panels: dict[int, OperatorPanel] = {}
        self._stop = threading.Event()
        self._fresh = threading.Event()  # a snapshot arrived that is not shown yet
        self._thread: threading.Thread | None = None
        self._unsubscribe: Callable[[], None] | None = None
        self.server: viser.ViserServer | None = None
        self.update_errors = 0
        self.updates = 0

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> Dashboard:
        self.server = viser.ViserServer(host=self.host, port=self.port, verbose=self._verbose)
        self.server.gui.configure_theme(control_width="large", show_logo=False)
        self._build_scene()
        self._build_gui()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        try:
            self._latest = self.session.snapshot()
        except Exception:
            self._latest = None
        self._unsubscribe = self.session.subscribe(self._on_snapshot)
        self._stop.clear()
        self._thread = threading.Thread(target=self._update_loop, daemon=True,
                                        name="dashboard-update")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._fresh.set()  # wake the update thread now
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None
        if self.server is not None:
            self.server.stop()

    def __enter__(self) -> Dashboard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def url(self) -> str:
        if self.server is None:
            raise RuntimeError("the dashboard is not started")
        host = self.server.get_host()
        if host in ("0.0.0.0", "::", ""):  # bound everywhere: loopback reaches it here
            host = "127.0.0.1"
        return f"http://{host}:{self.server.get_port()}"

    def panel(self, client_id: int) -> OperatorPanel | None:
        """The operator panel of a connected client (None once it left)."""
        with self._lock:
            return self._panels.get(client_id)

    # -- data in (publisher thread: store only) --------------------------------------------
    def _on_snapshot(self, snapshot: Any) -> None:
        with self._lock:
            self._latest = snapshot
        self._fresh.set()

    # -- clients ---------------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        def notify(title: str, body: str, ok: bool) -> None:
            client.add_notification(title, body, auto_close_seconds=8.0,
                                    color="green" if ok else "red")

        panel = OperatorPanel(client.gui, self.session, f"dashboard:{client.client_id}",
                              self._token, clock=self._clock,
                              confirm_timeout_s=self.confirm_timeout_s,
                              fault_scale=self._fault_scale, notify=notify)
        with self._lock:
            self._panels[client.client_id] = panel

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._panels.pop(client.client_id, None)

    def _fault_scale(self) -> float:
        with self._lock:
            snap = self._latest
        return P.value_or_default(snap.params if snap is not None else {}, P.FAIL_MOT_SCALE)

    # -- building ------------------------------------------------------------------------
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        self.server.initial_camera.position = (-0.9, -0.35, 0.55)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        scene.add_grid("/ground", width=2.0, height=2.0, cell_size=0.25,
                       position=(0.0, 0.0, -0.25), shadow_opacity=0.0)
        scene.add_label("/ground/north", "N", position=(1.0, 0.0, 0.0))
        scene.add_label("/ground/west", "W", position=(0.0, 1.0, 0.0))
        self.vehicle = scene.add_frame("/vehicle", show_axes=False)
        flat = {"cast_shadow": False, "receive_shadow": False}  # cheap on software WebGL
        scene.add_box("/vehicle/body", color=(70, 70, 80), dimensions=(0.09, 0.09, 0.04),
                      **flat)
        scene.add_box("/vehicle/nose", color=(255, 140, 0), dimensions=(0.08, 0.025, 0.02),
                      position=(0.085, 0.0, 0.0), **flat)
        self.rotors = []
        # Motor positions in FLU: FRD (x, y) -> (x, -y).
        for m, (x, y) in enumerate(geometry(self.model.frame).motor_xy, start=1):
            px, py = ARM_LENGTH_M * x, -ARM_LENGTH_M * y
            heading = math.atan2(py, px)
            scene.add_box(f"/vehicle/arm{m}", color=(90, 90, 100),
                          dimensions=(ARM_LENGTH_M, 0.018, 0.014),
                          position=(px / 2, py / 2, 0.0),
                          wxyz=(math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)),
                          **flat)
            self.rotors.append(scene.add_cylinder(
                f"/vehicle/rotor{m}", radius=0.07, height=0.012, color=MOTOR_UNKNOWN_RGB,
                position=(px, py, 0.02), **flat))
            scene.add_label(f"/vehicle/rotor{m}/label", str(m), position=(0.0, 0.0, 0.03))
        self._rotor_rgb: list[tuple[int, int, int] | None] = [None] * len(self.rotors)

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.status = gui.add_html(status_html(None), order=0.0)
        self.plots: dict[str, Any] = {}
        self.tables: dict[str, Any] = {}
        self._plot_parameters: dict[str, tuple[str, ...]] = {}
        self._ranges: dict[str, tuple[float, float]] = {}
        empty = {"t": []}
        for k, axis in enumerate(a for a in AXES if a in {x.axis for x in self.model.axes}):
            params = self.model.axis(axis).motor_parameters
            self._plot_parameters[axis] = params
            series, bands = plot_series(params)
            with gui.add_folder(f"{axis} effectiveness", order=10.0 + k):
                legend = ", ".join(
                    f'<b style="color:rgb{PARAMETER_COLORS[i % len(PARAMETER_COLORS)]}">{p}</b>'
                    for i, p in enumerate(params))
                gui.add_html(f"<small>{legend}; station solid, onboard dashed; "
                             "bands ±2σ; rad/s² per µs</small>")
                self._ranges[axis] = plot_range(())
                self.plots[axis] = gui.add_uplot(
                    plot_data(empty, params, self.max_plot_points), series, bands=bands,
                    scales=_scales(self._ranges[axis]), legend={"show": False}, aspect=1.6)
                self.tables[axis] = gui.add_markdown(
                    estimate_table(self.model.axis(axis), None, None))

    # -- the update thread ---------------------------------------------------------------
    def _update_loop(self) -> None:
        # The live view (status, attitude, rotors) follows each snapshot as it arrives,
        # so what the operator sees lags the vehicle by the link and the session's
        # publish period only; the plots and tables, which cost far more to send, at
        # most at ``update_rate_hz``. Waking at least every 0.1 s keeps the panels'
        # confirmation timeouts running without telemetry.
        plot_period = 1.0 / self.update_rate_hz
        next_plot = 0.0
        shown = None
        while not self._stop.is_set():
            self._fresh.wait(0.1)
            self._fresh.clear()
            if self._stop.is_set():
                break
            try:
                with self._lock:
                    snap = self._latest
                    panels = list(self._panels.values())
                for panel in panels:
                    panel.tick()
                if snap is not None and snap is not shown:
                    now = time.monotonic()
                    plots = now >= next_plot
                    self.refresh(snap, plots=plots)
                    if plots:
                        next_plot = now + plot_period
                    shown = snap
            except Exception:  # a display bug must not stop the dashboard
                self.update_errors += 1

    def refresh(self, snap: Any, plots: bool = True) -> None:
        """Push one snapshot to every client: the live view always, the plot window
        and the tables when ``plots``."""
        self.status.content = status_html(snap)
        self.vehicle.wxyz = attitude_wxyz(snap.attitude_rad)
        failed = failed_motors(snap.events)
        motors = snap.motors_us or (None,) * len(self.rotors)
        for i, rotor in enumerate(self.rotors):
            rgb = motor_color(motors[i], failed=(i + 1) in failed)
            if rgb != self._rotor_rgb[i]:
                rotor.color = rgb
                self._rotor_rgb[i] = rgb
        if not plots:
            self.updates += 1
            return
        history = self.session.history(self.plot_window_s)
        for axis, params in self._plot_parameters.items():
            data = plot_data(history, params, self.max_plot_points)
            y_range = plot_range(data, self._ranges[axis])
            if y_range != self._ranges[axis]:  # a new scale rebuilds the chart: rarely
                self._ranges[axis] = y_range
                self.plots[axis].scales = _scales(y_range)
            self.plots[axis].data = data
            self.tables[axis].content = estimate_table(
                self.model.axis(axis), snap.station.get(axis), snap.onboard.get(axis),
                (snap.verdict("station", axis), snap.verdict("onboard", axis)))
        self.updates += 1
