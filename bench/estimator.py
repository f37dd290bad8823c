"""Estimator speed, accuracy and memory, FTR and RLS side by side (``make bench``).

Prints figures, asserts nothing: docs/architecture.md §7 says what "fast" means here (a
one-hour 100 Hz log replayed in seconds, a live update in tens of microseconds, state
that does not grow with flight length), and speed is never printed without the
accuracy reached on the same data.

The data: the plus-frame linear model of ``gcs.estimator.model.PAPER_TRUTH`` on all
three axes,

    omega_dot = A omega + B (u - trim) + w,        omega = (p, q, r), u = (u1..u4)

flown closed loop with a rate damper ``u = trim + e(t) - K omega``, K = B^+ diag(kd)
(so B K = diag(kd): each axis stays a first-order system and the whole record is
simulated with one linear filter per axis, vectorized), e the orthogonal multisine
of ``gcs.estimator.multisine`` (4 inputs, 0.1-1.5 Hz, T = 10 s, 40 us per motor,
independent per motor), white equation noise w, gyro noise and bias, 100 Hz samples
with +-20 % timing jitter and 10 % of them dropped. The plant is integrated exactly
(zero-order hold) on a 1 ms grid with the excitation at the step midpoints, and
sampled by interpolation; the reported command is the one applied at the sample
instant, so no actuator delay needs compensating. Nothing is cached on disk.

The figures docs/architecture.md §7 and issue 12 ask for are printed in one run, each with
its ratio to issue 12's "today" (the hour through the whole ``gcs estimate`` process:
21.5 s with the defaults, 9.0 s with ``--sidpac``, 6.0 s with ``--estimator rls``;
pymavlink's parser about 120k messages/s): the one-hour log through ``ftr_batch``
(corrected bounds, actuator compensation on, 50 Hz publish), the per-sample path
(``FourierRegression`` and ``ChangeDetectingEstimator``) on a sample scaled to the hour, RLS
on the same hour, the agreement of the two FTR paths, the batch path's peak memory for
a 10- and a 60-minute log, the hour written as CSV and run through a new ``gcs
estimate`` process end to end (the goal: 1 s), and the log readers (``bench/readers.py``).
The machine may be shared: figures are medians of repeats, and move with its load.

Usage: ``python bench/estimator.py [--seconds S] [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import dataclass

import numpy as np

from gcs.estimator.actuator import NO_ACTUATOR, Actuator
from gcs.estimator.change import ChangeDetectingEstimator
from gcs.estimator.ftr import FourierRegression, FtrConfig, compile_kernels, ftr_batch
from gcs.estimator.model import (
    MOTOR_SIGNALS,
    PAPER_TRUTH,
    RATE_SIGNALS,
    AxisEstimate,
    plus_model,
)
from gcs.estimator.multisine import design_multisine
from gcs.estimator.preprocess import Preprocessor, preprocess_record
from gcs.estimator.rls import RecursiveLeastSquares, rls_batch

DT_S = 0.01  # 100 Hz telemetry
FINE_STEPS = 10  # plant steps per nominal sample
TRIM_US = 1500.0
AMPLITUDE_US = 40.0
KD = np.array([8.0, 8.0, 2.0])  # closed-loop rate damping added per axis, 1/s
EQUATION_NOISE = np.array([0.3, 0.3, 0.02])  # rad/s^2 RMS over one sample period
GYRO_NOISE_RAD_S = 0.002
GYRO_BIAS_RAD_S = np.array([0.01, -0.008, 0.004])
HOUR_SAMPLES = 360_000
HOUR_BUDGET_S = 30.0  # run the real one-hour record only if projected under this
PUBLISH_PERIOD_S = 0.02  # 50 Hz, the paper's rate
# The one-hour log through the whole ``gcs estimate`` process as issue 12 measured it
# before this work ("today"), and pymavlink's own parser on this machine.
TODAY_S = {"ftr": 21.5, "sidpac": 9.0, "rls": 6.0}
PYMAVLINK_TODAY_PER_S = 120_000.0
GOAL_HOUR_S = 1.0  # docs/architecture.md §7: the hour end to end, bounds included
# The measurement setting: telemetry's zero-order hold and a 30 ms motor. (This plant has
# no motor lag, so accuracy is shown without the compensation.)
ACTUATOR = dict(actuator=Actuator(delay_s=0.005, lag_s=0.03))
AGREEMENT_S = 600.0  # the per-sample path is run this long for the agreement figures

MODEL = plus_model()


@dataclass
class Record:
    t: np.ndarray  # (N,) s
    signals: np.ndarray  # (N, 7) p, q, r (rad/s), u1..u4 (us)


def simulate(duration_s: float, seed: int = 0) -> Record:
    """The closed-loop 3-axis record described in the module docstring."""
    rng = np.random.default_rng(seed)
    design = design_multisine(4, 10.0, 0.1, 1.5, DT_S, AMPLITUDE_US)
    A = PAPER_TRUTH.damping
    B = PAPER_TRUTH.effectiveness  # (3, 4)
    K = B.T @ np.linalg.solve(B @ B.T, np.diag(KD))  # (4, 3): B K = diag(kd)
    a_cl = A - KD

    h = DT_S / FINE_STEPS
    n_fine = int(np.ceil((duration_s + 2 * DT_S) / h)) + 1
    t0 = 0.37
    # The excitation is periodic and T is a whole number of fine steps: evaluate one
    # period at the step midpoints (second-order accurate hold) and tile it.
    per_period = int(round(design.period_s / h))
    e_period = design.signals(t0 + (np.arange(per_period) + 0.5) * h)  # (P, 4)
    reps = -(-n_fine // per_period)
    forcing = np.tile(e_period @ B.T, (reps, 1))[:n_fine]  # B e, (n_fine, 3)
    # White noise with RMS EQUATION_NOISE when averaged over one sample period.
    forcing += rng.standard_normal((n_fine, 3)) * (EQUATION_NOISE * np.sqrt(FINE_STEPS))

    # Exact ZOH discretization per axis: x_{k+1} = phi x_k + gamma f_k.
    phi = np.exp(a_cl * h)
    gamma = (phi - 1.0) / a_cl
    from scipy.signal import lfilter  # a dependency of the project (multisine design)

    rate = np.zeros((n_fine, 3))
    for j in range(3):
        rate[1:, j] = lfilter([gamma[j]], [1.0, -phi[j]], forcing[:-1, j])
    t_fine = t0 + np.arange(n_fine) * h

    n = int(round(duration_s / DT_S))
    t = t0 + DT_S + np.arange(n) * DT_S + rng.uniform(-0.2, 0.2, n) * DT_S
    keep = rng.uniform(size=n) >= 0.1
    keep[:6] = True
    t = t[keep]
    true_rate = np.column_stack([np.interp(t, t_fine, rate[:, j]) for j in range(3)])
    u = TRIM_US + design.signals(t) - true_rate @ K.T
    p_meas = true_rate + GYRO_BIAS_RAD_S + GYRO_NOISE_RAD_S * rng.standard_normal(true_rate.shape)
    return Record(t, np.column_stack([p_meas, u]))


# -- helpers -----------------------------------------------------------------------------
def _truth(name: str) -> float:
    return PAPER_TRUTH.value(MODEL, name)


def _motor_errors(estimates: list[AxisEstimate]) -> dict[str, float]:
    """Relative error of every motor (B/C) term, by parameter name."""
    out = {}
    for est in estimates:
        axis = MODEL.axis(est.axis)
        for name, reg, value in zip(est.parameters, axis.regressors, est.values, strict=True):
            if reg in MOTOR_SIGNALS:
                out[name] = value / _truth(name) - 1.0
    return out


def _accuracy_line(label: str, estimates: list[AxisEstimate]) -> str:
    errors = _motor_errors(estimates)
    rp = [abs(v) for k, v in errors.items() if not k.startswith("By")]
    yaw = [abs(v) for k, v in errors.items() if k.startswith("By")]
    status = ",".join(f"{e.axis}={e.status}" for e in estimates)
    damping = " ".join(
        f"{p}={v:+.3f}(truth {_truth(p):+.2f})"
        for e in estimates
        for p, reg, v in zip(e.parameters, MODEL.axis(e.axis).regressors, e.values, strict=True)
        if reg in RATE_SIGNALS
    )
    return (f"  {label:<26} roll/pitch B,C max |err| {max(rp) * 100:5.2f} %   "
            f"yaw B max |err| {max(yaw) * 100:6.1f} %   [{status}]\n"
            f"  {'':<26} damping {damping}")


def _detail_line(estimates: list[AxisEstimate]) -> str:
    errors = _motor_errors(estimates)
    return "  " + "  ".join(f"{k} {v * 100:+.2f}%" for k, v in errors.items())


def _time(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


REPEATS = 3


def _best_of(fn, repeats: int = REPEATS):
    """(value, best s, median s) over ``repeats`` runs after one warm-up run.

    The best run is the machine's speed; the median shows how much a shared machine
    (other processes, CPU frequency) moved it.
    """
    fn()  # warm-up: first-call costs (lazy imports, allocator, BLAS threads)
    times = []
    for _ in range(repeats):
        value, elapsed = _time(fn)
        times.append(elapsed)
    return value, min(times), float(np.median(times))


def _us(ns: np.ndarray) -> str:
    return f"mean {ns.mean() / 1e3:7.1f} us   p95 {np.percentile(ns, 95) / 1e3:7.1f} us"


def _config(**overrides) -> FtrConfig:
    return FtrConfig(sample_period_s=DT_S, **overrides)  # default bins 0.1:0.04:1.5 Hz


# -- sections ----------------------------------------------------------------------------
def machine() -> None:
    print("== machine ==")
    import scipy

    cores = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else cores
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")),
                       cpu)
    except OSError:
        pass
    print(f"  python {platform.python_version()} ({platform.python_implementation()}), "
          f"numpy {np.__version__}, scipy {scipy.__version__}")
    print(f"  {platform.system()} {platform.release()}, {cpu}, {cores} cores "
          f"({usable} usable by this process)")


def ftr_batch_section(rec: Record, hour: Record | None) -> list[AxisEstimate]:
    print("== FTR batch (ftr_batch: plus model, 3 axes, 36 default bins, 50 Hz publish) ==")
    n = rec.t.size
    hist, elapsed, median = _best_of(
        lambda: ftr_batch(MODEL, _config(**ACTUATOR), rec.t, rec.signals, PUBLISH_PERIOD_S)
    )
    rate = n / elapsed
    print(f"  {n} samples in {elapsed:.3f} s (best of {REPEATS}; median {median:.3f} s): "
          f"{rate:,.0f} samples/s ({rate * DT_S:,.0f}x real time), "
          f"{hist.t.size} estimates published")
    print(f"  projected one-hour 100 Hz log ({HOUR_SAMPLES:,} samples): "
          f"{HOUR_SAMPLES / rate:.2f} s")
    # accuracy is shown without the actuator model: this plant has no motor lag
    final = ftr_batch(MODEL, _config(), rec.t, rec.signals, PUBLISH_PERIOD_S).final()
    if hour is None:
        print("  real one-hour run skipped (--quick)")
        return final
    t, s = hour.t, hour.signals
    for label, config in (("corrected bounds, actuator compensated", _config(**ACTUATOR)),
                          ("eq. 25 bounds, actuator compensated",
                           _config(bounds="eq25", **ACTUATOR))):
        hour_hist, best, median = _best_of(
            lambda config=config: ftr_batch(MODEL, config, t, s, PUBLISH_PERIOD_S)
        )
        print(f"  one hour, {label}: {t.size:,} samples ({t[-1] - t[0]:.0f} s of flight, "
              f"{hour_hist.t.size:,} estimates) in {best:.2f} s (median {median:.2f} s), "
              f"{TODAY_S['ftr'] / median:.0f}x faster than today's whole process "
              f"({TODAY_S['ftr']:g} s)")
    # the same hour cut into a segment per core, side by side (gcs estimate's default)
    from concurrent.futures import ThreadPoolExecutor

    from gcs.estimate.options import available_cores

    cores = available_cores()
    with ThreadPoolExecutor(max(1, cores - 1)) as pool:
        split, best, median = _best_of(lambda: ftr_batch(
            MODEL, _config(**ACTUATOR), t, s, PUBLISH_PERIOD_S, segments=cores,
            submit=pool.submit))
    whole = ftr_batch(MODEL, _config(**ACTUATOR), t, s, PUBLISH_PERIOD_S)
    worst = max(float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12)))
                for a, b in zip(split.values, whole.values, strict=True))
    same = all(np.array_equal(a, b) for a, b in zip(split.status, whole.status, strict=True))
    print(f"  one hour, corrected bounds, actuator compensated, {cores} segments on {cores} "
          f"threads: {best:.2f} s (median {median:.2f} s); the unsplit values to "
          f"{worst:.1e} relative, statuses {'equal' if same else 'DIFFER'}")
    plain = ftr_batch(MODEL, _config(), t, s, PUBLISH_PERIOD_S)
    print(_accuracy_line("one-hour record, final", plain.final()))
    return final


def ftr_live_section(rec: Record, n_samples: int) -> list[AxisEstimate]:
    print(f"== FTR per sample (FourierRegression, {n_samples} samples, estimates() at 50 Hz) ==")
    final = None
    for label, config in (("no actuator model", _config()),
                          ("actuator compensated", _config(**ACTUATOR))):
        est = FourierRegression(MODEL, config)
        update_ns, solve_ns, last = _live_run(est, rec, n_samples)
        final = last if final is None else final
        print(f"  {label}:")
        print(f"    update():    {_us(update_ns)}")
        print(f"    estimates(): {_us(solve_ns)}   ({solve_ns.size} calls)")
        hour_s = (update_ns.mean() * HOUR_SAMPLES + solve_ns.mean() * HOUR_SAMPLES / 2) / 1e9
        per_second = (update_ns.mean() / DT_S + solve_ns.mean() / PUBLISH_PERIOD_S) / 1e9
        print(f"    scaled to the hour: {hour_s:.1f} s ({TODAY_S['ftr'] / hour_s:.2f}x today's "
              f"{TODAY_S['ftr']:g} s); live load at 100 Hz in, 50 Hz out: "
              f"{per_second * 100:.2f} % of one core")
    adaptive = ChangeDetectingEstimator(MODEL, _config(**ACTUATOR))
    update_ns, solve_ns, _ = _live_run(adaptive, rec, n_samples)
    print("  ChangeDetectingEstimator (change detection, one FTR per axis), actuator compensated:")
    print(f"    update():    {_us(update_ns)}")
    print(f"    estimates(): {_us(solve_ns)}   ({solve_ns.size} calls)")
    return final


def _live_run(est, rec: Record, n_samples: int):
    """(update ns, estimates ns, final estimates) over the first n_samples, estimates
    at 50 Hz."""
    update_ns = np.empty(n_samples, dtype=np.int64)
    solve_ns = []
    clock = time.perf_counter_ns
    last_publish = -np.inf
    final = est.estimates()
    for i in range(n_samples):
        t, s = float(rec.t[i]), rec.signals[i]
        start = clock()
        est.update(t, s)
        update_ns[i] = clock() - start
        if t - last_publish >= PUBLISH_PERIOD_S:
            last_publish = t
            start = clock()
            final = est.estimates()
            solve_ns.append(clock() - start)
    return update_ns, np.array(solve_ns), final


def rls_section(rec: Record, n_samples: int,
                hour: Record | None) -> tuple[list[AxisEstimate], list[AxisEstimate]]:
    print("== RLS (time-domain baseline, same model and forgetting, slope6 accelerations) ==")
    n = rec.t.size

    def batch(data: Record):
        tau, x, accel, _, _, _ = preprocess_record(data.t, data.signals, NO_ACTUATOR, 0.1)
        return rls_batch(MODEL, tau, x, accel, PUBLISH_PERIOD_S, sample_period_s=DT_S)

    hist, elapsed, median = _best_of(lambda: batch(rec))
    print(f"  batch (preprocess_record + rls_batch): {n} samples in {elapsed:.3f} s (best of "
          f"{REPEATS}; median {median:.3f} s): {n / elapsed:,.0f} samples/s; projected "
          f"one-hour log {HOUR_SAMPLES * elapsed / n:.1f} s")
    if hour is not None:
        hour_hist, hour_s = _time(lambda: batch(hour))
        print(f"  the same hour as FTR above: {hour_s:.2f} s "
              f"({hour.t.size / hour_s:,.0f} samples/s; {TODAY_S['rls'] / hour_s:.2f}x today's "
              f"whole process, {TODAY_S['rls']:g} s)")
        print(_accuracy_line("RLS one-hour record, final", hour_hist.final()))

    rls = RecursiveLeastSquares(MODEL, sample_period_s=DT_S)
    slope = Preprocessor(NO_ACTUATOR, 0.1)
    clock = time.perf_counter_ns
    slope_ns, update_ns, solve_ns = [], [], []
    last_publish = -np.inf
    live_final = rls.estimates()
    for i in range(n_samples):
        t, s = float(rec.t[i]), rec.signals[i]
        start = clock()
        aligned = slope.update(t, s)
        slope_ns.append(clock() - start)
        if aligned is None:
            continue
        start = clock()
        rls.update(aligned.t, aligned.signals, aligned.accel)
        update_ns.append(clock() - start)
        if t - last_publish >= PUBLISH_PERIOD_S:
            last_publish = t
            start = clock()
            live_final = rls.estimates()
            solve_ns.append(clock() - start)
    print(f"  per sample: Preprocessor.update() {_us(np.array(slope_ns))}")
    print(f"              RLS update()          {_us(np.array(update_ns))}")
    print(f"              estimates()           {_us(np.array(solve_ns))}")
    return hist.final(), live_final


def agreement_section(data: Record, seconds: float) -> None:
    """Batch vs per-sample FTR at every publish instant of the first ``seconds``."""
    n = int(np.searchsorted(data.t, data.t[0] + seconds))
    print(f"== agreement (ftr_batch vs FourierRegression, {data.t[n - 1] - data.t[0]:.0f} s, "
          f"every publish instant, actuator compensated) ==")
    config = _config(**ACTUATOR)
    t, signals = data.t[:n], data.signals[:n]
    hist = ftr_batch(MODEL, config, t, signals, PUBLISH_PERIOD_S)
    live = FourierRegression(MODEL, config)
    wanted = np.zeros(n, dtype=bool)
    wanted[hist.raw_index] = True
    rows = []
    for i in range(n):
        live.update(float(t[i]), signals[i])
        if wanted[i]:
            rows.append(live.estimates())
    dv = ds = rv = rs = 0.0
    status_differ = 0
    for a in range(len(MODEL.axes)):
        values = np.array([r[a].values for r in rows])
        sigmas = np.array([r[a].sigmas for r in rows])
        status_differ += int(np.sum(np.array([r[a].status for r in rows]) != hist.status[a]))
        dv = max(dv, float(np.max(np.abs(values - hist.values[a]))))
        rv = max(rv, float(np.max(np.abs(values - hist.values[a])
                                  / np.maximum(np.abs(hist.values[a]), 1e-12))))
        finite = np.isfinite(hist.sigmas[a]) & np.isfinite(sigmas)
        if finite.any():
            diff = np.abs(sigmas[finite] - hist.sigmas[a][finite])
            ds = max(ds, float(np.max(diff)))
            rs = max(rs, float(np.max(diff / hist.sigmas[a][finite])))
    print(f"  {hist.t.size:,} publish instants x {len(MODEL.axes)} axes: values max |diff| "
          f"{dv:.2e} (relative {rv:.2e}), sigmas max |diff| {ds:.2e} (relative {rs:.2e}), "
          f"{status_differ} statuses differ")


def memory_section(data: Record, minutes: tuple[float, float]) -> None:
    """tracemalloc peak of ftr_batch for two log lengths, less the history it returns."""
    import tracemalloc

    print("== memory (ftr_batch peak, tracemalloc; the history returned counted apart) ==")
    config = _config(**ACTUATOR)
    for length in minutes:
        n = int(np.searchsorted(data.t, data.t[0] + 60.0 * length))
        t, signals = data.t[:n], data.signals[:n]
        tracemalloc.start()
        hist = ftr_batch(MODEL, config, t, signals, PUBLISH_PERIOD_S)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        kept = sum(a.nbytes for a in (hist.t, hist.raw_index, *hist.values, *hist.sigmas,
                                      *hist.status, *hist.condition, *hist.fit_error))
        print(f"  {length:g}-minute log ({n:,} samples): peak {peak / 2**20:6.1f} MiB, of "
              f"which the history {kept / 2**20:6.1f} MiB: {(peak - kept) / 2**20:5.2f} MiB "
              f"besides")
    print("  (the compiled kernels' own scratch is fixed by the settings and not traced)")


def readers_section(quick: bool) -> None:
    """Log-reader figures, measured by bench/readers.py (kept beside this file)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    print("== readers (bench/readers.py: a 100 Hz flight in each format, best of 3) ==")
    try:
        from readers import reader_figures  # bench/readers.py
    except ImportError:
        print("  readers: not measured (bench/readers.py is not here)")
        return
    for f in reader_figures(quick, minutes=60.0):
        print(f"  .{f['format']:<4} {f['records']:>9,} records ({f['bytes'] / 1e6:6.1f} MB) in "
              f"{f['seconds']:6.3f} s: {f['records_per_s']:>11,.0f} records/s, "
              f"{f['records_per_s'] / PYMAVLINK_TODAY_PER_S:5.1f}x pymavlink's "
              f"~{PYMAVLINK_TODAY_PER_S:,.0f}/s (measured now: "
              f"{f['pymavlink_records_per_s']:,.0f}/s"
              f"{', tlog parser' if f['format'] == 'csv' else ''})")


def process_section(hour: Record, repeats: int) -> None:
    """The hour as a CSV log through the whole ``gcs estimate`` process, as issue 12
    measured it: ``gcs estimate h1.csv --frame plus --json`` (interpreter start, imports,
    reading, the estimator's kernels loaded, the run with its bounds, the JSON), and the
    same with ``--sidpac`` and ``--estimator rls``."""
    import resource
    import subprocess
    import tempfile

    from gcs.logs import build_log, write_csv_log

    print(f"== the hour end to end (a new gcs estimate process, {hour.t.size:,} samples as "
          f"CSV; median of {repeats}) ==")
    with tempfile.TemporaryDirectory(prefix="gcs-bench-hour-") as tmp:
        path = os.path.join(tmp, "h1.csv")
        write_csv_log(build_log(hour.t, hour.signals, source="sim"), path)
        gcs = [sys.executable, "-m", "gcs.cli", "estimate", path, "--frame", "plus", "--json"]
        from gcs.estimate.options import available_cores
        from gcs.estimator import ahead

        kernel = ("compiled ahead of time (no numba start-up)" if ahead.load() is not None
                  else "just-in-time (none was compiled ahead here: numba starts in each "
                       "process)")
        print(f"  ftr_batch's kernel: {kernel}; threads by default: {available_cores()}")
        for name, extra in (("ftr", []), ("ftr", ["--threads", "1"]), ("sidpac", ["--sidpac"]),
                            ("rls", ["--estimator", "rls"])):
            times, cpu = [], []
            # the first run warms the file cache; the machine's speed wanders by tens of
            # per cent over seconds, so the goal's runs are more
            for _ in range((3 * repeats if name == "ftr" else repeats) + 1):
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                start = time.perf_counter()
                done = subprocess.run(gcs + extra, capture_output=True, text=True, check=False)
                times.append(time.perf_counter() - start)
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
            median = float(np.median(times[1:]))
            runs = ", ".join(f"{t:.2f}" for t in sorted(times[1:]))
            goal = f", goal {GOAL_HOUR_S:g} s" if name == "ftr" else ""
            print(f"  gcs estimate{' ' + ' '.join(extra) if extra else '':<18} {median:5.2f} s "
                  f"(runs {runs}; exit {done.returncode}): {TODAY_S[name] / median:5.1f}x "
                  f"today's {TODAY_S[name]:g} s{goal}; CPU {np.median(cpu[1:]):.2f} s "
                  f"(user + sys, all threads)")
        # The same in a process that has run one before (a gcs fleet worker): no
        # interpreter start, imports or kernel loading, the log read and estimated.
        import json

        from gcs.estimate import EstimateOptions, estimate_file, result_to_dict

        def warm() -> str:
            result = estimate_file(EstimateOptions(path, frame="plus", json=True))
            return json.dumps(result_to_dict(result), allow_nan=False)

        _, best, median = _best_of(warm)
        print(f"  the same in a warm process (as a gcs fleet worker runs each log: read, "
              f"estimate, JSON): {median:.2f} s (best {best:.2f} s), "
              f"{TODAY_S['ftr'] / median:.1f}x today's {TODAY_S['ftr']:g} s, goal "
              f"{GOAL_HOUR_S:g} s")
        print(f"  load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at the end: "
              f"wall time stretches with the machine's other work, CPU time less")


def state_section(rec60: Record) -> None:
    print("== state size (FourierRegression.state_size, complex numbers held) ==")
    est = FourierRegression(MODEL, _config())
    marks = {10.0: None, 60.0: None}
    t_start = rec60.t[0]
    for t, s in zip(rec60.t, rec60.signals, strict=True):
        est.update(float(t), s)
        for mark in marks:
            if marks[mark] is None and t - t_start >= mark - DT_S:
                marks[mark] = est.state_size
    for mark, size in marks.items():
        print(f"  after {mark:4.0f} s of data: {size} complex ({size * 16 / 1024:.1f} KiB)")
    print("  (bins x regressor columns plus the noise kernel: fixed by the settings)")


def _peak_memory() -> None:
    try:
        import resource
    except ImportError:  # not on this platform
        return
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # Linux reports KiB, macOS bytes.
    mib = peak / 2**20 if sys.platform == "darwin" else peak / 1024
    print(f"  peak resident memory of this whole run: {mib:.0f} MiB")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="length of the simulated record, s (default 60)")
    parser.add_argument("--quick", action="store_true",
                        help="small sizes and no one-hour run (smoke test)")
    args = parser.parse_args(argv)
    seconds = min(args.seconds, 20.0) if args.quick else args.seconds
    if not seconds >= 2.0:
        parser.error("--seconds must be at least 2")
    live_samples = 1000 if args.quick else 6000

    machine()
    print("== data ==")
    rec, gen_s = _time(lambda: simulate(seconds))
    rec60 = rec if seconds >= 61.0 else simulate(61.0, seed=2)
    live_samples = min(live_samples, rec.t.size)
    gaps = np.diff(rec.t)
    print(f"  plus frame, truth PAPER_TRUTH, {seconds:g} s at 100 Hz: {rec.t.size} samples "
          f"({100 * (1 - rec.t.size / round(seconds / DT_S)):.1f} % dropped, intervals "
          f"{gaps.min() * 1e3:.1f}-{gaps.max() * 1e3:.1f} ms), simulated in {gen_s:.2f} s")
    print(f"  multisine 0.1-1.5 Hz, T 10 s, {AMPLITUDE_US:g} us per motor; equation noise "
          f"{EQUATION_NOISE.tolist()} rad/s^2; lambda 0.999 (10 s window); 36 bins")

    compile_kernels()  # compiled (or loaded from the disk cache) before any timing
    hour = None
    if not args.quick:
        hour, gen_s = _time(lambda: simulate(HOUR_SAMPLES * DT_S / 0.9, seed=1))
        hour = Record(hour.t[:HOUR_SAMPLES], hour.signals[:HOUR_SAMPLES])
        print(f"  one-hour record: {hour.t.size:,} samples ({hour.t[-1] - hour.t[0]:.0f} s of "
              f"flight), simulated in {gen_s:.1f} s")
    ftr_final = ftr_batch_section(rec, hour)
    ftr_live = ftr_live_section(rec, live_samples)
    rls_final, rls_live = rls_section(rec, live_samples, hour)
    agreement_section(hour if hour is not None else rec,
                      AGREEMENT_S if hour is not None else seconds)
    if hour is not None:
        memory_section(hour, (10.0, 60.0))
    else:
        memory_section(rec60, (0.25, 1.0))
    if hour is not None:
        process_section(hour, REPEATS)
    readers_section(args.quick)
    print("== accuracy (final estimates; relative error of the motor terms vs truth) ==")
    print(_accuracy_line(f"FTR batch, {seconds:g} s", ftr_final))
    print(_detail_line(ftr_final))
    print(_accuracy_line(f"RLS batch, {seconds:g} s", rls_final))
    print(_detail_line(rls_final))
    live_s = rec.t[live_samples - 1] - rec.t[0]
    print(_accuracy_line(f"FTR per sample, {live_s:.0f} s", ftr_live))
    print(_accuracy_line(f"RLS per sample, {live_s:.0f} s", rls_live))
    state_section(rec60)
    _peak_memory()
    return 0


if __name__ == "__main__":
    sys.exit(main())
