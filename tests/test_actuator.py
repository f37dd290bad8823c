"""The actuator's response from a reported command to the PWM delivered, as the sample
front end every estimator shares applies it (``gcs.estimator.preprocess``), against the
transfer function, closed forms and an independent numpy implementation."""

import numpy as np
import pytest
from reference_front import actuator_batch, settled_mask

from gcs.estimator import kernels
from gcs.estimator.actuator import NO_ACTUATOR, Actuator, settling_time_s
from gcs.estimator.ftr import FtrConfig, ftr_batch
from gcs.estimator.model import plus_model
from gcs.estimator.preprocess import Preprocessor, preprocess_record


def _uneven_sine(f_hz: float, n: int = 6000, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(0.01 * (1 + rng.uniform(-0.2, 0.2, n)))
    signals = np.zeros((t.size, 7))
    signals[:, :3] = rng.normal(size=(t.size, 3))
    signals[:, 3:] = 1500 + 40 * np.sin(2 * np.pi * f_hz * t[:, None] + np.arange(4)[None, :])
    return t, signals


def _actuated(t, signals, actuator, max_gap_s=np.inf):
    """The front end's output per raw sample (jw: no slope), NaN where unsettled."""
    tau, xs, _, raw, _, _ = preprocess_record(t, signals, actuator,
                                              max_gap_s if np.isfinite(max_gap_s) else 1e9,
                                              slope6=False)
    out = np.full(signals.shape, np.nan)
    out[raw] = xs
    np.testing.assert_array_equal(tau, t[raw])
    return out


@pytest.mark.parametrize("f_hz", [0.3, 1.2, 4.0])
def test_the_response_is_the_transfer_function_on_uneven_times(f_hz):
    """Delay then lag on a sine: the gain and phase of exp(-s d) / (1 + s T), at the
    bins and beyond them (an out-of-band oscillation must satisfy the model too)."""
    t, signals = _uneven_sine(f_hz)
    actuator = Actuator(delay_s=0.005, lag_s=0.03)
    out = _actuated(t, signals, actuator)
    w = 2 * np.pi * f_hz
    response = np.exp(-1j * w * actuator.delay_s) / (1 + 1j * w * actuator.lag_s)
    phase = np.arange(4)[None, :]
    expected = 1500 + 40 * np.abs(response) * np.sin(w * t[:, None] + phase + np.angle(response))
    settled = t > t[0] + 10 * actuator.lag_s
    # Linear interpolation between samples costs up to A (w h)^2 / 8 (h the longest
    # interval): 0.04 us at 1.2 Hz, 0.45 us at 4 Hz.
    bound = 40 * (w * np.diff(t).max()) ** 2 / 8
    np.testing.assert_allclose(out[settled, 3:], expected[settled], atol=1.3 * bound + 0.01)
    np.testing.assert_array_equal(out[settled, :3], signals[settled, :3])  # rates untouched


def test_one_at_a_time_and_a_record_agree_with_numpy_and_settle_alike():
    """The live driver (a sample a call) and the record's driver give the numbers of an
    independent numpy implementation, and keep the same samples out while settling."""
    t, signals = _uneven_sine(1.0, n=800, seed=3)
    signals[200:260, 4] = 1000.0  # a step: the recursion, not only sines
    t[500:] += 0.5  # a lost link: both restart after it
    for delay, lag in [(0.0, 0.0), (0.005, 0.0), (0.0, 0.03), (0.005, 0.05), (0.037, 0.02),
                       (0.2, 0.02)]:  # 0.2 s: the delay's history grows past its start
        actuator = Actuator(delay, lag)
        front = Preprocessor(actuator, max_gap_s=0.1, slope6=False)
        streamed, settled = [], []
        for tk, s in zip(t, signals, strict=True):
            aligned = front.update(tk, s)
            settled.append(aligned is not None)
            streamed.append(front.actuated.copy())
        reference = actuator_batch(t, signals, delay, lag, max_gap_s=0.1)
        np.testing.assert_allclose(np.array(streamed), reference, rtol=0, atol=1e-9)
        record = _actuated(t, signals, actuator, max_gap_s=0.1)
        expected = settled_mask(t, delay, lag, max_gap_s=0.1)
        np.testing.assert_array_equal(settled, expected)
        np.testing.assert_array_equal(np.isfinite(record[:, 3]), expected)
        np.testing.assert_array_equal(record[expected], np.array(streamed)[expected])
        wait = settling_time_s(delay, lag)
        assert not expected[0] or wait == 0
        # unsettled exactly for the settling time after the start and after the gap
        for start in (0, 500):
            after = t - t[start]
            window = (after >= 0) & (after < wait)
            window[500 if start == 0 else t.size:] = False
            assert not expected[window].any() and expected[start:][after[start:] >= wait][
                :10].all()


def test_bad_samples_are_counted_and_dropped():
    front = Preprocessor(Actuator(0.005, 0.03), max_gap_s=0.1)
    good = np.array([0.0, 0.0, 0.0, 1500.0, 1500.0, 1500.0, 1500.0])
    cases = [(0.0, good), (0.0, good), (0.01, np.full(7, np.nan)), (0.02, good * 9),
             (np.nan, good), (0.03, good[:5]), (0.04, good)]
    codes = []
    for t, s in cases:
        front.update(t, s)
        codes.append(front.code)
    rej, uns = kernels.FRONT_REJECTED, kernels.FRONT_UNSETTLED
    assert codes == [uns, rej, rej, rej, rej, rej, uns]
    assert front.rejected_samples == 5 and front.accepted_samples == 2


def test_a_record_starting_in_a_limit_cycle_is_fitted_without_bias():
    """The record starts in a 3.7 Hz, 300 us limit cycle whose motors are far from the
    steady state the model must assume at its first sample. Kept out of the fit for
    the settling time, that guess costs nothing: the terms come out within 1 %."""
    ar, br, cr, lag, trim = -0.36, -0.095, 0.087, 0.03, 1500.0
    dt, sub = 0.01, 20
    h = dt / sub
    t_all = np.arange(-1.0, 12.0, h)
    ring = 300.0 * np.sin(2 * np.pi * 3.7 * t_all)
    rng = np.random.default_rng(5)

    def multisine(harmonics):
        return sum(20 * np.sin(2 * np.pi * 0.1 * k * t_all + rng.uniform(0, 6.3))
                   for k in harmonics)

    exc2, exc4 = multisine((1, 3, 5, 7, 9, 11, 13)), multisine((2, 4, 6, 8, 10, 12, 14))
    tick = np.floor(t_all / dt + 1e-9) * dt  # the command is held over each tick
    hold = np.searchsorted(t_all, tick - 1e-12)
    u2, u4 = (trim + ring + exc2)[hold], (trim - ring + exc4)[hold]
    m2, m4, p = trim, trim, 0.0
    rows = []
    for k, tk in enumerate(t_all):
        if tk >= 0 and k % sub == 0:
            rows.append((tk, p, u2[k], u4[k]))
        p_dot = ar * p + br * (m2 - trim) + cr * (m4 - trim)
        m2 += (u2[k] - m2) * h / lag
        m4 += (u4[k] - m4) * h / lag
        p += p_dot * h
    rec = np.array(rows)
    signals = np.zeros((rec.shape[0], 7))
    signals[:, 0] = rec[:, 1]
    signals[:, 3:] = trim
    signals[:, 4], signals[:, 6] = rec[:, 2], rec[:, 3]
    model = plus_model().select(("roll",))
    config = FtrConfig(frequencies_hz=tuple(0.1 * np.arange(1, 15)),
                       actuator=Actuator(delay_s=0.5 * dt, lag_s=lag))
    history = ftr_batch(model, config, rec[:, 0], signals)
    for when in (3.0, 6.0, 11.0):
        values = history.values[0][np.searchsorted(history.t, when)]
        assert values[1] == pytest.approx(br, rel=0.01)
        assert values[2] == pytest.approx(cr, rel=0.01)


def test_steady_input_is_unchanged_and_the_start_is_steady():
    t = np.arange(100) * 0.01
    signals = np.tile([0.1, -0.2, 0.3, 1400.0, 1500.0, 1600.0, 1700.0], (100, 1))
    for delay, lag in [(0.005, 0.03), (0.1, 0.05)]:
        out = _actuated(t, signals, Actuator(delay, lag))
        settled = np.isfinite(out[:, 0])
        np.testing.assert_allclose(out[settled], signals[settled])


def test_a_step_follows_the_first_order_lag_exactly():
    """A step between two samples is a ramp over that interval for the piecewise-linear
    input; the lag's response is then known in closed form at every later sample:
    x = u1 - (u1 - u0) (T / h) (1 - exp(-h / T)) exp(-(t - t_step) / T)."""
    dt, lag, u0, u1 = 0.01, 0.04, 1000.0, 1400.0
    t = np.arange(200) * dt
    signals = np.zeros((200, 7))
    signals[:, 3:] = u0
    signals[100:, 3:] = u1
    out = _actuated(t, signals, Actuator(0.0, lag))
    after = t[100:] - t[100]
    expected = u1 - (u1 - u0) * (lag / dt) * (1 - np.exp(-dt / lag)) * np.exp(-after / lag)
    np.testing.assert_allclose(out[100:, 3], expected, rtol=0, atol=1e-9)
    settled = np.isfinite(out[:100, 3])
    np.testing.assert_array_equal(out[:100, 3][settled], u0)


@pytest.mark.parametrize("bad", [(-0.1, 0.0), (0.0, -1.0), (np.nan, 0.0), (0.0, np.inf)])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError, match="delay and lag"):
        Actuator(*bad)


def test_the_description_says_where_each_value_came_from():
    actuator = Actuator(0.005, 0.03, "default", "configured")
    assert actuator.describe() == "lag 30.0 ms (configured), delay 5.0 ms (default)"
    assert Actuator.from_dict(actuator.to_dict()) == actuator
    assert actuator.from_source("session").lag_from == "session"
    identified = Actuator(0.012, 0.071, "identified", "identified", 0.002, 0.004)
    assert identified.describe() == ("lag 71.0 ±8.0 ms (identified), "
                                     "delay 12.0 ±4.0 ms (identified)")
    with pytest.raises(ValueError, match="delay_from"):
        Actuator(0.0, 0.0, "guessed")
    with pytest.raises(ValueError, match="not an actuator record"):
        Actuator.from_dict({"delay_s": "soon", "lag": 1})
    assert NO_ACTUATOR.identity and not identified.identity
