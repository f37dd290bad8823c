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
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from gcs.contract import parameters as P
from gcs.contract.autopilots import Capabilities, capabilities_of_contract
from gcs.contract.commands import MAV_CMD_INJECT_FAILURE, MavResult, describe_result
from gcs.controller.mixer import check_model
from gcs.estimator.model import AxisEstimate, ModelParams, RegressionModel
from gcs.estimator.verdict import Verdict
from gcs.server.state import SOURCES, ActionResult, OperatorEvent, Refusal
from gcs.telemetry.commands import CommandClient, CommandError
from gcs.telemetry.params import (
    ParamClient,
    ParamError,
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
    ``vehicle_clock()`` the vehicle's (None before telemetry).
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
                 ) -> None:
        self.model = model
        self._param_client = ParamClient(link, timeout_s=timeout_s)
        self._commands = CommandClient(link, timeout_s=timeout_s)
        self._params = params
        self._params_changed = params_changed
        self._estimates = estimates
        self._verdicts = verdicts
        self._record = record
        self._plans: OrderedDict[str, PushPlan] = OrderedDict()
        self._clock = clock
        self._vehicle_clock = vehicle_clock
        self._capabilities = capabilities
        self._injected: set[int] = set()

    @property
    def injected_faults(self) -> tuple[int, ...]:
        """Motors this station cut (the vehicle accepted) and has not cleared since."""
        return tuple(sorted(self._injected))

    # -- the actions ------------------------------------------------------------------
    def set_excitation(self, on: bool, who: str) -> ActionResult:
        lacking = self._lacking("excitation", who, {"on": bool(on)})
        if lacking is not None:
            return lacking
        return self._set_param("excitation", who, {"on": bool(on)}, P.EXC_ENABLE,
                               1.0 if on else 0.0)

    def set_excitation_settings(self, who: str, amplitude_us: float | None = None,
                                amplitude_yaw_us: float | None = None,
                                axes: int | None = None) -> ActionResult:
        """The multisine's amplitudes and axes (EXC_AMP_RP, EXC_AMP_Y, EXC_AXES), each
        set and confirmed by the vehicle's answer, in that order; the first refusal
        stops (and is the result)."""
        confirmed: dict[str, float] = {}
        for name, value in ((P.EXC_AMP_RP, amplitude_us), (P.EXC_AMP_Y, amplitude_yaw_us),
                            (P.EXC_AXES, axes)):
            if value is None:
                continue
            result = self._set_param("excitation settings", who, {name: value}, name,
                                     float(value))
            if not result.ok:
                return result
            confirmed.update(result.detail)
        words = ", ".join(f"{k} = {v:g}" for k, v in confirmed.items()) or "nothing to set"
        return ActionResult(True, "excitation settings",
                            f"{words} (confirmed by the vehicle)", confirmed)

    def set_adaptive(self, on: bool, who: str, confirm: bool = False) -> ActionResult:
        request = {"on": bool(on), "confirm": bool(confirm)}
        lacking = self._lacking("adaptive", who, request)
        if lacking is not None:
            return lacking
        if on and not confirm:
            return self._unconfirmed("adaptive", who, request,
                                     "onboard estimates will drive the NDI")
        return self._set_param("adaptive", who, request, P.FTR_ADAPT, 1.0 if on else 0.0)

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
        result = self._command("fault", who, request,
                               lambda: self._commands.inject_failure(motor, caps.fault_type))
        if result.ok:
            self._injected.add(motor)
        return result

    def clear_fault(self, who: str) -> ActionResult:
        lacking = self._lacking("fault", who, {}, "clear fault")
        if lacking is not None:
            return lacking
        result = self._command("clear fault", who, {}, lambda: self._commands.clear_failure(0))
        if result.ok:
            self._injected.clear()
        return result

    def acknowledge(self, event_id: int, who: str,
                    acknowledge: Callable[[int, str], Any]) -> ActionResult:
        """Mark change event ``event_id`` as seen (``acknowledge`` is the event log's)."""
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
        that source has no estimate or the vehicle's parameters are not known yet)."""
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        offered = self._capabilities().action("push")
        if not offered.available:
            raise ValueError(f"push: {offered.reason}")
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
        plan = PushPlan(secrets.token_hex(6), source, self._clock(), tuple(rows))
        plan = replace(plan, problems=tuple(self._model_problems(plan.values(), current)))
        self._plans[plan.id] = plan
        while len(self._plans) > PLANS_KEPT:
            self._plans.popitem(last=False)
        return plan

    def push_plan(self, plan_id: str, who: str, confirm: bool = False,
                  include: Iterable[str] = ()) -> ActionResult:
        """Send exactly the reviewed plan ``plan_id`` (its included rows, plus the rows
        named in ``include``), commit them together, read them back."""
        include = tuple(include)
        request = {"plan": plan_id, "confirm": bool(confirm), "include": list(include)}
        lacking = self._lacking("push", who, request)
        if lacking is not None:
            return lacking
        plan = self._plans.get(plan_id)
        problem = self._plan_problem(plan, plan_id, include)
        if problem is not None:
            return self._done(who, "push", request, _refused("push", problem, Refusal.INVALID))
        assert plan is not None
        values = plan.values(include)
        if not confirm:
            return self._unconfirmed("push", who, request,
                                     f"{len(values)} NDI parameters change together")
        try:
            pushed = self._param_client.push_model(values, model=self.model)
        except ValueError as exc:
            return self._done(who, "push", request, _refused("push", str(exc), Refusal.INVALID))
        except ParamError as exc:
            return self._done(who, "push", request, _refused("push", str(exc), _why(exc)))
        self._params_changed(pushed.after)
        self._plans.pop(plan_id, None)  # a plan is pushed once
        readback = [{"name": r.name, "expected": r.after, "read": pushed.after[r.name],
                     "match": same_at_f32(pushed.after[r.name], r.after)}
                    for r in plan.rows if r.name in values]
        detail = {"plan": plan_id, "source": plan.source, "readback": readback,
                  "after": dict(pushed.after), "before": dict(pushed.before),
                  "commits": pushed.commits_after}
        return self._done(who, "push", request, ActionResult(
            True, "push", f"{len(values)} parameters of plan {plan_id} pushed and read back",
            detail))

    # -- internals --------------------------------------------------------------------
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

    def _set_param(self, action: str, who: str, request: dict, name: str,
                   value: float) -> ActionResult:
        try:
            confirmed = self._param_client.set(name, value)
        except ValueError as exc:
            return self._done(who, action, request, _refused(action, str(exc), Refusal.INVALID))
        except ParamError as exc:
            return self._done(who, action, request, _refused(action, str(exc), _why(exc)))
        self._params_changed({name: confirmed})
        return self._done(who, action, request, ActionResult(
            True, action, f"{name} = {confirmed:g} (confirmed by the vehicle)",
            {name: confirmed}))

    def _command(self, action: str, who: str, request: dict,
                 send: Callable[[], int]) -> ActionResult:
        try:
            result = send()
        except ValueError as exc:
            return self._done(who, action, request, _refused(action, str(exc), Refusal.INVALID))
        except CommandError as exc:
            return self._done(who, action, request, _refused(action, str(exc), Refusal.FAILED))
        text = describe_result(MAV_CMD_INJECT_FAILURE, result)
        if result != MavResult.ACCEPTED:
            return self._done(who, action, request, ActionResult(
                False, action, text, {"result": int(result)}, Refusal.REFUSED))
        return self._done(who, action, request, ActionResult(
            True, action, text, {"result": int(result)}))

    def _plan_problem(self, plan: PushPlan | None, plan_id: str,
                      include: tuple[str, ...]) -> str | None:
        """Why ``plan`` cannot be pushed as asked, or None."""
        if plan is None:
            return f"unknown or already pushed plan {plan_id!r}: review a plan first"
        age = self._clock() - plan.created_wall_s
        if age > PLAN_LIFETIME_S:
            return (f"plan {plan_id} is {age:.0f} s old (over {PLAN_LIFETIME_S:.0f} s): "
                    "review again")
        rows = {r.name: r for r in plan.rows}
        for name in include:
            if name not in rows:
                return f"{name} is not a row of plan {plan_id}"
            if OUT_OF_RANGE in rows[name].flags:
                return f"{name} = {rows[name].after:g} is {OUT_OF_RANGE}"
        current = self._params()
        for r in plan.rows:
            now = current.get(r.name)
            if (r.before is None) != (now is None) or (
                    now is not None and not same_at_f32(now, r.before)):
                return (f"the vehicle's {r.name} changed since plan {plan_id} was made "
                        f"({r.before} -> {now}): review again")
        values = plan.values(include)
        if not values:
            return f"plan {plan_id} has no trustworthy row to push (include rows by name)"
        problems = self._model_problems(values, current)
        if problems:
            return "the vehicle would refuse this model: " + "; ".join(problems)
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


def _refused(action: str, message: str, refusal: Refusal) -> ActionResult:
    return ActionResult(False, action, message, {}, refusal)


def _why(exc: ParamError) -> Refusal:
    return Refusal.REFUSED if isinstance(exc, ParamRefused) else Refusal.FAILED
