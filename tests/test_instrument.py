"""The check of a fit against the known excitation (gcs.estimator.instrument).

Known truth: motor commands built from an excitation at known harmonics plus a
"feedback" of sinusoids at the same harmonics with a known amplitude ratio, so the
excitation-to-feedback energy share at the excitation's own bins is that ratio
squared; and excitation records whose on-time in the window is known exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs.estimator.instrument import (
    MIN_SHARE,
    ExcitationCheck,
    ExcitationMonitor,
    check_axis,
)
from gcs.estimator.model import plus_model

DT = 0.01
BINS = np.round(np.arange(0.1, 1.55, 0.1), 10)
LAMBDA = 0.999
ROLL = plus_model().axis("roll")  # motors 2 and 4 serve roll on the plus frame
# each motor's own harmonics: every fourth bin, offset per motor (orthogonal inputs)
OWN = {j: BINS[j::4] for j in range(4)}


def _signals(seconds: float, excitation_us: float, feedback_us: float,
             seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t (N,), motors (N, 4), excitation (N, 4): each motor's excitation of
    ``excitation_us`` per harmonic, and feedback of ``feedback_us`` per harmonic at the
    same frequencies with other phases, on a 1500 us hover."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, DT)
    excitation = np.zeros((t.size, 4))
    feedback = np.zeros((t.size, 4))
    for j, freqs in OWN.items():
        for f in freqs:
            phase_e, phase_f = rng.uniform(0, 2 * np.pi, 2)
            excitation[:, j] += excitation_us * np.sin(2 * np.pi * f * t + phase_e)
            feedback[:, j] += feedback_us * np.sin(2 * np.pi * f * t + phase_f)
    return t, 1500.0 + excitation + feedback, excitation


def _monitor() -> ExcitationMonitor:
    return ExcitationMonitor(BINS, LAMBDA, DT)


@pytest.mark.parametrize("ratio", [0.25, 0.5, 1.0, 2.0, 4.0])
def test_the_share_is_the_excitation_to_feedback_energy_ratio(ratio):
    """Feedback at the excitation's harmonics with amplitude 1/ratio of the
    excitation's: the pooled share is ratio**2 (within the window's leakage)."""
    t, motors, excitation = _signals(40.0, 10.0, 10.0 / ratio)
    monitor = _monitor()
    monitor.run(t, motors, excitation)
    check = monitor.check(ROLL)
    assert check.excited_fraction == pytest.approx(1.0)
    assert check.share == pytest.approx(ratio ** 2, rel=0.3)
    assert set(check.shares) == {"Br", "Cr"}  # only the roll motors' terms
    expected = "ok" if ratio ** 2 >= MIN_SHARE else "feedback_dominated"
    assert check.judge()[0] == expected


def test_commands_that_are_all_excitation_have_an_unbounded_share():
    t, motors, excitation = _signals(30.0, 10.0, 0.0)
    monitor = _monitor()
    monitor.run(t, motors, excitation)
    check = monitor.check(ROLL)
    assert check.share > 1e3
    assert check.judge() == ("ok", "")


def test_feedback_dominated_says_how_much_and_why():
    t, motors, excitation = _signals(30.0, 2.0, 20.0)  # share 0.01
    monitor = _monitor()
    monitor.run(t, motors, excitation)
    status, reason = monitor.check(ROLL).judge()
    assert status == "feedback_dominated"
    assert "biases the fit" in reason and f"{MIN_SHARE:g}" in reason


def test_no_excitation_is_not_excited_whatever_the_commands_do():
    """Rich commands without any excitation: nothing tells the vehicle from the loop."""
    t, motors, _ = _signals(30.0, 10.0, 10.0)
    monitor = _monitor()
    monitor.run(t, motors, np.full_like(motors, np.nan))
    check = monitor.check(ROLL)
    assert check == ExcitationCheck(0.0)
    assert check.judge() == ("not_excited", "no excitation now")


def test_an_excitation_that_stopped_makes_the_axis_not_excited_at_once():
    t, motors, excitation = _signals(30.0, 10.0, 1.0)
    excitation[t >= 29.0] = np.nan
    monitor = _monitor()
    monitor.run(t, motors, excitation)
    assert monitor.check(ROLL).judge()[0] == "not_excited"


def test_the_excited_fraction_is_the_forgetting_weighted_on_time():
    """Excitation on for the window's last 2 s only (sample by sample, no restart):
    the fraction is (1 - l^200) / (1 - l^N), and too little to call the axis excited."""
    t, motors, excitation = _signals(20.0, 10.0, 1.0)
    monitor = _monitor()
    for k in range(t.size):
        on = t[k] >= 18.0 - 1e-9
        monitor.add(float(t[k]), motors[k], excitation[k] if on else None)
    n_on = int(np.sum(t >= 18.0 - 1e-9))
    expected = (1 - LAMBDA ** n_on) / (1 - LAMBDA ** t.size)
    check = monitor.check(ROLL)
    assert check.excited_fraction == pytest.approx(expected, rel=1e-9)
    status, reason = check.judge()
    assert status == "not_excited" and f"{100 * expected:.0f} %" in reason


def test_a_batch_run_is_the_sample_by_sample_monitor():
    """``run`` over a record (with an excitation start inside it) gives the numbers
    ``add`` gives one sample at a time, after the same restart at the start."""
    t, motors, excitation = _signals(25.0, 8.0, 6.0, seed=3)
    excitation[t < 5.0] = np.nan
    batch = _monitor()
    batch.run(t, motors, excitation)
    live = _monitor()
    for k in range(t.size):
        on = not np.isnan(excitation[k]).any()
        if on and (k == 0 or np.isnan(excitation[k - 1]).any()):
            live.reset()  # as the adaptive estimator does when the excitation starts
        live.add(float(t[k]), motors[k], excitation[k] if on else None)
    U_b, E_b = batch.transforms()
    U_l, E_l = live.transforms()
    scale = np.abs(U_l).max()
    assert np.abs(U_b - U_l).max() < 1e-11 * scale  # 1e-13 measured (the sums' orders)
    assert np.abs(E_b - E_l).max() < 1e-11 * scale
    assert batch.check(ROLL).share == pytest.approx(live.check(ROLL).share, rel=1e-10)


def test_each_sample_is_scipys_band_filter_then_eq_20():
    """``add`` (a compiled step) against its definitions, sample by sample: the band
    filter is ``scipy.signal.sosfilt`` (started at the first sample's steady state) to
    1e-12, and the spectra are eq. 20 written in numpy, ``X = d X + y exp(-j w t)``, to
    1e-12, on jittered times with a gap (the decay varies) and the excitation off for
    the first second and the last two (its channels zero)."""
    from scipy.signal import sosfilt, sosfilt_zi

    from gcs.estimator.instrument import band_filter

    rng = np.random.default_rng(5)
    t = np.cumsum(DT * (1.0 + 0.3 * rng.uniform(-1.0, 1.0, 1200)))
    t[700:] += 0.37
    motors = 1500.0 + 30.0 * rng.standard_normal((t.size, 4))
    excitation = 10.0 * rng.standard_normal((t.size, 4))
    off = (np.arange(t.size) < 100) | (np.arange(t.size) >= 1000)
    excitation[off] = 0.0
    monitor = _monitor()
    w = 2 * np.pi * BINS
    expected = np.zeros((BINS.size + 1, 9), dtype=complex)
    filtered = np.empty((t.size, 8))
    for k in range(t.size):
        monitor.add(float(t[k]), motors[k], None if off[k] else excitation[k])
        y = monitor._y.copy()
        assert y[0] == 1.0
        filtered[k] = y[1:]
        decay = 0.0 if k == 0 else LAMBDA ** ((t[k] - t[k - 1]) / DT)
        expected *= decay
        expected[0] += y
        expected[1:] += np.exp(-1j * w * t[k])[:, None] * y[None, :]
        if k % 97 == 0 or k == t.size - 1:
            scale = np.abs(expected).max(axis=0)
            assert np.all(np.abs(monitor._spectra - expected) <= 1e-12 * scale), k
    x = np.concatenate([motors, excitation], axis=1)
    sos = band_filter(BINS.max(), DT)
    reference, _ = sosfilt(sos, x, axis=0, zi=sosfilt_zi(sos)[:, :, None] * x[0])
    scale = np.abs(reference).max(axis=0)
    assert np.all(np.abs(filtered - reference) <= 1e-12 * scale)
    assert np.abs(filtered[:, 4:]).max() > 1.0  # the excitation's channels carry it
    assert np.abs(filtered[-1, 4:]).max() < 0.1  # and forget it once it stops


def test_the_adaptive_estimators_check_of_each_axis_is_the_batch_monitors():
    """``ChangeDetectingEstimator`` with ``check_excitation`` (the live path: one sample
    at a time, the window afresh when the excitation starts) checks every axis as the
    batch monitor over the same record does, to 1e-9: its fraction on, its shares."""
    from gcs.estimator.change import ChangeDetectingEstimator
    from gcs.estimator.ftr import FtrConfig

    t, motors, excitation = _signals(25.0, 8.0, 6.0, seed=4)
    excitation[t < 6.0] = np.nan
    rng = np.random.default_rng(4)
    rates = 1e-3 * (motors - 1500.0)[:, :3] + 0.01 * rng.standard_normal((t.size, 3))
    signals = np.column_stack([rates, motors])
    config = FtrConfig(frequencies_hz=tuple(BINS), sample_period_s=DT,
                       window_s=DT / (1.0 - LAMBDA))
    live = ChangeDetectingEstimator(plus_model(), config, check_excitation=True)
    for k in range(t.size):
        on = not np.isnan(excitation[k]).any()
        live.update(float(t[k]), signals[k], excitation[k] if on else None)
    batch = ExcitationMonitor(BINS, config.forgetting, DT)
    batch.run(t, motors, excitation)
    checked = {e.axis: e.excitation for e in live.estimates()}
    assert set(checked) == {"roll", "pitch", "yaw"}
    for axis in plus_model().axes:
        expected = batch.check(axis)
        got = checked[axis.axis]
        assert got.excited_fraction == pytest.approx(expected.excited_fraction, rel=1e-9)
        assert got.excited_fraction > 0.99
        assert got.shares.keys() == expected.shares.keys() and got.shares
        for term, share in expected.shares.items():
            assert got.shares[term] == pytest.approx(share, rel=1e-9), (axis.axis, term)


def test_content_above_the_band_does_not_count_as_feedback():
    """A limit cycle at twice the top bin, large against the excitation, is cut by the
    band filter: the share stays what the in-band feedback makes it."""
    t, motors, excitation = _signals(30.0, 10.0, 5.0)
    clean = _monitor()
    clean.run(t, motors, excitation)
    ringing = motors + 40.0 * np.sin(2 * np.pi * 2 * BINS[-1] * t)[:, None]
    cycled = _monitor()
    cycled.run(t, ringing, excitation)
    assert cycled.check(ROLL).share == pytest.approx(clean.check(ROLL).share, rel=0.15)


def test_an_axis_the_excitation_does_not_reach_cannot_be_checked():
    """Excitation only on the pitch motors (1, 3): roll's own bins are empty."""
    t, motors, excitation = _signals(20.0, 10.0, 1.0)
    excitation[:, [1, 3]] = 0.0
    monitor = _monitor()
    monitor.run(t, motors, excitation)
    check = monitor.check(ROLL)
    assert check.share is None
    assert check.judge()[0] == "not_excited"


def test_check_axis_pools_its_motors_energies():
    """The axis's share is total excitation over total feedback, not the mean of the
    motors' shares."""
    m = BINS.size
    E = np.zeros((m, 4), dtype=complex)
    U = np.zeros((m, 4), dtype=complex)
    E[1::4, 1] = 1.0  # motor 2: energy 4 bins x 1
    U[1::4, 1] = 1.0 + 1.0  # feedback 1 per bin: share 1
    E[3::4, 3] = 1.0  # motor 4: 3 bins
    U[3::4, 3] = 1.0 + 3.0  # feedback 9 per bin: share 1/9
    check = check_axis(ROLL, U, E, 1.0)
    assert check.shares["Br"] == pytest.approx(1.0)
    assert check.shares["Cr"] == pytest.approx(1 / 9)
    n2, n4 = len(range(1, m, 4)), len(range(3, m, 4))
    assert check.share == pytest.approx((n2 + n4) / (n2 + 9 * n4))
