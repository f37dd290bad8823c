"""Real flights of ArduPilot and PX4 through the live station: each log streamed as its
autopilot streams it (``gcs.telemetry.logstream``: real pymavlink encoding, real UDP on
loopback) into ``gcs serve`` / ``gcs replay``, read back over the REST API.

- ArduPilot: ``tests/data/log171.bin`` (ArduCopter V3.3-dev, X frame, IMU and RCOU at
  about 49 Hz, flown without excitation);
- PX4: ``tests/data/px4_sitl_flight.ulg`` (PX4 1.15 in simulation, a quad X of rotor
  geometry CA_ROTOR0..3, SYS_FAILURE_EN = 1; gyro at 250 Hz, motors at 10 Hz;
  ``tests/data/README.md``).

What the station must show for each: samples at the log's rate, estimates per axis
with a verdict the data support (neither flight was excited: no axis may be usable),
the vehicle's kind, frame and the actions it lacks, each with its reason.
"""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from flying import free_udp_port, wait_for

from gcs.cli import main
from gcs.logs import read_dataflash_log
from gcs.telemetry.logstream import LogReplay, open_log_stream

LOG171 = Path(__file__).resolve().parent / "data" / "log171.bin"
PX4_LOG = Path(__file__).resolve().parent / "data" / "px4_sitl_flight.ulg"
TOKEN = "live-autopilot-token-0123456789"
needs_log171 = pytest.mark.skipif(not LOG171.exists(), reason=f"{LOG171} is not here")


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as response:
        return json.loads(response.read())


def _post(url: str, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                     headers={"Content-Type": "application/json",
                                              "Authorization": f"Bearer {TOKEN}"})
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


def _state(base: str) -> dict | None:
    try:
        return _get(base + "/api/state")
    except (urllib.error.URLError, ConnectionError, TimeoutError):
        return None


def _station(argv: list[str], monkeypatch) -> tuple[threading.Thread, list[int], list]:
    """``gcs ARGV`` on a thread: the thread, its exit code once it ends, and the station
    it started (so that the test stops it once it has what it needs, instead of waiting
    out ``--duration``, the bound should the test fail)."""
    from gcs.server.station import Station

    code: list[int] = []
    started: list = []
    start = Station.start

    def noted(self, *args, **kwargs):
        started.append(self)
        return start(self, *args, **kwargs)

    monkeypatch.setattr(Station, "start", noted)
    thread = threading.Thread(target=lambda: code.append(main(argv)), daemon=True)
    thread.start()
    return thread, code, started


def _stop(started: list) -> None:
    """End the station's wait, as Ctrl-C would: it stops and ``gcs`` returns."""
    for station in started:
        station.request_stop()


def _state_near(base: str, vehicle_t: float, timeout_s: float) -> dict:
    """The REST state once the station's vehicle time has reached ``vehicle_t`` (read
    while the log still streams: the estimates are live, not stale)."""
    seen: list[dict] = []

    def reached() -> bool:
        state = _state(base)
        if state is None or state["vehicle_time_s"] is None:
            return False
        seen[:] = [state]
        return state["vehicle_time_s"] >= vehicle_t

    wait_for(reached, timeout_s, f"vehicle time {vehicle_t:.1f} s in the state "
                                 f"(last: {seen[0]['vehicle_time_s'] if seen else None})")
    return seen[0]


def _not_offered(state: dict) -> dict[str, str]:
    return {a: o["reason"] for a, o in state["vehicle"]["actions"].items()
            if not o["available"]}


@needs_log171
def test_an_ardupilot_flight_streamed_into_gcs_serve(tmp_path, capsys, monkeypatch):
    start_s, end_s, speed = 60.0, 110.0, 5.0
    flight = read_dataflash_log(LOG171)
    log_rate_hz = (len(flight.t) - 1) / (flight.t[-1] - flight.t[0])
    port, rest = free_udp_port(), _free_tcp_port()
    # the stream lasts (end_s - start_s) / speed = 10 s; the station, a margin more
    thread, code, started = _station(
        ["serve", "--no-dashboard", "--duration", "18", "--rest-port", str(rest), "--connect",
         f"udpin:127.0.0.1:{port}", "--record-dir", str(tmp_path), "--operator-token", TOKEN],
        monkeypatch)
    base = f"http://127.0.0.1:{rest}"
    wait_for(lambda: _state(base) is not None, 15.0, "gcs serve's REST API")
    replay = LogReplay(LOG171, f"udpout:127.0.0.1:{port}", speed=speed, start_s=start_s,
                       end_s=end_s)
    streaming = threading.Thread(target=replay.run, daemon=True)
    streaming.start()
    t0 = float(replay.stream.t_s[0])
    try:
        state = _state_near(base, t0 + 0.9 * (end_s - start_s), 30.0)
        lacking = _not_offered(state)
        fault = _post(base + "/api/fault", {"motor": 1, "confirm": True})
        excitation = _post(base + "/api/excitation", {"on": True})
        plan = _get_status(base + "/api/push/plan")
    finally:
        streaming.join(timeout=30.0)
        replay.close()
        _stop(started)  # the stream has ended: nothing more to read
        thread.join(timeout=60.0)
    assert code == [0]
    vehicle = state["vehicle"]
    # the kind of vehicle, its frame and telemetry, as ArduPilot says them
    assert vehicle["autopilot"] == "ardupilot" and vehicle["frame"] == "x"
    assert "FRAME = 1" in vehicle["frame_source"]
    assert vehicle["motor_outputs"] == [1, 2, 3, 4]
    telemetry = vehicle["telemetry"]
    assert (telemetry["rates"], telemetry["motors"]) == ("RAW_IMU", "SERVO_OUTPUT_RAW")
    assert vehicle["version"]["flight_sw"] == "3.3.0" and vehicle["version"]["release"] == "dev"
    assert vehicle["stream_requests"] == dict.fromkeys(
        ("RAW_IMU", "SERVO_OUTPUT_RAW", "ATTITUDE", "AUTOPILOT_VERSION"), "ACCEPTED")
    # samples at the log's rate (49 Hz of the vehicle's time, whatever the replay's pace)
    assert state["sample_rate_hz"] == pytest.approx(log_rate_hz, rel=0.05)
    # every rate sample since the frame was known made a sample (the messages before
    # it, while the parameter list came, are counted, not used)
    assert telemetry["dropped"] <= 0.01 * state["samples"], telemetry
    logged = replay.stream.t_s[replay.stream.kinds == 1]  # RAW_IMU's times
    streamed = int(np.sum(logged <= state["vehicle_time_s"]))
    link = {k: state["link"][k] for k in ("lost_packets", "loss_percent", "rates_hz")}
    # (what a loaded machine's socket dropped is the link's loss, not the station's)
    assert state["samples"] >= 0.97 * streamed - link["lost_packets"], (
        state["samples"], streamed, link)
    # an estimate per axis, none usable, each saying why: the pilot's flying stands above
    # the feedback in places, but 50 s of it determine no axis (the identification's
    # words: not excited, its own combination undetermined, or, until the data determine
    # the motors' lag and delay, the actuator unknown)
    estimates = state["estimates"]["station"]
    assert set(estimates) == {"roll", "pitch", "yaw"}
    for axis, est in estimates.items():
        assert not est["ok"] and not est["verdict"]["usable"], (axis, est["verdict"])
        assert est["verdict"]["word"] in ("not excited", "unexcited/collinear",
                                          "actuator unknown", "model does not explain"), (
            axis, est["verdict"])
        assert est["verdict"]["reasons"], axis
    # every action this station has is one ArduPilot lacks, each with its reason
    assert set(lacking) == {"excitation", "adaptive", "fault", "push"}
    assert "no NDI to push into" in lacking["push"]
    assert "MAV_CMD_INJECT_FAILURE" in lacking["fault"]
    assert "multisine" in lacking["excitation"]
    # and the actions refuse, sending nothing
    assert fault[0] == 409 and "not on this vehicle" in fault[1]["message"], fault
    assert excitation[0] == 409 and "not on this vehicle" in excitation[1]["message"]
    assert plan[0] == 409 and "no NDI to push into" in plan[1]["detail"]
    assert state["health"] == "ok", state["problems"]
    capsys.readouterr()


def _get_status(url: str) -> tuple[int, dict]:
    try:
        with urllib.request.urlopen(url, timeout=5) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


def test_a_px4_flight_through_gcs_replay(tmp_path, capsys, monkeypatch):
    speed = 4.0
    stream = open_log_stream(PX4_LOG)
    imu_t = stream.t_s[stream.kinds == 1]  # HIGHRES_IMU, the first table after HEARTBEAT
    log_rate_hz = (imu_t.size - 1) / (imu_t[-1] - imu_t[0])
    port, rest = free_udp_port(), _free_tcp_port()
    # the log lasts 31 s, 8 s at this speed; the station, a margin more
    thread, code, started = _station(
        ["replay", str(PX4_LOG), "--speed", str(speed), "--no-dashboard", "--duration", "15",
         "--rest-port", str(rest), "--connect", f"udpin:127.0.0.1:{port}", "--record-dir",
         str(tmp_path), "--operator-token", TOKEN], monkeypatch)
    base = f"http://127.0.0.1:{rest}"
    said: list[str] = []

    def finished() -> bool:
        said.append(capsys.readouterr().out)
        return "replay finished" in "".join(said)

    try:
        state = _state_near(base, float(stream.t_s[0]) + 0.9 * (stream.t_s[-1]
                                                                - stream.t_s[0]), 30.0)
        adaptive = _post(base + "/api/adaptive", {"on": True, "confirm": True})
        wait_for(finished, 15.0, "the replay's end", poll_s=0.1)
    finally:
        _stop(started)  # the replay has ended: nothing more to read
        thread.join(timeout=60.0)
    assert code == [0]
    out = "".join(said) + capsys.readouterr().out
    assert "replay finished" in out
    vehicle = state["vehicle"]
    assert vehicle["autopilot"] == "px4" and vehicle["frame"] == "x"
    assert "CA_ROTOR0..3 geometry" in vehicle["frame_source"]
    telemetry = vehicle["telemetry"]
    assert (telemetry["rates"], telemetry["motors"]) == ("HIGHRES_IMU", "ACTUATOR_OUTPUT_STATUS")
    assert telemetry["dropped"] <= 0.01 * state["samples"], telemetry
    assert vehicle["version"]["flight_sw"] == "1.15.0"
    assert vehicle["failure_injection"] is True  # SYS_FAILURE_EN = 1, read as PX4 packs it
    assert vehicle["armed"] is True  # 28 s in: armed from 15 s to 30 s (vehicle_status)
    # samples at the log's gyro rate
    assert log_rate_hz == pytest.approx(250.0, rel=0.01)
    assert state["sample_rate_hz"] == pytest.approx(log_rate_hz, rel=0.05)
    # estimates per axis, none usable: motors that move together in a hover
    for axis, est in state["estimates"]["station"].items():
        assert not est["verdict"]["usable"], (axis, est["verdict"])
        assert est["verdict"]["word"] in ("unexcited/collinear", "not excited"), axis
    words = {e["verdict"]["word"] for e in state["estimates"]["station"].values()}
    assert len(state["estimates"]["station"]) == 3, words
    # PX4 offers its own failure injection; ours are not its
    actions = vehicle["actions"]
    assert actions["fault"]["available"] and "FAILURE_TYPE_OFF" in vehicle["fault_note"]
    lacking = _not_offered(state)
    assert set(lacking) == {"excitation", "adaptive", "push"}
    assert "no NDI to push into: PX4" in lacking["push"]
    assert adaptive[0] == 409 and "FTR_ADAPT" in adaptive[1]["message"], adaptive
    assert np.isfinite(state["sample_rate_hz"])


def test_a_frame_not_ours_is_said_and_not_estimated(tmp_path):
    """An ArduPilot hexacopter: its parameter list heard over UDP, the frame refused with
    the reason, no samples made from its telemetry, nothing offered."""
    from gcs.contract.dialect import VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID, connect, mavlink
    from gcs.server.session import StationSession
    from gcs.telemetry.link import Link

    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link, record_dir=tmp_path).start()
    vehicle = connect(f"udpout:127.0.0.1:{port}", VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
    params = {"FRAME_CLASS": 2.0, "FRAME_TYPE": 1.0,
              **{f"SERVO{n}_FUNCTION": 32.0 + n for n in range(1, 7)},
              **{f"ATC_RAT_RLL_P{n}": 0.1 for n in range(50)}}
    try:
        mav = vehicle.mav
        mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                           0, 0, mavlink.MAV_STATE_ACTIVE)
        for i, (name, value) in enumerate(params.items()):
            mav.param_value_send(name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32,
                                 len(params), i)
        wait_for(lambda: session.snapshot().vehicle.autopilot == "ardupilot", 10.0,
                 "the parameter list heard")
        for k in range(20):
            t_us = 1_000_000 + 20_000 * k
            mav.raw_imu_send(t_us, 0, 0, -1000, 10, 20, 30, 0, 0, 0)
            mav.servo_output_raw_send(t_us, 0, *([1500] * 8))
        wait_for(lambda: link.health().rates_hz.get("RAW_IMU", 0) > 0, 5.0, "telemetry")
        snap = session.snapshot()
    finally:
        session.stop()
        link.stop()
        vehicle.close()
    assert snap.vehicle.frame is None and "FRAME_CLASS = 2 (hexa)" in snap.vehicle.frame_source
    assert any("cannot estimate" in p and "hexa" in p for p in snap.problems), snap.problems
    assert snap.samples == 0 and snap.station == {}
    assert not any(a["available"] for a in snap.vehicle.actions.values())
