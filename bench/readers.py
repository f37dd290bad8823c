"""Flight-log reader speed (``make bench``; docs/architecture.md §7: at least 1 million
records per second), each format against pymavlink's own parser.

Prints figures, asserts nothing. One flight (gyro sinusoids with noise, motor commands
around hover, 100 Hz) is written in each format by the project's own writers or in
the format's own layout, in a temporary directory that is removed afterwards:

- ``.tlog``: ``TlogRecorder``, the vehicle's stream of docs/architecture.md §5 (HIGHRES_IMU,
  SERVO_OUTPUT_RAW, ATTITUDE every tick, HEARTBEAT and SYS_STATUS at 1 Hz), packed by
  pymavlink (MAVLink 2);
- ``.bin``: ArduPilot DataFlash as pymavlink's ``DFReader`` reads it (FMT, PARM, then
  IMU, RCOU and ATT every tick), written as the tests write it;
- ``.csv``: ``write_csv_log`` of the same samples (``repr`` of each value).

Each reader reads its whole file, best of 3 after a warm-up. A record is one packet
(tlog), one message (bin) or one data row (csv). pymavlink's figure is its parser on
the same kind of file: ``mavutil.mavlogfile`` over the tlog's first packets,
``DFReader_binary`` (its index, then every message) over a short log of the same
stream; the CSV has no pymavlink parser, so its ratio is to the tlog's.

    python bench/readers.py [--minutes 60] [--quick]
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gcs.contract.dialect import mavlink, mavutil
from gcs.logs import build_log, read_csv_log, read_dataflash_log, read_tlog, write_csv_log
from gcs.telemetry.tlog import TlogRecorder

RATE_HZ = 100
START_US = 5_000_000  # the vehicle's clock at the first sample
WALL_CLOCK_S = 1.7e9  # the station's clock, for the tlog's stamps
REPEATS = 3
PYMAVLINK_RECORDS = 100_000  # pymavlink is timed over this many records (it is slow)


# -- the flight ----------------------------------------------------------------------------
def flight(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` ticks: the vehicle's microseconds, float32 gyro (rad/s), whole-us motors."""
    rng = np.random.default_rng(seed)
    us = START_US + np.arange(n, dtype=np.int64) * (1_000_000 // RATE_HZ)
    t = us * 1e-6
    gyro = (0.3 * np.sin(2 * np.pi * np.outer(t, [0.7, 1.1, 0.3]) + [0.0, 0.4, 1.0])
            + 0.002 * rng.standard_normal((n, 3))).astype(np.float32)
    motors = np.rint(1500 + 40 * np.sin(2 * np.pi * np.outer(t, [0.5, 0.9, 1.3, 1.7])
                                        + [0.0, 1.0, 2.0, 3.0])).astype(np.int64)
    return us, gyro, motors


def write_tlog(path: Path, n: int) -> int:
    """The vehicle's stream through ``TlogRecorder``; returns the number of packets."""
    us, gyro, motors = flight(n)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = 0
    with TlogRecorder(path, flush_interval_s=3600.0, clock=lambda: 0.0) as recorder:

        def send(msg, stamp_s: float) -> None:
            nonlocal packets
            msg.pack(mav)
            recorder.record(msg, stamp_s)
            packets += 1

        for k, (u, g, m) in enumerate(zip(us.tolist(), gyro.tolist(), motors.tolist(),
                                          strict=True)):
            stamp = WALL_CLOCK_S + u * 1e-6 + 0.012
            if k % RATE_HZ == 0:
                send(mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 129, 0,
                    mavlink.MAV_STATE_ACTIVE, 3), stamp)
                send(mavlink.MAVLink_sys_status_message(
                    0, 0, 0, 500, 12_100, -1, 95, 0, 0, 0, 0, 0, 0), stamp)
            send(mavlink.MAVLink_highres_imu_message(
                u, 0.1, -0.2, -9.8, *g, 0.2, 0.0, 0.4, 1013.0, 0.0, 12.0, 25.0,
                0b1_1111_1111_1111, 0), stamp)
            send(mavlink.MAVLink_servo_output_raw_message(
                u & 0xFFFFFFFF, 0, *m, 1000, 1000, 1000, 1000), stamp)
            send(mavlink.MAVLink_attitude_message(u // 1000, 0.01, 0.02, 0.03, *g), stamp)
    return packets


def _df_record(type_id: int, struct_fmt: str, *values) -> bytes:
    return b"\xa3\x95" + bytes((type_id,)) + struct.pack("<" + struct_fmt, *values)


_DF_CODES = {"Q": "Q", "B": "B", "f": "f", "h": "h", "H": "H", "I": "I", "n": "4s",
             "N": "16s", "Z": "64s"}
_DF_MESSAGES = {  # type: (name, format characters, columns)
    0x80: ("FMT", "BBnNZ", "Type,Length,Name,Format,Columns"),
    64: ("PARM", "QNf", "TimeUS,Name,Value"),
    65: ("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    66: ("RCOU", "QHHHHHHHH", "TimeUS,C1,C2,C3,C4,C5,C6,C7,C8"),
    67: ("ATT", "QhhhhHH", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw"),
}


def _df_struct(chars: str) -> str:
    return "".join(_DF_CODES[c] for c in chars)


def write_dataflash(path: Path, n: int) -> int:
    """FMT, PARM, then per tick IMU, RCOU and ATT; returns the number of messages."""
    us, gyro, motors = flight(n)
    out = bytearray()
    for type_id, (name, chars, columns) in _DF_MESSAGES.items():
        length = 3 + struct.calcsize("<" + _df_struct(chars))
        out += _df_record(0x80, "BB4s16s64s", type_id, length, name.encode(), chars.encode(),
                          columns.encode())
    for name, value in (("FRAME_CLASS", 1.0), ("FRAME_TYPE", 1.0)):
        out += _df_record(64, _df_struct("QNf"), 0, name.encode(), value)
    messages = len(_DF_MESSAGES) + 2
    imu, rcou, att = (_df_struct(_DF_MESSAGES[k][1]) for k in (65, 66, 67))
    for u, g, m in zip(us.tolist(), gyro.tolist(), motors.tolist(), strict=True):
        out += _df_record(65, imu, u, 0, *g, 0.1, -0.2, -9.8)
        out += _df_record(66, rcou, u, *m, 1000, 1000, 1000, 1000)
        out += _df_record(67, att, u, 0, 57, 0, -57, 9000, 9000)
        messages += 3
    path.write_bytes(bytes(out))
    return messages


def write_csv(path: Path, n: int) -> int:
    """``write_csv_log`` of the samples the vehicle sent; returns the number of rows."""
    us, gyro, motors = flight(n)
    log = build_log(us * 1e-6, np.column_stack([gyro.astype(np.float64), motors]),
                    source="bench", frame="x")
    write_csv_log(log, path)
    return len(log)


# -- timing --------------------------------------------------------------------------------
def _best_of(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    """Best wall time of ``repeats`` runs after one warm-up run, s."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def _pymavlink_tlog(path: Path, limit: int) -> tuple[int, float]:
    """(packets, s): ``mavlogfile`` parsing the first ``limit`` packets."""

    def run() -> int:
        conn = mavutil.mavlogfile(str(path), notimestamps=False)
        count = 0
        try:
            while count < limit and conn.recv_msg() is not None:
                count += 1
        finally:
            conn.close()
        return count

    count = run()
    return count, _best_of(run)


def _pymavlink_dataflash(path: Path) -> tuple[int, float]:
    """(messages, s): ``DFReader_binary`` indexing the file, then every message."""
    from pymavlink import DFReader

    def run() -> int:
        log = DFReader.DFReader_binary(str(path))
        count = 0
        try:
            while log.recv_msg() is not None:
                count += 1
        finally:
            log.close()
        return count

    count = run()
    return count, _best_of(run)


def reader_figures(quick: bool, minutes: float = 60.0) -> list[dict]:
    """Each reader on a ``minutes``-long 100 Hz flight (20 s with ``quick``): one dict
    per format with ``format``, ``records``, ``samples``, ``bytes``, ``seconds`` (best
    of 3), ``records_per_s``, ``pymavlink_records_per_s`` and ``ratio``."""
    seconds = 20.0 if quick else 60.0 * minutes
    n = int(round(seconds * RATE_HZ))
    limit = 2_000 if quick else PYMAVLINK_RECORDS
    figures = []
    with tempfile.TemporaryDirectory(prefix="gcs-bench-readers-") as tmp:
        tmp = Path(tmp)
        tlog, binlog, csvlog = tmp / "flight.tlog", tmp / "flight.bin", tmp / "flight.csv"
        written = {"tlog": write_tlog(tlog, n), "bin": write_dataflash(binlog, n),
                   "csv": write_csv(csvlog, n)}
        short = tmp / "short.bin"  # pymavlink's DataFlash reader on the same stream
        short_n = max(1, limit // 3)
        write_dataflash(short, short_n)
        reference = {"tlog": _pymavlink_tlog(tlog, limit), "bin": _pymavlink_dataflash(short)}
        reference["csv"] = reference["tlog"]
        for name, path, reader in (("tlog", tlog, read_tlog), ("bin", binlog,
                                                               read_dataflash_log),
                                   ("csv", csvlog, read_csv_log)):
            samples = len(reader(path))
            elapsed = _best_of(lambda path=path, reader=reader: reader(path))
            count, ref_s = reference[name]
            rate, ref_rate = written[name] / elapsed, count / ref_s
            figures.append({
                "format": name, "records": written[name], "samples": samples,
                "bytes": path.stat().st_size, "seconds": elapsed, "records_per_s": rate,
                "pymavlink_records_per_s": ref_rate, "ratio": rate / ref_rate,
            })
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0,
                        help="length of the flight, min (default 60)")
    parser.add_argument("--quick", action="store_true", help="a 20 s flight (smoke test)")
    args = parser.parse_args(argv)
    if not args.minutes > 0:
        parser.error("--minutes must be positive")
    seconds = 20.0 if args.quick else 60.0 * args.minutes
    print(f"== flight-log readers: {seconds:g} s at {RATE_HZ} Hz, best of {REPEATS} "
          f"({os.cpu_count()} cores) ==")
    for f in reader_figures(args.quick, args.minutes):
        against = "pymavlink" if f["format"] != "csv" else "pymavlink's tlog parser"
        print(f"  .{f['format']:<4} {f['records']:>9,} records ({f['bytes'] / 1e6:6.1f} MB) "
              f"-> {f['samples']:>8,} samples in {f['seconds']:6.3f} s: "
              f"{f['records_per_s']:>11,.0f} records/s, {f['ratio']:5.1f}x {against} "
              f"({f['pymavlink_records_per_s']:,.0f}/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
