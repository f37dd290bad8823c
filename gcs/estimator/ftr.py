"""Recursive Fourier Transform Regression (FTR) with honest error bounds.

Method (Alabsi & Fields, eqs. 19-25; Morelli, "Real-Time Parameter Estimation in the
Frequency Domain", JGCD 23(5), 2000; Klein & Morelli, "Aircraft System
Identification", ch. 7; NASA SIDPAC ``rtpid``/``lesq``):

Each axis obeys the regression ``z(t) = x(t)^T gamma + D + e(t)`` (eqs. 4-6), with z the
angular acceleration, x the regressors (rate, motor commands) and D a bias.

1. Recursive Fourier transform with exponential forgetting on the samples' real
   timestamps t_i (eq. 20)::

       X_i(w) = d_i * X_{i-1}(w) + x(i) * exp(-j*w*t_i),   d_i = exp(-(t_i - t_{i-1}) / W)

   The paper writes ``exp(-j*w*i*dt)`` and a fixed lam per sample; with dropped and
   jittered packets (the paper lost 2 % of its data) that puts samples at the wrong
   phase and forgets by packet count, not by time. Here the phase uses the real time
   and the decay the real elapsed time: the forgetting is a time window W (s), the
   same at 50 Hz and 1 kHz. The paper's lam per sample period T_s is
   ``lam = exp(-T_s / W)``: 0.999 is W = 10 s at the simulated vehicle's 100 Hz (the
   default), 20 s at 50 Hz and 1 s at 1 kHz.

2. Bias and trim. D is a zero-frequency term (the paper's "D terms") and cannot be
   estimated by FTR; worse, a constant offset c (hover PWM ~1500 us, gyro bias) leaks
   into every finite-window bin: at 0.1 Hz with lam = 0.999 the leak of a 1500 us trim
   is ten times the transform of a 40 us excitation. ``bias="window_mean"`` (default)
   removes it exactly: the transform of the constant 1 and the zero-frequency sums
   are carried along, and ``X~(w) = X(w) - xbar * One(w)`` with ``xbar = X(0)/One(0)`` the
   forgetting-weighted mean. This equals transforming ``x - xbar`` over the current
   window, so ``z - zbar = (x - xbar)^T gamma + (e - ebar)`` holds exactly and no
   constant on any signal (nor D itself) can bias gamma.
   ``bias="first_sample"`` subtracts each signal's first value (SIDPAC's practice);
   ``"none"`` leaves the data alone.

3. Least squares each update (eq. 24)::

       gamma = [Re(X^H X)]^-1 Re(X^H Z)

   solved on column-normalized normal equations; the condition number of the
   normalized information matrix is reported, and above ``max_condition`` (or with too
   few effective samples) the axis is flagged and its last good estimate held: no
   NaN and no confident value from unexcited or collinear data.

4. Error bounds. Eq. 25 (with m - s, as SIDPAC's ``lesq``; the paper prints m + s)::

       s2 = (Z - X g)^H (Z - X g) / (m - s),   Cov = s2 * [Re(X^H X)]^-1

   treats the m bins as independent equations. They are not: with forgetting the
   data window is short (1/(1-lam) = 100 samples = 1 s... 10 s) and neighbouring bins
   0.04 Hz apart see strongly correlated noise (correlation ~0.6 at lam = 0.999 and
   100 Hz), so eq. 25 is over-confident, and it also counts each complex bin as one
   equation instead of two real ones. ``bounds="corrected"`` (default) propagates
   white time-domain equation error of variance sigma^2 through the actual transform:
   with ``K(v) = sum_i c_i^2 exp(-j v t_i)`` (c_i the forgetting weights, carried
   recursively with decay d_i^2), ``P_ab = E[E_a E_b^*] = sigma^2 K(w_a - w_b)`` and
   ``Q_ab = E[E_a E_b] = sigma^2 K(w_a + w_b)`` (corrected exactly for the mean removal).
   With A = Re(X^H X) and ``M = 1/2 Re(X^H P X + X^H Q conj(X))``::

       Cov(gamma) = sigma^2 A^-1 M A^-1,       (sandwich for correlated bins)
       sigma^2    = RSS / (tr(Omega) - tr(A^-1 M))   (unbiased: E[RSS] = sigma^2 tr((I-H) Omega))

   In the limit of independent bins this reduces to ``RSS/(2m - s) * A^-1``. Monte
   Carlo runs (tests/test_ftr.py) show the 2-sigma band holding the truth ~95 % of
   the time with this form; eq. 25 is kept for comparison and SIDPAC compatibility.
   ``fit_error`` reports sigma, the time-domain equation-error RMS in rad/s^2.

5. Two paths, one set of numbers. ``FourierRegression`` (per sample, live) keeps the
   spectra X(w) and the kernel K(v) and solves from them as written above: bias
   removal on the bins, ``Re(X^H X)``, the explicit residual, the m x m kernel
   matrices P and Q. ``ftr_batch`` (a whole record) cannot afford an m x m product
   at each of 180,000 publish instants an hour, so it carries, recursively per
   sample, the moments the solve needs. In the real form ``Y = [Re X; Im X]`` (2m x
   columns, One and the signals among them) with ``g_i = [cos(w t_i); -sin(w t_i)]``,
   ``G = sum_i c_i^2 g_i g_i^T`` (so ``1/2 Re(X^H P X + X^H Q conj X) = Y^T G Y``) and
   ``k_a = K(w_a)``::

       Gamma = Y^T Y = Re(X^H X),    T = Y^T G Y,    R = Re(X^H k).

   With the state decayed to sample i (superscript -), the sample's values y and
   ``u = Y^-^T g_i``, ``v = Y^-^T G^- g_i``, ``s2 = g_i^T G^- g_i``, ``s_k = g_i^T k^-``
   (real form), exactly::

       Gamma = Gamma^- + u y^T + y u^T + m y y^T
       T     = T^- + u u^T + w y^T + y w^T + (s2 + m^2) y y^T,     w = v + m u
       R     = R^- + u + (s_k + m) y

   The only m x m quantity is ``G^- g_i``; in the frame of the new sample its bin a
   is ``1/2 sum_b [K(w_a - w_b) + K(w_a + w_b)] exp(+j (w_a -+ w_b) t_i)``, and on
   equally spaced bins (the defaults, a multisine's harmonics) those are Toeplitz and
   Hankel sums in the bin index: window sums of prefix sums, O(m) a sample. The bias
   removal ``X~ = X - One xbar^T`` then acts on Gamma, T, R by congruence at the
   publish instants (the data are shifted by their first values first, so the
   cancellation is of the excitation's size, not the trim's), and eq. 24-25 and the
   sandwich need s x s algebra only. Tests hold the two paths together to 1e-9 on
   jittered, gapped, dropped-sample records, in every bounds, derivative and bias mode.

Both paths run compiled kernels (``gcs.estimator.kernels``, numba): the live update
and solve must cost microseconds, and an hour of log must replay in under a second.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from gcs.estimator.actuator import NO_ACTUATOR, Actuator
from gcs.estimator.derivative import N_SIGNALS, AlignedSample
from gcs.estimator.model import (
    ESTIMATE_STATUSES,
    RATE_SIGNALS,
    SIGNAL_INDEX,
    AxisEstimate,
    EstimateHistory,
    ModelParams,
    RegressionModel,
)
from gcs.estimator.preprocess import (
    FrontState,
    Preprocessor,
    front_settings,
    latest_accepted_before,
)

DERIVATIVES = ("slope6", "jw")
BIAS_MODES = ("window_mean", "first_sample", "none")
BOUNDS = ("corrected", "eq25")



DEFAULT_WINDOW_S = -0.01 / math.log(0.999)
"""The forgetting's default time window, 9.995 s: the paper's lam = 0.999 at the
simulated vehicle's 100 Hz, what the scenarios are tuned for."""


def window_of(forgetting: float, sample_period_s: float) -> float:
    """The time window W (s) of a lam per sample period: ``-T_s / ln(lam)`` (inf for
    lam = 1; ValueError outside (0.5, 1])."""
    if not 0.5 < forgetting <= 1.0:
        raise ValueError(f"forgetting factor must be in (0.5, 1], got {forgetting}")
    if not sample_period_s > 0:
        raise ValueError("sample_period_s must be positive")
    return math.inf if forgetting == 1.0 else -sample_period_s / math.log(forgetting)


def forgetting_per_sample(window_s: float, sample_period_s: float) -> float:
    """The lam per sample period of a time window W: ``exp(-T_s / W)``."""
    return 1.0 if math.isinf(window_s) else math.exp(-sample_period_s / window_s)


def default_bins_hz() -> tuple[float, ...]:
    """SIDPAC's default estimation bins, 0.1:0.04:1.5 Hz (36 bins)."""
    return tuple(np.round(np.arange(0.1, 1.5 + 1e-9, 0.04), 6).tolist())


@dataclass(frozen=True)
class FtrConfig:
    """Settings of one FTR estimator.

    frequencies_hz:  estimation bins (by default the excitation's harmonics, else
                     0.1-1.5 Hz in 0.04 Hz steps).
    window_s:        the forgetting's time window W of eq. 20, s (inf: no forgetting,
                     SIDPAC's batch-equivalent recursion); ``forgetting`` is the lam it
                     makes per nominal sample period ``sample_period_s``.
    sample_period_s: the nominal sample period (the bins must lie below its Nyquist
                     frequency).
    derivative:      ``"slope6"`` (eq. 19, aligned) or ``"jw"`` (Z = jw X_rate, SIDPAC
                     ``rtpid``; accurate for long records, i.e. little forgetting, since
                     it drops the window's boundary terms).
    bias:            see the module docstring.
    bounds:          ``"corrected"`` or ``"eq25"``.
    max_condition:   above this condition number the axis is reported ``unexcited``.
    min_samples:     effective (forgetting-weighted) sample count before trusting a fit.
    max_gap_s:       a gap longer than this restarts the actuator and the slope window.
    actuator:        the response from a reported motor command to the PWM delivered,
                     ``exp(-s*delay) / (1 + s*lag)`` (``gcs.estimator.actuator``): the
                     motor columns go through it in the time domain before the slope
                     stage (``gcs.estimator.preprocess``), so B keeps its meaning as the
                     steady-state effectiveness, the actuator's phase lag is not
                     mistaken for damping, and the equation holds for content outside
                     the bins too.
    """

    frequencies_hz: tuple[float, ...] = field(default_factory=default_bins_hz)
    window_s: float = DEFAULT_WINDOW_S
    sample_period_s: float = 0.01
    derivative: str = "slope6"
    bias: str = "window_mean"
    bounds: str = "corrected"
    max_condition: float = 1e3
    min_samples: float = 25.0
    max_gap_s: float = 0.1
    actuator: Actuator = NO_ACTUATOR

    def __post_init__(self) -> None:
        bins = tuple(float(f) for f in self.frequencies_hz)
        object.__setattr__(self, "frequencies_hz", bins)
        if not bins or any(not (f > 0 and np.isfinite(f)) for f in bins):
            raise ValueError("frequency bins must be positive and finite (0 Hz is the bias)")
        if len(set(bins)) != len(bins):
            raise ValueError("frequency bins must be distinct")
        if not self.sample_period_s > 0:
            raise ValueError("sample_period_s must be positive")
        if not self.window_s > self.sample_period_s / math.log(2.0):
            raise ValueError(f"the forgetting window must be positive and longer than "
                             f"{self.sample_period_s / math.log(2.0):.3g} s (a lam per "
                             f"sample over 0.5), got {self.window_s}")
        nyquist = 0.5 / self.sample_period_s
        if max(bins) >= nyquist:
            raise ValueError(f"bin {max(bins)} Hz is at or above Nyquist ({nyquist} Hz)")
        if self.derivative not in DERIVATIVES:
            raise ValueError(f"derivative must be one of {DERIVATIVES}")
        if self.bias not in BIAS_MODES:
            raise ValueError(f"bias must be one of {BIAS_MODES}")
        if self.bounds not in BOUNDS:
            raise ValueError(f"bounds must be one of {BOUNDS}")
        if not self.max_condition > 1:
            raise ValueError("max_condition must exceed 1")
        if not self.max_gap_s > 0:
            raise ValueError("max_gap_s must be positive")
        if not isinstance(self.actuator, Actuator):
            raise TypeError(f"actuator must be an Actuator, got {self.actuator!r}")

    @property
    def required_samples(self) -> float:
        """Effective samples before a fit is trusted: ``min_samples``, or half of what
        the window holds in steady state (1 / (1 - lam)) if that is less."""
        if self.forgetting >= 1.0:
            return self.min_samples
        return min(self.min_samples, 0.5 / (1.0 - self.forgetting))

    @property
    def forgetting(self) -> float:
        """The lam of eq. 20 per nominal sample period (1.0: no forgetting)."""
        return forgetting_per_sample(self.window_s, self.sample_period_s)


def sidpac_config(frequencies_hz: tuple[float, ...] | None = None, **overrides) -> FtrConfig:
    """SIDPAC-compatible settings: no forgetting, jw derivative, first-sample bias
    removal, 0.1:0.04:1.5 Hz bins and eq. 25 bounds, so results can be checked against
    NASA's reference toolbox (``rtpid`` + ``lesq``)."""
    settings = dict(
        frequencies_hz=frequencies_hz or default_bins_hz(),
        window_s=math.inf,
        derivative="jw",
        bias="first_sample",
        bounds="eq25",
    )
    settings.update(overrides)
    return FtrConfig(**settings)


def _kernels():
    """The compiled kernels, imported (and numba with them) on first use."""
    from gcs.estimator import kernels

    assert set(kernels.STATUS_NAMES) <= set(ESTIMATE_STATUSES)  # the fit's own statuses
    return kernels


def _batch_kernels():
    """``ftr_batch``'s kernel: ``ahead.record_kernels()`` (compiled ahead of time if it
    was built from the present kernels, else just in time)."""
    from gcs.estimator import ahead

    namespace = ahead.record_kernels()
    assert set(namespace.STATUS_NAMES) <= set(ESTIMATE_STATUSES)
    return namespace


def batch_kernel(kind: str):
    """``ahead.record_kernel``: within, ``ftr_batch`` (and every record-level kernel)
    runs the ``"jit"`` kernels or the ``"ahead"`` ones."""
    from gcs.estimator import ahead

    return ahead.record_kernel(kind)


_live_loaded = False


def load_live_kernels() -> None:
    """Import numba and load the live path's compiled kernels now (idempotent, ~1 s the
    first time in a process): numba loads each kernel's code from its disk cache on
    first call, which belongs at start-up, not in a real-time loop or under a lock.
    The first ``FourierRegression`` made calls it; the station and the simulated
    vehicle call it as they start."""
    global _live_loaded
    if _live_loaded:
        return
    _live_loaded = True
    from gcs.estimator.model import plus_model

    est = FourierRegression(plus_model(), FtrConfig(frequencies_hz=(0.5, 1.0)))
    for i in range(8):
        est.update(0.01 * i, np.array([0.01 * i, 0.0, 0.0, 1500.0, 1510.0, 1490.0, 1500.0]))
    est.estimates()


_batch_loaded = False


def load_batch_kernels() -> None:
    """Load ``ftr_batch``'s compiled kernel now (idempotent): milliseconds if it was
    compiled ahead of time, else about half a second in a fresh process, nearly all of
    it numba's own start-up; so that a caller can do it while something else runs:
    ``gcs estimate`` does it on a thread while the log is read. Thread-safe: numba
    serializes the loading."""
    global _batch_loaded
    if _batch_loaded:
        return
    _exercise_batch()
    _batch_loaded = True


def _exercise_batch() -> None:
    """``ftr_batch`` on a tiny record, with writable and with read-only arrays: numba
    compiles (or loads) a kernel per argument type, and read-only is a type of its own
    (the log readers hand out read-only arrays)."""
    from gcs.estimator.identify import block_transforms
    from gcs.estimator.model import plus_model
    from gcs.estimator.preprocess import preprocess_record

    t = np.arange(8) * 0.01
    signals = np.column_stack([0.01 * t, 0 * t, 0 * t, *(1500 + 0 * t,) * 4])
    for writeable in (True, False):
        t.flags.writeable = signals.flags.writeable = writeable
        ftr_batch(plus_model(), FtrConfig(frequencies_hz=(0.5, 1.0)), t, signals)
    # the front end and the identification's transforms over a record long enough to
    # settle the actuator
    t = np.arange(200) * 0.01
    signals = np.column_stack([0.01 * t, 0 * t, 0 * t, *(1500 + 10 * np.sin(5 * t),) * 4])
    for writeable in (True, False):
        t.flags.writeable = signals.flags.writeable = writeable
        for slope6 in (True, False):
            aligned = preprocess_record(t, signals, Actuator(delay_s=0.005, lag_s=0.03),
                                        1.0, slope6)
    assert aligned[0].size > 100
    block_transforms(*aligned[:3], 0.01)


# ---------------------------------------------------------------------------------------
# The spectral layout shared by both paths.
#
# Columns of the transformed sample vector y: [1, p, q, r, u1..u4, (p_dot, q_dot, r_dot)]
# (the accelerations only with the slope6 derivative). Rows: w = 0 and the M bins.
# ---------------------------------------------------------------------------------------
ONE = 0
SIGNAL_COL = {name: 1 + i for name, i in SIGNAL_INDEX.items()}
ACCEL_COL0 = 1 + N_SIGNALS
KERNEL_TOLERANCE = 1e-12
"""rad/s: kernel frequencies closer than this are one (equal differences of equally
spaced bins differ by rounding only, ~1e-15)."""
GRID_TOLERANCE = 1e-13
"""rad/s: bins within this of an equally spaced grid take the batch path's O(M) kernel
sums (a phase error of at most 4e-10 rad after an hour)."""
BIAS_CODES = {"window_mean": 0, "first_sample": 1, "none": 2}


@dataclass(frozen=True)
class _KernelLayout:
    """The noise kernel K(v) at the frequencies the bounds need, v in {0, w_a - w_b,
    w_a + w_b, w_a}, each stored once for v >= 0 (K(-v) = conj K(v), the weights being
    real). Frequency k is ``w[a[k]] + w[b[k]]`` or, where ``conj[k]``, ``w[a[k]] -
    w[b[k]]`` (index M: w = 0), so its phasor is a product of the bins' phasors.

    idx_d[a, b] (conjugated where conj_d): K(w_a - w_b); idx_s: K(w_a + w_b);
    idx_b: K(w_a); index 0 is K(0).
    """

    a: np.ndarray
    b: np.ndarray
    conj: np.ndarray
    idx_d: np.ndarray
    conj_d: np.ndarray
    idx_s: np.ndarray
    idx_b: np.ndarray

    @property
    def size(self) -> int:
        return int(self.a.size)


def _general_kernel(w: np.ndarray) -> _KernelLayout:
    """Every distinct kernel frequency of the bins w (rad/s), zero first."""
    m = w.size
    rows, cols = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    hi = np.where(w[rows] >= w[cols], rows, cols).ravel()
    lo = np.where(w[rows] >= w[cols], cols, rows).ravel()
    value = np.concatenate([[0.0], (w[hi] - w[lo]), (w[rows] + w[cols]).ravel(), w])
    ka = np.concatenate([[m], hi, rows.ravel(), np.arange(m)])
    kb = np.concatenate([[m], lo, cols.ravel(), np.full(m, m)])
    kc = np.concatenate([[False], hi != lo, np.zeros(m * m, bool), np.zeros(m, bool)])
    order = np.argsort(value, kind="stable")
    new_group = np.concatenate([[True], np.diff(value[order]) > KERNEL_TOLERANCE])
    group_sorted = np.cumsum(new_group) - 1
    group = np.empty(value.size, dtype=np.int64)
    group[order] = group_sorted
    first = order[new_group]  # the representative of each group, in group order
    mm = m * m
    diffs = w[:, None] - w[None, :]
    return _KernelLayout(
        a=ka[first].astype(np.int64), b=kb[first].astype(np.int64), conj=kc[first],
        idx_d=group[1 : 1 + mm].reshape(m, m), conj_d=diffs < 0,
        idx_s=group[1 + mm : 1 + 2 * mm].reshape(m, m), idx_b=group[1 + 2 * mm :],
    )


def _grid_kernel(m: int) -> _KernelLayout:
    """Sorted, equally spaced bins w_a = w_0 + a dw: K(d dw) for d = 0..M-1, then
    K(2 w_0 + s dw) for s = 0..2M-2, then K(w_a): the layout ``kernels._moments_step``
    takes its window sums over."""
    d = np.arange(m)
    s = np.arange(2 * m - 1)
    first = np.minimum(s, m - 1)
    a = np.concatenate([np.where(d == 0, m, d), first, d])
    b = np.concatenate([np.where(d == 0, m, 0), s - first, np.full(m, m)])
    conj = np.concatenate([d > 0, np.zeros(2 * m - 1, bool), np.zeros(m, bool)])
    unused = np.zeros((m, m), dtype=np.int64)
    return _KernelLayout(a.astype(np.int64), b.astype(np.int64), conj, unused,
                         np.zeros((m, m), bool), unused, unused[0])


def _is_grid(w_sorted: np.ndarray) -> bool:
    m = w_sorted.size
    if m == 1:
        return True
    step = (w_sorted[-1] - w_sorted[0]) / (m - 1)
    grid = w_sorted[0] + step * np.arange(m)
    return bool(step > 0 and np.max(np.abs(w_sorted - grid)) <= GRID_TOLERANCE)


class _Layout:
    """Frequencies, kernel layout and column maps for a model + config."""

    def __init__(self, model: RegressionModel, config: FtrConfig) -> None:
        self.model = model
        self.config = config
        self.w = 2 * np.pi * np.array((0.0, *config.frequencies_hz))  # (M+1,)
        self.w_bins = np.ascontiguousarray(self.w[1:])
        self.m = len(config.frequencies_hz)
        self.slope6 = config.derivative == "slope6"
        self.n_cols = ACCEL_COL0 + (len(RATE_SIGNALS) if self.slope6 else 0)
        self.kernel = _general_kernel(self.w_bins)
        self.axis_regressor_cols = [
            np.array([SIGNAL_COL[r] for r in a.regressors]) for a in model.axes
        ]
        self.axis_output = [RATE_SIGNALS.index(a.output) for a in model.axes]
        # Every regressor column of every axis once; axes take their columns from it.
        self.columns = np.unique(np.concatenate(self.axis_regressor_cols))
        self.axis_positions = [
            [int(np.searchsorted(self.columns, c)) for c in cols]
            for cols in self.axis_regressor_cols
        ]
        n_axes = len(model.axes)
        self.n_params = [len(a.parameters) for a in model.axes]
        self.par_off = np.concatenate([[0], np.cumsum(self.n_params)[:-1]]).astype(np.int64)
        s_max = max(self.n_params)
        self.ax_n = np.array(self.n_params, dtype=np.int64)
        self.ax_pos = np.zeros((n_axes, s_max), dtype=np.int64)
        self.ax_reg = np.zeros((n_axes, s_max), dtype=np.int64)  # y columns
        for i, (pos, cols) in enumerate(zip(self.axis_positions, self.axis_regressor_cols,
                                            strict=True)):
            self.ax_pos[i, : len(pos)] = pos
            self.ax_reg[i, : len(cols)] = cols
        self.ax_out = np.array(self.axis_output, dtype=np.int64)
        # the data column (y column - 1) each axis's Z comes from
        self.ax_z = np.array([(N_SIGNALS + r) if self.slope6 else r for r in self.axis_output],
                             dtype=np.int64)
        self.union_data_cols = (self.columns - 1).astype(np.int64)




def _prior_values(model: RegressionModel, prior: ModelParams | None) -> list[np.ndarray]:
    base = prior if prior is not None else ModelParams()
    return [np.array([base.value(model, p) for p in a.parameters]) for a in model.axes]


class FourierRegression:
    """Per-sample (live) recursive FTR over every axis of a ``RegressionModel``.

    ``update(t, signals)`` takes one raw sample (t in s; signals p, q, r, u1..u4 in
    rad/s and us, in ``SIGNALS`` order); it never raises: unusable samples (non-finite,
    out of range, not later than the last) are counted in ``rejected_samples``.
    ``estimates()`` solves eq. 24 now and returns one ``AxisEstimate`` per axis.
    """

    def __init__(
        self, model: RegressionModel, config: FtrConfig | None = None,
        prior: ModelParams | None = None,
    ) -> None:
        self.model = model
        self.config = config or FtrConfig()
        self._layout = _Layout(model, self.config)
        self._k = _kernels()
        load_live_kernels()
        self._prior = prior
        n_par = int(sum(self._layout.n_params))
        n_axes = len(model.axes)
        # solve outputs, reused
        self._out = (np.zeros(n_par), np.zeros(n_par), np.zeros(n_axes, dtype=np.int64),
                     np.zeros(n_axes), np.zeros(n_axes))
        self._phasor = np.zeros(self._layout.m + 1, dtype=complex)
        self._no_accel = np.zeros(0)
        self._bounds_corrected = self.config.bounds == "corrected"
        self._bias_code = BIAS_CODES[self.config.bias]
        self._decay_base = self.config.forgetting
        self._period = self.config.sample_period_s
        self.reset()

    def reset(self, hold: list[np.ndarray] | None = None) -> None:
        """Forget all data. Until the new data tells, estimates fall back to the prior,
        or hold ``hold`` (one array of values per axis), e.g. the pre-change fit."""
        held = [np.array(v, dtype=float) for v in hold] if hold is not None else None
        layout = self._layout
        self._spectra = np.zeros((layout.w.size, layout.n_cols), dtype=complex)
        self._kernel = np.zeros(layout.kernel.size, dtype=complex)
        self._front = Preprocessor(self.config.actuator, self.config.max_gap_s,
                                   slope6=layout.slope6)
        self._first = np.zeros(layout.n_cols - 1)
        self._has_first = False
        self._last_t: float | None = None
        self._held = held if held is not None else _prior_values(self.model, self._prior)
        self._fixed: list[dict[int, tuple[float, float]]] | None = None
        self._fixed_flat = self._no_fixed()

    def _no_fixed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n_par = int(sum(self._layout.n_params))
        return np.zeros(n_par, dtype=np.bool_), np.zeros(n_par), np.zeros(n_par)

    @property
    def accepted_samples(self) -> int:
        """Raw samples the front end accepted since the last reset."""
        return self._front.accepted_samples

    @property
    def rejected_samples(self) -> int:
        """Raw samples the front end refused (non-finite, out of range, out of order)."""
        return self._front.rejected_samples

    @property
    def effective_samples(self) -> float:
        """Forgetting-weighted count of the samples in the transform."""
        return float(self._spectra[0, ONE].real)

    def fix_parameters(self, known: dict[str, tuple[float, float]]) -> None:
        """Hold some parameters at known (value, sigma) instead of estimating them.

        After a motor fault the damping has not changed but a short post-fault record
        cannot separate it from the motors (in closed loop the rate follows the
        commands); fixing it makes the motor terms identifiable from far less data.
        """
        fixed = []
        for axis in self.model.axes:
            fixed.append({axis.parameters.index(n): (float(v), float(sd))
                          for n, (v, sd) in known.items() if n in axis.parameters})
        self._fixed = fixed if any(fixed) else None
        mask, values, sigmas = self._no_fixed()
        if self._fixed is not None:
            for off, known_axis in zip(self._layout.par_off, self._fixed, strict=True):
                for j, (value, sigma) in known_axis.items():
                    mask[off + j] = True
                    values[off + j] = value
                    sigmas[off + j] = sigma
        self._fixed_flat = (mask, values, sigmas)

    def release_parameters(self) -> None:
        self._fixed = None
        self._fixed_flat = self._no_fixed()

    def window_means(self) -> tuple[np.ndarray, np.ndarray]:
        """Forgetting-weighted means of the 7 signals and (slope6) the 3 accelerations.

        With ``bias="window_mean"`` these are the trim the regression is taken about;
        together with the estimates they give the bias ``D = z_bar - x_bar^T gamma``.
        """
        weight = self._spectra[0, ONE].real
        if weight <= 0:
            return np.zeros(N_SIGNALS), np.zeros(len(RATE_SIGNALS))
        means = self._spectra[0, 1:].real / weight
        return means[:N_SIGNALS], means[N_SIGNALS:]

    @property
    def state_size(self) -> int:
        """Complex numbers held: fixed by bins and regressors, not by flight length."""
        return self._spectra.size + self._kernel.size

    def spectrum(self, signal: str) -> np.ndarray:
        """The raw eq. 20 transform of one signal at the bins (no bias removal).

        ``signal`` is a name from ``SIGNALS`` or ``"p_dot"``, ``"q_dot"``, ``"r_dot"``
        (slope6 only).
        """
        if signal in SIGNAL_COL:
            col = SIGNAL_COL[signal]
        else:
            rates = [f"{r}_dot" for r in RATE_SIGNALS]
            if signal not in rates or self.config.derivative != "slope6":
                raise KeyError(signal)
            col = ACCEL_COL0 + rates.index(signal)
        return self._spectra[1:, col].copy()

    def update(self, t: float, signals: np.ndarray) -> bool:
        """Add one raw sample through the front end (``gcs.estimator.preprocess``);
        False if it was rejected."""
        aligned = self._front.update(t, signals)
        if aligned is not None:
            self._transform(aligned.t, aligned.signals,
                            aligned.accel if self._layout.slope6 else self._no_accel)
        return self._front.accepted

    def add_aligned(self, aligned: AlignedSample) -> None:
        """Add a sample already through the front end (slope6 only): several estimators
        fed from one ``Preprocessor`` (one per axis, restarted separately after a
        change) share its work instead of repeating it."""
        self._transform(aligned.t, aligned.signals, aligned.accel)

    def _transform(self, tau: float, signals: np.ndarray, accel: np.ndarray) -> None:
        if self._last_t is None:
            decay = 0.0
            self._first = np.concatenate((signals, accel))
            self._has_first = True
        else:
            decay = self._decay_base ** ((tau - self._last_t) / self._period)
        self._last_t = tau
        layout = self._layout
        kernel = layout.kernel
        # eq. 20: X_i(w) = d_i X_{i-1}(w) + x(i) exp(-j w t_i); K(v) likewise with d_i^2
        self._k.transform_step(self._spectra, self._kernel, layout.w_bins, kernel.a, kernel.b,
                               kernel.conj, tau, signals, accel, decay, self._phasor)

    def estimates(self) -> list[AxisEstimate]:
        t = self._last_t if self._last_t is not None else 0.0
        layout = self._layout
        kernel = layout.kernel
        config = self.config
        values, sigmas, status, condition, fit = self._out
        mask, fixed_values, fixed_sigmas = self._fixed_flat
        self._k.solve_direct(
            self._spectra, self._kernel, self._first, self._has_first, layout.w_bins,
            kernel.idx_d, kernel.conj_d, kernel.idx_s, kernel.idx_b, 0,
            self._bias_code, self._bounds_corrected, layout.slope6,
            config.required_samples, config.max_condition,
            layout.union_data_cols, layout.ax_n, layout.ax_pos, layout.ax_z, layout.par_off,
            mask, fixed_values, fixed_sigmas, values, sigmas, status, condition, fit,
        )
        out = []
        for i, axis in enumerate(self.model.axes):
            off, n = int(layout.par_off[i]), layout.n_params[i]
            code = int(status[i])
            if code == self._k.OK:
                self._held[i] = values[off : off + n].copy()
            out.append(AxisEstimate(
                axis=axis.axis, t=float(t), parameters=axis.parameters,
                values=self._held[i], sigmas=sigmas[off : off + n],
                status=self._k.STATUS_NAMES[code], condition=float(condition[i]),
                fit_error=float(fit[i]),
            ))
        return out


FtrHistory = EstimateHistory
"""The batch result (``gcs.estimator.model.EstimateHistory``)."""

BATCH_CHUNK = 16_384
"""Raw samples per compiled call of ``ftr_batch`` (progress is reported between; the
chunk's transformed samples are buffered, 1.5 MB)."""


class _BatchRun:
    """``ftr_batch``'s state between compiled chunks: settings, layout, the streaming
    front end's and the moments' state, and the history rows so far."""

    def __init__(self, model: RegressionModel, config: FtrConfig, publish_period_s: float,
                 prior: ModelParams | None, fit_from_t: float | None = None) -> None:
        k = _batch_kernels()
        self.k = k
        layout = _Layout(model, config)
        self.layout = layout
        order = np.argsort(layout.w_bins, kind="stable")
        self.w = np.ascontiguousarray(layout.w_bins[order])  # the batch's own bin order
        grid = _is_grid(self.w)
        self.kernel = _grid_kernel(layout.m) if grid else _general_kernel(self.w)
        ci = np.zeros(k.CI_SIZE, dtype=np.int64)
        ci[k.CI_SLOPE6] = int(layout.slope6)
        ci[k.CI_BIAS] = BIAS_CODES[config.bias]
        ci[k.CI_CORRECTED] = int(config.bounds == "corrected")
        ci[k.CI_GRID] = int(grid)
        cf = front_settings(config.actuator, config.max_gap_s, k)
        cf[k.CF_LAMBDA] = config.forgetting
        cf[k.CF_TS] = config.sample_period_s
        cf[k.CF_PERIOD] = publish_period_s
        cf[k.CF_MAX_COND] = config.max_condition
        cf[k.CF_REQUIRED] = config.required_samples
        if fit_from_t is not None:
            cf[k.CF_FIT_FROM] = fit_from_t
        self.ci, self.cf = ci, cf
        n_cols = layout.n_cols
        self.front = FrontState(k)
        self.fs, self.ist = self.front.fs, self.front.ist  # the pipeline's slots too
        self.ref = np.zeros(n_cols - 1)
        # spectra (real, imaginary; a row per column, w = 0 then the bins), noise kernel
        # (real, imaginary), and the moments Gamma, T, Re X^H diag(jw) X, Re X^H
        # diag(w^2) X, R (kernels.MOM_*)
        self.X2 = np.zeros((2, n_cols, layout.m + 1))
        self.K2 = np.zeros((2, self.kernel.size))
        self.mom = np.zeros((k.MOM_PLANES, n_cols, n_cols))
        ker = self.kernel
        self.klay = np.ascontiguousarray(np.stack([ker.a, ker.b, ker.conj.astype(np.int64)]))
        kidx = np.zeros((4, layout.m, layout.m), dtype=np.int64)
        kidx[0], kidx[1], kidx[2] = ker.idx_d, ker.conj_d, ker.idx_s
        kidx[3, 0] = ker.idx_b
        self.kidx = kidx
        # per axis: parameters, output rate, parameter offset, regressor columns of y
        axl = np.zeros((len(model.axes), 3 + layout.ax_reg.shape[1]), dtype=np.int64)
        axl[:, 0], axl[:, 1], axl[:, 2], axl[:, 3:] = (layout.ax_n, layout.ax_out,
                                                      layout.par_off, layout.ax_reg)
        self.axl = axl
        # the transformed samples of one chunk
        self.buf = (np.empty(BATCH_CHUNK), np.empty((BATCH_CHUNK, n_cols)),
                    np.empty(BATCH_CHUNK), np.empty(BATCH_CHUNK, dtype=np.int64),
                    np.empty(BATCH_CHUNK, dtype=np.int64))
        self.held = np.concatenate(_prior_values(model, prior))
        self.n_par = self.held.size
        self.n_axes = len(model.axes)

    def allocate(self, rows: int) -> None:
        """The history's arrays, ``rows`` at most, written in place chunk by chunk, the
        statuses as codes (the history's strings are made once, at the end); grid
        indices are per chunk."""
        self.out = (np.empty(rows), np.empty(rows, dtype=np.int64),
                    np.empty((rows, self.n_par)), np.empty((rows, self.n_par)),
                    np.empty((rows, self.n_axes), dtype=np.int64),
                    np.empty((rows, self.n_axes)), np.empty((rows, self.n_axes)))
        self.chunk_k = np.empty(BATCH_CHUNK, dtype=np.int64)
        self.written = 0
        self.last_row_k = -1

    def run(self, t: np.ndarray, signals: np.ndarray, i0: int, i1: int) -> None:
        k = self.k
        i = i0
        while i < i1:
            w = self.written
            out_t, out_raw, out_val, out_sig, out_status, out_cond, out_fit = (
                a[w:] for a in self.out)
            n, i = k.batch_run(
                t, signals, i, i1, self.ci, self.cf, self.w, self.klay, self.kidx, self.axl,
                *self.front.arrays(), self.ref, self.X2, self.K2, self.mom, self.held,
                *self.buf, out_t, out_raw, self.chunk_k, out_val, out_sig, out_status,
                out_cond, out_fit,
            )
            if n:
                self.last_row_k = int(self.chunk_k[n - 1])
            self.written += n
            if i < i1:
                self.front.grow_history()

    def absorb(self, later: _BatchRun, first_row: int, lead_accepted: int,
               lead_rejected: int) -> None:
        """Append the rows of a later segment (``ftr_batch``'s split) from its own first
        row on, as if this run had gone on through it: its first rows of an axis not yet
        trusted there hold this run's last trusted values (as one run would have), and
        its end state (held values, counters, last sample) becomes this run's."""
        k = self.k
        count = later.written - first_row
        w = self.written
        if w + count > self.out[0].size:
            raise RuntimeError("the joined history exceeds its allocation")
        for mine, theirs in zip(self.out, later.out, strict=True):
            mine[w : w + count] = theirs[first_row : later.written]
        values, status = self.out[2], self.out[4]
        for a, off in enumerate(self.layout.par_off):
            cols = slice(off, off + self.layout.n_params[a])
            trusted = np.flatnonzero(status[w : w + count, a] == k.OK)
            untrusted_to = int(trusted[0]) if trusted.size else count
            values[w : w + untrusted_to, cols] = self.held[cols]
            if trusted.size:
                self.held[cols] = later.held[cols]
        self.written = w + count
        if count:
            self.last_row_k = later.last_row_k
        self.fs[k.FS_LAST_TAU] = later.fs[k.FS_LAST_TAU]
        self.ist[k.IS_ACCEPTED] += int(later.ist[k.IS_ACCEPTED]) - lead_accepted
        self.ist[k.IS_REJECTED] += int(later.ist[k.IS_REJECTED]) - lead_rejected

    def history(self) -> FtrHistory:
        k = self.k
        model = self.layout.model
        accepted, rejected = int(self.ist[k.IS_ACCEPTED]), int(self.ist[k.IS_REJECTED])
        t, raw, values, sigmas, codes, cond, fit = self.out
        n = self.written
        # The grid runs to the last transformed sample: a grid time past it (within the
        # 1e-12 s tolerance; only the last row can be one) publishes nothing.
        if n and self.last_row_k > np.floor(
            (self.fs[k.FS_LAST_TAU] - self.fs[k.FS_TAU0]) / self.cf[k.CF_PERIOD]
        ):
            n -= 1
        if n == 0:
            empty = [np.zeros((0, len(a.parameters))) for a in model.axes]
            z = [np.zeros(0)] * len(model.axes)
            return FtrHistory(model, np.zeros(0), np.zeros(0, int), empty, empty,
                              [np.zeros(0, dtype="<U10")] * len(model.axes), z, z,
                              accepted, rejected)
        names = np.array(k.STATUS_NAMES, dtype="<U10")
        values_axes, sigmas_axes, status_axes, cond_axes, fit_axes = [], [], [], [], []
        for i, off in enumerate(self.layout.par_off):
            cols = slice(off, off + self.layout.n_params[i])
            values_axes.append(values[:n, cols])
            sigmas_axes.append(sigmas[:n, cols])
            status_axes.append(names[codes[:n, i]])
            cond_axes.append(cond[:n, i])
            fit_axes.append(fit[:n, i])
        return FtrHistory(
            model=model, t=t[:n], raw_index=raw[:n], values=values_axes,
            sigmas=sigmas_axes, status=status_axes, condition=cond_axes,
            fit_error=fit_axes, accepted_samples=accepted, rejected_samples=rejected,
        )


def _finite_span(t: np.ndarray) -> float:
    """max - min of the finite times, in chunks (no temporary as long as the record)."""
    lo, hi = np.inf, -np.inf
    for i0 in range(0, t.size, BATCH_CHUNK):
        chunk = t[i0 : i0 + BATCH_CHUNK]
        chunk = chunk[np.isfinite(chunk)]
        if chunk.size:
            lo, hi = min(lo, float(chunk.min())), max(hi, float(chunk.max()))
    return hi - lo if hi >= lo else 0.0


SEGMENT_FORGOTTEN = 1e-16
"""A segment of a split record starts early enough that what it did not see (the
record before it) weighs at most this in its state when its own rows begin: a double's
rounding (the joined history of an hour differs from the unsplit one by 1e-13 in the
values and 1e-11 in the bounds, relative; measured)."""
SEGMENT_MIN_SAMPLES = BATCH_CHUNK
"""Records shorter than this are not split."""
LEAD_PERIOD_S = 1e12
"""A segment's lead publishes at its first sample only (the next grid time is never
reached)."""
LEAD_COST = 0.5
"""A lead sample's cost against one of a segment's own: the transform and the moments,
no solves (measured: the solves at 50 Hz are half of the work)."""


def segment_lead_s(config: FtrConfig) -> float:
    """Seconds a segment runs before its own rows begin, so that its state equals the
    whole record's to ``SEGMENT_FORGOTTEN``: the spectra's decay over a time tau is
    ``lam ** (tau / T_s)`` (eq. 20, whatever the jitter and the gaps), and the front end
    needs ``front_lead_s`` (inf without forgetting: never split)."""
    if not config.forgetting < 1.0:
        return math.inf
    forgotten = math.log(SEGMENT_FORGOTTEN)
    decay_s = config.sample_period_s * forgotten / math.log(config.forgetting)
    return decay_s + front_lead_s(config)


def front_lead_s(config: FtrConfig) -> float:
    """Seconds of record after which the front end's state equals the whole record's
    to ``SEGMENT_FORGOTTEN``: the actuator's lag decays as exp(-t / lag), its delay and
    settling are exact after their time, and the six-point slope after six samples."""
    actuator = config.actuator
    actuator_s = (-math.log(SEGMENT_FORGOTTEN) * actuator.lag_s + actuator.delay_s
                  + actuator.settling_time_s)
    return actuator_s + 6 * config.sample_period_s


def _segment_plan(t: np.ndarray, config: FtrConfig, segments: int) -> list[tuple[int, int, int]]:
    """(start, own rows from, end) raw indices of each segment, equal work each: one
    segment if the record is short, without forgetting, or shorter than the leads. The
    lead is found on the times where they increase throughout (a log reader's), else
    estimated in samples with a margin; either way checked on the run's own times."""
    n = t.size
    lead_s = segment_lead_s(config)
    if segments <= 1 or n < SEGMENT_MIN_SAMPLES or not math.isfinite(lead_s):
        return [(0, 0, n)]
    step = max(1, n // 4096)
    dt = np.diff(t[::step]) / step
    dt = dt[np.isfinite(dt) & (dt > 0)]
    if not dt.size:
        return [(0, 0, n)]
    increasing = bool(np.isfinite(t[0]) and np.all(t[1:] > t[:-1]))
    margin = 1.01 if increasing else 1.25  # room for jitter and drops, in samples
    lead = int(math.ceil(margin * lead_s / float(np.median(dt)))) + 16
    for count in range(segments, 1, -1):
        # equal cost: the first segment's own rows, each other's own plus its lead
        cost = (n + (count - 1) * LEAD_COST * lead) / count
        own = int(cost - LEAD_COST * lead)
        if own < lead:  # each segment keeps at least as much as it leads in
            continue
        bounds = [0] + [int(cost) + j * own for j in range(count - 1)] + [n]
        plan = [(0, 0, bounds[1])]
        for b0, b1 in zip(bounds[1:], bounds[2:], strict=False):
            start = b0 - lead
            if increasing:  # just long enough, on the real times
                start = int(np.searchsorted(t, t[b0] - margin * lead_s)) - 8
            plan.append((max(0, start), b0, b1))
        return plan
    return [(0, 0, n)]


def ftr_batch(
    model: RegressionModel,
    config: FtrConfig,
    t: np.ndarray,
    signals: np.ndarray,
    publish_period_s: float = 0.02,
    prior: ModelParams | None = None,
    progress=None,
    segments: int = 1,
    submit=None,
    fit_from_t: float | None = None,
) -> FtrHistory:
    """FTR over a whole record; the same numbers as ``FourierRegression``.

    ``fit_from_t``: the fit takes the aligned samples from this time on while the front
    end runs from before it, as in a live ``ChangeDetectingEstimator`` whose fit started
    afresh there (the excitation started); the record is entered ``front_lead_s``
    before it, where the front end's state is already the live one's.

    Estimates are published after the first processed sample at or beyond each
    multiple of ``publish_period_s`` from the first one (50 Hz by default, the
    paper's rate). ``progress(done, total)`` (raw samples) is called between chunks
    if given, always from the calling thread. Memory beyond the returned history does
    not grow with the record: the record streams through the compiled pipeline in
    chunks (section 5 of the module doc).

    ``segments`` > 1 splits a long record into that many segments of equal work, each
    started ``segment_lead_s`` early on a state of its own (the forgetting makes the
    record before it weigh less than ``SEGMENT_FORGOTTEN``), the publish grid and the
    data shift those of the whole record; the rows are joined and the held values
    carried across the joins, so the history is the unsplit one's to rounding.
    ``submit(fn)`` starts ``fn()`` elsewhere and returns an object whose ``result()``
    waits for it (a ``concurrent.futures`` executor's ``submit``: the compiled kernel
    releases the GIL, so threads run the segments in parallel); without it the
    segments run in turn. A record whose real times leave a segment's lead too short
    (a gap where the lead should be) is run unsplit.
    """
    t = np.ascontiguousarray(t, dtype=float)
    signals = np.ascontiguousarray(signals, dtype=float)
    if signals.ndim != 2 or signals.shape != (t.size, N_SIGNALS):
        raise ValueError(f"signals must be (N, {N_SIGNALS}) matching t")
    if not publish_period_s > 0:
        raise ValueError("publish_period_s must be positive")
    period = float(publish_period_s)
    if fit_from_t is not None:
        enter = int(np.searchsorted(t, fit_from_t - front_lead_s(config)))
        if enter > 0 and np.all(np.diff(t[:enter + 1]) > 0):  # (in order up to there)
            history = _ftr_run(model, config, t[enter:], signals[enter:], period, prior,
                               progress, segments, submit, fit_from_t)
            return dataclasses.replace(history, raw_index=history.raw_index + enter)
    return _ftr_run(model, config, t, signals, period, prior, progress, segments, submit,
                    fit_from_t)


def _ftr_run(model, config, t, signals, period, prior, progress, segments, submit,
             fit_from_t) -> FtrHistory:
    """``ftr_batch`` once its arguments are checked."""
    n = t.size
    plan = _segment_plan(t, config, segments)
    if len(plan) > 1:
        joined = _run_segments(model, config, t, signals, period, prior, progress, plan,
                               submit, fit_from_t)
        if joined is not None:
            return joined
    run = _BatchRun(model, config, period, prior, fit_from_t)
    # At most one row per publish period of the record's span (and per sample).
    run.allocate(int(min(n, _finite_span(t) / period + 2)))
    for i0 in range(0, n, BATCH_CHUNK):
        i1 = min(n, i0 + BATCH_CHUNK)
        run.run(t, signals, i0, i1)
        if progress is not None:
            progress(i1, n)
    return run.history()


def _run_segments(model, config, t, signals, period, prior, progress, plan, submit,
                  fit_from_t=None):
    """``ftr_batch`` split as ``plan`` says; None if a segment's lead proved too short
    on the record's real times (then the caller runs it unsplit)."""
    n = t.size
    first = _BatchRun(model, config, period, prior, fit_from_t)
    first.allocate(int(min(n, _finite_span(t) / period + 2)))
    k = first.k
    # The first segment runs until it has transformed a sample: the publish grid and the
    # data shift start there, and every segment uses them.
    own_end = plan[1][1]
    i, step = 0, 64  # a few samples at a time, so the others start at once
    while i < own_end and first.ist[k.IS_TRANSFORMED] == 0:
        i1 = min(own_end, i + step)
        first.run(t, signals, i, i1)
        i, step = i1, min(2 * step, BATCH_CHUNK)
    if first.ist[k.IS_TRANSFORMED] == 0:
        return None
    total = sum(end - start for start, _, end in plan)
    done = [i] + [0] * (len(plan) - 1)
    abandoned = []  # set when this call leaves early: the other segments stop too
    lead_s = segment_lead_s(config)

    def run_segment(j: int):
        start, own, end = plan[j]
        # The lead publishes once, at its first sample (where it starts, for the check
        # below); its state is what it is for, not its solves.
        seg = _BatchRun(model, config, LEAD_PERIOD_S, prior, fit_from_t)
        seg.allocate(int(min(end - start, _finite_span(t[own:end]) / period + 3)))
        seg.fs[k.FS_LAST_RAW_T] = latest_accepted_before(t, signals, start)
        seg.fs[k.FS_TAU0] = first.fs[k.FS_TAU0]
        seg.fs[k.FS_LAST_TAU] = -np.inf  # its first sample starts from zero state
        seg.ref[:] = first.ref
        seg.ist[k.IS_TRANSFORMED] = 1
        seg.ist[k.IS_PUBLISH_K] = 0
        lead_rows = lead_accepted = lead_rejected = 0
        lead_span = 0.0
        i0 = start
        while i0 < end and not abandoned:
            i1 = min(end, i0 + BATCH_CHUNK)
            if i0 < own < i1:
                i1 = own  # a call ends where the segment's own rows begin
            seg.run(t, signals, i0, i1)
            if i1 == own:
                lead_rows = seg.written
                lead_accepted = int(seg.ist[k.IS_ACCEPTED])
                lead_rejected = int(seg.ist[k.IS_REJECTED])
                last_tau = float(seg.fs[k.FS_LAST_TAU])
                if lead_rows:
                    lead_span = last_tau - float(seg.out[0][0])
                # the record's publish grid from here: its first slot after the last
                # sample, as one run would be waiting for it
                seg.cf[k.CF_PERIOD] = period
                tau0 = float(seg.fs[k.FS_TAU0])
                slot = max(0, int((last_tau - tau0) / period) - 1)
                while tau0 + period * slot - 1e-12 <= last_tau:
                    slot += 1
                seg.ist[k.IS_PUBLISH_K] = slot
            done[j] = i1 - start
            i0 = i1
        return seg, lead_rows, lead_accepted, lead_rejected, lead_span

    pending = [submit(lambda j=j: run_segment(j)) if submit else None
               for j in range(1, len(plan))]
    report = progress if progress is not None else (lambda done_, total_: None)
    try:
        while i < own_end:
            i1 = min(own_end, i + BATCH_CHUNK)
            first.run(t, signals, i, i1)
            i = done[0] = i1
            report(int(n * sum(done) / total), n)
        for j, job in enumerate(pending, start=1):
            seg, lead_rows, lead_accepted, lead_rejected, lead_span = (
                job.result() if job is not None else run_segment(j))
            if not lead_span >= lead_s:
                return None
            first.absorb(seg, lead_rows, lead_accepted, lead_rejected)
            report(int(n * sum(done) / total), n)
    finally:
        abandoned.append(True)
    return first.history()


def _exercise_excitation(t: np.ndarray, signals: np.ndarray) -> None:
    """The excitation's per-sample kernels (``gcs.estimator.kernels``): the monitor's
    step, and the multisine at an instant with its arrays read-only (as designs are
    handed out) or writable (a design's pickled copy, as from the worker process), with
    and without a scale."""
    import pickle

    from gcs.estimator.instrument import ExcitationMonitor
    from gcs.estimator.multisine import MultisineDesign

    monitor = ExcitationMonitor((0.5, 1.0, 1.5), 0.999, 0.01)
    for ti, si in zip(t, signals, strict=True):
        monitor.add(ti, si[3:], si[3:] - 1500.0)
    monitor.add(t[-1] + 0.01, signals[-1, 3:], None)
    design = MultisineDesign(
        period_s=2.0, f_min_hz=0.5, f_max_hz=1.0, sample_period_s=0.01,
        amplitudes=np.ones(2), harmonics=(np.array([1]), np.array([2])),
        phases_rad=(np.zeros(1), np.zeros(1)), component_amplitudes=(np.ones(1), np.ones(1)),
        rpf=np.ones(2))
    scale = np.ones(2)
    for each in (design, pickle.loads(pickle.dumps(design))):
        for writeable in (True, False):
            scale.flags.writeable = writeable
            each.at(0.3, scale)


def compile_kernels() -> None:
    """Compile (or load from the disk cache) every kernel both paths use, on a tiny
    synthetic record: the first real call then starts at once (``make`` runs this at
    install; compiling from scratch takes about a minute)."""
    from gcs.estimator.model import plus_model

    t = np.arange(0.0, 1.5, 0.01)
    signals = np.column_stack([0.1 * np.sin(3 * t), 0.05 * np.cos(2 * t), 0 * t,
                               *(1500 + 20 * np.sin((k + 2) * t) for k in range(4))])
    model = plus_model()
    actuator = Actuator(delay_s=0.005, lag_s=0.03)
    config = FtrConfig(frequencies_hz=(0.5, 1.0, 1.5), actuator=actuator)
    live = FourierRegression(model, config)
    for ti, si in zip(t, signals, strict=True):
        live.update(ti, si)
    live.estimates()
    _exercise_excitation(t, signals)
    with batch_kernel("jit"):  # cached too: it runs where no kernel was built ahead
        _exercise_batch()
        for writeable in (True, False):  # read-only is a type of its own (the readers')
            t.flags.writeable = signals.flags.writeable = writeable
            ftr_batch(model, config, t, signals)
    from gcs.estimator import ahead

    ahead.build()
