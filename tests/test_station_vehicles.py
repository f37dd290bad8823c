"""Several vehicles, one station, with real processes: three ``gcs sim`` vehicles (two on
one UDP port, the third on another) into one ``gcs serve``, read and commanded over its
REST API, beside the same vehicle flown alone into a ``gcs serve`` of its own, and a
stray system that nobody accepted.

Every simulated vehicle flies the same seed, so each one's data are the lone vehicle's
(the simulation is deterministic in its own time): each vehicle's estimates must track
the lone vehicle's as closely as two stations fed the same data can (their estimators
start a few samples apart, when each has read the parameters), and be as close to the
truth. A fault injected on bravo must change nothing on alpha (its estimates still
track the lone vehicle's, no event, nothing in its recording); a push to alpha must
never reach bravo (the simulated vehicles count what arrives for another system).

The flight runs once per module, in phases that each test asks for (``Fleet``): started
(charlie waiting, then accepted), converged, bravo's fault detected, alpha's push, all
stopped. In real time it takes about 45 s.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from flying import free_udp_port
from flying import wait_for as _wait_for

from gcs.contract.dialect import connect, mavlink
from gcs.estimator.model import PAPER_TRUTH, model_for
from gcs.logs import tlog_packets
from gcs.settings import Settings, SettingsError, load, parse_vehicles

TOKEN = "fleet-operator-token-0123456789"
SPEED = 1.0  # five processes on two cores: faster starves them (each station costs ~12 %
# of a core per vehicle at real time, each simulated vehicle ~20 %)
SEED = 4
MOTOR_TERMS = ("Br", "Cr", "Bp", "Cp")
CONVERGED_S = 16.0  # vehicle time the accuracy is compared at
TRACK_WINDOW_S = 4.0  # compared over the last seconds before it
FAULT_MOTOR = 2  # roll
WAIT_S = 60.0  # any phase, at most


def phase(method):
    """A phase of the flight: run once, when first asked for; its outcome, or what made
    it fail, kept for every test that asks again (a failed phase is not flown twice)."""
    @functools.wraps(method)
    def run(self):
        done = self._phases.get(method.__name__)
        if done is None:
            try:
                done = (True, method(self))
            except BaseException as exc:  # kept and raised again
                done = (False, exc)
            self._phases[method.__name__] = done
        ok, value = done
        if not ok:
            raise value
        return value

    return property(run)


def wait_for(condition, timeout_s: float, what: str) -> None:
    """``flying.wait_for`` at a REST client's pace (the station's processes share 2 cores)."""
    _wait_for(condition, timeout_s, what, poll_s=0.25)


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Serve:
    """``gcs serve`` in a process of its own (REST only) on a free port; its console
    lines are kept (``lines``)."""

    def __init__(self, root: Path, *args: str) -> None:
        self.port = free_tcp_port()
        self.process = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "serve", "--no-dashboard", "--rest-port",
             str(self.port), "--record-dir", str(root), "--action-timeout-s", "4",
             "--duration", str(6 * WAIT_S), *args],
            env={**os.environ, "GCS_OPERATOR_TOKEN": TOKEN}, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append(line.rstrip("\n"))

    def cpu_s(self) -> float:
        """The process's CPU seconds so far (user + system)."""
        fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)  # closes its recordings
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._reader.join(timeout=5.0)


class Rest:
    """A station's REST API at ``base`` (the operator token on every POST)."""

    def __init__(self, station: Serve) -> None:
        self.base = f"http://127.0.0.1:{station.port}"

    def get(self, path: str) -> tuple[int, dict]:
        try:
            with urllib.request.urlopen(self.base + path, timeout=10) as reply:
                return reply.status, json.load(reply)
        except urllib.error.HTTPError as exc:
            return exc.code, json.load(exc)

    def state(self, path: str) -> dict:
        status, doc = self.get(path)
        assert status == 200, (path, status, doc)
        return doc

    def post(self, path: str, body: dict | None = None) -> tuple[int, dict]:
        data = json.dumps(body).encode() if body is not None else b""
        request = urllib.request.Request(
            self.base + path, data, method="POST",
            headers={"Authorization": f"Bearer {TOKEN}", "X-Operator": "tester",
                     **({"Content-Type": "application/json"} if body is not None else {})})
        try:
            with urllib.request.urlopen(request, timeout=45) as reply:
                return reply.status, json.load(reply)
        except urllib.error.HTTPError as exc:
            return exc.code, json.load(exc)


class Stray:
    """A system nobody listed or accepted (sysid 9, says it is a quadrotor named
    "intruder") on a port the station serves vehicles on: a heartbeat and ATTITUDE at
    a few Hz on its own thread, for at most ``WAIT_S * 3``; what reaches its socket is
    kept."""

    def __init__(self, port: int) -> None:
        self.conn = connect(f"udpout:127.0.0.1:{port}", 9, 1)
        self.received: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        deadline = time.monotonic() + 3 * WAIT_S
        k = 0
        while not self._stop.is_set() and time.monotonic() < deadline:
            mav = self.conn.mav
            if k % 5 == 0:
                mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                                   0, 0, mavlink.MAV_STATE_ACTIVE)
                mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"NAME intruder")
            mav.attitude_send(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            while (msg := self.conn.recv_msg()) is not None:
                if msg.get_type() != "BAD_DATA":
                    self.received.append(msg.get_type())
            k += 1
            self._stop.wait(0.1)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.conn.close()


def sim(sysid: int, name: str, port: int) -> subprocess.Popen:
    """``gcs sim`` as system ``sysid`` named ``name``, sending to ``port``."""
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "sim", "--sysid", str(sysid), "--name", name,
         "--seed", str(SEED), "--connect", f"udpout:127.0.0.1:{port}", "--speed", str(SPEED),
         "--duration", str(3 * WAIT_S), "--excite", "--failure-enable",
         "--no-onboard-estimation"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def tlog_messages(path: Path) -> list:
    """Every message of a recorded tlog, both directions."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for _, packet in tlog_packets(path)[0]:
        msg = parser.parse_char(bytes(packet))
        if msg is not None and msg.get_type() != "BAD_DATA":
            out.append(msg)
    return out


def motor_errors(state: dict, model) -> dict[str, float]:
    """Each motor term's station estimate relative to the truth, minus one."""
    out = {}
    for name in MOTOR_TERMS:
        axis = "roll" if name.endswith("r") else "pitch"
        value = state["estimates"]["station"][axis]["parameters"][name]["value"]
        out[name] = value / PAPER_TRUTH.value(model, name) - 1.0
    return out


TRACK_SIGMAS = 3.0
"""Where a station lost packets (a starved machine), its estimates are of other data than
the lone vehicle's: they must then agree within their bounds, this many combined
standard deviations, at every time compared."""


class Tracking(NamedTuple):
    relative: float
    """The largest relative gap between a vehicle's station estimates of the motor terms
    and the lone vehicle's."""
    sigmas: float
    """The largest gap in combined standard deviations."""
    lost: int
    """Packets either station lost from its vehicle, at the end of the comparison."""

    def holds(self, relative_bound: float) -> bool:
        """Fed the same data, the two stations agree to ``relative_bound``; else (packets
        lost) to ``TRACK_SIGMAS`` of their bounds."""
        if self.lost == 0:
            return self.relative < relative_bound
        return self.sigmas < TRACK_SIGMAS


def tracking(history: dict, alone: dict, since_s: float, lost: int) -> Tracking:
    """A vehicle's station estimates of the motor terms against the lone vehicle's, at the
    lone vehicle's times after ``since_s``."""
    t_alone, t = np.array(alone["t"]), np.array(history["t"])
    keep = (t_alone >= since_s) & (t_alone <= t[-1]) & (t_alone >= t[0])
    assert keep.sum() >= 5, f"too few estimates to compare ({keep.sum()})"
    relative = sigmas = 0.0
    for name in MOTOR_TERMS:
        key = f"station.{name}"
        ours = np.interp(t_alone[keep], t, np.array(history[key], dtype=float))
        ours_sd = np.interp(t_alone[keep], t, np.array(history[f"{key}.sd"], dtype=float))
        theirs = np.array(alone[key], dtype=float)[keep]
        theirs_sd = np.array(alone[f"{key}.sd"], dtype=float)[keep]
        relative = max(relative, float(np.nanmax(np.abs(ours / theirs - 1.0))))
        sigmas = max(sigmas, float(np.nanmax(np.abs(ours - theirs)
                                             / np.hypot(ours_sd, theirs_sd))))
    return Tracking(relative, sigmas, lost)


def lost_packets(*states: dict) -> int:
    """The packets the stations of these states lost from their vehicles."""
    return sum(int(state["link"]["lost_packets"]) for state in states)


class Fleet:
    """The flight's phases, each run once when first asked for (module docstring)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.ports = {"a": free_udp_port(), "b": free_udp_port(), "alone": free_udp_port()}
        self.model = model_for("plus")
        self.processes: dict[str, subprocess.Popen] = {}
        self.exits: dict[str, str] = {}
        self.stray: Stray | None = None
        self.alone_station = self.station = None
        self.stopped = False
        self._phases: dict[str, tuple[bool, object]] = {}

    # -- phase 1: started, charlie waiting then accepted ---------------------------------
    @phase
    def started(self) -> dict:
        a, b = self.ports["a"], self.ports["b"]
        self.alone_station = Serve(self.root / "alone",
                                   "--connect", f"udpin:127.0.0.1:{self.ports['alone']}")
        self.station = Serve(self.root / "fleet", "--connect", f"udpin:127.0.0.1:{a}",
                             "--connect", f"udpin:127.0.0.1:{b}",
                             "--vehicle", "1=alpha", "--vehicle", "2=bravo")
        self.console = self.station.lines
        self.alone, self.rest = Rest(self.alone_station), Rest(self.station)

        def up(rest: Rest) -> bool:
            try:
                return rest.get("/api/vehicles")[0] == 200
            except OSError:  # not listening yet
                return False

        wait_for(lambda: up(self.rest) and up(self.alone), WAIT_S, "both stations' REST API")
        self.stray = Stray(a)
        self.processes = {"alone": sim(1, "alone", self.ports["alone"]),
                          "alpha": sim(1, "alpha", a), "bravo": sim(2, "bravo", a),
                          "charlie": sim(3, "charlie", b)}
        out: dict = {}

        def charlie_waits() -> bool:
            doc = self.rest.state("/api/vehicles")
            out["vehicles"] = doc
            waiting = {w["sysid"]: w for w in doc["waiting"]}
            return (3 in waiting and waiting[3]["says"]["name"] == "charlie" and 9 in waiting
                    and all(v["vehicle_time_s"] for v in doc["vehicles"]))

        wait_for(charlie_waits, WAIT_S, "alpha and bravo flying, charlie and the stray waiting")
        out["charlie refused"] = self.rest.post("/api/vehicles/3/excitation", {"on": True})
        out["charlie view"] = self.rest.get("/api/vehicles/3/state")
        out["accept unconfirmed"] = self.rest.post("/api/vehicles/3/accept", {})
        out["accepted"] = self.rest.post("/api/vehicles/3/accept", {"confirm": True})
        out["accepted again"] = self.rest.post("/api/vehicles/3/accept", {"confirm": True})
        return out

    # -- phase 2: converged ----------------------------------------------------------------
    @phase
    def converged(self) -> dict:
        assert self.started["accepted"][0] == 200, self.started["accepted"]

        def flown(rest: Rest, path: str) -> bool:
            return (rest.state(path)["vehicle_time_s"] or 0.0) >= CONVERGED_S

        wait_for(lambda: flown(self.alone, "/api/state")
                 and all(flown(self.rest, f"/api/vehicles/{n}/state") for n in (1, 2, 3)),
                 WAIT_S, f"{CONVERGED_S} s of vehicle time everywhere")
        cpu0, wall0 = self.station.cpu_s(), time.monotonic()
        time.sleep(3.0)  # the station's CPU over three seconds of three vehicles
        cpu = (self.station.cpu_s() - cpu0) / (time.monotonic() - wall0)
        alone = self.alone.state("/api/history?seconds=30")
        alone_state = self.alone.state("/api/state")
        out = {"cpu": cpu, "alone": motor_errors(alone_state, self.model),
               "errors": {}, "tracking": {}, "states": {}}
        for n in (1, 2, 3):
            state = self.rest.state(f"/api/vehicles/{n}/state")
            out["states"][n] = state
            out["errors"][n] = motor_errors(state, self.model)
            history = self.rest.state(f"/api/vehicles/{n}/history?seconds=30")
            out["tracking"][n] = tracking(history, alone, CONVERGED_S - TRACK_WINDOW_S,
                                          lost_packets(state, alone_state))
        out["vehicles"] = self.rest.state("/api/vehicles")
        return out

    # -- phase 3: a fault on bravo ---------------------------------------------------------
    @phase
    def faulted(self) -> dict:
        assert self.converged
        out = {"before": {n: self.rest.state(f"/api/vehicles/{n}/events")["changes"]
                          for n in (1, 2, 3)}}
        since = self.rest.state("/api/vehicles/2/state")["vehicle_time_s"]
        out["fault"] = self.rest.post("/api/vehicles/2/fault",
                                      {"motor": FAULT_MOTOR, "confirm": True})
        out["since"] = since

        def bravo_alarm() -> bool:  # a roll alarm with its onset after the fault was sent
            changes = self.rest.state("/api/vehicles/2/events")["changes"]
            return any(c["axis"] == "roll" and c["alarm"] and c["onset_t"] >= since - 0.5
                       for c in changes)

        wait_for(bravo_alarm, WAIT_S, "bravo's roll alarm")
        time.sleep(2.0)  # alpha compared over the fault's first seconds and more
        alone = self.alone.state("/api/history?seconds=30")
        alpha = self.rest.state("/api/vehicles/1/history?seconds=30")
        out["events"] = {n: self.rest.state(f"/api/vehicles/{n}/events") for n in (1, 2, 3)}
        out["states"] = {n: self.rest.state(f"/api/vehicles/{n}/state") for n in (1, 2, 3)}
        out["alpha tracking"] = tracking(alpha, alone, since, lost_packets(
            out["states"][1], self.alone.state("/api/state")))
        return out

    # -- phase 4: a push to alpha, then everything stopped -----------------------------------
    @phase
    def pushed(self) -> dict:
        assert self.faulted
        try:
            return self._push()
        finally:
            self.stop()  # whatever came of it: the vehicles' counts, the recordings

    def _push(self) -> dict:
        bravo_before = self.rest.state("/api/vehicles/2/state")["params"]
        status, plan = self.rest.get("/api/vehicles/1/push/plan")
        assert status == 200, plan
        out = {"plan": plan, "push": self.rest.post(
            "/api/vehicles/1/push", {"plan": plan["id"], "confirm": True})}
        out["unnamed push"] = self.rest.post("/api/push", {"plan": plan["id"], "confirm": True})
        time.sleep(1.0)
        out["bravo params"] = (bravo_before, self.rest.state("/api/vehicles/2/state")["params"])
        out["alpha params"] = self.rest.state("/api/vehicles/1/state")["params"]
        out["stray"] = (self.rest.get("/api/vehicles/9/state"),
                        self.rest.post("/api/vehicles/9/excitation", {"on": True}),
                        self.rest.post("/api/vehicles/9/fault", {"motor": 1, "confirm": True}),
                        self.rest.get("/api/vehicles/42/state"))
        out["vehicles"] = self.rest.state("/api/vehicles")
        out["primary log"] = self.rest.state("/api/vehicles/1/events")["operator"]
        return out

    def stop(self) -> None:
        if self.stopped:
            return
        self.stopped = True
        for process in self.processes.values():
            if process.poll() is None:
                # The vehicle prints its counts. SIGTERM, not SIGINT: a process started
                # in the background of a script inherits SIGINT ignored.
                process.send_signal(signal.SIGTERM)
        for name, process in self.processes.items():
            try:
                _, err = process.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                process.kill()
                _, err = process.communicate()
                err += "\n(killed: no exit 60 s after Ctrl-C)"
            self.exits[name] = f"{err}\n(exit {process.returncode})"
        for station in (self.station, self.alone_station):
            if station is not None:
                station.stop()  # after the vehicles: the recordings hold their exits
        if self.stray is not None:
            self.stray.close()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    flight = Fleet(tmp_path_factory.mktemp("vehicles"))
    try:
        yield flight
    finally:
        flight.stop()


# -- served, waiting, accepted ----------------------------------------------------------------
def test_listed_vehicles_are_served_and_the_others_wait(fleet):
    doc = fleet.started["vehicles"]
    served = {v["sysid"]: v for v in doc["vehicles"]}
    assert set(served) == {1, 2}
    assert (served[1]["name"], served[2]["name"]) == ("alpha", "bravo")
    assert served[1]["primary"] and not served[2]["primary"]
    assert served[1]["connection"] == served[2]["connection"] == (
        f"udpin:127.0.0.1:{fleet.ports['a']}")
    waiting = {w["sysid"]: w for w in doc["waiting"]}
    charlie, stray = waiting[3], waiting[9]
    assert charlie["says"] == {"type": "MAV_TYPE_QUADROTOR",
                               "autopilot": "MAV_AUTOPILOT_GENERIC", "name": "charlie"}
    assert charlie["connection"] == f"udpin:127.0.0.1:{fleet.ports['b']}"
    assert charlie["address"].startswith("127.0.0.1:") and charlie["messages"] > 0
    assert stray["says"]["name"] == "intruder" and stray["connection"] == served[1]["connection"]


def test_a_waiting_vehicle_gets_no_action_until_accepted(fleet):
    started = fleet.started
    status, refused = started["charlie refused"]
    assert status == 409 and refused["refusal"] == "invalid"
    assert refused["vehicle"] == {"sysid": 3, "name": "charlie"}
    assert "waiting for acceptance" in refused["message"]
    assert started["charlie view"][0] == 409
    status, unconfirmed = started["accept unconfirmed"]
    assert status == 428 and unconfirmed["refusal"] == "unconfirmed"
    status, accepted = started["accepted"]
    assert status == 200 and accepted["vehicle"] == {"sysid": 3, "name": "charlie"}
    assert accepted["detail"]["record_dir"].endswith("vehicle-3")
    assert started["accepted again"][0] == 409  # served already
    console = "\n".join(fleet.console)
    assert "vehicle 3 (charlie) accepted" in console and "(rest:tester@127.0.0.1)" in console


def test_a_stray_system_stays_waiting_and_is_refused_everything(fleet):
    pushed = fleet.pushed
    view, excitation, fault, unknown = pushed["stray"]
    assert view[0] == 409 and excitation[0] == 409 and fault[0] == 409
    assert excitation[1]["vehicle"] == {"sysid": 9, "name": "intruder"}
    assert unknown[0] == 404
    assert 9 in {w["sysid"] for w in pushed["vehicles"]["waiting"]}
    assert 9 not in {v["sysid"] for v in pushed["vehicles"]["vehicles"]}
    told = [line for line in fleet.console if "system 9 " in line]
    assert len(told) == 1 and "(MAV_TYPE_QUADROTOR, says 'intruder') heard on" in told[0]
    assert "waiting until an operator accepts it" in told[0]
    # nothing but the station's heartbeat reached it, and every refusal is on record
    assert set(fleet.stray.received) <= {"HEARTBEAT"}, set(fleet.stray.received)
    refused = [e for e in pushed["primary log"] if (e["vehicle"] or {}).get("sysid") == 9]
    assert {e["action"] for e in refused} >= {"excitation", "fault"}
    assert not any(e["ok"] for e in refused)


# -- accuracy ------------------------------------------------------------------------------
def test_each_vehicle_is_as_accurate_as_flown_alone(fleet):
    converged = fleet.converged
    alone = converged["alone"]
    for n in (1, 2, 3):
        errors = converged["errors"][n]
        for name in MOTOR_TERMS:
            assert abs(errors[name]) <= max(0.02, 1.5 * abs(alone[name])) + 0.005, (
                n, name, errors[name], alone[name])
    # alpha and bravo from the start, charlie accepted a few seconds late
    track = converged["tracking"]
    assert track[1].holds(0.02) and track[2].holds(0.02) and track[3].holds(0.03), track
    for vehicle in converged["vehicles"]["vehicles"]:
        # (not always "up": on a busy machine the IMU rate on arrival may dip below 80 %)
        assert vehicle["link"] != "lost", vehicle
        assert vehicle["usable_axes"].startswith("3 of"), vehicle


def test_no_sample_is_lost_with_three_vehicles(fleet):
    # the station's whole process, three vehicles at 100 Hz: about 20-35 % of a core here
    assert fleet.converged["cpu"] < 0.8, fleet.converged["cpu"]
    for n, state in fleet.converged["states"].items():
        link = state["link"]
        assert link["lost_packets"] == 0, (n, link["describe"])
        assert link["conflict"] is None, (n, link["conflict"])
        rate = state["sample_rate_hz"]
        assert rate == pytest.approx(100.0, rel=0.02), (n, rate)


# -- isolation ---------------------------------------------------------------------------------
def test_a_fault_on_bravo_changes_nothing_on_alpha(fleet):
    faulted = fleet.faulted
    status, fault = faulted["fault"]
    assert status == 200 and fault["vehicle"] == {"sysid": 2, "name": "bravo"}, fault
    assert faulted["states"][2]["vehicle"]["injected_faults"] == [FAULT_MOTOR]
    assert faulted["states"][1]["vehicle"]["injected_faults"] == []
    assert faulted["states"][3]["vehicle"]["injected_faults"] == []
    assert all(changes == [] for changes in faulted["before"].values()), faulted["before"]
    alarms = [c for c in faulted["events"][2]["changes"] if c["alarm"]]
    assert alarms and {c["axis"] for c in alarms} == {"roll"}, alarms
    assert all(c["onset_t"] >= faulted["since"] - 0.5 for c in alarms), alarms
    assert faulted["events"][1]["changes"] == [] and faulted["events"][3]["changes"] == []
    # alpha still flies what the lone vehicle flies (bravo's fault moved bravo's roll
    # terms tens of sigmas, below)
    assert faulted["alpha tracking"].holds(0.02), faulted["alpha tracking"]
    bravo_roll = faulted["states"][2]["estimates"]["station"]["roll"]["parameters"]["Br"]
    alpha_roll = faulted["states"][1]["estimates"]["station"]["roll"]["parameters"]["Br"]
    assert abs(bravo_roll["value"] / alpha_roll["value"] - 1.0) > 0.05  # bravo's did move,
    # by more sigmas than a lossy link lets alpha stray (the check above has the power)
    moved = abs(bravo_roll["value"] - alpha_roll["value"]) / np.hypot(bravo_roll["sigma"],
                                                                      alpha_roll["sigma"])
    assert moved > 2 * TRACK_SIGMAS, (moved, bravo_roll, alpha_roll)


def test_a_push_to_alpha_never_reaches_bravo(fleet):
    pushed = fleet.pushed
    status, push = pushed["push"]
    assert status == 200, push
    assert push["vehicle"] == {"sysid": 1, "name": "alpha"}
    before, after = pushed["bravo params"]
    assert {k: v for k, v in after.items() if k.startswith("NDI_")} == {
        k: v for k, v in before.items() if k.startswith("NDI_")}
    sent = {r["name"]: r["after"] for r in pushed["plan"]["rows"] if r["included"]}
    assert sent and all(pushed["alpha params"][k] == pytest.approx(v, rel=1e-6)
                        for k, v in sent.items())


def test_nothing_for_one_vehicle_reaches_another(fleet):
    """Each simulated vehicle counts what arrived addressed to another system: on a port
    two vehicles share, a station that wrote to every sender would fail this (bravo
    would hear alpha's parameter requests and push, alpha bravo's fault)."""
    with contextlib.suppress(Exception):
        _ = fleet.pushed  # (its own test says whether the push went)
    fleet.stop()
    assert set(fleet.exits) == {"alone", "alpha", "bravo", "charlie"}
    for name, err in fleet.exits.items():
        counts = [line for line in err.splitlines() if line.startswith("gcs sim: ")
                  and "ticks," in line]
        assert counts and "0 for another system" in counts[-1], (name, err)


def test_an_action_without_a_vehicle_is_refused_while_several_are_served(fleet):
    status, refused = fleet.pushed["unnamed push"]
    assert status == 409 and "name the vehicle" in refused["message"]


def test_each_vehicle_records_its_own_session(fleet):
    assert fleet.pushed
    [folder] = (fleet.root / "fleet").iterdir()
    alpha, bravo, charlie = folder, folder / "vehicle-2", folder / "vehicle-3"
    for session in (alpha, bravo, charlie):
        assert (session / "telemetry.tlog").is_file() and (session / "events.jsonl").is_file()

    def operator(session: Path) -> list[dict]:
        lines = (session / "events.jsonl").read_text().splitlines()
        return [r["operator"] for r in map(json.loads, lines) if "operator" in r]

    assert [e["action"] for e in operator(bravo) if e["ok"]] == ["fault"]
    assert all(e["vehicle"]["sysid"] == 2 for e in operator(bravo))
    assert "fault" not in {e["action"] for e in operator(alpha) if e["ok"]}
    assert "push" in {e["action"] for e in operator(alpha) if e["ok"]}
    assert [e["action"] for e in operator(charlie)] == ["accept"]

    def sent(session: Path) -> set[tuple[str, int]]:
        """What the station sent in that tlog: (type, target system)."""
        return {(m.get_type(), getattr(m, "target_system", 0))
                for m in tlog_messages(session / "telemetry.tlog")
                if m.get_srcSystem() == 255}

    assert ("COMMAND_LONG", 2) in sent(bravo)
    assert not any(kind == "COMMAND_LONG" for kind, _ in sent(alpha))
    assert ("PARAM_SET", 1) in sent(alpha) and not any(k == "PARAM_SET" for k, _ in sent(bravo))
    for session, sysid in ((alpha, 1), (bravo, 2), (charlie, 3)):
        targets = {t for _, t in sent(session)} - {0}
        assert targets == {sysid}, (session, targets)
        received = {m.get_srcSystem() for m in tlog_messages(session / "telemetry.tlog")}
        received -= {255}
        assert received == {sysid}, (session, received)


# -- settings ---------------------------------------------------------------------------------
def test_the_vehicles_and_connections_settings(tmp_path):
    assert parse_vehicles("1=alpha 2 3=charlie") == ((1, "alpha"), (2, None), (3, "charlie"))
    for bad, message in (("0", "1..254"), ("255", "1..254"), ("x=alpha", "SYSID"),
                         ("1=al pha", "SYSID"), ("1=" + "n" * 33, "a name"),
                         ("1 1=again", "named twice")):
        with pytest.raises(SettingsError, match=message):
            parse_vehicles(bad)
    config = tmp_path / "gcs.toml"
    config.write_text('connect = ["udpin:127.0.0.1:14550", "udpin:127.0.0.1:14560"]\n'
                      'vehicles = ["1=alpha", 2]\n')
    settings, origin = load(type("Args", (), {"config": config})(), environ={})
    assert settings.connections == ("udpin:127.0.0.1:14550", "udpin:127.0.0.1:14560")
    assert settings.vehicle_list == ((1, "alpha"), (2, None))
    from gcs.cli import build_parser

    args = build_parser("serve").parse_args(
        ["serve", "--connect", "udpin:127.0.0.1:1", "--connect", "udpin:127.0.0.1:2",
         "--vehicle", "4=delta"])
    settings, origin = load(args, environ={})
    assert settings.connections == ("udpin:127.0.0.1:1", "udpin:127.0.0.1:2")
    assert settings.vehicle_list == ((4, "delta"),) and origin["vehicles"] == "command line"
    with pytest.raises(SettingsError, match="at least one"):
        Settings(connect=" ")

