"""The paper's flights over many seeds, and a long fault-free flight (``make bench``).

Prints figures, asserts nothing: the spread of each scenario's headline metrics over
seeds (median, 10th/90th percentile, worst), so a result is never one lucky seed,
and the change alarms raised in a long excited flight without any fault.

    python bench/scenarios.py [--runs 10] [--minutes 10] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from gcs.sim.report import spread_table
from gcs.sim.scenarios import monte_carlo, run_normal

HEADLINES = {
    "normal": ["max_abs_error_at_20s", "convergence_90_s.Br", "convergence_90_s.Cr",
               "error_at_20s.Br", "error_at_20s.Cr", "error_at_20s.Bp",
               "error_at_20s.Cp", "coverage_2sigma_after_10s.Br",
               "coverage_2sigma_after_10s.Cr", "coverage_2sigma_after_10s.Bp",
               "coverage_2sigma_after_10s.Cp", "attitude_std_deg.excited.roll",
               "attitude_std_deg.unexcited.roll", "false_alarms"],
    "failure": ["detection_delay_s", "isolated_motor", "convergence_10pct_s", "error_at_0.5s",
                "relative_change_at_0.5s", "nominal_undershoot.Cr", "false_alarms_before_cut",
                "max_attitude_excursion_deg", "rate_std_rad_s.4_to_8s_after"],
    "failure_pitch": ["detection_delay_s", "isolated_motor", "convergence_10pct_s",
                      "error_at_0.5s", "nominal_undershoot.Bp", "false_alarms_before_cut"],
    "recovery": ["recoveries_named", "other_motor_events", "recovery_alarm_delay_s",
                 "recovered_10pct_s", "unchanged_outside_2sigma.Cp",
                 "unchanged_worst_error.Cp", "false_alarms_before_cut"],
    "learning": ["max_convergence_90_s", "max_settled_10pct_s", "convergence_90_s.Br",
                 "convergence_90_s.Cr",
                 "convergence_90_s.Bp", "convergence_90_s.Cp",
                 "rate_oscillation_rad_s.roll.total.reduction",
                 "rate_oscillation_rad_s.pitch.total.reduction",
                 "rate_oscillation_rad_s.roll.above_excitation.before",
                 "rate_oscillation_rad_s.roll.above_excitation.reduction",
                 "rate_oscillation_rad_s.pitch.above_excitation.reduction",
                 "final_error.Br", "final_error.Bp"],
}


def _table(title: str, summary: dict, keys: list[str], seconds: float) -> None:
    print(f"== {title} ({seconds:.0f} s) ==")
    print("\n".join(spread_table(summary, keys)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="seeds per scenario (10)")
    parser.add_argument("--minutes", type=float, default=10.0,
                        help="length of the fault-free flight (10)")
    parser.add_argument("--quick", action="store_true", help="2 runs, a 1-minute flight")
    args = parser.parse_args(argv)
    runs = 2 if args.quick else args.runs
    minutes = 1.0 if args.quick else args.minutes
    print("== machine ==")
    print(f"  python {platform.python_version()}, numpy {np.__version__}, "
          f"{os.cpu_count()} cores")
    seeds = list(range(runs))
    for title, name, options in (
        ("normal flight", "normal", {}),
        ("failure flight, roll motor 2", "failure", {"motor": 2}),
        ("failure flight, pitch motor 1", "failure", {"motor": 1}),
        ("fault and recovery, pitch motor 1 (cut 10 s, cleared)", "recovery", {"motor": 1}),
        # the simulated vehicle rings below ~0.52 B: a limit cycle, as the paper's did
        ("learning flight, NDI at 0.5 B (ringing)", "learning", {}),
    ):
        start = time.perf_counter()
        result = monte_carlo(name, seeds, **options)
        key = "failure_pitch" if options.get("motor") == 1 else name
        _table(f"{title}: {runs} seeds", result["summary"], HEADLINES[key],
               time.perf_counter() - start)
    start = time.perf_counter()
    long = run_normal(seed=100, duration_s=60.0 * minutes)
    wall = time.perf_counter() - start
    m = long.metrics
    print(f"== fault-free excited flight, {minutes:g} min (seed 100; {wall:.0f} s wall, "
          f"{60 * minutes / wall:.1f}x real time) ==")
    print(f"  change alarms: {m['false_alarms']}  {list(long.events)}")
    print("  final error: " + "  ".join(
        f"{p} {100 * v:+.2f} %" for p, v in m["final_error"].items() if not p.startswith("A")))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
