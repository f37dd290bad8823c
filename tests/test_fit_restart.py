"""The fit that starts afresh where the excitation starts, while the front end runs on
(``ChangeDetectingEstimator`` with ``check_excitation``), live and offline.

A station learns of the excitation from the vehicle's announcement and builds its
design before it has the reference, so the reference reaches the estimator some samples
after the excitation started; the live fit must not depend on how many. Offline,
``ftr_batch(fit_from_t=...)`` must then give the live numbers to rounding (a session
recording is re-estimated to repeat the live station)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from axis_data import roll_record

from gcs.estimator.actuator import Actuator
from gcs.estimator.change import LATE_REFERENCE_S, ChangeDetectingEstimator
from gcs.estimator.ftr import FtrConfig, _segment_plan, ftr_batch
from gcs.estimator.model import plus_model

MODEL = plus_model()
ROLL = MODEL.select(("roll",))
BINS = tuple(np.round(np.arange(1, 16) * 0.1, 6).tolist())
CONFIG = FtrConfig(frequencies_hz=BINS, window_s=20.0,
                   actuator=Actuator(delay_s=0.005, lag_s=0.03))
STARTED_T = 12.34  # the excitation's phase zero: between two samples
REFERENCE = np.zeros(4)  # (the check's content does not enter the fit)


@pytest.fixture(scope="module")
def record():
    rec = roll_record(seed=3, duration_s=40.0, jitter=0.3, drop=0.1)
    return rec.t, rec.signals


def _live(t, signals, late_s: float, estimates_at=()):
    """The live estimator, the reference given from ``late_s`` after the excitation's
    start, with that start. Its roll estimate after the samples whose index is in
    ``estimates_at``, and at the end (the check's verdict aside: its reference here is
    none)."""
    live = ChangeDetectingEstimator(MODEL, CONFIG, check_excitation=True)
    seen = {}
    for i in range(t.size):
        given = t[i] >= STARTED_T + late_s
        live.update(t[i], signals[i], REFERENCE if given else None,
                    STARTED_T if given else None)
        if i in estimates_at:
            seen[i] = live.estimates()[0]
    return live, seen, live.estimates()[0]


def _same(a, b, rtol=1e-12):
    np.testing.assert_allclose(a.values, b.values, rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(a.sigmas, b.sigmas, rtol=rtol)


def test_the_live_fit_starts_where_the_excitation_did_however_late_its_reference(record):
    t, signals = record
    on_time, _, prompt = _live(t, signals, 0.0)
    late, _, slow = _live(t, signals, 1.7)
    assert [a.fit_from for a in on_time._axes] == [STARTED_T] * 3
    assert [a.fit_from for a in late._axes] == [STARTED_T] * 3
    assert prompt.status == slow.status
    _same(slow, prompt)
    # without the start time the fit begins where the reference came: other numbers
    late_old_way = ChangeDetectingEstimator(MODEL, CONFIG, check_excitation=True)
    for i in range(t.size):
        late_old_way.update(t[i], signals[i], REFERENCE if t[i] >= STARTED_T + 1.7 else None)
    assert late_old_way._axes[0].fit_from > STARTED_T + 1.7
    assert abs(late_old_way.estimates()[0].sigmas[0] / prompt.sigmas[0] - 1.0) > 1e-3


def test_a_reference_later_than_what_is_kept_fits_from_the_kept_samples(record):
    t, signals = record
    late, _, slow = _live(t, signals, LATE_REFERENCE_S + 2.0)
    assert late._axes[0].fit_from == STARTED_T
    whole = ftr_batch(ROLL, CONFIG, t, signals, fit_from_t=STARTED_T).final()[0]
    assert np.all(slow.sigmas > 1.005 * whole.sigmas)  # 2 s of the excitation lost


def test_offline_the_fit_from_the_start_gives_the_live_numbers(record):
    t, signals = record
    checks = set(range(int(np.searchsorted(t, STARTED_T + 3.0)), t.size, 400))
    _, seen, end = _live(t, signals, 0.9, checks)
    history = ftr_batch(ROLL, CONFIG, t, signals, publish_period_s=1e-4,
                        fit_from_t=STARTED_T)
    for i in sorted(checks):
        row = int(np.searchsorted(history.raw_index, i))
        assert history.raw_index[row] == i
        np.testing.assert_allclose(history.values[0][row], seen[i].values, rtol=1e-9)
        np.testing.assert_allclose(history.sigmas[0][row], seen[i].sigmas, rtol=1e-9)
    _same(history.final()[0], end, rtol=1e-9)
    # the record cut at the start instead (the front end afresh there): other numbers
    cut = t >= STARTED_T
    afresh = ftr_batch(ROLL, CONFIG, t[cut], signals[cut], publish_period_s=1e-4).final()[0]
    assert abs(afresh.sigmas[0] / end.sigmas[0] - 1.0) > 1e-6


@pytest.mark.parametrize("fit_from_t", [0.0, 60.3])
def test_a_fit_from_its_start_split_into_segments_gives_the_unsplit_numbers(fit_from_t):
    """A long record run in three segments side by side (``ftr_batch(segments=3)``),
    the fit's start before the record or a minute into it."""
    rec = roll_record(seed=8, duration_s=300.0, jitter=0.3, drop=0.1)
    short = FtrConfig(frequencies_hz=BINS, window_s=1.0, actuator=CONFIG.actuator)
    assert len(_segment_plan(rec.t[rec.t >= fit_from_t - 1.0], short, 3)) >= 2  # split
    whole = ftr_batch(ROLL, short, rec.t, rec.signals, fit_from_t=fit_from_t)
    with ThreadPoolExecutor(2) as pool:
        split = ftr_batch(ROLL, short, rec.t, rec.signals, fit_from_t=fit_from_t,
                          segments=3, submit=pool.submit)
    assert whole.t[0] >= fit_from_t
    assert np.array_equal(split.t, whole.t) and np.array_equal(split.raw_index, whole.raw_index)
    assert rec.t[whole.raw_index[0]] >= fit_from_t
    np.testing.assert_allclose(split.values[0], whole.values[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(split.sigmas[0], whole.sigmas[0], rtol=1e-9)
