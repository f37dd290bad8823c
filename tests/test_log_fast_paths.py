"""The readers' fast paths against their slow ones: the same FlightLog, bit for bit.

Each binary reader frames a file two ways: vectorized (runs of back-to-back messages
checked all at once) and sequentially (one record at a time, the walk that defines
what the reader does), the vectorized one handing over to the sequential one where a
run breaks. The CSV reader parses a plain file with pyarrow and anything else row by
row with the ``csv`` module. Every case here is built so that the fast path meets
what makes it hand over (a corrupt byte in the middle, a truncated last packet, a bad
row...), and both must give identical logs, notes included. The pieces the fast paths
compute themselves (CRC-16/MCRF4XX, pymavlink's wire layouts as numpy types) are
checked against pymavlink's own.
"""

from __future__ import annotations

import functools
import os
import struct
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (docs/testing.md)

from pymavlink import DFReader  # noqa: E402
from pymavlink.dialects.v20 import all as dialect  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402
from test_log_readers import (  # noqa: E402
    LOG171,
    TlogWriter,
    df_format,
    df_record,
    heartbeat,
    highres,
    needs_log171,
    servo,
    sine_flight,
    write_flight,
)

from gcs.logs import FlightLog, build_log, csvlog, dataflash, read_log, tlog  # noqa: E402
from gcs.logs.csvlog import CSV_COLUMNS, write_csv_log  # noqa: E402


def assert_same_log(a: FlightLog, b: FlightLog) -> None:
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.signals, b.signals)
    assert (a.frame, a.source, a.rejected_rows, a.notes) == (
        b.frame, b.source, b.rejected_rows, b.notes)


# -- tlog ---------------------------------------------------------------------------------
def read_tlog_both_ways(path: Path, monkeypatch) -> FlightLog:
    """``read_log`` vectorized and sequential: frames and logs identical; the log."""
    data = path.read_bytes()
    fast = tlog._frame_tlog(data, dialect)
    slow = tlog._frame_tlog(data, dialect, vectorized=False)
    for field in ("record", "start", "end", "msgid", "header", "payload_len"):
        np.testing.assert_array_equal(getattr(fast, field), getattr(slow, field), field)
    assert (fast.skipped_bytes, fast.skipped_stretches) == (
        slow.skipped_bytes, slow.skipped_stretches)
    log = read_log(path)
    with monkeypatch.context() as m:
        m.setattr(tlog, "_frame_tlog",
                  functools.partial(tlog._frame_tlog, vectorized=False))
        assert_same_log(log, read_log(path))
    return log


def flight_records(n: int = 300, seed: int = 1, extras: bool = True) -> list[bytes]:
    us, log = sine_flight(n=n, seed=seed)
    writer = TlogWriter()
    write_flight(writer, us, log, extras=extras)
    data, records, pos = bytes(writer.data), [], 0
    while pos < len(data):  # MAVLink 2, unsigned
        length = 8 + 10 + data[pos + 9] + 2
        records.append(data[pos:pos + length])
        pos += length
    return records


def write(path: Path, records: list[bytes]) -> Path:
    path.write_bytes(b"".join(records))
    return path


def test_tlog_clean_is_one_run(tmp_path, monkeypatch):
    path = write(tmp_path / "clean.tlog", flight_records())
    log = read_tlog_both_ways(path, monkeypatch)
    assert not any("skipped" in n for n in log.notes)
    raw = np.frombuffer(path.read_bytes(), dtype=np.uint8)
    found = tlog._prevalidated(raw, tlog._Wire(dialect))
    assert found[0].size == len(tlog._frame_tlog(raw.tobytes(), dialect))  # all at once


def test_tlog_corrupt_byte_in_the_middle(tmp_path, monkeypatch):
    records = flight_records()
    for k in (101, 150, 151):  # a payload byte, a CRC byte, a length byte
        broken = bytearray(records[k])
        broken[{101: 20, 150: -1, 151: 9}[k]] ^= 0x5A
        records[k] = bytes(broken)
    log = read_tlog_both_ways(write(tmp_path / "flipped.tlog", records), monkeypatch)
    assert any("skipped" in n for n in log.notes)


def test_tlog_truncated_last_packet(tmp_path, monkeypatch):
    records = flight_records(n=60)
    for cut in (1, 7, 12, len(records[-1]) - 1):
        records_cut = records[:-1] + [records[-1][:cut]]
        log = read_tlog_both_ways(write(tmp_path / f"cut{cut}.tlog", records_cut),
                                  monkeypatch)
        assert any("1 stretch" in n for n in log.notes)


def test_tlog_garbage_false_starts_and_unknown_messages(tmp_path, monkeypatch):
    """Noise full of marker bytes, a packet of a message id the dialect does not know,
    MAVLink 1 packets, a stamp torn from its packet, and valid records hidden in
    another packet's payload (false starts the walk must step over)."""
    records = flight_records(n=200, extras=False)
    rng = np.random.default_rng(5)
    noise = rng.integers(0, 256, 2000, dtype=np.uint8)
    noise[::7] = 0xFD
    noise[3::11] = 0xFE
    unknown = bytearray(records[10])
    unknown[8 + 7:8 + 10] = (0xEE, 0xEE, 0x0E)  # msgid 0x0EEEEE: in no dialect
    link = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    v1 = struct.pack(">Q", 1) + heartbeat().pack(link, force_mavlink1=True)
    hidden = b"".join(struct.pack(">Q", 2) + heartbeat().pack(link) for _ in range(2))
    carrier = mavlink2.MAVLink_file_transfer_protocol_message(
        0, 0, 0, list(hidden + b"\x01" * (251 - len(hidden))))
    carrier = struct.pack(">Q", 3) + carrier.pack(link)
    out = records[:20] + [noise.tobytes(), bytes(unknown), v1, b"\x00" * 8] + records[20:60]
    out += [carrier] + records[60:120] + [v1 * 3] + records[120:]
    log = read_tlog_both_ways(write(tmp_path / "dirty.tlog", out), monkeypatch)
    assert any("skipped" in n for n in log.notes)
    frames = tlog._frame_tlog((tmp_path / "dirty.tlog").read_bytes(), dialect)
    assert (frames.msgid == mavlink2.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL).sum() == 1


def test_tlog_signed_and_mixed_versions(tmp_path, monkeypatch):
    us, log = sine_flight(n=80)
    writer = TlogWriter()
    signed = writer.link(sysid=2)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.timestamp = 1
    for i, (u, row) in enumerate(zip(us.tolist(), log.signals, strict=True)):
        writer.add(highres(u, row[:3]), mavlink1=i % 3 == 0)
        writer.add(servo(u, row[3:]), sysid=2 if i % 2 else 1)
    read_tlog_both_ways(writer.write(tmp_path / "mixed.tlog"), monkeypatch)


def test_tlog_packets_both_ways(tmp_path):
    records = flight_records(n=50)
    records[20] = records[20][:15]  # a torn record in the middle
    path = write(tmp_path / "torn.tlog", records)
    packets, skipped = tlog.tlog_packets(path)
    frames = tlog._frame_tlog(path.read_bytes(), dialect, vectorized=False)
    data = path.read_bytes()
    assert skipped == frames.skipped_bytes > 0
    assert [p for _, p in packets] == [data[s:e] for s, e in zip(frames.start.tolist(),
                                                               frames.end.tolist(),
                                                               strict=True)]
    assert [t for t, _ in packets] == [int.from_bytes(data[r:r + 8], "big") * 1e-6
                                       for r in frames.record.tolist()]


def test_crc_tables_agree_with_pymavlink():
    """The vectorized CRC-16/MCRF4XX against pymavlink's x25crc: packets of every
    length, half with their true CRC, half with a wrong one."""
    wire = tlog._Wire(dialect)
    rng = np.random.default_rng(0)
    data, start, header, payload_len, extra, good = bytearray(), [], [], [], [], []
    for i in range(3000):
        h = 10 if i % 3 else 6
        n = (i % 4) * 7 if i % 5 else int(rng.integers(0, 256))  # big and small groups
        e = int(rng.integers(0, 256))
        body = rng.integers(0, 256, h + n, dtype=np.uint8).tobytes()
        crc = dialect.x25crc(body[1:])
        crc.accumulate(bytes((e,)))
        sent = crc.crc if i % 2 else crc.crc ^ (1 << int(rng.integers(0, 16)))
        start.append(len(data))
        data += body + struct.pack("<H", sent)
        header.append(h)
        payload_len.append(n)
        extra.append(e)
        good.append(i % 2 == 1)
    ok = tlog._crc_ok(np.frombuffer(bytes(data), dtype=np.uint8), wire,
                      np.array(start), np.array(header), np.array(payload_len),
                      np.array(extra, dtype=np.uint8))
    np.testing.assert_array_equal(ok, good)


def test_every_wire_layout_unpacks_as_pymavlink_does():
    """The numpy types built from pymavlink's unpacker formats, for every message of
    the ``all`` dialect, against ``unpacker.unpack`` on random payloads."""
    rng = np.random.default_rng(1)
    for cls in dialect.mavlink_map.values():
        dtype = tlog._wire_dtype(cls)
        payloads = rng.integers(0, 256, (3, cls.unpacker.size), dtype=np.uint8)
        table = payloads.view(dtype).reshape(-1)
        for row, payload in zip(table, payloads, strict=True):
            have = []
            for name in dtype.names:
                value = row[name]
                have += value.tolist() if isinstance(value, np.ndarray) else [value]
            want = cls.unpacker.unpack(payload.tobytes())
            assert len(have) == len(want), cls.msgname
            for h, w in zip(have, want, strict=True):
                if isinstance(w, bytes):
                    assert h == w.rstrip(b"\0"), cls.msgname
                else:
                    assert h == w or (h != h and w != w), cls.msgname  # NaN is NaN


# -- DataFlash ----------------------------------------------------------------------------
def read_bin_both_ways(path: Path, monkeypatch) -> FlightLog:
    data = path.read_bytes()
    fast = dataflash._index_dataflash(data, DFReader)
    slow = dataflash._index_dataflash(data, DFReader, vectorized=False)
    assert (fast.messages, fast.skipped_bytes, fast.skipped_stretches, fast.bad_formats) == (
        slow.messages, slow.skipped_bytes, slow.skipped_stretches, slow.bad_formats)
    assert {n: [f.format for f in fs] for n, fs in fast.formats.items()} == {
        n: [f.format for f in fs] for n, fs in slow.formats.items()}
    for name, fmts in fast.formats.items():
        for f_fast, f_slow in zip(fmts, slow.formats[name], strict=True):
            np.testing.assert_array_equal(fast.offsets[id(f_fast)],
                                          slow.offsets[id(f_slow)], name)
    log = read_log(path)
    with monkeypatch.context() as m:
        m.setattr(dataflash, "_index_dataflash",
                  functools.partial(dataflash._index_dataflash, vectorized=False))
        assert_same_log(log, read_log(path))
    return log


def dataflash_flight(n: int = 400) -> list[bytes]:
    """FMT, PARM, then IMU (two instances) and RCOU, as a list of messages."""
    out = [df_format(0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"),
           df_format(64, "PARM", "QNf", "TimeUS,Name,Value"),
           df_format(65, "IMU", "QBfff", "TimeUS,I,GyrX,GyrY,GyrZ"),
           df_format(66, "RCOU", "QHHHH", "TimeUS,C1,C2,C3,C4")]
    out += [df_record(64, "Q16sf", 0, b"FRAME_CLASS", 1.0),
            df_record(64, "Q16sf", 0, b"FRAME_TYPE", 1.0)]
    gyro = np.float32(np.sin(np.arange(n)[:, None] * [0.01, 0.02, 0.03]))
    for i in range(n):
        us = 1_000_000 + 2500 * i
        if i % 2 == 0:
            out.append(df_record(66, "QHHHH", us, 1400 + i % 200, 1500, 1600, 1700))
        out.append(df_record(65, "QBfff", us, 0, *gyro[i].tolist()))
        out.append(df_record(65, "QBfff", us, 1, 0.5, 0.5, 0.5))
    return out


def test_dataflash_clean_and_corrupt(tmp_path, monkeypatch):
    messages = dataflash_flight()
    read_bin_both_ways(write(tmp_path / "clean.bin", messages), monkeypatch)
    broken = list(messages)
    body = bytearray(broken[300])
    body[2] = 0xF0  # an undefined type
    broken[300] = bytes(body)
    body = bytearray(broken[301])
    body[5] ^= 0xFF  # a flipped data byte: no check catches it, the message reads
    broken[301] = bytes(body)
    broken.insert(500, b"\xa3\x95\x41" + bytes(5))  # a head cut short, then more
    broken.insert(700, np.random.default_rng(2).integers(0, 256, 333, dtype=np.uint8)
                  .tobytes())
    broken.insert(800, b"\xa3\x95\x80" + bytes(86))  # a corrupt FMT
    log = read_bin_both_ways(write(tmp_path / "corrupt.bin", broken), monkeypatch)
    assert any("not DataFlash messages" in n for n in log.notes)
    assert any("corrupt FMT" in n for n in log.notes)


def test_dataflash_truncated_last_message(tmp_path, monkeypatch):
    messages = dataflash_flight(n=50)
    for cut in (1, 3, 10, len(messages[-1]) - 1):
        read_bin_both_ways(write(tmp_path / f"cut{cut}.bin", messages[:-1]
                                 + [messages[-1][:cut]]), monkeypatch)


def test_dataflash_heads_inside_bodies_and_formats_on_the_way(tmp_path, monkeypatch):
    """``A3 95 <type>`` inside a message's data (a false start), formats defined late,
    one redefined mid-log, and the same definition repeated."""
    messages = dataflash_flight(n=200)
    fake_head = struct.unpack("<f", b"\xa3\x95\x41\x00")[0]  # GyrX bytes: A3 95 41 00
    messages[100] = df_record(65, "QBfff", 1_100_000, 0, fake_head, 0.0, 0.0)
    messages.insert(150, df_format(67, "ATT", "Qff", "TimeUS,Roll,Pitch"))
    messages.insert(151, df_record(67, "Qff", 0, 0.1, 0.2))
    messages.insert(250, df_format(66, "RCOU", "QHHHHH", "TimeUS,C1,C2,C3,C4,C5"))
    messages.insert(251, df_format(65, "IMU", "QBfff", "TimeUS,I,GyrX,GyrY,GyrZ"))
    for i in range(252, len(messages)):
        if messages[i][2] == 66:
            messages[i] = messages[i] + struct.pack("<H", 1000)
    read_bin_both_ways(write(tmp_path / "late.bin", messages), monkeypatch)


@needs_log171
def test_log171_corrupt_both_ways(tmp_path, monkeypatch):
    data = bytearray(LOG171.read_bytes())
    rng = np.random.default_rng(9)
    for at in rng.integers(1000, len(data) - 1000, 5).tolist():
        data[at] ^= 0xFF  # five flipped bytes, anywhere
    cut = len(data) // 3
    data = data[:cut] + rng.integers(0, 256, 500, dtype=np.uint8).tobytes() + data[cut:-7]
    path = tmp_path / "log171-damaged.bin"
    path.write_bytes(bytes(data))
    read_bin_both_ways(path, monkeypatch)


# -- CSV ----------------------------------------------------------------------------------
def csv_both_ways(path: Path, monkeypatch, *, plain: bool) -> FlightLog:
    """``read_log`` with the pyarrow path allowed and with the row-by-row path only:
    identical logs; ``plain`` says whether the pyarrow path took the file."""
    assert path.stat().st_size >= csvlog._PLAIN_MIN_BYTES
    assert (csvlog._read_plain(path) is not None) == plain
    log = read_log(path)
    with monkeypatch.context() as m:
        m.setattr(csvlog, "_read_plain", lambda path: None)
        assert_same_log(log, read_log(path))
    return log


def csv_lines(n: int = 3000, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    t = 3.0 + np.cumsum(rng.uniform(0.008, 0.012, n))
    rows = np.column_stack([t, rng.normal(0, 0.3, (n, 3)), 1500 + rng.normal(0, 40, (n, 4))])
    return [",".join(CSV_COLUMNS)] + [",".join(repr(float(v)) for v in row) for row in rows]


def write_text(path: Path, lines: list[str], end: str = "\n") -> Path:
    path.write_bytes((end.join(lines) + end).encode())
    return path


def test_csv_plain_file_takes_the_fast_path(tmp_path, monkeypatch):
    lines = csv_lines()
    for end in ("\n", "\r\n", "\r"):
        csv_both_ways(write_text(tmp_path / "plain.csv", lines, end), monkeypatch, plain=True)
    # what write_csv_log writes, a byte-order mark, empty lines, columns in another
    # order with an extra text column
    values = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    log = build_log(values[:, 0], values[:, 1:], source="x")
    csv_both_ways(write_csv_log(log, tmp_path / "ours.csv"), monkeypatch, plain=True)
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + (tmp_path / "plain.csv").read_bytes())
    csv_both_ways(path, monkeypatch, plain=True)
    gaps = lines[:10] + ["", ""] + lines[10:]
    csv_both_ways(write_text(tmp_path / "gaps.csv", gaps), monkeypatch, plain=True)
    shuffled = ["mode,U4,q,T,p,u1,R,u3,u2"] + [
        "hover,{7},{2},{0},{1},{4},{3},{6},{5}".format(*ln.split(",")) for ln in lines[1:]]
    csv_both_ways(write_text(tmp_path / "shuffled.csv", shuffled), monkeypatch, plain=True)


@pytest.mark.parametrize("bad, rejected", [
    ("12.0,0.1,0.2,oops,1500,1500,1500,1500", 1),  # text where a number belongs
    ("12.0,0.1,0.2,0.3,1500,1500,1500", 1),  # a field short
    ("12.0,0.1,0.2,0.3,1500,1500,1500,1500,", 1),  # a field too many
    ("12.0,nan,0.2,0.3,1500,1500,1500,1500", 1),  # NaN
    ("12.0,nan(1),0.2,0.3,1500,1500,1500,1500", 1),  # pyarrow's NaN, not float()'s
    ("12.0,1_0,0.2,0.3,1500,1500,1500,1500", 0),  # float()'s number, not pyarrow's
    ("12.0,,0.2,0.3,1500,1500,1500,1500", 1),  # an empty field
    ("   ", 0),  # a line of blanks
    ("# a comment", 0),
    ('12.0,"0.1",0.2,0.3,1500,1500,1500,1500', 0),  # quoted
    ("12.0,0.1,0.2,0.3,1500,1500,1500,1500,\u00e9", 1),  # not ASCII
    ("12.0,0.1,0.2,0.3,\x00,1500,1500,1500", 1),  # NUL
])
def test_csv_bad_row_takes_the_row_path(tmp_path, monkeypatch, bad, rejected):
    lines = csv_lines()
    lines.insert(1500, bad)
    path = tmp_path / "bad.csv"
    path.write_bytes(("\n".join(lines) + "\n").encode())
    log = csv_both_ways(path, monkeypatch, plain=False)
    data_rows = len(lines) - 1 - (not bad.strip() or bad.startswith("#"))
    assert log.rejected_rows == rejected and len(log) == data_rows - rejected


@pytest.mark.parametrize("block", [4096, 4097, 65536])
def test_csv_is_judged_block_by_block_as_a_whole(tmp_path, monkeypatch, block):
    """The file is scanned in blocks (a flight-hour is never held whole): what makes a
    file not plain is seen in any block, the header after a long preamble of comments
    and blank lines is found across blocks, and a CR LF split by a block boundary is
    one line end."""
    monkeypatch.setattr(csvlog, "_SCAN_BLOCK", block)
    lines = csv_lines()
    preamble = ["# " + "x" * 60] * 120 + [""] * 10  # longer than a small block
    for end in ("\n", "\r\n"):
        csv_both_ways(write_text(tmp_path / "long.csv", preamble + lines, end), monkeypatch,
                      plain=True)
    for bad in ("# late", '1,"2"', "\x00", "\u00e9"):
        late = lines[:2900] + [bad] + lines[2900:]  # far past the first blocks
        csv_both_ways(write_text(tmp_path / "late.csv", late), monkeypatch, plain=False)


def test_csv_fast_path_is_exact_on_any_double(tmp_path):
    """pyarrow's numbers against float(): doubles of every magnitude, subnormals, the
    shortest and the longest repr, integers, signs, exponents."""
    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**63, 40_000, dtype=np.uint64)
    values = bits.view(np.float64)
    values = values[np.isfinite(values)]
    special = np.array([0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
                        0.1, 1 / 3, 2**53 + 1.0, 123456789012345678.0, 1e22, 1e23])
    values = np.concatenate([values, special, rng.normal(0, 0.3, 10_000)])
    n = values.size // 8 * 8
    grid = values[:n].reshape(-1, 8)
    texts = [repr(float(v)) for v in grid.ravel()]
    texts[::97] = [f"{float(v):.25e}" for v in grid.ravel()[::97]]  # more digits than needed
    texts[1::89] = [f"+{float(abs(v)):.6g}" for v in grid.ravel()[1::89]]
    lines = [",".join(CSV_COLUMNS)] + [",".join(texts[i:i + 8]) for i in range(0, n, 8)]
    path = write_text(tmp_path / "doubles.csv", lines)
    t, signals = csvlog._read_plain(path)
    expected = np.array([float(x) for x in texts]).reshape(-1, 8)
    np.testing.assert_array_equal(t.view(np.uint64), expected[:, 0].view(np.uint64))
    np.testing.assert_array_equal(signals.view(np.uint64), expected[:, 1:].view(np.uint64))
