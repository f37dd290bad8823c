"""Recursive FTR (eqs. 20-25) against known truth, a direct DFT, and itself."""

import gc
import tracemalloc

import numpy as np
import pytest
from axis_data import TRUTH, roll_record

from gcs.estimator.actuator import Actuator
from gcs.estimator.change import ChangeDetectingEstimator, ChangeDetectorConfig
from gcs.estimator.ftr import (
    FourierRegression,
    FtrConfig,
    default_bins_hz,
    ftr_batch,
    sidpac_config,
)
from gcs.estimator.model import ModelParams, plus_model

ROLL = plus_model().select(("roll",))
HARMONIC_BINS = tuple(np.round(np.arange(1, 16) * 0.1, 6).tolist())  # the excitation's
# Telemetry reports the command computed at each sample; a zero-order hold applies it
# for the next period, i.e. half a period late on average.
CONFIG = FtrConfig(frequencies_hz=HARMONIC_BINS, actuator=Actuator(delay_s=0.005))


def _errors(est):
    truth = np.array([TRUTH[p] for p in est.parameters])
    return (est.values - truth) / np.abs(truth), truth


def test_default_bins_are_sidpacs():
    bins = default_bins_hz()
    assert len(bins) == 36 and bins[0] == 0.1 and bins[-1] == pytest.approx(1.5)
    assert np.allclose(np.diff(bins), 0.04)


def test_recursive_transform_equals_direct_dft_on_real_timestamps():
    rec = roll_record(seed=4, duration_s=8.0)
    config = FtrConfig(frequencies_hz=HARMONIC_BINS, derivative="jw", window_s=2.0)
    est = FourierRegression(ROLL, config)
    for t, s in zip(rec.t, rec.signals, strict=True):
        est.update(t, s)
    w = 2 * np.pi * np.array(HARMONIC_BINS)
    # eq. 20 unrolled: X_N(w) = sum_i lam^((t_N - t_i)/T_s) x(i) exp(-j w t_i)
    weights = config.forgetting ** ((rec.t[-1] - rec.t) / config.sample_period_s)
    direct = (weights * rec.signals[:, 4]) @ np.exp(-1j * np.outer(rec.t, w))
    np.testing.assert_allclose(est.spectrum("u2"), direct, rtol=1e-10)


def test_estimates_within_two_percent_with_noise_jitter_and_drops():
    rec = roll_record(seed=11, duration_s=30.0, jitter=0.3, drop=0.1)
    assert len(rec.t) < 0.92 * 3000  # about 10 % of the samples are missing
    est = ftr_batch(ROLL, CONFIG, rec.t, rec.signals).final()[0]
    rel, _ = _errors(est)
    assert est.status == "ok"
    assert abs(rel[1]) < 0.02 and abs(rel[2]) < 0.02, f"Br, Cr relative errors {rel[1:]}"
    # damping is weakly excited (the paper: 'larger variations'); hold it to its bound
    assert abs(est.values[0] - TRUTH["Ar"]) < 3 * est.sigmas[0]


def test_constant_offsets_change_nothing():
    """Trim PWM, gyro bias and the D term must not bias the estimates."""
    rec = roll_record(seed=5, duration_s=20.0)
    base = ftr_batch(ROLL, CONFIG, rec.t, rec.signals).final()[0]
    shifted = rec.signals.copy()
    shifted[:, 0] += 0.2  # gyro bias, rad/s
    shifted[:, 3:] += 160.0  # a different hover trim, us
    moved = ftr_batch(ROLL, CONFIG, rec.t, shifted).final()[0]
    np.testing.assert_allclose(moved.values, base.values, rtol=1e-9)
    np.testing.assert_allclose(moved.sigmas, base.sigmas, rtol=1e-6)
    # Without the removal the same trim wrecks the fit: the removal is doing the work.
    raw = ftr_batch(ROLL, FtrConfig(frequencies_hz=HARMONIC_BINS, bias="none"),
                    rec.t, shifted).final()[0]
    assert np.max(np.abs(_errors(raw)[0][1:])) > 0.05


def test_the_d_term_itself_is_removed():
    plain = roll_record(seed=6, duration_s=20.0, bias_accel=0.0)
    biased = roll_record(seed=6, duration_s=20.0, bias_accel=0.8)
    a = ftr_batch(ROLL, CONFIG, plain.t, plain.signals).final()[0]
    b = ftr_batch(ROLL, CONFIG, biased.t, biased.signals).final()[0]
    # The closed loop trims the bias out with a different attitude; estimates agree
    # to well inside their bounds.
    assert np.all(np.abs(a.values - b.values) < 0.25 * a.sigmas)


def test_unexcited_data_is_flagged_not_trusted():
    rec = roll_record(seed=7, duration_s=20.0, excite=False)
    prior = ModelParams.from_named(ROLL, {"Ar": -0.3, "Br": -0.09, "Cr": 0.09})
    est = ftr_batch(ROLL, CONFIG, rec.t, rec.signals, prior=prior).final()[0]
    # Without excitation the feedback moves u2 and u4 together: collinear regressors.
    assert est.status == "unexcited"
    assert est.condition > CONFIG.max_condition
    assert np.all(np.isinf(est.sigmas))
    np.testing.assert_allclose(est.values, [-0.3, -0.09, 0.09])  # the prior is held


def test_no_motion_at_all_is_unexcited_and_never_nan():
    t = np.arange(0, 10, 0.01)
    signals = np.tile([0.0, 0, 0, 1500, 1500, 1500, 1500], (t.size, 1))
    live = FourierRegression(ROLL, CONFIG)
    for ti, si in zip(t, signals, strict=True):
        live.update(ti, si)
    est = live.estimates()[0]
    assert est.status == "unexcited"
    assert np.all(np.isfinite(est.values)) and not np.any(np.isnan(est.sigmas))


def test_warming_up_before_enough_data():
    rec = roll_record(seed=8, duration_s=0.5)
    live = FourierRegression(ROLL, CONFIG)
    for t, s in zip(rec.t[:20], rec.signals[:20], strict=True):
        live.update(t, s)
    assert live.estimates()[0].status == "warming_up"


def test_per_sample_and_batch_agree():
    rec = roll_record(seed=9, duration_s=12.0)
    t, signals = rec.t.copy(), rec.signals.copy()
    # bad samples the live path must reject the same way the batch path does
    signals[100, 2] = np.nan
    signals[200, 4] = 5000.0
    t[300] = t[299] - 0.5  # out of order
    for config in (CONFIG, FtrConfig(frequencies_hz=HARMONIC_BINS, derivative="jw"),
                   FtrConfig(bounds="eq25", window_s=1.0)):
        history = ftr_batch(ROLL, config, t, signals)
        live = FourierRegression(ROLL, config)
        wanted = set(history.raw_index.tolist())
        values, sigmas = [], []
        for i in range(t.size):
            live.update(t[i], signals[i])
            if i in wanted:
                est = live.estimates()[0]
                values.append(est.values)
                sigmas.append(est.sigmas)
        assert live.rejected_samples == history.rejected_samples == 3
        np.testing.assert_allclose(values, history.values[0], rtol=1e-9, atol=1e-12)
        finite = np.isfinite(history.sigmas[0])
        assert np.array_equal(np.isfinite(np.array(sigmas)), finite)
        np.testing.assert_allclose(np.array(sigmas)[finite], history.sigmas[0][finite],
                                   rtol=1e-9)


def _rough_log(seed: int, duration_s: float = 16.0):
    """A jittered record with dropped samples, gaps longer than max_gap_s (the slope
    and the actuator restart; the transform decays across them) and bad samples."""
    rec = roll_record(seed=seed, duration_s=duration_s, jitter=0.35, drop=0.15)
    t, signals = rec.t.copy(), rec.signals.copy()
    keep = ~(((t > 4.0) & (t < 4.35)) | ((t > 9.0) & (t < 11.5)))  # 0.35 s and 2.5 s gaps
    t, signals = t[keep], signals[keep]
    signals[50, 1] = np.inf
    signals[400, 5] = 700.0  # not PWM
    t[700] = t[698]  # not later than the last accepted
    return t, signals


def _live_at_publishes(model, config, t, signals, history):
    """The per-sample path's estimates after the samples the batch published at."""
    live = FourierRegression(model, config)
    wanted = set(history.raw_index.tolist())
    rows = []
    for i in range(t.size):
        live.update(t[i], signals[i])
        if i in wanted:
            rows.append(live.estimates())
    return live, rows


def _assert_paths_agree(model, config, t, signals):
    history = ftr_batch(model, config, t, signals)
    live, rows = _live_at_publishes(model, config, t, signals, history)
    assert len(rows) == history.t.size > 0
    assert live.rejected_samples == history.rejected_samples == 3
    assert live.accepted_samples == history.accepted_samples
    for i in range(len(model.axes)):
        status = np.array([r[i].status for r in rows])
        assert np.array_equal(status, history.status[i])
        values = np.array([r[i].values for r in rows])
        sigmas = np.array([r[i].sigmas for r in rows])
        np.testing.assert_allclose(values, history.values[i], rtol=1e-9, atol=1e-12)
        finite = np.isfinite(history.sigmas[i])
        assert np.array_equal(np.isfinite(sigmas), finite)
        np.testing.assert_allclose(sigmas[finite], history.sigmas[i][finite], rtol=1e-9)
    return history


@pytest.mark.parametrize("derivative", ["slope6", "jw"])
@pytest.mark.parametrize("bias", ["window_mean", "first_sample", "none"])
@pytest.mark.parametrize("bounds", ["corrected", "eq25"])
def test_paths_agree_on_a_jittered_gapped_log_with_drops(derivative, bias, bounds):
    """Every derivative, bias and bounds mode: the batch path's recursive moments and
    the live path's direct solve give the same numbers at every publish instant."""
    t, signals = _rough_log(seed=31)
    config = FtrConfig(frequencies_hz=HARMONIC_BINS, derivative=derivative, bias=bias,
                       bounds=bounds, actuator=Actuator(delay_s=0.005, lag_s=0.03))
    history = _assert_paths_agree(ROLL, config, t, signals)
    if bias != "none":  # the raw trim ruins "none": nothing there to trust
        assert np.mean(history.status[0] == "ok") > 0.5


def test_the_change_detecting_estimator_sees_what_the_batch_sees():
    """The live station's estimator (one front end for every axis, each axis its own
    FTR fed the aligned samples) gives ``ftr_batch``'s numbers at every publish instant
    of a rough record while no change is raised: the front end is one implementation."""
    t, signals = _rough_log(seed=33)
    config = FtrConfig(frequencies_hz=HARMONIC_BINS,
                       actuator=Actuator(delay_s=0.005, lag_s=0.03))
    model = plus_model()
    history = ftr_batch(model, config, t, signals)
    quiet = ChangeDetectorConfig(threshold=1e12)  # no alarm: nothing restarts
    live = ChangeDetectingEstimator(model, config, quiet)
    wanted = set(history.raw_index.tolist())
    rows = []
    for i in range(t.size):
        assert live.update(t[i], signals[i]) is None
        if i in wanted:
            rows.append(live.estimates())
    assert len(rows) == history.t.size > 100
    assert live.rejected_samples == history.rejected_samples == 3
    for i in range(len(model.axes)):
        assert [r[i].status for r in rows] == history.status[i].tolist()
        np.testing.assert_allclose([r[i].values for r in rows], history.values[i],
                                   rtol=1e-9, atol=1e-12)
        sigmas = np.array([r[i].sigmas for r in rows])
        finite = np.isfinite(history.sigmas[i])
        np.testing.assert_allclose(sigmas[finite], history.sigmas[i][finite], rtol=1e-9)
    assert np.mean(history.status[0] == "ok") > 0.5


@pytest.mark.parametrize("config", [
    FtrConfig(window_s=1.0),  # the default 36 bins, a short window
    FtrConfig(frequencies_hz=(0.13, 0.31, 0.5, 0.77, 1.1)),  # bins on no common grid
    FtrConfig(frequencies_hz=(0.5, 0.3, 0.1, 0.7, 0.9), derivative="jw"),  # unsorted grid
    FtrConfig(window_s=np.inf, bias="first_sample", bounds="eq25", derivative="jw"),  # SIDPAC
], ids=["lambda-0.99", "irregular-bins", "unsorted-grid", "sidpac"])
def test_paths_agree_on_every_axis_and_bin_layout(config):
    t, signals = _rough_log(seed=32, duration_s=12.0)
    _assert_paths_agree(plus_model(), config, t, signals)


def test_batch_memory_does_not_grow_with_the_record_beyond_its_history():
    import tracemalloc

    def peak(duration_s):
        rec = roll_record(seed=33, duration_s=duration_s)
        ftr_batch(ROLL, CONFIG, rec.t[:100], rec.signals[:100])  # compiled, warm
        tracemalloc.start()
        history = ftr_batch(ROLL, CONFIG, rec.t, rec.signals)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        kept = sum(a.nbytes for a in (history.t, history.raw_index, *history.values,
                                      *history.sigmas, *history.status, *history.condition,
                                      *history.fit_error))
        return top - kept

    short, long = peak(20.0), peak(80.0)
    assert long < short + 256 * 1024, (short, long)  # a quarter MiB of slack


def test_bad_samples_are_counted_and_never_raise():
    live = FourierRegression(ROLL, CONFIG)
    good = np.array([0.0, 0, 0, 1500, 1500, 1500, 1500])
    assert live.update(1.0, good)
    assert not live.update(0.5, good)  # older than the last
    assert not live.update(2.0, good * np.nan)
    assert not live.update(np.inf, good)
    assert not live.update(3.0, np.array([99.0, 0, 0, 1500, 1500, 1500, 1500]))
    assert not live.update(4.0, np.zeros(3))  # wrong shape
    assert live.rejected_samples == 5 and live.accepted_samples == 1


def test_state_does_not_grow_with_flight_length():
    """Memory the live estimator keeps (traced allocations still alive, not a size it
    reports) after a 10 s and after a 45 s flight, estimates published throughout: a
    recursive estimator keeps M bins x regressors whatever the length, so the longer
    flight may not retain even one byte per extra sample (any history would be tens)."""
    rec = roll_record(seed=10, duration_s=5.0)
    period_s = 5.0
    live = FourierRegression(ROLL, CONFIG)
    flown = 0

    def fly(seconds: float) -> None:
        nonlocal flown
        for _ in range(round(seconds / period_s)):  # the record again, later in time
            t_offset = flown * period_s
            for i, (t, s) in enumerate(zip(rec.t, rec.signals, strict=True)):
                live.update(t + t_offset, s)
                if i % 50 == 0:
                    live.estimates()
            flown += 1

    fly(5.0)  # warm-up: first-use caches are not growth
    gc.collect()
    tracemalloc.start()
    try:
        fly(5.0)
        gc.collect()
        short_bytes, short_samples = tracemalloc.get_traced_memory()[0], live.accepted_samples
        fly(35.0)
        gc.collect()
        long_bytes, long_samples = tracemalloc.get_traced_memory()[0], live.accepted_samples
    finally:
        tracemalloc.stop()
    assert long_samples - short_samples > 3000
    assert long_bytes - short_bytes < long_samples - short_samples, (
        f"{long_bytes - short_bytes} bytes more after {long_samples - short_samples} "
        "more samples"
    )


@pytest.mark.slow
def test_two_sigma_bounds_hold_the_truth_about_95_percent():
    """Monte Carlo: the corrected bound is honest; eq. 25's is reported beside it."""
    eq25 = FtrConfig(frequencies_hz=HARMONIC_BINS, actuator=Actuator(delay_s=0.005), bounds="eq25")
    hits, hits_eq25, n = 0, 0, 0
    for seed in range(120):
        rec = roll_record(seed=1000 + seed, duration_s=20.0)
        est = ftr_batch(ROLL, CONFIG, rec.t, rec.signals).final()[0]
        naive = ftr_batch(ROLL, eq25, rec.t, rec.signals).final()[0]
        truth = np.array([TRUTH[p] for p in est.parameters])
        hits += int(np.sum(np.abs(est.values - truth) <= 2 * est.sigmas))
        hits_eq25 += int(np.sum(np.abs(naive.values - truth) <= 2 * naive.sigmas))
        n += truth.size
    coverage, coverage_eq25 = hits / n, hits_eq25 / n
    report = f"2-sigma coverage: corrected {coverage:.3f}, eq. 25 {coverage_eq25:.3f}"
    print(report)
    assert 0.91 <= coverage <= 0.985, report


def test_sidpac_configuration_recovers_the_model():
    """No forgetting, jw, first-sample removal, 0.1:0.04:1.5 Hz, eq. 25: as SIDPAC."""
    rec = roll_record(seed=12, duration_s=60.0, jitter=0.0, drop=0.0)
    config = sidpac_config()
    assert config.forgetting == 1.0 and config.derivative == "jw"
    assert config.bias == "first_sample" and config.bounds == "eq25"
    est = ftr_batch(ROLL, config, rec.t, rec.signals).final()[0]
    rel, _ = _errors(est)
    assert est.status == "ok"
    assert np.all(np.abs(rel[1:]) < 0.03), rel


def test_model_without_drag():
    model = plus_model(drag=False).select(("roll",))
    rec = roll_record(seed=13, duration_s=30.0)
    est = ftr_batch(model, CONFIG, rec.t, rec.signals).final()[0]
    assert est.parameters == ("Br", "Cr")
    rel, _ = _errors(est)
    assert np.all(np.abs(rel) < 0.03), rel


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(frequencies_hz=()), "frequency bins must be positive and finite"),
        (dict(frequencies_hz=(0.0, 1.0)), "frequency bins must be positive and finite"),
        (dict(frequencies_hz=(1.0, 1.0)), "frequency bins must be distinct"),
        (dict(frequencies_hz=(60.0,)), "bin 60.0 Hz is at or above Nyquist"),
        (dict(window_s=0.001), "the forgetting window must be .*got 0.001"),
        (dict(derivative="euler"), "derivative must be one of"),
        (dict(bias="median"), "bias must be one of"),
        (dict(bounds="loose"), "bounds must be one of"),
        (dict(max_gap_s=0.0), "max_gap_s must be positive"),
    ],
)
def test_bad_configuration_is_refused_at_construction(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FtrConfig(**kwargs)


def test_a_long_lost_link_does_not_overflow_the_batch_path():
    a = roll_record(seed=14, duration_s=10.0)
    b = roll_record(seed=15, duration_s=10.0)
    t = np.concatenate([a.t, b.t + 4000.0])
    signals = np.vstack([a.signals, b.signals])
    config = FtrConfig(frequencies_hz=HARMONIC_BINS, actuator=Actuator(delay_s=0.005),
                       window_s=1.0)
    with np.errstate(over="raise", invalid="raise"):
        history = ftr_batch(ROLL, config, t, signals)
    live = FourierRegression(ROLL, config)
    for ti, si in zip(t[: history.raw_index[-1] + 1], signals, strict=False):
        live.update(ti, si)
    final = history.final()[0]
    np.testing.assert_allclose(final.values, live.estimates()[0].values, rtol=1e-9)
    assert final.status == "ok" and np.all(np.isfinite(final.sigmas))
