"""The reboot detector (gcs.telemetry.reboot) on made-up clocks with known truth: a
reboot after a silence is found on its second message; reordered and late packets, a
lost link that comes back, a log replayed again at once, a fast simulation and a
single spoofed packet are not reboots. Pure: no sockets, no threads."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.contract.dialect import mavlink
from gcs.telemetry.reboot import RebootDetector, boot_time_s

PERIOD_S = 0.01  # 100 Hz telemetry


def stream(detector: RebootDetector, t0: float, arrival0: float, n: int, *,
           speed: float = 1.0, kind: str = "HIGHRES_IMU") -> list:
    """``n`` readings every PERIOD_S of arrival time, the clock ``speed`` times faster;
    the reboots they gave."""
    out = []
    for i in range(n):
        reboot = detector.add(kind, t0 + speed * i * PERIOD_S, arrival0 + i * PERIOD_S)
        if reboot is not None:
            out.append(reboot)
    return out


def test_a_reboot_after_a_silence_is_found_on_its_second_message():
    d = RebootDetector()
    assert stream(d, 100.0, 0.0, 500) == []  # 5 s of flight at t = 100..105 s
    # 2 s of silence, then the vehicle speaks again from t = 0.02 s
    assert d.add("ATTITUDE", 0.02, 7.0) is None  # one message is no proof
    reboot = d.add("HIGHRES_IMU", 0.03, 7.01)
    assert reboot is not None and reboot.number == 1
    assert reboot.before_s == pytest.approx(104.99) and reboot.after_s == pytest.approx(0.02)
    assert reboot.silence_s == pytest.approx(2.01) and reboot.message == "ATTITUDE"
    assert reboot.detected_s == 7.01
    assert "went back from 105.0 s to 0.0 s (ATTITUDE) after 2.0 s of silence" in \
        reboot.describe()
    # the new clock goes on: nothing more, until the next reboot
    assert stream(d, 0.04, 7.02, 300) == []
    assert d.add("HIGHRES_IMU", 0.5, 20.0) is None
    assert d.add("HIGHRES_IMU", 0.51, 20.01).number == 2
    assert d.reboots == 2 and d.clock_restarts == 0


def test_a_vehicle_rebooted_a_moment_after_its_boot_is_found_too():
    """Up for 0.05 s, off for a second: back by less than a reordered packet could be,
    but after a silence in which its clock would have moved on."""
    d = RebootDetector()
    assert stream(d, 0.0, 0.0, 6) == []
    assert d.add("HIGHRES_IMU", 0.0, 1.05) is None
    reboot = d.add("HIGHRES_IMU", 0.01, 1.06)
    assert reboot is not None and reboot.before_s == pytest.approx(0.05)


def test_reordered_and_late_packets_are_not_reboots():
    rng = np.random.default_rng(4)
    d = RebootDetector()
    t = 50.0 + PERIOD_S * np.arange(3000)
    arrival = np.arange(3000) * PERIOD_S + rng.uniform(0, 0.08, 3000)  # jitter reorders
    order = np.argsort(arrival)
    for i in order:
        assert d.add("HIGHRES_IMU", float(t[i]), float(arrival[i])) is None
    # one packet held 3 s in a radio's buffer, then the stream goes on
    assert d.add("HIGHRES_IMU", 60.0, 30.5) is None
    assert stream(d, 80.01, 30.51, 100) == []
    assert d.reboots == 0 and d.clock_restarts == 0 and d.refuted == 1


def test_a_lost_link_that_comes_back_is_not_a_reboot():
    for speed in (1.0, 3.0, 10.0):  # a simulation flown faster than the wall clock
        d = RebootDetector()
        assert stream(d, 10.0, 0.0, 300, speed=speed) == []
        # 4 s without a packet; the vehicle flew on meanwhile
        t_back = 10.0 + speed * (3.0 + 4.0)
        assert stream(d, t_back, 7.0, 300, speed=speed) == []
        assert d.reboots == 0 and d.clock_restarts == 0


def test_a_log_replayed_again_at_once_restarts_the_clock_but_is_no_reboot():
    d = RebootDetector()
    for loop in range(3):  # the log's 20 s sent three times, back to back
        arrival0 = loop * 20.0
        assert stream(d, 0.0, arrival0, 2000) == []
    assert d.reboots == 0 and d.clock_restarts == 2


def test_a_single_spoofed_reading_changes_nothing():
    d = RebootDetector()
    stream(d, 100.0, 0.0, 100)
    # after a silence, one packet claims t = 0 (as a reboot would), then the old clock
    assert d.add("HIGHRES_IMU", 0.0, 3.0) is None
    assert stream(d, 103.0, 3.01, 50) == []
    # one far in the future, then the old clock
    assert d.add("HIGHRES_IMU", 9e5, 3.6) is None
    assert stream(d, 103.6, 3.61, 50) == []
    assert d.reboots == 0 and d.refuted == 2


def test_a_clock_that_has_been_up_longer_than_the_silence_is_no_reboot():
    """Back by 40 s after 2 s of silence: whatever that is, the vehicle cannot have
    booted in the silence (its clock says it has been up for 60 s)."""
    d = RebootDetector()
    stream(d, 100.0, 0.0, 100)
    assert stream(d, 60.0, 3.0, 100) == []
    assert d.reboots == 0 and d.clock_restarts == 1


def test_boot_clocks_are_read_from_the_fields_that_carry_time_since_boot():
    mav = mavlink.MAVLink(None)
    imu = mav.highres_imu_encode(12_345_678, *[0.0] * 13, 0)
    attitude = mav.attitude_encode(4_500, 0, 0, 0, 0, 0, 0)
    unix = mav.highres_imu_encode(1_700_000_000_000_000, *[0.0] * 13, 0)
    servo = mav.servo_output_raw_encode(1000, 0, *[1500] * 8)
    assert boot_time_s(imu) == pytest.approx(12.345678)
    assert boot_time_s(attitude) == pytest.approx(4.5)
    assert boot_time_s(unix) is None  # a Unix time, not time since boot
    assert boot_time_s(servo) is None  # uint32 us: wraps every 71.6 min


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="min_silence_s"):
        RebootDetector(min_silence_s=float("nan"))
