"""ArduPilot DataFlash logs (``.bin``), as the autopilot writes them to its SD card.

The format, as pymavlink's ``DFReader`` reads it: a sequence of messages, each
``A3 95 <type>`` then a fixed-length little-endian body; the layout of each type
(struct codes, column names, multipliers) is defined in the log itself by FMT messages
(type 0x80), which may come at any point before their first use and may redefine a
type. There is no length field and no checksum. What is read:

- rates from the primary IMU: the ``IMU`` message (``I`` = 0 in newer logs, where all
  IMUs share it; IMU2, IMU3 of older logs are not used), GyrX, GyrY, GyrZ in rad/s;
- motors from the RCOU channels (C1.., Ch1.. or Chan1.. in older logs) that drive
  motors 1..4 (SERVOn_FUNCTION 33..36, else the first four), put in our motor order, us;
- t from TimeUS (TimeMS in older logs), the autopilot's time since boot;
- frame from PARM FRAME_CLASS (1 = quad) / FRAME_TYPE, or FRAME in older logs (0 =
  plus, 1 = X; ``gcs.contract.autopilots``), else None. Other layouts (H, V,
  BetaFlight X...) number or spin their motors differently and give None, with a note.

The file is walked message by message, the FMT definitions parsed as they come (into
pymavlink ``DFFormat`` objects: its struct codes and multipliers); a corrupt stretch
is skipped to the next message start and counted (pymavlink's own index stops at the
first message of an undefined type, and prints a line per skipped byte). Between two
FMT messages the layout of every type is fixed, so there the walk checks every
``A3 95`` head at once with numpy and takes runs of back-to-back messages in one step,
going message by message only where a run breaks. The wanted messages are then
unpacked vectorized at their offsets.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
from gcs.logs.flightlog import FlightLog, LogFormatError, register_reader

_DF_HEAD = b"\xa3\x95"  # every message: A3 95 <type>, then its body
_DF_FMT_TYPE = 0x80  # FMT: the message that defines the others
_DF_NUMPY = {
    "b": "i1", "B": "u1", "e": "f2", "h": "i2", "H": "u2", "i": "i4", "I": "u4",
    "f": "f4", "d": "f8", "q": "i8", "Q": "u8", "4s": "S4", "16s": "S16", "64s": "S64",
}
"""pymavlink's DataFlash struct codes (``DFReader.FORMAT_TO_STRUCT``) as numpy types."""
_DF_RCOU_NAMES = ("C{}", "Ch{}", "Chan{}")  # RCOU channel columns: 3.5+, 3.3-3.4, older


@dataclass
class _DataflashIndex:
    """Where each message is: ``offsets[id(fmt)]`` the start of every message of one
    format (pymavlink ``DFFormat``), in file order (int64); ``formats`` every format by
    name; and what the walk skipped."""

    formats: dict[str, list]
    offsets: dict[int, np.ndarray]
    messages: int = 0
    skipped_bytes: int = 0
    skipped_stretches: int = 0
    bad_formats: int = 0


class _Walk:
    """The walk through a DataFlash file, message by message, the FMT definitions read
    (as pymavlink ``DFFormat``) as they come.

    ``step`` is the sequential walk: from ``pos``, the first ``A3 95`` head that starts
    a message of a defined type that fits in the file (an FMT: one that parses) is the
    next message; the bytes before it are skipped and counted. ``run`` goes faster
    through what lies between two FMT heads (where the layout of every type is fixed):
    it checks all the heads there at once and takes the messages that follow each other
    back to back, from ``pos``; where that chain breaks (an undefined type, a corrupt
    stretch, an FMT), ``step`` takes over. Both give the same index.
    """

    def __init__(self, data: bytes, dfreader) -> None:
        self.data, self.dfreader = data, dfreader
        self.size = len(data)
        raw = np.frombuffer(data, dtype=np.uint8)
        self.raw = raw
        self.heads = np.flatnonzero((raw[:-2] == 0xA3) & (raw[1:-1] == 0x95))
        self.fmt_heads = self.heads[raw[self.heads + 2] == _DF_FMT_TYPE]
        fmt_fmt = dfreader.DFFormat(_DF_FMT_TYPE, "FMT", 89, "BBnNZ",
                                    "Type,Length,Name,Format,Columns")
        self.fmt_fmt = fmt_fmt
        self.fmt_unpack = struct.Struct(fmt_fmt.msg_struct).unpack_from
        self.by_type = {_DF_FMT_TYPE: fmt_fmt}
        self.slots = [fmt_fmt]  # every format defined so far; a message's slot is its format
        self.length = np.zeros(256, dtype=np.int64)  # by type, for run(); 0: undefined
        self.slot = np.zeros(256, dtype=np.int64)
        self.formats: dict[str, list] = {"FMT": [fmt_fmt]}
        self.found: list[tuple[np.ndarray, np.ndarray]] = []  # (starts, slots), in order
        self.pos = 0
        self.in_gap = False
        self.messages = self.skipped_bytes = self.skipped_stretches = self.bad_formats = 0
        self._stretch: tuple | None = None  # run()'s checked heads, until pos passes them

    def _skip_to(self, start: int) -> None:
        if start > self.pos:
            self.skipped_bytes += start - self.pos
            self.skipped_stretches += not self.in_gap
            self.in_gap = True
            self.pos = start

    def _take(self, start: int, slot: int, length: int) -> None:
        self.found.append((np.array([start]), np.array([slot])))
        self.messages += 1
        self.in_gap = False
        self.pos = start + length

    def step(self) -> bool:
        """The next message at or after ``pos`` (False at the end of the file)."""
        heads, data = self.heads, self.data
        k = int(np.searchsorted(heads, self.pos))
        while k < heads.size:  # heads inside bodies are not messages
            head = int(heads[k])
            fmt = self.by_type.get(data[head + 2])
            if fmt is not None and head + fmt.len <= self.size:
                if fmt is not self.fmt_fmt:
                    self._skip_to(head)
                    self._take(head, int(self.slot[fmt.type]), fmt.len)
                    return True
                new = _dataflash_format(self.dfreader, self.fmt_unpack(data, head + 3),
                                        self.by_type)
                if new is not None:
                    self._skip_to(head)
                    self._define(new)
                    self._take(head, 0, fmt.len)
                    return True
                self.bad_formats += 1
            k += 1  # an undefined type, cut short, or a corrupt FMT: skipped
        self._skip_to(self.size)
        return False

    def _define(self, new) -> None:
        if new is self.by_type.get(new.type):
            return  # the same definition again
        self.by_type[new.type] = new
        self.formats.setdefault(new.name, []).append(new)
        self.slots.append(new)
        self.length[new.type] = new.len
        self.slot[new.type] = len(self.slots) - 1
        self._stretch = None  # the layouts changed

    def run(self) -> bool:
        """Messages back to back from ``pos``, before the next FMT head, all at once
        (False if ``pos`` does not start one)."""
        stretch = self._stretch
        if stretch is None or not stretch[0] <= self.pos < stretch[1]:
            stretch = self._stretch = self._check_stretch()
        _, _, starts, ends, slots, last = stretch
        i = int(np.searchsorted(starts, self.pos))
        if i >= starts.size or starts[i] != self.pos:
            return False
        j = int(last[np.searchsorted(last, i)])  # the end of this run of messages
        self.found.append((starts[i:j + 1], slots[i:j + 1]))
        self.messages += j + 1 - i
        self.in_gap = False
        self.pos = int(ends[j])
        return True

    def _check_stretch(self) -> tuple:
        """From ``pos`` to the next FMT head: the heads that start a defined message that
        fits in the file, their ends and slots, and where each run of them ends."""
        lo = self.pos
        hi = self.fmt_heads[np.searchsorted(self.fmt_heads, lo):][:1]
        hi = int(hi[0]) if hi.size else self.size
        heads = self.heads[np.searchsorted(self.heads, lo):np.searchsorted(self.heads, hi)]
        types = self.raw[heads + 2]
        length = self.length[types]
        ok = (length > 0) & (heads + length <= self.size)
        starts, ends = heads[ok], heads[ok] + length[ok]
        last = np.flatnonzero(np.append(ends[:-1] != starts[1:], True))
        return lo, hi, starts, ends, self.slot[types[ok]], last

    def index(self) -> _DataflashIndex:
        starts = np.concatenate([f[0] for f in self.found]) if self.found else np.zeros(0, int)
        slots = np.concatenate([f[1] for f in self.found]) if self.found else np.zeros(0, int)
        order = np.argsort(slots.astype(np.uint32), kind="stable")  # by format (radix)
        bounds = np.searchsorted(slots[order], np.arange(len(self.slots) + 1))
        offsets = {id(fmt): starts[order[bounds[k]:bounds[k + 1]]].astype(np.int64)
                   for k, fmt in enumerate(self.slots)}
        return _DataflashIndex(self.formats, offsets, self.messages, self.skipped_bytes,
                               self.skipped_stretches, self.bad_formats)


def _index_dataflash(data: bytes, dfreader, *, vectorized: bool = True) -> _DataflashIndex:
    """Walk the messages (``_Walk``): a byte that does not start a known message is
    skipped up to the next ``A3 95`` and counted. Unlike pymavlink's own index, which
    stops at the first message of an undefined type, a corrupt stretch costs only
    itself. ``vectorized=False`` takes the sequential walk all the way (the same index,
    slowly)."""
    walk = _Walk(data, dfreader)
    while (vectorized and walk.run()) or walk.step():
        pass
    return walk.index()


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
        body = rows_at(raw, offsets + 3, fmt.len - 3)  # after the A3 95 <type> header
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


class DataflashMessages:
    """An ArduPilot DataFlash log's messages, indexed once: ``columns(name, cols)``
    unpacks one message type's columns (float64, strings as bytes, in file order, the
    format's multipliers applied), ``params()`` the PARM values (the last of each),
    ``texts()`` the MSG texts. What ``read_dataflash_log`` and ``gcs replay`` (the log
    streamed as ArduPilot streams it, ``gcs.telemetry.logstream``) read from."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.data = read_bytes(self.path, "an ArduPilot DataFlash log")
        dfreader = import_pymavlink(self.path, "pymavlink.DFReader")
        self.index = _index_dataflash(self.data, dfreader)
        if len(self.index.formats) == 1:  # only the built-in FMT
            raise LogFormatError(f"{self.path}: not an ArduPilot DataFlash log (no FMT "
                                 f"message in {len(self.data)} bytes)")

    def has(self, name: str) -> bool:
        return name in self.index.formats

    def column_names(self, name: str) -> tuple[str, ...]:
        """The columns of ``name`` (its first format), or () if the log has none."""
        fmts = self.index.formats.get(name)
        return tuple(fmts[0].columns) if fmts else ()

    def columns(self, name: str, columns: Iterable[str]) -> dict[str, np.ndarray] | None:
        return _dataflash_columns(self.path, self.data, self.index, name, columns)

    def time_column(self, name: str) -> str:
        """``TimeUS`` (newer logs) or ``TimeMS``; LogFormatError for neither."""
        return _dataflash_time_column(self.path, self.index, name)

    def times_s(self, name: str, table: dict[str, np.ndarray]) -> np.ndarray:
        """A table's times in seconds since boot."""
        column = self.time_column(name)
        return table[column] * (1e-6 if column == "TimeUS" else 1e-3)

    def params(self) -> dict[str, float]:
        params = {}
        parm = self.columns("PARM", ("Name", "Value"))
        if parm is not None:
            for name, value in zip(parm["Name"].tolist(), parm["Value"].tolist(),
                                   strict=True):
                params[name.split(b"\0", 1)[0].decode("ascii", "replace")] = float(value)
        return params

    def texts(self) -> list[str]:
        msg = self.columns("MSG", ("Message",))
        if msg is None:
            return []
        return [m.split(b"\0", 1)[0].decode("ascii", "replace") for m in msg["Message"]]

    def rcou_pattern(self) -> str:
        """The RCOU channel column pattern (``C{}``, ``Ch{}`` or ``Chan{}``)."""
        rcou_columns = self.column_names("RCOU")
        pattern = next((p for p in _DF_RCOU_NAMES
                        if all(p.format(i) in rcou_columns for i in range(1, 5))), None)
        if pattern is None:
            raise LogFormatError(f"{self.path}: RCOU has no channel columns C1..C4 "
                                 f"({', '.join(rcou_columns)})")
        return pattern

    def rcou_channels(self) -> int:
        """How many RCOU channels the log has (at least 4)."""
        pattern, names = self.rcou_pattern(), self.column_names("RCOU")
        return max(n for n in range(1, 33) if n <= 4 or pattern.format(n) in names)


def read_dataflash_log(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read an ArduPilot DataFlash log (``.bin``).

    Body rates from the primary IMU (the ``IMU`` message; instance ``I`` = 0 where
    logged; IMU2, IMU3 are not used): GyrX, GyrY, GyrZ in rad/s. Motor commands u1..u4
    from the RCOU channels (C1.., Ch1.. or Chan1.. in older logs) that drive motors
    1..4 (SERVOn_FUNCTION, else the first four), in our motor order (a plus frame's
    motors 4, 1, 3, 2 are the paper's P1..P4), us, held from the latest at or before
    each IMU sample. Times from TimeUS (TimeMS in older logs). Frame from PARM
    FRAME_CLASS / FRAME_TYPE, or FRAME in older logs (0 = plus, 1 = X), else
    ``frame``. Corrupt bytes are skipped and counted in the notes.
    """
    log = DataflashMessages(path)
    path, index = log.path, log.index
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
    if not log.has("IMU"):
        raise LogFormatError(
            f"{path}: no IMU messages; an ArduPilot DataFlash log without gyro data "
            f"({len(index.formats)} message types, {index.messages} messages{corrupt})"
        )
    imu_time = log.time_column("IMU")
    instanced = all("I" in f.columns for f in index.formats["IMU"])
    imu = log.columns("IMU", (imu_time, "GyrX", "GyrY", "GyrZ", *("I",) * instanced))
    if imu is None or not imu[imu_time].size:
        raise LogFormatError(f"{path}: no IMU messages with {imu_time}, GyrX, GyrY, GyrZ")
    if not log.has("RCOU"):
        raise LogFormatError(f"{path}: no RCOU messages (motor outputs) in the log{corrupt}")
    pattern = log.rcou_pattern()
    params = log.params()
    found = frame_from_params(params, "PARM")
    note = frame_note(found)
    if note:
        notes.append(note)
    outputs = (1, 2, 3, 4) if found is None or found.frame is None else found.channels
    if max(outputs) > log.rcou_channels():
        notes.append(f"RCOU has no channel {max(outputs)}, where a motor is: frame unknown")
        found, outputs = None, (1, 2, 3, 4)
    rcou_time = log.time_column("RCOU")
    channels = tuple(pattern.format(i) for i in outputs)
    rcou = log.columns("RCOU", (rcou_time, *channels))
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
                       and any(index.offsets[id(f)].size for f in index.formats[n]))
    if secondary:
        notes.append(f"used the primary IMU only ({', '.join(secondary)} not used)")
    rate_t = log.times_s("IMU", imu)
    gyro = np.column_stack([imu["GyrX"], imu["GyrY"], imu["GyrZ"]])
    motor_t = log.times_s("RCOU", rcou)
    motors = np.column_stack([rcou[c] for c in channels])

    held, values, age = zero_order_hold(rate_t, motor_t, motors)
    notes += hold_notes(held, age, motor_t, "IMU", "RCOU")
    signals = np.column_stack([gyro[held], values])
    file_frame = found.frame if found is not None else None
    return finish(path, rate_t[held], signals, file_frame=file_frame, frame=frame,
                   rejected_rows=int((~held).sum()), notes=notes)


register_reader((".bin",), read_dataflash_log)
