"""CSV flight logs (``.csv``): the simplest exchange format, and what ``gcs scenario``
writes.

A header naming at least ``t,p,q,r,u1,u2,u3,u4`` (case-insensitive, any order, extra
columns ignored; units s, rad/s, us), then one sample per line. Lines starting with
``#`` and blank lines are skipped; a byte-order mark is tolerated. A row that does not
parse (wrong field count, text where a number belongs) is dropped and counted.
``write_csv_log`` writes every value with ``repr``, so a log read back is the log
written, bit for bit.

Two paths read the same files to the same ``FlightLog``. Turning decimal text into
doubles is what costs: CPython's correctly rounded ``float()``, which ``csv`` and
``np.loadtxt`` both end in, is too slow for a long log (some 160 ns per 17-digit
number). So a plain file (ASCII, no quotes, no comment after the header, every row
whole and numeric) is parsed by pyarrow's CSV reader, multi-threaded and also correctly
rounded. Anything else, or a value pyarrow reads differently from ``float()`` (it takes
``nan(123)`` for NaN), goes row by row through the ``csv`` module, which counts and
notes every bad row.
"""

from __future__ import annotations

import csv
import os
import re
from pathlib import Path

import numpy as np

from gcs.estimator.model import SIGNALS
from gcs.logs.flightlog import (
    TIME_COLUMN,
    FlightLog,
    LogFormatError,
    build_log,
    register_reader,
    rows_text,
)

CSV_COLUMNS = (TIME_COLUMN, *SIGNALS)


def read_csv_log(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read a CSV with columns ``t,p,q,r,u1,u2,u3,u4`` (see the module docstring)."""
    path = Path(path)
    plain = _read_plain(path)
    if plain is not None:
        return build_log(*plain, source=str(path), frame=frame, handed_over=True)
    return _read_rows(path, frame)


_BOM = b"\xef\xbb\xbf"
_LINE_END = re.compile(rb"\r\n|\r|\n")
_PLAIN_MIN_BYTES = 1 << 16  # smaller files: the row-by-row path is as quick (no import)
_SCAN_BLOCK = 1 << 20
"""Bytes read at a time to judge a file plain: a flight-hour (50 MB) is never held whole
(pyarrow reads the file itself, in blocks of its own)."""


def _plain_body(path: Path, min_bytes: int) -> tuple[int, list[str]] | None:
    """Where a plain file's data rows start and its header, or None if the file is not
    plain or is smaller than ``min_bytes``. Raises ``LogFormatError`` for a header
    without the columns."""
    with path.open("rb") as f:
        if os.fstat(f.fileno()).st_size < min_bytes:
            return None
        block = bytearray(_SCAN_BLOCK)
        view = memoryview(block)
        offset = 0  # of the block in the file
        body = header = None
        tail = b""  # an unfinished line before the header, carried into the next block
        while count := f.readinto(block):
            skip = len(_BOM) if offset == 0 and block[: len(_BOM)] == _BOM else 0
            whole = skip == 0 and count == len(block)
            # ASCII is valid UTF-8 (as _read_rows decodes it); NUL and quotes are the csv
            # module's to judge. Lines end in \n, \r\n or \r for both.
            if (not (block if whole else bytes(view[skip:count])).isascii()
                    or block.find(b"\0", skip, count) >= 0
                    or block.find(b'"', skip, count) >= 0):
                return None
            if body is None:
                text = tail + bytes(view[skip:count])
                pos = 0  # the header: the first line neither blank nor a comment
                while (found := _LINE_END.search(text, pos)) is not None:
                    line, pos = text[pos:found.start()].decode("ascii"), found.end()
                    if line.strip() and not line.lstrip().startswith("#"):
                        header = line.split(",")
                        body = offset + count - (len(text) - pos)
                        break
                else:
                    tail = text[pos:]
                    if len(tail) > _SCAN_BLOCK:
                        return None  # a line a megabyte long: not a plain log
                if body is not None and text.find(b"#", pos) >= 0:
                    return None
            elif block.find(b"#", 0, count) >= 0:
                return None
            offset += count
    if body is None:
        return None  # no data rows: _read_rows says so
    return body, header


def _read_plain(
    path: Path, min_bytes: int = _PLAIN_MIN_BYTES
) -> tuple[np.ndarray, np.ndarray] | None:
    """A plain CSV's t (N,) and signals (N, 7), float64, parsed by pyarrow; None if the
    file is not plain (see the module docstring), is smaller than ``min_bytes`` or
    pyarrow is missing: then ``_read_rows`` reads it. Raises the same ``LogFormatError``
    as ``_read_rows`` for a header without the columns."""
    found = _plain_body(path, min_bytes)
    if found is None:
        return None
    body, header = found
    columns = _csv_columns(path, header)
    try:
        import pyarrow as pa
        import pyarrow.csv as pacsv
    except ImportError:
        return None
    names = [f"c{i}" for i in range(len(header))]  # the header's own may repeat
    wanted = [names[c] for c in columns]
    try:
        with pa.OSFile(str(path)) as source:
            source.seek(body)
            table = pacsv.read_csv(
                source,
                read_options=pacsv.ReadOptions(column_names=names),
                parse_options=pacsv.ParseOptions(quote_char=False, escape_char=False,
                                                 ignore_empty_lines=True),
                convert_options=pacsv.ConvertOptions(
                    column_types={n: pa.float64() for n in wanted}, include_columns=wanted,
                    null_values=[], strings_can_be_null=False,
                    quoted_strings_can_be_null=False),
                # the C library's allocator: pyarrow's default (mimalloc) takes fresh
                # pages for every parse, a fifth of a second of page zeroing for an hour
                memory_pool=pa.system_memory_pool(),
            )
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # a row that is not whole or numeric
        return None
    if not table.num_rows:
        return None
    t = table.column(wanted[0]).to_numpy()
    signals = np.empty((table.num_rows, len(wanted) - 1))
    for k, name in enumerate(wanted[1:]):
        signals[:, k] = table.column(name).to_numpy()
    if np.isnan(t).any() or np.isnan(signals).any():  # pyarrow takes "nan(1)", float() not
        return None
    return t, signals


def _read_rows(path: Path, frame: str | None) -> FlightLog:
    """Row by row with the ``csv`` module: every quirk of a hand-made file."""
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
        notes.append(f"dropped {rows_text(count)} that did not parse "
                     f"(first: data row {first + 1})")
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


register_reader((".csv",), read_csv_log)
