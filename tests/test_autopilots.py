"""How each autopilot numbers its motors, says its frame and what it offers
(``gcs.contract.autopilots``, ``gcs.controller.frames.match_rotors``), checked against
the autopilots' own definitions:

- ArduPilot's AP_MotorsMatrix (libraries/AP_Motors/AP_MotorsMatrix.cpp), quad plus:
  motor 1 at 90 deg CCW, 2 at -90 deg CCW, 3 at 0 deg CW, 4 at 180 deg CW; quad X:
  1 at 45 deg CCW, 2 at -135 deg CCW, 3 at -45 deg CW, 4 at 135 deg CW (angles from
  the nose, positive to the right);
- PX4's airframe geometry (CA_ROTORn_PX / _PY / _KM, KM > 0 counter-clockwise), e.g.
  the Iris (a wide X): rotor 0 (0.1515, 0.245) KM +0.05, rotor 1 (-0.1515, -0.1875)
  +0.05, rotor 2 (0.1515, -0.245) -0.05, rotor 3 (-0.1515, 0.1875) -0.05.

The paper's plus frame is P1 rear, P2 right, P3 front, P4 left: ArduCopter's plus
motors 4, 1, 3, 2.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs.contract import autopilots as A
from gcs.contract import commands
from gcs.controller.frames import geometry, match_rotors


def _ardupilot_layout(angles_deg, ccw):
    a = np.radians(angles_deg)
    return np.column_stack([np.cos(a), np.sin(a)]), np.array(ccw)


AP_PLUS = _ardupilot_layout((90, -90, 0, 180), (True, True, False, False))
AP_X = _ardupilot_layout((45, -135, -45, 135), (True, True, False, False))
IRIS = {"CA_AIRFRAME": 0, "CA_ROTOR_COUNT": 4,
        "CA_ROTOR0_PX": 0.1515, "CA_ROTOR0_PY": 0.245, "CA_ROTOR0_KM": 0.05,
        "CA_ROTOR1_PX": -0.1515, "CA_ROTOR1_PY": -0.1875, "CA_ROTOR1_KM": 0.05,
        "CA_ROTOR2_PX": 0.1515, "CA_ROTOR2_PY": -0.245, "CA_ROTOR2_KM": -0.05,
        "CA_ROTOR3_PX": -0.1515, "CA_ROTOR3_PY": 0.1875, "CA_ROTOR3_KM": -0.05}


def test_arducopter_plus_is_the_papers_plus_as_motors_4_1_3_2():
    found = match_rotors(*AP_PLUS)
    assert found is not None and found.frame == "plus"
    assert found.order == (4, 1, 3, 2)  # P1 rear = 4, P2 right = 1, P3 front = 3, P4 left = 2
    ours = geometry("plus")
    xy, _ = AP_PLUS
    for k, theirs in enumerate(found.order):  # each of our motors sits where theirs does
        np.testing.assert_allclose(xy[theirs - 1], ours.motor_xy[k] / np.linalg.norm(
            ours.motor_xy[k]), atol=1e-12)


def test_arducopter_x_is_our_x_in_its_own_order():
    found = match_rotors(*AP_X)
    assert found is not None and (found.frame, found.order) == ("x", (1, 2, 3, 4))


def test_a_px4_wide_x_matches_by_geometry_and_spin():
    frame = A.px4_frame(IRIS)
    assert frame.frame == "x" and frame.channels == (1, 2, 3, 4), frame
    assert "CA_ROTOR0..3 geometry" in frame.source


def test_props_turning_the_other_way_or_other_layouts_are_not_ours():
    xy, ccw = AP_X
    assert match_rotors(xy, ~ccw) is None  # yaw signs would be wrong
    turned = np.radians(22.5)
    rot = np.array([[np.cos(turned), -np.sin(turned)], [np.sin(turned), np.cos(turned)]])
    assert match_rotors(xy @ rot.T, ccw) is None  # halfway between plus and X
    hexa = A.ardupilot_frame({"FRAME_CLASS": 2, "FRAME_TYPE": 1})
    assert hexa.frame is None and "hexa" in hexa.problem
    h_frame = A.ardupilot_frame({"FRAME_CLASS": 1, "FRAME_TYPE": 3})
    assert h_frame.frame is None and "(H)" in h_frame.problem


def test_ardupilot_plus_outputs_follow_servo_functions():
    # motors 1..4 on outputs 5..8 (SERVOn_FUNCTION 33..36 there)
    params = {"FRAME_CLASS": 1, "FRAME_TYPE": 0, **{f"SERVO{n}_FUNCTION": 0 for n in (1, 2, 3, 4)},
              "SERVO5_FUNCTION": 33, "SERVO6_FUNCTION": 34, "SERVO7_FUNCTION": 35,
              "SERVO8_FUNCTION": 36}
    frame = A.ardupilot_frame(params)
    assert frame.frame == "plus"
    assert frame.channels == (8, 5, 7, 6)  # motors 4, 1, 3, 2 on outputs 8, 5, 7, 6
    outputs = np.arange(1.0, 9.0) * 100  # output n carries n * 100
    np.testing.assert_array_equal(frame.motors(outputs), [800, 500, 700, 600])
    missing = A.ardupilot_frame({**params, "SERVO8_FUNCTION": 0})
    assert missing.frame is None and "motor 4" in missing.problem


def test_older_arducopter_frame_parameter():
    assert A.ardupilot_frame({"FRAME": 1}).frame == "x"
    assert A.ardupilot_frame({"FRAME": 0}).channels == (4, 1, 3, 2)


def test_px4_airframe_numbers_without_geometry():
    assert A.px4_frame({"SYS_AUTOSTART": 4001}).frame == "x"
    assert A.px4_frame({"SYS_AUTOSTART": 5001}).channels == (4, 1, 3, 2)
    unknown = A.px4_frame({"SYS_AUTOSTART": 13014})
    assert unknown.frame is None and "13014" in unknown.problem


def test_which_dialect():
    contract = {n: 0.0 for n in A.CONTRACT_MARKERS}
    assert A.autopilot_of(A.MAV_AUTOPILOT_ARDUPILOTMEGA, contract).key == A.CONTRACT
    assert A.autopilot_of(A.MAV_AUTOPILOT_ARDUPILOTMEGA, {"FRAME": 1}).key == A.ARDUPILOT
    assert A.autopilot_of(A.MAV_AUTOPILOT_PX4, IRIS).key == A.PX4
    assert A.autopilot_of(None).key == A.CONTRACT
    assert A.autopilot_of(A.MAV_AUTOPILOT_GENERIC, {"FOO": 1.0}).key == A.UNKNOWN
    assert A.heartbeat_dialect(A.MAV_AUTOPILOT_PX4).key == A.PX4
    assert A.heartbeat_dialect(A.MAV_AUTOPILOT_GENERIC) is None


def test_what_each_vehicle_offers():
    ours = A.capabilities(A.AUTOPILOTS[A.CONTRACT], {}, True)
    assert all(ours.action(a).available for a in A.ACTIONS)
    assert ours.fault_type == commands.FAILURE_TYPE_WRONG
    ardupilot = A.capabilities(A.AUTOPILOTS[A.ARDUPILOT], {"FRAME": 1}, True)
    assert not any(ardupilot.action(a).available for a in A.ACTIONS)
    assert "no NDI to push into" in ardupilot.action("push").reason
    px4 = A.capabilities(A.AUTOPILOTS[A.PX4], {**IRIS, "SYS_FAILURE_EN": 1}, True)
    assert px4.action("fault").available and px4.fault_type == commands.FAILURE_TYPE_OFF
    assert not px4.action("excitation").available and not px4.action("push").available
    off = A.capabilities(A.AUTOPILOTS[A.PX4], {**IRIS, "SYS_FAILURE_EN": 0}, True)
    assert not off.action("fault").available and "SYS_FAILURE_EN = 0" in off.action(
        "fault").reason
    waiting = A.capabilities(A.AUTOPILOTS[A.PX4], {}, False)
    assert {waiting.action(a).reason for a in A.ACTIONS} == {
        "waiting for the vehicle's parameters"}


def test_failure_types_are_mavlinks():
    assert (A.FAILURE_TYPE_OFF, A.FAILURE_TYPE_WRONG) == (
        commands.FAILURE_TYPE_OFF, commands.FAILURE_TYPE_WRONG)


@pytest.mark.parametrize("name", ["RAW_IMU", "SCALED_IMU", "HIGHRES_IMU", "ATTITUDE"])
def test_rate_message_fields_exist(name):
    from gcs.contract.dialect import mavlink

    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    spec = A.RATE_MESSAGES[name]
    assert {spec.time_field, *spec.fields} <= set(cls.fieldnames)
