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
- push: the trusted estimates of one source staged, committed together and read back
  (``gcs.telemetry.params.ParamClient.push_model``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from gcs.contract import parameters as P
from gcs.contract.commands import MAV_CMD_INJECT_FAILURE, MavResult, describe_result
from gcs.estimator.model import AxisEstimate, RegressionModel
from gcs.server.state import SOURCES, ActionResult, OperatorEvent, Refusal
from gcs.telemetry.commands import CommandClient, CommandError
from gcs.telemetry.params import (
    DiffRow,
    ParamClient,
    ParamError,
    ParamRefused,
    plan_push,
    push_values,
)

MOTORS = (1, 2, 3, 4)


class OperatorActions:
    """The actions of one session.

    ``params()`` is what the station knows of the vehicle's parameters and
    ``params_changed(values)`` tells it of confirmed new values; ``estimates(source)``
    are that source's latest estimates; ``record(event)`` writes the operator log.
    """

    def __init__(self, link: Any, model: RegressionModel, *, timeout_s: float,
                 params: Callable[[], Mapping[str, float]],
                 params_changed: Callable[[Mapping[str, float]], None],
                 estimates: Callable[[str], Mapping[str, AxisEstimate]],
                 record: Callable[[OperatorEvent], None],
                 clock: Callable[[], float]) -> None:
        self.model = model
        self._param_client = ParamClient(link, timeout_s=timeout_s)
        self._commands = CommandClient(link, timeout_s=timeout_s)
        self._params = params
        self._params_changed = params_changed
        self._estimates = estimates
        self._record = record
        self._clock = clock
        self._injected: set[int] = set()

    @property
    def injected_faults(self) -> tuple[int, ...]:
        """Motors this station cut (the vehicle accepted) and has not cleared since."""
        return tuple(sorted(self._injected))

    # -- the actions ------------------------------------------------------------------
    def set_excitation(self, on: bool, who: str) -> ActionResult:
        return self._set_param("excitation", who, {"on": bool(on)}, P.EXC_ENABLE,
                               1.0 if on else 0.0)

    def set_adaptive(self, on: bool, who: str, confirm: bool = False) -> ActionResult:
        request = {"on": bool(on), "confirm": bool(confirm)}
        if on and not confirm:
            return self._unconfirmed("adaptive", who, request,
                                     "onboard estimates will drive the NDI")
        return self._set_param("adaptive", who, request, P.FTR_ADAPT, 1.0 if on else 0.0)

    def inject_fault(self, motor: int, who: str, confirm: bool = False) -> ActionResult:
        request = {"motor": motor, "confirm": bool(confirm)}
        if motor not in MOTORS:
            return self._done(who, "fault", request, _refused(
                "fault", f"motor must be 1..4, got {motor!r}", Refusal.INVALID))
        if not confirm:
            return self._unconfirmed("fault", who, request,
                                     f"motor {motor} output cut to {P.FAIL_MOT_SCALE}")
        result = self._command("fault", who, request,
                               lambda: self._commands.inject_failure(motor))
        if result.ok:
            self._injected.add(motor)
        return result

    def clear_fault(self, who: str) -> ActionResult:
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

    def plan_push(self, source: str = "station") -> list[DiffRow]:
        """What a push of ``source``'s trusted estimates would change on the vehicle
        (ValueError when that source has no trusted axis or the parameters are not
        known yet)."""
        return plan_push(dict(self._params()), self._proposed(source), self.model)

    def push_model(self, source: str, who: str, confirm: bool = False) -> ActionResult:
        request = {"source": source, "confirm": bool(confirm)}
        try:
            proposed = self._proposed(source)
        except ValueError as exc:
            return self._done(who, "push", request, _refused("push", str(exc), Refusal.INVALID))
        if not confirm:
            return self._unconfirmed("push", who, request,
                                     f"{len(proposed)} NDI parameters change together")
        try:
            pushed = self._param_client.push_model(proposed, model=self.model)
        except ValueError as exc:
            return self._done(who, "push", request, _refused("push", str(exc), Refusal.INVALID))
        except ParamError as exc:
            return self._done(who, "push", request, _refused("push", str(exc), _why(exc)))
        self._params_changed(pushed.after)
        detail = {"after": dict(pushed.after), "before": dict(pushed.before),
                  "commits": pushed.commits_after}
        return self._done(who, "push", request, ActionResult(
            True, "push", f"{len(pushed.after)} parameters pushed and read back", detail))

    # -- internals --------------------------------------------------------------------
    def _done(self, who: str, action: str, request: dict, result: ActionResult) -> ActionResult:
        self._record(OperatorEvent(self._clock(), who, action, request, result.ok,
                                   result.message))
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

    def _proposed(self, source: str) -> dict[str, float]:
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        if not self._params():
            raise ValueError("the vehicle's parameters are not known yet")
        trusted = [e for e in self._estimates(source).values() if e.ok]
        if not trusted:
            raise ValueError(f"no trusted {source} estimate to push yet")
        values: dict[str, float] = {}
        for est in trusted:
            values.update(est.named())
        return push_values(self.model, values)


def _refused(action: str, message: str, refusal: Refusal) -> ActionResult:
    return ActionResult(False, action, message, {}, refusal)


def _why(exc: ParamError) -> Refusal:
    return Refusal.REFUSED if isinstance(exc, ParamRefused) else Refusal.FAILED
