"""Several vehicles through the REST API of a real station (gcs.server.roster,
gcs.server.app), against fake vehicles that speak plain pymavlink on one loopback UDP
port: with no list the first vehicle is served as a single one always was, the others
wait and get no action until an operator accepts them (token, confirmation), and each
served vehicle has the same routes under /api/vehicles/{sysid}. Every wait is bounded."""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.error
import urllib.request

import pytest

from gcs.contract.dialect import connect, mavlink
from gcs.server.app import bound_address
from gcs.server.station import Station
from gcs.settings import Settings

TOKEN = "vehicles-rest-token-0123456789"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(condition, timeout_s: float = 10.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


class Fake:
    """A system on the station's port: heartbeats (a quadrotor, or ``mav_type``; armed
    with ``base_mode`` MAV_MODE_FLAG_SAFETY_ARMED) and
    ATTITUDE at 20 Hz on a thread, for at most 60 s; keeps what reaches it."""

    def __init__(self, port: int, system: int, mav_type: int = mavlink.MAV_TYPE_QUADROTOR,
                 name: str | None = None, base_mode: int = 0) -> None:
        self.conn = connect(f"udpout:127.0.0.1:{port}", system, 1)
        self.mav_type, self.name, self.base_mode = mav_type, name, base_mode
        self.received: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        deadline = time.monotonic() + 60.0
        k = 0
        while not self._stop.is_set() and time.monotonic() < deadline:
            mav = self.conn.mav
            if k % 10 == 0:
                autopilot = (mavlink.MAV_AUTOPILOT_INVALID if self.mav_type == mavlink.MAV_TYPE_GCS
                             else mavlink.MAV_AUTOPILOT_GENERIC)
                mav.heartbeat_send(self.mav_type, autopilot, self.base_mode, 0,
                                   mavlink.MAV_STATE_ACTIVE)
                if self.name:
                    mav.statustext_send(mavlink.MAV_SEVERITY_INFO, f"NAME {self.name}".encode())
            mav.attitude_send(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            while (msg := self.conn.recv_msg()) is not None:
                if msg.get_type() != "BAD_DATA":
                    self.received.append(msg)
            k += 1
            self._stop.wait(0.05)

    def kinds(self) -> set[str]:
        return {m.get_type() for m in list(self.received)}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.conn.close()


class Api:
    def __init__(self, station: Station) -> None:
        host, port = bound_address(station._rest[0])
        self.base = f"http://{host}:{port}"

    def call(self, method: str, path: str, body: dict | None = None) -> tuple[int, dict]:
        data = json.dumps(body).encode() if body is not None else None
        headers = {"Authorization": f"Bearer {TOKEN}"} if method == "POST" else {}
        if body is not None:
            headers["Content-Type"] = "application/json"
        request = urllib.request.Request(self.base + path, data, headers, method=method)
        try:
            with urllib.request.urlopen(request, timeout=10) as reply:
                return reply.status, json.load(reply)
        except urllib.error.HTTPError as exc:
            return exc.code, json.load(exc)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    port = free_port()
    station = Station(Settings(connect=f"udpin:127.0.0.1:{port}", rest_port=0,
                               operator_token=TOKEN, action_timeout_s=0.3,
                               record_dir=str(tmp_path_factory.mktemp("sessions"))),
                      dashboard=False).start()
    fakes = {1: Fake(port, 1, name="alpha"), 2: Fake(port, 2, name="bravo"),
             200: Fake(port, 200, mavlink.MAV_TYPE_GCS)}
    api = Api(station)
    try:
        wait_for(lambda: {w["sysid"] for w in api.call("GET", "/api/vehicles")[1]["waiting"]}
                 == {2} and station.link.claim == 1, what="vehicle 1 served, 2 waiting")
        yield station, api, fakes
    finally:
        station.stop()
        for fake in fakes.values():
            fake.close()


def test_the_first_vehicle_is_served_as_one_always_was(fleet):
    station, api, _ = fleet
    status, doc = api.call("GET", "/api/vehicles")
    assert status == 200 and not doc["listed"]
    [one] = doc["vehicles"]
    assert (one["sysid"], one["name"], one["primary"], one["served"]) == (1, "alpha", True,
                                                                         "elected")
    assert api.call("GET", "/api/state")[1]["link"]["vehicle"] == [1, 1]
    assert api.call("GET", "/api/vehicles/1/state")[0] == 200
    assert [o["sysid"] for o in doc["other_systems"]] == [200]  # a station, not a vehicle
    assert doc["other_systems"][0]["says"]["type"] == "MAV_TYPE_GCS"


def test_a_waiting_vehicle_is_refused_and_the_refusal_is_on_record(fleet):
    station, api, fakes = fleet
    status, doc = api.call("POST", "/api/vehicles/2/excitation", {"on": True})
    assert status == 409 and doc["vehicle"] == {"sysid": 2, "name": "bravo"}
    assert doc["detail"]["vehicle"] == "waiting"
    assert api.call("GET", "/api/vehicles/2/events")[0] == 409
    assert api.call("GET", "/api/vehicles/42/state")[0] == 404
    assert api.call("POST", "/api/vehicles/42/fault", {"motor": 1, "confirm": True})[0] == 404
    log = api.call("GET", "/api/events")[1]["operator"]
    refused = [e for e in log if e["action"] == "excitation"]
    assert refused and refused[-1]["vehicle"]["sysid"] == 2 and not refused[-1]["ok"]
    time.sleep(0.3)
    assert "PARAM_SET" not in fakes[2].kinds()


def test_accepting_needs_a_confirmation_and_a_vehicle(fleet):
    station, api, _ = fleet
    status, doc = api.call("POST", "/api/vehicles/2/accept", {})
    assert status == 428 and doc["refusal"] == "unconfirmed"
    assert "MAV_TYPE_QUADROTOR at 127.0.0.1:" in doc["message"]
    status, doc = api.call("POST", "/api/vehicles/200/accept", {"confirm": True})
    assert status == 409 and "does not say it is a vehicle (MAV_TYPE_GCS)" in doc["message"]
    status, doc = api.call("POST", "/api/vehicles/42/accept", {"confirm": True})
    assert status == 409 and "has not been heard" in doc["message"]
    status, doc = api.call("POST", "/api/vehicles/1/accept", {"confirm": True})
    assert status == 409 and "served already (elected)" in doc["message"]
    status, _ = api.call("POST", "/api/vehicles/2/accept", {"confirm": True, "name": "b c"})
    assert status == 422  # not a name
    assert len(station.roster.served()) == 1


def test_an_accepted_vehicle_gets_its_own_session_and_routes(fleet):
    station, api, fakes = fleet
    status, doc = api.call("POST", "/api/vehicles/2/accept", {"confirm": True, "name": "bee"})
    assert status == 200, doc
    assert doc["vehicle"] == {"sysid": 2, "name": "bee"}  # the operator's name wins
    assert station.link.pinned == 1  # the primary never moves to another system now
    wait_for(lambda: api.call("GET", "/api/vehicles/2/state")[1]["link"]["connected"],
             what="vehicle 2's own link up")
    state = api.call("GET", "/api/vehicles/2/state")[1]
    assert state["link"]["vehicle"] == [2, 1]
    assert state["recording"].endswith("vehicle-2")
    served = api.call("GET", "/api/vehicles")[1]
    assert [v["sysid"] for v in served["vehicles"]] == [1, 2] and served["waiting"] == []
    # an action on vehicle 2 goes to vehicle 2's address only (the fake does not answer)
    status, doc = api.call("POST", "/api/vehicles/2/excitation", {"on": True})
    assert status == 409 and doc["refusal"] == "failed" and doc["vehicle"]["sysid"] == 2
    assert "PARAM_SET" in fakes[2].kinds() and "PARAM_SET" not in fakes[1].kinds()
    assert "PARAM_SET" not in fakes[200].kinds()
    log = api.call("GET", "/api/vehicles/2/events")[1]["operator"]
    assert [e["action"] for e in log][:2] == ["accept", "excitation"]
    assert all(e["vehicle"] == {"sysid": 2, "name": "bee"} for e in log)
    # the routes without a vehicle act on nobody while two are served
    status, doc = api.call("POST", "/api/excitation", {"on": True})
    assert status == 409 and "name the vehicle" in doc["message"]
    assert "2 vehicles are served (vehicle 1 (alpha), vehicle 2 (bee))" in doc["message"]
    assert api.call("GET", "/api/state")[1]["link"]["vehicle"] == [1, 1]  # views: primary


def test_no_more_vehicles_than_the_station_serves(fleet):
    station, api, fakes = fleet
    port = int(station.transports[0].connection.rsplit(":", 1)[1])
    third = Fake(port, 3)
    try:
        wait_for(lambda: 3 in {w["sysid"] for w in api.call("GET", "/api/vehicles")[1][
            "waiting"]}, what="vehicle 3 waiting")
        station.roster.max_vehicles = len(station.roster.served())
        status, doc = api.call("POST", "/api/vehicles/3/accept", {"confirm": True})
        assert status == 409 and "vehicles at most" in doc["message"]
    finally:
        third.close()
