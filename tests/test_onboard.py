"""``gcs onboard``: the estimator on a companion computer, its routing, and its fault
alarm reaching the station through a slow link.

- the companion's estimator, fed the simulated vehicle's telemetry as messages, sends
  estimate sets and a CHANGE alarm naming the cut motor, which the station's mirror
  decodes (one encoder, one decoder: the contract's);
- the routing, with real UDP sockets on loopback: autopilot traffic to the ground
  (the autopilot's own estimates withheld, telemetry thinned by its own time),
  ground commands to the autopilot, commands for the companion answered by it;
- end to end, as separate processes: ``gcs sim`` -> ``gcs onboard`` -> a 1 s, 2 % lossy
  link -> ``gcs serve``: the station shows the onboard estimates and the onboard alarm
  naming the cut motor (the delay is measured by ``bench/onboard.py``, not asserted
  tightly here).
"""

from __future__ import annotations

import ast
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from flying import free_udp_port

from gcs.contract import parameters as P
from gcs.contract.commands import FAILURE_TYPE_WRONG, FAILURE_UNIT_SYSTEM_MOTOR
from gcs.contract.dialect import connect, mavlink, receive
from gcs.contract.estimates import EstimatePublisher, excitation_message
from gcs.estimator.model import AxisEstimate, model_for
from gcs.onboard.companion import (
    ONBOARD_COMPONENT_ID,
    Companion,
    TelemetryThinner,
    is_autopilot_estimate,
)
from gcs.onboard.estimator import OnboardEstimator
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.mirror import OnboardMirror, RemoteChangeEvent

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"


def _messages_of_tick(vehicle: SimulatedVehicle, record) -> list:
    t_us = round(float(record.imu.t_s) * 1e6)
    gyro = [float(g) for g in record.out.gyro_rad_s]
    servos = [round(float(u)) for u in record.out.motor_us]
    return [
        mavlink.MAVLink_highres_imu_message(t_us, 0, 0, 0, *gyro, 0, 0, 0, 0, 0, 0, 0, 0b111000),
        mavlink.MAVLink_servo_output_raw_message(t_us % 2**32, 0, *servos, 0, 0, 0, 0),
    ]


def _parameter_list(vehicle: SimulatedVehicle) -> list:
    params = vehicle.firmware.params
    names = params.names()
    out = []
    for i, name in enumerate(names):
        kind = params.specs[name].param_type
        out.append(mavlink.MAVLink_param_value_message(
            name.encode(), P.encode_value(params.get(name), kind), kind, len(names), i))
    return out


def test_the_onboard_estimator_names_the_cut_motor_and_the_mirror_reads_it():
    vehicle = SimulatedVehicle(seed=3, param_overrides={P.EXC_ENABLE: 1.0,
                                                        P.SYS_FAILURE_EN: 1.0})
    onboard = OnboardEstimator("plus", estimate_rate_hz=10.0, alarm_repeats=2)
    mirror = OnboardMirror(model_for("plus"))
    events: list[RemoteChangeEvent] = []
    mirror.subscribe(lambda u: events.append(u) if isinstance(u, RemoteChangeEvent) else None)
    texts: list[str] = []
    for msg in _parameter_list(vehicle):
        onboard.add(msg)
    assert onboard.configured
    announced = None
    cut_t = 14.0
    while vehicle.t < cut_t + 3.0:
        if vehicle.t >= cut_t and not vehicle.firmware.output_scale[1] < 1:
            assert vehicle.firmware.inject_failure(
                FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2) == 0
        record = vehicle.step()
        reference = vehicle.firmware.excitation_reference_t
        if reference != announced:
            announced = reference
            t_ms, name, value = excitation_message(reference, vehicle.t)
            onboard.add(mavlink.MAVLink_named_value_float_message(t_ms, name, value))
        for msg in _messages_of_tick(vehicle, record):
            onboard.add(msg)
        wanted = onboard.wanted_design()
        if wanted is not None:
            onboard.build_reference(*wanted)  # (a worker thread's job in the companion)
        for kind, item in onboard.take():
            if kind == "value":
                mirror.add(item[1], item[2], item[0])
            else:
                texts.append(item)
                mirror.add_statustext(item)
    assert onboard.stats.excitation_checked
    latest = mirror.latest()
    assert sorted(latest) == ["pitch", "roll", "yaw"]
    assert mirror.stats.incomplete == 0 and mirror.stats.garbage == 0
    roll = [e for e in events if e.axis == "roll"]
    assert roll, f"no roll alarm; texts {texts}"
    assert cut_t - 0.2 <= roll[0].onset_t <= cut_t + 0.5
    assert roll[-1].motor == 2 and roll[-1].relative_change < -0.1
    assert all(texts.count(t) == 2 for t in texts)  # each report sent twice, for a lossy link
    assert {e.axis for e in events} <= {"roll", "yaw"}  # motor 2 serves roll (and yaw)


def test_without_a_whole_list_the_estimator_takes_what_it_heard_and_the_defaults():
    onboard = OnboardEstimator()
    for name, value in ((P.FTR_LAMBDA, 0.995), ("SOMETHING_ELSE", 3.0)):
        onboard.add(mavlink.MAVLink_param_value_message(
            name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, 40, 0 if name[0] == "F" else 1))
    assert not onboard.configured
    onboard.use_defaults()
    assert onboard.configured and onboard.config.forgetting == pytest.approx(0.995, rel=1e-12)


def test_the_publisher_sends_a_set_once_and_a_changed_report_again():
    publisher = EstimatePublisher(repeats=3)
    est = AxisEstimate(axis="roll", t=1.0, parameters=("Ar", "Br", "Cr"),
                       values=np.array([-0.36, -0.095, 0.087]),
                       sigmas=np.array([0.01, 0.001, 0.001]), status="ok",
                       condition=1.0, fit_error=0.0)
    first = publisher.estimate_messages([est])
    assert [m[1] for m in first] == [b"Ar", b"Ar.sd", b"Br", b"Br.sd", b"Cr", b"Cr.sd",
                                     b"roll.st"]
    assert publisher.estimate_messages([est]) == []

    class Event:
        axis, onset_t, motor, relative_change = "roll", 2.5, None, None

    event = Event()
    assert publisher.event_texts([event]) == ["CHANGE roll t=2.50 motor=? change=?"] * 3
    assert publisher.event_texts([event]) == []
    event.motor, event.relative_change = 2, -0.3
    assert publisher.event_texts([event]) == ["CHANGE roll t=2.50 motor=2 change=-30%"] * 3
    with pytest.raises(ValueError):
        EstimatePublisher(repeats=0)


def test_thinning_keeps_a_ticks_imu_and_servo_together():
    thinner = TelemetryThinner(25.0)
    kept = []
    for tick in range(100):
        t_us = 2**32 - 500_000 + tick * 10_000  # across the servo clock's wrap
        imu = mavlink.MAVLink_highres_imu_message(t_us, *[0.0] * 13, 0b111000)
        servo = mavlink.MAVLink_servo_output_raw_message(t_us % 2**32, 0, *[1500] * 8)
        kept.append((thinner.keep(imu), thinner.keep(servo)))
    assert all(a == b for a, b in kept)
    assert 22 <= sum(a for a, _ in kept) <= 28  # 1 s at 100 Hz thinned to about 25 Hz
    assert TelemetryThinner(None).keep(imu)


def test_only_the_autopilots_estimates_are_withheld():
    model = model_for("plus")

    def nvf(name: str):
        return mavlink.MAVLink_named_value_float_message(0, name.encode(), 1.0)

    assert is_autopilot_estimate(nvf("Br"), model)
    assert is_autopilot_estimate(nvf("By3.sd"), model)
    assert is_autopilot_estimate(nvf("roll.st"), model)
    assert not is_autopilot_estimate(nvf("exc"), model)
    assert not is_autopilot_estimate(nvf("batt"), model)
    text = mavlink.MAVLink_statustext_message(4, b"CHANGE roll t=1.00 motor=? change=?")
    assert is_autopilot_estimate(text, model)
    assert not is_autopilot_estimate(mavlink.MAVLink_statustext_message(4, b"PreArm"), model)


def test_onboard_never_imports_the_simulated_vehicle():
    bad = []
    for path in sorted((ROOT / "gcs" / "onboard").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [(path.name, n) for n in names if n.startswith("gcs.sim")]
    assert not bad


def _drain(conn, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        msg, _ = receive(conn)
        if msg is None:
            time.sleep(0.002)
        elif msg.get_type() != "BAD_DATA":
            out.append(msg)
    return out


def test_the_companion_routes_both_ways_and_answers_for_itself():
    autopilot_port, ground_port = free_udp_port(), free_udp_port()
    autopilot = connect(f"udpout:127.0.0.1:{autopilot_port}", 1, 1)
    ground = connect(f"udpin:127.0.0.1:{ground_port}", 255, 190)
    companion = Companion(f"udpin:127.0.0.1:{autopilot_port}",
                          f"udpout:127.0.0.1:{ground_port}", telemetry_rate_hz=50.0)
    stop = threading.Event()
    thread = threading.Thread(target=companion.run, args=(20.0,),
                              kwargs={"should_stop": stop.is_set}, daemon=True)
    thread.start()
    try:
        autopilot.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                                     0, 0, mavlink.MAV_STATE_ACTIVE)
        autopilot.mav.named_value_float_send(10, b"Br", -0.095)  # the autopilot's estimate
        autopilot.mav.named_value_float_send(10, b"exc", 1.0)
        autopilot.mav.statustext_send(4, b"CHANGE roll t=1.00 motor=? change=?")
        for tick in range(20):
            autopilot.mav.highres_imu_send(tick * 10_000, *[0.0] * 13, 0b111000)
        heard = _drain(ground, 1.0)
        from_autopilot = [m for m in heard if m.get_srcComponent() == 1]
        kinds = [m.get_type() for m in from_autopilot]
        assert kinds.count("HIGHRES_IMU") == 10  # 100 Hz thinned to 50 Hz
        names = [m.name for m in from_autopilot if m.get_type() == "NAMED_VALUE_FLOAT"]
        assert names == ["exc"] and "STATUSTEXT" not in kinds
        own = [m for m in heard if m.get_srcComponent() == ONBOARD_COMPONENT_ID]
        assert any(m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
                   and m.get_srcSystem() == 1 for m in own)

        ground.mav.command_long_send(1, 1, 511, 0, 31, 10_000, 0, 0, 0, 0, 0)
        ground.mav.command_long_send(1, ONBOARD_COMPONENT_ID, 512, 0, 148, 0, 0, 0, 0, 0, 0)
        at_autopilot = _drain(autopilot, 1.0)
        commands = [m for m in at_autopilot if m.get_type() == "COMMAND_LONG"]
        assert [c.command for c in commands] == [511]
        assert any(m.get_type() == "PARAM_REQUEST_LIST" for m in at_autopilot)
        acks = [m for m in _drain(ground, 0.5) if m.get_type() == "COMMAND_ACK"]
        assert [(a.command, a.result, a.get_srcComponent()) for a in acks] == [
            (512, mavlink.MAV_RESULT_UNSUPPORTED, ONBOARD_COMPONENT_ID)]
    finally:
        stop.set()
        thread.join(timeout=5)
        companion.close()
        autopilot.close()
        ground.close()
    assert companion.stats.withheld == 2 and companion.stats.errors == 0


@pytest.fixture
def bench_onboard():
    sys.path.insert(0, str(BENCH))
    try:
        import onboard

        yield onboard
    finally:
        sys.path.remove(str(BENCH))


def test_the_station_shows_the_onboard_alarm_through_a_slow_lossy_link(bench_onboard):
    """gcs sim (no estimator of its own) -> gcs onboard -> 1 s delay, 2 % drops ->
    gcs serve, as separate processes: the station's REST state shows the companion's
    estimates for every axis and its alarm, naming the cut motor. The alarm's delay is
    bench/onboard.py's figure; here only a generous bound (the link's delay plus
    seconds) guards against an alarm that comes by some other way, much later."""
    result = bench_onboard.fly(delay_s=1.0, drop=0.02, seed=0, limit_s=150.0)
    assert result["onboard_estimates"] == ["pitch", "roll", "yaw"]
    assert result["station_estimates"]  # its own, beside them, from the thinned telemetry
    event = result["event"]
    assert event is not None, result
    assert event["source"] == "onboard" and event["axis"] == "roll" and event["motor"] == 2
    assert event["relative_change"] < -0.1
    assert result["alarm_at_station_s"] is not None
    assert 1.0 <= result["alarm_delivered_s"] < 6.0  # it crossed the link's 1 s delay
    assert result["link"]["dropped"] > 0  # the link did lose packets


def test_the_companion_asks_for_the_stream_and_signs_what_it_sends():
    """A signed vehicle: the companion sets its telemetry rate, forwards its signed
    packets untouched and signs its own; the ground, with the key, accepts both."""
    from gcs.sim.endpoint import VehicleEndpoint, run

    key = bytes(range(32))
    autopilot_port, ground_port = free_udp_port(), free_udp_port()
    vehicle = SimulatedVehicle(seed=0)
    endpoint = VehicleEndpoint(vehicle, f"udpout:127.0.0.1:{autopilot_port}", signing_key=key)
    ground = connect(f"udpin:127.0.0.1:{ground_port}", 255, 190)
    ground.setup_signing(key, sign_outgoing=True)
    companion = Companion(f"udpin:127.0.0.1:{autopilot_port}",
                          f"udpout:127.0.0.1:{ground_port}", stream_rate_hz=50.0,
                          signing_key=key)
    stop = threading.Event()
    threads = [threading.Thread(target=run, args=(vehicle, endpoint, 20.0),
                                kwargs={"should_stop": stop.is_set}, daemon=True),
               threading.Thread(target=companion.run, args=(20.0,),
                                kwargs={"should_stop": stop.is_set}, daemon=True)]
    for thread in threads:
        thread.start()
    heard: list = []
    try:
        def done() -> bool:
            while (msg := receive(ground)[0]) is not None:
                heard.append(msg)
            return len(companion.stream_results) == 2 and any(
                m.get_type() == "HEARTBEAT" and m.get_srcComponent() == ONBOARD_COMPONENT_ID
                for m in heard)

        deadline = time.monotonic() + 15
        while not done() and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=5)
        companion.close()
        endpoint.close()
        ground.close()
    ok = mavlink.MAV_RESULT_ACCEPTED
    assert companion.stream_results == {mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: ok,
                                        mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: ok}
    assert endpoint.intervals_us[mavlink.MAVLINK_MSG_ID_HIGHRES_IMU] == 20_000
    assert endpoint.stats.refused_unsigned == 0  # the companion's requests were signed
    good = [m for m in heard if m.get_type() != "BAD_DATA"]
    assert any(m.get_type() == "HIGHRES_IMU" and m.get_srcComponent() == 1 for m in good)
    own = [m for m in good if m.get_srcComponent() == ONBOARD_COMPONENT_ID]
    assert own and all(m._signed for m in own)
    assert ground.mav.signing.badsig_count == 0 and ground.mav.signing.unsigned_count == 0


def test_gcs_onboard_stops_on_sigterm_and_refuses_bad_settings(tmp_path):
    import signal
    import subprocess

    argv = [sys.executable, "-m", "gcs.cli", "onboard", "--autopilot",
            f"udpin:127.0.0.1:{free_udp_port()}", "--ground",
            f"udpout:127.0.0.1:{free_udp_port()}", "--duration", "60"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("gcs onboard: autopilot")
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and "stopped (terminated (SIGTERM))" in out, out

    from gcs.cli import main

    assert main(["onboard", "--autopilot", str(tmp_path / "no-such-device"),
                 "--duration", "1"]) == 2
    assert main(["onboard", "--telemetry-rate", "0", "--duration", "1"]) == 2
    (tmp_path / "key").write_text("not hex")
    assert main(["onboard", "--signing-key-file", str(tmp_path / "key"),
                 "--duration", "1"]) == 2
