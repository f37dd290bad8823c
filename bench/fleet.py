"""A fleet's evening: 50 simulated flight logs through ``gcs fleet`` on a local Dask
cluster with 2 workers, against a serial loop (``make bench``).

Prints figures, asserts nothing. The fleet: 10 vehicles, 5 flights each, one a day,
flown by the simulated vehicle and written as the station records them
(``gcs.sim.logbook.fly_tlog``: NDI, multisine on all three axes, 30 s each, known
truth). Three vehicles have a motor degraded 30 % (the firmware's fault injection):

- ``v03`` motor 2 on its last two flights (a drop against its own history and the fleet),
- ``v06`` motor 1 on its last flight (the same),
- ``v08`` motor 3 on every flight (no history to drop from: the fleet's median shows it).

Timed, each with its median over repeats (the machine is shared, so single figures
move): the serial loop (``gcs.fleet.serial_rows``: every log through ``gcs estimate``'s
code, one after another, in this process, kernels already loaded), the same logs on a
local cluster of 2 worker processes (``gcs.fleet.run_fleet``; the cluster's start and
its workers' first, cold, run shown apart) and the whole ``gcs fleet`` command as a
user runs it (a new process: start, cluster, run, Parquet, summary), against a shell
loop of ``gcs estimate LOG --json`` (10 logs, scaled to 50). Then the summary:
which vehicles were flagged against which were degraded, and the degraded motors'
estimates against their truth.

    python bench/fleet.py [--logs DIR] [--repeats 5] [--quick]

``--logs DIR`` keeps the flown logs there and reuses them on the next run (flying them
takes a minute or two).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gcs.estimator.model import PAPER_TRUTH, ModelParams, plus_model
from gcs.fleet import find_logs, local_cluster, run_fleet, serial_rows, summarize

VEHICLES = 10
FLIGHTS = 5
FLIGHT_S = 30.0
DAY_S = 86_400.0
START_S = 1.78e9  # 2026-05-28 UTC
DEGRADED = {  # vehicle -> (motor, flights from this index on)
    "v03": (2, 3),
    "v06": (1, 4),
    "v08": (3, 0),
}
WORKERS = 2
SHELL_LOOP_LOGS = 10  # gcs estimate processes timed for the shell loop's figure
QUICK = {"VEHICLES": 4, "FLIGHTS": 3, "FLIGHT_S": 10.0, "SHELL_LOOP_LOGS": 1,
         "DEGRADED": {"v01": (2, 2), "v03": (1, 0)}}  # --quick: a smoke run
MODEL = plus_model()
MANIFEST = "fleet.json"


def plan() -> list[tuple[str, int, int, int | None]]:
    """(vehicle, flight, seed, degraded motor) of every log."""
    flights = []
    for v in range(VEHICLES):
        vehicle = f"v{v:02d}"
        motor, first = DEGRADED.get(vehicle, (None, FLIGHTS))
        for k in range(FLIGHTS):
            flights.append((vehicle, k, 100 * v + k, motor if k >= first else None))
    return flights


def fly_one(root: str, duration_s: float, vehicle: str, flight: int, seed: int,
            motor: int | None) -> dict:
    """One flight written to ``root/vehicle/flight-K.tlog``; its truth as a dict."""
    from gcs.sim.logbook import fly_tlog

    path = Path(root) / vehicle / f"flight-{flight}.tlog"
    path.parent.mkdir(parents=True, exist_ok=True)
    flown = fly_tlog(path, seed=seed, duration_s=duration_s, degraded_motor=motor,
                     wall_start_s=START_S + flight * DAY_S + 600.0 * int(vehicle[1:]))
    return {"path": str(path), "motor": motor,
            "effectiveness": flown.truth.effectiveness.tolist()}


def fly_fleet(root: Path, client) -> dict[str, dict]:
    """Every flight of ``plan()`` under ``root`` (flown on the cluster's workers), or the
    ones a previous run left there; log path -> truth."""
    manifest = root / MANIFEST
    wanted = plan()
    if manifest.is_file():
        known = json.loads(manifest.read_text())
        if len(known) == len(wanted) and all(Path(p).is_file() for p in known):
            print(f"  reusing the {len(known)} logs in {root}")
            return known
    start = time.perf_counter()
    futures = [client.submit(fly_one, str(root), FLIGHT_S, *flight, pure=False)
               for flight in wanted]
    truth = {r["path"]: r for r in client.gather(futures)}
    manifest.write_text(json.dumps(truth))
    print(f"  flew {len(truth)} flights of {FLIGHT_S:g} s on {WORKERS} workers in "
          f"{time.perf_counter() - start:.0f} s")
    return truth


def _timed(fn) -> tuple[object, float]:
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def _compare(rows: list[dict], serial: list[dict]) -> str:
    """Which fields differ between two runs' rows, and by how much (the workers run
    numpy's BLAS on one thread, as Dask sets them up, this process on several: sums in
    another order may differ in the last bits)."""
    worst: dict[str, float] = {}
    for a, b in zip(rows, serial, strict=True):
        for key in set(a) | set(b):
            x, y = a.get(key), b.get(key)
            if x == y:
                continue
            if isinstance(x, float) and isinstance(y, float):
                worst[key] = max(worst.get(key, 0.0), abs(x - y) / max(abs(y), 1e-300))
            else:
                worst[key] = float("inf")
    if not worst:
        return "identical"
    return "identical but " + ", ".join(f"{k} (relative {v:.1e})" for k, v in worst.items())


def _fmt(times: list[float]) -> str:
    return (f"median {statistics.median(times):6.2f} s (runs: "
            f"{', '.join(f'{t:.2f}' for t in times)})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=Path, help="keep (and reuse) the flown logs here")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each (5)")
    parser.add_argument("--quick", action="store_true",
                        help="12 short flights, one run of each (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        globals().update(QUICK)
        args.repeats = 1
    from distributed import Client

    print(f"== gcs fleet: {VEHICLES * FLIGHTS} logs, {VEHICLES} vehicles, local Dask "
          f"cluster of {WORKERS} workers ({os.cpu_count()} cores, shared: figures move "
          f"with the machine's load) ==")
    with tempfile.TemporaryDirectory(prefix="gcs-bench-fleet-") as tmp:
        root = args.logs or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        cluster = local_cluster(WORKERS)
        cluster_s = time.perf_counter() - start
        with cluster, Client(cluster) as client:
            truth = fly_fleet(root, client)
            logs = find_logs([root])
            print(f"  {len(logs)} logs, {sum(Path(f.path).stat().st_size for f in logs) / 1e6:.0f}"
                  f" MB; degraded: " + ", ".join(
                      f"{v} motor {m} from flight {k}" for v, (m, k) in DEGRADED.items()))
            print(f"  local cluster started in {cluster_s:.2f} s")
            client.restart()  # the workers fresh, as a new cluster's would be
            start = time.perf_counter()
            rows = run_fleet(logs, {}, client)
            print(f"  Dask, {WORKERS} workers, first run (workers load the estimator): "
                  f"{time.perf_counter() - start:.2f} s")
            serial_rows(logs[:1], {})  # the kernels loaded here too, as the workers' are
            # serial and Dask runs alternate, so that the machine's load falls on both
            dask_times, serial_times, ratios = [], [], []
            for _ in range(args.repeats):
                rows, dask_s = _timed(lambda: run_fleet(logs, {}, client))
                serial, serial_s = _timed(lambda: serial_rows(logs, {}))
                dask_times.append(dask_s)
                serial_times.append(serial_s)
                ratios.append(serial_s / dask_s)
        print(f"  serial loop (this process):       {_fmt(serial_times)}")
        print(f"  Dask, {WORKERS} workers (warm):          {_fmt(dask_times)}")
        print(f"  serial / Dask, run by run: {', '.join(f'{r:.2f}' for r in ratios)} "
              f"(median {statistics.median(ratios):.2f}x; at most {WORKERS}x on {WORKERS} "
              f"free cores)")
        print(f"  Dask rows against the serial loop's: {_compare(rows, serial)}")
        out = Path(tmp) / "fleet.parquet"
        command = [sys.executable, "-m", "gcs.cli", "fleet", str(root), "--out", str(out),
                   "--workers", str(WORKERS), "--json"]
        cli_times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            done = subprocess.run(command, capture_output=True, text=True, check=False)
            cli_times.append(time.perf_counter() - start)
        print(f"  gcs fleet, whole command (new process, cluster, Parquet): {_fmt(cli_times)}"
              f"   exit {done.returncode}")
        sample = logs[:: len(logs) // SHELL_LOOP_LOGS][:SHELL_LOOP_LOGS]
        start = time.perf_counter()
        for log in sample:
            subprocess.run([sys.executable, "-m", "gcs.cli", "estimate", log.path, "--json"],
                           capture_output=True, check=False)
        shell_s = (time.perf_counter() - start) * len(logs) / len(sample)
        print(f"  a shell loop of gcs estimate LOG --json ({len(sample)} logs, scaled to "
              f"{len(logs)}): {shell_s:6.1f} s, "
              f"{shell_s / statistics.median(cli_times):.1f}x the gcs fleet command")
        summary = summarize(rows)
        cli_summary = json.loads(done.stdout) if done.returncode == 0 else {}
        report(summary, cli_summary, rows, truth)
    return 0


def report(summary, cli_summary: dict, rows: list[dict], truth: dict[str, dict]) -> None:
    print("== summary ==")
    expected = tuple(sorted(DEGRADED))
    verdict = "all flagged and no other" if summary.flagged == expected else "MISMATCH"
    print(f"  flagged {', '.join(summary.flagged) or 'none'}; degraded "
          f"{', '.join(expected)}: {verdict}; the command's summary the same: "
          f"{cli_summary.get('flagged') == list(expected)}")
    print(f"  logs failed: {len(summary.failed)}; axes not to be trusted: "
          f"{summary.untrusted_rows} of {summary.rows}")
    for d in summary.drops:
        print(f"  {d.describe()}")
    print("== degraded motors: estimate vs truth (the vehicle's latest log) ==")
    for vehicle, (motor, _) in DEGRADED.items():
        log = summary.judged.get(vehicle)
        true = ModelParams(PAPER_TRUTH.damping, truth[log]["effectiveness"]) if log else None
        for r in rows:
            if r["log"] != log or r["axis"] == "yaw":
                continue
            for name, reg in zip(MODEL.axis(r["axis"]).parameters,
                                 MODEL.axis(r["axis"]).regressors, strict=True):
                if reg == f"u{motor}":
                    value = true.value(MODEL, name)
                    print(f"  {vehicle} {name}: {r[name]:+.4f} ± {r[name + '_2sigma']:.4f} "
                          f"(truth {value:+.4f}, {100 * (r[name] / value - 1):+.1f} %; "
                          f"healthy {PAPER_TRUTH.value(MODEL, name):+.4f})")


if __name__ == "__main__":
    sys.exit(main())
