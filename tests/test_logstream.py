"""Flight logs streamed as their autopilot streams them (``gcs.telemetry.logstream``),
checked against the offline readers (two paths over the same log) and through real
pymavlink encoding and decoding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.contract import parameters as P
from gcs.contract.dialect import mavlink
from gcs.logs import LogFormatError, read_dataflash_log
from gcs.telemetry.logstream import _ardupilot_version, open_log_stream

LOG171 = Path(__file__).resolve().parent / "data" / "log171.bin"
PX4_LOG = Path(__file__).resolve().parent / "data" / "px4_sitl_flight.ulg"
needs_log171 = pytest.mark.skipif(not LOG171.exists(), reason=f"{LOG171} is not here")


def _decoded(stream, kind: str):
    """Every message of ``kind``, packed and parsed back as a station would."""
    sender, parser = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 255, 190)
    out = []
    for i in range(len(stream)):
        msg = stream.encode(sender, i)
        if msg.get_type() == kind:
            out.append(parser.parse_char(msg.pack(sender)))
    return out


@needs_log171
def test_an_ardupilot_log_streams_what_the_reader_reads():
    stream = open_log_stream(LOG171)
    flight = read_dataflash_log(LOG171)  # u1..u4 in our X order: ArduCopter's 1..4
    imu = _decoded(stream, "RAW_IMU")
    servo = _decoded(stream, "SERVO_OUTPUT_RAW")
    assert len(imu) == 11916 and len(servo) == 11916
    t_us = np.array([m.time_usec for m in imu])
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in imu]) * 1e-3
    # the reader keeps the rate samples that have a motor command: the same times
    flight_us = np.round(flight.t * 1e6).astype(np.int64)
    at = np.searchsorted(t_us, flight_us)
    np.testing.assert_array_equal(t_us[at], flight_us)
    np.testing.assert_allclose(gyro[at], flight.signals[:, :3], atol=0.5e-3)  # int16 mrad/s
    servo_us = np.array([m.time_usec for m in servo])  # < 2**32 us: no wrap in 254 s
    motors = np.array([[m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw]
                       for m in servo], dtype=float)
    held = np.searchsorted(servo_us, flight_us, side="right") - 1
    np.testing.assert_array_equal(motors[held], flight.signals[:, 3:])
    beats = _decoded(stream, "HEARTBEAT")
    assert {(b.type, b.autopilot) for b in beats} == {
        (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)}
    assert len(beats) == pytest.approx(stream.t_s[-1] - stream.t_s[0], abs=1.5)
    from gcs.contract.dialect import mode_name

    modes = [mode_name(b) for b in beats]  # MODE: 5 (LOITER) at 11.5 s, 1 (ACRO) at 217 s
    assert modes[0] == "LOITER" and modes[-1] == "ACRO" and modes.count("ACRO") == 37
    params = dict((n, v) for n, v, _ in stream.params)
    assert params["FRAME"] == 1.0 and len(params) == 491
    assert stream.flight_sw_version == 3 << 24 | 3 << 16  # V3.3-dev: 3.3.0, type dev (0)


def test_a_px4_log_streams_its_parameters_as_px4_packs_them():
    stream = open_log_stream(PX4_LOG)
    kinds = {}
    for m in (stream.encoders[k] for k in stream.kinds):
        kinds[m.__name__] = kinds.get(m.__name__, 0) + 1
    assert kinds == {"heartbeat": 32, "highres_imu": 7783, "actuator_status": 313,
                     "attitude": 622}
    types = {n: k for n, _, k in stream.params}
    values = {n: v for n, v, _ in stream.params}
    assert types["SYS_FAILURE_EN"] == mavlink.MAV_PARAM_TYPE_INT32 and values[
        "SYS_FAILURE_EN"] == 1
    assert types["CA_ROTOR0_KM"] == mavlink.MAV_PARAM_TYPE_REAL32
    # on the wire an INT32 travels bytewise (PX4): 1 is not 1.0 there
    wire = P.encode_value(1, mavlink.MAV_PARAM_TYPE_INT32, stream.bytewise)
    assert stream.bytewise and wire != 1.0
    assert P.decode_value(wire, mavlink.MAV_PARAM_TYPE_INT32, True) == 1
    imu = _decoded(stream, "HIGHRES_IMU")
    assert all(m.fields_updated & 0b111000 == 0b111000 and m.id == 0 for m in imu[:50])
    status = _decoded(stream, "ACTUATOR_OUTPUT_STATUS")
    flying = [m for m in status if min(m.actuator[:4]) > 1300]
    assert flying and all(1300 < v < 1700 for m in flying for v in m.actuator[:4])


def test_windows_versions_and_bad_logs(tmp_path):
    stream = open_log_stream(PX4_LOG, start_s=10.0, end_s=12.0)
    assert stream.t_s[-1] - stream.t_s[0] == pytest.approx(2.0, abs=0.01)
    with pytest.raises(LogFormatError, match="no messages between"):
        open_log_stream(PX4_LOG, start_s=100.0)
    other = tmp_path / "flight.csv"
    other.write_text("t,p\n")
    with pytest.raises(LogFormatError, match="not a .bin or .ulg"):
        open_log_stream(other)
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a ulog" * 10)
    with pytest.raises(LogFormatError, match="PX4 ULog"):
        open_log_stream(junk)
    assert _ardupilot_version(["ArduCopter V4.5.1 (1a2b3c4d)"]) == (4 << 24 | 5 << 16
                                                                     | 1 << 8 | 255)
    assert _ardupilot_version(["ArduCopter V4.6.0-beta2"]) == 4 << 24 | 6 << 16 | 128
    assert _ardupilot_version(["PX4: 60133536 NuttX: 1e53bc3d"]) == 0
