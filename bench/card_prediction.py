"""Time-to-accuracy forecasts against the time actually taken (``make bench``).

Prints figures, asserts nothing. Per seed, the simulated vehicle hovers, the
multisine goes on and the estimator (``ChangeDetectingEstimator`` checked against the known
excitation, as the station runs it: here the vehicle's own, fed without a link)
publishes at 10 Hz into ``gcs.estimator.accuracy.AccuracyPredictor``. For roll and
pitch B and C the forecast made once the prediction has had ``--at`` seconds of
excited data (time from the excitation's start until 2σ ≤ the target) is set against
the time actually taken: the first instant the 2σ is at or below the target and stays
there for ``--hold`` seconds (the card's converge criterion). Ratio = forecast /
actual; the goal is within ±20 %. The ratio of the remaining times (forecast and
actual, both from the instant of the forecast) is printed beside it: it is the harder
figure, since the time already flown counts in neither.

For scale, an oracle: the same law with the information rate and the noise level
measured afterwards over 8-20 s of the same flight (what no forecast can know at
3 s). Its spread is the part of the error no forecast of the mean bound can remove:
the bound first dips under the target when the turbulence of the moment allows.

    python bench/card_prediction.py [--seeds 10] [--target 0.03] [--at 3] [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from gcs.contract import parameters as P
from gcs.estimator.accuracy import (
    AccuracyPredictor,
    elapsed_for_information,
    information_samples,
)
from gcs.estimator.model import plus_model
from gcs.estimator.verdict import axis_verdict
from gcs.sim.vehicle import SimulatedVehicle

TERMS = ("Br", "Cr", "Bp", "Cp")
MODEL = plus_model()
AXIS_OF = {p: a.axis for a in MODEL.axes for p in a.parameters}
PUBLISH_EVERY = 10  # ticks: 10 Hz, the station's estimate rate


ORACLE_S = (8.0, 20.0)


def fly(seed: int, target: float, at_s: float, hold_s: float, seconds: float,
        lam: float) -> dict[str, tuple[float, float, float, tuple[float, float] | None]]:
    """One flight: per term, (forecast, actual, oracle, the forecast's range) in seconds
    from the excitation's start (nan where there is none; the range None unless the
    forecast was a countdown)."""
    vehicle = SimulatedVehicle(seed=seed, param_overrides={P.EXC_ENABLE: 0.0,
                                                          P.FTR_LAMBDA: lam})
    firmware = vehicle.firmware
    for _ in range(300):  # take off and settle into the hover
        vehicle.step()
    firmware.params.set(P.EXC_ENABLE, 1.0)
    firmware.start_estimation()
    t0 = vehicle.t
    config = firmware.estimator_config()
    predictor = AccuracyPredictor({p: (AXIS_OF[p], target) for p in TERMS},
                                  config.forgetting, config.sample_period_s)
    predictor.start(t0)
    forecast = dict.fromkeys(TERMS, math.nan)
    ranges: dict[str, tuple[float, float] | None] = dict.fromkeys(TERMS)
    below_since: dict[str, float | None] = dict.fromkeys(TERMS)
    actual = dict.fromkeys(TERMS, math.nan)
    seen: dict[str, list[tuple[float, float, float, float]]] = {term: [] for term in TERMS}
    for tick in range(int(round(seconds / vehicle.dt))):
        vehicle.step()
        if tick % PUBLISH_EVERY or not firmware.estimates:
            continue
        t = vehicle.t
        for est in firmware.estimates:
            usable = axis_verdict(est, firmware.model).usable
            predictor.update(t, est.axis, est.named(), est.named_sigmas(), est.fit_error,
                             usable)
            for term in TERMS:
                if AXIS_OF[term] != est.axis:
                    continue
                sigma, value = est.named_sigmas()[term], est.named()[term]
                if usable and ORACLE_S[0] <= t - t0 <= ORACLE_S[1] and sigma > 0:
                    j = float(information_samples(t - t0, config.forgetting,
                                                  config.sample_period_s))
                    seen[term].append(((est.fit_error / sigma) ** 2 / j, est.fit_error ** 2,
                                       abs(value), t))
                if not math.isnan(actual[term]):
                    continue
                two_sigma = 2 * est.named_sigmas()[term] / abs(est.named()[term])
                if usable and t - t0 >= at_s and two_sigma <= target:
                    since = below_since[term]
                    if since is None:
                        below_since[term] = t
                    elif t - since >= hold_s - 1e-9:
                        actual[term] = since - t0
                else:
                    below_since[term] = None
        if t - t0 >= at_s and all(math.isnan(f) for f in forecast.values()):
            for term, p in predictor.predictions(t).items():
                if p.state == "predicted":
                    forecast[term] = p.data_s + p.seconds_left
                    low, high = p.seconds_range
                    ranges[term] = (p.data_s + low, p.data_s + high)
                elif p.state == "reached":
                    forecast[term] = p.data_s
                elif p.state == "unreachable":
                    forecast[term] = math.inf
        if all(not math.isnan(a) for a in actual.values()) and t - t0 > ORACLE_S[1]:
            break
    oracle = {}
    for term, rows in seen.items():
        if not rows:
            oracle[term] = math.nan
            continue
        rho, noise, value = (float(np.mean([r[i] for r in rows])) for i in range(3))
        needed = noise * (2.0 / (target * value)) ** 2 / rho
        oracle[term] = elapsed_for_information(needed, config.forgetting,
                                               config.sample_period_s)
    return {term: (forecast[term], actual[term], oracle[term], ranges[term])
            for term in TERMS}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--target", type=float, default=0.03, help="2σ / |value| (0.03)")
    parser.add_argument("--at", type=float, default=3.0,
                        help="seconds of excited data behind the forecast (3)")
    parser.add_argument("--hold", type=float, default=1.0,
                        help="seconds the bound must stay under the target (1)")
    parser.add_argument("--seconds", type=float, default=40.0, help="longest flight")
    parser.add_argument("--lam", type=float, default=0.999, help="forgetting factor")
    parser.add_argument("--quick", action="store_true", help="2 seeds")
    args = parser.parse_args()
    seeds = 2 if args.quick else args.seeds
    print(f"# Time to a {100 * args.target:g} % 2σ: forecast at {args.at:g} s of excited "
          f"data vs actual (held {args.hold:g} s), λ = {args.lam:g}, {seeds} seeds")
    start = time.perf_counter()
    rows = []
    print(f"{'seed':>4} {'term':>4} {'forecast s':>10} {'range s':>11} {'actual s':>9} "
          f"{'ratio':>6} {'remaining ratio':>15} {'oracle ratio':>12}")
    covered = []
    for seed in range(seeds):
        for term, (f, a, o, span) in fly(seed, args.target, args.at, args.hold,
                                         args.seconds, args.lam).items():
            ratio = f / a if a > 0 else math.nan
            rest = (f - args.at) / (a - args.at) if a > args.at else math.nan
            oracle = o / a if a > 0 else math.nan
            rows.append((seed, term, f, a, ratio, rest, oracle))
            shown = "-" if span is None else f"{span[0]:.1f}-{span[1]:.1f}"
            if span is not None and a > 0:
                covered.append(span[0] - 0.05 <= a <= span[1] + 0.05)
            print(f"{seed:>4} {term:>4} {f:>10.1f} {shown:>11} {a:>9.1f} {ratio:>6.2f} "
                  f"{rest:>15.2f} {oracle:>12.2f}", flush=True)
    ratios = np.array([r[4] for r in rows])
    rests = np.array([r[5] for r in rows])
    oracles = np.array([r[6] for r in rows])
    for name, values in (("total time", ratios), ("remaining time", rests),
                         ("oracle (8-20 s known)", oracles)):
        ok = values[np.isfinite(values)]
        missing = len(values) - len(ok)
        if not len(ok):
            print(f"{name}: no pairs")
            continue
        worst = ok[np.argmax(np.abs(np.log(ok)))]
        within = np.mean(np.abs(ok - 1.0) <= 0.2)
        print(f"{name} ratio (forecast / actual): median {np.median(ok):.2f}, worst "
              f"{worst:.2f}, within ±20 %: {100 * within:.0f} % of {len(ok)} "
              f"({missing} without a pair: forecast out of reach or target not held)")
    if covered:
        print(f"actual time within the forecast's range: {100 * np.mean(covered):.0f} % "
              f"of {len(covered)} countdowns (the range is meant to hold 80 %)")
    for term in TERMS:
        ok = np.array([r[4] for r in rows if r[1] == term and math.isfinite(r[4])])
        if len(ok):
            print(f"  {term}: median {np.median(ok):.2f}, worst "
                  f"{ok[np.argmax(np.abs(np.log(ok)))]:.2f}")
    print(f"({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
