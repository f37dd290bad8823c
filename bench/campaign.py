"""The campaign in the browser at a fleet's scale: 200 logs, 100 hours of flight, through
``gcs campaign`` on a local Dask cluster, and beside a live station (``make bench``
does not run it: it takes tens of minutes; run it by hand).

Prints figures, asserts nothing. The logs: 10 vehicles x 20 flights of 30 minutes, one a
day, the paper's linear model flown closed loop with the vehicle's multisine in bursts
(``gcs.sim.logbook.fly_linear_csv``, 100 Hz, CSV), ``v03`` with motor 2 cut 30 % from
its 16th flight and ``v07`` with motor 1 cut on its last; made once on a local cluster
and kept (``--dir``) or in a temporary folder. Every figure comes from the processes a
user runs, over HTTP:

1. ``gcs campaign DIR --workers 2`` with no cache: the time from the process's start to
   the first listing of every log, and to every log estimated; the peak memory of its
   processes (the campaign and the cluster's, from /proc);
2. the same again (a re-visit): every log from the cache;
3. one new log copied in: the time from the page's reload until it is estimated, and
   how many logs were estimated for it;
4. a live station (``gcs serve`` + ``gcs sim``, the vehicle in real time at 100 Hz,
   ``GET /api/state`` polled at 20 Hz): its sample loss (samples taken against the
   vehicle's 100 Hz over the vehicle time, and the link's lost packets) and the REST
   latency (median, p95, max), alone, then while ``gcs campaign`` estimates the whole
   folder beside it (2 workers), then while the station's own sessions page estimates it
   (its record folder being DIR: 1 worker, both at lowered priority).

    python bench/campaign.py [--dir DIR] [--logs 200] [--minutes 30] [--quick]

``--quick``: 12 logs of 2 minutes (a smoke run).
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

VEHICLES = 10
DEGRADED = {"v03": (2, 15), "v07": (1, 19)}  # vehicle -> (motor, from this flight on)
DAY_S = 86_400.0
TOKEN = "bench-campaign-token-0123456789"
MANIFEST = "campaign-bench.json"
IMU_RATE_HZ = 100.0
POLL_HZ = 20.0


def plan(logs: int) -> list[tuple[str, int, int | None]]:
    """(vehicle, flight, degraded motor) of every log."""
    per = max(1, -(-logs // VEHICLES))
    out = []
    for v in range(VEHICLES):
        vehicle = f"v{v:02d}"
        motor, first = DEGRADED.get(vehicle, (None, per))
        first = min(first, per - 1) if motor is not None else first
        out += [(vehicle, k, motor if k >= first else None) for k in range(per)]
    return out[:logs]


def fly_one(root: str, vehicle: str, flight: int, motor: int | None, minutes: float) -> str:
    from datetime import UTC, datetime

    from gcs.sim.logbook import fly_linear_csv

    day = datetime.fromtimestamp(1.78e9 + flight * DAY_S, UTC).strftime("%Y-%m-%d")
    path = Path(root) / vehicle / f"{day}-flight{flight:02d}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    fly_linear_csv(path, seed=1000 * int(vehicle[1:]) + flight, duration_s=60.0 * minutes,
                   degraded_motor=motor)
    return str(path)


def make_logs(root: Path, logs: int, minutes: float) -> list[str]:
    """The logs under ``root`` (made on a local cluster), or the ones a run left there."""
    manifest = root / MANIFEST
    wanted = plan(logs)
    key = {"logs": logs, "minutes": minutes}
    if manifest.is_file():
        known = json.loads(manifest.read_text())
        if known.get("key") == key and all(Path(p).is_file() for p in known["paths"]):
            print(f"  reusing the {len(known['paths'])} logs in {root}")
            return known["paths"]
    from distributed import Client

    from gcs.fleet import local_cluster

    start = time.perf_counter()
    with local_cluster(2) as cluster, Client(cluster) as client:
        futures = [client.submit(fly_one, str(root), v, k, m, minutes, pure=False)
                   for v, k, m in wanted]
        paths = client.gather(futures)
    manifest.write_text(json.dumps({"key": key, "paths": paths}))
    print(f"  flew {len(paths)} logs of {minutes:g} min in {time.perf_counter() - start:.0f} s")
    return paths


# -- the processes ---------------------------------------------------------------------------
def gcs(*argv: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "GCS_OPERATOR_TOKEN": TOKEN}
    return subprocess.Popen([sys.executable, "-m", "gcs.cli", *argv], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def wait_url(process: subprocess.Popen, marker: str, timeout_s: float = 120.0) -> str:
    """The URL on the line of ``process``'s output that starts with ``marker``."""
    found: list[str] = []
    done = threading.Event()

    def read() -> None:
        for line in process.stdout:
            if not done.is_set() and line.strip().startswith(marker):
                found.append(line.split()[-1])
                done.set()

    threading.Thread(target=read, daemon=True).start()
    if not done.wait(timeout_s):
        raise RuntimeError(f"no {marker!r} line in {timeout_s} s (exit {process.poll()})")
    return found[0]


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def get(url: str, timeout_s: float = 30.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout_s) as r:
        return json.loads(r.read())


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TreeMemory:
    """The peak resident memory of a process and all its descendants (from /proc)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.peak_bytes = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _tree(self) -> list[int]:
        children: dict[int, list[int]] = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    with open(f"/proc/{entry}/stat") as f:
                        parent = int(f.read().rsplit(")", 1)[1].split()[1])
                except (OSError, ValueError, IndexError):
                    continue
                children.setdefault(parent, []).append(int(entry))
        out, todo = [], [self.pid]
        while todo:
            pid = todo.pop()
            out.append(pid)
            todo += children.get(pid, [])
        return out

    def _run(self) -> None:
        while not self._stop.wait(0.5):
            total = 0
            for pid in self._tree():
                try:
                    with open(f"/proc/{pid}/statm") as f:
                        total += int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
                except (OSError, ValueError):
                    pass
            self.peak_bytes = max(self.peak_bytes, total)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(timeout=2)
        return self.peak_bytes / 1e6


def wait_until(url: str, done, timeout_s: float) -> tuple[float, dict]:
    start = time.perf_counter()
    deadline = time.monotonic() + timeout_s
    last: dict = {}
    while time.monotonic() < deadline:
        try:
            last = get(url)
            if done(last):
                return time.perf_counter() - start, last
        except OSError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"timed out after {timeout_s} s: {json.dumps(last)[:400]}")


def all_done(total: int):
    """Every one of ``total`` logs estimated (a station's live session may be listed
    besides, being written)."""
    return lambda p: p["by_state"]["done"] + p["by_state"]["failed"] >= total and \
        p["by_state"]["waiting"] + p["by_state"]["estimating"] == 0


# -- 1-3: the campaign -------------------------------------------------------------------------
def campaign_runs(root: Path, logs: list[str], minutes: float, workers: int) -> None:
    shutil.rmtree(root / ".campaign", ignore_errors=True)
    total = len(logs)
    print(f"== gcs campaign over {total} logs ({total * minutes / 60:.0f} h of flight, "
          f"{sum(Path(p).stat().st_size for p in logs) / 1e9:.1f} GB), {workers} workers ==")
    started = time.perf_counter()
    process = gcs("campaign", str(root), "--port", "0", "--workers", str(workers))
    memory = TreeMemory(process.pid)
    try:
        url = wait_url(process, "sessions page")
        listed, _ = wait_until(url + "api/flights", lambda d: len(d["flights"]) >= total, 300)
        first = time.perf_counter() - started
        done_s, progress = wait_until(url + "api/progress", all_done(total), 7200)
        full = time.perf_counter() - started
    finally:
        stop(process)
        peak_mb = memory.stop()
    print(f"  first listing of all {total}: {first:6.2f} s after the start "
          f"(the page answered in {listed:.2f} s)")
    print(f"  every log estimated:  {full:6.1f} s after the start "
          f"({progress['estimated']} estimated, {progress['by_state']['failed']} failed; "
          f"{total * minutes * 60 / full:.0f} s of flight per second)")
    print(f"  peak memory of the campaign and its cluster: {peak_mb:.0f} MB")

    started = time.perf_counter()
    process = gcs("campaign", str(root), "--port", "0", "--workers", str(workers))
    try:
        url = wait_url(process, "sessions page")
        _, progress = wait_until(url + "api/progress", all_done(total), 600)
        revisit = time.perf_counter() - started
        print(f"  re-visit (a new process, the cache): {revisit:6.2f} s after the start "
              f"to every log listed and estimated ({progress['from_cache']} from the cache, "
              f"{progress['estimated']} estimated, cluster {progress['cluster']})")
        new = fly_one(str(root), "v00", 999, None, minutes)
        started = time.perf_counter()
        get(url + "api/flights?rescan=1")
        _, after = wait_until(url + "api/progress", all_done(total + 1), 600)
        print(f"  one new log ({minutes:g} min): {time.perf_counter() - started:6.2f} s from "
              f"the reload to it estimated ({after['estimated']} estimated, "
              f"{after['from_cache']} from the cache, cluster {after['cluster']})")
    finally:
        stop(process)
        Path(new).unlink(missing_ok=True)


# -- 4: beside a live station ----------------------------------------------------------------
class Poller:
    """``GET /api/state`` at 20 Hz on one keep-alive connection: latencies and the
    samples counter against the vehicle's time."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.latency_s: list[float] = []
        self.failures = 0
        self.first: dict | None = None
        self.last: dict | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
        due = time.monotonic()
        while not self._stop.is_set():
            sent = time.perf_counter()
            try:
                conn.request("GET", "/api/state")
                doc = json.loads(conn.getresponse().read())
                self.latency_s.append(time.perf_counter() - sent)
                self.first = self.first or doc
                self.last = doc
            except (OSError, http.client.HTTPException, ValueError):
                self.failures += 1
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
            due += 1.0 / POLL_HZ
            self._stop.wait(max(0.0, due - time.monotonic()))

    def result(self) -> str:
        self._stop.set()
        self._thread.join(timeout=15)
        lat = sorted(self.latency_s)
        if not lat or self.first is None or self.last is None:
            return "no answers"
        vt = (self.last["vehicle_time_s"] or 0.0) - (self.first["vehicle_time_s"] or 0.0)
        samples = self.last["samples"] - self.first["samples"]
        lost = self.last["link"]["lost_packets"] - self.first["link"]["lost_packets"]
        expected = vt * IMU_RATE_HZ
        loss = 100.0 * (1.0 - samples / expected) if expected > 0 else float("nan")
        loss = 0.0 if abs(loss) < 0.005 else loss  # not "-0.00 %"
        p95 = lat[min(len(lat) - 1, int(0.95 * len(lat)))]
        return (f"samples {samples} over {vt:.0f} s of vehicle time: loss {loss:.2f} % "
                f"(link: {lost} packets lost); REST median {1e3 * statistics.median(lat):.1f} "
                f"ms, p95 {1e3 * p95:.1f} ms, max {1e3 * lat[-1]:.0f} ms ({len(lat)} requests, "
                f"{self.failures} failed)")


def live_station(root: Path, total: int, baseline_s: float, workers: int) -> None:
    print("== a live station (gcs serve + gcs sim at 100 Hz, GET /api/state at 20 Hz) ==")
    for phase in ("alone", "beside gcs campaign", "its own sessions page"):
        shutil.rmtree(root / ".campaign", ignore_errors=True)
        udp = free_port()
        record = root if phase == "its own sessions page" else Path(tempfile.mkdtemp(
            prefix="gcs-bench-sessions-"))
        serve = gcs("serve", "--no-dashboard", "--rest-port", "0", "--record-dir", str(record),
                    "--connect", f"udpin:127.0.0.1:{udp}")
        sim = other = None
        try:
            sessions = wait_url(serve, "sessions", 120)
            port = int(sessions.split(":")[2].split("/")[0])
            sim = gcs("sim", "--excite", "--connect", f"udpout:127.0.0.1:{udp}")
            time.sleep(8.0)  # the station has the vehicle, its parameters and estimator
            poller = Poller(port)
            if phase == "alone":
                time.sleep(baseline_s)
                took = baseline_s
            else:
                started = time.perf_counter()
                if phase == "beside gcs campaign":
                    other = gcs("campaign", str(root), "--port", "0", "--workers", str(workers))
                    page = wait_url(other, "sessions page")
                else:
                    page = sessions
                    get(page + "api/flights?rescan=1")
                wait_until(page + "api/progress", all_done(total), 7200)
                took = time.perf_counter() - started
            print(f"  {phase:<22} ({took:5.0f} s): {poller.result()}")
        finally:
            for process in (other, sim, serve):
                if process is not None:
                    stop(process)
            if record != root:
                shutil.rmtree(record, ignore_errors=True)
            for live in root.glob("2*-*"):  # the station's own session in DIR
                if live.is_dir() and (live / "telemetry.tlog").is_file():
                    shutil.rmtree(live, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, help="keep (and reuse) the logs here")
    parser.add_argument("--logs", type=int, default=200)
    parser.add_argument("--minutes", type=float, default=30.0, help="each log's length")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline", type=float, default=30.0,
                        help="seconds of the live station alone")
    parser.add_argument("--skip-live", action="store_true", help="the campaign figures only")
    parser.add_argument("--live-only", action="store_true",
                        help="the live station's figures only, over the logs in --dir")
    parser.add_argument("--quick", action="store_true", help="12 logs of 2 minutes")
    args = parser.parse_args(argv)
    if args.quick:
        args.logs, args.minutes, args.baseline = 12, 2.0, 10.0
    print(f"== bench/campaign.py: {args.logs} logs of {args.minutes:g} min "
          f"({os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}: the machine "
          f"is shared, figures move with its load) ==")
    with tempfile.TemporaryDirectory(prefix="gcs-bench-campaign-") as tmp:
        root = (args.dir or Path(tmp) / "fleet").resolve()
        root.mkdir(parents=True, exist_ok=True)
        if args.live_only:
            logs = sorted(str(p) for p in root.glob("*/*.csv"))
            print(f"  the {len(logs)} logs in {root}")
        else:
            logs = make_logs(root, args.logs, args.minutes)
            campaign_runs(root, logs, args.minutes, args.workers)
        if not args.skip_live:
            live_station(root, len(logs), args.baseline, args.workers)
    print(f"  load average at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
