"""A third-party autopilot's flight log streamed as that autopilot streams it live, so
the station can be run on a real flight (``gcs replay LOG.bin`` / ``LOG.ulg``).

The log's messages are re-encoded as the autopilot's MAVLink (``gcs.contract.
autopilots``), as system 1, component 1, at their logged times:

- ArduPilot DataFlash (``.bin``, ``gcs.logs.dataflash``): HEARTBEAT (MAV_TYPE_QUADROTOR,
  MAV_AUTOPILOT_ARDUPILOTMEGA) once a second of the log; RAW_IMU from the primary IMU
  (IMU, instance 0: GyrX..Z as int16 mrad/s, ``time_usec`` = TimeUS), SERVO_OUTPUT_RAW
  from RCOU (channels 1..16, port 0, ``time_usec`` modulo 2**32), ATTITUDE from ATT
  (degrees to rad, the body rates held from the latest IMU sample); PARAM_VALUE for
  every PARM (REAL32: a DataFlash log keeps no parameter types); AUTOPILOT_VERSION
  with the version the log's MSG text names (``ArduCopter V3.3-dev``); the HEARTBEAT in
  the mode MODE says and armed as ARM (or timed EV events) say.
- PX4 ULog (``.ulg``, pyulog): HEARTBEAT (MAV_AUTOPILOT_PX4, MAV_TYPE from the
  MAV_TYPE parameter); HIGHRES_IMU from sensor_combined (gyro_rad, accelerometer_m_s2,
  ``fields_updated`` for those six), ACTUATOR_OUTPUT_STATUS from actuator_outputs
  instance 0 (its outputs, ``active`` = the first ``noutputs``), ATTITUDE from
  vehicle_attitude (quaternion to Euler angles, rates held from sensor_combined);
  PARAM_VALUE for every initial parameter (integers as INT32, packed bytewise as PX4
  does); AUTOPILOT_VERSION from the log's ``ver_sw_release``; the HEARTBEAT armed as
  vehicle_status says.

Rates and motors go out at the rate the log holds them (the autopilot logged what it
flew): a replay cannot stream faster than its log. The vehicle side answers what a
station asks (``LogReplay``): the parameter list again (PARAM_REQUEST_LIST), one
parameter (PARAM_REQUEST_READ), AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE), an ACK
for MAV_CMD_SET_MESSAGE_INTERVAL (ACCEPTED: the log streams at its own rates), and
UNSUPPORTED for any other command: a log cannot be flown differently.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.contract import parameters as P
from gcs.contract.autopilots import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4
from gcs.contract.dialect import (
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    connect,
    mavlink,
    receive,
)
from gcs.logs import LogFormatError
from gcs.progress import Progress, quiet
from gcs.telemetry.replay import ReplayStats

HEARTBEAT_PERIOD_S = 1.0
PARAMS_PER_S = 2000.0
"""The parameter list goes out at this pace (wall time), not in one burst a socket
buffer would drop."""
SERVO_CHANNELS = 16
ACTUATORS = 32
HIGHRES_IMU_ACC_GYRO = 0b111111  # fields_updated: xacc..zacc, xgyro..zgyro
ARDUPILOT_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
PX4_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
"""What the two autopilots say of themselves in AUTOPILOT_VERSION (the bits a log can
not tell: each firmware's usual ones)."""
_RELEASE_TYPES = {"dev": 0, "alpha": 64, "beta": 128, "rc": 192}


@dataclass(frozen=True)
class LogStream:
    """A log as its autopilot streams it: ``heartbeat`` (type, autopilot), the
    parameters as (name, value, MAV_PARAM_TYPE), AUTOPILOT_VERSION's capabilities and
    flight_sw_version, and the timeline: message kinds and vehicle times (s), sorted,
    with ``encode(mav, i)`` building message i."""

    path: Path
    mav_type: int
    autopilot: int
    params: tuple[tuple[str, float, int], ...]
    capabilities: int
    flight_sw_version: int
    t_s: np.ndarray
    encoders: tuple[Callable, ...]
    kinds: np.ndarray  # index into encoders
    rows: np.ndarray  # the row of that encoder's table

    def __len__(self) -> int:
        return len(self.t_s)

    def encode(self, mav, i: int):
        return self.encoders[int(self.kinds[i])](mav, int(self.rows[i]))

    @property
    def bytewise(self) -> bool:
        return P.bytewise_encoding(self.autopilot)


def open_log_stream(path: str | Path, start_s: float = 0.0,
                    end_s: float = math.inf) -> LogStream:
    """The log at ``path`` (``.bin`` or ``.ulg``) as its autopilot streams it, from
    ``start_s`` to ``end_s`` seconds after its first rate sample (LogFormatError for a
    log that is neither, or has no rates or motors in that window)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        stream = _dataflash_stream(path)
    elif suffix == ".ulg":
        stream = _ulog_stream(path)
    else:
        raise LogFormatError(f"{path}: not a .bin or .ulg log")
    if not len(stream):
        raise LogFormatError(f"{path}: nothing to stream")
    t0 = float(stream.t_s[0])
    keep = (stream.t_s >= t0 + start_s) & (stream.t_s <= t0 + end_s)
    if not np.any(keep):
        raise LogFormatError(f"{path}: no messages between {start_s:g} s and {end_s:g} s")
    return LogStream(stream.path, stream.mav_type, stream.autopilot, stream.params,
                     stream.capabilities, stream.flight_sw_version, stream.t_s[keep],
                     stream.encoders, stream.kinds[keep], stream.rows[keep])


def _timeline(path: Path, mav_type: int, autopilot: int, params, capabilities: int,
              sw_version: int, tables: list[tuple[np.ndarray, Callable]],
              armed: tuple[np.ndarray, np.ndarray] | None = None,
              mode: tuple[np.ndarray, np.ndarray] | None = None) -> LogStream:
    """Merge the tables' times (each: times in s, an encoder of its rows) and add a
    HEARTBEAT every second of the log, armed and in the mode the log says (``armed``,
    ``mode``: times and states, ``custom_mode`` numbers; None: the log does not say,
    and the HEARTBEAT says disarmed, mode 0)."""
    starts = [t[0] for t, _ in tables if t.size]
    ends = [t[-1] for t, _ in tables if t.size]
    if not starts:
        raise LogFormatError(f"{path}: no rate or motor messages to stream")
    beats = np.arange(min(starts), max(ends) + 1e-9, HEARTBEAT_PERIOD_S)
    base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def state_at(table, t, default):
        if table is None:
            return default
        at = np.searchsorted(table[0], t, side="right") - 1
        return table[1][at] if at >= 0 else default

    def heartbeat(mav, row):
        flags = base_mode
        if state_at(armed, beats[row], False):
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        custom = int(state_at(mode, beats[row], 0))
        return mav.heartbeat_encode(mav_type, autopilot, flags, custom,
                                    mavlink.MAV_STATE_ACTIVE)

    tables = [(beats, heartbeat), *tables]
    t = np.concatenate([t for t, _ in tables])
    kinds = np.concatenate([np.full(tt.size, k) for k, (tt, _) in enumerate(tables)])
    rows = np.concatenate([np.arange(tt.size) for tt, _ in tables])
    order = np.lexsort((kinds, t))  # a heartbeat first, then each instant's messages
    return LogStream(path, mav_type, autopilot, tuple(params), capabilities, sw_version,
                     t[order], tuple(e for _, e in tables), kinds[order], rows[order])


# -- ArduPilot DataFlash -------------------------------------------------------------------
def _ardupilot_version(texts: list[str]) -> int:
    """flight_sw_version from a MSG text such as ``ArduCopter V4.5.1`` or, in older
    logs, ``APM:Copter V3.3-dev (ae3192b8)``."""
    for text in texts:
        m = re.search(r"\bV(\d+)\.(\d+)(?:\.(\d+))?(?:-(dev|alpha|beta|rc)\d*)?", text)
        if m and text.startswith(("Ardu", "APM:")):
            major, minor, patch = (int(g or 0) for g in m.groups()[:3])
            kind = _RELEASE_TYPES.get(m.group(4), 255)
            return major << 24 | minor << 16 | patch << 8 | kind
    return 0


def _dataflash_stream(path: Path) -> LogStream:
    from gcs.logs.dataflash import DataflashMessages

    log = DataflashMessages(path)
    if not log.has("IMU") or not log.has("RCOU"):
        raise LogFormatError(f"{path}: an ArduPilot log needs IMU and RCOU messages")
    imu_time = log.time_column("IMU")
    instanced = "I" in log.column_names("IMU")
    imu = log.columns("IMU", (imu_time, "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ",
                              *("I",) * instanced))
    if imu is None:
        raise LogFormatError(f"{path}: no IMU gyro columns")
    primary = imu["I"] == 0 if instanced else np.ones(imu[imu_time].size, bool)
    imu_t = log.times_s("IMU", imu)[primary]
    gyro = np.column_stack([imu[c][primary] for c in ("GyrX", "GyrY", "GyrZ")])
    acc = np.column_stack([imu[c][primary] for c in ("AccX", "AccY", "AccZ")])
    gyro_mrad = np.clip(np.round(gyro * 1000.0), -32768, 32767).astype(int)
    acc_mg = np.clip(np.round(acc / 9.80665 * 1000.0), -32768, 32767).astype(int)
    imu_us = np.round(imu_t * 1e6).astype(np.int64)

    pattern = log.rcou_pattern()
    channels = min(log.rcou_channels(), SERVO_CHANNELS)
    rcou_time = log.time_column("RCOU")
    rcou = log.columns("RCOU", (rcou_time, *(pattern.format(n) for n in range(1, channels + 1))))
    rcou_t = log.times_s("RCOU", rcou)
    servo = np.zeros((rcou_t.size, SERVO_CHANNELS), dtype=int)
    for n in range(channels):
        servo[:, n] = np.clip(rcou[pattern.format(n + 1)], 0, 65535).astype(int)
    rcou_us = np.round(rcou_t * 1e6).astype(np.int64) % 2**32

    def raw_imu(mav, i):
        g, a = gyro_mrad[i], acc_mg[i]
        return mav.raw_imu_encode(int(imu_us[i]), int(a[0]), int(a[1]), int(a[2]),
                                  int(g[0]), int(g[1]), int(g[2]), 0, 0, 0, 0, 0)

    def servo_output(mav, i):
        return mav.servo_output_raw_encode(int(rcou_us[i]), 0, *(int(v) for v in servo[i]))

    tables = [(imu_t, raw_imu), (rcou_t, servo_output)]
    if log.has("ATT") and {"Roll", "Pitch", "Yaw"} <= set(log.column_names("ATT")):
        att = log.columns("ATT", (log.time_column("ATT"), "Roll", "Pitch", "Yaw"))
        att_t = log.times_s("ATT", att)
        euler = np.radians(np.column_stack([att["Roll"], att["Pitch"], att["Yaw"]]))
        euler[:, 2] = np.angle(np.exp(1j * euler[:, 2]))  # 0..360 deg -> -pi..pi
        held = np.clip(np.searchsorted(imu_t, att_t, side="right") - 1, 0, None)

        def attitude(mav, i):
            g = gyro[held[i]] if imu_t.size else (0.0, 0.0, 0.0)
            return mav.attitude_encode(int(att_t[i] * 1000) % 2**32,
                                       *(float(v) for v in euler[i]),
                                       *(float(v) for v in g))

        tables.append((att_t, attitude))
    params = [(name, float(value), mavlink.MAV_PARAM_TYPE_REAL32)
              for name, value in log.params().items() if P.check_param_name(name) is None]
    return _timeline(path, mavlink.MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, params,
                     ARDUPILOT_CAPABILITIES, _ardupilot_version(log.texts()), tables,
                     _dataflash_armed(log), _dataflash_table(log, "MODE", "ModeNum"))


def _dataflash_table(log, name: str, column: str) -> tuple[np.ndarray, np.ndarray] | None:
    """A timed column of the log (times s, values), or None when it has none."""
    if not log.has(name) or column not in log.column_names(name):
        return None
    try:
        time_column = log.time_column(name)
    except LogFormatError:
        return None  # untimed in older logs (EV of ArduCopter 3.3)
    table = log.columns(name, (time_column, column))
    if table is None or not table[column].size:
        return None
    return log.times_s(name, table), table[column]


def _dataflash_armed(log) -> tuple[np.ndarray, np.ndarray] | None:
    """Armed or not over the log: ARM's ArmState, else the timed EV events 10 (armed)
    and 11 (disarmed); None when the log does not say (older logs' EV has no time)."""
    arm = _dataflash_table(log, "ARM", "ArmState")
    if arm is not None:
        return arm[0], arm[1] != 0
    events = _dataflash_table(log, "EV", "Id")
    if events is None:
        return None
    keep = np.isin(events[1], (10, 11))
    return (events[0][keep], events[1][keep] == 10) if np.any(keep) else None


# -- PX4 ULog ------------------------------------------------------------------------------
def _ulog_stream(path: Path) -> LogStream:
    try:
        from pyulog import ULog
    except ImportError as exc:  # pragma: no cover - a dependency
        raise LogFormatError(f"{path}: reading a PX4 log needs pyulog ({exc})") from None
    try:
        ulog = ULog(str(path), ["sensor_combined", "actuator_outputs", "vehicle_attitude",
                                "vehicle_status"])
    except Exception as exc:  # pyulog raises what it meets
        raise LogFormatError(f"{path}: not a readable PX4 ULog ({exc})") from None
    sets = {(d.name, d.multi_id): d.data for d in ulog.data_list}
    sensors = sets.get(("sensor_combined", 0))
    outputs = sets.get(("actuator_outputs", 0))
    if sensors is None or outputs is None:
        raise LogFormatError(f"{path}: a PX4 log needs sensor_combined and actuator_outputs")
    imu_us = sensors["timestamp"].astype(np.int64)
    gyro = np.column_stack([sensors[f"gyro_rad[{i}]"] for i in range(3)]).astype(float)
    acc = np.column_stack([sensors[f"accelerometer_m_s2[{i}]"] for i in range(3)]
                          ).astype(float)
    out_us = outputs["timestamp"].astype(np.int64)
    n_out = int(np.max(outputs["noutputs"])) if outputs["noutputs"].size else 0
    columns = [k for k in (f"output[{i}]" for i in range(ACTUATORS)) if k in outputs]
    actuators = np.zeros((out_us.size, ACTUATORS))
    for i, k in enumerate(columns):
        actuators[:, i] = outputs[k]
    active = (1 << min(n_out, ACTUATORS)) - 1

    def highres_imu(mav, i):
        a, g = acc[i], gyro[i]
        return mav.highres_imu_encode(int(imu_us[i]), *(float(v) for v in a),
                                      *(float(v) for v in g), 0.0, 0.0, 0.0, 0.0, 0.0,
                                      0.0, 0.0, HIGHRES_IMU_ACC_GYRO, 0)

    def actuator_status(mav, i):
        return mav.actuator_output_status_encode(int(out_us[i]), active,
                                                 [float(v) for v in actuators[i]])

    tables = [(imu_us * 1e-6, highres_imu), (out_us * 1e-6, actuator_status)]
    attitude_data = sets.get(("vehicle_attitude", 0))
    if attitude_data is not None and "q[0]" in attitude_data:
        att_us = attitude_data["timestamp"].astype(np.int64)
        q = np.column_stack([attitude_data[f"q[{i}]"] for i in range(4)]).astype(float)
        euler = _euler_from_wxyz(q)
        held = np.clip(np.searchsorted(imu_us, att_us, side="right") - 1, 0, None)

        def attitude(mav, i):
            return mav.attitude_encode(int(att_us[i] // 1000) % 2**32,
                                       *(float(v) for v in euler[i]),
                                       *(float(v) for v in gyro[held[i]]))

        tables.append((att_us * 1e-6, attitude))
    params = []
    for name, value in ulog.initial_parameters.items():
        if P.check_param_name(name) is not None:
            continue
        if isinstance(value, int | np.integer):
            params.append((name, float(value), mavlink.MAV_PARAM_TYPE_INT32))
        else:
            params.append((name, float(value), mavlink.MAV_PARAM_TYPE_REAL32))
    mav_type = int(ulog.initial_parameters.get("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR))
    status = sets.get(("vehicle_status", 0))
    armed = None
    if status is not None and "arming_state" in status:
        # vehicle_status.arming_state: 2 is ARMING_STATE_ARMED
        armed = (status["timestamp"] * 1e-6, status["arming_state"] == 2)
    version = int(ulog.msg_info_dict.get("ver_sw_release", 0)) & 0xFFFFFFFF
    return _timeline(path, mav_type, MAV_AUTOPILOT_PX4, params, PX4_CAPABILITIES, version,
                     tables, armed)


def _euler_from_wxyz(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad, ZYX) of unit quaternions (w, x, y, z), (n, 4) -> (n, 3)."""
    n = np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = (q / np.where(n > 0, n, 1.0)).T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


# -- the replay ----------------------------------------------------------------------------
class LogReplay:
    """``LogReplay("flight.bin", "udpout:127.0.0.1:14550", speed=8).run()``: the log
    streamed at its logged times / speed, answering what the station asks (module
    docstring). Same interface as ``TlogReplay``."""

    def __init__(self, path: str | Path, connection: str = "udpout:127.0.0.1:14550",
                 speed: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, start_s: float = 0.0,
                 end_s: float = math.inf) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError("speed must be a positive number")
        self.stream = open_log_stream(path, start_s, end_s)
        self.path = Path(path)
        self.speed = float(speed)
        self._clock = clock
        self._sleep = sleep
        self._conn = connect(connection, VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
        self._mav = self._conn.mav
        self.answered: dict[str, int] = {}
        self._params_due: list[int] = []

    @property
    def packets(self) -> range:
        """The timeline's messages (``len`` is what ``gcs replay`` reports)."""
        return range(len(self.stream))

    @property
    def recorded_s(self) -> float:
        return float(self.stream.t_s[-1] - self.stream.t_s[0])

    def run(self, should_stop: Callable[[], bool] | None = None,
            progress: Progress = quiet) -> ReplayStats:
        """HEARTBEAT, AUTOPILOT_VERSION and the parameter list first, then the timeline
        at its logged times / speed; returns when done or when ``should_stop()``."""
        stop = should_stop or (lambda: False)
        start = self._clock()
        self._send(self._heartbeat())
        self._send(self._version())
        self._params_due = list(range(len(self.stream.params)))
        while self._params_due and not stop():
            self._send_params(self._clock() + 0.05)
            self._serve()
            self._sleep(0.001)
        t = self.stream.t_s
        first, total = float(t[0]), len(t)
        begin = self._clock()
        sent, stopped = 0, False
        for i in range(total):
            due = begin + (float(t[i]) - first) / self.speed
            while (wait := due - self._clock()) > 0:
                if stop():
                    stopped = True
                    break
                self._serve()
                self._send_params(due)
                self._sleep(min(wait, 0.02))
            if stopped or stop():
                stopped = True
                break
            if self._send(self.stream.encode(self._mav, i)):
                sent += 1
            if i % 200 == 0:
                self._serve()
            if i % 100 == 0 or i == total - 1:
                progress(i + 1, total)
        return ReplayStats(total, sent, 0, self.recorded_s, self._clock() - start, stopped)

    def close(self) -> None:
        self._conn.close()

    # -- the vehicle's side ----------------------------------------------------------------
    def _send(self, msg) -> bool:
        try:
            self._mav.send(msg)
            return True
        except OSError:
            return False  # nobody listening yet (ICMP refused): the replay keeps its pace

    def _heartbeat(self):
        return self._mav.heartbeat_encode(
            self.stream.mav_type, self.stream.autopilot,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink.MAV_STATE_ACTIVE)

    def _version(self):
        return self._mav.autopilot_version_encode(
            self.stream.capabilities, self.stream.flight_sw_version, 0, 0, 0, [0] * 8,
            [0] * 8, [0] * 8, 0, 0, 0)

    def _param_value(self, index: int):
        name, value, kind = self.stream.params[index]
        return self._mav.param_value_encode(
            name.encode("ascii"), P.encode_value(value, kind, self.stream.bytewise), kind,
            len(self.stream.params), index)

    def _send_params(self, until: float) -> None:
        """Send due parameters at ``PARAMS_PER_S`` until ``until`` (wall clock)."""
        while self._params_due and self._clock() < until:
            self._send(self._param_value(self._params_due.pop(0)))
            self._sleep(1.0 / PARAMS_PER_S)

    def _serve(self) -> None:
        """Answer what the station asked since (bounded: at most 50 messages)."""
        for _ in range(50):
            try:
                msg, _truncated = receive(self._conn)
            except OSError:
                return
            if msg is None:
                return
            kind = msg.get_type()
            if kind == "PARAM_REQUEST_LIST":
                # the whole list once more; one already going out carries on first
                due = set(self._params_due)
                self._params_due += [i for i in range(len(self.stream.params))
                                     if i not in due]
            elif kind == "PARAM_REQUEST_READ":
                index = self._param_index(msg)
                if index is not None:
                    self._send(self._param_value(index))
            elif kind == "PARAM_SET":
                index = self._param_index(msg)
                if index is not None:  # a log's parameters are what they were
                    self._send(self._param_value(index))
            elif kind in ("COMMAND_LONG", "COMMAND_INT"):
                self._command(msg)
            else:
                continue
            self.answered[kind] = self.answered.get(kind, 0) + 1

    def _param_index(self, msg) -> int | None:
        index = int(getattr(msg, "param_index", -1))
        if 0 <= index < len(self.stream.params):
            return index
        name = msg.param_id if isinstance(msg.param_id, str) else str(msg.param_id)
        return next((i for i, p in enumerate(self.stream.params) if p[0] == name), None)

    def _command(self, msg) -> None:
        command = int(msg.command)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = mavlink.MAV_RESULT_ACCEPTED
        elif (command == mavlink.MAV_CMD_REQUEST_MESSAGE
              and int(msg.param1) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
            result = mavlink.MAV_RESULT_ACCEPTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self._send(self._mav.command_ack_encode(command, result, 0, 0,
                                                msg.get_srcSystem(), msg.get_srcComponent()))
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE and result == mavlink.MAV_RESULT_ACCEPTED:
            self._send(self._version())
