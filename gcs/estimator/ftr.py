"""Recursive Fourier Transform Regression (FTR) with honest error bounds.

Method (Alabsi & Fields, eqs. 19-25; Morelli, "Real-Time Parameter Estimation in the
Frequency Domain", JGCD 23(5), 2000; Klein & Morelli, "Aircraft System
Identification", ch. 7; NASA SIDPAC ``rtpid``/``lesq``):

Each axis obeys the regression ``z(t) = x(t)^T gamma + D + e(t)`` (eqs. 4-6), with z the
angular acceleration, x the regressors (rate, motor commands) and D a bias.

1. Recursive Fourier transform with exponential forgetting on the samples' real
   timestamps t_i (eq. 20)::

       X_i(w) = d_i * X_{i-1}(w) + x(i) * exp(-j*w*t_i),   d_i = lam ** ((t_i - t_{i-1}) / T_s)

   The paper writes ``exp(-j*w*i*dt)`` and a fixed lam per sample; with dropped and
   jittered packets (the paper lost 2 % of its data) that puts samples at the wrong
   phase and forgets by packet count, not by time. Here the phase uses the real time
   and the decay the real elapsed time, so lam keeps its meaning per nominal sample
   period T_s.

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

Two paths compute the same numbers: ``FourierRegression`` (per sample, live) and
``ftr_batch`` (vectorized, replay); tests hold them together to 1e-9.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.estimator.actuator import ActuatorModel, actuator_batch, check_actuator, settled_mask
from gcs.estimator.derivative import N_SIGNALS, AlignedSample, Slope6, slope6_batch
from gcs.estimator.model import (
    ESTIMATE_STATUSES,
    MAX_RATE_RAD_S,
    OK,
    PWM_RANGE_US,
    RATE_SIGNALS,
    SIGNAL_INDEX,
    UNEXCITED,
    WARMING_UP,
    AxisEstimate,
    EstimateHistory,
    ModelParams,
    RegressionModel,
    latest_estimates,
)

DERIVATIVES = ("slope6", "jw")
BIAS_MODES = ("window_mean", "first_sample", "none")
BOUNDS = ("corrected", "eq25")



def default_bins_hz() -> tuple[float, ...]:
    """SIDPAC's default estimation bins, 0.1:0.04:1.5 Hz (36 bins)."""
    return tuple(np.round(np.arange(0.1, 1.5 + 1e-9, 0.04), 6).tolist())


@dataclass(frozen=True)
class FtrConfig:
    """Settings of one FTR estimator.

    frequencies_hz:  estimation bins (by default the excitation's harmonics, else
                     0.1-1.5 Hz in 0.04 Hz steps).
    forgetting:      lam of eq. 20, per nominal sample period ``sample_period_s``
                     (1.0: no forgetting, SIDPAC's batch-equivalent recursion).
    derivative:      ``"slope6"`` (eq. 19, aligned) or ``"jw"`` (Z = jw X_rate, SIDPAC
                     ``rtpid``; accurate for long records, i.e. little forgetting, since
                     it drops the window's boundary terms).
    bias:            see the module docstring.
    bounds:          ``"corrected"`` or ``"eq25"``.
    max_condition:   above this condition number the axis is reported ``unexcited``.
    min_samples:     effective (forgetting-weighted) sample count before trusting a fit.
    max_gap_s:       a gap longer than this restarts the slope window.
    input_delay_s:   known pure delay from a reported motor command to its effect
                     (half a control period for a zero-order hold, plus any latency).
    input_lag_s:     known first-order time constant of the motors (about 30 ms).
                     The motor columns go through ``exp(-s*delay) / (1 + s*lag)`` in the
                     time domain before the slope stage (``gcs.estimator.actuator``),
                     so B keeps its meaning as the steady-state effectiveness, the
                     actuator's phase lag is not mistaken for damping, and the
                     equation holds for content outside the bins too.
    """

    frequencies_hz: tuple[float, ...] = field(default_factory=default_bins_hz)
    forgetting: float = 0.999
    sample_period_s: float = 0.01
    derivative: str = "slope6"
    bias: str = "window_mean"
    bounds: str = "corrected"
    max_condition: float = 1e3
    min_samples: float = 25.0
    max_gap_s: float = 0.1
    input_delay_s: float = 0.0
    input_lag_s: float = 0.0

    def __post_init__(self) -> None:
        bins = tuple(float(f) for f in self.frequencies_hz)
        object.__setattr__(self, "frequencies_hz", bins)
        if not bins or any(not (f > 0 and np.isfinite(f)) for f in bins):
            raise ValueError("frequency bins must be positive and finite (0 Hz is the bias)")
        if len(set(bins)) != len(bins):
            raise ValueError("frequency bins must be distinct")
        if not 0.5 < self.forgetting <= 1.0:
            raise ValueError(f"forgetting factor must be in (0.5, 1], got {self.forgetting}")
        if not self.sample_period_s > 0:
            raise ValueError("sample_period_s must be positive")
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
        check_actuator(self.input_delay_s, self.input_lag_s)

    @property
    def required_samples(self) -> float:
        """Effective samples before a fit is trusted: ``min_samples``, or half of what
        the window holds in steady state (1 / (1 - lam)) if that is less."""
        if self.forgetting >= 1.0:
            return self.min_samples
        return min(self.min_samples, 0.5 / (1.0 - self.forgetting))

    @property
    def forgetting_time_s(self) -> float:
        """Time constant of the data window (inf without forgetting)."""
        if self.forgetting >= 1.0:
            return float("inf")
        return -self.sample_period_s / float(np.log(self.forgetting))


def sidpac_config(frequencies_hz: tuple[float, ...] | None = None, **overrides) -> FtrConfig:
    """SIDPAC-compatible settings: no forgetting, jw derivative, first-sample bias
    removal, 0.1:0.04:1.5 Hz bins and eq. 25 bounds, so results can be checked against
    NASA's reference toolbox (``rtpid`` + ``lesq``)."""
    settings = dict(
        frequencies_hz=frequencies_hz or default_bins_hz(),
        forgetting=1.0,
        derivative="jw",
        bias="first_sample",
        bounds="eq25",
    )
    settings.update(overrides)
    return FtrConfig(**settings)


def sample_is_usable(t: float, signals: np.ndarray, last_t: float) -> bool:
    """Finite, in physical range, and later than the last accepted sample."""
    if not (np.isfinite(t) and t > last_t and np.all(np.isfinite(signals))):
        return False
    if np.any(np.abs(signals[:3]) > MAX_RATE_RAD_S):
        return False
    motors = signals[3:]
    return bool(np.all((motors >= PWM_RANGE_US[0]) & (motors <= PWM_RANGE_US[1])))


def usable_mask(t: np.ndarray, signals: np.ndarray) -> np.ndarray:
    """Vectorized ``sample_is_usable``: the samples the streaming path would accept."""
    finite = np.isfinite(t) & np.all(np.isfinite(signals), axis=1)
    with np.errstate(invalid="ignore"):
        in_range = np.all(np.abs(signals[:, :3]) <= MAX_RATE_RAD_S, axis=1) & np.all(
            (signals[:, 3:] >= PWM_RANGE_US[0]) & (signals[:, 3:] <= PWM_RANGE_US[1]), axis=1
        )
    ok = finite & in_range
    # Monotonic screening is sequential: accept a sample only if later than the
    # latest accepted one.
    keep = np.zeros(len(t), dtype=bool)
    last = -np.inf
    for i in np.nonzero(ok)[0]:
        if t[i] > last:
            keep[i] = True
            last = t[i]
    return keep


# ---------------------------------------------------------------------------------------
# The spectral layout shared by both paths.
#
# Columns of the transformed sample vector y: [1, p, q, r, u1..u4, (p_dot, q_dot, r_dot)]
# (the accelerations only with the slope6 derivative). Rows: w = 0 and the M bins.
# ---------------------------------------------------------------------------------------
ONE = 0
SIGNAL_COL = {name: 1 + i for name, i in SIGNAL_INDEX.items()}
ACCEL_COL0 = 1 + N_SIGNALS


class _Layout:
    """Frequencies, kernel frequencies and column maps for a model + config."""

    def __init__(self, model: RegressionModel, config: FtrConfig) -> None:
        self.model = model
        self.config = config
        self.w = 2 * np.pi * np.array((0.0, *config.frequencies_hz))  # (M+1,)
        self.m = len(config.frequencies_hz)
        self.n_cols = ACCEL_COL0 + (len(RATE_SIGNALS) if config.derivative == "slope6" else 0)
        wb = self.w[1:]
        # Kernel frequencies K(v): v in {w_a - w_b, w_a + w_b, w_a, 0}, stored for v >= 0
        # (K(-v) = conj K(v), the weights being real).
        diffs = wb[:, None] - wb[None, :]
        sums = wb[:, None] + wb[None, :]
        candidates = np.concatenate([np.abs(diffs).ravel(), sums.ravel(), wb, [0.0]])
        keys = np.round(candidates, 9)
        self.kernel_w, inverse = np.unique(keys, return_inverse=True)
        mm = self.m * self.m
        k_diff = inverse[:mm].reshape(self.m, self.m)
        # index into [K(v), conj K(v)]: negative differences take the conjugate
        self.k_diff_full = np.where(diffs < 0, k_diff + self.kernel_w.size, k_diff)
        self.k_sum = inverse[mm : 2 * mm].reshape(self.m, self.m)
        self.k_bin = inverse[2 * mm : 2 * mm + self.m]
        self.k_zero = int(inverse[-1])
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


@dataclass(frozen=True)
class _Solution:
    """Per-axis fits at K instants (leading dimension K)."""

    values: list[np.ndarray]  # per axis (K, s)
    sigmas: list[np.ndarray]  # per axis (K, s), inf where unknown
    condition: list[np.ndarray]  # per axis (K,)
    fit_error: list[np.ndarray]  # per axis (K,)
    status: list[np.ndarray]  # per axis (K,) int codes into STATUS_CODES


STATUS_CODES = ESTIMATE_STATUSES
_WARMING, _UNEXCITED, _OK = WARMING_UP, UNEXCITED, OK


def _debiased(layout: _Layout, spectra: np.ndarray, first: np.ndarray | None) -> np.ndarray:
    """Bin transforms with the bias removed: (K, M, C-1), columns without ONE."""
    bins = spectra[:, 1:, :]
    mode = layout.config.bias
    if mode == "none":
        return bins[:, :, 1:]
    if mode == "first_sample":
        offset = np.zeros((spectra.shape[0], layout.n_cols - 1)) if first is None else first
        return bins[:, :, 1:] - bins[:, :, ONE : ONE + 1] * offset[:, None, :]
    # window_mean: X~(w) = X(w) - One(w) * X(0) / One(0)
    weight = spectra[:, 0, ONE].real
    mean = spectra[:, 0, 1:].real / np.where(weight > 0, weight, 1.0)[:, None]
    return bins[:, :, 1:] - bins[:, :, ONE : ONE + 1] * mean[:, None, :]


class _NoiseProjection:
    """The corrected bounds' ingredients at K instants.

    With P = E[E E^H]/sigma^2 and Q = E[E E^T]/sigma^2 over the bins (module doc), the
    sandwich needs ``X^H P X`` and ``X^H Q conj(X)`` for each axis's X and
    ``tr(Omega) = tr(P)``. The mean removal makes them ``P~ = P - k g^H - g k^H +
    k0 g g^H`` (and likewise Q~ with transposes), g_a = One(w_a)/One(0), k_a = K(w_a),
    k0 = K(0); those rank-one terms are applied after projecting onto X, so no M x M
    correction is ever formed, and P X, Q conj(X) are computed once for the columns of
    all axes together.
    """

    def __init__(self, layout: _Layout, spectra: np.ndarray, kernel: np.ndarray,
                 columns: np.ndarray) -> None:
        full = np.concatenate([kernel, np.conj(kernel)], axis=1)  # K(v), then K(-v)
        P = full[:, layout.k_diff_full]
        Q = kernel[:, layout.k_sum]
        self.PX = P @ columns
        self.QX = Q @ np.conj(columns)
        self.trace = layout.m * kernel[:, layout.k_zero].real
        self.mean_removed = layout.config.bias == "window_mean"
        if self.mean_removed:
            weight = spectra[:, 0, ONE].real
            self.g = spectra[:, 1:, ONE] / np.where(weight > 0, weight, 1.0)[:, None]
            self.k = kernel[:, layout.k_bin]
            self.k0 = kernel[:, layout.k_zero].real
            self.trace = (self.trace
                          - 2 * np.einsum("ka,ka->k", self.k, np.conj(self.g)).real
                          + self.k0 * np.einsum("ka,ka->k", self.g, np.conj(self.g)).real)

    def middle(self, X: np.ndarray, select: list[int]) -> np.ndarray:
        """M = 1/2 Re(X^H P~ X + X^H Q~ conj(X)) for the columns ``select``: (K, s, s)."""
        XH = np.conj(np.swapaxes(X, 1, 2))
        xpx = XH @ self.PX[:, :, select]
        xqx = XH @ self.QX[:, :, select]
        if self.mean_removed:
            h = XH @ self.g[:, :, None]  # X^H g      (K, s, 1)
            kx = XH @ self.k[:, :, None]  # X^H k
            h_row = np.swapaxes(h, 1, 2)
            kx_row = np.swapaxes(kx, 1, 2)
            k0 = self.k0[:, None, None]
            xpx = xpx - kx @ np.conj(h_row) - h @ np.conj(kx_row) + k0 * (h @ np.conj(h_row))
            xqx = xqx - kx @ h_row - h @ kx_row + k0 * (h @ h_row)
        return 0.5 * (xpx + xqx).real


def _solve(
    layout: _Layout,
    spectra: np.ndarray,
    kernel: np.ndarray,
    first: np.ndarray | None,
    fixed: list[dict[int, tuple[float, float]]] | None = None,
) -> _Solution:
    """Eqs. 24-25 (and the corrected bounds) at K instants at once.

    ``fixed[axis]`` maps a parameter's index to a known (value, sigma): that term is
    moved to the output side (``Z - X_j * value``) and not estimated.
    """
    config = layout.config
    k = spectra.shape[0]
    data = _debiased(layout, spectra, first)  # (K, M, C-1)
    n_eff = spectra[:, 0, ONE].real
    columns = data[:, :, layout.columns - 1]  # (K, M, c)
    need_kernel = config.bounds == "corrected"
    if need_kernel:
        noise = _NoiseProjection(layout, spectra, kernel, columns)
    values, sigmas, conds, fits, statuses = [], [], [], [], []
    for axis_index, (positions, out) in enumerate(
        zip(layout.axis_positions, layout.axis_output, strict=True)
    ):
        s_all = len(positions)
        X = columns[:, :, positions]  # (K, M, s)
        if config.derivative == "slope6":
            Z = data[:, :, ACCEL_COL0 + out - 1]
        else:
            Z = 1j * layout.w[None, 1:] * data[:, :, SIGNAL_COL[RATE_SIGNALS[out]] - 1]
        known = fixed[axis_index] if fixed else {}
        free = [j for j in range(s_all) if j not in known]
        free_positions = [positions[j] for j in free]
        if known:
            idx = list(known)
            Z = Z - X[:, :, idx] @ np.array([known[j][0] for j in idx])
            X = X[:, :, free]
        s = len(free)
        XH = np.conj(np.swapaxes(X, 1, 2))
        A = (XH @ X).real  # Re(X^H X)         (K, s, s)
        b = np.einsum("ksm,km->ks", XH, Z).real  # Re(X^H Z)

        # Column normalization: the condition number then measures collinearity, not units.
        diag = np.einsum("kii->ki", A)
        scale_ok = np.all(diag > 1e-300, axis=1) & np.all(np.isfinite(diag), axis=1)
        inv_norm = 1.0 / np.sqrt(np.where(scale_ok[:, None], diag, 1.0))
        An = A * inv_norm[:, :, None] * inv_norm[:, None, :]
        eig = np.linalg.eigvalsh(An)
        with np.errstate(divide="ignore", invalid="ignore"):
            cond = np.where(eig[:, 0] > 0, eig[:, -1] / eig[:, 0], np.inf)
        cond = np.where(scale_ok, cond, np.inf)
        solvable = np.isfinite(cond) & (cond < 1e12)

        An_safe = np.where(solvable[:, None, None], An, np.eye(s))
        An_inv = np.linalg.inv(An_safe)
        A_inv = An_inv * inv_norm[:, :, None] * inv_norm[:, None, :]
        gamma = np.einsum("kij,kj->ki", A_inv, b)  # eq. 24
        resid = Z - np.einsum("kms,ks->km", X, gamma)
        rss = np.einsum("km,km->k", np.conj(resid), resid).real

        if need_kernel:
            Mmat = noise.middle(X, free_positions)  # 1/2 Re(X^H P X + X^H Q conj(X))
            dof = noise.trace - np.einsum("kij,kji->k", A_inv, Mmat)
            with np.errstate(divide="ignore", invalid="ignore"):
                sigma2 = np.where(dof > 0, rss / dof, np.inf)
                cov_diag = sigma2[:, None] * np.einsum("kij,kjl,kli->ki", A_inv, Mmat, A_inv)
        else:
            dof_eq25 = layout.m - s
            sigma2_eq25 = rss / dof_eq25 if dof_eq25 > 0 else np.full(k, np.inf)
            with np.errstate(invalid="ignore"):
                cov_diag = sigma2_eq25[:, None] * np.einsum("kii->ki", A_inv)
            # Time-domain RMS for display: independent-bin approximation of Omega.
            k0 = np.maximum(kernel[:, layout.k_zero].real, 1e-300)
            with np.errstate(divide="ignore", invalid="ignore"):
                sigma2 = rss / ((2 * layout.m - s) * k0 / 2)

        status = np.full(k, _OK)
        status[cond > config.max_condition] = _UNEXCITED
        status[~solvable] = _UNEXCITED
        status[(n_eff < config.required_samples) | (2 * layout.m <= s)] = _WARMING
        good = status == _OK
        finite_cov = np.all(np.isfinite(cov_diag) & (cov_diag >= 0), axis=1)
        with np.errstate(invalid="ignore"):
            sig = np.where((good & finite_cov)[:, None], np.sqrt(np.abs(cov_diag)), np.inf)
        gamma_all = np.zeros((k, s_all))
        sig_all = np.zeros((k, s_all))
        gamma_all[:, free] = np.where(np.isfinite(gamma), gamma, 0.0)
        sig_all[:, free] = sig
        for j, (value, sigma) in known.items():
            gamma_all[:, j] = value
            sig_all[:, j] = sigma
        values.append(gamma_all)
        sigmas.append(sig_all)
        conds.append(cond)
        fits.append(np.where(np.isfinite(sigma2), np.sqrt(np.abs(sigma2)), np.inf))
        statuses.append(status)
    return _Solution(values, sigmas, conds, fits, statuses)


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
        self._prior = prior
        self.reset()

    def reset(self, hold: list[np.ndarray] | None = None) -> None:
        """Forget all data. Until the new data tells, estimates fall back to the prior,
        or hold ``hold`` (one array of values per axis), e.g. the pre-change fit."""
        held = [np.array(v, dtype=float) for v in hold] if hold is not None else None
        layout = self._layout
        self._spectra = np.zeros((layout.w.size, layout.n_cols), dtype=complex)
        self._kernel = np.zeros(layout.kernel_w.size, dtype=complex)
        self._slope = Slope6(self.config.max_gap_s)
        self._actuator = ActuatorModel(self.config.input_delay_s, self.config.input_lag_s,
                                       self.config.max_gap_s)
        self._first: np.ndarray | None = None
        self._last_raw_t = -np.inf
        self._last_t: float | None = None
        self._held = held if held is not None else _prior_values(self.model, self._prior)
        self.accepted_samples = 0
        self.rejected_samples = 0
        self._fixed: list[dict[int, tuple[float, float]]] | None = None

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

    def release_parameters(self) -> None:
        self._fixed = None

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
        """Add one raw sample; False if it was rejected."""
        signals = np.asarray(signals, dtype=float)
        if signals.shape != (N_SIGNALS,) or not sample_is_usable(t, signals, self._last_raw_t):
            self.rejected_samples += 1
            return False
        self._last_raw_t = t
        self.accepted_samples += 1
        signals = self._actuator.update(t, signals)
        if not self._actuator.settled:
            return True  # accepted, but the motors' state is still a guess
        if self.config.derivative == "slope6":
            aligned = self._slope.update(t, signals)
            if aligned is not None:
                self.add_aligned(aligned)
            return True
        self._transform(t, np.concatenate(([1.0], signals)))
        return True

    def add_aligned(self, aligned: AlignedSample) -> None:
        """Add a sample already through the actuator model and the slope stage
        (slope6 only).

        Several estimators fed from one ``Slope6`` (one per axis, restarted separately
        after a change) then share the derivative work instead of repeating it.
        """
        self._transform(aligned.t, np.concatenate(([1.0], aligned.signals, aligned.accel)))

    def _transform(self, tau: float, y: np.ndarray) -> None:
        layout = self._layout
        if self._last_t is None:
            decay = 0.0
            self._first = y[1:].copy()
        else:
            decay = self.config.forgetting ** ((tau - self._last_t) / self.config.sample_period_s)
        self._last_t = tau
        # eq. 20: X_i(w) = d_i X_{i-1}(w) + x(i) exp(-j w t_i)
        phasor = np.exp(-1j * layout.w * tau)
        self._spectra *= decay
        self._spectra += phasor[:, None] * y[None, :]
        # K(v) = d_i^2 K(v) + exp(-j v t_i): the weights' own transform, for the bounds
        self._kernel *= decay * decay
        self._kernel += np.exp(-1j * layout.kernel_w * tau)

    def estimates(self) -> list[AxisEstimate]:
        t = self._last_t if self._last_t is not None else 0.0
        first = None if self._first is None else self._first[None, :]
        solution = _solve(
            self._layout, self._spectra[None], self._kernel[None], first, self._fixed
        )
        return latest_estimates(self.model, t, solution, self._held)


FtrHistory = EstimateHistory
"""The batch result (``gcs.estimator.model.EstimateHistory``)."""


def _chunk_spectra(
    w: np.ndarray,
    tau: np.ndarray,
    y: np.ndarray,
    log_decay: np.ndarray,
    start: np.ndarray,
    pick: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """eq. 20 over one chunk in closed form.

    With L_n = sum_{k<=n} log d_k inside the chunk,
    ``S_n = e^{L_n} (S_start + sum_{k<=n} e^{-L_k} y_k exp(-j w tau_k))``; the chunk is
    short enough that e^{-L} stays within a few e-folds, so the cumulative sum is as
    precise as the recursion. Returns (spectra at the picked rows, end state).
    """
    # The first sample's decay applies to the start state alone, so a long gap before
    # the chunk (a lost link) never enters exp(-L).
    start = np.exp(log_decay[0]) * start
    L = np.cumsum(log_decay) - log_decay[0]
    phasor = np.exp(-1j * np.outer(tau, w))  # (n, W)
    terms = (np.exp(-L)[:, None, None] * phasor[:, :, None]) * y[:, None, :]
    partial = np.cumsum(terms, axis=0)
    scale = np.exp(L)[:, None, None]
    picked = scale[pick] * (start[None] + partial[pick])
    end = scale[-1] * (start + partial[-1])
    return picked, end


def _chunks(log_decay: np.ndarray, max_len: int = 1024, max_efolds: float = 3.0):
    """Split indices into chunks of bounded length and bounded total decay."""
    n = log_decay.size
    i = 0
    cum = np.cumsum(-log_decay)
    while i < n:
        base = cum[i]  # the chunk's first decay is applied to its start state
        j = int(np.searchsorted(cum, base + max_efolds, side="right"))
        j = max(i + 1, min(j, i + max_len, n))
        yield i, j
        i = j


def ftr_batch(
    model: RegressionModel,
    config: FtrConfig,
    t: np.ndarray,
    signals: np.ndarray,
    publish_period_s: float = 0.02,
    prior: ModelParams | None = None,
    progress=None,
) -> FtrHistory:
    """Vectorized FTR over a whole record; the same numbers as ``FourierRegression``.

    Estimates are published after the first processed sample at or beyond each
    multiple of ``publish_period_s`` from the first one (50 Hz by default, the
    paper's rate). ``progress(done, total)`` is called between chunks if given.
    """
    layout = _Layout(model, config)
    t = np.asarray(t, dtype=float)
    signals = np.asarray(signals, dtype=float)
    if signals.ndim != 2 or signals.shape != (t.size, N_SIGNALS):
        raise ValueError(f"signals must be (N, {N_SIGNALS}) matching t")
    keep = usable_mask(t, signals)
    raw_index = np.nonzero(keep)[0]
    tk = t[keep]
    actuator = (config.input_delay_s, config.input_lag_s, config.max_gap_s)
    yk = actuator_batch(tk, signals[keep], *actuator)
    settled = settled_mask(tk, *actuator)
    raw_index, tk, yk = raw_index[settled], tk[settled], yk[settled]
    if config.derivative == "slope6":
        tau, x, accel, done_by = slope6_batch(tk, yk, config.max_gap_s)
        y = np.column_stack([np.ones(tau.size), x, accel])
        done_by = raw_index[done_by] if done_by.size else done_by
    else:
        tau = tk
        y = np.column_stack([np.ones(tau.size), yk])
        done_by = raw_index
    n = tau.size
    empty = [np.zeros((0, len(a.parameters))) for a in model.axes]
    if n == 0:
        z = [np.zeros(0)] * len(model.axes)
        return FtrHistory(model, np.zeros(0), np.zeros(0, int), empty, empty,
                          [np.zeros(0, dtype="<U10")] * len(model.axes), z, z,
                          int(keep.sum()), int((~keep).sum()))

    # Publish instants: first sample at or after each grid time.
    grid = tau[0] + publish_period_s * np.arange(
        int(np.floor((tau[-1] - tau[0]) / publish_period_s)) + 1
    )
    publish = np.unique(np.searchsorted(tau, grid - 1e-12, side="left"))
    publish = publish[publish < n]

    log_decay = np.empty(n)
    log_decay[0] = 0.0  # state is zero before the first sample, so its decay is moot
    log_decay[1:] = np.log(config.forgetting) * np.diff(tau) / config.sample_period_s
    first = y[0:1, 1:]

    spectra_state = np.zeros((layout.w.size, layout.n_cols), dtype=complex)
    kernel_state = np.zeros((layout.kernel_w.size, 1), dtype=complex)
    held = _prior_values(model, prior)
    out_vals, out_sig, out_stat, out_cond, out_fit = ([] for _ in range(5))
    ones = np.ones((n, 1))
    for i0, i1 in _chunks(log_decay):
        sel = publish[(publish >= i0) & (publish < i1)] - i0
        spectra, spectra_state = _chunk_spectra(
            layout.w, tau[i0:i1], y[i0:i1], log_decay[i0:i1], spectra_state, sel
        )
        kernel, kernel_state = _chunk_spectra(
            layout.kernel_w, tau[i0:i1], ones[i0:i1], 2 * log_decay[i0:i1], kernel_state, sel
        )
        if sel.size:
            sol = _solve(layout, spectra, kernel[:, :, 0], np.repeat(first, sel.size, axis=0))
            out_vals.append(sol.values)
            out_sig.append(sol.sigmas)
            out_stat.append(sol.status)
            out_cond.append(sol.condition)
            out_fit.append(sol.fit_error)
        if progress is not None:
            progress(i1, n)

    n_axes = len(model.axes)
    values, sigmas, status, condition, fit_error = [], [], [], [], []
    for i in range(n_axes):
        v = np.concatenate([c[i] for c in out_vals])
        st = np.concatenate([c[i] for c in out_stat])
        # Hold the last good estimate (or the prior) wherever the fit is not trusted.
        good = st == _OK
        last_good = np.maximum.accumulate(np.where(good, np.arange(st.size), -1))
        held_v = np.where((last_good >= 0)[:, None], v[np.maximum(last_good, 0)], held[i])
        values.append(held_v)
        sigmas.append(np.concatenate([c[i] for c in out_sig]))
        status.append(np.array(STATUS_CODES)[st])
        condition.append(np.concatenate([c[i] for c in out_cond]))
        fit_error.append(np.concatenate([c[i] for c in out_fit]))
    return FtrHistory(
        model=model,
        t=tau[publish],
        raw_index=done_by[publish],
        values=values,
        sigmas=sigmas,
        status=status,
        condition=condition,
        fit_error=fit_error,
        accepted_samples=int(keep.sum()),
        rejected_samples=int((~keep).sum()),
    )


