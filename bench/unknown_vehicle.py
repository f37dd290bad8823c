"""Vehicles that are not ours: simulated vehicles with a motor lag, a delay, a log rate, an
effectiveness and an excitation drawn at random (``gcs.sim.vehicles``), each flown
headless into a CSV log and estimated by ``gcs estimate``'s own code, with the
estimator's defaults of before the identification and with today's, in the same run.

Prints, per vehicle, the truth and what each estimate found, then per term the error
against the truth; the summary gives the goals of docs/architecture.md §7 (roll and
pitch motor terms: median error at most 2 %, worst 5 %; 2 sigma holding the truth
about 95 % of the time; lag and delay within 10 ms; every roll and pitch axis usable)
beside what the old defaults gave. Asserts nothing.

    python bench/unknown_vehicle.py [--vehicles 20] [--seed 0] [--out DIR] [--jobs 2]

``--out`` keeps the flights (a later run with the same seeds estimates them again
without flying them); by default they go to a temporary folder.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

EXCITATIONS = ("sweep", "chirp", "doublet")
"""What the bench draws: a pilot's sweeps, ArduCopter's SYSTEMID chirp, a pilot's
doublets, each through the rate loop."""
GOAL_MEDIAN, GOAL_WORST, GOAL_ACTUATOR_S = 0.02, 0.05, 0.010


def fly(seed: int, out: Path) -> dict:
    """Draw vehicle ``seed`` and fly it into ``out/vehicle-<seed>`` (kept if there)."""
    from gcs.sim.vehicles import UnknownVehicleRanges, draw_unknown_vehicle, fly_vehicle

    folder = out / f"vehicle-{seed:03d}"
    truth_path = folder / "truth.json"
    if truth_path.is_file() and (folder / "flight.csv").is_file():
        return json.loads(truth_path.read_text())
    ranges = UnknownVehicleRanges(excitations=EXCITATIONS)
    description = draw_unknown_vehicle(np.random.default_rng(seed), ranges)
    flown = fly_vehicle(description, folder, seed=seed, formats=("csv",))
    return flown.truth


def estimate(path: Path, frame: str, old: bool) -> dict:
    """``gcs estimate LOG --frame F --json``: today's, or with the old defaults (the
    paper's 0.1-1.5 Hz bins, lambda 0.999 per sample, no actuator, no identification)."""
    from gcs.estimate import EstimateOptions, run

    options = EstimateOptions(log_path=str(path), frame=frame, json=True, threads=1)
    if old:
        options = EstimateOptions(log_path=str(path), frame=frame, json=True, threads=1,
                                  forgetting=0.999, bins="0.1:0.04:1.5", identify=False)
    out, err = io.StringIO(), io.StringIO()
    code = run(options, out, err)
    if code != 0:
        raise RuntimeError(err.getvalue().strip())
    return json.loads(out.getvalue())


def score(doc: dict, truth: dict) -> dict:
    """Per term: the relative error, whether 2 sigma holds the truth; per axis usable."""
    terms, axes = {}, {}
    for axis in ("roll", "pitch"):
        entry = doc["axes"][axis]
        axes[axis] = bool(entry.get("usable", entry.get("trusted")))
        for name, p in entry["parameters"].items():
            if name not in truth["parameters"] or name.startswith("A"):
                continue
            true = truth["parameters"][name]
            value, sigma = p["value"], p["sigma"]
            terms[name] = {"error": value / true - 1.0,
                           "held": sigma is not None and abs(value - true) <= 2 * sigma}
    actuator = doc["settings"].get("actuator") or {}
    return {"terms": terms, "usable": axes, "lag_s": actuator.get("lag_s"),
            "delay_s": actuator.get("delay_s")}


def one(seed: int, out: Path) -> dict:
    truth = fly(seed, out)
    path = out / f"vehicle-{seed:03d}" / "flight.csv"
    result = {"seed": seed, "truth": truth}
    for label, old in (("before", True), ("now", False)):
        start = time.perf_counter()
        try:
            doc = estimate(path, truth["frame"], old)
            result[label] = score(doc, truth)
        except Exception as exc:  # noqa: BLE001 - a failure is a figure too
            result[label] = {"error": str(exc)}
        result[label]["seconds"] = time.perf_counter() - start
    return result


def _summary(results: list[dict], label: str) -> list[str]:
    errors, held, usable, lag, delay = [], [], [], [], []
    for r in results:
        s = r[label]
        if "terms" not in s:
            usable += [False, False]
            continue
        errors += [abs(t["error"]) for t in s["terms"].values()]
        held += [t["held"] for t in s["terms"].values()]
        usable += list(s["usable"].values())
        if s["lag_s"] is not None:
            lag.append(abs(s["lag_s"] - r["truth"]["motor_lag_s"]))
            delay.append(abs(s["delay_s"] - r["truth"]["effective_delay_s"]))
    errors = np.array(errors) if errors else np.array([np.nan])
    out = [f"  roll and pitch motor terms: median |error| {100 * np.median(errors):.2f} %, "
           f"90th percentile {100 * np.percentile(errors, 90):.2f} %, worst "
           f"{100 * np.max(errors):.2f} %  (goal {100 * GOAL_MEDIAN:g} % / "
           f"{100 * GOAL_WORST:g} %)",
           f"  2 sigma holds the truth: {100 * np.mean(held):.0f} % of {len(held)} terms "
           f"(about 95 % wanted)" if held else "  2 sigma: no terms",
           f"  roll and pitch axes usable: {sum(usable)} of {len(usable)}"]
    if lag:
        out.append(f"  actuator: |lag error| worst {1e3 * max(lag):.1f} ms, median "
                   f"{1e3 * np.median(lag):.1f} ms; |delay error| worst "
                   f"{1e3 * max(delay):.1f} ms, median {1e3 * np.median(delay):.1f} ms "
                   f"(goal {1e3 * GOAL_ACTUATOR_S:g} ms)")
    seconds = [r[label]["seconds"] for r in results]
    out.append(f"  estimate per log: median {np.median(seconds):.2f} s")
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="first vehicle's seed")
    parser.add_argument("--out", type=Path, help="keep the flights here")
    parser.add_argument("--jobs", type=int, default=2, help="vehicles flown side by side")
    args = parser.parse_args(argv)
    tmp = None if args.out else tempfile.TemporaryDirectory(prefix="gcs-unknown-")
    out = args.out or Path(tmp.name)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seed, args.seed + args.vehicles))
    print(f"== {len(seeds)} vehicles that are not ours (seeds {seeds[0]}-{seeds[-1]}), "
          f"flown into {out} ==")
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(one, seeds, [out] * len(seeds)))
    for r in results:
        t = r["truth"]
        exc = t["excitation"]["kind"]
        print(f"\nvehicle {r['seed']}: {t['frame']}, {t['rate_hz']:g} Hz, lag "
              f"{1e3 * t['motor_lag_s']:.0f} ms, delay {1e3 * t['effective_delay_s']:.1f} ms "
              f"(with the hold), {exc}")
        for label in ("before", "now"):
            s = r[label]
            if "terms" not in s:
                print(f"  {label:<6} failed: {s['error']}")
                continue
            act = ("" if s["lag_s"] is None else
                   f" lag {1e3 * s['lag_s']:.1f} ms delay {1e3 * s['delay_s']:.1f} ms;")
            terms = " ".join(f"{n} {100 * v['error']:+.1f}%{'' if v['held'] else '!'}"
                             for n, v in s["terms"].items())
            usable = ",".join(a for a, u in s["usable"].items() if u) or "none"
            print(f"  {label:<6}{act} usable: {usable}; {terms}")
    print(f"\n== summary ({time.perf_counter() - start:.0f} s; '!' marks a term whose "
          f"2 sigma misses the truth) ==")
    for label, title in (("before", "the old defaults (0.1-1.5 Hz, lambda 0.999 per sample, "
                                    "no actuator)"),
                         ("now", "today's defaults (identified actuator, band, excitation)")):
        print(title)
        for line in _summary(results, label):
            print(line)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
