"""Hostile traffic the station survives (``make bench``): a ``gcs serve`` process on
loopback takes a stream of fuzzed MAVLink datagrams as fast as it drains them, then
the simulated vehicle flies to it.

Prints figures, asserts nothing: datagrams sent and handled per second (what the
station's link counted: decoded, bad, unknown), whether the process survived, its
memory before and after, and how long after the vehicle started its estimates were
usable.

    python bench/fuzz.py [--datagrams 100000] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

from gcs.contract.dialect import mavlink
from gcs.sim.endpoint import VehicleEndpoint, run
from gcs.sim.vehicle import SimulatedVehicle

TYPES = ("HEARTBEAT", "HIGHRES_IMU", "SERVO_OUTPUT_RAW", "ATTITUDE", "PARAM_VALUE",
         "NAMED_VALUE_FLOAT", "STATUSTEXT", "RAW_IMU", "SYS_STATUS")
EXTREMES = (float("nan"), float("inf"), -float("inf"), 3.4e38, -1e30, 0.0, 1e-40)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _value(rng: random.Random, kind: str, length: int):
    base = kind.split("[")[0].removesuffix("_mavlink_version")
    if base == "char":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(length + 1)))
    if length:
        return [_value(rng, base, 0) for _ in range(length)]
    if base in ("float", "double"):
        return rng.choice(EXTREMES) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6)
    bits = int(re.sub(r"\D", "", base))
    signed = not base.startswith("u")
    lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
    return rng.choice((lo, hi, 0, rng.randint(lo, hi)))


def datagram(rng: random.Random) -> bytes:
    kind = rng.random()
    if kind < 0.2:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
    if kind < 0.35:
        msg_id = rng.randrange(20000, 2**24)
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(30)))
        return struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1,
                           msg_id & 0xFFFF, msg_id >> 16) + payload + b"\x00\x00"
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{rng.choice(TYPES)}")]
    values = [_value(rng, t, cls.array_lengths[cls.orders[i]])
              for i, t in enumerate(cls.fieldtypes)]
    frame = bytearray(cls(*values).pack(mavlink.MAVLink(None, srcSystem=rng.choice((1, 1, 42)),
                                                        srcComponent=1)))
    if kind < 0.6:
        bit = rng.randrange(8 * len(frame))
        frame[bit // 8] ^= 1 << (bit % 8)
    elif kind < 0.75:
        frame = frame[:rng.randrange(1, len(frame))]
    return bytes(frame)


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def _state(rest: str) -> dict:
    with urllib.request.urlopen(rest + "/api/state", timeout=5) as reply:
        return json.loads(reply.read())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--datagrams", type=int, default=100_000)
    parser.add_argument("--quick", action="store_true", help="5000 datagrams")
    args = parser.parse_args()
    count = 5000 if args.quick else args.datagrams
    port = free_port()
    with tempfile.TemporaryDirectory() as folder:
        station = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "serve", "--no-dashboard", "--rest-port", "0",
             "--connect", f"udpin:127.0.0.1:{port}", "--record-dir", folder],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        rest = None
        for line in station.stdout:
            match = re.search(r"REST API\s+(http://\S+)/api/state", line)
            if match:
                rest = match.group(1)
                break
        time.sleep(1.0)
        rss0 = _rss_mb(station.pid)
        rng = random.Random(0)
        packets = [datagram(rng) for _ in range(count)]
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        start = time.perf_counter()
        for k, packet in enumerate(packets):
            sender.sendto(packet, ("127.0.0.1", port))
            if k % 200 == 199:
                time.sleep(0.005)  # keep within what the kernel buffers; drops prove nothing
        sent_s = time.perf_counter() - start
        time.sleep(1.0)
        link = _state(rest)["link"]
        handled = link["messages_received"] + link["other_messages"] + link["bad_packets"] \
            + link["unknown_messages"] + link["signature_rejected"]
        alive = station.poll() is None
        vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1})
        vehicle.firmware.start_estimation()
        endpoint = VehicleEndpoint(vehicle, f"udpout:127.0.0.1:{port}")
        stop = threading.Event()
        flying = threading.Thread(target=run, args=(vehicle, endpoint, 20.0),
                                  kwargs={"should_stop": stop.is_set}, daemon=True)
        flying.start()
        t0 = time.monotonic()
        usable_s = None
        while time.monotonic() - t0 < 15.0 and usable_s is None:
            roll = _state(rest)["estimates"]["station"].get("roll")
            if roll and roll["verdict"] and roll["verdict"]["usable"]:
                usable_s = time.monotonic() - t0
            time.sleep(0.1)
        stop.set()
        flying.join(timeout=5.0)
        endpoint.close()
        rss1 = _rss_mb(station.pid)
        station.send_signal(signal.SIGTERM)
        station.communicate(timeout=10)
        sender.close()
    print("== fuzz ==")
    print(f"datagrams sent        {count} in {sent_s:.2f} s ({count / sent_s:,.0f}/s)")
    print(f"handled by the link   {handled} ({handled / sent_s:,.0f}/s; the rest held "
          "inside others or dropped by the kernel)")
    print(f"station survived      {'yes' if alive else 'NO'}")
    print(f"station memory        {rss0:.1f} MB -> {rss1:.1f} MB ({rss1 - rss0:+.1f} MB, "
          "the vehicle's estimation included)")
    print(f"estimates usable      {usable_s:.2f} s after the vehicle started"
          if usable_s is not None else "estimates usable      NOT within 15 s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
