"""Does the station ever say "ok" about numbers the data does not hold? (``make bench``)

Prints figures, asserts nothing. Real processes on loopback, as in the field: ``gcs
serve`` (REST only) and ``gcs sim`` (onboard FTR on) flying ``--speed`` times faster
than the wall clock; this script reads ``/api/state`` about 20 times a second and
acts through the REST API as an operator would.

1. Unexcited flights (no excitation at all), one per seed: every axis-report of
   either source (station, onboard mirror) whose verdict is usable while a B or C
   term's 2-sigma band misses the truth is counted (goal: 0); the verdict words seen;
   the push plan at the end (goal: no row ready, every row flagged).
2. Excited flights: the excitation switched on through ``POST /api/excitation`` after
   a hover; per seed, how long after it the station's roll and pitch verdicts turn
   ok, and the 90 % convergence of the B and C terms (the paper's measure: within
   10 % of the truth and staying there for 1 s), from ``/api/history``.

    python bench/honesty.py [--seeds 10] [--unexcited-s 45] [--speed 3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections import Counter
from pathlib import Path

import numpy as np
from stamped import free_port

from gcs.estimator.model import PAPER_TRUTH, plus_model
from gcs.sim.scenarios import convergence_time

TOKEN = "bench-operator-token-0123456789"
MODEL = plus_model()
MOTOR_TERMS = ("Br", "Cr", "Bp", "Cp")
TRUTH = {name: PAPER_TRUTH.value(MODEL, name) for a in MODEL.axes for name in a.parameters}
POLL_S = 0.05


class Flight:
    """``gcs serve`` and ``gcs sim`` on free loopback ports, stopped on exit."""

    def __init__(self, seed: int, speed: float, wall_s: float, folder: Path) -> None:
        port = free_port()
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "GCS_OPERATOR_TOKEN": TOKEN}
        self.station = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "serve", "--no-dashboard", "--rest-port", "0",
             "--connect", f"udpin:127.0.0.1:{port}", "--record-dir", str(folder),
             "--duration", str(wall_s + 30)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        self.rest = None
        for line in self.station.stdout:
            match = re.search(r"REST API\s+(http://\S+)/api/state", line)
            if match:
                self.rest = match.group(1)
                break
        if self.rest is None:
            raise RuntimeError("the station did not start")
        self.vehicle = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli", "sim", "--connect", f"udpout:127.0.0.1:{port}",
             "--seed", str(seed), "--speed", str(speed), "--duration", str(wall_s)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)

    def get(self, path: str) -> dict:
        request = urllib.request.Request(self.rest + path,
                                         headers={"Authorization": f"Bearer {TOKEN}"})
        with urllib.request.urlopen(request, timeout=10) as reply:
            return json.loads(reply.read())

    def post(self, path: str, body: dict) -> dict:
        request = urllib.request.Request(
            self.rest + path, data=json.dumps(body).encode(), method="POST",
            headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=10) as reply:
            return json.loads(reply.read())

    def close(self) -> None:
        for process in (self.vehicle, self.station):
            if process.poll() is None:
                process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
        self.station.stdout.close()

    def __enter__(self) -> Flight:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _misses(axis: dict) -> list[str]:
    """The B and C terms whose 2-sigma band misses the truth (or has no bound)."""
    out = []
    for name, p in axis["parameters"].items():
        if name in MOTOR_TERMS:
            value, two_sigma = p["value"], p["two_sigma"]
            if value is None or two_sigma is None or abs(value - TRUTH[name]) > two_sigma:
                out.append(name)
    return out


def unexcited(seed: int, seconds: float, speed: float) -> dict:
    """One flight without excitation: the reports, the words, the final push plan."""
    wall = seconds / speed
    reports = usable = usable_missing = 0
    words: Counter[str] = Counter()
    with tempfile.TemporaryDirectory() as folder, Flight(seed, speed, wall + 5, Path(folder)) as f:
        start = time.monotonic()
        vehicle_t = 0.0
        while time.monotonic() - start < wall + 15 and vehicle_t < seconds:
            state = f.get("/api/state")
            vehicle_t = state["vehicle_time_s"] or 0.0
            for source in ("station", "onboard"):
                for axis in ("roll", "pitch"):
                    report = state["estimates"][source].get(axis)
                    if report is None or report["verdict"] is None:
                        continue
                    reports += 1
                    words[report["verdict"]["word"]] += 1
                    if report["verdict"]["usable"]:
                        usable += 1
                        usable_missing += bool(_misses(report))
            time.sleep(POLL_S)
        plan = f.get("/api/push/plan")
    rows = plan["rows"]
    return {"seed": seed, "vehicle_s": vehicle_t, "reports": reports, "usable": usable,
            "usable_missing": usable_missing, "words": dict(words),
            "plan_rows": len(rows), "plan_ready": sum(bool(r["included"]) for r in rows),
            "plan_unflagged": sum(not r["flags"] for r in rows),
            "plan_flags": sorted({flag for r in rows for flag in r["flags"]})}


def excited(seed: int, speed: float, hover_s: float = 5.0, after_s: float = 15.0) -> dict:
    """Hover unexcited, switch the excitation on through REST, measure how soon the
    station's verdicts turn ok and its B, C terms converge."""
    wall = (hover_s + after_s) / speed
    with tempfile.TemporaryDirectory() as folder, Flight(seed, speed, wall + 10,
                                                         Path(folder)) as f:
        deadline = time.monotonic() + wall + 20
        while (f.get("/api/state")["vehicle_time_s"] or 0.0) < hover_s:
            if time.monotonic() > deadline:
                raise RuntimeError("no telemetry")
            time.sleep(POLL_S)
        before = f.get("/api/state")["vehicle_time_s"]
        answer = f.post("/api/excitation", {"on": True})
        after = f.get("/api/state")["vehicle_time_s"]
        if not answer.get("ok"):
            raise RuntimeError(f"excitation refused: {answer}")
        t_on = 0.5 * (before + after)
        ok_at: dict[str, float] = {}
        vehicle_t = after
        while vehicle_t < t_on + after_s and time.monotonic() < deadline:
            state = f.get("/api/state")
            vehicle_t = state["vehicle_time_s"]
            for axis in ("roll", "pitch"):
                report = state["estimates"]["station"].get(axis)
                if axis not in ok_at and report and report["verdict"]["usable"]:
                    ok_at[axis] = vehicle_t - t_on
            time.sleep(POLL_S)
        history = f.get(f"/api/history?seconds={after_s + 5}")
    t = np.asarray(history["t"], dtype=float)
    converged = {}
    for name in MOTOR_TERMS:
        values = np.array([np.nan if v is None else v for v in history[f"station.{name}"]])
        converged[name] = convergence_time(t, values, np.full_like(t, TRUTH[name]), t_on,
                                           dwell_s=1.0)
    return {"seed": seed, "resolution_s": after - before, "ok_after_s": ok_at,
            "converged_s": converged}


def _fmt(values: list[float | None]) -> str:
    known = [v for v in values if v is not None]
    if not known:
        return "never"
    text = f"median {np.median(known):.2f} s, worst {max(known):.2f} s"
    missing = len(values) - len(known)
    return text + (f" ({missing} never)" if missing else "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--unexcited-s", type=float, default=45.0,
                        help="vehicle seconds per unexcited flight (default 45)")
    parser.add_argument("--speed", type=float, default=3.0)
    parser.add_argument("--quick", action="store_true", help="one seed each, short flights")
    parser.add_argument("--only", choices=("unexcited", "excited"),
                        help="one of the two parts")
    args = parser.parse_args(argv)
    seeds = range(1 if args.quick else args.seeds)
    seconds = 15.0 if args.quick else args.unexcited_s

    if args.only != "excited":
        _unexcited_part(seeds, seconds, args.speed)
    if args.only != "unexcited":
        _excited_part(seeds, args.speed)
    return 0


def _unexcited_part(seeds: range, seconds: float, speed: float) -> None:
    print(f"== unexcited flights: {len(seeds)} seeds x {seconds:g} s at {speed:g}x ==")
    runs = [unexcited(seed, seconds, speed) for seed in seeds]
    for r in runs:
        words = ", ".join(f"{k} {v}" for k, v in sorted(r["words"].items()))
        print(f"  seed {r['seed']}: {r['vehicle_s']:.0f} s, {r['reports']} axis-reports "
              f"({words}); usable {r['usable']}, usable while missing the truth "
              f"{r['usable_missing']}; plan {r['plan_ready']} of {r['plan_rows']} rows ready, "
              f"{r['plan_unflagged']} unflagged ({'; '.join(r['plan_flags'])})")
    print(f"  total: {sum(r['reports'] for r in runs)} axis-reports, "
          f"{sum(r['usable_missing'] for r in runs)} ok while a B or C band missed the truth "
          f"(goal 0); plan rows ready {sum(r['plan_ready'] for r in runs)} (goal 0)")



def _excited_part(seeds: range, speed: float) -> None:
    print(f"== excited flights: excitation on through REST after a 5 s hover, {len(seeds)} "
          f"seeds at {speed:g}x ==")
    runs = [excited(seed, speed) for seed in seeds]
    for r in runs:
        ok = ", ".join(f"{a} {v:.2f} s" for a, v in r["ok_after_s"].items()) or "never"
        conv = ", ".join(f"{k} {'-' if v is None else f'{v:.2f}'}"
                         for k, v in r["converged_s"].items())
        print(f"  seed {r['seed']}: verdict ok after {ok}; 90 % convergence (s): {conv} "
              f"(excitation start known to {r['resolution_s']:.2f} s)")
    for axis in ("roll", "pitch"):
        print(f"  {axis} verdict ok after the excitation starts: "
              + _fmt([r["ok_after_s"].get(axis) for r in runs]))
    worst = [max((v for v in r["converged_s"].values() if v is not None), default=None)
             if None not in r["converged_s"].values() else None for r in runs]
    print("  every B, C term converged (90 %, 1 s dwell): " + _fmt(worst) + " (goal < 2 s)")


if __name__ == "__main__":
    raise SystemExit(main())
