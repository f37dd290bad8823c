"""The eq. 19 slope and its aligned regressors, on uneven real timestamps, as the sample
front end every estimator shares computes them (``gcs.estimator.preprocess``), against
closed forms and an independent numpy implementation (``reference_front``)."""

import numpy as np
import pytest
from reference_front import matched_weights, slope6_batch

from gcs.estimator.actuator import NO_ACTUATOR
from gcs.estimator.derivative import WINDOW
from gcs.estimator.preprocess import Preprocessor, preprocess_record

TRIM_US = 1500.0  # motor columns carry a trim, as a vehicle's do (the front end screens PWM)


def _trimmed(n):
    """n samples of zero rates and motors at trim."""
    signals = np.zeros((n, 7))
    signals[:, 3:] = TRIM_US
    return signals


def _uneven_times(rng, n, dt=0.01, jitter=0.3):
    return np.cumsum(dt * (1 + jitter * rng.uniform(-1, 1, n))) + 1000.0


def _slopes(t, signals, max_gap_s=1.0):
    tau, aligned, accel, raw, _, _ = preprocess_record(t, signals, NO_ACTUATOR, max_gap_s)
    return tau, aligned, accel, raw


def test_slope_of_a_line_is_exact_on_uneven_times():
    rng = np.random.default_rng(0)
    t = _uneven_times(rng, 40)
    signals = _trimmed(40)
    signals[:, 0] = 2.5 * (t - 1000) - 3.0
    signals[:, 1] = -0.7 * (t - 1000)
    _, _, accel, _ = _slopes(t, signals)
    np.testing.assert_allclose(accel[:, 0], 2.5, rtol=1e-9)
    np.testing.assert_allclose(accel[:, 1], -0.7, rtol=1e-9)


def test_eq19_as_printed_gives_the_same_slope():
    rng = np.random.default_rng(1)
    t = _uneven_times(rng, 6, jitter=0.4) - 1000.0
    w = np.sin(3 * t) + 0.1 * rng.standard_normal(6)
    n = WINDOW
    printed = (n * np.sum(w * t) - np.sum(w) * np.sum(t)) / (n * np.sum(t * t) - np.sum(t) ** 2)
    signals = _trimmed(6)
    signals[:, 0] = w
    _, _, accel, _ = _slopes(t, signals)
    assert accel[0, 0] == pytest.approx(printed, rel=1e-10)


def test_regressors_are_the_same_filter_as_the_slope_for_cubics():
    """slope(y) equals the matched-weight mean of y_dot exactly for a cubic y(t)."""
    rng = np.random.default_rng(2)
    t = _uneven_times(rng, 30, jitter=0.45)
    c = np.array([0.3, -1.2, 4.0, 7.0])  # y = c0 + c1 t' + c2 t'^2 + c3 t'^3
    tp = t - t[0]
    y = c[0] + c[1] * tp + c[2] * tp**2 + c[3] * tp**3
    y_dot = c[1] + 2 * c[2] * tp + 3 * c[3] * tp**2
    signals = _trimmed(30)
    signals[:, 0] = y
    signals[:, 3] = TRIM_US + y_dot  # carry y_dot through the regressor filter as "u1"
    tau, aligned, accel, _ = _slopes(t, signals)
    np.testing.assert_allclose(accel[:, 0], aligned[:, 3] - TRIM_US, rtol=1e-9)
    # and the instant is the window centroid
    windows = np.lib.stride_tricks.sliding_window_view(t, WINDOW)
    np.testing.assert_allclose(tau, windows.mean(axis=1), rtol=0, atol=1e-9)


def test_matched_weights_for_an_even_rate():
    s = np.arange(6) - 2.5
    w = matched_weights(s[None])[0]
    assert w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(w, w[::-1])
    np.testing.assert_allclose(w[:3], [0.0565476, 0.1886905, 0.2547619], atol=1e-6)


def test_one_at_a_time_a_record_and_numpy_agree_and_gaps_restart_the_window():
    rng = np.random.default_rng(3)
    t = _uneven_times(rng, 200)
    t[120:] += 0.5  # a lost link of half a second
    signals = rng.standard_normal((200, 7))
    signals[:, 3:] += TRIM_US
    tau_b, x_b, a_b, done_b = slope6_batch(t, signals, max_gap_s=0.1)
    front = Preprocessor(NO_ACTUATOR, max_gap_s=0.1)
    got = [(i, front.update(t[i], signals[i])) for i in range(200)]
    got = [(i, s) for i, s in got if s is not None]
    assert [i for i, _ in got] == done_b.tolist()
    np.testing.assert_allclose([s.t for _, s in got], tau_b, rtol=0, atol=1e-12)
    np.testing.assert_allclose([s.signals for _, s in got], x_b, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose([s.accel for _, s in got], a_b, rtol=1e-9, atol=1e-9)
    tau, aligned, accel, raw = _slopes(t, signals, max_gap_s=0.1)
    np.testing.assert_array_equal(raw, done_b)
    np.testing.assert_array_equal(tau, [s.t for _, s in got])  # the same code: bit for bit
    np.testing.assert_array_equal(aligned, [s.signals for _, s in got])
    np.testing.assert_array_equal(accel, [s.accel for _, s in got])
    # no window spans the gap: 200 - 5 windows, minus the 5 that would straddle it
    assert len(tau_b) == 200 - 5 - 5


def test_short_record_gives_nothing():
    signals = _trimmed(5)
    tau, x, a, done = _slopes(np.arange(5.0), signals)
    assert tau.size == x.shape[0] == a.shape[0] == done.size == 0
