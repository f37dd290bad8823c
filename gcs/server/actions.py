"""Operator actions: what the operator asks for, turned into MAVLink exchanges that the
vehicle must confirm, each recorded with who asked and what came of it.

Every action returns an ``ActionResult``; one that did not happen says why in a typed
``Refusal`` (the REST API maps ``UNCONFIRMED`` to 428, the others to 409). Dangerous
actions (a fault, a model push, the adaptive mode) need ``confirm=True``; without it
nothing is sent, and the attempt is still in the operator log. The caller (REST,
dashboard) has checked the operator token; ``who`` names the caller.

- excitation on/off: PARAM_SET EXC_ENABLE, confirmed by the PARAM_VALUE answer;
- adaptive mode: PARAM_SET FTR_ADAPT (confirmed to switch on);
- fault: MAV_CMD_INJECT_FAILURE on one motor (confirmed), clear: FAILURE_TYPE_OK;
- push: pinned to a reviewed plan. ``plan_push(source)`` makes a ``PushPlan`` (an id,
  each row's value as the wire carries it, its ±2σ and its flags) and keeps it;
  ``push_plan(id)`` sends exactly that plan's rows, staged, committed together and read
  back (``gcs.telemetry.params.ParamClient.push_model``). Rows that are not trustworthy
  (the axis's verdict is not usable, the term is poorly determined, the value is out
  of the vehicle's range) are left out unless the operator includes them by name; a
  plan whose review no longer holds (the vehicle's values changed since, or it is
  older than ``PLAN_LIFETIME_S``) or that is unknown is refused.

One action at a time per vehicle. An action that sends anything takes the vehicle
for itself until it has its answer: a second one waits for it (at most ``wait_s``,
10 s, then it is refused as ``BUSY`` with what holds the vehicle and since when, and
nothing is sent), then is judged on what the vehicle holds *after* the first: a plan
reviewed before another push changed the vehicle's values is refused as ``STALE``
(naming that push), so of two different plans pushed at once the first is pushed
and the second refused. A plan is pushed once (``gcs.server.pushes``): a second
request for a plan whose push is under way waits for it and gets its outcome (marked
``already_pushed``); one for a plan already pushed is refused; after a failure the
plan may be tried again. Whoever's pushed model another push, another station's
commit, the adaptive mode or a reboot replaces is told (a ``Notice``, and a ``push
replaced`` line in the operator log addressed to them). Quick refusals (a missing
confirmation, an action the vehicle lacks, a bad motor) need not wait.

A reboot (``gcs.telemetry.reboot``) in the middle of an action is named in its
outcome (``INTERRUPTED``: what the vehicle holds is being re-read), whether it
stopped the action or came after the vehicle's answer. A push stops before its
commit (``ParamClient.push_model``'s ``interrupted``). An action the vehicle stopped
answering in the middle of (it had spoken within a second of the start, and has been
silent for longer than an answer's wait) waits up to ``REBOOT_WAIT_S`` for it to
speak again, so that its outcome can say whether it rebooted or the link came back
without one. Plans made before a reboot are stale, and no plan is made while the
vehicle's values are being re-read. Nothing that changes the vehicle is sent (or sent
again) to a vehicle whose boot is in doubt: before each send of a set or a command
the clients ask ``_gate``, which holds the send while the vehicle's boot clock has not
been heard going on for ``CLOCK_HEARD_S`` (it fell silent), for at most an answer's
wait: a vehicle still silent then is not sent to (a reboot takes seconds, and a retry
sent at the end of the hold landed in the new boot), and once the vehicle rebooted
since the action began the action stops, so that a retry never lands in the rebooted
vehicle.

What the vehicle offers decides first (``capabilities()``, ``gcs.contract.autopilots``):
an action it lacks (no NDI to push into on ArduPilot, no multisine of ours on PX4...)
is refused as ``INVALID`` with the reason, and nothing is sent; the contract's
parameters are never assumed on another autopilot. A fault on PX4 is PX4's own
MAV_CMD_INJECT_FAILURE with FAILURE_TYPE_OFF (the motor stops: PX4 has no "scaled"
motor failure); on the contract's vehicle FAILURE_TYPE_WRONG (scaled by FAIL_MOT_SCALE).
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from gcs.contract import parameters as P
from gcs.contract.autopilots import Capabilities, capabilities_of_contract
from gcs.contract.commands import MAV_CMD_INJECT_FAILURE, MavResult, describe_result
from gcs.controller.mixer import check_model
from gcs.estimator.model import AxisEstimate, ModelParams, RegressionModel
from gcs.estimator.verdict import Verdict
from gcs.server.pushes import PushLedger, PushRecord
from gcs.server.state import (
    SOURCES,
    ActionResult,
    Notice,
    OperatorEvent,
    PushedModel,
    Refusal,
    wall_clock,
)
from gcs.telemetry.commands import CommandClient, CommandError, CommandInterrupted
from gcs.telemetry.params import (
    ParamClient,
    ParamError,
    ParamInterrupted,
    ParamRefused,
    f32,
    same_at_f32,
    validate_push,
)

MOTORS = (1, 2, 3, 4)
PLAN_LIFETIME_S = 300.0
"""A reviewed plan older than this is refused: review again."""
PLANS_KEPT = 32
OUT_OF_RANGE = "out of the vehicle's range"
POORLY_DETERMINED = "poorly determined"
WAIT_S = 10.0
"""An action waits this long at most for the one holding the vehicle, then is BUSY."""
REBOOT_WAIT_S = 10.0
"""An action the vehicle fell silent in waits this long for it to speak again."""
SPOKE_S = 1.0
"""The vehicle spoke within this long of an action's start: it was there."""
CLOCK_HEARD_S = 0.5
"""A send waits while the vehicle's boot clock has not been heard for this long."""


@dataclass(frozen=True)
class VehicleEpoch:
    """What the actions know of the vehicle's life, now: ``boot`` counts the reboots
    seen, ``reboot`` says the latest in words (None: none); ``rereading`` why its
    values are not known now (None: they are); ``silent_s`` the seconds since its last
    message and ``clock_s`` since its boot clock was last read going on as before
    (None: never heard; ``gcs.telemetry.reboot``)."""

    boot: int = 0
    reboot: str | None = None
    rereading: str | None = None
    silent_s: float | None = None
    clock_s: float | None = None


@dataclass(frozen=True)
class _Holder:
    action: str
    who: str
    since_wall_s: float


@dataclass(frozen=True)
class PlanRow:
    """One parameter of a push plan.

    name: the vehicle's parameter (``NDI_BR``); parameter, axis: the model's term.
    before: what the vehicle holds now (None: not known). after: the value the push
    sends, as the wire carries it (float32). sigma: its one-sigma standard error.
    relative_change: ``after / before - 1`` (None without a meaningful before).
    flags: why the row is not trustworthy (empty: it is). included: sent by default.
    """

    name: str
    parameter: str
    axis: str
    before: float | None
    after: float
    sigma: float
    relative_change: float | None
    flags: tuple[str, ...]
    included: bool


@dataclass(frozen=True)
class PushPlan:
    """A reviewable push: its id, whose estimates, when, and its rows in order.
    ``problems``: what the vehicle's model check would refuse in the default push."""

    id: str
    source: str
    created_wall_s: float
    rows: tuple[PlanRow, ...]
    problems: tuple[str, ...] = ()
    boot: int = field(default=0, compare=False)
    """The vehicle's reboots seen when the plan was made: a reboot since makes it stale."""

    def values(self, include: Iterable[str] = ()) -> dict[str, float]:
        """What a push of this plan sends: the included rows, and those named."""
        named = set(include)
        return {r.name: r.after for r in self.rows if r.included or r.name in named}


def _relative(before: float | None, after: float) -> float | None:
    if before is None or not math.isfinite(before) or before == 0.0:
        return None
    return after / before - 1.0


class OperatorActions:
    """The actions of one session.

    ``params()`` is what the station knows of the vehicle's parameters and
    ``params_changed(values)`` tells it of confirmed new values; ``estimates(source)``
    are that source's latest estimates and ``verdicts(source)`` the verdicts on them;
    ``record(event)`` writes the operator log; ``clock()`` is the wall clock and
    ``vehicle_clock()`` the vehicle's (None before telemetry); ``epoch()`` what is
    known of the vehicle's reboots (``VehicleEpoch``); ``wait_s``: how long an action
    waits for the one holding the vehicle (module docstring).
    """

    def __init__(self, link: Any, model: RegressionModel, *, timeout_s: float,
                 params: Callable[[], Mapping[str, float]],
                 params_changed: Callable[[Mapping[str, float]], None],
                 estimates: Callable[[str], Mapping[str, AxisEstimate]],
                 verdicts: Callable[[str], Mapping[str, Verdict]],
                 record: Callable[[OperatorEvent], None],
                 clock: Callable[[], float],
                 vehicle_clock: Callable[[], float | None] = lambda: None,
                 capabilities: Callable[[], Capabilities] = capabilities_of_contract,
                 epoch: Callable[[], VehicleEpoch] = VehicleEpoch,
                 wait_s: float = WAIT_S, reboot_wait_s: float = REBOOT_WAIT_S,
                 ) -> None:
        if not (math.isfinite(wait_s) and wait_s >= 0):
            raise ValueError(f"wait_s must be a finite number >= 0, got {wait_s!r}")
        self.model = model
        self.timeout_s = float(timeout_s)
        self.wait_s = float(wait_s)
        self.reboot_wait_s = float(reboot_wait_s)
        self._param_client = ParamClient(link, timeout_s=timeout_s, gate=self._gate)
        self._commands = CommandClient(link, timeout_s=timeout_s, gate=self._gate)
        self._params = params
        self._params_changed = params_changed
        self._estimates = estimates
        self._verdicts = verdicts
        self._record = record
        self._plans: OrderedDict[str, PushPlan] = OrderedDict()
        self._plans_lock = threading.Lock()
        self._clock = clock
        self._vehicle_clock = vehicle_clock
        self._capabilities = capabilities
        self._epoch = epoch
        self._injected: set[int] = set()
        self._vehicle = threading.Lock()  # one action on the vehicle at a time
        self._holder: _Holder | None = None
        self._action_boot = 0  # the vehicle's boot when the action holding it began
        self.pushes = PushLedger(clock)

    @property
    def injected_faults(self) -> tuple[int, ...]:
        """Motors this station cut (the vehicle accepted) and has not cleared since."""
        return tuple(sorted(self._injected))

    @property
    def busy(self) -> str | None:
        """What holds the vehicle now, in words (None: nothing)."""
        holder = self._holder
        if holder is None:
            return None
        return f"{holder.action} by {holder.who} since {wall_clock(holder.since_wall_s)}"

    # -- what the session tells the actions -------------------------------------------
    def vehicle_rebooted(self, words: str) -> list[str]:
        """The vehicle rebooted (``words``): what this station had set on it that the
        reboot undid, in words (the faults it injected are forgotten: a reboot clears
        an injected failure; the pushed model's operator is told)."""
        lost = []
        if self._injected:
            lost.append("the fault injected on motor "
                        + ", ".join(map(str, sorted(self._injected)))
                        + " (a reboot clears it; not confirmed since)")
            self._injected.clear()
        flown = self.pushes.flown
        notice = self.pushes.rebooted(words)
        if notice is not None and flown is not None:
            lost.append(f"the model of plan {flown.plan} pushed by {flown.who} at "
                        f"{wall_clock(flown.pushed_wall_s)}")
            self._tell(notice)
        return lost

    def vehicle_value(self, name: str, value: float) -> None:
        """A value the vehicle announced: tells the pushed model's operator if it shows
        that model replaced (``gcs.server.pushes``)."""
        notice = self.pushes.heard(name, value, self._params())
        if notice is not None:
            self._tell(notice)

    # -- the actions ------------------------------------------------------------------
    def set_excitation(self, on: bool, who: str) -> ActionResult:
        request = {"on": bool(on)}
        lacking = self._lacking("excitation", who, request)
        if lacking is not None:
            return lacking
        return self._exclusive("excitation", who, request, lambda: self._set_param(
            "excitation", P.EXC_ENABLE, 1.0 if on else 0.0))

    def set_excitation_settings(self, who: str, amplitude_us: float | None = None,
                                amplitude_yaw_us: float | None = None,
                                axes: int | None = None) -> ActionResult:
        """The multisine's amplitudes and axes (EXC_AMP_RP, EXC_AMP_Y, EXC_AXES), each
        set and confirmed by the vehicle's answer, in that order, as one action; the
        first refusal stops (and is the result)."""
        wanted = [(name, value) for name, value in ((P.EXC_AMP_RP, amplitude_us),
                                                    (P.EXC_AMP_Y, amplitude_yaw_us),
                                                    (P.EXC_AXES, axes)) if value is not None]
        request = {name: value for name, value in wanted}

        def run() -> ActionResult:
            confirmed: dict[str, float] = {}
            for name, value in wanted:
                result = self._set_param("excitation settings", name, float(value))
                if not result.ok:
                    if confirmed:
                        result = replace(result, message=f"{result.message} (confirmed "
                                         f"before it: {_words(confirmed)})",
                                         detail={**result.detail, "confirmed": confirmed})
                    return result
                confirmed.update(result.detail)
            words = _words(confirmed) or "nothing to set"
            return ActionResult(True, "excitation settings",
                                f"{words} (confirmed by the vehicle)", confirmed)

        return self._exclusive("excitation settings", who, request, run)

    def set_adaptive(self, on: bool, who: str, confirm: bool = False) -> ActionResult:
        request = {"on": bool(on), "confirm": bool(confirm)}
        lacking = self._lacking("adaptive", who, request)
        if lacking is not None:
            return lacking
        if on and not confirm:
            return self._unconfirmed("adaptive", who, request,
                                     "onboard estimates will drive the NDI")
        return self._exclusive("adaptive", who, request, lambda: self._set_param(
            "adaptive", P.FTR_ADAPT, 1.0 if on else 0.0))

    def inject_fault(self, motor: int, who: str, confirm: bool = False) -> ActionResult:
        request = {"motor": motor, "confirm": bool(confirm)}
        if motor not in MOTORS:
            return self._done(who, "fault", request, _refused(
                "fault", f"motor must be 1..4, got {motor!r}", Refusal.INVALID))
        lacking = self._lacking("fault", who, request)
        if lacking is not None:
            return lacking
        caps = self._capabilities()
        if not confirm:
            return self._unconfirmed("fault", who, request,
                                     f"motor {motor}: {caps.fault_note}" if caps.fault_note
                                     else f"motor {motor} output cut to {P.FAIL_MOT_SCALE}")

        def run() -> ActionResult:
            result = self._command("fault", lambda: self._commands.inject_failure(
                motor, caps.fault_type))
            if result.ok and self._same_boot():  # (a reboot since cleared it)
                self._injected.add(motor)
            return result

        return self._exclusive("fault", who, request, run)

    def clear_fault(self, who: str) -> ActionResult:
        lacking = self._lacking("fault", who, {}, "clear fault")
        if lacking is not None:
            return lacking

        def run() -> ActionResult:
            result = self._command("clear fault", lambda: self._commands.clear_failure(0))
            if result.ok and self._same_boot():
                self._injected.clear()
            return result

        return self._exclusive("clear fault", who, {}, run)

    def acknowledge(self, event_id: int, who: str,
                    acknowledge: Callable[[int, str], Any]) -> ActionResult:
        """Mark change event ``event_id`` as seen (``acknowledge`` is the event log's);
        nothing goes to the vehicle, so it never waits for it."""
        request = {"event": event_id}
        try:
            event = acknowledge(event_id, who)
        except KeyError:
            return self._done(who, "acknowledge", request, _refused(
                "acknowledge", f"no change event {event_id}", Refusal.INVALID))
        return self._done(who, "acknowledge", request, ActionResult(
            True, "acknowledge", f"event {event_id} acknowledged: {event.text}",
            {"event": event_id, "acknowledged_by": event.acknowledged_by}))

    def plan_push(self, source: str = "station") -> PushPlan:
        """A push plan of ``source``'s estimates, kept for ``push_plan`` (ValueError when
        that source has no estimate or the vehicle's parameters are not known: not yet,
        or not since a reboot)."""
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        offered = self._capabilities().action("push")
        if not offered.available:
            raise ValueError(f"push: {offered.reason}")
        epoch = self._epoch()
        if epoch.rereading:
            raise ValueError(epoch.rereading)
        current = dict(self._params())
        if not current:
            raise ValueError("the vehicle's parameters are not known yet")
        estimates, verdicts = self._estimates(source), self._verdicts(source)
        if not estimates:
            raise ValueError(f"no {source} estimate to push yet")
        rows = []
        for axis in self.model.axes:
            est = estimates.get(axis.axis)
            if est is None:
                continue
            verdict = verdicts.get(axis.axis)
            sigmas = est.named_sigmas()
            for parameter, value in est.named().items():
                name = P.model_param_name(parameter)
                after = f32(value)
                flags = []
                if verdict is None or not verdict.usable:
                    flags.append(f"{axis.axis}: {verdict.word if verdict else 'no verdict'}")
                elif parameter in verdict.poorly_determined:
                    flags.append(POORLY_DETERMINED)
                low, high = P.MODEL_PARAM_RANGE
                if not low <= after <= high:
                    flags.append(OUT_OF_RANGE)
                before = current.get(name)
                rows.append(PlanRow(name, parameter, axis.axis, before, after,
                                    float(sigmas[parameter]), _relative(before, after),
                                    tuple(flags), not flags))
        plan = PushPlan(secrets.token_hex(6), source, self._clock(), tuple(rows),
                        boot=epoch.boot)
        plan = replace(plan, problems=tuple(self._model_problems(plan.values(), current)))
        with self._plans_lock:
            self._plans[plan.id] = plan
            while len(self._plans) > PLANS_KEPT:
                self._plans.popitem(last=False)
        return plan

    def push_plan(self, plan_id: str, who: str, confirm: bool = False,
                  include: Iterable[str] = ()) -> ActionResult:
        """Send exactly the reviewed plan ``plan_id`` (its included rows, plus the rows
        named in ``include``), commit them together, read them back; once (module
        docstring)."""
        include = tuple(include)
        request = {"plan": plan_id, "confirm": bool(confirm), "include": list(include)}
        lacking = self._lacking("push", who, request)
        if lacking is not None:
            return lacking
        with self._plans_lock:
            plan = self._plans.get(plan_id)
        problem = self._plan_problem(plan, plan_id, include)
        if problem is not None and not (confirm and problem[1] == Refusal.INVALID
                                        and plan is None):
            return self._done(who, "push", request, _refused("push", *problem))
        if not confirm:
            assert plan is not None
            return self._unconfirmed("push", who, request,
                                     f"{len(plan.values(include))} NDI parameters change "
                                     "together")
        record, ours = self.pushes.claim(plan_id, who)
        if not ours:
            return self._already(record, who, request)
        if plan is None:  # unknown, and no push of it on record
            result = self._done(who, "push", request, _refused("push", *problem))
            self.pushes.finish(record, result)
            return result
        try:
            result = self._exclusive("push", who, request,
                                     lambda: self._push(plan, include, who))
        except BaseException:
            self.pushes.finish(record, _refused("push", "the push raised", Refusal.FAILED))
            raise
        self.pushes.finish(record, result)
        return result

    # -- internals --------------------------------------------------------------------
    def _push(self, plan: PushPlan, include: tuple[str, ...], who: str) -> ActionResult:
        """The push itself, holding the vehicle: judged again on what it holds now."""
        problem = self._plan_problem(plan, plan.id, include)
        if problem is not None:
            return _refused("push", *problem)
        values = plan.values(include)
        self.pushes.pushing = True
        try:
            pushed = self._param_client.push_model(values, model=self.model)
        except ValueError as exc:
            return _refused("push", str(exc), Refusal.INVALID)
        except ParamError as exc:
            return _refused("push", str(exc), _why(exc))
        finally:
            self.pushes.pushing = False
        self._confirmed(pushed.after)
        with self._plans_lock:
            self._plans.pop(plan.id, None)  # a plan is pushed once
        readback = [{"name": r.name, "expected": r.after, "read": pushed.after[r.name],
                     "match": same_at_f32(pushed.after[r.name], r.after)}
                    for r in plan.rows if r.name in values]
        previous = self.pushes.flown
        notice = self.pushes.pushed(PushedModel(
            plan.id, plan.source, who, self._clock(), dict(pushed.after),
            pushed.commits_after))
        detail = {"plan": plan.id, "source": plan.source, "readback": readback,
                  "after": dict(pushed.after), "before": dict(pushed.before),
                  "commits": pushed.commits_after}
        message = f"{len(values)} parameters of plan {plan.id} pushed and read back"
        if previous is not None and previous.state == "flown":
            detail["replaced"] = {"plan": previous.plan, "who": previous.who,
                                  "pushed_wall_s": previous.pushed_wall_s}
            message += (f"; it replaced plan {previous.plan} pushed by {previous.who} at "
                        f"{wall_clock(previous.pushed_wall_s)}")
        if notice is not None:
            self._tell(notice)
        return ActionResult(True, "push", message, detail)

    def _already(self, record: PushRecord, who: str, request: dict) -> ActionResult:
        """The answer to a request for a plan whose push is under way (its outcome,
        once known) or done (refused: a plan is pushed once)."""
        under_way = not record.done.is_set()
        if under_way and not record.done.wait(self.wait_s + 60.0 * self.timeout_s):
            return self._done(who, "push", request, _refused(
                "push", f"plan {record.plan} is being pushed by {record.who} (since "
                f"{wall_clock(record.started_wall_s)}): not pushed again", Refusal.BUSY))
        first = record.result
        assert first is not None
        by = f"{record.who} at {wall_clock(record.started_wall_s)}"
        if under_way:  # asked while it was pushed: its outcome, not a second push
            result = replace(first, message=f"plan {record.plan} is pushed once: this "
                             f"request came while {by} pushed it, whose outcome this is: "
                             f"{first.message}",
                             detail={**first.detail, "already_pushed": True,
                                     "pushed_by": record.who})
        else:
            result = _refused("push", f"plan {record.plan} was already pushed by {by}: "
                              "a plan is pushed once (review a new plan)", Refusal.INVALID)
            result = replace(result, detail={"already_pushed": True,
                                             "pushed_by": record.who, "plan": record.plan})
        return self._done(who, "push", request, result)

    def _exclusive(self, action: str, who: str, request: dict,
                   run: Callable[[], ActionResult]) -> ActionResult:
        """``run()`` with the vehicle to itself (module docstring), its outcome naming a
        reboot that interrupted it, recorded."""
        if not self._vehicle.acquire(timeout=self.wait_s):
            holder = self.busy or "another action"
            return self._done(who, action, request, _refused(
                action, f"the vehicle is busy with {holder} (waited {self.wait_s:g} s): "
                "nothing sent, try again", Refusal.BUSY))
        try:
            self._holder = _Holder(action, who, self._clock())
            before = self._epoch()
            self._action_boot = before.boot
            result = self._interruption(action, before, run())
            return self._done(who, action, request, result)
        finally:
            self._holder = None
            self._vehicle.release()

    def _interruption(self, action: str, before: VehicleEpoch,
                      result: ActionResult) -> ActionResult:
        """``result`` naming a reboot during the action, or the vehicle's silence."""
        now = self._epoch()
        spoke = _quiet_s(before) is not None and _quiet_s(before) <= SPOKE_S
        if now.boot == before.boot and not result.ok and spoke and (
                _quiet_s(now) or 0.0) > self.timeout_s:
            # it fell silent during the action: a reboot, or the link? wait to tell (its
            # clock heard going on again, or the reboot confirmed: not its first packet)
            deadline = time.monotonic() + self.reboot_wait_s
            while time.monotonic() < deadline:
                now = self._epoch()
                if now.boot != before.boot or (_quiet_s(now) or 0.0) <= SPOKE_S:
                    break
                time.sleep(0.05)
        if now.boot != before.boot:
            said = result.message
            if result.ok:
                said = (f"the vehicle answered ({said}) but the reboot may have undone it; "
                        "see what it holds once re-read")
                if action == "push":
                    notice = self.pushes.rebooted(now.reboot or "a reboot")
                    if notice is not None:
                        self._tell(notice)
            message = said if now.reboot and now.reboot in said else (
                f"interrupted: {now.reboot}; {said}")
            return ActionResult(False, action, message,
                                {**result.detail, "reboot": now.reboot},
                                Refusal.INTERRUPTED)
        if not result.ok and (_quiet_s(now) or 0.0) > self.timeout_s:
            return replace(result, message=(
                f"{result.message}; the vehicle has been silent for {_quiet_s(now):.1f} s: "
                "a lost link or a reboot (the station says which once it speaks again)"))
        return result

    def _gate(self) -> str | None:
        """Asked before each send of a set or a command (module docstring): None to
        send; the reboot, in words, once the vehicle rebooted since the action began.
        Holds the send (at most ``timeout_s``) while its boot is in doubt, and does not
        send it if the doubt outlasts the hold: a vehicle silent that long may be
        booting again (a retry sent after 1 s of a 2 s reboot landed in the new boot
        and staged the old boot's value there)."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            now = self._epoch()
            if now.boot != self._action_boot:
                return now.reboot or "the vehicle rebooted"
            age = _quiet_s(now)
            if age is None or age <= CLOCK_HEARD_S:
                return None
            if time.monotonic() >= deadline:
                return (f"the vehicle has been silent for {age:.1f} s: a lost link or a "
                        "reboot, not known which; not sent, so nothing lands in a vehicle "
                        "booting again")
            time.sleep(0.02)

    def _confirmed(self, values: Mapping[str, float]) -> None:
        """Tell the session of values the vehicle confirmed, unless it rebooted since
        the action began (then the answer may be the old boot's: the re-read says)."""
        if self._same_boot():
            self._params_changed(values)

    def _same_boot(self) -> bool:
        """Whether the vehicle has not rebooted since the action holding it began."""
        return self._epoch().boot == self._action_boot

    def _tell(self, notice: Notice) -> None:
        """A notice in the operator log, addressed to its operator."""
        self._record(OperatorEvent(notice.wall_time_s, notice.to, "push replaced",
                                   {"plan": notice.plan}, False, notice.text, None,
                                   self._vehicle_clock()))

    def _lacking(self, action: str, who: str, request: dict,
                 label: str | None = None) -> ActionResult | None:
        """The refusal of an action this vehicle does not offer (None: it does)."""
        offered = self._capabilities().action(action)
        if offered.available:
            return None
        label = label or action
        return self._done(who, label, request, _refused(
            label, f"not on this vehicle: {offered.reason}", Refusal.INVALID))

    def _done(self, who: str, action: str, request: dict, result: ActionResult) -> ActionResult:
        self._record(OperatorEvent(self._clock(), who, action, request, result.ok,
                                   result.message, result.refusal, self._vehicle_clock()))
        return result

    def _unconfirmed(self, action: str, who: str, request: dict,
                     consequence: str) -> ActionResult:
        return self._done(who, action, request, _refused(
            action, f"confirmation required: {consequence}; repeat with confirm",
            Refusal.UNCONFIRMED))

    def _set_param(self, action: str, name: str, value: float) -> ActionResult:
        try:
            confirmed = self._param_client.set(name, value)
        except ValueError as exc:
            return _refused(action, str(exc), Refusal.INVALID)
        except ParamError as exc:
            return _refused(action, str(exc), _why(exc))
        self._confirmed({name: confirmed})
        return ActionResult(True, action, f"{name} = {confirmed:g} (confirmed by the vehicle)",
                            {name: confirmed})

    def _command(self, action: str, send: Callable[[], int]) -> ActionResult:
        try:
            result = send()
        except ValueError as exc:
            return _refused(action, str(exc), Refusal.INVALID)
        except CommandInterrupted as exc:
            return _refused(action, str(exc), Refusal.INTERRUPTED)
        except CommandError as exc:
            return _refused(action, str(exc), Refusal.FAILED)
        text = describe_result(MAV_CMD_INJECT_FAILURE, result)
        if result != MavResult.ACCEPTED:
            return ActionResult(False, action, text, {"result": int(result)}, Refusal.REFUSED)
        return ActionResult(True, action, text, {"result": int(result)})

    def _plan_problem(self, plan: PushPlan | None, plan_id: str,
                      include: tuple[str, ...]) -> tuple[str, Refusal] | None:
        """Why ``plan`` cannot be pushed as asked, and the refusal's kind; or None."""
        if plan is None:
            return (f"unknown or already pushed plan {plan_id!r}: review a plan first",
                    Refusal.INVALID)
        age = self._clock() - plan.created_wall_s
        if age > PLAN_LIFETIME_S:
            return (f"plan {plan_id} is {age:.0f} s old (over {PLAN_LIFETIME_S:.0f} s): "
                    "review again", Refusal.STALE)
        epoch = self._epoch()
        if epoch.boot != plan.boot:
            return (f"plan {plan_id} is no longer current: {epoch.reboot} after it was "
                    "made: review again", Refusal.STALE)
        if epoch.rereading:
            return f"plan {plan_id} cannot be pushed now: {epoch.rereading}", Refusal.STALE
        rows = {r.name: r for r in plan.rows}
        for name in include:
            if name not in rows:
                return f"{name} is not a row of plan {plan_id}", Refusal.INVALID
            if OUT_OF_RANGE in rows[name].flags:
                return f"{name} = {rows[name].after:g} is {OUT_OF_RANGE}", Refusal.INVALID
        current = self._params()
        for r in plan.rows:
            now = current.get(r.name)
            if (r.before is None) != (now is None) or (
                    now is not None and not same_at_f32(now, r.before)):
                since = self.pushes.last_push_after(plan.created_wall_s)
                why = (f"{since.who} pushed plan {since.plan} at "
                       f"{wall_clock(since.pushed_wall_s)}, after it was made"
                       if since is not None else "the vehicle's values changed since it "
                                                 "was made")
                return (f"plan {plan_id} is no longer current: {why} ({r.name} "
                        f"{r.before} -> {now}): review again", Refusal.STALE)
        values = plan.values(include)
        if not values:
            return (f"plan {plan_id} has no trustworthy row to push (include rows by name)",
                    Refusal.INVALID)
        problems = self._model_problems(values, current)
        if problems:
            return ("the vehicle would refuse this model: " + "; ".join(problems),
                    Refusal.INVALID)
        return None

    def _model_problems(self, values: Mapping[str, float],
                        current: Mapping[str, float]) -> list[str]:
        """What the vehicle's model check would say of its current model with
        ``values`` written in (it refuses an unflyable commit, docs/architecture.md §5)."""
        if not values:
            return []
        named = {}
        for parameter in self.model.parameter_names:
            name = P.model_param_name(parameter)
            value = values.get(name, current.get(name))
            if value is None:
                return []  # the vehicle's model is not fully known: it will judge
            named[parameter] = float(value)
        try:
            validate_push(values, self.model)
            flown = ModelParams.from_named(self.model, named)
        except ValueError as exc:
            return [str(exc)]
        return check_model(flown, self.model.frame)


def _quiet_s(epoch: VehicleEpoch) -> float | None:
    """How long the vehicle has not been heard going on as before: since its boot clock
    was last read on course (a rebooted vehicle's first packets do not count until its
    reboot is confirmed), or its last message for a vehicle that sends no boot clock."""
    return epoch.clock_s if epoch.clock_s is not None else epoch.silent_s


def _words(values: Mapping[str, float]) -> str:
    return ", ".join(f"{k} = {v:g}" for k, v in values.items())


def _refused(action: str, message: str, refusal: Refusal) -> ActionResult:
    return ActionResult(False, action, message, {}, refusal)


def _why(exc: ParamError) -> Refusal:
    if isinstance(exc, ParamInterrupted):
        return Refusal.INTERRUPTED
    return Refusal.REFUSED if isinstance(exc, ParamRefused) else Refusal.FAILED
