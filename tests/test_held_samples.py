"""A third-party autopilot's rate and motor messages into samples
(``gcs.telemetry.held_samples``): real pymavlink messages, decoded from their bytes."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.contract.autopilots import (
    ARDUPILOT,
    AUTOPILOTS,
    PX4,
    VehicleFrame,
    ardupilot_frame,
)
from gcs.contract.dialect import mavlink
from gcs.telemetry.held_samples import HeldSampleAssembler

MAV = mavlink.MAVLink(None, 1, 1)
PARSER = mavlink.MAVLink(None, 255, 190)


def _wire(msg):
    """The message as the station decodes it from the wire."""
    return PARSER.parse_char(msg.pack(MAV))


def raw_imu(t_us, mrad):
    return _wire(MAV.raw_imu_encode(t_us, 0, 0, -1000, *mrad, 0, 0, 0, 0, 0))


def servo(t_us, pwm):
    pwm = list(pwm) + [0] * (16 - len(pwm))
    return _wire(MAV.servo_output_raw_encode(t_us % 2**32, 0, *pwm))


def ardupilot(frame: VehicleFrame, **kw):
    return HeldSampleAssembler(AUTOPILOTS[ARDUPILOT], frame, **kw)


def test_rates_in_rad_s_motors_held_and_in_our_order():
    plus = ardupilot_frame({"FRAME": 0})  # ArduCopter plus: our motors are its 4, 1, 3, 2
    a = ardupilot(plus, max_reorder_s=0.03)
    out = []
    out += a.add_message(servo(9_000, [1101, 1202, 1303, 1404]))
    for k in range(10):
        t = 10_000 + 20_000 * k  # 50 Hz rates
        out += a.add_message(raw_imu(t, (100 + k, -200, 300)))
        if k % 2 == 1:  # motors at 25 Hz, logged just after the rate
            out += a.add_message(servo(t + 1_000, [1100 + k, 1200, 1300, 1400]))
    out += a.flush()
    assert len(out) == 10 and a.stats.dropped == 0
    np.testing.assert_allclose([s.t_s for s in out], 0.01 + 0.02 * np.arange(10))
    np.testing.assert_allclose(out[0].rates_rad_s, [0.1, -0.2, 0.3])
    # the command at or before each rate sample, in our order (4, 1, 3, 2)
    assert list(out[0].motors_us) == [1404, 1101, 1303, 1202]
    assert list(out[2].motors_us) == [1400, 1101, 1300, 1200]  # held from t = 31 ms
    assert list(out[9].motors_us) == [1400, 1107, 1300, 1200]  # 8 ms before, not 171 ms


def test_a_rate_with_no_command_or_a_stale_one_is_dropped():
    a = ardupilot(ardupilot_frame({"FRAME": 1}), max_hold_s=0.1)
    out = a.add_message(raw_imu(1_000, (0, 0, 0)))  # before any motor command
    out += a.add_message(servo(2_000, [1500] * 4))
    out += a.add_message(raw_imu(50_000, (0, 0, 0)))
    out += a.add_message(raw_imu(300_000, (0, 0, 0)))  # the command is 298 ms old
    out += a.flush()
    assert [s.t_s for s in out] == [0.05]
    assert a.stats.dropped_unpaired == 2


def test_32_bit_servo_time_unwrapped_on_the_rate_clock():
    a = ardupilot(ardupilot_frame({"FRAME": 1}))
    start = 2**32 - 20_000  # the servo clock wraps between the two
    out = a.add_message(raw_imu(start, (1, 2, 3)))
    out += a.add_message(servo(start + 1, [1500] * 4))
    out += a.add_message(raw_imu(start + 40_000, (1, 2, 3)))
    out += a.add_message(servo(start + 40_000, [1600] * 4))  # wire time 20_000
    out += a.add_message(raw_imu(start + 80_000, (1, 2, 3)))
    out += a.flush()
    assert [round(s.t_s * 1e6) for s in out] == [start + 40_000, start + 80_000]
    assert list(out[0].motors_us) == [1600] * 4


def test_duplicates_late_values_and_a_reboot():
    a = ardupilot(ardupilot_frame({"FRAME": 1}), max_reorder_s=0.01)
    boot = 2_000_000  # two seconds into the flight
    a.add_message(servo(boot, [1500] * 4))
    out = []
    for t in (10_000, 30_000, 30_000, 50_000):
        out += a.add_message(raw_imu(boot + t, (0, 0, 0)))
    out += a.add_message(raw_imu(boot + 5_000, (0, 0, 0)))  # before the last emitted
    bad = MAV.servo_output_raw_encode(boot + 61_000, 0, 5000, 1500, 1500, 1500, 0, 0, 0, 0)
    a.add_message(_wire(bad))  # 5000 us: not a motor command
    s = a.stats
    assert (s.dropped_duplicate, s.dropped_late, s.rejected_values) == (1, 1, 1)
    # the vehicle reboots: its clock starts again, two seconds behind
    a.add_message(servo(1_000, [1200] * 4))
    out += a.add_message(raw_imu(2_000, (0, 0, 0)))
    out += a.add_message(raw_imu(100_000, (0, 0, 0)))
    out += a.flush()
    assert a.stats.resets == 1
    assert [round(x.t_s * 1e6) for x in out] == [boot + 10_000, boot + 30_000, boot + 50_000,
                                                 2_000, 100_000]
    assert list(out[-1].motors_us) == [1200] * 4


def test_one_rate_stream_not_two_and_secondary_imus_left_out():
    a = ardupilot(ardupilot_frame({"FRAME": 1}))
    a.add_message(servo(0, [1500] * 4))
    out = a.add_message(raw_imu(10_000, (1, 1, 1)))
    att = _wire(MAV.attitude_encode(20, 0.0, 0.0, 0.0, 5.0, 5.0, 5.0))
    out += a.add_message(att)  # ATTITUDE after RAW_IMU: not mixed in
    second = _wire(MAV.raw_imu_encode(30_000, 0, 0, 0, 9, 9, 9, 0, 0, 0, 1, 0))
    out += a.add_message(second)  # IMU 1
    out += a.flush()
    assert len(out) == 1 and a.rate_message == "RAW_IMU"


def test_px4_highres_imu_with_actuator_output_status():
    px4 = AUTOPILOTS[PX4]
    frame = VehicleFrame("x", (1, 2, 3, 4), "test")
    a = HeldSampleAssembler(px4, frame)
    status = MAV.actuator_output_status_encode(
        1_000_000, 0b1111, [1510.0, 1520.0, 1530.0, 1540.0] + [0.0] * 28)
    out = a.add_message(_wire(status))
    imu = MAV.highres_imu_encode(1_004_000, 0, 0, -9.8, 0.5, -0.25, 0.125, 0, 0, 0, 0, 0, 0,
                                 0, 0b111111, 0)
    out += a.add_message(_wire(imu))
    fast = MAV.highres_imu_encode(1_008_000, 0, 0, -9.8, 40.0, 0, 0, 0, 0, 0, 0, 0, 0,
                                  0, 0b111111, 0)
    out += a.add_message(_wire(fast))  # 40 rad/s: beyond any rate a quadrotor flies
    out += a.flush()
    assert len(out) == 1 and a.motor_message == "ACTUATOR_OUTPUT_STATUS"
    assert a.stats.rejected_values == 1
    np.testing.assert_allclose(out[0].signals, [0.5, -0.25, 0.125, 1510, 1520, 1530, 1540])


def test_an_unknown_frame_gives_no_samples():
    with pytest.raises(ValueError, match="known frame"):
        ardupilot(VehicleFrame(None, problem="hexa"))
