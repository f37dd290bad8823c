"""Recording tlogs (gcs.telemetry.tlog): what we write, pymavlink, MAVProxy's format and
our own reader read back exactly."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.contract.dialect import mavlink, mavutil
from gcs.logs import read_tlog
from gcs.telemetry.tlog import TlogRecorder

START_S = 1_765_000_000.0  # a wall-clock time, s since the epoch


def _vehicle_messages(n: int = 200):
    """(messages packed by a vehicle-side MAVLink object, gyro (n, 3), motors (n, 4))."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(0)
    gyro = rng.normal(0, 0.3, (n, 3))
    motors = np.rint(1500 + 40 * rng.normal(size=(n, 4)))
    out = [mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
        mavlink.MAV_STATE_ACTIVE, 3)]
    for k in range(n):
        us = 2_000_000 + 10_000 * k
        out.append(mavlink.MAVLink_highres_imu_message(
            us, 0, 0, 0, *gyro[k], 0, 0, 0, 0, 0, 0, 0, 0b111000, 0))
        out.append(mavlink.MAVLink_servo_output_raw_message(
            us, 0, *(int(v) for v in motors[k]), 0, 0, 0, 0))
    for msg in out:
        msg.pack(mav)  # as the vehicle sent them: sequence numbers, CRC
    return out, gyro, motors


def test_round_trip_through_our_reader_and_pymavlinks(tmp_path):
    messages, gyro, motors = _vehicle_messages()
    path = tmp_path / "session.tlog"
    with TlogRecorder(path) as recorder:
        for k, msg in enumerate(messages):
            recorder.record(msg, wall_time_s=START_S + 0.01 * k)
        assert recorder.stats.records == len(messages)
    log = read_tlog(path)
    assert len(log) == len(gyro)
    np.testing.assert_allclose(log.signals[:, :3], gyro, rtol=0, atol=1e-6)  # float32
    np.testing.assert_array_equal(log.signals[:, 3:], motors)
    np.testing.assert_allclose(np.diff(log.t), 0.01, atol=1e-9)  # the vehicle's clock
    # pymavlink's own tlog reader: the same packets, the same stamps
    reader = mavutil.mavlink_connection(str(path), dialect="common")
    try:
        seen = []
        while (msg := reader.recv_match()) is not None:
            seen.append((msg.get_type(), msg._timestamp))
    finally:
        reader.close()
    assert [name for name, _ in seen] == [m.get_type() for m in messages]
    np.testing.assert_allclose([stamp for _, stamp in seen],
                               START_S + 0.01 * np.arange(len(messages)), atol=1e-6)


def test_received_packets_are_recorded_byte_for_byte(tmp_path):
    """A message decoded from the wire is written as the bytes that arrived (its
    sequence number and signature included), not re-encoded."""
    messages, _, _ = _vehicle_messages(5)
    wire = b"".join(bytes(m.get_msgbuf()) for m in messages)
    station = mavlink.MAVLink(None)
    received = station.parse_buffer(wire)
    path = tmp_path / "rx.tlog"
    with TlogRecorder(path) as recorder:
        for msg in received:
            recorder.record(msg, wall_time_s=START_S)
    data = path.read_bytes()
    assert data.replace((round(START_S * 1e6)).to_bytes(8, "big"), b"") == wire


def test_data_reaches_the_disk_within_the_flush_interval(tmp_path):
    now = [START_S]
    path = tmp_path / "live.tlog"
    recorder = TlogRecorder(path, flush_interval_s=0.5, clock=lambda: now[0])
    messages, _, _ = _vehicle_messages(3)
    recorder.record(messages[0])
    now[0] += 0.6
    recorder.record(messages[1])  # the interval has passed: flushed with this one
    assert path.stat().st_size == recorder.stats.bytes_written
    recorder.close()
    recorder.record(messages[2])  # after close: ignored, not an error
    assert recorder.stats.records == 2


def test_appends_to_an_existing_log(tmp_path):
    messages, _, _ = _vehicle_messages(2)
    path = tmp_path / "two.tlog"
    for chunk in (messages[:2], messages[2:]):
        with TlogRecorder(path) as recorder:
            for msg in chunk:
                recorder.record(msg, wall_time_s=START_S)
    reader = mavutil.mavlink_connection(str(path), dialect="common")
    try:
        count = 0
        while reader.recv_match() is not None:
            count += 1
    finally:
        reader.close()
    assert count == len(messages)


class _FakeLink:
    def __init__(self) -> None:
        self.callbacks = []

    def subscribe(self, callback):
        self.callbacks.append(callback)
        return lambda: self.callbacks.remove(callback)

    def deliver(self, msg) -> None:
        for cb in list(self.callbacks):
            cb(msg)


class _Unserializable:
    def get_msgbuf(self):
        raise ValueError("not packed")


def test_attached_to_a_link_and_bad_messages_counted(tmp_path):
    messages, _, _ = _vehicle_messages(2)
    link = _FakeLink()
    with TlogRecorder(tmp_path / "attached.tlog") as recorder:
        recorder.attach(link)
        for msg in messages:
            link.deliver(msg)
        link.deliver(_Unserializable())
        recorder.detach()
        link.deliver(messages[0])  # after detaching: not recorded
        stats = recorder.stats
    assert (stats.records, stats.unserializable) == (len(messages), 1)
    assert link.callbacks == []


def test_bad_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match="directory"):
        TlogRecorder(tmp_path)
    with pytest.raises(ValueError, match="flush_interval_s"):
        TlogRecorder(tmp_path / "x.tlog", flush_interval_s=0)
