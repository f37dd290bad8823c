"""Running a card against a session: one step at a time, each judged by its criterion,
everything done through the session's operator actions (who: ``card (<operator>)``).

A run is a state machine (STYLE 14): ``ready`` -> ``running`` -> ``passed``,
``failed`` or ``aborted``; each step ``pending`` -> ``running`` (``awaiting
confirmation`` for a push or a fault) -> ``passed``, ``failed``, ``skipped`` or
``aborted``. The first failed step ends the run (what follows is ``not run``). The
operator may skip the current step or abort the run at any time; an abort switches
the excitation off if this run switched it on. The push and the fault wait for the
operator's confirmation (``confirm()``: the dashboard's or the REST API's button,
or the headless runner's ``--yes``), for at most the step's ``timeout_s``.

A reboot of the vehicle during a run (``Snapshot.vehicle.boots`` moves) fails the
step it interrupts, naming it, and so ends the run: what the card set up on the
vehicle (the excitation, a pushed model, a fault) went with the reboot, and the steps
after it would judge a vehicle that no longer holds it.

Every wait is bounded: a step polls the session's snapshot every ``poll_s`` until
its criterion holds, its time runs out, or the operator skips or aborts. Each step
ends with its figures (what was measured) and its message; the whole result is
written to the session's recording (``{"card": ...}`` in events.jsonl) at every
step's end, so the exported report shows the card as it ran.

Verify: both windows are ``window_s`` rounded to whole periods of the multisine
(EXC_PERIOD), so they hold the same excitation whatever its phase, and the push
waits until a whole window of excited flight lies behind it. The rate-tracking
error is the RMS roll and pitch rate (deg/s) over the window: the card flies a
level hover, so the demanded rate is zero and every deg/s of rate is tracking
error (the excitation's share is the same before and after, since it runs
throughout); it must not be worse after, by more than ``tolerance`` and than
twice the noise of the difference (the windows' one-second blocks). The residual
is the mean equation-error RMS of the station's fit (``AxisEstimate.fit_error``,
rad/s^2) per axis, reported before and after but not judged: it measures how well
the station's model fits the vehicle, which a push does not change (a change of
the vehicle is the change detector's to name), and the turbulence of the moment
moves it by tens of percent from one window to the next (each value is itself a
forgetting-window average, so its blocks are not independent either). Before: the
window that ended when the push was confirmed; after: the window that starts
``settle_s`` after the push was read back.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gcs.card.card import Card, Step, excitation_axes_mask
from gcs.card.tracker import AccuracyTracker, prediction_json
from gcs.contract import parameters as P

RUN_STATES = ("ready", "running", "passed", "failed", "aborted")
STEP_STATES = ("pending", "running", "awaiting confirmation", "passed", "failed", "skipped",
               "aborted", "not run")
BLOCK_S = 1.0
"""Block length of the verify windows' standard errors."""
HISTORY_S = 60.0
"""Rates and residuals kept for the verify windows (bounded)."""


def _se(values: list[float]) -> float:
    """Standard error of the mean of ``values`` (0 for fewer than two)."""
    if len(values) < 2:
        return 0.0
    return float(np.std(values, ddof=1) / math.sqrt(len(values)))


class _Interrupted(Exception):
    """The operator skipped the step or aborted the run."""


class _Rebooted(Exception):
    """The vehicle rebooted during the step (the message says when and how it showed)."""


def _boots(snap: Any) -> int:
    return int(getattr(snap.vehicle, "boots", 0) or 0)


class CardRun:
    """One run of ``card`` on ``session`` (module docstring).

    operator: who started it (the actions are recorded as ``card (<operator>)``).
    auto_confirm: called with the step and the action's description when a step
    needs confirmation; True confirms at once (the headless ``--yes``, a terminal
    prompt), False waits for ``confirm()``. export_path: where the export step
    writes (default: ``<recording>.zip`` beside the session's folder).
    """

    def __init__(self, session: Any, card: Card, operator: str, *,
                 auto_confirm: Callable[[Step, str], bool] | None = None,
                 export_path: str | Path | None = None, poll_s: float = 0.1,
                 clock: Callable[[], float] = time.time) -> None:
        self.session = session
        self.card = card
        self.operator = operator
        self.who = f"card ({operator})"
        self._auto_confirm = auto_confirm
        self._export_path = Path(export_path) if export_path is not None else None
        self._poll_s = float(poll_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self.state = "ready"
        self.current: int | None = None
        self._steps = [{"index": i, "kind": s.kind, "name": s.name,
                        "criterion": s.criterion(),
                        "needs_confirmation": s.needs_confirmation, "state": "pending",
                        "started_wall_s": None, "ended_wall_s": None, "started_t": None,
                        "ended_t": None, "duration_s": None, "figures": {}, "message": ""}
                       for i, s in enumerate(card.steps)]
        self._skip = False
        self._abort: str | None = None
        self._confirmed = False
        self._pending: str | None = None
        self._excitation_ours = False
        self._excited_t: float | None = None  # vehicle time the excitation was confirmed
        self._push_t: float | None = None  # vehicle time of the confirmed push
        self._verified_t: float | None = None  # and of its read-back
        self._tracker: AccuracyTracker | None = None
        self._history: deque[tuple[float, float, float, dict[str, float]]] = deque(
            maxlen=int(HISTORY_S * 30))
        self._unsubscribe = session.subscribe(self._on_snapshot)
        self._boots = _boots(session.snapshot())  # the vehicle's reboots before the run
        self._thread: threading.Thread | None = None
        self.started_wall_s: float | None = None
        self.ended_wall_s: float | None = None
        self.id = f"{int(self._clock() * 1000):x}"
        converge = next((s for s in card.steps if s.kind == "converge"), None)
        if converge is not None:
            self._tracker = AccuracyTracker(session, converge.settings["terms"],
                                            converge.settings["target"],
                                            converge.settings["attitude_limit_deg"])

    # -- control ----------------------------------------------------------------------
    def start(self) -> CardRun:
        with self._lock:
            if self.state != "ready":
                raise RuntimeError(f"this run is {self.state}")
            self.state = "running"
            self.started_wall_s = self._clock()
        self._thread = threading.Thread(target=self._run, daemon=True, name="card-run")
        self._thread.start()
        return self

    def wait(self, timeout_s: float | None = None) -> bool:
        """Until the run ends (True) or ``timeout_s`` passes (False)."""
        if self._thread is None:
            return self.state not in ("ready", "running")
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    @property
    def finished(self) -> bool:
        return self.state in ("passed", "failed", "aborted")

    def confirm(self, who: str) -> str:
        """Confirm the action the current step waits for; returns what was confirmed
        (ValueError when nothing waits)."""
        with self._lock:
            if self._pending is None:
                raise ValueError("no step is waiting for a confirmation")
            self._confirmed = True
            what = self._pending
        self._wake.set()
        return f"{what}: confirmed by {who}"

    def skip(self, who: str) -> str:
        with self._lock:
            if self.state != "running" or self.current is None:
                raise ValueError("no step is running")
            self._skip = True
            name = self.card.steps[self.current].name
        self._wake.set()
        return f"step {self.current + 1} ({name}) skipped by {who}"

    def abort(self, who: str) -> str:
        with self._lock:
            if self.finished:
                raise ValueError(f"the run has already {self.state}")
            self._abort = who
        self._wake.set()
        return f"card aborted by {who}"

    def close(self) -> None:
        """Stop watching the session (the run's result stays readable)."""
        if self._thread is not None and self._thread.is_alive():
            with self._lock:
                self._abort = self._abort or "the station (closing)"
            self._wake.set()
            self._thread.join(timeout=10.0)
        self._unsubscribe()
        if self._tracker is not None:
            self._tracker.close()

    # -- reading ----------------------------------------------------------------------
    def predictions(self) -> list[dict[str, Any]]:
        if self._tracker is None:
            return []
        snap = self.session.snapshot()
        return [prediction_json(p, snap) for p in self._tracker.predictions().values()]

    def status(self) -> dict[str, Any]:
        """The run as JSON: state, the current step with its criterion, the pending
        confirmation, the forecast, and every step's time, figures and outcome."""
        with self._lock:
            steps = [dict(s, figures=dict(s["figures"])) for s in self._steps]
            current = self.current
            pending = self._pending
            state = self.state
        return {"id": self.id, "card": self.card.name, "source": self.card.source,
                "operator": self.operator, "state": state, "current": current,
                "current_step": steps[current] if current is not None else None,
                "awaiting_confirmation": pending, "prediction": self.predictions(),
                "started_wall_s": self.started_wall_s, "ended_wall_s": self.ended_wall_s,
                "steps": steps}

    def result(self) -> dict[str, Any]:
        """What goes into the recording and the report (the status without the live
        forecast)."""
        out = self.status()
        out.pop("prediction")
        out["passed"] = out["state"] == "passed"
        return out

    # -- the run ----------------------------------------------------------------------
    def _run(self) -> None:
        final = "passed"
        for index, step in enumerate(self.card.steps):
            with self._lock:
                if self._abort is not None:
                    final = "aborted"
                    break
                self.current = index
                self._skip = False
                row = self._steps[index]
                row.update(state="running", started_wall_s=self._clock(),
                           started_t=self._vehicle_t())
            try:
                ok, message, figures = getattr(self, f"_step_{step.kind}")(step, row)
                state = "passed" if ok else "failed"
            except _Interrupted:
                ok, figures = True, dict(row["figures"])
                if self._abort is not None:
                    state, message = "aborted", f"aborted by {self._abort}"
                else:
                    state, message = "skipped", "skipped by the operator"
            except _Rebooted as exc:
                ok, state, figures = False, "failed", dict(row["figures"])
                message = (f"interrupted: {exc}; what the card set up on the vehicle went "
                           "with the reboot, so the card stops here")
            except Exception as exc:  # a bug in a step must end the card, not hang it
                ok, state, message, figures = False, "failed", f"error: {exc!r}", {}
            with self._lock:
                self._pending = None
                ended = self._clock()
                row.update(state=state, message=message, ended_wall_s=ended,
                           ended_t=self._vehicle_t(),
                           duration_s=round(ended - row["started_wall_s"], 3),
                           figures={**row["figures"], **figures})
            self._record()
            if state == "aborted":
                final = "aborted"
                break
            if not ok:
                final = "failed"
                break
        if final == "aborted" and self._excitation_ours:
            self.session.set_excitation(False, self.who)  # leave no excitation running
        with self._lock:
            for row in self._steps:
                if row["state"] == "pending":
                    row["state"] = "not run"
            self.state = final
            self.ended_wall_s = self._clock()
        self._record()

    def _record(self) -> None:
        recorder = getattr(self.session, "recorder", None)
        if recorder is not None:
            recorder.event({"wall_time_s": self._clock(), "card": self.result()})

    def _vehicle_t(self) -> float | None:
        return self.session.snapshot().vehicle_time_s

    def _on_snapshot(self, snap: Any) -> None:
        if snap.rates_rad_s is None or snap.vehicle_time_s is None:
            return
        residual = {axis: float(est.fit_error) for axis, est in snap.station.items()
                    if est.ok and math.isfinite(est.fit_error)}
        self._history.append((snap.vehicle_time_s, float(snap.rates_rad_s[0]),
                              float(snap.rates_rad_s[1]), residual))

    def _check(self) -> None:
        """Raise ``_Interrupted`` if the operator skipped or aborted, ``_Rebooted`` if the
        vehicle rebooted since the run started."""
        with self._lock:
            if self._abort is not None or self._skip:
                raise _Interrupted
        snap = self.session.snapshot()
        if _boots(snap) != self._boots:
            reboot = getattr(snap.vehicle, "reboot", None)
            raise _Rebooted(reboot.describe() if reboot is not None else "the vehicle rebooted")

    def _sleep(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while True:
            self._check()
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self._wake.wait(min(self._poll_s, left))
            self._wake.clear()

    def _until(self, condition: Callable[[Any], bool], timeout_s: float) -> bool:
        """Poll ``condition(snapshot)`` until true (True) or ``timeout_s`` (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._check()
            if condition(self.session.snapshot()):
                return True
            if time.monotonic() >= deadline:
                return False
            self._sleep(min(self._poll_s, max(0.0, deadline - time.monotonic())))

    def _await_confirmation(self, step: Step, what: str, row: dict) -> bool:
        with self._lock:
            self._pending = what
            self._confirmed = False
            row["state"] = "awaiting confirmation"
        try:
            if self._auto_confirm is not None and self._auto_confirm(step, what):
                return True
            deadline = time.monotonic() + step.timeout_s
            while time.monotonic() < deadline:
                with self._lock:
                    if self._confirmed:
                        return True
                self._sleep(self._poll_s)
            return False
        finally:
            with self._lock:
                self._pending = None
                self._confirmed = False
                if row["state"] == "awaiting confirmation":
                    row["state"] = "running"

    # -- the steps: each returns (passed, message, figures) ------------------------------
    def _step_preflight(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        s = step.settings
        max_tilt = math.radians(s["max_tilt_deg"])

        def checks(snap: Any) -> dict[str, tuple[bool, str]]:
            link = snap.link
            have = all(n in snap.params for n in P.ESTIMATOR_PARAMETERS)
            gate = snap.vehicle.failure_injection
            att = snap.attitude_rad
            tilt = None if att is None else math.degrees(max(abs(att[0]), abs(att[1])))
            signing_ok = s["signing"] == "any" or (
                (link.signing != "off") == (s["signing"] == "on"))
            return {
                "link": (link.connected and not link.problems, link.describe()),
                "signing": (signing_ok, f"{link.signing} (card: {s['signing']})"),
                "parameters": (have, f"{len(snap.params)} read"),
                "failure_gate": (gate is not None and gate == s["failure_injection"],
                                 f"SYS_FAILURE_EN {'?' if gate is None else int(gate)} "
                                 f"(card: {int(s['failure_injection'])})"),
                "armed": (snap.vehicle.armed is True, f"armed {snap.vehicle.armed}, mode "
                                                      f"{snap.vehicle.mode}"),
                "hovering": (tilt is not None and math.radians(tilt) < max_tilt
                             and snap.rates_rad_s is not None,
                             "no attitude yet" if tilt is None else f"tilt {tilt:.1f}°"),
            }

        want_gate = bool(s["failure_injection"])
        fixes = {  # what would make each check pass, for the operator to change
            "link": "wait for the vehicle's heartbeat, or check the radio and the link",
            "signing": (f"set the station's signing to {s['signing']}, or signing = \"any\" "
                        "in the card"),
            "parameters": "wait: the station is reading the vehicle's parameters",
            "failure_gate": (f"set the vehicle's SYS_FAILURE_EN to {int(want_gate)}, or "
                             f"failure_injection = {str(not want_gate).lower()} in the card"),
            "armed": "arm the vehicle",
            "hovering": f"bring the vehicle level (tilt under {s['max_tilt_deg']:g}°)",
        }
        seen: dict[str, tuple[bool, str]] = {}

        def figures_of() -> dict[str, dict[str, Any]]:
            return {k: {"ok": ok, "seen": words, **({} if ok else {"fix": fixes[k]})}
                    for k, (ok, words) in seen.items()}

        def all_pass(snap: Any) -> bool:
            seen.clear()
            seen.update(checks(snap))
            row["figures"] = figures_of()  # the running step names what fails, at once
            return all(ok for ok, _w in seen.values())

        ok = self._until(all_pass, s["timeout_s"])
        figures = figures_of()
        if ok:
            return True, "all pre-flight checks pass", figures
        failing = [f"{k}: {v[1]} (to pass: {fixes[k]})" for k, v in seen.items() if not v[0]]
        return False, f"not within {s['timeout_s']:g} s: " + "; ".join(failing), figures

    def _step_excitation(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        s = step.settings
        mask = excitation_axes_mask(s["axes"])
        result = self.session.actions.set_excitation_settings(
            self.who, amplitude_us=s["amplitude_us"],
            amplitude_yaw_us=s["amplitude_yaw_us"] if "yaw" in s["axes"] else None,
            axes=mask)
        if not result.ok:
            return False, f"excitation settings: {result.message}", {}
        self._check()
        was_on = self.session.snapshot().vehicle.excitation is True
        on = self.session.set_excitation(True, self.who)
        if not on.ok:
            return False, f"excitation: {on.message}", dict(result.detail)
        self._excitation_ours = not was_on  # an abort switches off only what it switched on
        self._excited_t = self._vehicle_t()
        figures = {**result.detail, **on.detail}
        ok = self._until(lambda snap: snap.vehicle.excitation is True, s["timeout_s"])
        return ok, ("excitation on: " + result.message if ok else
                    "the vehicle's EXC_ENABLE did not read 1"), figures

    def _step_converge(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        s = step.settings
        terms, target = s["terms"], s["target"]
        tracker = self._tracker
        if tracker is None or set(tracker.terms) != set(terms) or tracker.target != target:
            # another converge step of this card: its own forecast (from the
            # excitation's start, if it runs)
            if tracker is not None:
                tracker.close()
            self._tracker = AccuracyTracker(self.session, terms, target,
                                            s["attitude_limit_deg"])
        started = time.monotonic()
        below_since: float | None = None
        out_of_reach_since: float | None = None
        first_forecast: dict[str, Any] = {}
        deadline = started + s["timeout_s"]
        while True:
            self._check()
            now = time.monotonic()
            snap = self.session.snapshot()
            bounds, usable = self._bounds(snap, terms)
            forecasts = self._tracker.predictions() if self._tracker else {}
            for term, p in forecasts.items():
                if term not in first_forecast and p.state in ("predicted", "unreachable"):
                    first_forecast[term] = {"after_s": round(now - started, 2),
                                            "text": p.describe(),
                                            "seconds_left": p.seconds_left}
            row["figures"] = {
                "two_sigma_rel": bounds, "target_rel": target,
                "forecast": {t: p.describe() for t, p in forecasts.items()},
                "first_forecast": dict(first_forecast)}
            enough = all(p.data_s >= s["min_data_s"] for p in forecasts.values()) \
                if forecasts else now - started >= s["min_data_s"]
            met = enough and usable and all(b is not None and b <= target
                                            for b in bounds.values())
            if met:
                below_since = now if below_since is None else below_since
                if now - below_since >= s["hold_s"]:
                    took = round(now - started, 2)
                    return True, (f"every term's 2σ ≤ {100 * target:g} % in {took:g} s"), {
                        **row["figures"], "took_s": took}
            else:
                below_since = None
            unreachable = [p for p in forecasts.values() if p.state == "unreachable"]
            if unreachable:
                out_of_reach_since = now if out_of_reach_since is None else out_of_reach_since
                if now - out_of_reach_since >= s["give_up_s"]:
                    took = round(now - started, 2)
                    why = "; ".join(f"{p.term}: {p.reason}" + (
                        f" (would reach it: {'; '.join(p.advice)})" if p.advice else "")
                        for p in unreachable)
                    return False, (f"the target {100 * target:g} % cannot be reached: "
                                   f"{why}"), {**row["figures"], "gave_up_after_s": took,
                                               "unreachable": {p.term: {
                                                   "reason": p.reason,
                                                   "best_rel": p.best_rel,
                                                   "advice": list(p.advice)}
                                                   for p in unreachable}}
            else:
                out_of_reach_since = None
            if now >= deadline:
                return False, (f"not converged within {s['timeout_s']:g} s"), row["figures"]
            self._sleep(self._poll_s)

    def _bounds(self, snap: Any, terms: list[str]) -> tuple[dict[str, float | None], bool]:
        """Each term's 2σ / |value| now (station), and whether every axis is usable."""
        out: dict[str, float | None] = {}
        usable = True
        for term in terms:
            axis = next(a.axis for a in self.session.model.axes if term in a.parameters)
            est = snap.station.get(axis)
            verdict = snap.verdict("station", axis)
            if est is None or verdict is None or not verdict.usable:
                out[term], usable = None, False
                continue
            value, sigma = est.named()[term], est.named_sigmas()[term]
            out[term] = (round(2 * sigma / abs(value), 5)
                         if value and math.isfinite(sigma) else None)
        return out, usable

    def _step_push(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        source = step.settings["source"]
        try:
            plan = self.session.plan_push(source)
        except ValueError as exc:
            return False, f"no plan: {exc}", {}
        rows = [{"name": r.name, "before": r.before, "after": r.after,
                 "two_sigma": 2 * r.sigma, "included": r.included, "flags": list(r.flags)}
                for r in plan.rows]
        row["figures"] = {"plan": plan.id, "rows": rows, "problems": list(plan.problems)}
        sent = [r["name"] for r in rows if r["included"]]
        if not sent:
            return False, f"plan {plan.id} has no trustworthy row", row["figures"]
        window = self._verify_window()
        if window is not None and self._excited_t is not None:
            # the verify step's "before" is a whole window of excited flight
            ready_t = self._excited_t + window
            row["figures"]["before_window_from_t"] = round(ready_t - window, 2)
            self._until(lambda snap: (snap.vehicle_time_s or 0.0) >= ready_t,
                        step.timeout_s)
        what = f"push plan {plan.id} ({len(sent)} parameters: {', '.join(sent)})"
        if not self._await_confirmation(step, what, row):
            return False, f"{what}: not confirmed within {step.timeout_s:g} s", row["figures"]
        self._push_t = self._vehicle_t()
        result = self.session.push_plan(plan.id, self.who, confirm=True)
        readback = result.detail.get("readback", []) if result.ok else []
        figures = {**row["figures"], "readback": readback, "pushed_t": self._push_t,
                   "verified_t": self._vehicle_t()}
        if not result.ok:
            return False, f"push: {result.message}", figures
        if not readback or not all(r.get("match") for r in readback):
            return False, "push: the read-back does not match the plan", figures
        self._verified_t = figures["verified_t"]
        return True, f"{result.message}; read back equal", figures

    def _verify_window(self) -> float | None:
        """The verify step's window (None: no verify step): ``window_s`` rounded to
        whole periods of the multisine (EXC_PERIOD), so that before and after hold the
        same excitation whatever its phase."""
        verify = next((s for s in self.card.steps if s.kind == "verify"), None)
        if verify is None:
            return None
        window = float(verify.settings["window_s"])
        period = P.value_or_default(self.session.snapshot().params, P.EXC_PERIOD)
        if period > 0:
            window = max(1, round(window / period)) * period
        return window

    def _window(self, t0: float, t1: float) -> dict[str, Any]:
        """The window's figures: RMS roll and pitch rate (deg/s) and mean fit residual
        (rad/s^2) per axis, each with the standard error of its ``BLOCK_S`` blocks
        (turbulence is correlated over about half a second: blocks of a second are
        nearly independent), so a change can be judged against the window's own
        noise."""
        rows = [r for r in list(self._history) if t0 <= r[0] <= t1]
        out: dict[str, Any] = {"samples": len(rows), "from_t": round(t0, 2),
                               "to_t": round(t1, 2), "rate_rms_deg_s": {},
                               "rate_rms_se_deg_s": {}, "residual_rad_s2": {},
                               "residual_se_rad_s2": {}}
        if len(rows) < 3:
            return out
        t = np.array([r[0] for r in rows])
        block = np.floor((t - t0) / BLOCK_S).astype(int)
        rates = {"roll": np.array([r[1] for r in rows]), "pitch": np.array([r[2] for r in rows])}
        for axis, x in rates.items():
            per_block = [float(np.sqrt(np.mean(x[block == k] ** 2)))
                         for k in np.unique(block)]
            out["rate_rms_deg_s"][axis] = round(math.degrees(float(np.sqrt(np.mean(x ** 2)))),
                                                3)
            out["rate_rms_se_deg_s"][axis] = round(math.degrees(_se(per_block)), 3)
            values = [(k, r[3][axis]) for k, r in zip(block, rows, strict=True) if axis in r[3]]
            if values:
                res = np.array([v for _k, v in values])
                keys = np.array([k for k, _v in values])
                per_block = [float(np.mean(res[keys == k])) for k in np.unique(keys)]
                out["residual_rad_s2"][axis] = round(float(np.mean(res)), 4)
                out["residual_se_rad_s2"][axis] = round(_se(per_block), 4)
        return out

    def _step_verify(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        s = step.settings
        pushed, verified = self._push_t, self._verified_t
        if pushed is None or verified is None:
            return False, "no verified push earlier in this card to compare with", {}
        window = self._verify_window() or s["window_s"]
        before = self._window(pushed - window, pushed)
        start, end = verified + s["settle_s"], verified + s["settle_s"] + window
        if not self._until(lambda snap: (snap.vehicle_time_s or 0.0) >= end, s["timeout_s"]):
            return False, "the window after the push did not fill (no telemetry)", {
                "before": before}
        after = self._window(start, end)
        figures = {"before": before, "after": after, "tolerance": s["tolerance"],
                   "window_s": window}
        if before.get("samples", 0) < 3 or after.get("samples", 0) < 3:
            return False, "too few samples in a window to compare", figures
        worse = []
        for kind, se in (("rate_rms_deg_s", "rate_rms_se_deg_s"),):
            for axis, b in before[kind].items():
                a = after[kind].get(axis)
                if a is None or b <= 0:
                    continue
                # worse: by more than the tolerance and than twice the noise of the
                # difference (the windows' own block-to-block spread)
                noise = 2.0 * math.hypot(before[se][axis], after[se].get(axis, 0.0))
                if a - b > max(s["tolerance"] * b, noise):
                    worse.append(f"{axis} {kind}: {b:g} -> {a:g} (noise ±{noise:.2g})")
        words = (f"tracking error roll {before['rate_rms_deg_s']['roll']:g} -> "
                 f"{after['rate_rms_deg_s']['roll']:g} deg/s, pitch "
                 f"{before['rate_rms_deg_s']['pitch']:g} -> "
                 f"{after['rate_rms_deg_s']['pitch']:g} deg/s; residual " + ", ".join(
                     f"{axis} {b:g} -> {after['residual_rad_s2'].get(axis, float('nan')):g}"
                     for axis, b in before["residual_rad_s2"].items()) + " rad/s²")
        if worse:
            return False, "worse after the push: " + "; ".join(worse), figures
        return True, words, figures

    def _step_fault(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        s = step.settings
        motor = s["motor"]
        if self._excited_t is not None:
            # the change detector learns the excited flight's equation error first
            ready_t = self._excited_t + s["after_excited_s"]
            self._until(lambda snap: (snap.vehicle_time_s or 0.0) >= ready_t, step.timeout_s)
        scale = P.value_or_default(self.session.snapshot().params, P.FAIL_MOT_SCALE)
        what = f"cut motor {motor} to {100 * scale:.0f} % of its output"
        if not self._await_confirmation(step, what, row):
            return False, f"{what}: not confirmed within {step.timeout_s:g} s", {}
        known = {e.id for e in self.session.snapshot().events}
        cut_wall = self._clock()
        result = self.session.inject_fault(motor, self.who, confirm=True)
        if not result.ok:
            return False, f"fault: {result.message}", {}
        figures: dict[str, Any] = {"motor": motor, "cut_t": self._vehicle_t()}

        def new_events(snap: Any, kind: str) -> list:
            return [e for e in snap.events if e.id not in known and e.kind == kind]

        try:
            detected = self._until(lambda snap: any(e.motor == motor for e in new_events(
                snap, "loss")), s["detect_within_s"])
            losses = new_events(self.session.snapshot(), "loss")
            figures["losses"] = [{"source": e.source, "motor": e.motor, "text": e.text}
                                 for e in losses]
            figures["other_events"] = [
                {"source": e.source, "kind": e.kind, "motor": e.motor, "text": e.text}
                for e in self.session.snapshot().events if e.id not in known
                and e.kind != "loss"]
            named = [e for e in losses if e.motor == motor]
            if detected and named:
                figures["detection_s"] = round(
                    min((e.detected_wall_s or self._clock()) for e in named) - cut_wall, 2)
            self._sleep(s["hold_s"])
        finally:
            cleared = self.session.clear_fault(self.who)
        figures["cleared"] = cleared.ok
        if not cleared.ok:
            return False, f"clear fault: {cleared.message}", figures
        if not detected:
            return False, f"motor {motor}'s loss not named within {s['detect_within_s']:g} s", \
                figures
        known |= {e.id for e in losses}
        at_clear = {e.id for e in self.session.snapshot().events}
        recovered = self._until(lambda snap: any(e.motor == motor for e in new_events(
            snap, "recovery")), s["recover_within_s"])
        after_clear = [e for e in self.session.snapshot().events if e.id not in known]
        recoveries = [e for e in after_clear if e.kind == "recovery"]
        figures["recoveries"] = [{"source": e.source, "motor": e.motor, "text": e.text}
                                 for e in recoveries]
        figures["other_events_after_clear"] = [
            {"source": e.source, "kind": e.kind, "motor": e.motor, "text": e.text}
            for e in after_clear if e.kind != "recovery" and e.id not in at_clear]
        wrong = [e for e in recoveries + losses if e.motor not in (None, motor)]
        if not recovered:
            return False, f"motor {motor}'s recovery not named within " \
                          f"{s['recover_within_s']:g} s", figures
        if wrong:
            return False, "an event named another motor: " + "; ".join(e.text for e in wrong), \
                figures
        return True, (f"motor {motor}: loss named in {figures.get('detection_s', '?')} s, "
                      "recovery named after the clear"), figures

    def _step_excitation_off(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        result = self.session.set_excitation(False, self.who)
        if not result.ok:
            return False, f"excitation off: {result.message}", {}
        self._excitation_ours = False
        ok = self._until(lambda snap: snap.vehicle.excitation is False, step.timeout_s)
        return ok, result.message if ok else "the vehicle's EXC_ENABLE did not read 0", \
            dict(result.detail)

    def _step_export(self, step: Step, row: dict) -> tuple[bool, str, dict]:
        folder = getattr(self.session, "record_dir", None)
        if folder is None:
            return False, "this session is not recorded: nothing to export", {}
        given = step.settings["path"] or self._export_path
        path = Path(given) if given else Path(folder).parent / f"{Path(folder).name}.zip"
        # The archive's report shows the card with this step done: the record goes in
        # first (if writing fails, there is no archive to hold the claim).
        with self._lock:
            row["figures"] = {"archive": str(path)}
            row["state"] = "passed"
            row["message"] = f"archive {path}"
            row["ended_wall_s"] = self._clock()
            row["duration_s"] = round(row["ended_wall_s"] - row["started_wall_s"], 3)
        record = self.result()
        rest = record["steps"][row["index"] + 1:]
        if not rest and all(r["state"] in ("passed", "skipped") for r in record["steps"]):
            record.update(state="passed", passed=True)
        recorder = getattr(self.session, "recorder", None)
        if recorder is not None:
            recorder.event({"wall_time_s": self._clock(), "card": record})
        try:
            written = self.session.export(path)
        except (OSError, ValueError) as exc:
            return False, f"export: {exc}", {"archive": str(path)}
        return True, f"archive {written}", {"archive": str(written)}
