"""A vehicle that reboots under a running station, with the real processes: ``gcs
serve`` (link, session, REST) and ``gcs sim`` killed with SIGKILL (a power cut) and
started again with other parameters, once in the middle of a model push.

Between them, a loopback UDP relay (``gcs.telemetry.netem``) delays every datagram by
``DELAY_S`` each way, as a radio does: a push then takes a few seconds (a kill can
land in its middle) and the re-read takes long enough to be seen. What must show:

- the reboot in the REST state within 2 s of the new vehicle's start, with the
  problem listed, in the operator log and events.jsonl;
- every state polled after it either says the vehicle's values are unknown (empty
  parameters, null flags, no fault) or equals what the new vehicle holds: never the
  values from before;
- the parameters re-read without anyone asking, equal to the new vehicle's;
- a push the reboot interrupted: refused as ``interrupted``, naming the reboot, and
  nothing of it shown as held.

Figures (printed; ``-s`` shows them): the reboot's age when REST first showed it and
when the re-read was complete, from the new vehicle's start line.
"""

from __future__ import annotations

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

import numpy as np
import pytest
from flying import free_udp_port, wait_for

from gcs.contract.parameters import model_param_name
from gcs.estimator.model import PAPER_TRUTH, model_for
from gcs.sim.firmware import FirmwareConfig
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.netem import LinkEmulator

TOKEN = "reboot-test-operator-token-0123456789"
DELAY_S = 0.03
SPEED = 3.0
SHOWN_WITHIN_S = 2.0
PARAM_SET = 23


class Relay(LinkEmulator):
    """The relay, counting the PARAM_SETs it carries to the vehicle (``sets``), and
    setting ``staging`` once ``stage_after`` of them went since ``arm()``: the moment
    a push is staging its values. ``resumed_s``: when the vehicle's first datagram
    after a silence of half a second came (a rebooted vehicle's first word)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.resumed_s: float | None = None
        self._last_up: float | None = None
        self.sets = 0
        self.staging = threading.Event()
        self._armed_at: int | None = None
        self.stage_after = 2

    def arm(self) -> None:
        self._armed_at = self.sets
        self.staging.clear()

    def _schedule(self, direction, out, to, data: bytes) -> None:
        if direction is self.uplink:
            now = time.monotonic()
            if self._last_up is not None and now - self._last_up > 0.5:
                self.resumed_s = now
            self._last_up = now
        if direction is self.downlink and len(data) > 10:
            msgid = data[7] | data[8] << 8 | data[9] << 16 if data[0] == 0xFD else data[5]
            if msgid == PARAM_SET:
                self.sets += 1
                if self._armed_at is not None and self.sets - self._armed_at >= \
                        self.stage_after:
                    self.staging.set()
        super()._schedule(direction, out, to, data)


def _free_tcp_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


class Sim:
    """One ``gcs sim`` process; ``started_s``: when it printed its start line (its first
    tick follows at once)."""

    def __init__(self, port: int, *args: str) -> None:
        self.args = args
        self.process = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "sim", "--connect", f"udpout:127.0.0.1:{port}",
             "--speed", str(SPEED), "--duration", "120", *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
        self.started_s: float | None = None
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            if self.started_s is None and "vehicle sysid 1" in line:
                self.started_s = time.monotonic()
            self.lines.append(line)

    def wait_started(self) -> float:
        wait_for(lambda: self.started_s is not None, 30.0, f"gcs sim {self.args} to start")
        return self.started_s

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)  # a power cut: nothing said, nothing saved
        self.process.wait(timeout=10.0)


def expected_params(*args: str) -> dict[str, float]:
    """What a ``gcs sim`` started with ``args`` holds (the same constructor, here)."""
    overrides: dict[str, float] = {}
    if "--excite" in args:
        overrides["EXC_ENABLE"] = 1.0
    if "--failure-enable" in args:
        overrides["SYS_FAILURE_EN"] = 1.0
    model = model_for("plus")
    terms = {model_param_name(p): p for p in model.parameter_names}
    booted = {}
    for i, a in enumerate(args):
        if a == "--param":
            name, value = args[i + 1].split("=")
            if name in terms:
                booted[terms[name]] = float(value)
            else:
                overrides[name] = float(value)
    vehicle = SimulatedVehicle(param_overrides=overrides,
                               initial_model=PAPER_TRUTH.with_values(model, booted),
                               firmware_config=FirmwareConfig())
    return vehicle.firmware.params.snapshot()


def same_f32(a: dict, b: dict) -> list[str]:
    """The names whose values differ at float32 (the wire's precision), or are missing."""
    return [n for n in sorted(set(a) | set(b))
            if n not in a or n not in b or np.float32(a[n]) != np.float32(b[n])]


class Station:
    """``gcs serve`` (no dashboard) behind the relay; REST helpers."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        station_port, self.vehicle_port = free_udp_port(), free_udp_port()
        self.relay = Relay(self.vehicle_port, station_port, delay_s=DELAY_S).start()
        token = folder / "token"
        token.write_text(TOKEN)
        token.chmod(0o600)
        self.rest = f"http://127.0.0.1:{_free_tcp_port()}"
        self.process = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "serve", "--no-dashboard", "--rest-port",
             self.rest.rsplit(":", 1)[1], "--operator-token-file", str(token),
             "--connect", f"udpin:127.0.0.1:{station_port}",
             "--record-dir", str(folder / "sessions")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())

    def state(self) -> dict:
        with urllib.request.urlopen(self.rest + "/api/state", timeout=5) as answer:
            return json.loads(answer.read())

    def get(self, path: str) -> dict:
        with urllib.request.urlopen(self.rest + path, timeout=5) as answer:
            return json.loads(answer.read())

    def post(self, path: str, body: dict, timeout_s: float = 30.0) -> tuple[int, dict]:
        request = urllib.request.Request(
            self.rest + path, data=json.dumps(body).encode(), method="POST",
            headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json",
                     "X-Operator": "tester"})
        try:
            with urllib.request.urlopen(request, timeout=timeout_s) as answer:
                return answer.status, json.loads(answer.read())
        except urllib.error.HTTPError as exc:
            return exc.code, json.loads(exc.read() or b"{}")

    def up(self) -> bool:
        try:
            state = self.state()
        except (OSError, ValueError):
            return False
        return state["link"]["connected"] and bool(state["params"])

    def events(self) -> list[dict]:
        (session,) = (self.folder / "sessions").iterdir()
        return [json.loads(line) for line in
                (session / "events.jsonl").read_text().splitlines() if line]

    def stop(self) -> str:
        self.process.send_signal(signal.SIGTERM)
        try:
            out, _ = self.process.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            out, _ = self.process.communicate()
        self.relay.stop()
        return out


class Watch:
    """Polls the REST state every 10 ms from ``start()``; ``seen``: (time, state)."""

    def __init__(self, station: Station) -> None:
        self.station = station
        self.seen: list[tuple[float, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.seen.append((time.monotonic(), self.station.state()))
            except (OSError, ValueError):
                pass
            self._stop.wait(0.01)

    def __enter__(self) -> Watch:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def first(self, condition, timeout_s: float, what: str) -> tuple[float, dict]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, state in list(self.seen):
                if condition(state):
                    return t, state
            time.sleep(0.01)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def reboot_number(state: dict) -> int:
    reboot = state["vehicle"]["reboot"]
    return 0 if reboot is None else reboot["number"]


def check_never_stale(watch: Watch, number: int, holds: dict[str, float]) -> int:
    """Every state polled once reboot ``number`` was shown says the vehicle's values are
    unknown, or equals ``holds`` (the new vehicle's): never the values from before.
    Returns how many said unknown."""
    unknown = 0
    for _, state in watch.seen:
        if reboot_number(state) < number:
            continue
        vehicle = state["vehicle"]
        if vehicle["reboot"]["rereading"]:
            unknown += 1
            assert state["params"] == {} and vehicle["excitation"] is None, state["params"]
            assert vehicle["adaptive"] is None and vehicle["failure_injection"] is None
            assert vehicle["injected_faults"] == []
            # an onboard estimate shown is the new boot's: never ahead of the new boot's
            # clock (one from before the reboot is, once the new boot is younger than
            # the old one was; a young old boot's cannot be told by time at all)
            now = state["vehicle_time_s"]
            if now is None:  # no sample of the new boot yet: its clock as the reboot saw it
                now = vehicle["reboot"]["vehicle_time_after_s"]
            assert all(e["t"] <= now + 0.5 for e in state["estimates"]["onboard"].values()
                       ), (now, vehicle["reboot"], state["estimates"]["onboard"])
            assert any("rebooted" in p and "unknown until re-read" in p
                       for p in state["problems"]), state["problems"]
            assert state["health"] == "degraded"
        else:
            differ = [n for n in same_f32(state["params"], holds)
                      if n not in ("NDI_COMMIT", "NDI_COMMITS")]
            assert differ == [], {n: (state["params"].get(n), holds.get(n)) for n in differ}
    return unknown


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reboot")
    station = Station(folder)
    sim = Sim(station.vehicle_port, "--excite", "--failure-enable")
    holder = {"sim": sim}
    try:
        wait_for(station.up, 60.0, "gcs serve with the vehicle's parameters")
        yield station, holder
    finally:
        holder["sim"].kill()
        out = station.stop()
        print(out[-2000:])


def _plan(station: Station) -> dict | None:
    """A plan of at least three trustworthy rows, or None (not yet)."""
    state = station.state()["estimates"]["station"]
    if not all(state.get(axis, {}).get("verdict") and state[axis]["verdict"]["usable"]
               for axis in ("roll", "pitch")):
        return None
    plan = station.get("/api/push/plan?source=station")
    return plan if sum(r["included"] for r in plan["rows"]) >= 3 else None


def _latencies(what: str, sim: Sim, relay: Relay, shown_t: float, reread_t: float) -> float:
    """Prints the figures; returns the time from the vehicle's first datagram after its
    reboot to the REST state showing the reboot."""
    first = relay.resumed_s
    assert first is not None and first >= sim.started_s - 0.1
    print(f"\n{what}: REST showed the reboot {shown_t - first:.2f} s after the rebooted "
          f"vehicle's first datagram ({shown_t - sim.started_s:.2f} s after its start "
          f"line); re-read complete {reread_t - first:.2f} s after it")
    return shown_t - first


def test_a_push_the_reboot_interrupted_names_it_and_nothing_of_it_is_shown(station):
    station, holder = station
    plans: list = []
    wait_for(lambda: plans.append(_plan(station)) or plans[-1] is not None, 60.0,
             "a plan of three trustworthy rows")
    plan = plans[-1]
    sent = [r["name"] for r in plan["rows"] if r["included"]]
    answer: list = []
    pushing = threading.Thread(target=lambda: answer.append(
        station.post("/api/push", {"plan": plan["id"], "confirm": True})))
    # it boots with another model: nothing of the old boot's may be put into it
    new_args = ("--excite", "--failure-enable", "--param", "EXC_AMP_RP=35",
                *(arg for n, v in (("NDI_AR", -0.3), ("NDI_BR", -0.09), ("NDI_CR", 0.09),
                                   ("NDI_AP", -0.3), ("NDI_BP", -0.07), ("NDI_CP", 0.075))
                  for arg in ("--param", f"{n}={v}")))
    with Watch(station) as watch:
        station.relay.arm()
        pushing.start()
        # killed once the push has staged its first value and sent its second
        assert station.relay.staging.wait(10.0), "the push staged nothing"
        holder["sim"].kill()
        assert not answer, f"the push ended before the kill: {answer}"
        holder["sim"] = sim = Sim(station.vehicle_port, *new_args)
        sim.wait_started()
        pushing.join(timeout=40.0)
        shown_t, _ = watch.first(lambda s: reboot_number(s) == 1, 10.0, "the reboot shown")
        reread_t, state = watch.first(
            lambda s: reboot_number(s) == 1 and not s["vehicle"]["reboot"]["rereading"],
            20.0, "the re-read")
    assert _latencies("reboot in a push", sim, station.relay, shown_t, reread_t) \
        <= SHOWN_WITHIN_S
    (code, result), = answer
    print(f"the push's answer: {code} {result['refusal']}: {result['message']}")
    assert code == 409 and result["refusal"] == "interrupted", result
    assert "rebooted" in result["message"] and "time since boot went back" in \
        result["message"], result["message"]
    holds = expected_params(*new_args)
    unknown = check_never_stale(watch, 1, holds)
    print(f"states polled with the values unknown: {unknown}")
    for name in sent:  # what the vehicle booted with, not the push
        assert np.float32(state["params"][name]) == np.float32(holds[name])
    assert state["vehicle"]["model"] is None  # no push of this station flies
    reboot = state["vehicle"]["reboot"]
    assert any("push" in i for i in reboot["interrupted"]), reboot
    log = station.get("/api/events")["operator"]
    push = [e for e in log if e["action"] == "push" and e["request"]["confirm"]][-1]
    assert push["refusal"] == "interrupted" and push["who"] == "rest:tester@127.0.0.1"


def test_a_reboot_into_other_parameters_is_shown_forgotten_and_reread(station):
    station, holder = station
    wait_for(lambda: station.state()["vehicle"]["reboot"]["rereading"] is False, 20.0,
             "the first reboot's re-read")
    # what the operator set on the vehicle: adaptive on, a fault on motor 2
    code, answer = station.post("/api/adaptive", {"on": True, "confirm": True})
    assert code == 200, answer
    code, answer = station.post("/api/fault", {"motor": 2, "confirm": True})
    assert code == 200, answer
    wait_for(lambda: (v := station.state()["vehicle"])["adaptive"] is True
             and v["excitation"] is True and v["injected_faults"] == [2], 2.0,
             "adaptive on, the excitation on and motor 2 cut, in the state")
    new_args = ("--param", "EXC_AMP_RP=30", "--param", "NDI_BR=-0.1",
                "--param", "FTR_LAMBDA=0.998")
    with Watch(station) as watch:
        holder["sim"].kill()
        time.sleep(0.5)  # powered off a moment
        holder["sim"] = sim = Sim(station.vehicle_port, *new_args)
        sim.wait_started()
        shown_t, shown = watch.first(lambda s: reboot_number(s) == 2, 10.0, "the reboot")
        reread_t, state = watch.first(
            lambda s: reboot_number(s) == 2 and not s["vehicle"]["reboot"]["rereading"],
            20.0, "the re-read")
    assert _latencies("reboot", sim, station.relay, shown_t, reread_t) <= SHOWN_WITHIN_S
    holds = expected_params(*new_args)
    unknown = check_never_stale(watch, 2, holds)
    print(f"states polled with the values unknown: {unknown}")
    assert same_f32(state["params"], holds) == []  # the REST state is the vehicle's
    vehicle = state["vehicle"]
    assert vehicle["excitation"] is False and vehicle["adaptive"] is False
    assert vehicle["failure_injection"] is False and vehicle["injected_faults"] == []
    reboot = vehicle["reboot"]
    assert "time since boot went back" in reboot["evidence"]
    assert {"EXC_ENABLE", "FTR_ADAPT", "EXC_AMP_RP", "NDI_BR", "FTR_LAMBDA",
            "SYS_FAILURE_EN"} <= set(reboot["changed"])
    assert reboot["changed"]["FTR_ADAPT"] == [1.0, 0.0]
    assert any("motor 2" in lost for lost in reboot["lost"]), reboot["lost"]
    assert any("rebooted" in p for p in state["problems"]) and state["health"] == "degraded"
    log = station.get("/api/events")["operator"]
    words = [e["message"] for e in log if e["who"] == "vehicle"]
    assert any(w.startswith("the vehicle rebooted at") for w in words)
    assert any("re-read" in w and "FTR_ADAPT 1 -> 0" in w for w in words)
    wait_for(lambda: sum("reboot" in e for e in station.events()) >= 4, 5.0,
             "the reboots in events.jsonl")
    records = [e["reboot"] for e in station.events() if "reboot" in e]
    assert [(r["number"], bool(r.get("reread"))) for r in records] == [
        (1, False), (1, True), (2, False), (2, True)]
    assert records[2]["params_before"]["FTR_ADAPT"] == 1.0
    # the station estimates again, from the new vehicle's telemetry
    wait_for(lambda: station.state()["samples"] > shown["samples"] + 100, 10.0,
             "samples after the reboot")
