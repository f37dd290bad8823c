"""MAVLink telemetry logs (``.tlog``): the station's own recordings, MAVProxy's and
QGroundControl's.

The file format (a stamp before each packet) is ``gcs.logs.tlogformat``. What is read:

- rates from HIGHRES_IMU xgyro, ygyro, zgyro (rad/s; what the vehicle streams, DESIGN
  section 5), else SCALED_IMU, else RAW_IMU (mrad/s, as ArduPilot sends them), from the
  system and component that send most of them, primary IMU only (lowest ``id``);
- motors from the same system's SERVO_OUTPUT_RAW servo1_raw..servo4_raw (us, port 0);
- t from the vehicle's own clock (``time_usec``, ``time_boot_ms``), not the receive
  stamp; SERVO_OUTPUT_RAW's 32-bit ``time_usec`` wraps every 71.6 min and is unwrapped
  onto the rate message's clock. If the vehicle's times are missing (zero) or on
  different clocks, the receive stamps are used instead, with a note;
- frame from ArduPilot's FRAME_CLASS / FRAME_TYPE or FRAME parameter (PARAM_VALUE;
  0 = plus, 1 = X), else None (the HEARTBEAT's MAV_TYPE_QUADROTOR does not tell plus
  from X; another MAV_TYPE is noted).

The reader frames the file itself rather than through pymavlink's ``mavlogfile``,
which can lose good packets after a corrupt one (and ``mavutil.mavlink_connection``
runs a file whose path contains ``/bin/`` and takes a path with ``:`` for a network
address). Every packet is checked by its CRC with the ``all`` dialect's CRC_EXTRA, so
bytes that are not a valid packet are skipped up to the next packet start and counted
in the notes, never mistaken for data; unknown messages are stepped over. Only the few
messages above are unpacked, with the dialect's own wire layout.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.logs.binary import (
    finish,
    frame_from_params,
    hold_notes,
    import_pymavlink,
    read_bytes,
    zero_order_hold,
)
from gcs.logs.flightlog import FlightLog, LogFormatError, register_reader, rows_text
from gcs.logs.tlogformat import STAMP_BYTES, decode_stamp

TLOG_RATE_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
"""Body-rate sources in order of preference: HIGHRES_IMU (rad/s, what the vehicle of
DESIGN section 5 streams), then SCALED_IMU and RAW_IMU (mrad/s, what ArduPilot streams)."""

_TLOG_FIELDS = {
    "HIGHRES_IMU": ("time_usec", "xgyro", "ygyro", "zgyro", "fields_updated", "id"),
    "SCALED_IMU": ("time_boot_ms", "xgyro", "ygyro", "zgyro"),
    "RAW_IMU": ("time_usec", "xgyro", "ygyro", "zgyro", "id"),
    "SERVO_OUTPUT_RAW": ("time_usec", "port", "servo1_raw", "servo2_raw", "servo3_raw",
                         "servo4_raw"),
    "HEARTBEAT": ("type",),
    "PARAM_VALUE": ("param_id", "param_value"),
}
_MAVLINK_MARKERS = re.compile(rb"[\xfd\xfe]")
_HIGHRES_GYRO_BITS = 0b111000  # HIGHRES_IMU fields_updated: xgyro, ygyro, zgyro
_WRAP_32 = 2**32
_MAV_TYPE_QUADROTOR = 2


@dataclass
class _TlogScan:
    """What one pass over a tlog found: the wanted messages' fields, one row per message
    ``(file_index, stamp_s, sysid, compid, *fields)``, and how much was not MAVLink."""

    rows: dict[str, list[tuple]]
    messages: int = 0
    skipped_bytes: int = 0
    skipped_stretches: int = 0


def _walk_tlog(data: bytes, dialect, scan: _TlogScan):
    """Walk the tlog's records (8-byte stamp, then a MAVLink 1 or 2 packet), yielding
    ``(record_start, packet_start, packet_end, msgid, header_len, payload_len)`` for each
    valid packet.

    Every packet is checked by its CRC (with the message's CRC_EXTRA from pymavlink's
    dialect), so bytes that are not a valid packet are skipped up to the next packet
    start and counted in ``scan``, never mistaken for data.
    """
    known = dialect.mavlink_map
    crc16 = dialect.x25crc
    size = len(data)
    pos = 0
    in_gap = False
    while pos + STAMP_BYTES + 8 <= size:  # 8: the shortest packet (MAVLink 1, empty)
        start = pos + STAMP_BYTES
        marker = data[start]
        ok = False
        if marker == 0xFD and start + 12 <= size:
            payload_len, header = data[start + 1], 10
            msgid = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
            end = start + header + payload_len + 2 + (13 if data[start + 2] & 1 else 0)
            ok = True
        elif marker == 0xFE:
            payload_len, header = data[start + 1], 6
            msgid = data[start + 5]
            end = start + header + payload_len + 2
            ok = True
        if ok:
            cls = known.get(msgid)
            crc_at = start + header + payload_len
            if cls is None or end > size:
                ok = False
            else:
                # CRC-16/MCRF4XX over the packet after the marker, then CRC_EXTRA
                crc = crc16(data[start + 1:crc_at])
                crc.accumulate(bytes((cls.crc_extra,)))
                ok = crc.crc == data[crc_at] | data[crc_at + 1] << 8
        if not ok:
            # Resynchronize on the next possible packet start (its stamp precedes it).
            found = _MAVLINK_MARKERS.search(data, start + 1)
            new_pos = found.start() - STAMP_BYTES if found else size
            new_pos = max(new_pos, pos + 1)
            scan.skipped_bytes += new_pos - pos
            scan.skipped_stretches += not in_gap
            in_gap = True
            pos = new_pos
            continue
        in_gap = False
        yield pos, start, end, msgid, header, payload_len
        scan.messages += 1
        pos = end
    if pos < size:  # a truncated last record
        scan.skipped_bytes += size - pos
        scan.skipped_stretches += not in_gap


def _scan_tlog(data: bytes, dialect) -> _TlogScan:
    """One pass over a tlog (``_walk_tlog``) unpacking only the wanted messages, with
    the dialect's own wire layout (``unpacker``, ``ordered_fieldnames``); the rest are
    stepped over, which keeps a long log fast."""
    known = dialect.mavlink_map
    wanted: dict[int, tuple[str, object, int, list[int]]] = {}
    for name, fields in _TLOG_FIELDS.items():
        cls = known[getattr(dialect, f"MAVLINK_MSG_ID_{name}")]
        wire = list(cls.ordered_fieldnames)
        wanted[cls.id] = (name, cls.unpacker, cls.unpacker.size, [wire.index(f) for f in fields])
    scan = _TlogScan(rows={name: [] for name in _TLOG_FIELDS})
    for pos, start, _end, msgid, header, payload_len in _walk_tlog(data, dialect, scan):
        target = wanted.get(msgid)
        if target is None:
            continue
        name, unpacker, unpacked_size, picks = target
        payload = data[start + header:start + header + payload_len]
        if len(payload) < unpacked_size:  # MAVLink 2 trims trailing zeros
            payload = payload + bytes(unpacked_size - len(payload))
        values = unpacker.unpack(payload[:unpacked_size])
        if data[start] == 0xFD:
            sysid, compid = data[start + 5], data[start + 6]
        else:
            sysid, compid = data[start + 3], data[start + 4]
        stamp_s = decode_stamp(data, pos)
        scan.rows[name].append(
            (scan.messages, stamp_s, sysid, compid, *(values[i] for i in picks))
        )
    return scan


def tlog_packets(path: str | Path) -> tuple[list[tuple[float, bytes]], int]:
    """Every valid packet of a tlog with its wall-clock stamp, in file order, and the
    number of bytes skipped as not MAVLink (what ``gcs replay`` sends)."""
    path = Path(path)
    data = read_bytes(path, "a MAVLink telemetry log")
    dialect = import_pymavlink(path, "pymavlink.dialects.v20.all")
    scan = _TlogScan(rows={})
    packets = [(decode_stamp(data, pos), data[start:end])
               for pos, start, end, *_ in _walk_tlog(data, dialect, scan)]
    return packets, scan.skipped_bytes


def _unwrap(raw: np.ndarray, modulus: float) -> np.ndarray:
    """Undo the wrap-around of an unsigned counter (a step back of over half the range)."""
    if raw.size < 2:
        return raw.astype(np.float64)
    steps = np.diff(raw.astype(np.float64))
    wraps = np.concatenate(([0.0], np.cumsum(np.where(steps < -modulus / 2, modulus, 0.0))))
    return raw + wraps


def read_tlog(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read a MAVLink telemetry log (``.tlog``, as pymavlink and MAVProxy write it).

    Body rates from HIGHRES_IMU (rad/s), else SCALED_IMU or RAW_IMU (mrad/s), of the
    vehicle that sends them (the most frequent source) and its primary IMU (lowest
    ``id``); motor commands u1..u4 from its SERVO_OUTPUT_RAW servo1_raw..servo4_raw (us,
    port 0), held from the latest at or before each rate sample. Times are the
    vehicle's (``time_usec`` / ``time_boot_ms``; SERVO_OUTPUT_RAW's 32-bit microseconds
    unwrapped and put on the rate clock), or the tlog's receive stamps, with a note, if
    the vehicle's are missing or disagree. Frame from an ArduPilot FRAME_CLASS /
    FRAME_TYPE or FRAME parameter (PARAM_VALUE), else ``frame``. Bytes that are not
    valid MAVLink are skipped and counted in the notes.
    """
    path = Path(path)
    data = read_bytes(path, "a MAVLink telemetry log")
    dialect = import_pymavlink(path, "pymavlink.dialects.v20.all")
    scan = _scan_tlog(data, dialect)
    if scan.messages == 0:
        raise LogFormatError(
            f"{path}: no MAVLink messages in {len(data)} bytes; not a telemetry log "
            f"(.tlog: each MAVLink packet after an 8-byte big-endian microsecond stamp)"
        )
    notes = []
    if scan.skipped_bytes:
        notes.append(
            f"skipped {scan.skipped_bytes} bytes that are not valid MAVLink "
            f"({scan.skipped_stretches} stretch{'es' if scan.skipped_stretches > 1 else ''})"
        )
    rate_name = next((n for n in TLOG_RATE_MESSAGES if scan.rows[n]), None)
    if rate_name is None:
        raise LogFormatError(
            f"{path}: no body rates: none of {', '.join(TLOG_RATE_MESSAGES)} among its "
            f"{scan.messages} MAVLink messages"
        )
    rates = np.array(scan.rows[rate_name], dtype=np.float64)
    index, stamp, sysid, compid = rates[:, 0], rates[:, 1], rates[:, 2], rates[:, 3]

    # The vehicle: the source of most rate messages; then its primary IMU.
    sources, counts = np.unique(sysid * 256 + compid, return_counts=True)
    vehicle = sources[np.argmax(counts)]
    vehicle_sys, vehicle_comp = int(vehicle // 256), int(vehicle % 256)
    if sources.size > 1:
        notes.append(f"{rate_name} from {sources.size} sources; used system {vehicle_sys} "
                     f"component {vehicle_comp}")
    keep = sysid * 256 + compid == vehicle
    if rate_name in ("HIGHRES_IMU", "RAW_IMU"):
        imu_id = rates[:, 9] if rate_name == "HIGHRES_IMU" else rates[:, 8]
        primary = imu_id[keep].min()
        others = keep & (imu_id != primary)
        if others.any():
            notes.append(f"ignored {rate_name} of IMU id(s) "
                         f"{', '.join(str(int(i)) for i in np.unique(imu_id[others]))} "
                         f"(used the primary, id {int(primary)})")
        keep &= imu_id == primary
    rates, index, stamp = rates[keep], index[keep], stamp[keep]
    rejected = 0
    if rate_name == "HIGHRES_IMU":
        updated = rates[:, 8].astype(np.int64)
        stale_gyro = (updated != 0) & (updated & _HIGHRES_GYRO_BITS != _HIGHRES_GYRO_BITS)
        if stale_gyro.any():
            count = int(stale_gyro.sum())
            notes.append(f"dropped {rows_text(count)} of HIGHRES_IMU whose fields_updated does "
                         f"not include the gyro")
            rejected += count
            rates, index, stamp = rates[~stale_gyro], index[~stale_gyro], stamp[~stale_gyro]
    gyro = rates[:, 5:8] * (1.0 if rate_name == "HIGHRES_IMU" else 1e-3)  # mrad/s -> rad/s
    if rate_name == "SCALED_IMU":
        rate_clock_us = _unwrap(rates[:, 4], _WRAP_32) * 1e3  # time_boot_ms, uint32
    else:
        rate_clock_us = rates[:, 4]  # time_usec, uint64

    # Its motor commands: SERVO_OUTPUT_RAW port 0 (servos 1-8) from the same system.
    servo = np.array(scan.rows["SERVO_OUTPUT_RAW"], dtype=np.float64).reshape(-1, 10)
    servo = servo[(servo[:, 2] == vehicle_sys) & (servo[:, 5] == 0)]
    if servo.size and np.any(servo[:, 3] == vehicle_comp):
        servo = servo[servo[:, 3] == vehicle_comp]
    if not servo.size:
        raise LogFormatError(
            f"{path}: no motor commands: no SERVO_OUTPUT_RAW (port 0) from system "
            f"{vehicle_sys}, which sends the {rate_name}"
        )
    servo_index, servo_stamp, motors = servo[:, 0], servo[:, 1], servo[:, 6:10]

    rate_t, motor_t = None, None
    if np.any(rate_clock_us != 0) and np.any(servo[:, 4] != 0):
        # SERVO_OUTPUT_RAW.time_usec is 32 bits (it wraps every 71.6 min): unwrap it, then
        # put it on the rate clock by whole wraps, taking as reference the rate message
        # that came just before each motor message.
        motor_us = _unwrap(servo[:, 4], _WRAP_32)
        ref = np.clip(np.searchsorted(index, servo_index) - 1, 0, index.size - 1)
        wraps = np.round(np.median(rate_clock_us[ref] - motor_us) / _WRAP_32)
        motor_us = motor_us + wraps * _WRAP_32
        if np.median(np.abs(motor_us - rate_clock_us[ref])) < 1e6:
            rate_t, motor_t = rate_clock_us * 1e-6, motor_us * 1e-6
        else:
            notes.append(f"the vehicle's {rate_name} and SERVO_OUTPUT_RAW times are on "
                         f"different clocks; used the tlog's receive times (with link jitter)")
    else:
        notes.append("the vehicle's message times are missing (zero); used the tlog's "
                     "receive times (with link jitter)")
    if rate_t is None:
        rate_t, motor_t = stamp, servo_stamp

    held, values, age = zero_order_hold(rate_t, motor_t, motors)
    notes += hold_notes(held, age, motor_t, rate_name, "SERVO_OUTPUT_RAW")
    rejected += int((~held).sum())
    signals = np.column_stack([gyro[held], values])

    # The frame: ArduPilot's frame parameters; the HEARTBEAT says only "quadrotor".
    params = {}
    for _, _, sys_, _, name, value in scan.rows["PARAM_VALUE"]:
        if sys_ == vehicle_sys:
            params[name.split(b"\0", 1)[0].decode("ascii", "replace")] = value
    file_frame, frame_note = frame_from_params(params, "parameter")
    if frame_note:
        notes.append(frame_note)
    types = {int(r[4]) for r in scan.rows["HEARTBEAT"] if (r[2], r[3]) == (vehicle_sys,
                                                                           vehicle_comp)}
    if types and _MAV_TYPE_QUADROTOR not in types:
        names = ", ".join(
            dialect.enums["MAV_TYPE"][t].name if t in dialect.enums["MAV_TYPE"] else str(t)
            for t in sorted(types))
        notes.append(f"the vehicle's HEARTBEAT type is {names}, not MAV_TYPE_QUADROTOR")
    return finish(path, rate_t[held], signals, file_frame=file_frame, frame=frame,
                   rejected_rows=rejected, notes=notes)


register_reader((".tlog",), read_tlog)
