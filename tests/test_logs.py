"""Flight-log readers (gcs.logs): round trip, cleaning, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.estimator.model import SIGNALS
from gcs.logs import (
    CSV_COLUMNS,
    FlightLog,
    LogFormatError,
    build_log,
    read_csv_log,
    read_log,
    register_reader,
    supported_suffixes,
    write_csv_log,
)


def clean_samples(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = 12.0 + np.cumsum(rng.uniform(0.008, 0.012, n))
    signals = np.column_stack(
        [rng.normal(0.0, 0.3, (n, 3)), 1500.0 + rng.normal(0.0, 40.0, (n, 4))]
    )
    return t, signals


def write_rows(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    lines = [",".join(header)] + [",".join(str(v) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_round_trip_is_exact(tmp_path):
    t, signals = clean_samples()
    log = FlightLog(t, signals, frame="plus", source="sim")
    path = write_csv_log(log, tmp_path / "flight.csv")
    back = read_log(path, frame="plus")
    np.testing.assert_array_equal(back.t, t)
    np.testing.assert_array_equal(back.signals, signals)
    assert back.frame == "plus" and back.source == str(path)
    assert back.rejected_rows == 0 and back.notes == ()
    assert back.t.dtype == np.float64 and back.signals.shape == (t.size, 7)
    assert len(back) == t.size and back.duration_s == pytest.approx(t[-1] - t[0])
    np.testing.assert_array_equal(back.column("u3"), signals[:, 5])
    assert not back.t.flags.writeable and not back.signals.flags.writeable


def test_messy_csv_is_cleaned_and_the_cleaning_reported(tmp_path):
    t, signals = clean_samples(n=100)
    # Different column order, upper-case names, two extra columns.
    header = ["U4", "extra", "q", "T", "p", "u1", "R", "u3", "u2", "battery_v"]
    order = {"U4": 6, "q": 1, "p": 0, "u1": 3, "R": 2, "u3": 5, "u2": 4}

    def row(tt, sig):
        out = []
        for h in header:
            if h == "T":
                out.append(repr(float(tt)))
            elif h in order:
                out.append(repr(float(sig[order[h]])))
            else:
                out.append("7")
        return out

    rows = [row(tt, sig) for tt, sig in zip(t, signals, strict=True)]
    good = np.ones(t.size, dtype=bool)
    rows[5][header.index("q")] = "nan"
    rows[9][header.index("U4")] = "inf"
    rows[13][header.index("p")] = "40.0"  # beyond any gyro: a glitch
    rows[17][header.index("u1")] = "650"  # PWM below 800 us
    rows[21][header.index("u2")] = "oops"  # does not parse
    rows[25] = rows[25][:4]  # truncated line
    good[[5, 9, 13, 17, 21, 25]] = False
    # Two repeated rows (which copy wins is tested below, with distinct values).
    rows += [list(rows[30]), list(rows[40])]
    # Shuffle everything.
    perm = np.random.default_rng(3).permutation(len(rows))
    shuffled = [rows[i] for i in perm]
    path = write_rows(tmp_path / "messy.CSV", header, shuffled)

    log = read_log(path)
    np.testing.assert_array_equal(log.t, t[good])
    np.testing.assert_array_equal(log.signals, signals[good])
    assert log.rejected_rows == 8  # 6 bad rows + 2 duplicates
    assert len(log) + log.rejected_rows == len(rows)
    assert log.frame is None
    text = " | ".join(log.notes)
    for fragment in ("did not parse", "NaN or infinite", "out of range", "sorted",
                     "repeating an earlier timestamp"):
        assert fragment in text, text


def test_duplicate_keeps_the_first_in_file_order(tmp_path):
    header = list(CSV_COLUMNS)
    rows = [
        [0.0, 0.1, 0, 0, 1500, 1500, 1500, 1500],
        [0.01, 0.2, 0, 0, 1500, 1500, 1500, 1500],
        [0.01, 0.9, 0, 0, 1500, 1500, 1500, 1500],
    ]
    log = read_log(write_rows(tmp_path / "d.csv", header, rows))
    np.testing.assert_array_equal(log.column("p"), [0.1, 0.2])
    assert log.rejected_rows == 1


def test_comments_blank_lines_and_a_bom_are_tolerated(tmp_path):
    path = tmp_path / "c.csv"
    path.write_text(
        "\ufeff# recorded by the simulator\n"
        "t,p,q,r,u1,u2,u3,u4\n"
        "\n"
        "0.0,0.1,0,0,1500,1500,1500,1500\n"
        "# a pause\n"
        "0.01,0.2,0,0,1500,1500,1500,1500\n",
        encoding="utf-8",
    )
    log = read_log(path)
    np.testing.assert_array_equal(log.t, [0.0, 0.01])
    assert log.rejected_rows == 0


def test_missing_column_is_named(tmp_path):
    path = write_rows(tmp_path / "m.csv", ["t", "p", "q", "u1", "u2", "u3"], [[0] * 6])
    with pytest.raises(LogFormatError, match="missing column") as err:
        read_log(path)
    message = str(err.value)
    assert "missing column(s) r, u4" in message and str(path) in message


def test_repeated_column_is_refused(tmp_path):
    header = [*CSV_COLUMNS, "P"]
    path = write_rows(tmp_path / "r.csv", header, [[0.0] * 9])
    with pytest.raises(LogFormatError, match="p appear more than once"):
        read_log(path)


@pytest.mark.parametrize(
    "content, expected",
    [
        ("", "empty"),
        ("# only a comment\n\n", "empty"),
        ("t,p,q,r,u1,u2,u3,u4\n", "no data rows"),
        ("t,p,q,r,u1,u2,u3,u4\n0,nan,0,0,1500,1500,1500,1500\n", "no usable rows"),
    ],
    ids=["empty", "comments_only", "header_only", "all_rejected"],
)
def test_empty_files_raise_clear_errors(tmp_path, content, expected):
    path = tmp_path / "e.csv"
    path.write_text(content)
    with pytest.raises(LogFormatError, match=expected):
        read_log(path)
    assert issubclass(LogFormatError, ValueError)


def test_unknown_suffix_lists_the_supported_ones(tmp_path):
    path = tmp_path / "flight.px4log"
    path.write_text("whatever")
    with pytest.raises(LogFormatError, match="no reader for this file type") as err:
        read_log(path)
    assert ".ulg" in str(err.value) and ".csv" in str(err.value)
    with pytest.raises(FileNotFoundError, match="no such log file: .*absent.csv"):
        read_log(tmp_path / "absent.csv")
    with pytest.raises(ValueError, match="frame"):
        read_log(tmp_path / "absent.csv", frame="hexa")


def test_registry_dispatches_on_the_longest_suffix(tmp_path):
    t, signals = clean_samples(n=10)

    def fake_tlog(path: Path, frame: str | None) -> FlightLog:
        return build_log(t, signals, source=str(path), frame=frame or "x", notes=["fake"])

    register_reader((".test.tlog",), fake_tlog)
    try:
        path = tmp_path / "session.TEST.tlog"
        path.write_bytes(b"\xfd")
        log = read_log(path)
        assert log.frame == "x" and log.notes == ("fake",)
        assert ".test.tlog" in supported_suffixes()
        with pytest.raises(ValueError, match="already registered"):
            register_reader("test.tlog", fake_tlog)
        # A plain .csv is still read as CSV.
        assert read_log(write_csv_log(log, tmp_path / "x.csv")).frame is None
    finally:
        from gcs.logs import flightlog

        flightlog._READERS.pop(".test.tlog", None)


def test_read_csv_log_directly_and_build_log_screens_any_source(tmp_path):
    t, signals = clean_samples(n=20)
    path = write_csv_log(FlightLog(t, signals, None, "x"), tmp_path / "a.txt")
    assert len(read_csv_log(path)) == 20  # the reader itself ignores the suffix
    raw_t = np.concatenate([t, [t[3]]])
    raw = np.vstack([signals, signals[3]])
    raw[0, 2] = -36.0
    log = build_log(raw_t, raw, source="mem", frame="plus", rejected_rows=2, notes=["x"])
    assert log.rejected_rows == 4 and log.notes[0] == "x" and len(log) == 19


def test_flight_log_checks_itself():
    t, signals = clean_samples(n=5)
    with pytest.raises(ValueError, match="strictly increasing"):
        FlightLog(t[::-1], signals, None, "x")
    with pytest.raises(ValueError, match="signals must be"):
        FlightLog(t, signals[:, :6], None, "x")
    with pytest.raises(ValueError, match="finite"):
        FlightLog(t, np.full_like(signals, np.nan), None, "x")
    with pytest.raises(ValueError, match="frame"):
        FlightLog(t, signals, "hexa", "x")
    assert CSV_COLUMNS == ("t", *SIGNALS)


def test_a_binary_file_named_csv_is_a_clear_format_error(tmp_path):
    path = tmp_path / "flight.csv"
    path.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(LogFormatError, match="not a text CSV log"):
        read_log(path)
