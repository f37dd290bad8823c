"""Flight-log readers behind one interface: a file in, a clean ``FlightLog`` out.

A ``FlightLog`` holds what the estimators consume (``gcs.estimator.model.SIGNALS``):
time t in seconds and, per sample, the body rates p, q, r (rad/s, FRD) and the motor
commands u1..u4 (PWM microseconds), with a record of what was cleaned on the way.

``read_log(path)`` picks a reader by the file's suffix from a small registry
(``register_reader``): CSV (``.csv``), MAVLink telemetry log (``.tlog``) and ArduPilot
DataFlash (``.bin``). Every reader ends in ``build_log``, which applies the same
cleaning to any source:

- rows with a non-finite value, or out of physical range (|rate| > 35 rad/s, beyond
  any gyro's range; PWM outside 800-2200 us), are dropped and counted;
- rows out of time order are sorted (stably); rows repeating an earlier timestamp are
  dropped (the first in file order is kept) and counted; each is noted.

CSV (``.csv``): a header naming at least ``t,p,q,r,u1,u2,u3,u4`` (case-insensitive,
any order, extra columns ignored; units s, rad/s, us), then one sample per line.
Lines starting with ``#`` and blank lines are skipped; a row that does not parse
(wrong field count, text where a number belongs) is dropped and counted.

The two binary formats are sampled by the gyro: one sample per rate message, paired
with the latest motor command at or before it (zero-order hold, as the motors hold
it); rate samples before the first motor command have none and are dropped (counted).
Both are decoded with pymavlink's definitions of the formats (imported on first use,
MAVLINK20=1 set first); the readers walk the files themselves, so that bytes that do
not decode are skipped and counted in ``notes``, never fatal, and a long log is fast.

MAVLink telemetry log (``.tlog``, as pymavlink and MAVProxy write it: each packet after
an 8-byte big-endian microsecond receive stamp; MAVLink 1 or 2, signed or not):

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

Each packet is checked by its CRC (with the ``all`` dialect's CRC_EXTRA); only the few
messages above are unpacked (with the dialect's own wire layout), the rest are stepped
over: about 400k packets/s, 7x pymavlink's ``mavlogfile``. That reader is not used: it
can lose good packets after a corrupt one, and ``mavutil.mavlink_connection`` runs a
file whose path contains ``/bin/`` and takes a path with ``:`` for a network address.

ArduPilot DataFlash (``.bin``; formats as pymavlink's ``DFReader`` reads them):

- rates from the primary IMU: the ``IMU`` message (``I`` = 0 in newer logs, where all
  IMUs share it; IMU2, IMU3 of older logs are not used), GyrX, GyrY, GyrZ in rad/s;
- motors from RCOU C1..C4 (Ch1..Ch4 or Chan1..Chan4 in older logs), us;
- t from TimeUS (TimeMS in older logs), the autopilot's time since boot;
- frame from PARM FRAME_CLASS (1 = quad) / FRAME_TYPE, or FRAME in older logs (0 =
  plus, 1 = X, numbered as ArduCopter), else None. Other layouts (H, V, BetaFlight X...)
  number or spin their motors differently and give None, with a note.

The file is walked message by message, the FMT definitions parsed as they come (into
pymavlink ``DFFormat`` objects: its struct codes and multipliers); a corrupt stretch
is skipped to the next message start and counted (pymavlink's own index stops at the
first message of an undefined type, and prints a line per skipped byte). The wanted
messages are then unpacked vectorized at their offsets: the 243 s log in
``shared/data`` reads in about 0.04 s.

A reader's ``frame`` argument applies only when the file does not say its frame.
"""

from __future__ import annotations

import csv
import importlib
import os
import re
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.estimator.model import FRAMES, MAX_RATE_RAD_S, PWM_RANGE_US, RATE_SIGNALS, SIGNALS

TIME_COLUMN = "t"
CSV_COLUMNS = (TIME_COLUMN, *SIGNALS)

_N_RATES = len(RATE_SIGNALS)


class LogFormatError(ValueError):
    """The file cannot be read as a flight log (the message says why)."""


@dataclass(frozen=True)
class FlightLog:
    """A cleaned flight record.

    t:             (N,) seconds, float64, strictly increasing.
    signals:       (N, 7) float64 in ``SIGNALS`` order: p, q, r (rad/s), u1..u4 (us).
    frame:         ``"plus"``, ``"x"`` or None if unknown.
    source:        where it was read from.
    rejected_rows: input rows not in the log, for any reason (see ``notes``).
    notes:         what was cleaned, in words.
    """

    t: np.ndarray
    signals: np.ndarray
    frame: str | None
    source: str
    rejected_rows: int = 0
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        signals = np.array(self.signals, dtype=np.float64)
        if signals.shape != (t.size, len(SIGNALS)):
            raise ValueError(
                f"signals must be (N, {len(SIGNALS)}) matching t (N={t.size}); "
                f"got {signals.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(signals))):
            raise ValueError("a flight log holds finite values only")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError("t must be strictly increasing")
        if self.frame is not None and self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES} or None, got {self.frame!r}")
        if self.rejected_rows < 0:
            raise ValueError("rejected_rows cannot be negative")
        t.setflags(write=False)
        signals.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "signals", signals)
        object.__setattr__(self, "notes", tuple(self.notes))

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def column(self, name: str) -> np.ndarray:
        """One signal by name (``"p"``, ``"u2"``...) or ``"t"``."""
        if name == TIME_COLUMN:
            return self.t
        return self.signals[:, SIGNALS.index(name)]


def build_log(
    t: np.ndarray,
    signals: np.ndarray,
    *,
    source: str,
    frame: str | None = None,
    rejected_rows: int = 0,
    notes: Iterable[str] = (),
) -> FlightLog:
    """Clean raw samples into a ``FlightLog`` (the shared last step of every reader).

    ``rejected_rows`` and ``notes`` carry what the reader itself already dropped
    (e.g. unparseable rows); this adds the range, order and duplicate screening.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    signals = np.asarray(signals, dtype=np.float64).reshape(t.size, len(SIGNALS))
    notes = list(notes)
    rejected = int(rejected_rows)

    finite = np.isfinite(t) & np.all(np.isfinite(signals), axis=1)
    if not finite.all():
        count = int((~finite).sum())
        notes.append(f"dropped {_rows(count)} with NaN or infinite values")
        rejected += count
    with np.errstate(invalid="ignore"):
        rates_ok = np.all(np.abs(signals[:, :_N_RATES]) <= MAX_RATE_RAD_S, axis=1)
        motors = signals[:, _N_RATES:]
        pwm_ok = np.all((motors >= PWM_RANGE_US[0]) & (motors <= PWM_RANGE_US[1]), axis=1)
    in_range = finite & rates_ok & pwm_ok
    out_of_range = finite & ~in_range
    if out_of_range.any():
        count = int(out_of_range.sum())
        notes.append(
            f"dropped {_rows(count)} out of range (|rate| > {MAX_RATE_RAD_S:g} rad/s or PWM "
            f"outside {PWM_RANGE_US[0]:g}-{PWM_RANGE_US[1]:g} us)"
        )
        rejected += count
    t, signals = t[in_range], signals[in_range]

    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")  # stable: equal times keep file order
        t, signals = t[order], signals[order]
        notes.append("rows were out of time order; sorted by t")
    if t.size > 1:
        repeated = np.concatenate(([False], np.diff(t) == 0))
        if repeated.any():
            count = int(repeated.sum())
            notes.append(f"dropped {_rows(count)} repeating an earlier timestamp (kept the first)")
            rejected += count
            t, signals = t[~repeated], signals[~repeated]
    return FlightLog(t, signals, frame, source, rejected, tuple(notes))


def _rows(count: int) -> str:
    return f"{count} row" if count == 1 else f"{count} rows"


# -- the registry ------------------------------------------------------------------------
Reader = Callable[[Path, str | None], FlightLog]
"""``reader(path, frame) -> FlightLog``; raises ``LogFormatError`` on a bad file."""

_READERS: dict[str, Reader] = {}


def _normalized_suffix(suffix: str) -> str:
    suffix = suffix.strip().lower()
    if not suffix or suffix == ".":
        raise ValueError("a reader needs a non-empty suffix such as '.csv'")
    return suffix if suffix.startswith(".") else "." + suffix


def register_reader(
    suffixes: str | Iterable[str], reader: Reader, *, replace: bool = False
) -> None:
    """Make ``read_log`` use ``reader`` for files ending in any of ``suffixes``
    (case-insensitive; multi-part suffixes such as ``.csv.gz`` work, the longest match
    wins). Registering a suffix twice is refused unless ``replace``."""
    if isinstance(suffixes, str):
        suffixes = (suffixes,)
    normalized = [_normalized_suffix(s) for s in suffixes]
    if not normalized:
        raise ValueError("register at least one suffix")
    taken = [s for s in normalized if s in _READERS and not replace]
    if taken:
        raise ValueError(f"a reader is already registered for {taken}; pass replace=True")
    for s in normalized:
        _READERS[s] = reader


def supported_suffixes() -> tuple[str, ...]:
    return tuple(sorted(_READERS))


def read_log(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read any supported flight log; ``frame`` (``"plus"``/``"x"``) if the file does
    not say. Raises ``LogFormatError`` for an unsupported or malformed file and
    ``FileNotFoundError`` if there is none."""
    path = Path(path)
    if frame is not None and frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES} or None, got {frame!r}")
    name = path.name.lower()
    matches = [s for s in _READERS if name.endswith(s)]
    if not matches:
        supported = ", ".join(supported_suffixes()) or "none"
        raise LogFormatError(
            f"{path}: no reader for this file type ({path.suffix or 'no suffix'}); "
            f"supported: {supported}"
        )
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    return _READERS[max(matches, key=len)](path, frame)


# -- CSV ---------------------------------------------------------------------------------
def read_csv_log(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read a CSV with columns ``t,p,q,r,u1,u2,u3,u4`` (see the module docstring)."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:  # -sig: tolerate a BOM
            lines = (line for line in f if line.strip() and not line.lstrip().startswith("#"))
            reader = csv.reader(lines)
            header = next(reader, None)
            if header is None:
                raise LogFormatError(f"{path}: the file is empty (expected a header row "
                                     f"{','.join(CSV_COLUMNS)})")
            columns = _csv_columns(path, header)
            rows = list(reader)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise LogFormatError(f"{path}: not a text CSV log ({exc})") from None
    if not rows:
        raise LogFormatError(f"{path}: the file has a header but no data rows")

    width = len(header)
    data = np.full((len(rows), len(CSV_COLUMNS)), np.nan)
    unparseable = np.zeros(len(rows), dtype=bool)
    for i, row in enumerate(rows):
        if len(row) != width:
            unparseable[i] = True
            continue
        try:
            data[i] = [float(row[c]) for c in columns]
        except ValueError:
            unparseable[i] = True
    notes = []
    if unparseable.any():
        count = int(unparseable.sum())
        first = int(np.argmax(unparseable))
        notes.append(f"dropped {_rows(count)} that did not parse (first: data row {first + 1})")
    data = data[~unparseable]
    log = build_log(
        data[:, 0],
        data[:, 1:],
        source=str(path),
        frame=frame,
        rejected_rows=int(unparseable.sum()),
        notes=notes,
    )
    if len(log) == 0:
        raise LogFormatError(
            f"{path}: no usable rows; all {len(rows)} were rejected ({'; '.join(log.notes)})"
        )
    return log


def _csv_columns(path: Path, header: list[str]) -> list[int]:
    """Index of each of ``CSV_COLUMNS`` in the header (case-insensitive)."""
    names = [h.strip().lower() for h in header]
    missing = [c for c in CSV_COLUMNS if c not in names]
    if missing:
        raise LogFormatError(
            f"{path}: missing column(s) {', '.join(missing)}; the header has "
            f"{', '.join(h.strip() for h in header)}; expected {','.join(CSV_COLUMNS)} "
            f"(s, rad/s, us)"
        )
    repeated = sorted({c for c in CSV_COLUMNS if names.count(c) > 1})
    if repeated:
        raise LogFormatError(f"{path}: column(s) {', '.join(repeated)} appear more than once")
    return [names.index(c) for c in CSV_COLUMNS]


def write_csv_log(log: FlightLog, path: str | Path) -> Path:
    """Write ``log`` as a CSV that ``read_csv_log`` reads back exactly."""
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        for t, row in zip(log.t.tolist(), log.signals.tolist(), strict=True):
            writer.writerow([repr(t), *(repr(v) for v in row)])  # repr: exact round trip
    return path



# -- shared by the MAVLink and DataFlash readers -----------------------------------------
def _zero_order_hold(
    rate_t: np.ndarray, motor_t: np.ndarray, motors: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair each rate sample with the latest motor command at or before it.

    Returns ``(held, values, age_s)``: ``held[i]`` is False for rate samples before the
    first motor command (they have none), ``values`` the (held.sum(), 4) commands of the
    others and ``age_s`` how old each held command is. Equal times pair (a command
    logged in the same tick as the rate counts); of commands sharing one time, the last
    in file order holds.
    """
    order = np.argsort(motor_t, kind="stable")
    motor_t, motors = motor_t[order], motors[order]
    index = np.searchsorted(motor_t, rate_t, side="right") - 1
    held = index >= 0
    index = index[held]
    return held, motors[index], rate_t[held] - motor_t[index]


def _hold_notes(
    held: np.ndarray, age_s: np.ndarray, motor_t: np.ndarray, rate_name: str, motor_name: str
) -> list[str]:
    notes = []
    before = int((~held).sum())
    if before:
        notes.append(f"dropped {_rows(before)} of {rate_name} before the first {motor_name} "
                     f"(no motor command to pair with)")
    interval = float(np.median(np.diff(np.sort(motor_t)))) if motor_t.size > 1 else 0.0
    limit = max(0.1, 5.0 * interval)
    stale = age_s > limit
    if stale.any():
        notes.append(
            f"{_rows(int(stale.sum()))} hold a {motor_name} command older than {limit:.3g} s "
            f"(longest {float(age_s.max()):.3g} s): gaps in the motor commands"
        )
    return notes


_FRAME_TYPES = {0: "plus", 1: "x"}
"""ArduCopter FRAME (<= 3.4) and FRAME_TYPE (3.5+) values that are this project's frames
(X numbered as ArduCopter: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right)."""
_OTHER_FRAME_TYPES = {
    2: "V", 3: "H", 4: "V-tail", 5: "A-tail", 10: "Y6B", 11: "Y6F", 12: "BetaFlight X",
    13: "DJI X", 14: "clockwise X", 15: "I", 18: "BetaFlight X reversed", 19: "Y4",
}
_FRAME_CLASSES = {
    0: "undefined", 1: "quad", 2: "hexa", 3: "octa", 4: "octaquad", 5: "Y6", 6: "heli",
    7: "tri", 8: "single copter", 9: "coax copter", 10: "bicopter", 11: "dual heli",
    12: "dodecahexa", 13: "heli quad", 14: "deca",
}


def _frame_from_params(params: dict[str, float], where: str) -> tuple[str | None, str | None]:
    """ArduPilot's frame parameters -> (``"plus"``, ``"x"`` or None, a note or None).

    FRAME_CLASS (1 = quad) with FRAME_TYPE in newer firmware, FRAME in older; both use
    0 = plus, 1 = X. Other layouts (H, V, BetaFlight X...) number or spin their motors
    differently from this project's frames, so they give None and say why.
    """
    if "FRAME_CLASS" in params:
        frame_class = int(params["FRAME_CLASS"])
        if frame_class != 1:
            name = _FRAME_CLASSES.get(frame_class, "unknown")
            return None, (f"{where} FRAME_CLASS = {frame_class} ({name}) is not a quadrotor; "
                          f"frame unknown")
        if "FRAME_TYPE" not in params:
            return None, f"{where} FRAME_CLASS = 1 (quad) but no FRAME_TYPE; frame unknown"
        key = "FRAME_TYPE"
    elif "FRAME" in params:
        key = "FRAME"
    else:
        return None, None
    value = int(params[key])
    frame = _FRAME_TYPES.get(value)
    if frame is None:
        name = _OTHER_FRAME_TYPES.get(value, "unknown")
        return None, (f"{where} {key} = {value} ({name}) is neither plus nor X as numbered "
                      f"here; frame unknown (give it with --frame)")
    return frame, f"frame {frame} from {where} {key} = {value}"


def _finish(
    path: Path,
    t: np.ndarray,
    signals: np.ndarray,
    *,
    file_frame: str | None,
    frame: str | None,
    rejected_rows: int,
    notes: list[str],
) -> FlightLog:
    """The common end of the binary readers: the frame, then ``build_log``'s cleaning."""
    if file_frame is not None and frame is not None and frame != file_frame:
        notes.append(f"the log says frame {file_frame}; the frame given ({frame}) is not used")
    log = build_log(t, signals, source=str(path), frame=file_frame or frame,
                    rejected_rows=rejected_rows, notes=notes)
    if len(log) == 0:
        raise LogFormatError(
            f"{path}: no usable samples; all {t.size} were rejected ({'; '.join(log.notes)})"
        )
    return log


def _pymavlink(path: Path, module: str):
    """Import a pymavlink module on first use (MAVLink 2 selected before the import, as
    pymavlink reads MAVLINK20 when ``mavutil`` is first imported)."""
    os.environ.setdefault("MAVLINK20", "1")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise LogFormatError(
            f"{path}: reading this log needs pymavlink ({exc}); pip install pymavlink"
        ) from None


# -- MAVLink telemetry log (.tlog) -------------------------------------------------------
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
_TLOG_STAMP_BYTES = 8  # big-endian uint64, microseconds since 1970, before every packet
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
    while pos + _TLOG_STAMP_BYTES + 8 <= size:  # 8: the shortest packet (MAVLink 1, empty)
        start = pos + _TLOG_STAMP_BYTES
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
            new_pos = found.start() - _TLOG_STAMP_BYTES if found else size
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
        stamp_s = int.from_bytes(data[pos:start], "big") * 1e-6
        scan.rows[name].append(
            (scan.messages, stamp_s, sysid, compid, *(values[i] for i in picks))
        )
    return scan


def tlog_packets(path: str | Path) -> tuple[list[tuple[float, bytes]], int]:
    """Every valid packet of a tlog with its wall-clock stamp, in file order, and the
    number of bytes skipped as not MAVLink (what ``gcs replay`` sends)."""
    path = Path(path)
    data = _read_bytes(path, "a MAVLink telemetry log")
    dialect = _pymavlink(path, "pymavlink.dialects.v20.all")
    scan = _TlogScan(rows={})
    packets = [(int.from_bytes(data[pos:start], "big") * 1e-6, data[start:end])
               for pos, start, end, *_ in _walk_tlog(data, dialect, scan)]
    return packets, scan.skipped_bytes


def _unwrap(raw: np.ndarray, modulus: float) -> np.ndarray:
    """Undo the wrap-around of an unsigned counter (a step back of over half the range)."""
    if raw.size < 2:
        return raw.astype(np.float64)
    steps = np.diff(raw.astype(np.float64))
    wraps = np.concatenate(([0.0], np.cumsum(np.where(steps < -modulus / 2, modulus, 0.0))))
    return raw + wraps


def _read_bytes(path: Path, expected: str) -> bytes:
    data = path.read_bytes()
    if not data:
        raise LogFormatError(f"{path}: the file is empty (expected {expected})")
    return data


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
    data = _read_bytes(path, "a MAVLink telemetry log")
    dialect = _pymavlink(path, "pymavlink.dialects.v20.all")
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
            notes.append(f"dropped {_rows(count)} of HIGHRES_IMU whose fields_updated does "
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

    held, values, age = _zero_order_hold(rate_t, motor_t, motors)
    notes += _hold_notes(held, age, motor_t, rate_name, "SERVO_OUTPUT_RAW")
    rejected += int((~held).sum())
    signals = np.column_stack([gyro[held], values])

    # The frame: ArduPilot's frame parameters; the HEARTBEAT says only "quadrotor".
    params = {}
    for _, _, sys_, _, name, value in scan.rows["PARAM_VALUE"]:
        if sys_ == vehicle_sys:
            params[name.split(b"\0", 1)[0].decode("ascii", "replace")] = value
    file_frame, frame_note = _frame_from_params(params, "parameter")
    if frame_note:
        notes.append(frame_note)
    types = {int(r[4]) for r in scan.rows["HEARTBEAT"] if (r[2], r[3]) == (vehicle_sys,
                                                                           vehicle_comp)}
    if types and _MAV_TYPE_QUADROTOR not in types:
        names = ", ".join(
            dialect.enums["MAV_TYPE"][t].name if t in dialect.enums["MAV_TYPE"] else str(t)
            for t in sorted(types))
        notes.append(f"the vehicle's HEARTBEAT type is {names}, not MAV_TYPE_QUADROTOR")
    return _finish(path, rate_t[held], signals, file_frame=file_frame, frame=frame,
                   rejected_rows=rejected, notes=notes)


# -- ArduPilot DataFlash (.bin) ----------------------------------------------------------
_DF_HEAD = b"\xa3\x95"  # every message: A3 95 <type>, then its body
_DF_FMT_TYPE = 0x80  # FMT: the message that defines the others
_DF_NUMPY = {
    "b": "i1", "B": "u1", "e": "f2", "h": "i2", "H": "u2", "i": "i4", "I": "u4",
    "f": "f4", "d": "f8", "q": "i8", "Q": "u8", "4s": "S4", "16s": "S16", "64s": "S64",
}
"""pymavlink's DataFlash struct codes (``DFReader.FORMAT_TO_STRUCT``) as numpy types."""
_DF_RCOU_NAMES = ("C{}", "Ch{}", "Chan{}")  # RCOU channel columns: 3.5+, 3.3-3.4, older
_DF_CHUNK = 65536


@dataclass
class _DataflashIndex:
    """Where each message is: ``offsets[fmt]`` lists the start of every message of one
    format (pymavlink ``DFFormat``), in file order; ``formats`` every format by name."""

    formats: dict[str, list]
    offsets: dict[int, list[int]]
    messages: int = 0
    skipped_bytes: int = 0
    skipped_stretches: int = 0
    bad_formats: int = 0


def _index_dataflash(data: bytes, dfreader) -> _DataflashIndex:
    """Walk the messages, reading the FMT definitions (as pymavlink ``DFFormat``) as
    they come. A byte that does not start a known message is skipped up to the next
    ``A3 95`` and counted: unlike pymavlink's own index, which stops at the first
    message of an undefined type, a corrupt stretch costs only itself."""
    size = len(data)
    raw = np.frombuffer(data, dtype=np.uint8)
    heads = np.flatnonzero((raw[:-2] == 0xA3) & (raw[1:-1] == 0x95)).tolist()
    fmt_fmt = dfreader.DFFormat(_DF_FMT_TYPE, "FMT", 89, "BBnNZ",
                                "Type,Length,Name,Format,Columns")
    fmt_unpack = struct.Struct(fmt_fmt.msg_struct).unpack_from
    by_type = {_DF_FMT_TYPE: fmt_fmt}
    index = _DataflashIndex(formats={"FMT": [fmt_fmt]}, offsets={id(fmt_fmt): []})
    pos = k = 0
    in_gap = False
    n_heads = len(heads)
    while True:
        while k < n_heads and heads[k] < pos:  # heads inside bodies are not messages
            k += 1
        start = heads[k] if k < n_heads else size
        if start > pos:
            index.skipped_bytes += start - pos
            index.skipped_stretches += not in_gap
            in_gap = True
            pos = start
        if k >= n_heads:
            break
        fmt = by_type.get(data[pos + 2])
        if fmt is None or pos + fmt.len > size:  # an undefined type, or cut short
            k += 1
            continue  # counted as skipped when the next head is found
        if fmt is fmt_fmt:
            new = _dataflash_format(dfreader, fmt_unpack(data, pos + 3), by_type)
            if new is None:
                index.bad_formats += 1
                k += 1
                continue
            if new is not by_type.get(new.type):
                by_type[new.type] = new
                index.formats.setdefault(new.name, []).append(new)
                index.offsets[id(new)] = []
        index.offsets[id(fmt)].append(pos)
        index.messages += 1
        in_gap = False
        pos += fmt.len
    return index


def _dataflash_format(dfreader, fields: tuple, by_type: dict):
    """An FMT message's fields -> a pymavlink ``DFFormat``, the one already defined if
    it is the same again, or None if it is corrupt (bad characters, wrong length)."""
    type_id, length, name, fmt, columns = fields
    try:
        name, fmt, columns = (dfreader.null_term(v) for v in (name, fmt, columns))
        old = by_type.get(type_id)
        if old is not None and (old.name, old.len, old.format, ",".join(old.columns)) == (
                name, length, fmt, columns):
            return old
        new = dfreader.DFFormat(type_id, name, length, fmt, columns)
        if type_id == _DF_FMT_TYPE or struct.calcsize(new.msg_struct) + 3 != length:
            return None
        if len(new.columns) != len(new.msg_fmts) or not name.isprintable():
            return None
    except Exception:  # DFFormat raises a bare Exception for an unknown format character
        return None
    return new


def _dataflash_columns(
    path: Path, data: bytes, index: _DataflashIndex, name: str, columns: Iterable[str]
) -> dict[str, np.ndarray] | None:
    """``columns`` of every ``name`` message, in file order, as float64 (strings as
    bytes), unpacked vectorized at the indexed offsets with the format's multipliers
    applied as pymavlink applies them. None if the log has no such message or a column
    is missing from its format."""
    raw = np.frombuffer(data, dtype=np.uint8)
    columns = tuple(columns)
    parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    for fmt in index.formats.get(name, []):
        offsets = np.asarray(index.offsets[id(fmt)], dtype=np.int64)
        if not offsets.size or not all(c in fmt.columns for c in columns):
            continue
        codes = re.findall(r"\d*[a-zA-Z?]", fmt.msg_struct.lstrip("<"))
        try:
            dtype = np.dtype({"names": fmt.columns,
                              "formats": ["<" + _DF_NUMPY[c] for c in codes]})
        except (KeyError, ValueError) as exc:
            raise LogFormatError(f"{path}: unsupported {name} format {fmt.format!r} "
                                 f"({','.join(fmt.columns)}): {exc}") from None
        body = np.empty((offsets.size, fmt.len - 3), dtype=np.uint8)
        span = np.arange(3, fmt.len)  # the body, after the A3 95 <type> header
        for i in range(0, offsets.size, _DF_CHUNK):  # chunks bound the index array
            chunk = offsets[i:i + _DF_CHUNK]
            body[i:i + chunk.size] = raw[chunk[:, None] + span]
        table = body.view(dtype).reshape(-1)
        out = {}
        for c in columns:
            values = table[c]
            mult = fmt.msg_mults[fmt.colhash[c]]
            if values.dtype.kind != "S":
                values = values.astype(np.float64)
                if mult is not None:  # as pymavlink: 1e2 and 1e7 are exact, 1e-2 is not
                    values = values / (1.0 / mult) if 0.0 < mult < 1.0 else values * mult
            out[c] = values
        parts.append((offsets, out))
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0][1]
    order = np.argsort(np.concatenate([p[0] for p in parts]), kind="stable")
    return {c: np.concatenate([p[1][c] for p in parts])[order] for c in columns}


def _dataflash_time_column(path: Path, index: _DataflashIndex, name: str) -> str:
    fmts = index.formats.get(name, [])
    if any("TimeUS" in f.columns for f in fmts):
        return "TimeUS"
    if any("TimeMS" in f.columns for f in fmts):
        return "TimeMS"
    raise LogFormatError(f"{path}: {name} has no TimeUS or TimeMS column "
                         f"({', '.join(fmts[0].columns) if fmts else 'no format'})")


def read_dataflash_log(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read an ArduPilot DataFlash log (``.bin``).

    Body rates from the primary IMU (the ``IMU`` message; instance ``I`` = 0 where
    logged; IMU2, IMU3 are not used): GyrX, GyrY, GyrZ in rad/s. Motor commands u1..u4
    from RCOU C1..C4 (Ch1..Ch4, Chan1..Chan4 in older logs), us, held from the latest at
    or before each IMU sample. Times from TimeUS (TimeMS in older logs). Frame from
    PARM FRAME_CLASS / FRAME_TYPE, or FRAME in older logs (0 = plus, 1 = X), else
    ``frame``. Corrupt bytes are skipped and counted in the notes.
    """
    path = Path(path)
    data = _read_bytes(path, "an ArduPilot DataFlash log")
    dfreader = _pymavlink(path, "pymavlink.DFReader")
    index = _index_dataflash(data, dfreader)
    if len(index.formats) == 1:  # only the built-in FMT
        raise LogFormatError(
            f"{path}: not an ArduPilot DataFlash log (no FMT message in {len(data)} bytes)"
        )
    notes = []
    if index.skipped_bytes:
        plural = "es" if index.skipped_stretches > 1 else ""
        notes.append(f"skipped {index.skipped_bytes} bytes that are not DataFlash messages "
                     f"({index.skipped_stretches} stretch{plural})")
    if index.bad_formats:
        notes.append(f"ignored {index.bad_formats} corrupt FMT message(s); the messages "
                     f"they define are skipped")
    corrupt = (f"; {index.bad_formats} corrupt FMT message(s) were ignored"
               if index.bad_formats else "")
    if "IMU" not in index.formats:
        raise LogFormatError(
            f"{path}: no IMU messages; an ArduPilot DataFlash log without gyro data "
            f"({len(index.formats)} message types, {index.messages} messages{corrupt})"
        )
    imu_time = _dataflash_time_column(path, index, "IMU")
    instanced = all("I" in f.columns for f in index.formats["IMU"])
    imu = _dataflash_columns(path, data, index, "IMU",
                             (imu_time, "GyrX", "GyrY", "GyrZ", *("I",) * instanced))
    if imu is None or not imu[imu_time].size:
        raise LogFormatError(f"{path}: no IMU messages with {imu_time}, GyrX, GyrY, GyrZ")
    if "RCOU" not in index.formats:
        raise LogFormatError(f"{path}: no RCOU messages (motor outputs) in the log{corrupt}")
    rcou_columns = index.formats["RCOU"][0].columns
    pattern = next((p for p in _DF_RCOU_NAMES
                    if all(p.format(i) in rcou_columns for i in range(1, 5))), None)
    if pattern is None:
        raise LogFormatError(f"{path}: RCOU has no channel columns C1..C4 "
                             f"({', '.join(rcou_columns)})")
    rcou_time = _dataflash_time_column(path, index, "RCOU")
    channels = tuple(pattern.format(i) for i in range(1, 5))
    rcou = _dataflash_columns(path, data, index, "RCOU", (rcou_time, *channels))
    if rcou is None or not rcou[rcou_time].size:
        raise LogFormatError(f"{path}: no RCOU messages with {rcou_time}, "
                             f"{', '.join(channels)}")

    if instanced:  # newer logs: every IMU in one message, instance I
        primary = imu["I"].min()
        count = np.unique(imu["I"]).size
        if count > 1:
            notes.append(f"used IMU instance {int(primary)} only (the primary; the log has "
                         f"{count})")
        keep = imu["I"] == primary
        imu = {c: v[keep] for c, v in imu.items()}
    secondary = sorted(n for n in index.formats
                       if re.fullmatch(r"IMU\d", n)
                       and any(index.offsets[id(f)] for f in index.formats[n]))
    if secondary:
        notes.append(f"used the primary IMU only ({', '.join(secondary)} not used)")
    unit = 1e-6 if imu_time == "TimeUS" else 1e-3
    rate_t = imu[imu_time] * unit
    gyro = np.column_stack([imu["GyrX"], imu["GyrY"], imu["GyrZ"]])
    motor_t = rcou[rcou_time] * (1e-6 if rcou_time == "TimeUS" else 1e-3)
    motors = np.column_stack([rcou[c] for c in channels])

    held, values, age = _zero_order_hold(rate_t, motor_t, motors)
    notes += _hold_notes(held, age, motor_t, "IMU", "RCOU")
    signals = np.column_stack([gyro[held], values])

    params = {}
    parm = _dataflash_columns(path, data, index, "PARM", ("Name", "Value"))
    if parm is not None:
        for name, value in zip(parm["Name"].tolist(), parm["Value"].tolist(), strict=True):
            params[name.split(b"\0", 1)[0].decode("ascii", "replace")] = float(value)
    file_frame, frame_note = _frame_from_params(params, "PARM")
    if frame_note:
        notes.append(frame_note)
    return _finish(path, rate_t[held], signals, file_frame=file_frame, frame=frame,
                   rejected_rows=int((~held).sum()), notes=notes)


register_reader((".csv",), read_csv_log)
register_reader((".tlog",), read_tlog)
register_reader((".bin",), read_dataflash_log)

__all__ = [
    "CSV_COLUMNS",
    "FlightLog",
    "LogFormatError",
    "TLOG_RATE_MESSAGES",
    "build_log",
    "read_csv_log",
    "read_dataflash_log",
    "read_log",
    "read_tlog",
    "register_reader",
    "supported_suffixes",
    "write_csv_log",
]
