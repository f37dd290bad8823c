"""The time-to-accuracy forecast (gcs.estimator.accuracy): the information growth law
against the transform's own sums, the forecast on a record that follows the law,
the ceiling with forgetting, and the honesty rules."""

import math
import re

import numpy as np
import pytest

from gcs.estimator.accuracy import (
    AccuracyPredictor,
    elapsed_for_information,
    forgetting_for_ceiling,
    information_samples,
    saturation_samples,
)

TS = 0.01


@pytest.mark.parametrize("lam", [0.995, 0.999, 0.9995])
def test_information_growth_is_the_transform_over_the_noise_kernel(lam):
    # J(n) = |sum lam^k|^2 / sum lam^2k: a coherent bin over the incoherent noise (eq. 20)
    n = np.arange(1, 6000)
    coherent = np.cumsum(lam ** np.arange(n.size)) ** 2
    noise = np.cumsum(lam ** (2 * np.arange(n.size)))
    direct = coherent / noise
    law = information_samples(n * TS, lam, TS)
    assert np.allclose(law, direct, rtol=1e-6, atol=1e-6)
    assert direct[-1] < saturation_samples(lam) <= (1 + lam) / (1 - lam) + 1e-9


def test_the_inverse_and_the_ceiling():
    lam = 0.999
    for j in (10.0, 500.0, 1500.0):
        t = elapsed_for_information(j, lam, TS)
        assert information_samples(t, lam, TS) == pytest.approx(j, rel=1e-9)
    assert elapsed_for_information(saturation_samples(lam), lam, TS) == math.inf
    assert elapsed_for_information(300.0, 1.0, TS) == pytest.approx(3.0)
    assert saturation_samples(forgetting_for_ceiling(1999.0)) == pytest.approx(1999.0)


def _feed(predictor, lam, rho, noise_rms, value, t_end, axis="pitch", term="Cp",
          wobble=0.0, seed=0):
    """Estimates whose bound follows the law: sigma^2 = s^2 / (rho J(t))."""
    rng = np.random.default_rng(seed)
    for t in np.arange(0.1, t_end + 1e-9, 0.1):
        s = noise_rms * (1 + wobble * rng.standard_normal())
        sigma = noise_rms / math.sqrt(rho * float(information_samples(t, lam, TS)))
        predictor.update(float(t), axis, {term: value}, {term: sigma}, s, True)


def test_a_record_that_follows_the_law_is_forecast_to_the_sample():
    lam, rho, noise, value, target = 0.999, 3000.0, 2.0, 0.079, 0.03
    p = AccuracyPredictor({"Cp": ("pitch", target)}, lam, TS)
    p.start(0.0)
    _feed(p, lam, rho, noise, value, 3.0)
    forecast = p.predictions(3.0)["Cp"]
    assert forecast.state == "predicted"
    needed = noise**2 * (2 / (target * value)) ** 2 / rho
    truth = elapsed_for_information(needed, lam, TS)
    assert forecast.data_s + forecast.seconds_left == pytest.approx(truth, rel=1e-6)
    assert "Cp: 2σ" in forecast.describe() and "→ 3 % in ~" in forecast.describe()


def test_the_forecast_comes_with_the_range_the_bounds_wander_gives():
    """Bounds on the law: the range is the least one (MIN_SCATTER either side); bounds
    that wander by 30 % (ln-normal): the range widens to that wander and holds the
    law's time."""
    from gcs.estimator.accuracy import MIN_SCATTER, RANGE_Z

    lam, rho, noise, value, target = 0.999, 3000.0, 2.0, 0.079, 0.03
    needed = noise**2 * (2 / (target * value)) ** 2 / rho
    truth = elapsed_for_information(needed, lam, TS)
    steady = AccuracyPredictor({"Cp": ("pitch", target)}, lam, TS)
    steady.start(0.0)
    _feed(steady, lam, rho, noise, value, 3.0)
    forecast = steady.predictions(3.0)["Cp"]
    low, high = forecast.seconds_range
    spread = math.exp(2 * RANGE_Z * MIN_SCATTER)
    assert 3.0 + low == pytest.approx(elapsed_for_information(needed / spread, lam, TS))
    assert 3.0 + high == pytest.approx(elapsed_for_information(needed * spread, lam, TS))
    assert low < forecast.seconds_left < high
    assert re.search(r"in ~[\d.]+ s \([\d.]+–[\d.]+ s\)$", forecast.describe()), \
        forecast.describe()

    steady_width = forecast.seconds_range[1] - forecast.seconds_range[0]
    held, widths = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        wandering = AccuracyPredictor({"Cp": ("pitch", target)}, lam, TS)
        wandering.start(0.0)
        for t in np.arange(0.1, 3.0 + 1e-9, 0.1):
            sigma = noise / math.sqrt(rho * float(information_samples(t, lam, TS)))
            wandering.update(float(t), "pitch", {"Cp": value},
                             {"Cp": sigma * math.exp(0.3 * rng.standard_normal())}, noise, True)
        forecast = wandering.predictions(3.0)["Cp"]
        if forecast.state != "predicted":  # the wobble took the bound under the target
            continue
        low, high = forecast.seconds_range
        held.append(3.0 + low <= truth <= 3.0 + high)
        widths.append(high - low)
    # an 80 % range, its deviation estimated from 15 bounds: about 80 % hold the law's time
    assert len(held) >= 30 and 0.65 <= np.mean(held) <= 0.95, (len(held), np.mean(held))
    assert np.median(widths) > 1.5 * steady_width


def test_before_three_seconds_of_excitation_nothing_is_claimed():
    p = AccuracyPredictor({"Br": ("roll", 0.03)}, 0.999, TS)
    assert p.predictions(1.0)["Br"].state == "waiting"  # no excitation yet
    p.start(0.0)
    _feed(p, 0.999, 1e6, 1.0, -0.095, 2.0, axis="roll", term="Br")  # already tight
    early = p.predictions(2.0)["Br"]
    assert early.state == "waiting" and "3 s of excited data" in early.reason
    p.update(2.1, "roll", {"Br": -0.095}, {"Br": 1e-5}, 1.0, False)  # not usable
    assert "no usable fit" in p.predictions(2.1)["Br"].reason


def test_a_target_beyond_the_ceiling_says_so_and_what_would_reach_it():
    lam, rho, noise, value = 0.995, 400.0, 2.0, 0.079
    p = AccuracyPredictor({"Cp": ("pitch", 0.001)}, lam, TS, amplitude_us=40.0,
                          max_amplitude_us=80.0)
    p.start(0.0)
    _feed(p, lam, rho, noise, value, 3.5, wobble=0.05)
    forecast = p.predictions(3.5)["Cp"]
    assert forecast.state == "unreachable"
    best = 2 * math.sqrt(noise**2 / (rho * saturation_samples(lam))) / value
    assert forecast.best_rel == pytest.approx(best, rel=0.1)
    assert "λ = 0.995" in forecast.reason and "best 2σ" in forecast.reason
    assert any("longer window" in a or "no forgetting" in a for a in forecast.advice)
    assert any("beyond the 80 us the attitude limit allows" in a for a in forecast.advice)


def test_a_restart_forgets_and_bad_numbers_are_skipped():
    p = AccuracyPredictor({"Cp": ("pitch", 0.03), "Br": ("roll", 0.03)}, 0.999, TS)
    p.start(0.0)
    _feed(p, 0.999, 3000.0, 2.0, 0.079, 4.0)
    assert p.predictions(4.0)["Cp"].state == "predicted"
    p.update(4.1, "pitch", {"Cp": 0.0}, {"Cp": math.inf}, math.nan, True)  # skipped
    p.start(4.2, ("pitch",))
    assert p.predictions(4.3)["Cp"].state == "waiting"
    assert p.started("roll") == 0.0
    p.stop()
    assert p.started("pitch") is None
    with pytest.raises(ValueError):
        AccuracyPredictor({"Cp": ("pitch", 3.0)}, 0.999, TS)


def test_the_forecast_bench_runs_and_prints_its_figures():
    """``bench/card_prediction.py --quick``: forecasts against the time taken, figures
    only (the ten-seed figures are ``make bench``'s)."""
    import subprocess
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "bench" / "card_prediction.py"
    done = subprocess.run([sys.executable, str(bench), "--quick", "--seconds", "25"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "total time ratio (forecast / actual): median" in done.stdout
    assert "oracle (8-20 s known) ratio" in done.stdout
