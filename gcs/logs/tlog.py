"""MAVLink telemetry logs (``.tlog``): the station's own recordings, MAVProxy's and
QGroundControl's.

The file format (a stamp before each packet) is ``gcs.logs.tlogformat``. What is read:

- rates from HIGHRES_IMU xgyro, ygyro, zgyro (rad/s; what the vehicle streams,
  docs/architecture.md §5), else SCALED_IMU, else RAW_IMU (mrad/s, as ArduPilot sends them),
  from the system and component that send most of them, primary IMU only (lowest ``id``);
- motors from the same system's SERVO_OUTPUT_RAW (us, port 0): servo1_raw..servo4_raw,
  or the outputs the autopilot's parameters say drive motors 1..4, in our motor order;
- t from the vehicle's own clock (``time_usec``, ``time_boot_ms``), not the receive
  stamp; SERVO_OUTPUT_RAW's 32-bit ``time_usec`` wraps every 71.6 min and is unwrapped
  onto the rate message's clock. If the vehicle's times are missing (zero) or on
  different clocks, the receive stamps are used instead, with a note;
- frame from ArduPilot's FRAME_CLASS / FRAME_TYPE or FRAME parameter (PARAM_VALUE;
  0 = plus, 1 = X), or PX4's rotor geometry / SYS_AUTOSTART when its HEARTBEAT is
  PX4's (``gcs.contract.autopilots``), else None (the HEARTBEAT's MAV_TYPE_QUADROTOR
  does not tell plus from X; another MAV_TYPE is noted);
- parameters from PARAM_VALUE, read as the live station reads them
  (``gcs.contract.parameters.read_param_value``): by the MAV_PARAM_TYPE each declares,
  an integer unpacked bytewise or taken as cast as the sender's HEARTBEAT autopilot
  packs them (the contract's vehicle and PX4 bytewise: EXC_ENABLE = 1 travels as the
  float whose bits are 0x00000001; ArduPilot casts). ``tlog_parameters`` gives every
  one with its stamp, ``read_tlog`` the vehicle's last value of each.

The reader frames the file itself rather than through pymavlink's ``mavlogfile``,
which can lose good packets after a corrupt one (and ``mavutil.mavlink_connection``
runs a file whose path contains ``/bin/`` and takes a path with ``:`` for a network
address). The framing is a sequential walk: from the start of the file, each record's
packet if its CRC (with the ``all`` dialect's CRC_EXTRA) is right, else the bytes up to
the next marker byte are skipped and counted in the notes, never mistaken for data (a
message id the dialect does not know cannot be checked, and is skipped so). Walking a
long log one packet at a time in Python is slow, so the valid packets are found all at
once with numpy (every marker byte a candidate; the CRCs computed down the columns of
a byte matrix, two bytes per table lookup), the walk takes whole runs of back-to-back
packets in one step, and it goes packet by packet only where a run breaks. Messages
the reader does not need are stepped over; the few above are unpacked with the
dialect's own wire layout, as a numpy structured type.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.contract.autopilots import ARDUPILOT, MAV_AUTOPILOT_PX4, PX4
from gcs.logs.binary import (
    finish,
    frame_from_params,
    frame_note,
    hold_notes,
    import_pymavlink,
    read_bytes,
    rows_at,
    zero_order_hold,
)
from gcs.logs.flightlog import FlightLog, LogFormatError, register_reader, rows_text
from gcs.logs.tlogformat import STAMP_BYTES, decode_stamps

TLOG_RATE_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
"""Body-rate sources in order of preference: HIGHRES_IMU (rad/s, what the vehicle of
docs/architecture.md §5 streams), then SCALED_IMU and RAW_IMU (mrad/s, what ArduPilot streams)."""

_TLOG_FIELDS = {
    "HIGHRES_IMU": ("time_usec", "xgyro", "ygyro", "zgyro", "fields_updated", "id"),
    "SCALED_IMU": ("time_boot_ms", "xgyro", "ygyro", "zgyro"),
    "RAW_IMU": ("time_usec", "xgyro", "ygyro", "zgyro", "id"),
    "SERVO_OUTPUT_RAW": ("time_usec", "port", *(f"servo{n}_raw" for n in range(1, 17))),
    "HEARTBEAT": ("type", "autopilot"),
    "PARAM_VALUE": ("param_id", "param_value", "param_type"),
    "NAMED_VALUE_FLOAT": ("time_boot_ms", "name", "value"),
}
_MAVLINK_MARKERS = re.compile(rb"[\xfd\xfe]")
_HIGHRES_GYRO_BITS = 0b111000  # HIGHRES_IMU fields_updated: xgyro, ygyro, zgyro
_WRAP_32 = 2**32
_MAV_TYPE_QUADROTOR = 2
_MIN_PACKET = 8  # the shortest packet: MAVLink 1, empty payload
_V1_HEADER, _V2_HEADER = 6, 10  # bytes from the marker to the payload
_SIGNATURE = 13  # MAVLink 2 signature, after the CRC when incompat_flags bit 0 is set
_CRC_CHUNK = 16384  # packets per vectorized CRC pass (keeps its bytes in cache)
_SMALL_GROUP = 32  # fewer packets of one length than this: checked one by one
_STRUCT_TO_NUMPY = {"b": "i1", "B": "u1", "h": "i2", "H": "u2", "i": "i4", "I": "u4",
                    "q": "i8", "Q": "u8", "f": "f4", "d": "f8", "c": "S1"}


# -- framing ------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Frames:
    """Every valid packet of a tlog, in file order: where its record and packet start
    (the stamp, then the marker), where it ends, its message id, header and payload
    lengths (int64 arrays); and the bytes skipped as not MAVLink, in how many stretches."""

    record: np.ndarray
    start: np.ndarray
    end: np.ndarray
    msgid: np.ndarray
    header: np.ndarray
    payload_len: np.ndarray
    skipped_bytes: int
    skipped_stretches: int

    def __len__(self) -> int:
        return int(self.record.size)


class _Wire:
    """What framing needs of pymavlink's dialect: each message id's class and CRC_EXTRA
    (also as a table by id, for the vectorized check) and the CRC-16/MCRF4XX tables."""

    def __init__(self, dialect) -> None:
        self.dialect = dialect
        self.classes = dialect.mavlink_map
        ids = np.array(sorted(self.classes), dtype=np.int64)
        self.unknown = int(ids.max()) + 1  # table index of every id the dialect lacks
        self.known = np.zeros(self.unknown + 1, dtype=bool)
        self.known[ids] = True
        self.extras = np.zeros(self.unknown + 1, dtype=np.uint8)
        self.extras[ids] = [self.classes[i].crc_extra for i in ids.tolist()]
        self.crc8, self.crc16 = _crc_tables()


def _crc_tables() -> tuple[np.ndarray, np.ndarray]:
    """CRC-16/MCRF4XX (MAVLink's X.25 CRC: reflected polynomial 0x8408, initial 0xFFFF)
    as tables: ``crc8[b]`` for one byte, crc' = (crc >> 8) ^ crc8[(crc ^ b) & 0xFF], and
    ``crc16[w]`` for two, crc' = crc16[crc ^ w] with w = b0 | b1 << 8 (16 input bits
    fill the 16-bit register, so two byte steps depend on crc ^ w alone)."""
    b = np.arange(256, dtype=np.uint32)
    tmp = (b ^ (b << 4)) & 0xFF  # pymavlink's x25crc, per byte, with crc & 0xFF = 0
    crc8 = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    x = np.arange(65536, dtype=np.uint32)
    for _ in range(2):
        x = (x >> 8) ^ crc8[x & 0xFF]
    return crc8.astype(np.uint16), x.astype(np.uint16)


def _crc_ok(raw: np.ndarray, wire: _Wire, start: np.ndarray, header: np.ndarray,
            payload_len: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """Vectorized CRC check of packets (marker at ``start``): CRC-16/MCRF4XX over the
    bytes after the marker up to the CRC, then the message's CRC_EXTRA, then the two
    CRC bytes as sent (little-endian), which leaves 0 exactly when they match (the
    two-byte step is a bijection, and takes crc ^ sent). Packets are grouped by length,
    each group one matrix of 16-bit words, stepped through a column at a time."""
    ok = np.zeros(start.size, dtype=bool)
    covered = header - 1 + payload_len  # bytes after the marker, before the CRC
    order = np.argsort(covered.astype(np.uint16), kind="stable")  # a radix sort
    in_order = covered[order]
    firsts = np.flatnonzero(np.diff(in_order, prepend=-1))
    lengths, bounds = in_order[firsts], np.append(firsts, order.size)
    crc8, crc16 = wire.crc8, wire.crc16
    for length, lo, hi in zip(lengths.tolist(), bounds[:-1].tolist(), bounds[1:].tolist(),
                              strict=True):
        group = order[lo:hi]
        if group.size < _SMALL_GROUP:  # a few stray lengths: not worth a matrix each
            x25 = wire.dialect.x25crc
            for i in group.tolist():
                crc = x25(raw[start[i] + 1:start[i] + 1 + length].tobytes())
                crc.accumulate(bytes((int(extra[i]),)))
                at = int(start[i]) + 1 + length
                ok[i] = crc.crc == int(raw[at]) | int(raw[at + 1]) << 8
            continue
        pairs = length // 2  # whole 16-bit words of data
        for c in range(0, group.size, _CRC_CHUNK):
            rows = group[c:c + _CRC_CHUNK]
            packet = rows_at(raw, start[rows] + 1, length + 2)  # the data, then the CRC
            words = np.empty((pairs + 1 + (length & 1), rows.size), dtype=np.uint16)
            words[:pairs] = packet[:, :2 * pairs].view("<u2").T
            tail = packet[:, 2 * pairs:].astype(np.uint16)
            if length & 1:  # the last data byte pairs with CRC_EXTRA
                words[pairs] = tail[:, 0] | extra[rows].astype(np.uint16) << 8
                words[pairs + 1] = tail[:, 1] | tail[:, 2] << 8
            else:
                words[pairs] = tail[:, 0] | tail[:, 1] << 8
            crc = np.full(rows.size, 0xFFFF, dtype=np.uint16)
            mixed = np.empty_like(crc)
            for k, word in enumerate(words):
                if k == pairs and not length & 1:  # CRC_EXTRA alone, before the CRC
                    crc = (crc >> 8) ^ crc8.take((crc ^ extra[rows]) & 0xFF, mode="wrap")
                np.bitwise_xor(crc, word, out=mixed)
                np.take(crc16, mixed, out=crc, mode="wrap")  # (in range: "wrap" is quickest)
            ok[rows] = crc == 0
    return ok


def _at_least(raw: np.ndarray, value: int, chunk: int = 1 << 20) -> np.ndarray:
    """``np.flatnonzero(raw >= value)``, a cache-sized piece at a time (twice as fast)."""
    found = []
    above = np.empty(min(chunk, raw.size), dtype=bool)
    for lo in range(0, raw.size, chunk):
        piece = raw[lo:lo + chunk]
        mask = above[:piece.size]
        np.greater_equal(piece, value, out=mask)
        at = np.flatnonzero(mask)
        at += lo
        found.append(at)
    return np.concatenate(found) if found else np.zeros(0, dtype=np.int64)


def _prevalidated(raw: np.ndarray, wire: _Wire) -> tuple[np.ndarray, ...]:
    """Records that hold a valid packet, found all at once: every marker byte (0xFD,
    0xFE) 8 bytes into the file or more is a possible packet; those whose message id is
    known, that fit in the file and whose end is another possible record start (or the
    end of the file) are checked by CRC. Returns (record, start, end, msgid, header,
    payload_len) of the valid ones, sorted. A valid packet followed by bytes that are
    not a record is left out: the sequential walk finds it."""
    size = raw.size
    start = _at_least(raw, 0xFD)  # 0xFD, 0xFE and 0xFF (dropped below)
    start = start[np.searchsorted(start, STAMP_BYTES):
                  np.searchsorted(start, size - _MIN_PACKET, side="right")]
    head = rows_at(raw, start, _V2_HEADER)  # zeros past the end of the file
    marker = head[:, 0]
    v2 = marker == 0xFD
    fits = (marker != 0xFF) & (~v2 | (start + _V2_HEADER + 2 <= size))
    # MAVLink 2: a 24-bit id in bytes 7-9 (the top three of the little-endian word at
    # byte 6); MAVLink 1: byte 5.
    msgid = np.where(v2, np.ascontiguousarray(head[:, 6:10]).view("<u4")[:, 0] >> 8,
                     head[:, 5]).astype(np.int64)
    np.minimum(msgid, wire.unknown, out=msgid)
    header = np.where(v2, _V2_HEADER, _V1_HEADER)
    payload_len = head[:, 1].astype(np.int64)
    end = start + header + payload_len + 2 + _SIGNATURE * (v2 & (head[:, 2] & 1 == 1))
    keep = np.flatnonzero(fits & wire.known[msgid] & (end <= size))
    start, end, msgid, header, payload_len = (
        a[keep] for a in (start, end, msgid, header, payload_len))
    record = start - STAMP_BYTES
    # Where a packet ends, the next record starts: in a clean stretch that is the very
    # next possible record, so only the rest need looking up.
    follows = np.zeros(record.size, dtype=bool)
    follows[:-1] = end[:-1] == record[1:]
    rest = np.flatnonzero(~follows)
    at = np.minimum(np.searchsorted(record, end[rest]), record.size - 1)
    follows[rest] = (record[at] == end[rest]) | (end[rest] == size)
    keep = np.flatnonzero(follows)
    keep = keep[_crc_ok(raw, wire, start[keep], header[keep], payload_len[keep],
                        wire.extras[msgid[keep]])]
    return tuple(a[keep] for a in (record, start, end, msgid, header, payload_len))


def _next_packet(data: bytes, wire: _Wire, pos: int) -> tuple[tuple | None, int]:
    """The sequential walk, one record at a time, from ``pos``: (the first valid packet
    at or after it as ``(record, start, end, msgid, header, payload_len)``, or None at the
    end of the file; the bytes skipped before it).

    Each packet is checked by its CRC (pymavlink's x25crc and the message's CRC_EXTRA);
    after bytes that are not a valid packet the walk resynchronizes on the next marker
    byte (its stamp precedes it), so nothing that is not a packet is mistaken for one.
    """
    classes = wire.classes
    size = len(data)
    first = pos
    while pos + STAMP_BYTES + _MIN_PACKET <= size:
        start = pos + STAMP_BYTES
        marker = data[start]
        ok = False
        if marker == 0xFD and start + _V2_HEADER + 2 <= size:
            payload_len, header = data[start + 1], _V2_HEADER
            msgid = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
            end = start + header + payload_len + 2 + (_SIGNATURE if data[start + 2] & 1 else 0)
            ok = True
        elif marker == 0xFE:
            payload_len, header = data[start + 1], _V1_HEADER
            msgid = data[start + 5]
            end = start + header + payload_len + 2
            ok = True
        if ok:
            cls = classes.get(msgid)
            crc_at = start + header + payload_len
            if cls is None or end > size:
                ok = False
            else:
                # CRC-16/MCRF4XX over the packet after the marker, then CRC_EXTRA
                crc = wire.dialect.x25crc(data[start + 1:crc_at])
                crc.accumulate(bytes((cls.crc_extra,)))
                ok = crc.crc == data[crc_at] | data[crc_at + 1] << 8
        if ok:
            return (pos, start, end, msgid, header, payload_len), pos - first
        found = _MAVLINK_MARKERS.search(data, start + 1)
        pos = max(found.start() - STAMP_BYTES if found else size, pos + 1)
    return None, size - first


def _frame_tlog(data: bytes, dialect, *, vectorized: bool = True) -> _Frames:
    """Every valid packet of the tlog, in file order.

    The walk is the sequential one of ``_next_packet``: from the start of the file,
    each record's packet if it is valid, else the bytes up to the next valid packet,
    skipped and counted. ``vectorized`` (the default) gives the same frames, fast: the
    walk goes through runs of back-to-back packets that ``_prevalidated`` found and
    checked all at once, and takes the sequential path only where a run breaks (bytes
    that are not MAVLink, a bad CRC, a truncated record).
    """
    wire = _Wire(dialect)
    raw = np.frombuffer(data, dtype=np.uint8)
    size = raw.size
    empty = np.zeros(0, dtype=np.int64)
    found = _prevalidated(raw, wire) if vectorized else (empty,) * 6
    record, end = found[0], found[2]
    # The last packet of each run of back-to-back ones.
    breaks = np.flatnonzero(np.append(end[:-1] != record[1:], True))
    parts: list[tuple[np.ndarray, ...]] = []
    skipped = stretches = 0
    pos = 0
    while pos + STAMP_BYTES + _MIN_PACKET <= size:
        i = int(np.searchsorted(record, pos))
        if i < record.size and record[i] == pos:
            last = int(breaks[np.searchsorted(breaks, i)])
            parts.append(tuple(a[i:last + 1] for a in found))
            pos = int(end[last])
            continue
        packet, gap = _next_packet(data, wire, pos)
        if gap:
            skipped += gap
            stretches += 1
        if packet is None:
            pos = size
            break
        parts.append(tuple(np.array([v], dtype=np.int64) for v in packet))
        pos = packet[2]
    if pos < size:  # a truncated last record
        skipped += size - pos
        stretches += 1
    columns = [np.concatenate([p[k] for p in parts]) if parts else empty for k in range(6)]
    return _Frames(*columns, skipped_bytes=skipped, skipped_stretches=stretches)


# -- unpacking ----------------------------------------------------------------------------
def _wire_dtype(cls) -> np.dtype:
    """A message's payload layout (pymavlink's ``unpacker`` format, fields in wire
    order) as a numpy structured type."""
    codes = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
    formats = []
    for count, code in codes:
        if code == "s":
            formats.append(f"S{count or 1}")
        elif count and int(count) > 1:
            formats.append((f"<{_STRUCT_TO_NUMPY[code]}", (int(count),)))
        else:
            formats.append(f"<{_STRUCT_TO_NUMPY[code]}")
    dtype = np.dtype({"names": list(cls.ordered_fieldnames), "formats": formats})
    if dtype.itemsize != cls.unpacker.size:  # a pymavlink whose layouts we misread
        raise RuntimeError(f"{cls.msgname}: numpy layout {dtype.itemsize} bytes, "
                           f"pymavlink's {cls.unpacker.size}")
    return dtype


def _unpack(raw: np.ndarray, frames: _Frames, which: np.ndarray, cls) -> np.ndarray:
    """The payloads of ``frames[which]`` (all one message) unpacked with the message's
    wire layout; MAVLink 2 trims trailing zero bytes, so short payloads are zero-filled."""
    dtype = _wire_dtype(cls)
    width = dtype.itemsize
    payload_len = frames.payload_len[which]
    payload = rows_at(raw, frames.start[which] + frames.header[which], width)
    for length in np.flatnonzero(np.bincount(payload_len, minlength=width)[:width]).tolist():
        rows = payload_len == length
        if rows.all():
            payload[:, length:] = 0
        else:
            payload[rows, length:] = 0
    return payload.view(dtype).reshape(-1)


@dataclass
class _TlogScan:
    """The wanted messages of a tlog: per message name, one row per message
    ``(file_index, stamp_s, sysid, compid, *fields)`` (float64; PARAM_VALUE's and
    NAMED_VALUE_FLOAT's rows, with their names as bytes, in a list), and the framing's
    counts."""

    rows: dict[str, np.ndarray | list[tuple]]
    messages: int = 0
    skipped_bytes: int = 0
    skipped_stretches: int = 0


def _scan_tlog(data: bytes, dialect) -> _TlogScan:
    """Frame the tlog (``_frame_tlog``) and unpack only the wanted messages, with the
    dialect's own wire layout (``unpacker``, ``ordered_fieldnames``); the rest are
    stepped over."""
    frames = _frame_tlog(data, dialect)
    raw = np.frombuffer(data, dtype=np.uint8)
    scan = _TlogScan(rows={}, messages=len(frames), skipped_bytes=frames.skipped_bytes,
                     skipped_stretches=frames.skipped_stretches)
    for name, fields in _TLOG_FIELDS.items():
        cls = dialect.mavlink_map[getattr(dialect, f"MAVLINK_MSG_ID_{name}")]
        which = np.flatnonzero(frames.msgid == cls.id)
        values = _unpack(raw, frames, which, cls)
        # system and component ids: bytes 5, 6 of a MAVLink 2 header, 3, 4 of MAVLink 1
        at = frames.start[which] + frames.header[which] // 2
        sysid, compid = raw[at], raw[at + 1]
        stamp_s = decode_stamps(raw, frames.record[which])
        if name == "PARAM_VALUE":
            scan.rows[name] = list(zip(which.tolist(), stamp_s.tolist(), sysid.tolist(),
                                       compid.tolist(), values["param_id"].tolist(),
                                       values["param_value"].tolist(),
                                       values["param_type"].tolist(), strict=True))
            continue
        if name == "NAMED_VALUE_FLOAT":
            scan.rows[name] = list(zip(which.tolist(), stamp_s.tolist(), sysid.tolist(),
                                       values["time_boot_ms"].tolist(),
                                       values["name"].tolist(), values["value"].tolist(),
                                       strict=True))
            continue
        table = np.empty((4 + len(fields), which.size))  # filled by column, used so
        for k, column in enumerate((which, stamp_s, sysid, compid,
                                    *(values[f] for f in fields))):
            table[k] = column
        scan.rows[name] = table.T
    return scan


@dataclass(frozen=True)
class TlogParameter:
    """One PARAM_VALUE of a tlog as the contract reads it: the record's wall-clock stamp
    (s), the sender, the parameter's name and its value, decoded by its type."""

    stamp_s: float
    system: int
    component: int
    name: str
    value: float


def _sender_autopilots(beats: np.ndarray) -> dict[tuple[int, int], int]:
    """(system, component) -> the MAV_AUTOPILOT of its first HEARTBEAT (the live link
    takes the first too), from ``_scan_tlog``'s HEARTBEAT rows."""
    found: dict[tuple[int, int], int] = {}
    for sys_, comp, autopilot in beats[:, [2, 3, 5]].astype(np.int64).tolist():
        found.setdefault((sys_, comp), autopilot)
    return found


def _parameters(scan: _TlogScan) -> list[TlogParameter]:
    """Every PARAM_VALUE of the scan that the contract takes, in file order, decoded by
    its declared type as its sender packs integers (the autopilot of the sender's
    HEARTBEAT, else of another component of its system, else the contract's bytewise)."""
    from gcs.contract.parameters import read_param_value  # (pymavlink is loaded by now)

    autopilots = _sender_autopilots(scan.rows["HEARTBEAT"])
    of_system: dict[int, int] = {}
    for (sys_, _), autopilot in autopilots.items():
        of_system.setdefault(sys_, autopilot)
    found = []
    for _, stamp, sys_, comp, name, raw, kind in scan.rows["PARAM_VALUE"]:
        autopilot = autopilots.get((sys_, comp), of_system.get(sys_))
        heard = read_param_value(name, raw, kind, autopilot)
        if heard is not None:
            found.append(TlogParameter(stamp, sys_, comp, *heard))
    return found


def tlog_parameters(path: str | Path, data: bytes | None = None) -> list[TlogParameter]:
    """Every PARAM_VALUE of a tlog that the contract takes, in file order, each decoded
    by the type it declares (see the module docstring); refused ones (a bad name, not
    finite, out of the contract's range) are left out, as the live station leaves them.
    ``data``: the file's bytes, if the caller has read them already."""
    path = Path(path)
    if data is None:
        data = read_bytes(path, "a MAVLink telemetry log")
    dialect = import_pymavlink(path, "pymavlink.dialects.v20.all")
    return _parameters(_scan_tlog(data, dialect))


def tlog_packets(path: str | Path) -> tuple[list[tuple[float, bytes]], int]:
    """Every valid packet of a tlog with its wall-clock stamp, in file order, and the
    number of bytes skipped as not MAVLink (what ``gcs replay`` sends)."""
    path = Path(path)
    data = read_bytes(path, "a MAVLink telemetry log")
    dialect = import_pymavlink(path, "pymavlink.dialects.v20.all")
    frames = _frame_tlog(data, dialect)
    stamps = decode_stamps(np.frombuffer(data, dtype=np.uint8), frames.record).tolist()
    packets = [(stamp, data[start:end]) for stamp, start, end
               in zip(stamps, frames.start.tolist(), frames.end.tolist(), strict=True)]
    return packets, frames.skipped_bytes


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
    rate_name = next((n for n in TLOG_RATE_MESSAGES if len(scan.rows[n])), None)
    if rate_name is None:
        raise LogFormatError(
            f"{path}: no body rates: none of {', '.join(TLOG_RATE_MESSAGES)} among its "
            f"{scan.messages} MAVLink messages"
        )
    rates = scan.rows[rate_name]
    index, stamp, sysid, compid = rates[:, 0], rates[:, 1], rates[:, 2], rates[:, 3]

    # The vehicle: the source of most rate messages; then its primary IMU.
    counts = np.bincount((sysid * 256 + compid).astype(np.int64))
    sources = np.flatnonzero(counts)
    vehicle = np.argmax(counts)  # the first of the most frequent, as np.unique's order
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
    if not keep.all():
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
    servo = scan.rows["SERVO_OUTPUT_RAW"]
    ours = (servo[:, 2] == vehicle_sys) & (servo[:, 5] == 0)
    if not ours.all():
        servo = servo[ours]
    component = servo[:, 3] == vehicle_comp
    if component.any() and not component.all():
        servo = servo[component]
    if not servo.size:
        raise LogFormatError(
            f"{path}: no motor commands: no SERVO_OUTPUT_RAW (port 0) from system "
            f"{vehicle_sys}, which sends the {rate_name}"
        )
    # The frame and the motors' outputs: the autopilot's parameters (the HEARTBEAT says
    # only "quadrotor", and which autopilot reads them).
    params = {p.name: p.value for p in _parameters(scan) if p.system == vehicle_sys}
    beats = scan.rows["HEARTBEAT"]
    beats = beats[(beats[:, 2] == vehicle_sys) & (beats[:, 3] == vehicle_comp)]
    autopilot = PX4 if np.any(beats[:, 5] == MAV_AUTOPILOT_PX4) else ARDUPILOT
    found = frame_from_params(params, "parameter", autopilot)
    note = frame_note(found)
    if note:
        notes.append(note)
    outputs = (1, 2, 3, 4) if found is None or found.frame is None else found.channels
    servo_index, servo_stamp = servo[:, 0], servo[:, 1]
    motors = servo[:, [5 + n for n in outputs]]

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

    file_frame = found.frame if found is not None else None
    types = {int(t) for t in np.unique(beats[:, 4])}
    if types and _MAV_TYPE_QUADROTOR not in types:
        names = ", ".join(
            dialect.enums["MAV_TYPE"][t].name if t in dialect.enums["MAV_TYPE"] else str(t)
            for t in sorted(types))
        notes.append(f"the vehicle's HEARTBEAT type is {names}, not MAV_TYPE_QUADROTOR")
    from gcs.contract.estimates import EXCITATION_NAME  # (pymavlink is loaded by now)

    excitation = [(ms / 1000.0, value == 1.0)
                  for _, _, sys_, ms, key, value in scan.rows["NAMED_VALUE_FLOAT"]
                  if sys_ == vehicle_sys and key.split(b"\0", 1)[0] == EXCITATION_NAME.encode()
                  and value in (0.0, 1.0)]
    log = finish(path, rate_t[held], signals, file_frame=file_frame, frame=frame,
                 rejected_rows=rejected, notes=notes)
    return dataclasses.replace(log, params=params, excitation=tuple(excitation))


register_reader((".tlog",), read_tlog)
