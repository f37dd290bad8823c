"""The simulated vehicle's MAVLink endpoint (gcs.sim.endpoint) against docs/architecture.md
section 5, over real UDP on 127.0.0.1 with pymavlink encoding and decoding both ends.

Most tests step the vehicle in the test thread (``vehicle.step()``, ``on_tick``,
``poll``), which is deterministic and about ten times faster than real time; one test
runs the real-time ``run`` in a background thread, and two run ``gcs sim``. Every
wait is bounded by a deadline of a few seconds.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from endpoint_link import DEADLINE_S, IMU, SERVO, Link, f32, free_port, param_value

from gcs import cli
from gcs.contract.commands import FAILURE_TYPE_WRONG, FAILURE_UNIT_SYSTEM_MOTOR
from gcs.contract.dialect import (
    HIGHRES_IMU_GYRO_FIELDS,
    STATION_COMPONENT_ID,
    STATION_SYSTEM_ID,
    connect,
    mavlink,
)
from gcs.contract.estimates import change_text
from gcs.sim.endpoint import VehicleEndpoint, run
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.mirror import OnboardMirror

KEY = bytes(range(32))


@pytest.fixture
def link():
    lk = Link()
    yield lk
    lk.close()


def test_heartbeat_identity_and_one_hertz(link):
    link.tick(250)
    beats = [m for m in link.received if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 3  # t = 0 (first tick), 1 s, 2 s
    hb = beats[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                            | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == 0 and hb.system_status == mavlink.MAV_STATE_ACTIVE


def test_per_tick_telemetry_matches_the_tick_record(link):
    link.tick(20)
    by_time: dict[int, dict] = {}
    for m in link.received:
        if m.get_type() in ("HIGHRES_IMU", "SERVO_OUTPUT_RAW"):
            by_time.setdefault(m.time_usec, {})[m.get_type()] = m
        elif m.get_type() == "ATTITUDE":
            by_time.setdefault(m.time_boot_ms * 1000, {})["ATTITUDE"] = m
    assert len(link.records) == 21
    for rec in link.records:
        t_us = round(rec.imu.t_s * 1e6)
        msgs = by_time[t_us]
        assert set(msgs) == {"HIGHRES_IMU", "SERVO_OUTPUT_RAW", "ATTITUDE"}
        imu, servo, att = msgs["HIGHRES_IMU"], msgs["SERVO_OUTPUT_RAW"], msgs["ATTITUDE"]
        gyro = [f32(g) for g in rec.out.gyro_rad_s]
        assert [imu.xgyro, imu.ygyro, imu.zgyro] == gyro
        assert imu.fields_updated == HIGHRES_IMU_GYRO_FIELDS
        assert imu.xacc == imu.zmag == imu.abs_pressure == imu.temperature == 0
        assert servo.port == 0
        servos = [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw]
        assert servos == [round(u) for u in rec.out.motor_us]
        assert [servo.servo5_raw, servo.servo6_raw, servo.servo7_raw, servo.servo8_raw] == [0] * 4
        assert att.time_boot_ms == round(rec.imu.t_s * 1000)
        assert [att.roll, att.pitch, att.yaw] == [f32(a) for a in rec.out.attitude_rad]
        assert [att.rollspeed, att.pitchspeed, att.yawspeed] == gyro


def test_servo_output_reports_the_nominal_commands_under_a_fault():
    vehicle = SimulatedVehicle(seed=1, start_altitude_m=1.0,
                               param_overrides={"SYS_FAILURE_EN": 1})
    link = Link(vehicle)
    try:
        link.tick(10)
        assert link.command(420, FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2) == 0
        link.tick(20)
        rec = link.records[-1]
        assert abs(rec.out.applied_us[1] - rec.out.motor_us[1]) > 50  # the cut is real
        servo = [m for m in link.received if m.get_type() == "SERVO_OUTPUT_RAW"
                 and m.time_usec == round(rec.imu.t_s * 1e6)][0]
        assert servo.servo2_raw == round(rec.out.motor_us[1]) != round(rec.out.applied_us[1])
    finally:
        link.close()


def test_param_request_list_returns_every_parameter_once(link):
    names = link.vehicle.firmware.params.names()
    link.station.mav.param_request_list_send(1, 1)
    link.wait_for("PARAM_VALUE", max_ticks=5)
    link.tick(3)
    values = [m for m in link.received if m.get_type() == "PARAM_VALUE"]
    assert sorted(m.param_id for m in values) == sorted(names)
    assert [m.param_id for m in values] == names  # store order
    assert all(m.param_count == len(names) for m in values)
    assert [m.param_index for m in values] == list(range(len(names)))
    store = link.vehicle.firmware.params
    types = {m.param_id: m.param_type for m in values}
    for name, spec in store.specs.items():  # the contract's types: integers as INT32
        assert types[name] == (mavlink.MAV_PARAM_TYPE_INT32 if spec.integer
                               else mavlink.MAV_PARAM_TYPE_REAL32), name
    assert all(param_value(m) == f32(store.get(m.param_id)) for m in values)
    # bytewise: the integer's bytes in the float field (1 is the float with bits 0x1)
    (axes,) = [m for m in values if m.param_id == "EXC_AXES"]
    assert np.float32(axes.param_value).view(np.int32) == 3


def test_param_request_read_by_id_and_index_and_unknown_is_silent(link):
    names = link.vehicle.firmware.params.names()
    link.station.mav.param_request_read_send(1, 1, b"EXC_AMP_RP", -1)
    by_id = link.wait_for("PARAM_VALUE", max_ticks=10)
    assert [(m.param_id, m.param_value, m.param_index) for m in by_id] == [
        ("EXC_AMP_RP", 40.0, names.index("EXC_AMP_RP"))]
    link.station.mav.param_request_read_send(1, 1, b"", 3)
    by_index = link.wait_for("PARAM_VALUE", max_ticks=10)
    assert [(m.param_id, m.param_index) for m in by_index] == [(names[3], 3)]
    link.station.mav.param_request_read_send(1, 1, b"NO_SUCH", -1)
    link.station.mav.param_request_read_send(1, 1, b"", 999)
    assert link.wait_for("PARAM_VALUE", max_ticks=10) == []


def test_param_set_accepted_refused_and_unknown(link):
    store = link.vehicle.firmware.params
    assert [m.param_value for m in link.param_set("EXC_AMP_RP", 55.0)] == [55.0]
    assert store.get("EXC_AMP_RP") == 55.0
    # out of range: refused, answered with the unchanged value and a warning
    link.received.clear()
    assert [m.param_value for m in link.param_set("EXC_AMP_RP", 900.0)] == [55.0]
    texts = [m.text for m in link.received if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 1 and texts[0].startswith("PARAM EXC_AMP_RP=900.0 outside")
    assert len(texts[0]) <= 50
    # NaN: the same
    assert [m.param_value for m in link.param_set("EXC_AMP_RP", math.nan)] == [55.0]
    assert store.get("EXC_AMP_RP") == 55.0
    # unknown name: no PARAM_VALUE (no index, no value to report), a warning instead
    link.received.clear()
    assert link.param_set("NO_SUCH", 1.0) == []
    warnings = [m for m in link.received if m.get_type() == "STATUSTEXT"]
    assert [m.text for m in warnings] == ["PARAM unknown parameter 'NO_SUCH'"]
    assert warnings[0].severity == mavlink.MAV_SEVERITY_WARNING


def test_a_model_adopted_onboard_is_announced_once(link):
    """FTR_ADAPT changes the NDI's model without any PARAM_SET: the changed NDI_*
    parameters are announced (PARAM_VALUE) within half a second, once each, and the
    commit count does not move."""
    fw = link.vehicle.firmware
    model = fw.model
    adopted = fw.ndi.params.with_values(model, {"Br": -0.070, "Cr": 0.080})
    commits = fw.params.get("NDI_COMMIT")
    fw.params.reflect_model(adopted)  # what an adoption does (gcs.sim.firmware._adapt)
    link.received.clear()
    link.tick(60)  # 0.6 s
    announced = [(m.param_id, m.param_value) for m in link.received
                 if m.get_type() == "PARAM_VALUE"]
    assert sorted(announced) == [("NDI_BR", f32(-0.070)), ("NDI_CR", f32(0.080))]
    assert fw.params.get("NDI_COMMIT") == commits
    link.received.clear()
    link.tick(60)
    assert not [m for m in link.received if m.get_type() == "PARAM_VALUE"]


def test_param_and_command_for_another_system_are_ignored(link):
    before = link.endpoint.stats.ignored
    assert link.param_set("EXC_AMP_RP", 55.0, target=7) == []
    link.station.mav.command_long_send(7, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    assert link.wait_for("COMMAND_ACK", max_ticks=10) == []
    assert link.vehicle.firmware.params.get("EXC_AMP_RP") == 40.0
    assert link.endpoint.stats.ignored == before + 2
    # broadcast (target 0) is for us
    assert [m.param_value for m in link.param_set("EXC_AMP_RP", 55.0, target=0)] == [55.0]


def test_ndi_model_is_staged_until_the_commit(link):
    fw = link.vehicle.firmware
    br = fw.ndi.params.value(fw.model, "Br")
    new = round(br * 1.1, 4)
    assert [f32(m.param_value) for m in link.param_set("NDI_BR", new)] == [f32(new)]
    link.tick(5)
    assert fw.ndi.params.value(fw.model, "Br") == br  # staged, not flown
    assert [param_value(m) for m in link.param_set("NDI_COMMIT", 1)] == [1.0]  # applied
    link.tick(2)
    assert fw.ndi.params.value(fw.model, "Br") == pytest.approx(f32(new), rel=1e-6)
    # a model the check refuses: read-back 0, the NDI keeps flying the last commit
    link.param_set("NDI_BR", 0.0)
    assert [param_value(m) for m in link.param_set("NDI_COMMIT", 1)] == [0.0]
    link.tick(2)
    assert fw.ndi.params.value(fw.model, "Br") == pytest.approx(f32(new), rel=1e-6)


def test_inject_failure_denied_until_enabled_then_cuts_the_motor(link):
    fw = link.vehicle.firmware
    args = (FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2)
    assert link.command(420, *args) == mavlink.MAV_RESULT_DENIED
    assert fw.output_scale.tolist() == [1.0] * 4
    link.param_set("SYS_FAILURE_EN", 1)
    assert link.command(420, *args) == mavlink.MAV_RESULT_ACCEPTED
    assert fw.output_scale.tolist() == [1.0, 0.7, 1.0, 1.0]
    assert link.command(420, *args) == mavlink.MAV_RESULT_ACCEPTED  # a retry: again, acked
    assert link.command(420, 999, 4, 2) == mavlink.MAV_RESULT_UNSUPPORTED
    assert link.command(420, math.nan, 4, 2) == mavlink.MAV_RESULT_DENIED


def test_request_message_autopilot_version(link):
    assert link.command(512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    versions = [m for m in link.received if m.get_type() == "AUTOPILOT_VERSION"]
    assert len(versions) == 1
    caps = versions[0].capabilities
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    # PARAM_FLOAT is C_CAST's old name (the same bit): not what this vehicle does
    assert not caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert versions[0].uid == 0 and versions[0].flight_sw_version != 0
    assert link.command(512, mavlink.MAVLINK_MSG_ID_HEARTBEAT) == mavlink.MAV_RESULT_UNSUPPORTED
    assert link.command(512, math.nan) == mavlink.MAV_RESULT_DENIED


def test_message_interval_reduces_the_rate_and_minus_one_disables(link):
    def count(msgs, kind):
        return sum(m.get_type() == kind for m in msgs)

    assert link.command(511, IMU, 50_000) == 0  # 20 Hz
    window = link.tick(100)
    assert count(window, "HIGHRES_IMU") == 20
    assert count(window, "SERVO_OUTPUT_RAW") == 100  # the others keep every tick
    assert link.command(511, IMU, 1000) == 0  # faster than the tick: once per tick
    assert count(link.tick(50), "HIGHRES_IMU") == 50
    assert link.command(511, IMU, -1) == 0
    assert count(link.tick(50), "HIGHRES_IMU") == 0
    assert link.command(511, IMU, 0) == 0  # the default again: every tick
    assert count(link.tick(50), "HIGHRES_IMU") == 50
    assert link.command(511, SERVO, -1) == 0
    assert count(link.tick(20), "SERVO_OUTPUT_RAW") == 0
    assert link.command(511, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 1e5) == 3  # UNSUPPORTED
    assert link.command(511, IMU, -5) == mavlink.MAV_RESULT_DENIED
    assert link.command(511, IMU, math.nan) == mavlink.MAV_RESULT_DENIED


def test_unknown_command_is_unsupported(link):
    assert link.command(mavlink.MAV_CMD_DO_SET_HOME) == 3
    assert link.command(mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_UNSUPPORTED


def mirrored_sets(msgs) -> list[list]:
    """NAMED_VALUE_FLOAT grouped into per-axis sets, each closed by ``<axis>.st``."""
    sets, current = [], []
    for m in msgs:
        if m.get_type() != "NAMED_VALUE_FLOAT" or m.name == "exc":  # not an estimate
            continue
        current.append(m)
        if m.name.endswith(".st"):
            sets.append(current)
            current = []
    assert current == [], "a set without its closing .st"
    return sets


# The onboard-estimate wire format of docs/architecture.md §5, written out by hand: per axis,
# each parameter then its sigma, and the status code last (it closes the set).
WIRE_NAMES = {
    "roll": ("Ar", "Ar.sd", "Br", "Br.sd", "Cr", "Cr.sd", "roll.st"),
    "pitch": ("Ap", "Ap.sd", "Bp", "Bp.sd", "Cp", "Cp.sd", "pitch.st"),
    "yaw": ("Ay", "Ay.sd", "By1", "By1.sd", "By2", "By2.sd", "By3", "By3.sd", "By4",
            "By4.sd", "yaw.st"),
}
WIRE_STATUS_CODE = {"ok": 0.0, "warming_up": 1.0, "unexcited": 2.0}


def expected_set(est) -> list[tuple[int, str, float]]:
    """(time_boot_ms, name, value) of the NAMED_VALUE_FLOATs that carry ``est``."""
    value = dict(zip(est.parameters, est.values, strict=True))
    sigma = dict(zip(est.parameters, est.sigmas, strict=True))
    stamp = round(est.t * 1000)
    out = []
    for name in WIRE_NAMES[est.axis]:
        if name.endswith(".st"):
            number = WIRE_STATUS_CODE[est.status]
        elif name.endswith(".sd"):
            number = sigma[name[: -len(".sd")]]
        else:
            number = value[name]
        out.append((stamp, name, f32(number)))
    return out


def test_estimates_mirror_the_onboard_estimator():
    """Each set on the wire is the one built by hand from the firmware's published
    estimate; the station's mirror decodes the stream back to those estimates; and
    after 10 s of excited hover they find the simulated vehicle's truth."""
    vehicle = SimulatedVehicle(seed=2, start_altitude_m=1.0, param_overrides={"EXC_ENABLE": 1})
    link = Link(vehicle)
    try:
        link.tick(50)
        named = {m.name for m in link.received if m.get_type() == "NAMED_VALUE_FLOAT"}
        assert named == {"exc"}  # no estimates while the estimator is off; the excitation
        vehicle.firmware.start_estimation()
        published = {}  # (axis, time_boot_ms) -> the firmware's estimate at that tick
        for _ in range(1000):
            link.tick()
            for est in vehicle.firmware.estimates:
                published[(est.axis, round(est.t * 1000))] = est
        link.tick(2)
        sets = mirrored_sets(link.received)
        assert len(sets) >= 3 * 95  # 3 axes at 10 Hz over 10 s, less the warm-up start
        statuses = set()
        for group in sets:
            got = [(m.time_boot_ms, m.name, m.value) for m in group]
            est = published[(group[-1].name[: -len(".st")], group[0].time_boot_ms)]
            assert got == expected_set(est)
            statuses.add(est.status)
        assert {"warming_up", "ok"} <= statuses
        assert {g[-1].name for g in sets} == {"roll.st", "pitch.st", "yaw.st"}

        # the station's decoder, fed the same stream, holds the last published estimates
        mirror = OnboardMirror(vehicle.firmware.model)
        for m in link.received:
            mirror.on_message(m)
        assert mirror.stats.garbage == 0 and mirror.stats.incomplete == 0
        latest = mirror.latest()
        assert set(latest) == {"roll", "pitch", "yaw"}
        for axis, mirrored in latest.items():
            last = max((e for (a, _), e in published.items() if a == axis), key=lambda e: e.t)
            assert (mirrored.t, mirrored.status, mirrored.parameters) == (
                round(last.t * 1000) / 1000, last.status, last.parameters)
            np.testing.assert_array_equal(mirrored.values, [f32(v) for v in last.values])
            np.testing.assert_array_equal(mirrored.sigmas, [f32(s) for s in last.sigmas])

        # and what the vehicle estimated is the simulated truth
        truth, model = vehicle.true_model(), vehicle.firmware.model
        for axis in ("roll", "pitch"):
            est = latest[axis]
            assert est.status == "ok"
            for name, value, sd in zip(est.parameters, est.values, est.sigmas, strict=True):
                true = truth.value(model, name)
                assert abs(value - true) < 3 * sd, (name, value, sd, true)
                if name[0] in "BC":
                    assert value == pytest.approx(true, rel=0.05), (name, value, true)

        # stopped: the last estimate is mirrored (once), then nothing
        vehicle.firmware.stop_estimation()
        link.tick(15)
        assert not any(m.get_type() == "NAMED_VALUE_FLOAT" and m.name != "exc"
                       for m in link.tick(50))
    finally:
        link.close()


def test_change_event_is_reported_as_statustext():
    vehicle = SimulatedVehicle(seed=0, start_altitude_m=1.0,
                               param_overrides={"EXC_ENABLE": 1, "SYS_FAILURE_EN": 1})
    link = Link(vehicle)
    try:
        vehicle.firmware.start_estimation()
        link.tick(1000)
        assert link.command(420, FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2) == 0
        cut = vehicle.t
        link.tick(300)
        texts = [m.text for m in link.received
                 if m.get_type() == "STATUSTEXT" and m.text.startswith("CHANGE")]
        events = vehicle.firmware.events
        assert events, "the estimator did not detect the cut"
        assert all(m.severity == mavlink.MAV_SEVERITY_WARNING for m in link.received
                   if m.get_type() == "STATUSTEXT")
        # the last text sent for each event is that event's current report
        for event in events:
            text = change_text(event.axis, event.onset_t, event.motor, event.relative_change)
            assert text in texts and len(text) <= 50
        roll = [e for e in events if e.axis == "roll" and e.onset_t >= cut - 0.5]
        assert roll, [e.describe() for e in events]
        assert any(t.startswith("CHANGE roll") and "motor=2" in t for t in texts), texts
        assert texts[-1].startswith("CHANGE ") and "t=" in texts[-1]
        assert len(texts) == len(set(texts))  # a report is sent once, not every tick
    finally:
        link.close()


def test_garbage_and_malformed_input_are_counted_and_the_endpoint_carries_on(link):
    station = link.station
    good = mavlink.MAVLink_param_request_read_message(1, 1, b"EXC_AMP_Y", -1)
    good_bytes = good.pack(station.mav)
    station.write(b"\x00garbage\xff" * 10)
    station.write(good_bytes[:9])  # truncated (its datagram ends inside the packet)
    station.write(bytes(good_bytes[:-1]) + bytes([good_bytes[-1] ^ 0xFF]))  # bad CRC
    station.write(good_bytes)  # ... and a good one right after
    answers = link.wait_for("PARAM_VALUE", lambda m: m.param_id == "EXC_AMP_Y")
    assert [m.param_value for m in answers] == [60.0]
    stats = link.endpoint.stats
    assert stats.bad_packets >= 3 and stats.errors == 0
    # a known message we do not act on, a PARAM_SET of NaN, commands full of NaN
    station.mav.system_time_send(0, 0)
    assert [m.param_value for m in link.param_set("EXC_AMP_Y", math.nan)] == [60.0]
    assert link.command(511, math.nan, math.nan) == mavlink.MAV_RESULT_DENIED
    assert link.command(420, math.inf, math.nan, math.nan) == mavlink.MAV_RESULT_DENIED
    assert link.endpoint.stats.ignored >= 1
    assert link.endpoint.stats.errors == 0
    # and it still streams
    assert any(m.get_type() == "HIGHRES_IMU" for m in link.tick(3))


def test_signing_refuses_unsigned_commands_and_accepts_signed_ones():
    link = Link(signing_key=KEY)
    try:
        store = link.vehicle.firmware.params
        beat = [m for m in link.received if m.get_type() == "HEARTBEAT"][0]
        assert beat._signed is False  # the station has no key yet: it cannot check
        assert link.param_set("EXC_AMP_RP", 55.0) == []  # unsigned: dropped
        assert link.command(512, 148) is None
        assert store.get("EXC_AMP_RP") == 40.0
        assert link.endpoint.stats.refused_unsigned == 2
        in_before = link.endpoint.stats.messages_in
        link.station.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, 0)  # an unsigned heartbeat is fine
        link.tick(3)
        assert link.endpoint.stats.messages_in == in_before + 1
        assert link.endpoint.stats.bad_packets == 0  # refused is not "bad"
        link.station.setup_signing(KEY, sign_outgoing=True)
        answers = link.param_set("EXC_AMP_RP", 55.0)
        assert [m.param_value for m in answers] == [55.0]
        assert answers[0]._signed  # the vehicle signs what it sends
        assert store.get("EXC_AMP_RP") == 55.0
        assert link.endpoint.stats.refused_unsigned == 2
    finally:
        link.close()


def test_constructor_refuses_bad_configuration():
    vehicle = SimulatedVehicle(seed=0)
    with pytest.raises(ValueError, match="32 bytes"):
        VehicleEndpoint(vehicle, "udpout:127.0.0.1:9", signing_key=b"short")
    with pytest.raises(ValueError, match="estimate_rate_hz"):
        VehicleEndpoint(vehicle, "udpout:127.0.0.1:9", estimate_rate_hz=0.0)


def test_real_time_run_in_a_background_thread():
    port = free_port()
    station = connect(f"udpin:127.0.0.1:{port}", STATION_SYSTEM_ID, STATION_COMPONENT_ID)
    vehicle = SimulatedVehicle(seed=0, start_altitude_m=1.0)
    endpoint = VehicleEndpoint(vehicle, f"udpout:127.0.0.1:{port}")
    stop = threading.Event()
    result = {}
    thread = threading.Thread(
        target=lambda: result.setdefault("stats", run(vehicle, endpoint, 10.0, stop.is_set)),
        daemon=True)
    try:
        thread.start()
        got: list = []
        start = time.monotonic()
        asked = False
        while time.monotonic() - start < 1.5:
            msg = station.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            got.append(msg)
            if not asked and station.clients:
                station.mav.param_set_send(1, 1, b"EXC_AMP_Y", 70.0,
                                           mavlink.MAV_PARAM_TYPE_REAL32)
                asked = True
        stop.set()
        thread.join(DEADLINE_S)
        assert not thread.is_alive()
    finally:
        stop.set()
        endpoint.close()
        station.close()
    imu = [m for m in got if m.get_type() == "HIGHRES_IMU"]
    assert 100 <= len(imu) <= 170  # 100 Hz for ~1.5 s of wall time
    span_s = (imu[-1].time_usec - imu[0].time_usec) * 1e-6
    assert span_s == pytest.approx(len(imu) * 0.01 - 0.01, abs=0.02)
    assert any(m.get_type() == "HEARTBEAT" for m in got)
    assert [m.param_value for m in got if m.get_type() == "PARAM_VALUE"] == [70.0]
    stats = result["stats"]
    assert stats.messages_in == 1 and stats.errors == 0 and stats.messages_out > 300


def test_cli_sim_runs_for_its_duration_and_exits_zero(capsys):
    port = free_port()
    station = connect(f"udpin:127.0.0.1:{port}", STATION_SYSTEM_ID, STATION_COMPONENT_ID)
    try:
        code = cli.main(["sim", "--duration", "1", "--connect", f"udpout:127.0.0.1:{port}",
                         "--seed", "3", "--failure-enable", "--excite",
                         "--signing-key", KEY.hex()])
        assert code == 0
        out = capsys.readouterr().out.strip().splitlines()
        assert len(out) == 1 and f"udpout:127.0.0.1:{port}" in out[0]
        kinds = set()
        while (msg := station.recv_msg()) is not None:
            kinds.add(msg.get_type())
        # the onboard FTR runs as the help says, and its estimates are mirrored
        assert {"HEARTBEAT", "HIGHRES_IMU", "SERVO_OUTPUT_RAW", "ATTITUDE",
                "NAMED_VALUE_FLOAT"} <= kinds
        assert "onboard FTR on" in out[0]
        code = cli.main(["sim", "--duration", "0.5", "--connect", f"udpout:127.0.0.1:{port}",
                         "--no-onboard-estimation"])
        assert code == 0 and "onboard FTR off" in capsys.readouterr().out
        kinds, names = set(), set()
        while (msg := station.recv_msg()) is not None:
            kinds.add(msg.get_type())
            if msg.get_type() == "NAMED_VALUE_FLOAT":
                names.add(msg.name)
        assert "HIGHRES_IMU" in kinds and names <= {"exc"}  # the excitation's state only
    finally:
        station.close()


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "SIGTERM, SIGINT ignored"])
def test_gcs_sim_stops_on_ctrl_c_or_sigterm_and_prints_its_counts(how):
    """Ctrl-C or SIGTERM ends an open-ended ``gcs sim`` at its next tick, with its counts
    (a flag the loop reads: a KeyboardInterrupt can be swallowed by a library on its way
    out). Started with SIGINT ignored (a script's ``gcs sim &``), SIGTERM still does."""
    import signal
    import subprocess
    import sys

    # (SIGINT as a terminal's Ctrl-C finds it, whatever this test's runner inherited)
    sigint = signal.SIG_IGN if "ignored" in how else signal.SIG_DFL
    process = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "sim", "--connect", f"udpout:127.0.0.1:{free_port()}",
         "--no-onboard-estimation"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, sigint))
    try:
        assert "gcs sim: vehicle sysid 1" in process.stdout.readline()  # flying
        process.send_signal(signal.SIGINT if how == "SIGINT" else signal.SIGTERM)
        _, err = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("gcs sim: ") and "ticks," in last and "Traceback" not in err


@pytest.mark.parametrize("argv", [
    ["sim", "--signing-key", "abc"],
    ["sim", "--signing-key", "zz" * 32],
    ["sim", "--duration", "-1"],
    ["sim", "--connect", "udpout:nohost"],
])
def test_cli_sim_bad_arguments_exit_2_with_one_line(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gcs sim: error:")


def test_the_excitation_is_announced_with_its_phase_zero():
    """``exc`` NAMED_VALUE_FLOAT: 1 with the time the multisine's phase zero is in the
    reported commands, at once when it starts and with every heartbeat; 0 when off."""
    vehicle = SimulatedVehicle(seed=3, start_altitude_m=1.0)
    link = Link(vehicle)
    try:
        link.tick(10)
        vehicle.firmware.params.set("EXC_ENABLE", 1)
        got = link.tick(3)
        [on] = [m for m in got if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "exc"]
        assert on.value == 1.0
        reference_t = vehicle.firmware.excitation_reference_t
        assert on.time_boot_ms == round(reference_t * 1000)
        # started on the 12th tick (t = 0.11 s); its commands are reported a tick later
        assert reference_t == pytest.approx(0.12, abs=1e-9)
        later = link.tick(150)
        # each tick's excitation is the design at (its report time - the announced time)
        design = vehicle.firmware.excitation_design
        amps = vehicle.firmware.excitation_amplitudes_us()
        for record in link.records[-150:]:
            reported_t = record.out.t + 0.01
            np.testing.assert_allclose(record.out.excitation_us,
                                       design.signals(reported_t - reference_t)[0] * amps,
                                       atol=1e-9)
        sent = [m for m in later if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "exc"]
        assert sent and all(m.value == 1.0 for m in sent)  # repeated at 1 Hz
        vehicle.firmware.params.set("EXC_ENABLE", 0)
        off = [m for m in link.tick(3) if m.get_type() == "NAMED_VALUE_FLOAT"
               and m.name == "exc"]
        assert [m.value for m in off] == [0.0]
    finally:
        link.close()
