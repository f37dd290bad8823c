"""Time-domain RLS (gcs.estimator.rls) against simulated truth and an independent solve.

The data are aligned samples as the derivative stage delivers them, but with the
analytic angular acceleration, so the regression holds exactly at each sample:

    p_dot_i = Ar*p_i + Br*(u2_i - trim) + Cr*(u4_i - trim) + D + w_i,   w white

with p measured with a gyro bias, u2/u4 = trim + PD feedback + independent multisines
(odd/even harmonics of 0.1 Hz, +-40 us), jittered sample times (+-20 %) and 10 % of the
samples dropped. The state is integrated between samples with the same p_dot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.estimator.model import AxisEstimate, ModelParams, plus_model, x_model
from gcs.estimator.rls import RecursiveLeastSquares, rls_batch

AR, BR, CR, D = -0.36, -0.095, 0.087, 0.05
TRUTH = np.array([AR, BR, CR])
ROLL = plus_model().select(("roll",))


def roll_records(
    seeds,
    duration_s: float = 40.0,
    dt: float = 0.01,
    jitter: float = 0.2,
    drop: float = 0.1,
    amplitude_us: float = 40.0,
    noise: float = 0.3,
    gyro_bias: float = 0.02,
    trim_us: float = 1500.0,
    excite: bool = True,
    same_motors: bool = False,
    feedback: bool = True,
    gate=None,
):
    """Simulated roll records [(t, signals (N, 7), accel (N, 3))], one per seed.

    Vectorized over seeds. ``gate(t) -> bool array`` switches the excitation on and off;
    without feedback and excitation the motors sit exactly at trim. ``same_motors`` puts
    the same excitation on u2 and u4 without feedback (u2 == u4: collinear).
    """
    rngs = [np.random.default_rng(s) for s in seeds]
    n_seeds, n = len(rngs), int(round(duration_s / dt))
    steps = np.stack([dt * (1 + r.uniform(-jitter, jitter, n)) for r in rngs])
    t = 0.5 + np.cumsum(steps, axis=1) - steps[:, :1]
    h2, h4 = np.arange(1, 16, 2), np.arange(2, 15, 2)
    ph2 = np.stack([r.uniform(0, 2 * np.pi, h2.size) for r in rngs])
    ph4 = np.stack([r.uniform(0, 2 * np.pi, h4.size) for r in rngs])
    e2 = np.sin(2 * np.pi * 0.1 * h2 * t[:, :, None] + ph2[:, None, :]).sum(-1)
    e4 = np.sin(2 * np.pi * 0.1 * h4 * t[:, :, None] + ph4[:, None, :]).sum(-1)
    e2 *= amplitude_us / np.abs(e2).max(axis=1, keepdims=True)
    e4 *= amplitude_us / np.abs(e4).max(axis=1, keepdims=True)
    if same_motors:
        e4, feedback = e2, False
    on = np.ones((n_seeds, n), dtype=bool) if gate is None else gate(t)
    if not excite:
        on[:] = False
    w = np.stack([noise * r.standard_normal(n) for r in rngs])
    p_meas, u2, u4, accel = (np.zeros((n_seeds, n)) for _ in range(4))
    p = np.zeros(n_seeds)
    angle = np.zeros(n_seeds)
    for i in range(n):
        pm = p + gyro_bias
        demand = -40.0 * angle - 8.0 * pm if feedback else np.zeros(n_seeds)
        a2 = trim_us + 0.5 * demand / BR + np.where(on[:, i], e2[:, i], 0.0)
        a4 = trim_us + 0.5 * demand / CR + np.where(on[:, i], e4[:, i], 0.0)
        if same_motors:
            a4 = a2
        p_dot = AR * p + BR * (a2 - trim_us) + CR * (a4 - trim_us) + D + w[:, i]
        p_meas[:, i], u2[:, i], u4[:, i], accel[:, i] = pm, a2, a4, p_dot
        if i + 1 < n:
            h = t[:, i + 1] - t[:, i]
            angle = angle + p * h
            p = p + p_dot * h
    out = []
    for k, rng in enumerate(rngs):
        keep = rng.uniform(size=n) >= drop
        signals = np.zeros((n, 7))
        signals[:, 0] = p_meas[k]
        signals[:, 3:] = trim_us
        signals[:, 4] = u2[k]
        signals[:, 6] = u4[k]
        acc = np.zeros((n, 3))
        acc[:, 0] = accel[k]
        out.append((t[k][keep], signals[keep], acc[keep]))
    return out


def direct_weighted_ls(t, signals, accel, forgetting=0.999, sample_period_s=0.01):
    """Independent reference: weighted least squares over the raw columns [p, u2, u4, 1]
    with weights lam ** ((t_N - t_i) / T_s); returns (theta, sandwich sigmas)."""
    X = np.column_stack([signals[:, 0], signals[:, 4], signals[:, 6], np.ones(t.size)])
    y = accel[:, 0]
    w = forgetting ** ((t[-1] - t) / sample_period_s)
    sw = np.sqrt(w)
    theta = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
    e = y - X @ theta
    A_inv = np.linalg.inv(X.T @ (w[:, None] * X))
    R2 = X.T @ ((w**2)[:, None] * X)
    dof = w.sum() - np.trace(A_inv @ R2)
    cov = (w @ e**2) / dof * A_inv @ R2 @ A_inv
    return theta[:3], np.sqrt(np.diag(cov))[:3]


@pytest.fixture(scope="module")
def record():
    return roll_records([7], duration_s=60.0)[0]


def test_estimates_within_two_percent_of_truth(record):
    t, signals, accel = record
    hist = rls_batch(ROLL, t, signals, accel)
    late = hist.t > t[0] + 20.0
    values = hist.values[0][late]
    assert np.all(hist.status[0][late] == "ok")
    rel = np.abs(values[:, 1:] / TRUTH[1:] - 1)
    assert rel.max() < 0.02, rel.max()
    final = hist.final()[0]
    assert final.ok and final.parameters == ("Ar", "Br", "Cr")
    assert np.all(np.abs(final.values - TRUTH) < 3 * final.sigmas)
    assert final.fit_error == pytest.approx(0.3, rel=0.1)  # the equation noise
    assert final.condition < 10.0


def test_matches_an_independent_weighted_least_squares(record):
    """The recursion equals the direct solve on the raw (uncentred, unscaled) data."""
    t, signals, accel = record
    est = RecursiveLeastSquares(ROLL)
    est.update_batch(t, signals, accel)
    final = est.estimates()[0]
    theta, sigmas = direct_weighted_ls(t, signals, accel)
    np.testing.assert_allclose(final.values, theta, rtol=1e-6)
    np.testing.assert_allclose(final.sigmas, sigmas, rtol=1e-4)


def test_live_and_batch_paths_agree(record):
    t, signals, accel = record
    t, signals, accel = t[:3000].copy(), signals[:3000].copy(), accel[:3000].copy()
    signals[100, 4] = np.nan
    accel[200, 0] = np.inf
    t[300] = t[299]  # duplicate time: rejected
    batch = RecursiveLeastSquares(ROLL)
    hist = batch.update_batch(t, signals, accel, publish_period_s=0.05)
    live = RecursiveLeastSquares(ROLL)
    published = set(hist.raw_index.tolist())
    got = []
    for i in range(t.size):
        live.update(t[i], signals[i], accel[i])
        if i in published:
            got.append(live.estimates()[0])
    assert live.rejected_samples == batch.rejected_samples == 3
    assert live.accepted_samples == batch.accepted_samples == t.size - 3
    assert [e.status for e in got] == hist.status[0].tolist()
    np.testing.assert_allclose([e.values for e in got], hist.values[0], rtol=1e-9)
    np.testing.assert_allclose([e.sigmas for e in got], hist.sigmas[0], rtol=1e-9)
    np.testing.assert_allclose([e.condition for e in got], hist.condition[0], rtol=1e-9)
    np.testing.assert_allclose([e.fit_error for e in got], hist.fit_error[0], rtol=1e-9)
    # Both carry the same state onward.
    assert batch.effective_samples == pytest.approx(live.effective_samples, rel=1e-12)
    for a, b in zip(batch.estimates(), live.estimates(), strict=True):
        np.testing.assert_allclose(a.values, b.values, rtol=1e-9)


def test_a_long_gap_forgets_everything_without_overflow(record):
    """Two flights 3 hours apart (the decay over the gap underflows to zero)."""
    t, signals, accel = record
    t2 = np.concatenate([t[:2000], t[2000:4000] + 3 * 3600.0])
    s2, a2 = signals[:4000], accel[:4000]
    batch = RecursiveLeastSquares(ROLL, window_s=1.0)
    hist = batch.update_batch(t2, s2, a2)
    assert np.all(np.isfinite(hist.values[0])) and not np.any(np.isnan(hist.sigmas[0]))
    live = RecursiveLeastSquares(ROLL, window_s=1.0)
    for i in range(t2.size):
        live.update(t2[i], s2[i], a2[i])
    a, b = live.estimates()[0], batch.estimates()[0]
    np.testing.assert_allclose(a.values, b.values, rtol=1e-9)
    np.testing.assert_allclose(a.sigmas, b.sigmas, rtol=1e-9)
    # Only the second flight remains: same as starting afresh at it (up to the offsets'
    # reference sample, which cancels exactly).
    fresh = rls_batch(ROLL, t2[2000:], s2[2000:], a2[2000:], window_s=1.0).final()[0]
    np.testing.assert_allclose(b.values, fresh.values, rtol=1e-6)
    assert live.effective_samples == pytest.approx(batch.effective_samples, rel=1e-12)
    assert batch.effective_samples < 1 / (1 - 0.99) + 1


def test_batch_can_continue_a_live_estimator(record):
    t, signals, accel = record
    whole = rls_batch(ROLL, t, signals, accel).final()[0]
    est = RecursiveLeastSquares(ROLL)
    for i in range(500):
        est.update(t[i], signals[i], accel[i])
    est.update_batch(t[500:], signals[500:], accel[500:])
    np.testing.assert_allclose(est.estimates()[0].values, whole.values, rtol=1e-9)


def test_constant_offsets_do_not_change_the_estimates(record):
    """Hover trim, a gyro bias and an acceleration bias all land in the bias term."""
    t, signals, accel = record
    base = rls_batch(ROLL, t, signals, accel).final()[0]
    shifted_signals = signals.copy()
    shifted_signals[:, 0] += 0.1  # rad/s gyro bias
    shifted_signals[:, 3:] += 37.0  # us trim change
    shifted_accel = accel + 0.5  # rad/s^2 (a different D)
    moved = rls_batch(ROLL, t, shifted_signals, shifted_accel).final()[0]
    assert np.max(np.abs(moved.values / base.values - 1)) < 1e-9
    assert np.max(np.abs(moved.sigmas / base.sigmas - 1)) < 1e-9
    # Without the bias regressor the offsets are not absorbed: the trim makes the two
    # motor columns look collinear and the estimator says so instead of guessing.
    no_bias = rls_batch(ROLL, t, signals, accel, bias=False).final()[0]
    assert no_bias.status == "unexcited"


@pytest.mark.parametrize(
    "case",
    [
        dict(same_motors=True),  # u2 == u4 exactly
        dict(excite=False),  # feedback only: u2, u4 proportional
        dict(excite=False, feedback=False),  # constant motors
    ],
    ids=["u2_equals_u4", "feedback_only", "no_excitation"],
)
def test_unexcited_data_is_flagged_without_nan(case):
    t, signals, accel = roll_records([3], **case)[0]
    hist = rls_batch(ROLL, t, signals, accel)
    assert set(hist.status[0]) <= {"warming_up", "unexcited"}
    final = hist.final()[0]
    assert final.status == "unexcited"
    assert final.condition > 1e3
    assert np.all(np.isfinite(hist.values[0]))
    np.testing.assert_array_equal(final.values, 0.0)  # the prior: never a good fit
    assert not np.any(np.isnan(hist.sigmas[0])) and np.all(np.isinf(final.sigmas))
    assert np.all(np.isfinite(hist.fit_error[0][hist.status[0] != "warming_up"]))


def test_no_covariance_windup_through_a_long_quiet_period():
    """30 s excited, 200 s of closed-loop hover without excitation (the feedback makes
    u2 and u4 collinear), then excited again. Classical RLS winds its covariance up
    by lam**-k here and then jumps when excitation returns."""

    def gate(t):
        return (t < 30.0) | (t > 230.0)

    t, signals, accel = roll_records([11], duration_s=260.0, gate=gate)[0]
    hist = rls_batch(ROLL, t, signals, accel)
    status, values, sigmas = hist.status[0], hist.values[0], hist.sigmas[0]
    assert np.all(np.isfinite(values)) and not np.any(np.isnan(sigmas))
    # Honest throughout: as the information decays the estimate may wander, but its
    # sigma grows with it (no confident garbage), including when excitation resumes.
    ok = status == "ok"
    z = (values[ok] - TRUTH) / sigmas[ok]
    assert np.abs(z).max() < 5.0, np.abs(z).max(axis=0)
    i35, i120 = np.searchsorted(hist.t, [35.0, 120.0])
    assert status[i120] == "ok" and sigmas[i120, 1] > 5 * sigmas[i35, 1]
    # Once the data's information falls to the regularization level, it is flagged.
    quiet = (hist.t > 40.0) & (hist.t < 230.0)
    assert status[quiet][-1] == "unexcited"
    late = hist.t > 250.0
    assert np.all(status[late] == "ok")
    assert np.abs(values[late][:, 1:] / TRUTH[1:] - 1).max() < 0.02


@pytest.mark.slow
def test_monte_carlo_two_sigma_band_holds_the_truth_95_percent():
    records = roll_records(range(400), duration_s=40.0)
    z = []
    for t, signals, accel in records:
        final = rls_batch(ROLL, t, signals, accel, publish_period_s=None).final()[0]
        assert final.ok
        z.append((final.values - TRUTH) / final.sigmas)
    z = np.array(z)
    coverage_bc = np.mean(np.abs(z[:, 1:]) < 2.0)
    assert 0.90 <= coverage_bc <= 0.99, coverage_bc
    assert 0.90 <= np.mean(np.abs(z[:, 0]) < 2.0) <= 0.99
    # The normalized errors have unit spread: neither over- nor under-confident.
    assert np.all((z.std(axis=0) > 0.85) & (z.std(axis=0) < 1.15)), z.std(axis=0)


def test_forgetting_is_by_elapsed_time():
    est = RecursiveLeastSquares(ROLL)
    assert est.window_s == pytest.approx(9.995, abs=1e-3)
    x = np.array([0.0, 0, 0, 1500, 1500, 1500, 1500])
    for i in range(20000):
        est.update(0.02 * i, x, np.zeros(3))
    # Every step forgets lam**2: W -> 1 / (1 - lam**2), not 1 / (1 - lam).
    assert est.effective_samples == pytest.approx(1 / (1 - 0.999**2), rel=1e-6)


def test_bad_samples_are_rejected_and_counted(record):
    """Non-finite, out of range, malformed, duplicate or late: counted, skipped."""
    t, signals, accel = record
    clean = RecursiveLeastSquares(ROLL)
    dirty = RecursiveLeastSquares(ROLL)
    bad = [
        (np.nan, signals[0], accel[0]),
        (t[0], np.full(7, np.nan), accel[0]),
        (t[0], signals[0], np.array([np.inf, 0, 0])),
        (t[0], signals[0][:5], accel[0]),  # wrong shape
        (t[0], "not a number", accel[0]),
        (t[0], signals[0] + [40.0, 0, 0, 0, 0, 0, 0], accel[0]),  # 40 rad/s: a glitch
        (t[0], signals[0] - [0, 0, 0, 0, 1000.0, 0, 0], accel[0]),  # 500 us PWM
    ]
    n = 1000
    rejected = 0
    for i in range(n):
        if i % 100 == 50:
            for sample in bad:
                assert dirty.update(*sample) is False
                rejected += 1
        assert clean.update(t[i], signals[i], accel[i])
        assert dirty.update(t[i], signals[i], accel[i])
        if i % 100 == 60:
            assert dirty.update(t[i], signals[i], accel[i]) is False  # not later
            assert dirty.update(t[i] - 1.0, signals[i], accel[i]) is False  # earlier
            rejected += 2
    assert dirty.rejected_samples == rejected and clean.rejected_samples == 0
    assert dirty.accepted_samples == clean.accepted_samples == n
    a, b = clean.estimates()[0], dirty.estimates()[0]
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(a.sigmas, b.sigmas)


def test_before_any_data_reports_the_prior_warming_up():
    prior = ModelParams.from_named(ROLL, {"Ar": -0.2, "Br": -0.05, "Cr": 0.05})
    est = RecursiveLeastSquares(ROLL, prior=prior)
    (e,) = est.estimates()
    assert isinstance(e, AxisEstimate)
    assert e.status == "warming_up"
    np.testing.assert_array_equal(e.values, [-0.2, -0.05, 0.05])
    assert np.all(np.isinf(e.sigmas))
    hist = est.update_batch(np.zeros(0), np.zeros((0, 7)), np.zeros((0, 3)))
    assert hist.t.size == 0
    with pytest.raises(ValueError, match="no estimates were published"):
        hist.final()


def test_full_models_run_on_roll_only_data(record):
    """Axes without excitation are flagged; the roll axis is unaffected by the others."""
    t, signals, accel = record
    for model in (plus_model(), plus_model(drag=False), x_model()):
        final = {e.axis: e for e in rls_batch(model, t, signals, accel).final()}
        assert final["pitch"].status == "unexcited" and final["yaw"].status == "unexcited"
        for e in final.values():
            assert np.all(np.isfinite(e.values)) and not np.any(np.isnan(e.sigmas))
    roll = rls_batch(plus_model(), t, signals, accel).final()[0]
    alone = rls_batch(ROLL, t, signals, accel).final()[0]
    np.testing.assert_allclose(roll.values, alone.values, rtol=1e-9)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (dict(window_s=0.0), "the forgetting window must be .*got 0.0"),
        (dict(window_s=float("nan")), "the forgetting window must be .*got nan"),
        (dict(sample_period_s=0.0), "sample_period_s must be positive and finite"),
        (dict(sample_period_s=math.inf), "sample_period_s must be positive and finite"),
        (dict(max_condition=1.0), "max_condition must exceed 1"),
        (dict(regularization=0.0), "regularization must be positive and finite"),
        (dict(min_samples=-1.0), "min_samples must be finite and non-negative"),
    ],
)
def test_bad_configuration_is_refused_at_construction(options, message):
    with pytest.raises(ValueError, match=message):
        RecursiveLeastSquares(ROLL, **options)
