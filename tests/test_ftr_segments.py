"""``ftr_batch`` split into segments run side by side, and its kernel compiled ahead of
time: both must give the unsplit, just-in-time numbers (the per-sample path's to 1e-9)."""

import functools
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from axis_data import roll_record

from gcs.estimator import ahead
from gcs.estimator.actuator import Actuator
from gcs.estimator.ftr import (
    LEAD_COST,
    FourierRegression,
    FtrConfig,
    _segment_plan,
    batch_kernel,
    ftr_batch,
    segment_lead_s,
)
from gcs.estimator.model import plus_model

ROLL = plus_model().select(("roll",))
HARMONIC_BINS = tuple(np.round(np.arange(1, 16) * 0.1, 6).tolist())
# a short window (lead ~38 s), so a few minutes of record make several segments
CONFIG = FtrConfig(frequencies_hz=HARMONIC_BINS, window_s=1.0,
                   actuator=Actuator(delay_s=0.005, lag_s=0.03))


@functools.lru_cache(maxsize=2)
def _record(seed: int, duration_s: float):
    return roll_record(seed=seed, duration_s=duration_s, jitter=0.35, drop=0.15)


def _long_rough_log(seed: int = 41, duration_s: float = 300.0):
    """Jittered, dropped, gapped (one gap inside a lead), a few bad samples."""
    rec = _record(seed, duration_s)
    t, signals = rec.t.copy(), rec.signals.copy()
    keep = ~(((t > 40.0) & (t < 40.4)) | ((t > 85.0) & (t < 88.0)))
    t, signals = t[keep], signals[keep]
    signals[50, 1] = np.inf
    signals[9000, 5] = 700.0  # not PWM
    return t, signals


def _assert_same(a, b, rtol=1e-9):
    assert np.array_equal(a.t, b.t)
    assert np.array_equal(a.raw_index, b.raw_index)
    assert (a.accepted_samples, a.rejected_samples) == (b.accepted_samples, b.rejected_samples)
    for i in range(len(a.values)):
        assert np.array_equal(a.status[i], b.status[i])
        np.testing.assert_allclose(a.values[i], b.values[i], rtol=rtol, atol=1e-12)
        finite = np.isfinite(b.sigmas[i])
        assert np.array_equal(np.isfinite(a.sigmas[i]), finite)
        np.testing.assert_allclose(a.sigmas[i][finite], b.sigmas[i][finite], rtol=rtol)


def test_the_plan_cuts_equal_work_with_leads_long_enough():
    t, _ = _long_rough_log()
    plan = _segment_plan(t, CONFIG, 3)
    assert len(plan) == 3
    assert plan[0][:2] == (0, 0) and plan[-1][2] == t.size
    lead_s = segment_lead_s(CONFIG)
    for (_, _, end), (start, own, _) in zip(plan, plan[1:], strict=False):
        assert own == end  # own rows tile the record
        assert t[own] - t[start] >= lead_s  # the lead, on the real times
    # equal cost: a lead sample costs LEAD_COST of an own one (no solves)
    cost = [end - own + LEAD_COST * (own - start) for start, own, end in plan]
    assert max(cost) - min(cost) < 0.05 * max(cost)
    # without forgetting nothing is ever forgotten: never split
    assert _segment_plan(t, FtrConfig(window_s=np.inf), 3) == [(0, 0, t.size)]
    assert _segment_plan(t[:2000], CONFIG, 3) == [(0, 0, 2000)]  # short: not worth it


@pytest.mark.parametrize("threads", [False, True], ids=["in-turn", "threads"])
def test_a_split_run_gives_the_unsplit_numbers_and_the_live_ones(threads):
    t, signals = _long_rough_log()
    whole = ftr_batch(ROLL, CONFIG, t, signals)
    with ThreadPoolExecutor(2) as pool:
        split = ftr_batch(ROLL, CONFIG, t, signals, segments=3,
                          submit=pool.submit if threads else None)
    _assert_same(split, whole)
    assert np.mean(split.status[0] == "ok") > 0.8
    # and the per-sample path at the publish instants after each join
    live = FourierRegression(ROLL, CONFIG)
    plan = _segment_plan(t, CONFIG, 3)
    checks = {int(split.raw_index[np.searchsorted(split.raw_index, own) + k])
              for _, own, _ in plan[1:] for k in (0, 1, 50)}
    checked = 0
    for i in range(t.size):
        live.update(t[i], signals[i])
        if i in checks:
            row = int(np.searchsorted(split.raw_index, i))
            est = live.estimates()[0]
            assert est.status == split.status[0][row]
            np.testing.assert_allclose(est.values, split.values[0][row], rtol=1e-9)
            np.testing.assert_allclose(est.sigmas, split.sigmas[0][row], rtol=1e-9)
            checked += 1
    assert checked == len(checks) == 6


def test_a_join_inside_an_untrusted_stretch_holds_the_last_trusted_fit():
    """The excitation stops for a minute around a join: the later segment's own first
    rows are untrusted and must report what one run would hold, the last trusted fit
    from before the stop (not the prior it started from)."""
    t, signals = _long_rough_log()
    plan = _segment_plan(t, CONFIG, 2)
    join_t = t[plan[1][1]]
    quiet = (t > join_t - 70.0) & (t < join_t + 30.0)
    signals[quiet, 0] = 0.0  # no motion, hover commands: nothing to fit
    signals[quiet, 3:] = 1500.0
    whole = ftr_batch(ROLL, CONFIG, t, signals)
    split = ftr_batch(ROLL, CONFIG, t, signals, segments=2)
    at_join = np.searchsorted(split.raw_index, plan[1][1])
    assert split.status[0][at_join] != "ok"
    trusted_before = np.flatnonzero(whole.status[0][:at_join] == "ok")[-1]
    np.testing.assert_array_equal(split.values[0][at_join], whole.values[0][trusted_before])
    _assert_same(split, whole)


def test_a_lead_the_real_times_leave_too_short_runs_unsplit():
    """Times that do not increase throughout (one stamp back in time) leave the lead to
    be estimated in samples; a half-minute sampled five times faster than the rest
    where the join falls makes that lead cover a fraction of its time: the run must
    see it and give the unsplit numbers anyway."""
    t, signals = _long_rough_log()
    fast = np.arange(120.0, 150.0, 0.0025)
    dense = np.column_stack([np.interp(fast, t, signals[:, c]) for c in range(7)])
    before, after = t < 120.0, t >= 150.0
    t = np.concatenate([t[before], fast, t[after]])
    signals = np.vstack([signals[before], dense, signals[after]])
    t[100] = t[98]  # not later than the last accepted: times no longer increase
    plan = _segment_plan(t, CONFIG, 2)
    assert len(plan) == 2
    start, own, _ = plan[1]
    assert t[own] - t[start] < 0.5 * segment_lead_s(CONFIG)  # the lead falls short
    _assert_same(ftr_batch(ROLL, CONFIG, t, signals, segments=2),
                 ftr_batch(ROLL, CONFIG, t, signals))


def _built():
    if ahead.load() is None:
        pytest.skip("no kernel compiled ahead of time here (make builds it; it needs a C "
                    "compiler)")


def test_the_kernel_compiled_ahead_gives_the_just_in_time_numbers_bit_for_bit():
    _built()
    t, signals = _long_rough_log()
    with batch_kernel("jit"):
        jit = ftr_batch(ROLL, CONFIG, t, signals)
    with batch_kernel("ahead") as kernels:
        assert kernels.compiled_ahead
        compiled = ftr_batch(ROLL, CONFIG, t, signals)
    _assert_same(compiled, jit, rtol=0.0)


def test_the_record_front_end_and_block_transforms_compiled_ahead_are_the_jit_ones():
    """The identification's kernels (the front end over a record, the dense block
    transforms) compiled ahead give the just-in-time numbers bit for bit."""
    _built()
    from gcs.estimator.identify import block_transforms
    from gcs.estimator.preprocess import preprocess_record

    t, signals = _long_rough_log(duration_s=120.0)
    t.flags.writeable = signals.flags.writeable = False  # as the log readers give them
    runs = {}
    for kind in ("jit", "ahead"):
        with batch_kernel(kind):
            front = preprocess_record(t, signals, CONFIG.actuator, CONFIG.max_gap_s)
            runs[kind] = front, block_transforms(*front[:3], 0.01)
    (front_jit, blocks_jit), (front_ahead, blocks_ahead) = runs["jit"], runs["ahead"]
    for a, b in zip(front_ahead, front_jit, strict=True):
        assert np.array_equal(a, b)
    assert front_jit[0].size > 5_000
    assert np.array_equal(blocks_ahead.X, blocks_jit.X) and np.abs(blocks_jit.X).max() > 0
    assert np.array_equal(blocks_ahead.sums, blocks_jit.sums)


def test_a_wrong_argument_is_refused_not_run():
    """The compiled wrapper trusts its arguments (a wrong dtype would crash the
    process): the loader checks each against the exported signature."""
    _built()
    kernels = ahead.load()
    args = [np.zeros(4)] * 36
    with pytest.raises(TypeError, match="argument 0"):
        kernels.batch_run(np.zeros(4, dtype=np.float32), *args[1:])
    with pytest.raises(TypeError, match="takes 36 arguments"):
        kernels.batch_run(*args[:5])
    with pytest.raises(TypeError, match="argument 1: a C-contiguous float64 array of rank 2"):
        kernels.batch_run(*args)
    matrix = np.zeros((4, 7))
    with pytest.raises(TypeError, match="argument 2: an integer"):
        kernels.batch_run(args[0], matrix, *args[2:])
    with pytest.raises(TypeError, match="argument 1: a C-contiguous"):
        kernels.batch_run(args[0], np.zeros((7, 4)).T, *args[2:])  # not C-contiguous


def test_a_kernel_built_from_other_source_is_never_loaded(tmp_path, monkeypatch):
    _built()
    edited = tmp_path / "kernels.py"
    edited.write_bytes(ahead.KERNELS_SOURCE.read_bytes() + b"\n# edited\n")
    monkeypatch.setattr(ahead, "KERNELS_SOURCE", edited)
    assert ahead.load() is None
    with pytest.raises(LookupError):
        with batch_kernel("ahead"):
            pass


def test_a_new_estimate_process_never_starts_numba(tmp_path):
    """The point of compiling ahead: ``gcs estimate`` of a log needs no numba start-up."""
    _built()
    from gcs.logs import build_log, write_csv_log

    t, signals = _long_rough_log()
    path = tmp_path / "flight.csv"
    write_csv_log(build_log(t, signals, source="test"), path)
    code = ("import sys; from gcs.estimate import EstimateOptions, estimate_file; "
            f"r = estimate_file(EstimateOptions({str(path)!r}, frame='plus')); "
            "print(len(r.history.t), 'numba' in sys.modules, 'llvmlite' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=True)
    rows, numba, llvmlite = done.stdout.split()
    assert int(rows) > 1000 and numba == llvmlite == "False", done.stdout
