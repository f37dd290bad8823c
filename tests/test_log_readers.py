"""The binary flight-log readers: MAVLink telemetry logs (.tlog) and ArduPilot DataFlash
(.bin), through ``read_log`` and ``gcs estimate``.

The tlogs are written here, packet by packet, with pymavlink's own encoder (the
``common`` dialect, as the vehicle of docs/architecture.md §5 sends it) from a flight with
known sinusoids, so every number read back can be checked exactly (gyro to float32,
PWM and microseconds exactly). The reader is also cross-checked against pymavlink's
own tlog reader (``mavutil.mavlogfile``) and DataFlash message objects. The DataFlash
tests use the real ArduCopter log in ``tests/data`` and small logs written here in the
newer format (TimeUS, instanced IMU, FRAME_CLASS / FRAME_TYPE).
"""

from __future__ import annotations

import json
import os
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from axis_data import TRUTH, roll_record

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (docs/testing.md)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from gcs.cli import main  # noqa: E402
from gcs.logs import (  # noqa: E402
    FlightLog,
    LogFormatError,
    build_log,
    read_dataflash_log,
    read_log,
    read_tlog,
    supported_suffixes,
    write_csv_log,
)

LOG171 = Path(__file__).resolve().parent / "data" / "log171.bin"
needs_log171 = pytest.mark.skipif(not LOG171.is_file(), reason=f"{LOG171} is not here")
WALL_CLOCK_S = 1.7e9  # the tlog's own stamps: receive time, Unix seconds
LINK_DELAY_S = 0.0123


# -- a flight with known sinusoids -------------------------------------------------------
def sine_flight(n: int = 400, start_us: int = 5_000_000, seed: int = 0) -> tuple[
        np.ndarray, FlightLog]:
    """``n`` samples at ~100 Hz with jitter: p, q, r sinusoids (rad/s), u1..u4 whole
    microseconds around 1500 us. Returns the vehicle's microseconds and the log."""
    rng = np.random.default_rng(seed)
    us = start_us + np.arange(n, dtype=np.int64) * 10_000 + rng.integers(-3000, 3000, n)
    t = us * 1e-6
    rates = np.column_stack([
        0.3 * np.sin(2 * np.pi * 0.7 * t),
        -0.2 * np.cos(2 * np.pi * 1.1 * t + 0.4),
        0.1 * np.sin(2 * np.pi * 0.3 * t + 1.0) + 0.01,
    ])
    motors = np.rint(1500 + 40 * np.sin(2 * np.pi * np.outer(t, [0.5, 0.9, 1.3, 1.7])
                                        + [0.0, 1.0, 2.0, 3.0]))
    return us, build_log(t, np.column_stack([rates, motors]), source="sim")


class TlogWriter:
    """Records as MAVProxy writes them: 8-byte big-endian microsecond stamp + packet."""

    def __init__(self) -> None:
        self.data = bytearray()
        self._links: dict[tuple[int, int], mavlink2.MAVLink] = {}

    def link(self, sysid: int = 1, compid: int = 1) -> mavlink2.MAVLink:
        if (sysid, compid) not in self._links:
            self._links[(sysid, compid)] = mavlink2.MAVLink(
                None, srcSystem=sysid, srcComponent=compid)
        return self._links[(sysid, compid)]

    def add(self, msg, stamp_s: float = WALL_CLOCK_S, sysid: int = 1, compid: int = 1,
            mavlink1: bool = False) -> bytes:
        packet = msg.pack(self.link(sysid, compid), force_mavlink1=mavlink1)
        record = struct.pack(">Q", round(stamp_s * 1e6)) + packet
        self.data += record
        return record

    def write(self, path: Path) -> Path:
        path.write_bytes(bytes(self.data))
        return path


def highres(us: int, rates, fields_updated: int = 0x1FFF, imu_id: int = 0):
    p, q, r = (float(v) for v in rates)
    return mavlink2.MAVLink_highres_imu_message(
        us, 0.1, -0.2, -9.8, p, q, r, 0.2, 0.0, 0.4, 1013.0, 0.0, 12.0, 25.0,
        fields_updated, imu_id)


def servo(us: int, motors, port: int = 0):
    pwm = [int(v) for v in motors]
    return mavlink2.MAVLink_servo_output_raw_message(
        us & 0xFFFFFFFF, port, *pwm, 1100, 1200, 1300, 1400)


def param(name: str, value: float):
    return mavlink2.MAVLink_param_value_message(
        name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32, 2, 0)


def heartbeat(mav_type: int = mavlink2.MAV_TYPE_QUADROTOR):
    return mavlink2.MAVLink_heartbeat_message(
        mav_type, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3)


def write_flight(
    writer: TlogWriter,
    us: np.ndarray,
    log: FlightLog,
    *,
    servo_every: int = 2,
    servo_first: int = 3,
    params: dict[str, float] | None = None,
    extras: bool = True,
) -> None:
    """The vehicle's stream: per tick HIGHRES_IMU then (every ``servo_every`` ticks from
    ``servo_first``) SERVO_OUTPUT_RAW with the same time_usec, plus ATTITUDE, estimates
    (NAMED_VALUE_FLOAT), a 1 Hz HEARTBEAT and a ground station's HEARTBEAT."""
    for name, value in (params or {}).items():
        writer.add(param(name, value), WALL_CLOCK_S)
    for i, (u, row) in enumerate(zip(us.tolist(), log.signals, strict=True)):
        stamp = WALL_CLOCK_S + u * 1e-6 + LINK_DELAY_S
        if extras and i % 100 == 0:
            writer.add(heartbeat(), stamp)
            writer.add(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
                stamp, sysid=255, compid=190)
        writer.add(highres(u, row[:3]), stamp)
        if i >= servo_first and (i - servo_first) % servo_every == 0:
            writer.add(servo(u, row[3:]), stamp)
        if extras:
            writer.add(mavlink2.MAVLink_attitude_message(u // 1000, 0.01, 0.02, 0.03,
                                                         *row[:3]), stamp)
            writer.add(mavlink2.MAVLink_named_value_float_message(u // 1000, b"Br", -0.095),
                       stamp)


def expected_pairing(log: FlightLog, servo_every: int = 2, servo_first: int = 3):
    """Rate sample i holds the motors of the latest servo tick j <= i (same instant pairs)."""
    keep = np.arange(len(log)) >= servo_first
    held_tick = servo_first + (np.arange(len(log)) - servo_first) // servo_every * servo_every
    rates = log.signals[:, :3].astype(np.float32).astype(np.float64)  # HIGHRES is float32
    signals = np.column_stack([rates, log.signals[held_tick, 3:]])
    return log.t[keep], signals[keep]


# -- tlog --------------------------------------------------------------------------------
def test_registered_for_tlog_and_bin():
    assert {".tlog", ".bin", ".csv"} <= set(supported_suffixes())


def test_tlog_round_trip_is_exact(tmp_path):
    us, log = sine_flight()
    writer = TlogWriter()
    write_flight(writer, us, log, params={"FRAME_CLASS": 1, "FRAME_TYPE": 1})
    back = read_log(writer.write(tmp_path / "flight.tlog"))

    t, signals = expected_pairing(log)
    np.testing.assert_array_equal(back.t, t)  # the vehicle's time_usec, not the tlog stamp
    np.testing.assert_array_equal(back.signals, signals)
    assert back.frame == "x" and back.source == str(tmp_path / "flight.tlog")
    assert back.rejected_rows == 3  # the rate samples before the first motor command
    text = " | ".join(back.notes)
    assert "dropped 3 rows of HIGHRES_IMU before the first SERVO_OUTPUT_RAW" in text
    assert "frame x from parameter FRAME_TYPE = 1" in text
    assert "skipped" not in text  # every byte was MAVLink
    # The ground station's HEARTBEAT does not make the vehicle "not a quadrotor".
    assert "HEARTBEAT" not in text


def test_tlog_agrees_with_pymavlinks_own_reader(tmp_path):
    """An independent path: pymavlink's mavlogfile, and the pairing done by hand."""
    us, log = sine_flight(n=300, seed=4)
    writer = TlogWriter()
    write_flight(writer, us, log, servo_every=3, servo_first=1)
    path = writer.write(tmp_path / "x.tlog")
    conn = mavutil.mavlogfile(str(path), notimestamps=False)
    imu, pwm = [], []
    try:
        while (msg := conn.recv_msg()) is not None:
            if msg.get_type() == "HIGHRES_IMU":
                imu.append((msg.time_usec, msg.xgyro, msg.ygyro, msg.zgyro))
            elif msg.get_type() == "SERVO_OUTPUT_RAW":
                pwm.append((msg.time_usec, msg.servo1_raw, msg.servo2_raw, msg.servo3_raw,
                            msg.servo4_raw))
    finally:
        conn.close()
    rows = []
    for time_usec, *rates in imu:
        before = [p for p in pwm if p[0] <= time_usec]
        if before:
            rows.append([time_usec * 1e-6, *rates, *max(before, key=lambda p: p[0])[1:]])
    rows = np.array(rows)
    back = read_tlog(path)
    np.testing.assert_array_equal(back.t, rows[:, 0])
    np.testing.assert_array_equal(back.signals, rows[:, 1:])
    assert back.frame is None and len(back) == len(log) - 1


def test_garbage_between_and_inside_packets_is_skipped_and_counted(tmp_path):
    us, log = sine_flight(n=300, seed=1)
    clean, dirty = TlogWriter(), TlogWriter()
    write_flight(clean, us, log, extras=False)
    write_flight(dirty, us, log, extras=False)
    records = []  # split the dirty stream back into its records
    data = bytes(dirty.data)
    pos = 0
    while pos < len(data):
        length = 8 + data[pos + 9] + 12  # MAVLink 2, unsigned
        records.append(data[pos:pos + length])
        pos += length
    rng = np.random.default_rng(7)
    garbage = [
        rng.integers(0, 256, 300, dtype=np.uint8).tobytes(),
        b"\xfd\xfe" * 40 + b"\xfd\x25\x00\x00\x07\x01\x01\x69\x00\x00",  # false starts
        records[50][:20],  # a truncated record (a packet cut short)
        bytes(64),
    ]
    out = bytearray()
    broken = 120  # a record whose packet gets a flipped payload byte: its CRC fails
    for i, record in enumerate(records):
        if i in (40, 41, 200, 260):
            out += garbage[[40, 41, 200, 260].index(i)]
        if i == broken:
            record = bytearray(record)
            record[20] ^= 0x55
            assert records[i][8 + 7] == mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU
        out += record
    path = tmp_path / "dirty.tlog"
    path.write_bytes(bytes(out))

    back = read_log(path)  # no exception
    reference = read_log(clean.write(tmp_path / "clean.tlog"))
    # Exactly the broken packet's sample is missing; everything else is intact.
    broken_tick = sum(1 for r in records[:broken] if r[8 + 7] == 105)
    expected = np.delete(np.arange(len(log)), broken_tick)[3:] - 3
    np.testing.assert_array_equal(back.t, reference.t[expected])
    np.testing.assert_array_equal(back.signals, reference.signals[expected])
    skipped = sum(len(g) for g in garbage) + len(records[broken])
    assert f"skipped {skipped} bytes that are not valid MAVLink" in " | ".join(back.notes)


def test_truncated_last_record_is_counted(tmp_path):
    us, log = sine_flight(n=50)
    writer = TlogWriter()
    write_flight(writer, us, log, extras=False)
    path = tmp_path / "cut.tlog"
    path.write_bytes(bytes(writer.data[:-7]))  # cuts the last SERVO_OUTPUT_RAW short
    back = read_log(path)
    assert len(back) == len(log) - 3  # less the 3 before the first motor command
    np.testing.assert_array_equal(back.signals[-1, 3:], log.signals[-3, 3:])  # held
    last = len(struct.pack(">Q", 0) + servo(0, (1500,) * 4).pack(mavlink2.MAVLink(None)))
    assert f"skipped {last - 7} bytes that are not valid MAVLink (1 stretch)" in back.notes


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "the file is empty"),
        (b"this is not a telemetry log\n" * 40, "no MAVLink messages"),
        (bytes(range(256)) * 20, "no MAVLink messages"),
    ],
    ids=["empty", "text", "binary"],
)
def test_non_mavlink_files_are_clear_errors(tmp_path, content, message):
    path = tmp_path / "x.tlog"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match=message) as err:
        read_log(path)
    assert str(path) in str(err.value)


def test_missing_rates_or_motors_are_named(tmp_path):
    writer = TlogWriter()
    for i in range(5):
        writer.add(heartbeat(), WALL_CLOCK_S + i)
    with pytest.raises(LogFormatError, match="no body rates: none of HIGHRES_IMU, SCALED_IMU"):
        read_log(writer.write(tmp_path / "hb.tlog"))
    writer.add(highres(1000, (0.0, 0.0, 0.0)))
    writer.add(servo(1000, (1500,) * 4, port=1))  # servos 9-16: not the motors
    with pytest.raises(LogFormatError, match=r"no motor commands: no SERVO_OUTPUT_RAW \(port 0"):
        read_log(writer.write(tmp_path / "no_servo.tlog"))
    writer = TlogWriter()
    writer.add(servo(1000, (1500,) * 4))
    writer.add(highres(999, (0.0, 0.0, 0.0)))  # only a rate sample before any command
    with pytest.raises(LogFormatError, match="no usable samples"):
        read_log(writer.write(tmp_path / "early.tlog"))


def test_mavlink1_raw_imu_in_mrad_per_s(tmp_path):
    """An ArduPilot-like stream: RAW_IMU (mrad/s) in MAVLink 1 packets, SERVO_OUTPUT_RAW."""
    writer = TlogWriter()
    rates_mrad = np.array([[120, -340, 5], [-7, 0, 32767], [-32768, 1, 2]])
    for i, rates in enumerate(rates_mrad):
        us = 10_000_000 + 20_000 * i
        writer.add(servo(us, (1500 + i, 1510, 1520, 1530)), mavlink1=True)
        writer.add(mavlink2.MAVLink_raw_imu_message(us, 0, 0, -1000, *rates.tolist(), 0, 0, 0),
                   mavlink1=True)
    back = read_log(writer.write(tmp_path / "apm.tlog"))
    assert writer.data[8] == 0xFE  # MAVLink 1
    np.testing.assert_array_equal(back.signals[:, :3], rates_mrad * 1e-3)  # to rad/s
    np.testing.assert_array_equal(back.signals[:, 3], [1500, 1501, 1502])
    np.testing.assert_array_equal(back.t, [10.0, 10.02, 10.04])
    assert back.rejected_rows == 0


def test_scaled_imu_is_preferred_to_raw_imu(tmp_path):
    writer = TlogWriter()
    for i in range(4):
        writer.add(servo(1_000_000 + 10_000 * i, (1500,) * 4))
        writer.add(mavlink2.MAVLink_raw_imu_message(1_000_000 + 10_000 * i, 0, 0, 0,
                                                    999, 999, 999, 0, 0, 0))
        writer.add(mavlink2.MAVLink_scaled_imu_message(1000 + 10 * i, 0, 0, 0, 100, 200, -300,
                                                       0, 0, 0))
    back = read_log(writer.write(tmp_path / "s.tlog"))
    np.testing.assert_array_equal(back.signals[:, :3], np.tile([0.1, 0.2, -0.3], (4, 1)))
    np.testing.assert_allclose(back.t, [1.0, 1.01, 1.02, 1.03], rtol=0, atol=1e-12)


def test_servo_time_wrap_around_is_undone(tmp_path):
    """SERVO_OUTPUT_RAW.time_usec is 32 bits: it wraps every 71.6 min of uptime while
    HIGHRES_IMU.time_usec (64 bits) does not. Pairing must still be right."""
    for start_us in (2**32 - 1_500_000, 3 * 2**32 + 123_456):
        us, log = sine_flight(n=300, start_us=start_us, seed=2)
        writer = TlogWriter()
        write_flight(writer, us, log, extras=False)
        back = read_log(writer.write(tmp_path / "wrap.tlog"))
        t, signals = expected_pairing(log)
        np.testing.assert_array_equal(back.t, t)
        np.testing.assert_array_equal(back.signals, signals)
        assert not any("receive times" in n for n in back.notes)


def test_missing_vehicle_times_fall_back_to_the_tlog_stamps(tmp_path):
    writer = TlogWriter()
    stamps = WALL_CLOCK_S + np.array([0.0, 0.011, 0.019, 0.032])
    for i, stamp in enumerate(stamps):
        writer.add(servo(0, (1500 + i,) * 4), stamp)
        writer.add(highres(0, (0.1 * i, 0, 0)), stamp)
    back = read_log(writer.write(tmp_path / "t0.tlog"))
    np.testing.assert_allclose(back.t, stamps, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(back.signals[:, 3], [1500, 1501, 1502, 1503])
    assert any("used the tlog's receive times" in n for n in back.notes)


def test_only_the_vehicles_primary_imu_is_used(tmp_path):
    us, log = sine_flight(n=120)
    writer = TlogWriter()
    write_flight(writer, us, log, extras=False)
    for u in us[::2].tolist():
        writer.add(highres(u, (5.0, 5.0, 5.0), imu_id=1))  # a second IMU of the vehicle
    for u in us[::4].tolist():
        writer.add(highres(u, (7.0, 7.0, 7.0)), sysid=2)  # another vehicle, less often
        writer.add(servo(u, (1900,) * 4), sysid=2)
    writer.add(highres(int(us[-1]) + 5, (0.0, 0.0, 0.0), fields_updated=0b111))  # no gyro
    back = read_log(writer.write(tmp_path / "multi.tlog"))
    t, signals = expected_pairing(log)
    np.testing.assert_array_equal(back.t, t)
    np.testing.assert_array_equal(back.signals, signals)
    text = " | ".join(back.notes)
    assert "HIGHRES_IMU from 2 sources; used system 1 component 1" in text
    assert "ignored HIGHRES_IMU of IMU id(s) 1 (used the primary, id 0)" in text
    assert "fields_updated does not include the gyro" in text


def test_signed_mavlink2_packets_are_read(tmp_path):
    us, log = sine_flight(n=40)
    writer = TlogWriter()
    link = writer.link()
    link.signing.secret_key = bytes(range(32))
    link.signing.sign_outgoing = True
    link.signing.timestamp = 1
    write_flight(writer, us, log, extras=False)
    assert writer.data[8 + 2] & mavlink2.MAVLINK_IFLAG_SIGNED
    back = read_log(writer.write(tmp_path / "signed.tlog"))
    t, signals = expected_pairing(log)
    np.testing.assert_array_equal(back.signals, signals)
    assert not any("skipped" in n for n in back.notes)


@pytest.mark.parametrize(
    "params, given, frame, note",
    [
        ({}, None, None, None),
        ({}, "plus", "plus", None),
        ({"FRAME_CLASS": 1, "FRAME_TYPE": 0}, None, "plus", "FRAME_TYPE = 0"),
        ({"FRAME": 1}, None, "x", "FRAME = 1"),
        ({"FRAME": 1}, "plus", "x", "the frame given (plus) is not used"),
        ({"FRAME_CLASS": 2, "FRAME_TYPE": 1}, None, None, "(hexa) is not a quadrotor"),
        ({"FRAME_CLASS": 1, "FRAME_TYPE": 12}, None, None, "(BetaFlight X) is neither"),
        ({"FRAME_CLASS": 1}, None, None, "no FRAME_TYPE"),
    ],
)
def test_frame_from_ardupilot_parameters(tmp_path, params, given, frame, note):
    us, log = sine_flight(n=20)
    writer = TlogWriter()
    write_flight(writer, us, log, params=params, extras=False)
    back = read_log(writer.write(tmp_path / "f.tlog"), frame=given)
    assert back.frame == frame
    if note:
        assert any(note in n for n in back.notes), back.notes


def test_a_vehicle_that_is_not_a_quadrotor_is_noted(tmp_path):
    us, log = sine_flight(n=20)
    writer = TlogWriter()
    writer.add(heartbeat(mavlink2.MAV_TYPE_HEXAROTOR))
    write_flight(writer, us, log, extras=False)
    back = read_log(writer.write(tmp_path / "hexa.tlog"))
    assert any("MAV_TYPE_HEXAROTOR, not MAV_TYPE_QUADROTOR" in n for n in back.notes)


def test_a_long_full_stream_tlog_is_read_whole(tmp_path):
    """A figure, not a timed test: 60 s at 100 Hz with the full stream (~4 packets a tick)."""
    us, log = sine_flight(n=6000, seed=5)
    writer = TlogWriter()
    write_flight(writer, us, log, servo_every=1, servo_first=0)
    path = writer.write(tmp_path / "long.tlog")
    start = time.perf_counter()
    back = read_log(path)
    elapsed = time.perf_counter() - start
    packets = 4 * len(log)
    print(f"\n{path.stat().st_size / 1e6:.1f} MB tlog, {packets} packets: {elapsed:.3f} s "
          f"({packets / elapsed:,.0f} packets/s)")
    assert len(back) == len(log)


# -- DataFlash ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def log171() -> FlightLog:
    start = time.perf_counter()
    log = read_log(LOG171)
    print(f"\nread {LOG171.name}: {time.perf_counter() - start:.3f} s, {len(log)} samples")
    return log


@needs_log171
def test_log171_reads_end_to_end(log171):
    assert log171.frame == "x"
    assert log171.duration_s == pytest.approx(243.0, abs=1.0)
    rate_hz = 49.0
    assert abs(len(log171) - rate_hz * log171.duration_s) < 0.02 * len(log171)
    rates, pwm = log171.signals[:, :3], log171.signals[:, 3:]
    assert np.all(np.isfinite(rates)) and np.all(np.abs(rates) <= 35.0)
    # Mostly calm flight (a tumble at the very end saturates the gyro, ~35 rad/s).
    assert np.all(np.median(np.abs(rates), axis=0) < 0.2)
    assert np.percentile(np.abs(rates), 99) < 2.0
    assert pwm.min() >= 1000 and pwm.max() <= 2000
    assert np.all(pwm[:100] == 1000) and np.any(pwm > 1500)  # idle on the ground, then flying
    assert np.median(np.diff(log171.t)) == pytest.approx(0.02, abs=1e-6)  # TimeMS, ms steps
    text = " | ".join(log171.notes)
    assert "IMU2, IMU3 not used" in text and "frame x from PARM FRAME = 1" in text
    assert log171.rejected_rows <= 5


@needs_log171
def test_log171_agrees_with_pymavlinks_message_objects(log171):
    """The vectorized unpacking against pymavlink's DFMessage, and the hold by hand."""
    reader = mavutil.mavlink_connection(str(LOG171))
    imu, rcou = [], []
    try:
        while (msg := reader.recv_match(type=["IMU", "RCOU"])) is not None:
            if msg.get_type() == "IMU":
                imu.append((msg.TimeMS, msg.GyrX, msg.GyrY, msg.GyrZ))
            else:
                rcou.append((msg.TimeMS, msg.Ch1, msg.Ch2, msg.Ch3, msg.Ch4))
    finally:
        reader.close()
    rcou.sort(key=lambda m: m[0])
    times = [m[0] for m in rcou]
    rows, j = [], -1
    for time_ms, *gyro in sorted(imu, key=lambda m: m[0]):
        while j + 1 < len(rcou) and times[j + 1] <= time_ms:
            j += 1
        if j >= 0:
            rows.append([time_ms * 1e-3, *gyro, *rcou[j][1:]])
    expected = build_log(np.array(rows)[:, 0], np.array(rows)[:, 1:], source="pymavlink")
    np.testing.assert_array_equal(log171.t, expected.t)
    np.testing.assert_array_equal(log171.signals, expected.signals)


@needs_log171
def test_log171_with_corrupt_bytes_is_read(tmp_path, capfd, log171):
    data = LOG171.read_bytes()
    cut = len(data) // 2
    garbage = np.random.default_rng(3).integers(0, 256, 777, dtype=np.uint8).tobytes()
    path = tmp_path / "corrupt.BIN"
    path.write_bytes(data[:cut] + garbage + data[cut:])
    back = read_log(path)
    assert back.frame == "x"
    assert abs(len(back) - len(log171)) <= 2  # at most the message cut in two
    assert any("bytes that are not DataFlash messages" in n for n in back.notes)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # nothing printed per skipped byte


@needs_log171
def test_log171_an_undefined_message_type_costs_only_that_message(tmp_path, log171):
    """A flipped type byte makes a header of an undefined message type (pymavlink's own
    index stops reading there); the reader skips that message and reads on."""
    reader = mavutil.mavlink_connection(str(LOG171))
    try:
        imu_type = reader.name_to_id["IMU"]
        offset = reader.offsets[imu_type][5000]
        assert 0xF0 not in reader.formats
    finally:
        reader.close()
    data = bytearray(LOG171.read_bytes())
    time_ms = struct.unpack_from("<I", data, offset + 3)[0]
    data[offset + 2] = 0xF0
    path = tmp_path / "flipped.bin"
    path.write_bytes(bytes(data))
    back = read_log(path)
    lost = np.flatnonzero(log171.t == time_ms * 1e-3)
    assert lost.size == 1
    np.testing.assert_array_equal(back.t, np.delete(log171.t, lost))
    np.testing.assert_array_equal(back.signals, np.delete(log171.signals, lost, axis=0))
    assert "skipped 43 bytes that are not DataFlash messages (1 stretch)" in back.notes


def test_non_dataflash_files_are_clear_errors(tmp_path, capfd):
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="the file is empty"):
        read_log(empty)
    noise = tmp_path / "noise.bin"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(LogFormatError, match="not an ArduPilot DataFlash log"):
        read_log(noise)
    us, log = sine_flight(n=20)
    writer = TlogWriter()
    write_flight(writer, us, log)
    misnamed = writer.write(tmp_path / "telemetry.bin")  # a tlog under the wrong name
    with pytest.raises(LogFormatError, match="no FMT message"):
        read_log(misnamed)
    # DataFlash, but no gyro: FMT and PARM only, then noise.
    parm_only = tmp_path / "parm.bin"
    parm_only.write_bytes(df_format(64, "PARM", "QNf", "TimeUS,Name,Value")
                          + df_record(64, "Q16sf", 0, b"FRAME", 1.0) + noise.read_bytes())
    with pytest.raises(LogFormatError, match="no IMU messages"):
        read_log(parm_only)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # nothing printed: it is all in the error


# A small DataFlash writer for the newer format (ArduCopter 3.5+ / 4.x).
def df_record(type_id: int, struct_fmt: str, *values) -> bytes:
    return b"\xa3\x95" + bytes((type_id,)) + struct.pack("<" + struct_fmt, *values)


DF_CODES = {"Q": "Q", "B": "B", "f": "f", "H": "H", "I": "I", "n": "4s", "N": "16s",
            "Z": "64s"}


def df_format(type_id: int, name: str, chars: str, columns: str) -> bytes:
    length = 3 + struct.calcsize("<" + "".join(DF_CODES[c] for c in chars))
    return df_record(0x80, "BB4s16s64s", type_id, length, name.encode(), chars.encode(),
                     columns.encode())


def test_newer_dataflash_format(tmp_path):
    """TimeUS, every IMU in one instanced message (I), RCOU C1..C6, PARM with
    FRAME_CLASS / FRAME_TYPE; IMU at 400 Hz, RCOU at 100 Hz."""
    out = bytearray(df_format(0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
    out += df_format(64, "PARM", "QNf", "TimeUS,Name,Value")
    out += df_format(65, "IMU", "QBfff", "TimeUS,I,GyrX,GyrY,GyrZ")
    out += df_format(66, "RCOU", "QHHHHHH", "TimeUS,C1,C2,C3,C4,C5,C6")
    for name, value in (("FRAME_CLASS", 1.0), ("FRAME_TYPE", 0.0), ("ATC_RAT_RLL_P", 0.135)):
        out += df_record(64, "Q16sf", 1000, name.encode(), value)
    start_us = 123_456_789
    n = 400
    gyro = np.float32(np.sin(np.arange(n)[:, None] * [0.01, 0.02, 0.03]))
    pwm = {}
    for i in range(n):
        us = start_us + 2500 * i
        if i % 4 == 1:  # RCOU at 100 Hz, first one after the first IMU sample
            pwm[us] = (1400 + i, 1500, 1600, 1700 - i)
            out += df_record(66, "QHHHHHH", us, *pwm[us], 1000, 1000)
        out += df_record(65, "QBfff", us, 0, *gyro[i].tolist())
        out += df_record(65, "QBfff", us, 1, 9.0, 9.0, 9.0)  # the second IMU
    path = tmp_path / "00000042.BIN"
    path.write_bytes(bytes(out))
    back = read_dataflash_log(path)

    assert back.frame == "plus"
    assert len(back) == n - 1 and back.rejected_rows == 1
    np.testing.assert_array_equal(back.t, (start_us + 2500 * np.arange(1, n)) * 1e-6)
    np.testing.assert_array_equal(back.signals[:, :3], gyro[1:].astype(np.float64))
    held = np.array([pwm[start_us + 2500 * (1 + (i - 1) // 4 * 4)] for i in range(1, n)])
    # ArduCopter's plus motors 1 right, 2 left, 3 front, 4 rear are the paper's P2, P4,
    # P3, P1: u1..u4 are C4, C1, C3, C2
    np.testing.assert_array_equal(back.signals[:, 3:], held[:, [3, 0, 2, 1]])
    text = " | ".join(back.notes)
    assert "used IMU instance 0 only" in text
    assert "frame plus from PARM FRAME_TYPE = 0" in text
    assert "dropped 1 row of IMU before the first RCOU" in text


def test_a_format_redefined_mid_log_reads_both_layouts(tmp_path):
    out = bytearray(df_format(65, "IMU", "Qfff", "TimeUS,GyrX,GyrY,GyrZ"))
    out += df_format(66, "RCOU", "QHHHH", "TimeUS,C1,C2,C3,C4")
    for i in range(10):
        if i == 5:  # a new layout for RCOU: two more channels, a longer message
            out += df_format(66, "RCOU", "QHHHHHH", "TimeUS,C1,C2,C3,C4,C5,C6")
        us = 1_000_000 + 10_000 * i
        extra = (1000, 1000) if i >= 5 else ()
        out += df_record(66, "QHHHH" + "H" * len(extra), us, 1500 + i, 1600, 1700, 1800,
                         *extra)
        out += df_record(65, "Qfff", us, 0.5 * i, 0.0, 0.0)
    path = tmp_path / "redefined.bin"
    path.write_bytes(bytes(out))
    back = read_log(path)
    np.testing.assert_array_equal(back.signals[:, 3], 1500 + np.arange(10))
    np.testing.assert_array_equal(back.signals[:, 0], 0.5 * np.arange(10))
    assert back.frame is None and back.notes == ()


# -- gcs estimate on the real log --------------------------------------------------------
@needs_log171
def test_gcs_estimate_on_log171_reports_low_confidence(capsys):
    """Unexcited real flight: the run completes, says where the frame came from, and no
    axis is trusted: the log holds no record of an excitation and its pilot inputs stand
    too little above the feedback, so every axis is "not excited" (or, where a stretch
    qualified, its model explains too little of the held-out data); told it was excited
    anyway (--excited), no motor effectiveness is claimed to a tight bound (unexcited,
    unexplained, or wide sigmas)."""
    assert main(["estimate", str(LOG171), "--json"]) == 0
    plain = json.loads(capsys.readouterr()[0])
    assert not plain["all_usable"]
    for axis, result in plain["axes"].items():
        assert not result["trusted"], axis
        assert result["verdict"] in ("not excited", "unexcited/collinear", "warming up",
                                     "model does not explain")
        if result["verdict"] == "model does not explain":
            assert "explained on held-out data" in result["warning"]
    assert any("no record of an excitation" in n for n in plain["notes"])
    code = main(["estimate", str(LOG171), "--json", "--excited"])
    out, err = capsys.readouterr()
    assert code == 0, err
    doc = json.loads(out)
    assert doc["log"]["frame"] == "x" and doc["settings"]["frame_from"] == "log"
    assert doc["log"]["samples"] > 11_000
    assert doc["settings"]["sample_period_s"] == pytest.approx(0.02, abs=1e-6)
    assert doc["estimates_published"] > 10_000
    lines = []
    for axis, result in doc["axes"].items():
        params = result["parameters"]
        motor = {k: v for k, v in params.items() if k[-1].isdigit()}
        assert len(motor) == 4  # X frame: every motor in every axis
        if result["status"] != "ok":
            assert all(p["sigma"] is None for p in params.values())
            assert result["warning"] and "do not trust" in result["warning"]
        else:
            # Not a tight estimate: every motor's 2-sigma band is wide against its value
            # (in the simulated, excited tests it is about 2 % of the value).
            for name, p in motor.items():
                assert p["sigma"] is not None and np.isfinite(p["sigma"])
                assert 2 * p["sigma"] > 0.25 * abs(p["value"]), (axis, name, p)
            # ... and the report says so, term by term
            assert set(motor) <= set(result["poorly_determined"]), result["poorly_determined"]
            # and the model leaves most of the angular acceleration unexplained
            assert result["fit_error"] > 1.0
        lines.append(f"{axis}: {result['status']}, condition {result['condition']}, fit error "
                     f"{result['fit_error']}, " + ", ".join(
                         f"{k} {v['value']:.4g} ± {2 * (v['sigma'] or np.inf):.2g}"
                         for k, v in motor.items()))
    # The text report says what was read.
    assert main(["estimate", str(LOG171), "--axes", "roll", "--excited"]) == 0
    text, _ = capsys.readouterr()
    assert "frame x (log)" in text and "note: frame x from PARM FRAME = 1" in text
    # the pilot's inputs in roll qualify as a stretch, but the model explains too little
    # of what it did not see (else: the terms poorly determined)
    assert ("model does not explain" in text and "explained on held-out data" in text
            or "note: poorly determined (" in text and "Br1 ±" in text)
    assert "NOT trustworthy: roll" in text
    print("\n" + "\n".join(lines))  # the figures, shown if the test fails


def test_gcs_estimate_reads_a_tlog_as_it_reads_the_same_csv(capsys, tmp_path):
    """The simulated, excited roll axis (tests/axis_data.py) as the vehicle would stream
    it (float32 gyro, whole-microsecond PWM and times): the tlog and a CSV of the same
    samples give the same log and the same estimates, close to the truth."""
    rec = roll_record(seed=3, duration_s=30.0)
    us = np.rint(rec.t * 1e6).astype(np.int64)
    rates = rec.signals[:, :3].astype(np.float32).astype(np.float64)
    quantized = build_log(us * 1e-6, np.column_stack([rates, np.rint(rec.signals[:, 3:])]),
                          source="sim")
    writer = TlogWriter()
    write_flight(writer, us, quantized, servo_every=1, servo_first=0)
    tlog = writer.write(tmp_path / "roll.tlog")
    csv_path = write_csv_log(quantized, tmp_path / "roll.csv")
    np.testing.assert_array_equal(read_log(tlog).signals, quantized.signals)

    docs = []
    for path in (tlog, csv_path):
        assert main(["estimate", str(path), "--axes", "roll", "--motor-delay", "0.005",
                     "--json", "--excited"]) == 0
        docs.append(json.loads(capsys.readouterr().out))
    assert docs[0]["axes"] == docs[1]["axes"]
    roll = docs[0]["axes"]["roll"]
    assert roll["status"] == "ok"
    for name in ("Br", "Cr"):
        assert roll["parameters"][name]["value"] == pytest.approx(TRUTH[name], rel=0.03)
