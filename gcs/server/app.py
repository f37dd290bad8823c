"""The station's REST API: read the live state, command the vehicle through the session.

``create_app(session, operator_token)`` builds a FastAPI app over a ``StationSession``
(``gcs.server.session``; any object with the same methods will do, which is how the
tests drive it). The app holds no state of its own: every view reads the session and
every action goes through it, so the session stays the one place that turns operator
actions into MAVLink commands and records who did what (docs/architecture.md §2, 6).

Routes (OpenAPI at ``/docs``, ``/openapi.json``)
-----------------------------------------------
Open (read-only; the server binds 127.0.0.1; served to the network, through the TLS
front, every route needs a viewer's or an operator's token: ``gcs.server.http_guard``):

- ``GET /api/health``: ``{"status": "ok" | "degraded" | "lost", "link": {...LinkHealth...,
  "describe"}, "recording": {...RecordingStatus..., "text", "level"} | null,
  "problems": [...]}``: degraded says why (a slow or lossy link, signing, two senders
  with the vehicle's id, input refused, the vehicle not answering, not recording:
  ``not recording: disk full (0.0 MB free) since 12:03:10``, the disk low); a serial
  link's ``device`` and ``device_problem`` say which device and why it is not open
- ``GET /api/state``: the session's snapshot (attitude in rad and deg, rates, motors,
  station and onboard estimates with sigma and two_sigma per parameter and the axis's
  verdict, change events with their state, the vehicle's status and parameters, whether
  the telemetry is stale, sample count and ``sample_rate_hz`` in the vehicle's time,
  ``recording_status`` as in ``/api/health``, the latest ``notices``: the link lost,
  restored, its device reopened, the recording stopped or resumed, each with its
  ``wall_time_s``, ``source``, ``level`` and ``text``).
  ``vehicle`` says what kind of vehicle it is (``autopilot``: contract, ardupilot, px4),
  its frame and where that came from, its AUTOPILOT_VERSION, the messages the samples
  come from, the answers to the stream-rate requests, and per operator action
  ``{"available", "reason"}``: an action the vehicle lacks is refused (409) with that
  reason. ``vehicle.reboot`` is its latest reboot (null: none seen): ``number``,
  ``wall_time_s``, ``evidence``, ``rereading`` (true: every value it holds is unknown,
  ``params`` is empty and the flags null, until re-read), ``reread_wall_s``, ``changed``
  (per parameter [before, after]), ``lost`` (what the reboot undid) and
  ``interrupted``; ``vehicle.model`` is the model this station last pushed (``plan``,
  ``who``, ``pushed_wall_s``, ``state``: ``flown`` or ``replaced``, ``replaced_by``);
  ``notices`` are what operators were told besides their answers (``to``, ``text``:
  "your push of plan X ... was replaced by ...")
- ``GET /api/history?seconds=60``: estimate histories for plotting
- ``GET /api/events``: change events (active, acknowledged, cleared), the operator log and
  the latest notices
- ``GET /api/push/plan?source=station``: a push plan to review: its id, and per row the
  value now, the value it would send, ±2σ, the change and why a row is left out (409
  when that source has no estimate yet)

Operator actions (``Authorization: Bearer <token>``, see ``gcs.server.auth``). The
operator log names the caller ``rest:<address>``, or ``rest:<name>@<address>`` with an
``X-Operator: <name>`` header (1-32 letters, digits, ``.``, ``_``, ``-``): how two
operators on one machine are told apart, and how a notice finds its operator.
One action at a time goes to the vehicle (``gcs.server.actions``): another waits for
it, at most 10 s (then 409 ``busy``). A plan is pushed once: a request for a plan whose
push is under way gets that push's outcome (``detail.already_pushed``), one for a plan
pushed already or made stale by another push is refused (409 ``invalid`` / ``stale``).

- ``POST /api/excitation {"on": bool}``
- ``POST /api/fault {"motor": 1..4, "confirm": bool}``, ``POST /api/fault/clear``
- ``POST /api/push {"plan": id, "confirm": bool, "include": [names]}``: sends exactly
  that plan (its trustworthy rows, and the flagged rows named in ``include``); an
  unknown or stale plan is refused (409)
- ``POST /api/adaptive {"on": bool, "confirm": bool}`` (confirm needed to turn it on)
- ``POST /api/events/{id}/acknowledge``: mark a change event seen
- ``POST /api/export``: the session archive (.zip) as a download

Status codes of an action: 200 done (the ``ActionResult``); 401 no token (with
``WWW-Authenticate: Bearer``), 403 a wrong token (counted towards the lockout, and on
the operator log), both checked before the body is read; 429 locked out after repeated wrong tokens
(``Retry-After``); 413 a body over 16 KiB; 415 a body that is not application/json;
422 a malformed body: not strict JSON (a syntax error, a duplicate key, NaN) or not the
schema (FastAPI's detail without the input); 428 a dangerous action without
``"confirm": true`` (nothing is sent to the vehicle); 409 the action was refused or
failed (``refusal``: ``invalid``, ``stale``, ``busy`` with nothing sent; ``refused`` the
vehicle denied it; ``failed`` it timed out or a read-back disagreed; ``interrupted``
the vehicle rebooted during it); 503 the session raised (``{"detail": ...}``; the
server keeps serving).
Every route: 400 for a ``Host`` other than 127.0.0.1, localhost, [::1] or the configured
REST host (DNS rebinding). The guards are ``gcs.server.http_guard``.

Every body is strict JSON: NaN and infinities (an unknown sigma is ``inf``) are sent
as ``null``, so any JSON parser, not only Python's, reads them. Every answer has its
schema in the OpenAPI document (``gcs.server.schemas``); ``/docs`` opens with
``API_NOTES``, written for an operator or an integrator, not for the station's
developers.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

import uvicorn
from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.background import BackgroundTask

import gcs
from gcs.server import http_guard, schemas
from gcs.server.auth import operator_dependency
from gcs.server.docs import serve_docs_offline
from gcs.server.schemas import ok
from gcs.server.state import ActionResult, Refusal
from gcs.server.strict_json import finite_or_none, strict_json
from gcs.server.users import Credentials
from gcs.ui.alarms import event_level, is_alarm
from gcs.ui.export import archive_name
from gcs.ui.verdicts import verdict_style_json

if TYPE_CHECKING:
    from gcs.server.roster import Roster
    from gcs.server.session import StationSession

log = logging.getLogger(__name__)

T = TypeVar("T")
VehicleRoutes = Callable[[FastAPI, APIRouter, str, Callable[..., Any], Callable[..., Any],
                          "list[str] | None"], None]
"""``mount(app, operator_router, prefix, view_session, act_session, tags)``: adds one
vehicle's routes under ``/api{prefix}`` (views, on the app) and ``{prefix}`` (actions, on
the operator router), on the session each resolver (a dependency) gives: ``prefix`` is
``""`` for the primary's (its ``act_session`` refuses while several vehicles are served)
and ``/vehicles/{sysid}`` for each vehicle's."""
Source = Literal["station", "onboard"]
CONFIRMATION_REQUIRED = "confirmation required"

API_NOTES = """\
The ground station's live state and its operator actions, for a script, a second
screen or another tool. The dashboard shows the same state and offers the same actions.

**Reading** needs nothing on the station's own machine; from the network (https only)
it needs a viewer or operator token, `Authorization: Bearer <token>`:
`GET /api/state` (the live snapshot: attitude, each axis's
estimates with ±2σ and its verdict, the change alarms, the vehicle's state),
`/api/health` (up, degraded or lost, and why), `/api/history`, `/api/events` (alarms,
the operator log, notices), `/api/push/plan`. Poll at a few per second; the state
changes 25 times a second.

**Acting** needs the operator token the station printed when it started, or an
operator's own (`gcs users add NAME --role operator`): `Authorization: Bearer <token>`
(press *Authorize* above to try it here); a viewer's token is 403. No token is
401; a wrong one is 403 and is written to the operator log; 5 wrong tokens within
60 s lock this address out for 30 s (429 with `Retry-After`), longer each time; the
dashboard's token field follows the same rule.

**Dangerous actions** (cut a motor, push a model, adaptive mode on) need
`"confirm": true` in the body, else 428 and nothing is sent. A push sends a plan you
reviewed: `GET /api/push/plan`, read its rows, then `POST /api/push` with its `id`
within 5 minutes (an older plan, or one whose vehicle values changed, is refused: review
it again).

**Verdicts**: act on an axis only when its `verdict.usable` is true. `verdict.state`
is the word the dashboard shows and `verdict.color` its colour: `ok` green,
`poorly determined` amber (usable; the terms named are left out of a push), the
unusable states amber, blue or grey.

Unknown numbers (an infinite sigma) are `null`. Times: `wall_time_s` is Unix time,
`vehicle_time_s` the vehicle's seconds since boot.
"""
"""What ``/docs`` opens with: for whoever operates or integrates the station."""


# -- strict JSON (gcs.server.strict_json) ------------------------------------------
class StrictJSONResponse(JSONResponse):
    """A JSONResponse that never writes NaN or Infinity (see ``strict_json``)."""

    def render(self, content: Any) -> bytes:
        return super().render(strict_json(content))


# -- views of the session's data ---------------------------------------------------------
def link_json(link: Any) -> dict[str, Any]:
    """A ``LinkHealth`` as a dict, with its one-line ``describe()`` for an operator."""
    out = strict_json(link)
    out["describe"] = link.describe()
    return out


def recording_json(status: Any) -> dict[str, Any] | None:
    """A ``RecordingStatus`` with its one-line ``text`` and ``level`` (None: not recorded)."""
    if status is None:
        return None
    out = strict_json(status)
    out["text"], out["level"] = status.text, status.level
    return out


def verdict_json(verdict: Any) -> dict[str, Any] | None:
    """A ``Verdict``: usable or not, in a word, and why; ``state``, ``level`` and
    ``color``: how every surface shows it (``gcs.ui.verdicts``: ``poorly determined``
    for a usable axis with wide terms)."""
    if verdict is None:
        return None
    return {"usable": bool(verdict.usable), "word": verdict.word,
            "reasons": list(verdict.reasons),
            "poorly_determined": strict_json(verdict.poorly_determined),
            **verdict_style_json(verdict)}


def estimate_json(est: Any, verdict: Any = None) -> dict[str, Any]:
    """An ``AxisEstimate`` with its verdict: status, fit quality and each parameter's
    value, sigma and 2 sigma.

    ``two_sigma`` is the half-width of the ±2σ band the dashboard draws (the
    estimator's bounds: ``gcs.estimator.ftr``); an unknown sigma (``inf``: the data
    cannot tell) is null, and so is its band.
    """
    sigmas = est.named_sigmas()
    return {
        "verdict": verdict_json(verdict),
        "axis": est.axis,
        "status": est.status,
        "ok": bool(est.ok),
        "t": finite_or_none(est.t),
        "condition": finite_or_none(est.condition),
        "fit_error": finite_or_none(est.fit_error),
        "parameters": {
            name: {
                "value": finite_or_none(value),
                "sigma": finite_or_none(sigmas[name]),
                "two_sigma": finite_or_none(2.0 * sigmas[name]),
            }
            for name, value in est.named().items()
        },
    }


def _angles(values: Any, names: tuple[str, str, str], unit: str) -> dict[str, Any] | None:
    if values is None:
        return None
    scale = 1.0 if unit == "rad" else 180.0 / math.pi
    return {n: finite_or_none(float(v) * scale) for n, v in zip(names, values, strict=True)}


def event_json(event: Any) -> dict[str, Any]:
    """A ``ChangeReport`` with its state word (``active``, ``acknowledged``, ``cleared``),
    whether it is an alarm (a recovery is information) and the level it is shown at
    (``gcs.ui.alarms``: one rule for the dashboard's list, its strip and REST)."""
    out = strict_json(event)
    out["state"] = event.state
    out["alarm"] = is_alarm(event)
    out["level"] = event_level(event)
    return out


def snapshot_json(snap: Any) -> dict[str, Any]:
    """The session's ``Snapshot`` as the ``/api/state`` document."""
    euler = ("roll", "pitch", "yaw")
    body_rates = ("p", "q", "r")
    motors = None if snap.motors_us is None else {
        f"u{i + 1}": finite_or_none(v) for i, v in enumerate(snap.motors_us)}
    return {
        "wall_time_s": finite_or_none(snap.wall_time_s),
        "vehicle_time_s": finite_or_none(snap.vehicle_time_s),
        "link": link_json(snap.link),
        "attitude_rad": _angles(snap.attitude_rad, euler, "rad"),
        "attitude_deg": _angles(snap.attitude_rad, euler, "deg"),
        "rates_rad_s": _angles(snap.rates_rad_s, body_rates, "rad"),
        "rates_deg_s": _angles(snap.rates_rad_s, body_rates, "deg"),
        "motors_us": motors,
        "estimates": {
            source: {axis: estimate_json(e, snap.verdict(source, axis))
                     for axis, e in getattr(snap, source).items()}
            for source in ("station", "onboard")
        },
        "events": [event_json(e) for e in snap.events],
        "params": strict_json(dict(snap.params)),
        "samples": int(snap.samples),
        "sample_rate_hz": finite_or_none(snap.sample_rate_hz),
        "vehicle": strict_json(snap.vehicle),
        "stale": bool(snap.stale),
        "sample_age_s": finite_or_none(snap.sample_age_s),
        "recording": snap.recording,
        "health": snap.health,
        "problems": list(snap.problems),
        "rejected_inputs": dict(snap.rejected_inputs),
        "recording_status": recording_json(snap.recording_status),
        "identification": strict_json(getattr(snap, "identification", None)),
        "notices": strict_json(list(snap.notices)),
    }


# -- request bodies ------------------------------------------------------------------------
class _Body(BaseModel):
    """Strict bodies: an unknown field (``"confirmed": true``) or ``"on": "yes"`` is a
    422, never a silent default, because these bodies command a flying vehicle."""

    model_config = ConfigDict(extra="forbid", strict=True)


class ExcitationRequest(_Body):
    on: bool = Field(description="true: start the orthogonal multisine; false: stop it")


class FaultRequest(_Body):
    motor: int = Field(ge=1, le=4, description="the motor to cut (1..4, paper numbering)")
    confirm: bool = Field(False, description="must be true: cuts that motor's effectiveness")


class PushRequest(_Body):
    plan: str = Field(min_length=1, max_length=64,
                      description="the id of the plan reviewed (GET /api/push/plan)")
    confirm: bool = Field(False, description="must be true: pushes the reviewed plan")
    include: list[str] = Field(default_factory=list, max_length=64,
                               description="flagged rows to push anyway, by name")


class AdaptiveRequest(_Body):
    on: bool = Field(description="true: onboard estimates stream into the NDI (FTR_ADAPT)")
    confirm: bool = Field(False, description="must be true to turn adaptation on")


_SESSION_FAILED: dict[int | str, dict[str, Any]] = {
    503: {"description": "the session failed; the server carries on"}}
_ACTION_RESPONSES: dict[int | str, dict[str, Any]] = {
    409: {"description": "the action was refused or failed; the ActionResult says why"},
    **_SESSION_FAILED,
}
_NEEDS_CONFIRM: dict[int | str, dict[str, Any]] = {
    428: {"description": "a dangerous action without \"confirm\": true; nothing was sent"}}


# -- calling the session -------------------------------------------------------------------
def _call(what: str, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)``; any exception becomes a 503 so the server keeps serving."""
    try:
        return fn(*args, **kwargs)
    except HTTPException:
        raise
    except Exception as exc:
        log.exception("session %s failed", what)
        raise HTTPException(status_code=503,
                            detail=f"{what} failed: {type(exc).__name__}: {exc}") from exc


OPERATOR_HEADER = "x-operator"
OPERATOR_NAME = r"^[A-Za-z0-9._-]{1,32}$"


def who_of(request: Request) -> str:
    """The operator event's ``who``: ``rest:<address>``, or ``rest:<name>@<address>``
    when the token names a person (the users file: ``gcs.server.users``), else when the
    client names itself (``X-Operator``, checked by ``operator_name``: a name that is not
    1-32 of ``[A-Za-z0-9._-]`` is a 422 before anything runs). Through the TLS front
    the address is the network client's (``gcs.server.front``)."""
    peer = request.scope.get("gcs.peer")
    if peer is not None:
        host = peer.address
    else:
        host = request.client.host if request.client is not None else "unknown"
    person = request.scope.get("gcs.person")
    name = (person.name if person is not None else None) or request.headers.get(
        OPERATOR_HEADER)
    if name is None and peer is not None and person is not None:
        name = person.label
    return f"rest:{name}@{host}" if name else f"rest:{host}"


def operator_name(x_operator: Annotated[str | None, Header(
        pattern=OPERATOR_NAME, description="who is acting (1-32 of A-Z a-z 0-9 . _ -): the "
        "operator log says rest:<name>@<address>, and notices meant for this operator name "
        "it")] = None) -> None:
    """Declares (and so checks) the optional ``X-Operator`` header of an action."""


def _action_response(result: Any) -> StrictJSONResponse:
    """200 for a done action, 428 for a missing confirmation, 409 for a refusal; the
    answer names its vehicle (``vehicle``: ``{"sysid", "name"}``) when the session did."""
    if result.ok:
        code = 200
    elif result.refusal == Refusal.UNCONFIRMED:
        code = 428
    else:
        code = 409
    doc = strict_json(result)
    if doc.get("vehicle") is None:
        doc.pop("vehicle", None)
    return StrictJSONResponse(doc, status_code=code)


def _needs_confirmation(action: str, why: str, record: Callable[[], Any],
                        session: Any = None) -> StrictJSONResponse:
    """428 with an ActionResult-shaped body (naming the session's vehicle, when it
    says). ``record()`` hands the unconfirmed request to the session
    (``confirm=False``), which refuses it too and writes it to the operator log, so
    every attempt is on record; whatever it answers, nothing was confirmed and the
    answer stays 428."""
    try:
        record()
    except Exception:  # the audit trail failed; the refusal stands regardless
        log.exception("recording an unconfirmed %s failed", action)
    doc = {"ok": False, "action": action,
           "message": f"{CONFIRMATION_REQUIRED}: {why}; resend with \"confirm\": true",
           "detail": {}, "refusal": Refusal.UNCONFIRMED.value}
    identity = getattr(session, "identity", None)
    if callable(identity):
        doc["vehicle"] = strict_json(identity())
    return StrictJSONResponse(doc, status_code=428)


# -- the app -------------------------------------------------------------------------------
def create_app(session: StationSession, operator_token: str, *, hosts: Iterable[str] = (),
               limits: http_guard.GuardLimits | None = None,
               limiter: http_guard.FailureLimiter | None = None,
               vehicle_routes: Iterable[VehicleRoutes] = (),
               credentials: Credentials | None = None,
               roster: Roster | None = None) -> FastAPI:
    """The REST app over ``session``; ``operator_token`` unlocks the action routes.

    ``hosts``: names the server answers to besides the loopback ones (the configured REST
    host); ``limits``: the guards' thresholds (``gcs.server.http_guard``); ``limiter``:
    the wrong-token lockout shared with the dashboard (else one of ``limits``);
    ``vehicle_routes``: more routes of one vehicle (the test card's, ``gcs.card.rest``),
    each mounted as the session's own are: for the primary and for every vehicle served
    (``VehicleRoutes``; routes added to the operator router need the token, as the
    actions do); ``credentials``:
    every token accepted and whose (``gcs.server.users``: viewers, named people; else
    the operator token alone); ``roster``: the vehicles the station serves
    (``gcs.server.roster``): ``/api/vehicles`` and each one's routes under
    ``/api/vehicles/{sysid}``, ``session`` being its primary. Raises ValueError for a weak
    token (``gcs.server.auth.check_token_strength``).
    """
    if credentials is None:
        credentials = Credentials(operator_token)
    require_operator = operator_dependency(credentials)
    app = FastAPI(title="gcs station", version=gcs.__version__,
                  default_response_class=StrictJSONResponse,
                  responses=http_guard.open_responses(limits),
                  description=API_NOTES)
    app.state.session = session
    app.state.roster = roster
    serve_docs_offline(app)

    async def primary() -> Any:
        """The session the routes without a vehicle mean."""
        return session

    async def primary_to_act(request: Request) -> Any:
        """The same, for an action: refused (and on the primary's log) while several
        vehicles are served: an action names its vehicle (``/api/vehicles/{sysid}/...``)."""
        served = roster.served() if roster is not None else ()
        if len(served) > 1:
            action = request.url.path.partition("/api/")[2]
            refused = NotServed(409, "several", ActionResult(
                False, action, f"{len(served)} vehicles are served ("
                + ", ".join(v.label() for v in served) + f"): name the vehicle, POST "
                f"/api/vehicles/{{sysid}}/{action}; nothing was sent", {}, Refusal.INVALID))
            session.note_operator(who_of(request), action, refused.result.message,
                                  {"path": request.url.path}, vehicle={"sysid": None, "name": None})
            raise refused
        return session

    _add_views(app, "/api", primary)
    actions = APIRouter(prefix="/api", dependencies=[Depends(require_operator),
                                                     Depends(operator_name)],
                        responses={**http_guard.operator_responses(limits),
                                   **_ACTION_RESPONSES}, tags=["operator actions"])

    def wrong_token(address: str, what: str, lock_s: float) -> None:
        note = getattr(session, "note_operator", None)
        if note is not None:
            locked = f"; address locked out for {lock_s:.0f} s" if lock_s else ""
            note(f"rest:{address}", "operator token", f"wrong operator token ({what}){locked}",
                 {"request": what})

    app.state.guard = http_guard.install(app, operator_token, hosts, protected=actions.routes,
                                         limits=limits, limiter=limiter,
                                         on_wrong_token=wrong_token, credentials=credentials)
    vehicle_routes = tuple(vehicle_routes)
    _add_actions(actions, "", primary_to_act)
    for mount in vehicle_routes:
        mount(app, actions, "", primary, primary_to_act, None)
    app.add_exception_handler(NotServed, _not_served)
    if roster is not None:
        _add_vehicles(app, actions, roster, session, vehicle_routes)
    app.include_router(actions)
    return app


# -- several vehicles (gcs.server.roster) --------------------------------------------------
class NotServed(Exception):
    """A request for a vehicle the station does not serve: 404 (never heard) or 409
    (waiting for acceptance; several served and none named), with an ActionResult-shaped
    body naming the vehicle; a view's body says it in ``detail``."""

    def __init__(self, status: int, why: str, result: ActionResult) -> None:
        super().__init__(result.message)
        self.status, self.why, self.result = status, why, result


async def _not_served(_request: Request, exc: Exception) -> StrictJSONResponse:
    assert isinstance(exc, NotServed)
    doc = strict_json(exc.result)
    doc["detail"] = {"vehicle": exc.why, "text": exc.result.message}
    if doc.get("vehicle") is None:
        doc.pop("vehicle", None)
    return StrictJSONResponse(doc, status_code=exc.status)


class AcceptRequest(_Body):
    confirm: bool = Field(False, description="must be true: the vehicle gets a session and "
                                             "the operator's actions")
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9._-]{1,32}$",
                             description="the operator's name for it (default: the name it "
                                         "says it has, if any)")


def _add_vehicles(app: FastAPI, actions: APIRouter, roster: Roster, session: Any,
                  vehicle_routes: tuple[VehicleRoutes, ...] = ()) -> None:
    """``GET /api/vehicles``, each vehicle's views and actions under
    ``/api/vehicles/{sysid}`` (the same routes as the primary's, ``vehicle_routes``
    too), and accepting one."""

    def vehicle(sysid: int, action: str = "") -> Any:
        """The session of system ``sysid``; NotServed for one not served."""
        served = roster.find(sysid)
        if served is not None:
            return served.session
        waiting, others = roster.waiting()
        heard = next((w for w in (*waiting, *others) if w["sysid"] == sysid), None)
        if heard is None:
            raise NotServed(404, "unknown", ActionResult(
                False, action, f"system {sysid} is not served and has not been heard on "
                "any connection; nothing was sent", {}, Refusal.INVALID,
                {"sysid": sysid, "name": None}))
        raise NotServed(409, "waiting", ActionResult(
            False, action, f"system {sysid} is waiting for acceptance: it has no session "
            f"and gets no action until an operator accepts it (POST /api/vehicles/{sysid}/"
            "accept); nothing was sent", {}, Refusal.INVALID,
            {"sysid": sysid, "name": heard["says"]["name"]}))

    async def to_view(sysid: Annotated[int, PathParam(ge=1, le=255)]) -> Any:
        return vehicle(sysid)

    async def to_act(sysid: Annotated[int, PathParam(ge=1, le=255)],
                     request: Request) -> Any:
        action = request.url.path.partition(f"/vehicles/{sysid}/")[2]
        try:
            return vehicle(sysid, action)
        except NotServed as refused:  # on record (the primary's log), then refused
            primary = roster.primary
            if primary is not None:
                primary.session.note_operator(who_of(request), action,
                                              refused.result.message,
                                              {"path": request.url.path},
                                              vehicle=refused.result.vehicle)
            raise

    @app.get("/api/vehicles", summary="Every vehicle's status at a glance, and those waiting",
             tags=["vehicles"], response_model=None,
             responses={**ok(schemas.VehiclesDoc, "served, waiting, other systems"),
                        **_SESSION_FAILED})
    def vehicles() -> dict[str, Any]:
        return strict_json(_call("vehicles", roster.status))

    _add_views(app, "/api/vehicles/{sysid}", to_view, tags=["vehicles"])
    _add_actions(actions, "/vehicles/{sysid}", to_act, tags=["vehicles"])
    for mount in vehicle_routes:
        mount(app, actions, "/vehicles/{sysid}", to_view, to_act, ["vehicles"])

    @actions.post("/vehicles/{sysid}/accept", tags=["vehicles"],
                  summary="Accept a waiting vehicle: its own session and actions (confirm)",
                  responses={**ok(schemas.ActionResultDoc, "accepted"), **_NEEDS_CONFIRM})
    def accept(sysid: Annotated[int, PathParam(ge=1, le=255)], body: AcceptRequest,
               request: Request) -> StrictJSONResponse:
        return _action_response(_call("accept", roster.accept, sysid, who_of(request),
                                      body.confirm, body.name))


# -- the routes of one vehicle, mounted for the primary and for each vehicle ---------------
def _add_views(app: FastAPI, prefix: str, resolve: Callable[..., Any],
               tags: list[str] | None = None) -> None:
    """The open, read-only views of the session ``resolve`` gives (a dependency)."""
    session_of = Depends(resolve)  # (a default: the annotations are strings here)
    published: dict[int, tuple[Any, bytes]] = {}  # per session: the snapshot encoded

    @app.get(f"{prefix}/health", summary="Is the station up, and how is the link?",
             response_model=None, tags=tags,
             responses={**ok(schemas.HealthDoc, "up, degraded or lost, and why"),
                        **_SESSION_FAILED})
    def health(session: Any = session_of) -> dict[str, Any]:
        snap = _call("snapshot", session.snapshot)
        return {"status": snap.health, "link": link_json(snap.link),
                "recording": recording_json(snap.recording_status),
                "problems": [*snap.link.problems, *snap.problems]}

    @app.get(f"{prefix}/state", summary="The live snapshot: attitude, estimates, events",
             response_model=None, tags=tags,
             responses={**ok(schemas.StateDoc, "the live snapshot"), **_SESSION_FAILED})
    async def state(session: Any = session_of) -> Response:
        # One encoding per published snapshot (25 a second), however many clients poll:
        # building and encoding the document was most of a request's time. Taking the
        # published snapshot never waits, so this runs on the event loop, not a thread.
        snap = _call("snapshot", session.snapshot)
        last, body = published.get(id(session), (None, b""))
        if last is not snap:
            body = JSONResponse(snapshot_json(snap)).body
            published[id(session)] = (snap, body)
        return Response(body, media_type="application/json")

    @app.get(f"{prefix}/history", summary="Estimate histories over the last seconds",
             response_model=None, tags=tags,
             responses={**ok(schemas.HistoryDoc, "t and each source's terms and sigmas"),
                        **_SESSION_FAILED})
    def history(seconds: Annotated[float, Query(gt=0, le=24 * 3600)] = 60.0,
                session: Any = session_of) -> Any:
        """Bounded: the session keeps a window, older history is on disk
        (docs/architecture.md §7)."""
        return strict_json(_call("history", session.history, seconds))

    @app.get(f"{prefix}/events", summary="Change events and the operator log",
             response_model=None, tags=tags,
             responses={**ok(schemas.EventsDoc, "alarms, operator log, notices"),
                        **_SESSION_FAILED})
    def events(session: Any = session_of) -> dict[str, Any]:
        snap = _call("snapshot", session.snapshot)
        operator = _call("operator_log", session.operator_log)
        return {"changes": [event_json(e) for e in snap.events],
                "operator": strict_json(list(operator)),
                "notices": strict_json(list(snap.notices))}

    @app.get(f"{prefix}/push/plan", summary="A push plan to review (id, rows with ±2σ, flags)",
             response_model=None, tags=tags,
             responses={**ok(schemas.PlanDoc, "the plan: review it, then push its id"),
                        409: {"description": "that source has no estimate yet"},
                        **_SESSION_FAILED})
    def push_plan(source: Source = "station", session: Any = session_of) -> dict[str, Any]:
        try:
            plan = session.plan_push(source)
        except ValueError as exc:  # no trusted estimate from that source: not a failure
            raise HTTPException(status_code=409, detail=str(exc)) from exc
        except Exception as exc:
            log.exception("session plan_push failed")
            raise HTTPException(
                status_code=503,
                detail=f"plan_push failed: {type(exc).__name__}: {exc}") from exc
        doc = strict_json(plan)
        for row, out in zip(plan.rows, doc["rows"], strict=True):
            out["two_sigma"] = finite_or_none(2.0 * row.sigma)
        return doc


def _add_actions(actions: APIRouter, prefix: str, resolve: Callable[..., Any],
                 tags: list[str] | None = None) -> None:
    """The operator actions on the session ``resolve`` gives (a dependency that refuses
    a vehicle not served), on the operator router."""
    session_of = Depends(resolve)  # (a default: the annotations are strings here)
    done = ok(schemas.ActionResultDoc, "done: what the vehicle confirmed")
    extra = {"tags": tags} if tags else {}

    @actions.post(f"{prefix}/excitation", summary="Switch the multisine excitation on or off",
                  responses=done, **extra)
    def excitation(body: ExcitationRequest, request: Request,
                   session: Any = session_of) -> StrictJSONResponse:
        return _action_response(
            _call("set_excitation", session.set_excitation, body.on, who=who_of(request)))

    @actions.post(f"{prefix}/fault", summary="Inject a test fault: cut one motor (dangerous)",
                  responses={**done, **_NEEDS_CONFIRM}, **extra)
    def fault(body: FaultRequest, request: Request,
              session: Any = session_of) -> StrictJSONResponse:
        if not body.confirm:
            return _needs_confirmation("fault", f"cutting motor {body.motor}", lambda: (
                session.inject_fault(body.motor, who=who_of(request), confirm=False)),
                session)
        return _action_response(_call("inject_fault", session.inject_fault, body.motor,
                                      who=who_of(request), confirm=True))

    @actions.post(f"{prefix}/fault/clear", summary="Clear an injected fault", responses=done,
                  **extra)
    def fault_clear(request: Request, session: Any = session_of) -> StrictJSONResponse:
        return _action_response(_call("clear_fault", session.clear_fault, who=who_of(request)))

    @actions.post(f"{prefix}/push", summary="Push a reviewed plan to the onboard NDI (dangerous)",
                  responses={**done, **_NEEDS_CONFIRM}, **extra)
    def push(body: PushRequest, request: Request,
             session: Any = session_of) -> StrictJSONResponse:
        if not body.confirm:
            return _needs_confirmation(
                "push", f"pushing plan {body.plan} to the NDI", lambda: (
                    session.push_plan(body.plan, who=who_of(request), confirm=False,
                                      include=tuple(body.include))), session)
        return _action_response(_call("push_plan", session.push_plan, body.plan,
                                      who=who_of(request), confirm=True,
                                      include=tuple(body.include)))

    @actions.post(f"{prefix}/adaptive",
                  summary="Onboard estimates into the NDI on/off (FTR_ADAPT)",
                  responses={**done, **_NEEDS_CONFIRM}, **extra)
    def adaptive(body: AdaptiveRequest, request: Request,
                 session: Any = session_of) -> StrictJSONResponse:
        if body.on and not body.confirm:
            return _needs_confirmation("adaptive", "turning adaptive mode on", lambda: (
                session.set_adaptive(True, who=who_of(request), confirm=False)), session)
        return _action_response(_call("set_adaptive", session.set_adaptive, body.on,
                                      who=who_of(request), confirm=body.confirm))

    @actions.post(f"{prefix}/events/{{event_id}}/acknowledge",
                  summary="Acknowledge a change event",
                  responses={**done, 409: {"description": "no change event with that id"}},
                  **extra)
    def acknowledge(event_id: Annotated[int, PathParam(ge=0)], request: Request,
                    session: Any = session_of) -> StrictJSONResponse:
        return _action_response(_call("acknowledge_event", session.acknowledge_event,
                                      event_id, who=who_of(request)))

    @actions.post(f"{prefix}/export", summary="Download the session archive (.zip)",
                  response_class=FileResponse,
                  responses={200: {"content": {"application/zip": {}}}}, **extra)
    def export(session: Any = session_of) -> FileResponse:
        folder = Path(tempfile.mkdtemp(prefix="gcs-export-"))
        cleanup = BackgroundTask(shutil.rmtree, folder, ignore_errors=True)
        name = archive_name(session=session)  # after the session, as the dashboard names it
        try:
            path = Path(_call("export", session.export, folder / name))
            if not path.is_file():
                raise HTTPException(status_code=503,
                                    detail=f"export wrote no archive at {path}")
        except HTTPException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        # the temporary folder goes once the file is sent; an archive the session
        # chose to keep elsewhere stays where it is
        return FileResponse(path, media_type="application/zip", filename=path.name,
                            background=cleanup)


# -- serving -------------------------------------------------------------------------------
def serve(app: FastAPI, host: str = "127.0.0.1", port: int = 8000,
          start_timeout_s: float = 10.0) -> tuple[uvicorn.Server, threading.Thread]:
    """Run ``app`` with uvicorn on a daemon thread; return once it accepts connections.

    The station's main thread stays free for the link, the session and the dashboard.
    Binds 127.0.0.1 unless told otherwise (docs/architecture.md §6).
    Raises RuntimeError if the server does not start (the port is taken, say) within
    ``start_timeout_s``; ValueError for an address beyond loopback: the network is served
    over TLS only, through a front on loopback's server (``gcs.server.front``).
    """
    from gcs.settings import is_loopback_host

    if not is_loopback_host(host):
        raise ValueError(f"the REST server binds {host}, beyond loopback, without TLS: bind "
                         "127.0.0.1 and serve the network through a TLS front "
                         "(gcs.server.front; gcs serve does it)")
    config = uvicorn.Config(app, host=host, port=port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=_run, args=(server,), name=f"rest-{host}:{port}",
                              daemon=True)
    thread.start()
    deadline = time.monotonic() + start_timeout_s
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            server.should_exit = True
            thread.join(timeout=2.0)
            raise RuntimeError(f"the REST server did not start on {host}:{port}")
        time.sleep(0.01)
    return server, thread


def _run(server: uvicorn.Server) -> None:
    """The server thread: uvicorn exits with SystemExit when it cannot bind (it has
    logged why); end the thread quietly so ``serve`` reports it as a RuntimeError."""
    try:
        server.run()
    except SystemExit as exc:
        log.debug("the REST server exited: %s", exc)


def bound_address(server: uvicorn.Server) -> tuple[str, int]:
    """(host, port) the running server listens on (the real port when asked for 0)."""
    sockname = server.servers[0].sockets[0].getsockname()
    return sockname[0], sockname[1]


def stop(server: uvicorn.Server, thread: threading.Thread, timeout_s: float = 5.0) -> None:
    """Ask the server to exit and wait for its thread (idempotent)."""
    server.should_exit = True
    thread.join(timeout=timeout_s)
