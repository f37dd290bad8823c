"""CSV flight logs (``.csv``): the simplest exchange format, and what ``gcs scenario``
writes.

A header naming at least ``t,p,q,r,u1,u2,u3,u4`` (case-insensitive, any order, extra
columns ignored; units s, rad/s, us), then one sample per line. Lines starting with
``#`` and blank lines are skipped; a byte-order mark is tolerated. A row that does not
parse (wrong field count, text where a number belongs) is dropped and counted.
``write_csv_log`` writes every value with ``repr``, so a log read back is the log
written, bit for bit.
"""

from __future__ import annotations

import csv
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
