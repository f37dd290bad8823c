"""What standard ground stations (QGroundControl, MAVSDK, MAVProxy) expect of any
vehicle, asked of the simulated one over loopback UDP with pymavlink (docs/architecture.md
section 5): SYS_STATUS, armed state and modes, arm/disarm, the mission protocol's
empty answers, COMMAND_INT, TIMESYNC and PING, component addressing, integer
parameters with their types, an idempotent commit, chunked STATUSTEXT and a prompt
"no FTP". The vehicle is stepped by hand (``endpoint_link.Link``); every wait is
bounded.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from endpoint_link import Link, param_value

from gcs.contract.commands import ARM_DISARM_FORCE
from gcs.contract.dialect import MODE_ATTITUDE, MODE_LAND, mavlink, statustext_chunks
from gcs.contract.parameters import encode_value
from gcs.sim.endpoint import VehicleEndpoint
from gcs.sim.firmware import FirmwareConfig
from gcs.sim.vehicle import SimulatedVehicle

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@pytest.fixture
def link():
    lk = Link()
    yield lk
    lk.close()


@pytest.fixture
def grounded():
    """A vehicle powered up disarmed, on the ground."""
    lk = Link(SimulatedVehicle(seed=0, firmware_config=FirmwareConfig(armed=False)))
    yield lk
    lk.close()


def of(msgs, kind: str) -> list:
    return [m for m in msgs if m.get_type() == kind]


def reassemble(msgs) -> list[str]:
    """STATUSTEXTs as a reader puts them back together (MAVLink 2 id and chunk_seq)."""
    texts, pending = [], {}
    for m in of(msgs, "STATUSTEXT"):
        if m.id == 0:
            texts.append(m.text)
            continue
        pending.setdefault(m.id, {})[m.chunk_seq] = m.text
        if len(m.text) < 50:
            chunks = pending.pop(m.id)
            assert sorted(chunks) == list(range(len(chunks))), "a chunk went missing"
            texts.append("".join(chunks[k] for k in sorted(chunks)))
    return texts


def command_int(link: Link, command: int, *params: float, target=(1, 1)) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    link.station.mav.command_int_send(*target, mavlink.MAV_FRAME_GLOBAL, command, 0, 0,
                                      p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6])
    acks = link.wait_for("COMMAND_ACK", lambda m: m.command == command, max_ticks=20)
    return acks[0].result if acks else None


# -- SYS_STATUS and HEARTBEAT -----------------------------------------------------------------
def test_sys_status_at_one_hertz_with_its_sensors_and_an_unknown_battery(link):
    link.tick(250)
    statuses = of(link.received, "SYS_STATUS")
    assert len(statuses) == 3  # with each heartbeat: t = 0, 1, 2 s
    status = statuses[-1]
    sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | mavlink.MAV_SYS_STATUS_PREARM_CHECK)  # it may arm: MAVSDK's is_armable
    control = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
               | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
    assert status.onboard_control_sensors_present == sensors | control
    assert status.onboard_control_sensors_enabled == sensors | control  # armed: all on
    assert status.onboard_control_sensors_health == (
        sensors | control | mavlink.MAV_SYS_STATUS_GEOFENCE)  # no fence: none breached
    assert (status.voltage_battery, status.current_battery, status.battery_remaining) == (
        65535, -1, -1)  # no battery model: unknown, as MAVLink spells it
    assert status.load == 0  # stepped by hand: nothing paces the loop
    assert status.errors_comm == 0


def test_sys_status_load_is_the_real_time_loops_working_share():
    now = [100.0]
    vehicle = SimulatedVehicle(seed=0)
    endpoint = VehicleEndpoint(vehicle, "udpout:127.0.0.1:9", clock=lambda: now[0])
    try:
        assert endpoint._load_permille() == 0  # the first window starts now
        endpoint.note_idle(0.75)
        now[0] += 1.0
        assert endpoint._load_permille() == 250  # slept 0.75 s of the last second
        now[0] += 1.0
        assert endpoint._load_permille() == 1000  # never slept: behind
    finally:
        endpoint.close()


def test_heartbeat_and_sys_status_of_a_disarmed_vehicle(grounded):
    grounded.tick(5)
    (beat,) = of(grounded.received, "HEARTBEAT")
    assert beat.base_mode == CUSTOM and beat.custom_mode == MODE_ATTITUDE
    assert beat.system_status == mavlink.MAV_STATE_STANDBY
    (status,) = of(grounded.received, "SYS_STATUS")
    assert status.onboard_control_sensors_enabled == (
        mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


# -- arm, disarm and modes ---------------------------------------------------------------------
def test_disarmed_it_idles_on_the_ground_and_armed_it_takes_off(grounded):
    grounded.tick(100)
    assert all(r.imu.altitude_m == 0.0 for r in grounded.records)
    servo = of(grounded.received, "SERVO_OUTPUT_RAW")[-1]
    assert [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw] == [
        1000] * 4  # the zero-thrust command
    grounded.received.clear()
    assert grounded.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    beats = grounded.wait_for("HEARTBEAT", max_ticks=5)  # at once, not at the next second
    assert beats and beats[0].base_mode == CUSTOM | ARMED
    assert beats[0].system_status == mavlink.MAV_STATE_ACTIVE
    grounded.tick(200)
    assert grounded.records[-1].imu.altitude_m > 0.5  # flying
    assert grounded.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED  # again: nothing new


def test_a_disarm_in_the_air_is_refused_unless_forced(link):
    link.tick(300)  # 3 s: up at about 1 m
    assert link.records[-1].imu.altitude_m > 0.5
    assert link.command(ARM, 0) == mavlink.MAV_RESULT_DENIED
    assert link.command(ARM, 0, math.nan) == mavlink.MAV_RESULT_DENIED  # NaN: not forced
    assert link.vehicle.firmware.armed
    assert link.command(ARM, 0, ARM_DISARM_FORCE) == mavlink.MAV_RESULT_ACCEPTED
    link.tick(3)
    assert not link.vehicle.firmware.armed
    assert link.records[-1].out.applied_us.tolist() == [1000.0] * 4  # motors stopped
    assert link.command(ARM, 0.5) == mavlink.MAV_RESULT_DENIED  # neither 0 nor 1


def test_land_mode_comes_down_and_disarms_on_the_ground(link):
    link.tick(300)
    assert link.command(SET_MODE, CUSTOM | ARMED, MODE_LAND) == mavlink.MAV_RESULT_ACCEPTED
    beats = link.wait_for("HEARTBEAT", max_ticks=5)
    assert beats[0].custom_mode == MODE_LAND and beats[0].base_mode == CUSTOM | ARMED
    link.received.clear()
    link.tick(500)  # 1 m at 0.5 m/s, then a second on the ground
    assert link.records[-1].imu.altitude_m == 0.0
    assert not link.vehicle.firmware.armed
    assert of(link.received, "HEARTBEAT")[-1].base_mode == CUSTOM  # disarmed, told
    # back to ATTITUDE by SET_MODE (the message): the heartbeat says it took
    link.station.mav.set_mode_send(1, CUSTOM, MODE_ATTITUDE)
    assert link.wait_for("HEARTBEAT", lambda m: m.custom_mode == MODE_ATTITUDE,
                         max_ticks=5)


def test_nav_land_lands_a_flying_vehicle_and_is_refused_on_the_ground(grounded):
    assert grounded.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_DENIED
    assert grounded.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    grounded.tick(200)
    assert grounded.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert grounded.vehicle.firmware.mode == MODE_LAND


def test_set_mode_refuses_modes_the_vehicle_has_not(link):
    assert link.command(SET_MODE, CUSTOM, 7) == mavlink.MAV_RESULT_DENIED
    assert link.command(SET_MODE, CUSTOM, 0.5) == mavlink.MAV_RESULT_DENIED
    # a standard MAV_MODE without the custom flag: none of them is flown here
    assert link.command(SET_MODE, mavlink.MAV_MODE_STABILIZE_ARMED, 0) == (
        mavlink.MAV_RESULT_DENIED)
    assert link.command(SET_MODE, CUSTOM, MODE_ATTITUDE) == mavlink.MAV_RESULT_ACCEPTED
    assert link.vehicle.firmware.mode == MODE_ATTITUDE


# -- COMMAND_INT and addressing ---------------------------------------------------------------
def test_command_int_is_answered_like_command_long(grounded):
    assert command_int(grounded, mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    assert of(grounded.received, "AUTOPILOT_VERSION")
    assert command_int(grounded, ARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert grounded.vehicle.firmware.armed
    assert command_int(grounded, mavlink.MAV_CMD_NAV_TAKEOFF) == (
        mavlink.MAV_RESULT_UNSUPPORTED)  # always acked, even when not done
    acks = of(grounded.received, "COMMAND_ACK")
    assert all((a.target_system, a.target_component) == (255, 190) for a in acks)


def test_another_components_commands_and_parameters_are_left_to_it(link):
    """Component 100 (a camera on the vehicle) answers for itself: the autopilot says
    nothing. Broadcast (component 0) and the autopilot's own are answered."""
    store = link.vehicle.firmware.params
    before = link.endpoint.stats.ignored
    link.station.mav.command_long_send(1, 100, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    assert link.wait_for("COMMAND_ACK", max_ticks=10) == []
    assert command_int(link, 512, 148, target=(1, 100)) is None
    assert link.param_set("EXC_AMP_RP", 55.0, component=100) == []
    link.station.mav.param_request_list_send(1, 100)
    link.station.mav.param_request_read_send(1, 100, b"EXC_AMP_Y", -1)
    assert link.wait_for("PARAM_VALUE", max_ticks=10) == []
    assert store.get("EXC_AMP_RP") == 40.0
    assert link.endpoint.stats.ignored == before + 5
    link.station.mav.command_long_send(1, 0, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    assert [a.result for a in link.wait_for("COMMAND_ACK", max_ticks=10)] == [0]
    assert [param_value(m) for m in link.param_set("EXC_AMP_RP", 55.0, component=0)] == [55.0]


# -- missions: none, said properly --------------------------------------------------------------
@pytest.mark.parametrize("mission_type", [mavlink.MAV_MISSION_TYPE_MISSION,
                                          mavlink.MAV_MISSION_TYPE_FENCE,
                                          mavlink.MAV_MISSION_TYPE_RALLY])
def test_mission_fence_and_rally_lists_are_empty(link, mission_type):
    link.station.mav.mission_request_list_send(1, 1, mission_type)
    (count,) = link.wait_for("MISSION_COUNT", max_ticks=10)
    assert (count.count, count.mission_type) == (0, mission_type)
    assert (count.target_system, count.target_component) == (255, 190)


def test_mission_upload_of_nothing_clear_all_and_requests(link):
    def ack(send) -> tuple[int, int]:
        send()
        (answer,) = link.wait_for("MISSION_ACK", max_ticks=10)
        return answer.type, answer.mission_type

    mav = link.station.mav
    fence = mavlink.MAV_MISSION_TYPE_FENCE
    assert ack(lambda: mav.mission_count_send(1, 1, 0, 0)) == (mavlink.MAV_MISSION_ACCEPTED, 0)
    assert ack(lambda: mav.mission_count_send(1, 1, 0, fence)) == (
        mavlink.MAV_MISSION_ACCEPTED, fence)
    assert ack(lambda: mav.mission_count_send(1, 1, 3, 0)) == (mavlink.MAV_MISSION_NO_SPACE, 0)
    assert ack(lambda: mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_ALL)) == (
        mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_ALL)
    assert ack(lambda: mav.mission_request_int_send(1, 1, 0, 0)) == (
        mavlink.MAV_MISSION_INVALID_SEQUENCE, 0)
    assert ack(lambda: mav.mission_request_list_send(1, 1, 9)) == (
        mavlink.MAV_MISSION_UNSUPPORTED, 9)


# -- TIMESYNC, PING, FTP --------------------------------------------------------------------------
def test_timesync_request_is_answered_with_the_vehicle_clock(link):
    link.tick(50)
    link.station.mav.timesync_send(0, 123_456_789)
    (answer,) = link.wait_for("TIMESYNC", max_ticks=10)
    assert answer.ts1 == 123_456_789
    assert answer.tc1 == pytest.approx(link.vehicle.t * 1e9, abs=2e7)  # ns, this tick or so
    link.station.mav.timesync_send(5, 6)  # an answer (tc1 set), not a request
    assert link.wait_for("TIMESYNC", max_ticks=5) == []


def test_ping_is_answered_to_the_sender(link):
    link.station.mav.ping_send(987_654, 42, 0, 0)
    (pong,) = link.wait_for("PING", max_ticks=10)
    assert (pong.time_usec, pong.seq) == (987_654, 42)
    assert (pong.target_system, pong.target_component) == (255, 190)


def test_mavlink_ftp_is_refused_at_once(link):
    """MAVProxy fetches parameters by FTP first: a NAK at once, not silence."""
    name = b"@PARAM/param.pck?withdefaults=1"
    header = struct.pack("<HBBBBBBI", 7, 0, 4, len(name), 0, 0, 0, 0)  # OpenFileRO
    link.station.mav.file_transfer_protocol_send(0, 1, 1, list((header + name).ljust(251,
                                                                                      b"\0")))
    (reply,) = link.wait_for("FILE_TRANSFER_PROTOCOL", max_ticks=5)
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(reply.payload))
    assert (seq, session, opcode, size, req_opcode) == (8, 0, 129, 1, 4)  # NAK of OpenFileRO
    assert reply.payload[12] == 7  # ERR_UnknownCommand
    assert (reply.target_system, reply.target_component) == (255, 190)


# -- integer parameters, NDI_COMMIT, long STATUSTEXT ------------------------------------------
def test_an_integer_parameter_refuses_a_fraction_with_the_old_value_and_why(link):
    store = link.vehicle.firmware.params
    link.received.clear()
    answers = link.param_set("EXC_AXES", 2.6)
    assert [(m.param_type, param_value(m)) for m in answers] == [(INT32, 3.0)]
    assert reassemble(link.received) == [
        "PARAM EXC_AXES=2.6 is not a whole number (an integer parameter)"]
    assert store.get("EXC_AXES") == 3.0
    # as an INT32, bytewise (QGroundControl, MAVSDK), or as REAL32 5.0 (MAVProxy)
    answers = link.param_set("EXC_AXES", encode_value(5, INT32), param_type=INT32)
    assert [(m.param_type, param_value(m)) for m in answers] == [(INT32, 5.0)]
    assert [param_value(m) for m in link.param_set("EXC_AXES", 6.0)] == [6.0]
    assert store.get("EXC_AXES") == 6.0


def test_ndi_commits_is_read_only(link):
    link.received.clear()
    assert [param_value(m) for m in link.param_set("NDI_COMMITS", 5.0)] == [0.0]
    assert reassemble(link.received) == ["PARAM NDI_COMMITS=5 is read-only"]


def test_ndi_commit_is_an_idempotent_trigger(link):
    """A set-and-verify client retrying NDI_COMMIT = 1 (MAVProxy does, three times)
    commits once; the read-back stays in 0..1: 1 while the staged model is flown."""
    fw = link.vehicle.firmware
    assert [param_value(m) for m in link.param_set("NDI_CR", 0.08)] == [pytest.approx(0.08)]
    announced = link.wait_for("PARAM_VALUE", lambda m: m.param_id == "NDI_COMMIT",
                              max_ticks=60)
    assert [param_value(m) for m in announced] == [0.0]  # staged, not flown: told
    for _ in range(3):
        assert [param_value(m) for m in link.param_set("NDI_COMMIT", 1)] == [1.0]
    assert fw.params.commits == 1
    assert [param_value(m) for m in link.param_set("NDI_COMMITS", 1)] == [1.0]  # read-back
    link.tick(2)
    assert fw.ndi.params.value(fw.model, "Cr") == pytest.approx(0.08)


def test_a_refused_commit_says_why_in_a_long_statustext_read_whole(link):
    fw = link.vehicle.firmware
    link.param_set("NDI_BR", 0.095)  # the wrong sign for motor 2
    link.received.clear()
    assert [param_value(m) for m in link.param_set("NDI_COMMIT", 1)] == [0.0]
    statustexts = of(link.received, "STATUSTEXT")
    assert len(statustexts) >= 2 and len({m.id for m in statustexts}) == 1
    assert [m.chunk_seq for m in statustexts] == list(range(len(statustexts)))
    (text,) = reassemble(link.received)
    assert text.startswith("PARAM NDI_COMMIT=1 model refused: roll: ")
    assert "wrong sign" in text and len(text) > 50
    assert fw.params.commits == 0


def test_statustext_chunks_cover_the_text_and_end_with_a_short_one():
    assert statustext_chunks("short", 9) == [(b"short", 0, 0)]
    hundred = "x" * 100
    chunks = statustext_chunks(hundred, 9)
    assert [(len(c), i, s) for c, i, s in chunks] == [(50, 9, 0), (50, 9, 1), (0, 9, 2)]
    long = "".join(chr(ord("a") + k % 26) for k in range(20_000))
    chunks = statustext_chunks(long, 3)
    assert len(chunks) == 256 and b"".join(c for c, _, _ in chunks) == long[:12799].encode()
    with pytest.raises(ValueError, match="1..65535"):
        statustext_chunks(hundred, 0)
    assert np.all([s == k for k, (_, _, s) in enumerate(chunks)])
