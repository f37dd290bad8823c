"""The REST API over a real uvicorn server on 127.0.0.1, driven with plain urllib.

The session is a fake that records every call and returns canned results (or raises,
or refuses, as a test tells it), so these tests pin the HTTP contract (status codes,
auth, confirmation, strict JSON) without a vehicle and without the real session.
"""

from __future__ import annotations

import dataclasses
import json
import math
import socket
import threading
import time
import urllib.error
import urllib.request
import zipfile
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest

import gcs
from gcs.estimator.model import AxisEstimate
from gcs.server.actions import PlanRow, PushPlan
from gcs.server.app import bound_address, create_app, serve, stop, strict_json
from gcs.server.auth import MIN_TOKEN_CHARS, check_token_strength, new_token
from gcs.server.state import ActionResult, ChangeReport, OperatorEvent, Refusal, Snapshot
from gcs.telemetry.link import LinkHealth
from gcs.telemetry.params import DiffRow

TOKEN = "test-operator-token-0123456789"
TIMEOUT_S = 5.0
ARCHIVE_TIMEOUT_S = 60.0
"""A real session's archive is its report's figures, made in a process started for the
first export: seconds, longer on a loaded machine (a client waits for its download)."""


# -- the fake session ----------------------------------------------------------------------
class Call(NamedTuple):
    method: str
    args: tuple
    kwargs: dict


def _link() -> LinkHealth:
    return LinkHealth(connected=True, vehicle=(1, 1), heartbeat_age_s=0.4, message_age_s=0.01,
                      messages_received=1234, other_messages=0, bad_packets=0, bad_bytes=0,
                      signature_rejected=0, lost_packets=3, loss_percent=0.24,
                      callback_errors=0, io_errors=0, rates_hz={"HIGHRES_IMU": 100.0})


def _snapshot() -> Snapshot:
    roll_ok = AxisEstimate("roll", 12.5, ("Ar", "Br", "Cr"), np.array([-0.36, -0.095, 0.087]),
                           np.array([0.01, 0.001, 0.001]), "ok", 3.2, 0.05)
    pitch_unknown = AxisEstimate("pitch", 12.5, ("Ap", "Bp", "Cp"), np.zeros(3),
                                 np.full(3, np.inf), "unexcited", np.inf, np.nan)
    return Snapshot(
        wall_time_s=1.7e9, vehicle_time_s=None, link=_link(),
        attitude_rad=(math.pi / 2, 0.0, -math.pi), rates_rad_s=(0.1, -0.2, 0.0),
        motors_us=(1500.0, 1510.0, 1490.0, 1500.0),
        station={"roll": roll_ok, "pitch": pitch_unknown}, onboard={"roll": roll_ok},
        events=(ChangeReport("station", "roll", 11.0, 2, -0.3, "motor 2 lost 30 %"),
                ChangeReport("onboard", "roll", 11.2, None, float("nan"), "roll changed")),
        params={"NDI_BR": -0.095, "FTR_ADAPT": 0.0}, samples=1250,
    )


class FakeSession:
    """Implements the StationSession methods the app uses; records calls.

    ``results[method]`` overrides the canned ``ActionResult``; ``raises[method]`` makes
    that method raise; ``delay_s[method]`` makes it block (an action waiting on the
    vehicle).
    """

    def __init__(self, export_dir: Path) -> None:
        self.export_dir = export_dir
        self.reset()

    def reset(self) -> None:
        self.calls: list[Call] = []
        self.results: dict[str, ActionResult] = {}
        self.raises: dict[str, Exception] = {}
        self.delay_s: dict[str, float] = {}
        self.published: Snapshot | None = None  # the one published now (else a new one)
        self.noted: list[tuple[str, str, str]] = []  # note_operator: (who, action, message)

    def _record(self, method: str, *args: Any, **kwargs: Any) -> None:
        self.calls.append(Call(method, args, kwargs))
        if method in self.delay_s:
            time.sleep(self.delay_s[method])
        if method in self.raises:
            raise self.raises[method]

    def _action(self, method: str, *args: Any, **kwargs: Any) -> ActionResult:
        self._record(method, *args, **kwargs)
        return self.results.get(method, ActionResult(True, method, "done", {"x": np.inf}))

    @property
    def action_calls(self) -> list[Call]:
        reads = {"snapshot", "history", "operator_log", "plan_push"}
        return [c for c in self.calls if c.method not in reads]

    # -- reads
    def snapshot(self) -> Snapshot:
        self._record("snapshot")
        return self.published if self.published is not None else _snapshot()

    def history(self, seconds: float = 60.0) -> dict[str, list]:
        self._record("history", seconds)
        return {"t": [1.0, 2.0], "station.Br": [-0.09, None], "station.Br.sd": [np.inf, 0.01]}

    def operator_log(self) -> list[OperatorEvent]:
        self._record("operator_log")
        return [OperatorEvent(1.7e9, "rest:127.0.0.1", "set_excitation", {"on": True}, True,
                              "excitation on")]

    def plan_push(self, source: str = "station") -> PushPlan:
        self._record("plan_push", source)
        return PushPlan("a1b2c3", source, 1.7e9, (
            PlanRow("NDI_BR", "Br", "roll", -0.1, -0.095, 0.001, -0.05, (), True),
            PlanRow("NDI_CR", "Cr", "roll", None, 0.087, np.inf, None, ("roll: warming up",),
                    False)))

    def note_operator(self, who: str, action: str, message: str, request=None,
                      refusal=None) -> None:
        self.noted.append((who, action, message))

    # -- actions
    def set_excitation(self, on: bool, who: str) -> ActionResult:
        return self._action("set_excitation", on, who=who)

    def inject_fault(self, motor: int, who: str, confirm: bool = False) -> ActionResult:
        return self._action("inject_fault", motor, who=who, confirm=confirm)

    def clear_fault(self, who: str) -> ActionResult:
        return self._action("clear_fault", who=who)

    def push_plan(self, plan_id: str, who: str, confirm: bool = False,
                  include: tuple[str, ...] = ()) -> ActionResult:
        return self._action("push_plan", plan_id, who=who, confirm=confirm, include=include)

    def set_adaptive(self, on: bool, who: str, confirm: bool = False) -> ActionResult:
        return self._action("set_adaptive", on, who=who, confirm=confirm)

    def acknowledge_event(self, event_id: int, who: str) -> ActionResult:
        return self._action("acknowledge_event", event_id, who=who)

    def export(self, path: Path) -> Path:
        self._record("export", path)
        path = Path(path)
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("report.md", "# session\n")
        return path


# -- the server ----------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    session = FakeSession(tmp_path_factory.mktemp("export"))
    server, thread = serve(create_app(session, TOKEN), port=_free_port())
    yield session, server
    stop(server, thread)
    assert not thread.is_alive()


@pytest.fixture
def session(served) -> FakeSession:
    served[0].reset()
    served[1].config.app.state.guard.reset()  # each test starts without wrong tokens
    return served[0]


@pytest.fixture
def base(served) -> str:
    host, port = bound_address(served[1])
    return f"http://{host}:{port}"


class Reply(NamedTuple):
    status: int
    headers: Any
    body: bytes

    def json(self) -> Any:
        return strict_loads(self.body)


def _refuse_constant(name: str) -> float:
    raise ValueError(f"not strict JSON: {name}")


def strict_loads(data: bytes) -> Any:
    """json.loads that refuses NaN / Infinity, as a browser's JSON.parse does."""
    return json.loads(data, parse_constant=_refuse_constant)


def request(base: str, method: str, path: str, body: Any = None, *, token: str | None = TOKEN,
            raw: bytes | None = None, auth: str | None = None,
            timeout_s: float = TIMEOUT_S) -> Reply:
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    req = urllib.request.Request(base + path, data=data, method=method)
    if data is not None:
        req.add_header("Content-Type", "application/json")
    if auth is not None:
        req.add_header("Authorization", auth)
    elif token is not None:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as resp:
            return Reply(resp.status, resp.headers, resp.read())
    except urllib.error.HTTPError as err:
        with err:
            return Reply(err.code, err.headers, err.read())


ACTIONS = [
    ("/api/excitation", {"on": True}),
    ("/api/fault", {"motor": 2, "confirm": True}),
    ("/api/fault/clear", None),
    ("/api/push", {"plan": "a1b2c3", "confirm": True}),
    ("/api/adaptive", {"on": True, "confirm": True}),
    ("/api/events/1/acknowledge", None),
    ("/api/export", None),
]


# -- open views ----------------------------------------------------------------------------
def test_server_binds_loopback(served):
    assert bound_address(served[1])[0] == "127.0.0.1"


def test_health_is_strict_json_with_the_link(base, session):
    reply = request(base, "GET", "/api/health", token=None)
    assert reply.status == 200
    doc = reply.json()
    assert doc["status"] == "ok"
    assert doc["link"]["connected"] is True and doc["link"]["vehicle"] == [1, 1]
    assert doc["link"]["rates_hz"] == {"HIGHRES_IMU": 100.0}
    assert doc["link"]["describe"] == _link().describe()


def test_state_is_strict_json_and_unknowns_are_null(base, session):
    reply = request(base, "GET", "/api/state", token=None)
    assert reply.status == 200 and reply.headers["content-type"] == "application/json"
    doc = reply.json()
    assert doc["vehicle_time_s"] is None and doc["samples"] == 1250
    assert doc["attitude_deg"] == pytest.approx({"roll": 90.0, "pitch": 0.0, "yaw": -180.0})
    assert doc["attitude_rad"]["roll"] == pytest.approx(math.pi / 2)
    assert doc["rates_rad_s"] == pytest.approx({"p": 0.1, "q": -0.2, "r": 0.0})
    assert doc["motors_us"]["u2"] == 1510.0

    roll = doc["estimates"]["station"]["roll"]
    assert roll["status"] == "ok" and roll["ok"] is True and roll["t"] == 12.5
    assert roll["parameters"]["Br"] == pytest.approx(
        {"value": -0.095, "sigma": 0.001, "two_sigma": 0.002})
    pitch = doc["estimates"]["station"]["pitch"]
    assert pitch["status"] == "unexcited" and pitch["ok"] is False
    assert pitch["condition"] is None and pitch["fit_error"] is None  # inf, NaN
    assert pitch["parameters"]["Bp"] == {"value": 0.0, "sigma": None, "two_sigma": None}
    assert list(doc["estimates"]["onboard"]) == ["roll"]

    first = doc["events"][0]
    assert {k: first[k] for k in ("source", "axis", "onset_t", "motor", "relative_change",
                                  "text", "state", "active", "acknowledged_by")} == {
        "source": "station", "axis": "roll", "onset_t": 11.0, "motor": 2,
        "relative_change": -0.3, "text": "motor 2 lost 30 %", "state": "active",
        "active": True, "acknowledged_by": None}
    assert doc["events"][1]["relative_change"] is None  # NaN
    assert doc["params"] == {"NDI_BR": -0.095, "FTR_ADAPT": 0.0}
    assert doc["vehicle"]["armed"] is None and doc["vehicle"]["injected_faults"] == []
    assert doc["stale"] is False and doc["recording"] is None


def test_state_is_encoded_once_per_published_snapshot_and_never_stale(base, session):
    """Pollers between two publications get the same document; the next publication
    shows at once."""
    session.published = _snapshot()
    first = request(base, "GET", "/api/state", token=None)
    again = request(base, "GET", "/api/state", token=None)
    assert first.status == again.status == 200 and first.body == again.body
    session.published = dataclasses.replace(session.published, samples=99)
    assert request(base, "GET", "/api/state", token=None).json()["samples"] == 99


def test_history_passes_seconds_and_is_strict(base, session):
    reply = request(base, "GET", "/api/history?seconds=12.5", token=None)
    assert reply.status == 200
    assert reply.json() == {"t": [1.0, 2.0], "station.Br": [-0.09, None],
                            "station.Br.sd": [None, 0.01]}
    assert session.calls == [Call("history", (12.5,), {})]
    for bad in ("0", "-1", "abc"):
        assert request(base, "GET", f"/api/history?seconds={bad}").status == 422


def test_events_lists_changes_and_operator_log(base, session):
    doc = request(base, "GET", "/api/events", token=None).json()
    assert [e["text"] for e in doc["changes"]] == ["motor 2 lost 30 %", "roll changed"]
    assert doc["operator"][0]["who"] == "rest:127.0.0.1"
    assert doc["operator"][0]["request"] == {"on": True}


def test_push_plan_reads_the_diff(base, session):
    reply = request(base, "GET", "/api/push/plan?source=onboard", token=None)
    assert reply.status == 200
    doc = reply.json()
    assert doc["id"] == "a1b2c3" and doc["source"] == "onboard"
    assert doc["rows"][0] == {"name": "NDI_BR", "parameter": "Br", "axis": "roll",
                              "before": -0.1, "after": -0.095, "sigma": 0.001,
                              "two_sigma": 0.002, "relative_change": -0.05, "flags": [],
                              "included": True}
    assert doc["rows"][1]["sigma"] is None and doc["rows"][1]["two_sigma"] is None
    assert doc["rows"][1]["flags"] == ["roll: warming up"] and not doc["rows"][1]["included"]
    assert session.calls == [Call("plan_push", ("onboard",), {})]
    assert request(base, "GET", "/api/push/plan").json()["source"] == "station"
    assert request(base, "GET", "/api/push/plan?source=ground").status == 422


def test_push_plan_without_trusted_estimate_is_409(base, session):
    session.raises["plan_push"] = ValueError("no trusted station estimate yet (roll unexcited)")
    reply = request(base, "GET", "/api/push/plan", token=None)
    assert reply.status == 409
    assert "no trusted station estimate" in reply.json()["detail"]


def test_docs_open_with_notes_for_an_operator_and_every_200_has_a_schema(base, session):
    """Issue 20, finding 9: /docs opened with notes for the station's developers and
    the 200 answers had empty schemas."""
    spec = request(base, "GET", "/openapi.json", token=None).json()
    notes = " ".join(spec["info"]["description"].split())
    for words in ("operator token", "No token is 401", "wrong one is 403",
                  "5 wrong tokens within 60 s", '"confirm": true', "verdict.usable"):
        assert words in notes, words
    assert "docs/architecture.md" not in notes and "StationSession" not in notes
    for path, operations in spec["paths"].items():
        for method, op in operations.items():
            ok = op["responses"]["200"]["content"]
            media, body = next(iter(ok.items()))
            if media == "application/json":
                assert body.get("schema", {}).get("$ref") or body["schema"].get(
                    "additionalProperties"), (method, path, body)
    schemas = spec["components"]["schemas"]
    assert {"usable", "word", "state", "level", "color"} <= set(
        schemas["VerdictDoc"]["properties"])
    assert {"alarm", "level", "state"} <= set(schemas["EventDoc"]["properties"])


def test_docs_and_openapi_are_served(base, session):
    docs = request(base, "GET", "/docs", token=None)
    assert docs.status == 200 and b"swagger" in docs.body.lower()
    spec = request(base, "GET", "/openapi.json", token=None).json()
    assert spec["info"] == {"title": "gcs station", "version": gcs.__version__,
                            "description": spec["info"]["description"]}
    assert {"/api/state", "/api/fault", "/api/push/plan", "/api/export"} <= set(spec["paths"])


# -- auth ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "body"), ACTIONS)
@pytest.mark.parametrize("auth", [None, f"Basic {TOKEN}", "Bearer "])
def test_actions_without_a_token_are_401_with_the_scheme_to_use(base, session, path, body,
                                                               auth):
    reply = request(base, "POST", path, body, token=None, auth=auth)
    assert reply.status == 401
    assert reply.headers["www-authenticate"] == "Bearer"
    assert "operator token required" in reply.json()["detail"]
    assert session.action_calls == []


@pytest.mark.parametrize(("path", "body"), ACTIONS)
@pytest.mark.parametrize("auth", ["Bearer wrong-token-but-long-enough", f"Bearer {TOKEN}x"])
def test_actions_with_a_wrong_token_are_403_and_on_the_operator_log(base, session, path, body,
                                                                   auth):
    reply = request(base, "POST", path, body, token=None, auth=auth)
    assert reply.status == 403 and "www-authenticate" not in reply.headers
    assert "wrong operator token" in reply.json()["detail"]
    assert session.action_calls == []
    assert session.noted and session.noted[-1][:2] == ("rest:loopback", "operator token")
    assert path in session.noted[-1][2]


def test_token_helpers():
    token = new_token()
    assert len(token) >= 32 and check_token_strength(token) == token
    assert new_token() != token
    for weak in ("", "x" * (MIN_TOKEN_CHARS - 1), "has a space in it!!", "ünïcödé-token-1234"):
        with pytest.raises(ValueError):
            check_token_strength(weak)
    with pytest.raises(ValueError):
        create_app(FakeSession(Path(".")), "short")


# -- confirmation ----------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "body"), [
    ("/api/fault", {"motor": 1}),
    ("/api/fault", {"motor": 4, "confirm": False}),
    ("/api/push", {"plan": "a1b2c3"}),
    ("/api/push", {"plan": "a1b2c3", "confirm": False}),
    ("/api/adaptive", {"on": True}),
    ("/api/adaptive", {"on": True, "confirm": False}),
])
def test_dangerous_actions_need_confirmation(base, session, path, body):
    """428, and the attempt reaches the session only as unconfirmed (for its operator
    log); even a session that answered ok would not turn it into a 200."""
    reply = request(base, "POST", path, body)
    assert reply.status == 428
    doc = reply.json()
    assert doc["ok"] is False and doc["message"].startswith("confirmation required")
    assert len(session.action_calls) == 1
    call = session.action_calls[0]
    assert call.kwargs["confirm"] is False and call.kwargs["who"].startswith("rest:")


def test_a_confirmation_refused_by_the_session_is_428(base, session):
    session.results["inject_fault"] = ActionResult(False, "inject_fault",
                                                   "the session wants it confirmed",
                                                   refusal=Refusal.UNCONFIRMED)
    reply = request(base, "POST", "/api/fault", {"motor": 1, "confirm": True})
    assert reply.status == 428 and reply.json()["refusal"] == "unconfirmed"


def test_the_status_follows_the_refusal_not_the_words(base, session):
    """A vehicle's refusal whose text happens to mention confirmation is still 409."""
    session.results["inject_fault"] = ActionResult(False, "inject_fault",
                                                   "confirmation required by the vehicle",
                                                   refusal=Refusal.REFUSED)
    reply = request(base, "POST", "/api/fault", {"motor": 1, "confirm": True})
    assert reply.status == 409 and reply.json()["refusal"] == "refused"


# -- happy paths -----------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "body", "method", "args", "kwargs"), [
    ("/api/excitation", {"on": True}, "set_excitation", (True,), {}),
    ("/api/excitation", {"on": False}, "set_excitation", (False,), {}),
    ("/api/fault", {"motor": 3, "confirm": True}, "inject_fault", (3,), {"confirm": True}),
    ("/api/fault/clear", None, "clear_fault", (), {}),
    ("/api/push", {"plan": "a1b2c3", "confirm": True}, "push_plan", ("a1b2c3",),
     {"confirm": True, "include": ()}),
    ("/api/push", {"plan": "a1b2c3", "confirm": True, "include": ["NDI_CR"]}, "push_plan",
     ("a1b2c3",), {"confirm": True, "include": ("NDI_CR",)}),
    ("/api/adaptive", {"on": True, "confirm": True}, "set_adaptive", (True,),
     {"confirm": True}),
    ("/api/adaptive", {"on": False}, "set_adaptive", (False,), {"confirm": False}),
    ("/api/events/7/acknowledge", None, "acknowledge_event", (7,), {}),
])
def test_actions_reach_the_session(base, session, path, body, method, args, kwargs):
    reply = request(base, "POST", path, body)
    assert reply.status == 200
    assert reply.json() == {"ok": True, "action": method, "message": "done",
                            "detail": {"x": None}, "refusal": None}  # inf in detail: null
    [call] = session.action_calls
    assert call.method == method and call.args == args
    assert call.kwargs == {"who": "rest:127.0.0.1", **kwargs}


def test_a_refused_action_is_409_with_the_result(base, session):
    session.results["inject_fault"] = ActionResult(
        False, "inject_fault", "vehicle denied MAV_CMD_INJECT_FAILURE (SYS_FAILURE_EN = 0)",
        {"ack": "DENIED"})
    reply = request(base, "POST", "/api/fault", {"motor": 2, "confirm": True})
    assert reply.status == 409
    assert reply.json()["message"].startswith("vehicle denied")
    assert reply.json()["detail"] == {"ack": "DENIED"}


def test_a_timed_out_push_is_409(base, session):
    session.results["push_plan"] = ActionResult(
        False, "push_plan", "no PARAM_VALUE for NDI_BR after 3 sets: timed out")
    reply = request(base, "POST", "/api/push", {"plan": "a1b2c3", "confirm": True})
    assert reply.status == 409 and "timed out" in reply.json()["message"]


def test_a_slow_action_does_not_block_the_views(base, session):
    session.delay_s["set_excitation"] = 0.6
    slow = threading.Thread(target=request, args=(base, "POST", "/api/excitation", {"on": True}))
    slow.start()
    time.sleep(0.1)
    started = time.monotonic()
    assert request(base, "GET", "/api/state", token=None).status == 200
    assert time.monotonic() - started < 0.4
    slow.join(TIMEOUT_S)


# -- bad bodies ------------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "body"), [
    ("/api/fault", {"motor": 7, "confirm": True}),
    ("/api/fault", {"motor": 0, "confirm": True}),
    ("/api/fault", {"motor": "x", "confirm": True}),
    ("/api/fault", {"motor": "2", "confirm": True}),
    ("/api/fault", {"motor": 2.5, "confirm": True}),
    ("/api/fault", {"confirm": True}),
    ("/api/fault", {"motor": 2, "confirm": "yes"}),
    ("/api/fault", {"motor": 2, "confirmed": True}),
    ("/api/fault", [2]),
    ("/api/excitation", {}),
    ("/api/excitation", {"on": "on"}),
    ("/api/push", {"confirm": True}),
    ("/api/push", {"plan": "", "confirm": True}),
    ("/api/push", {"plan": "a1b2c3", "include": "NDI_CR", "confirm": True}),
    ("/api/adaptive", {"confirm": True}),
])
def test_bad_bodies_are_422(base, session, path, body):
    reply = request(base, "POST", path, body)
    assert reply.status == 422
    assert isinstance(reply.json()["detail"], list)
    assert session.action_calls == []


@pytest.mark.parametrize("raw", [b"not json", b"{\"motor\": 2,", b"", b'{"motor": NaN}'])
def test_non_json_bodies_are_422(base, session, raw):
    reply = request(base, "POST", "/api/fault", raw=raw)
    assert reply.status == 422
    reply.json()  # strict, even when the input held a NaN
    assert session.action_calls == []


# -- failures ------------------------------------------------------------------------------
def test_a_session_exception_is_503_and_the_server_carries_on(base, session):
    session.raises["inject_fault"] = RuntimeError("link is not running")
    reply = request(base, "POST", "/api/fault", {"motor": 1, "confirm": True})
    assert reply.status == 503
    assert reply.json() == {"detail": "inject_fault failed: RuntimeError: link is not running"}

    session.raises["snapshot"] = KeyError("roll")
    assert request(base, "GET", "/api/state", token=None).status == 503
    assert request(base, "GET", "/api/health", token=None).status == 503

    session.raises.clear()
    assert request(base, "GET", "/api/health", token=None).status == 200
    assert request(base, "POST", "/api/excitation", {"on": False}).status == 200


# -- export --------------------------------------------------------------------------------
def test_export_downloads_the_archive(base, session):
    reply = request(base, "POST", "/api/export")
    assert reply.status == 200
    assert reply.body.startswith(b"PK")
    assert reply.headers["content-type"] == "application/zip"
    assert ".zip" in reply.headers["content-disposition"]
    [call] = session.calls
    written = Path(call.args[0])
    deadline = time.monotonic() + 2.0
    while written.exists() and time.monotonic() < deadline:  # removed after sending
        time.sleep(0.02)
    assert not written.exists()


def test_export_failure_is_503(base, session):
    session.raises["export"] = OSError("disk full")
    reply = request(base, "POST", "/api/export")
    assert reply.status == 503 and "disk full" in reply.json()["detail"]


# -- the strict JSON helper ------------------------------------------------------------------
def test_strict_json_converts_without_nan():
    doc = strict_json({"a": np.array([1.0, np.nan, np.inf]), "b": (np.float32(2.5), np.int64(3)),
                       "c": DiffRow("NDI_BR", None, -np.inf, None), 4: np.bool_(True)})
    assert doc == {"a": [1.0, None, None], "b": [2.5, 3],
                   "c": {"name": "NDI_BR", "before": None, "after": None,
                         "relative_change": None},
                   "4": True}
    json.dumps(doc, allow_nan=False)


def test_serve_refuses_a_taken_port(served):
    _, port = bound_address(served[1])
    with pytest.raises(RuntimeError, match="did not start"):
        serve(create_app(FakeSession(Path(".")), TOKEN), port=port, start_timeout_s=3.0)


# -- with the real session and the simulated vehicle ---------------------------------------
def test_the_real_session_over_rest(tmp_path):
    """One pass over the real StationSession flying the simulated vehicle: the contract
    above holds with real snapshots (strict JSON) and real vehicle confirmations."""
    from flying import FlyingVehicle, wait_for

    from gcs.server.session import StationSession
    from gcs.telemetry.link import Link

    with FlyingVehicle(speed=3.0, seed=3, max_wall_s=30.0) as flying:
        link = Link(flying.station_connection, heartbeat_timeout_s=2.0).start()
        station = StationSession(link, record_dir=tmp_path / "record",
                                 action_timeout_s=0.5).start()
        server, thread = serve(create_app(station, TOKEN), port=_free_port())
        base = "http://{}:{}".format(*bound_address(server))
        try:

            def flying_and_known() -> bool:
                state = request(base, "GET", "/api/state").json()  # strict, inf and all
                return (state["params"].get("EXC_ENABLE") == 1.0 and state["samples"] > 0
                        and state["attitude_deg"] is not None)

            wait_for(flying_and_known, 10.0, "telemetry and the vehicle's parameters")

            assert request(base, "POST", "/api/excitation", {"on": False}).status == 200
            assert flying.vehicle.firmware.params.get("EXC_ENABLE") == 0.0
            assert request(base, "POST", "/api/fault", {"motor": 2}).status == 428
            assert flying.vehicle.firmware.output_scale.tolist() == [1.0] * 4
            assert request(base, "POST", "/api/fault",
                           {"motor": 2, "confirm": True}).status == 200
            assert flying.vehicle.firmware.output_scale[1] < 1.0
            assert request(base, "POST", "/api/fault/clear").status == 200

            operator = request(base, "GET", "/api/events").json()["operator"]
            # every attempt is on record, the unconfirmed one too
            assert [(e["action"], e["ok"]) for e in operator] == [
                ("excitation", True), ("fault", False), ("fault", True), ("clear fault", True)]
            assert {e["who"] for e in operator} == {"rest:127.0.0.1"}
            assert request(base, "GET", "/api/history?seconds=5").status == 200

            def station_roll_trusted() -> bool:
                roll = request(base, "GET", "/api/state").json()["estimates"]["station"]
                return bool(roll.get("roll", {}).get("ok"))

            # without the excitation no fit is trusted (it cannot be told from the
            # feedback's): back on, and the station's fit starts afresh
            roll = request(base, "GET", "/api/state").json()["estimates"]["station"].get("roll")
            assert roll is None or not (roll["ok"] or roll["verdict"]["usable"])
            assert request(base, "POST", "/api/excitation", {"on": True}).status == 200
            wait_for(station_roll_trusted, 20.0, "a trusted station roll estimate")
            roll = request(base, "GET", "/api/state").json()["estimates"]["station"]["roll"]
            assert roll["verdict"]["usable"] and roll["verdict"]["word"] == "ok"
            plan = request(base, "GET", "/api/push/plan")
            assert plan.status == 200
            assert {"NDI_BR", "NDI_CR"} <= {row["name"] for row in plan.json()["rows"]}
            archive = request(base, "POST", "/api/export", timeout_s=ARCHIVE_TIMEOUT_S)
            assert archive.status == 200 and archive.body.startswith(b"PK")
        finally:
            stop(server, thread)
            station.stop()
            link.stop()
