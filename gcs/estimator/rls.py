"""Time-domain recursive least squares with exponential forgetting (the FTR baseline).

Model (eqs. 4-6 of the paper, one regression per axis, ``gcs.estimator.model``)::

    y(t_i) = x(t_i)^T theta + D + e(t_i)

with y the angular acceleration of the axis (rad/s^2, from ``gcs.estimator.derivative``),
x its regressors (rate in rad/s, motor commands in PWM us), theta the model parameters
(A in 1/s, B in rad/s^2/us), D the bias (trim, gyro bias times A, model error; with
``bias=True`` it is a regressor of constant 1 and is estimated but not reported) and e
white equation error of variance sigma^2.

Estimate (Ljung & Soderstrom, "Theory and Practice of Recursive Identification", MIT
Press 1983; Klein & Morelli, "Aircraft System Identification", AIAA 2006, recursive
least squares): after sample k, theta minimizes the exponentially weighted cost::

    J_k(theta) = sum_{i<=k} w_{k,i} (y_i - phi_i^T theta)^2 + (theta - theta0)^T Pi (theta - theta0)
    w_{k,i}    = lam ** ((t_k - t_i) / T_s)

with phi = [x; 1] and T_s the nominal sample period. The paper's fixed per-sample lam
forgets by packet count; here the decay of each step is ``d_i = lam ** (dt_i / T_s)``,
so a dropped or late packet forgets by the time that really passed ("time-honest").

Form. The classical RLS recursion propagates P = (sum w phi phi^T)^-1 and a gain
(``K = P phi / (lam + phi^T P phi)``, ``P <- (P - K phi^T P) / lam``). It is run here in
its information ("normal-equation") form, which gives the same theta to rounding::

    R_k  = d_k R_{k-1}      + phi_k phi_k^T        information       (sum w phi phi^T)
    r_k  = d_k r_{k-1}      + phi_k y_k            moment            (sum w phi y)
    q_k  = d_k q_{k-1}      + y_k^2                output energy     (sum w y^2)
    W_k  = d_k W_{k-1}      + 1                    effective samples (sum w)
    R2_k = d_k^2 R2_{k-1}   + phi_k phi_k^T        (sum w^2 phi phi^T), for the bounds
    theta_k = (R_k + Pi)^-1 (r_k + Pi theta0)       solved when an estimate is read

Why this form: (1) it only adds positive semidefinite terms, so it cannot lose
symmetry or positive definiteness (the reason the covariance recursion needs Joseph or
square-root forms); (2) the constant regularization Pi (``regularization``, a prior
of that information per normalized regressor, not decayed by forgetting) bounds
P = (R + Pi)^-1 <= Pi^-1 in every direction, so without excitation there is no
covariance windup: R simply decays, theta stays the regularized least-squares
solution and nothing blows up (Gunnarsson, "Combining tracking and regularization in
recursive least squares identification", IEEE CDC 1996). Pi is 1e-8...1e-6 of the
information of an excited flight, so it does not bias the estimates; an axis whose
data information falls below ``1e3 * Pi`` in any direction is reported ``unexcited``
(the prior would then bias it by more than 0.1 % of the gap to theta0);
(3) the state is a sum, so ``rls_batch`` evaluates it in closed form, vectorized
over time, and equals the per-sample path to rounding; (4) O(n^2) per sample, an
O(n^3) solve (n <= 6) only when an estimate is read.

Conditioning. Regressors are handled internally as ``(x - x_first) / scale`` (PWM
over 100 us, rates over 1 rad/s) and y as ``y - y_first``. With the bias regressor
this is an exact change of variables (the offsets land in D), so the estimates are
unchanged, but the normal equations stay well scaled: for a simulated hover (p ~0.03
rad/s, u ~1500 +- 40 us) their condition number drops from 7e10 to 80.

Bias and trim. With ``bias=True`` any constant on any signal (hover PWM, gyro bias,
D itself) is absorbed by the bias parameter: the estimate of theta is the one of the
mean-removed (forgetting-weighted) data, exactly. ``condition`` is computed on the
information of theta with the bias eliminated (the Schur complement, i.e. the
weighted covariance of the regressors), column-normalized: 1 for orthogonal
regressors, infinite for collinear or constant ones; over ``max_condition`` the axis
is ``unexcited``.

Error bounds. For white e, the weighted estimate has the "sandwich" covariance
(weighted least squares with weights w, noise of equal variance)::

    Cov(theta) = sigma^2 A^-1 R2 A^-1,          A = R + Pi
    sigma^2    = RSS_w / (W - 2 tr(A^-1 R2) + tr(A^-1 R A^-1 R2))
    RSS_w      = sum w (y - phi^T theta)^2 = q - 2 theta^T r + theta^T R theta

The denominator makes sigma^2 unbiased: E[RSS_w] = sigma^2 tr((I - H)^T W (I - H)),
H the hat matrix. Without regularization it is ``W - tr(R^-1 R2)``, about
``W - (s+1)/2`` at lam = 0.999 in steady state: the effective degrees of freedom of
forgetting. The textbook bound ``s2 * P`` (``s2 = RSS_w / (W - (s+1))``, P = R^-1)
overstates the variance by ``sum w / sum w^2 ~ 2`` (sigma by ~1.4) in steady state: it
weights each sample's noise by w where the estimate weights it by w^2. Monte Carlo
runs (tests/test_rls.py; 1000 seeds in the development runs) hold the truth in the
2-sigma band 95-96 % of the time with the sandwich, 99.4 % with ``s2 * P``.

``fit_error`` is sigma (rad/s^2). While an axis is not ``ok`` its values are the last
good estimate (or the prior) and its sigmas are inf, as in ``gcs.estimator.ftr``.

Two paths compute the same numbers: ``RecursiveLeastSquares.update`` (per sample,
live) and ``update_batch`` / ``rls_batch`` (vectorized, replay); tests hold them
together and against a direct weighted least-squares solve.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs.estimator.ftr import DEFAULT_WINDOW_S, forgetting_per_sample
from gcs.estimator.model import (
    ESTIMATE_STATUSES,
    MAX_RATE_RAD_S,
    OK,
    PWM_RANGE_US,
    RATE_SIGNALS,
    SIGNAL_INDEX,
    SIGNALS,
    UNEXCITED,
    WARMING_UP,
    AxisEstimate,
    EstimateHistory,
    ModelParams,
    RegressionModel,
    latest_estimates,
)

N_SIGNALS = len(SIGNALS)
N_ACCEL = len(RATE_SIGNALS)
RATE_SCALE_RAD_S = 1.0  # internal unit of a rate regressor
PWM_SCALE_US = 100.0  # internal unit of a motor regressor
INFORMATION_MARGIN = 1e3  # data information must exceed this many times the prior's

# Physical screening, as in gcs.estimator.ftr: a value beyond these is a decoding error,
# not flight, and one such sample would dominate the sums for minutes.
MAX_ACCEL_RAD_S2 = 1e4
_LOW = np.array([-MAX_RATE_RAD_S] * N_ACCEL + [PWM_RANGE_US[0]] * (N_SIGNALS - N_ACCEL))
_HIGH = np.array([MAX_RATE_RAD_S] * N_ACCEL + [PWM_RANGE_US[1]] * (N_SIGNALS - N_ACCEL))

STATUS_CODES = ESTIMATE_STATUSES
_WARMING, _UNEXCITED, _OK = WARMING_UP, UNEXCITED, OK
_ONE = N_SIGNALS  # index of the constant 1 in the extended signal vector


_BOUNDS = tuple(zip(_LOW.tolist(), _HIGH.tolist(), strict=True))


def _in_range(signals: list[float], accel: list[float]) -> bool:
    """Per-sample physical screening on Python floats (10 values: faster than numpy).
    NaN fails every comparison, so this also rejects non-finite values."""
    for v, (lo, hi) in zip(signals, _BOUNDS, strict=True):
        if not lo <= v <= hi:
            return False
    return all(-MAX_ACCEL_RAD_S2 <= v <= MAX_ACCEL_RAD_S2 for v in accel)


class _Layout:
    """Every axis padded to a common width n = max(s) + bias, for vectorized updates.

    Axis a uses columns ``[0, s_a)`` for its regressors, column ``s_a`` for the bias
    (if any) and leaves the rest zero (zero regressors add no information, and the
    regularization keeps their block invertible).
    """

    def __init__(self, model: RegressionModel, bias: bool) -> None:
        self.model = model
        self.bias = bias
        self.sizes = [len(a.regressors) for a in model.axes]
        self.widths = [s + int(bias) for s in self.sizes]
        self.n_axes = len(model.axes)
        self.n = max(self.widths)
        self.index = np.full((self.n_axes, self.n), _ONE)
        self.inv_scale = np.zeros((self.n_axes, self.n))
        self.is_regressor = np.zeros((self.n_axes, self.n), dtype=bool)
        self.scale = []
        for k, a in enumerate(model.axes):
            scale = np.array(
                [RATE_SCALE_RAD_S if r in RATE_SIGNALS else PWM_SCALE_US for r in a.regressors]
            )
            s = len(a.regressors)
            self.index[k, :s] = [SIGNAL_INDEX[r] for r in a.regressors]
            self.inv_scale[k, :s] = 1.0 / scale
            self.is_regressor[k, :s] = True
            if bias:
                self.inv_scale[k, s] = 1.0  # x_ext[_ONE] = 1: the bias regressor
            self.scale.append(scale)
        self.output = np.array([RATE_SIGNALS.index(a.output) for a in model.axes])
        self.n_outer = self.n_axes * self.n * self.n
        self.n_packed = self.n_outer + self.n_axes * self.n + self.n_axes + 1


@dataclass(frozen=True)
class _Solution:
    """Per-axis fits at K instants (leading dimension K), in physical units."""

    values: list[np.ndarray]  # per axis (K, s)
    sigmas: list[np.ndarray]  # per axis (K, s); inf unless ok
    condition: list[np.ndarray]  # per axis (K,)
    fit_error: list[np.ndarray]  # per axis (K,)
    status: list[np.ndarray]  # per axis (K,) codes into STATUS_CODES


class RecursiveLeastSquares:
    """Per-sample (live) RLS with time-honest forgetting over every axis of a model.

    window_s:        the forgetting's time window W, s (inf: none): each step decays by
                     ``exp(-dt / W)``, so lam per nominal sample period
                     ``sample_period_s`` is ``forgetting = exp(-T_s / W)``.
    bias:            estimate a constant per axis (absorbs trim and offsets; not
                     reported). Without it, offsets on the signals bias the estimates.
    max_condition:   above this condition number the axis is ``unexcited``.
    min_samples:     effective (forgetting-weighted) sample count before trusting a fit.
    regularization:  prior information per normalized regressor (see module doc).
    prior:           values reported before the first good fit, and the
                     regularization's target (zeros if None).

    ``update(t, signals, accel)`` takes one aligned sample (t in s; signals p, q, r,
    u1..u4 in ``SIGNALS`` order, rad/s and us; accel p_dot, q_dot, r_dot in rad/s^2);
    it never raises: samples that are non-finite, out of physical range (|rate| > 35
    rad/s, PWM outside 800-2200 us, |accel| > 1e4 rad/s^2) or not later than the last
    are counted in ``rejected_samples`` and skipped. ``estimates()`` solves now and
    returns one ``AxisEstimate`` per axis.
    """

    def __init__(
        self,
        model: RegressionModel,
        window_s: float = DEFAULT_WINDOW_S,
        sample_period_s: float = 0.01,
        bias: bool = True,
        *,
        max_condition: float = 1e3,
        min_samples: float = 100.0,
        regularization: float = 1e-6,
        prior: ModelParams | None = None,
    ) -> None:
        if not (sample_period_s > 0 and math.isfinite(sample_period_s)):
            raise ValueError("sample_period_s must be positive and finite")
        if not window_s > sample_period_s / math.log(2.0):
            raise ValueError(f"the forgetting window must be positive and longer than "
                             f"{sample_period_s / math.log(2.0):.3g} s (a lam per sample "
                             f"over 0.5), got {window_s}")
        if not max_condition > 1:
            raise ValueError("max_condition must exceed 1")
        if not (min_samples >= 0 and math.isfinite(min_samples)):
            raise ValueError("min_samples must be finite and non-negative")
        if not (regularization > 0 and math.isfinite(regularization)):
            raise ValueError("regularization must be positive and finite (it bounds P)")
        self.model = model
        self.window_s = float(window_s)
        self.sample_period_s = float(sample_period_s)
        self.forgetting = forgetting_per_sample(self.window_s, self.sample_period_s)
        self.bias = bool(bias)
        self.max_condition = float(max_condition)
        self.min_samples = float(min_samples)
        self.regularization = float(regularization)
        self._layout = _Layout(model, self.bias)
        self._prior = _prior_values(model, prior)
        lay = self._layout
        # theta0 in internal units (regressor scale), zero for the bias and padding.
        self._theta0 = np.zeros((lay.n_axes, lay.n))
        for k, v in enumerate(self._prior):
            self._theta0[k, : lay.sizes[k]] = v * lay.scale[k]
        self._log_lam = math.log(self.forgetting)
        self.reset()

    def reset(self) -> None:
        """Forget all data (estimates fall back to the prior)."""
        lay = self._layout
        # The sums live in two flat vectors so one in-place update moves them all:
        # s1 = [R, r, q, W] (decay d) and s2 = [R2] (decay d^2); see _unpack.
        self._s1 = np.zeros(lay.n_packed)
        self._s2 = np.zeros(lay.n_outer)
        self._terms = np.zeros(lay.n_packed)  # this sample's [phi phi^T, phi y, y^2, 1]
        self._terms[-1] = 1.0
        t_outer, t_moment, t_energy, _ = _unpack(self._terms[None], lay.n_axes, lay.n)
        self._t_outer, self._t_moment, self._t_energy = t_outer[0], t_moment[0], t_energy[0]
        self._center: np.ndarray | None = None  # (n_axes, n) regressor offsets
        self._y0 = np.zeros(lay.n_axes)
        self._last_t = -math.inf
        self._x = np.ones(N_SIGNALS + 1)  # extended signal vector, [..., 1]
        self._held = [v.copy() for v in self._prior]
        self.accepted_samples = 0
        self.rejected_samples = 0

    @property
    def effective_samples(self) -> float:
        """sum of the forgetting weights, W (saturates at 1/(1 - lam) at the nominal rate)."""
        return float(self._s1[-1])


    # -- per-sample path -----------------------------------------------------------------
    def update(self, t: float, signals: np.ndarray, accel: np.ndarray) -> bool:
        """Add one aligned sample; False (and counted) if it was rejected."""
        try:
            t = float(t)
            x = np.asarray(signals, dtype=float)
            a = np.asarray(accel, dtype=float)
        except (TypeError, ValueError):
            self.rejected_samples += 1
            return False
        if (
            x.shape != (N_SIGNALS,)
            or a.shape != (N_ACCEL,)
            or not (math.isfinite(t) and t > self._last_t)
            or not _in_range(x.tolist(), a.tolist())
        ):
            self.rejected_samples += 1
            return False
        lay = self._layout
        self._x[:N_SIGNALS] = x
        if self._center is None:
            self._start(self._x[None, :], a[None, :])
            decay = 0.0  # the state is zero: nothing to forget
        else:
            # d_k = lam ** (dt / T_s): forget by elapsed time, not by packet count
            decay = math.exp(self._log_lam * (t - self._last_t) / self.sample_period_s)
        self._last_t = t
        self.accepted_samples += 1
        phi = (self._x[lay.index] - self._center) * lay.inv_scale  # (n_axes, n)
        y = a[lay.output] - self._y0  # (n_axes,)
        np.multiply(phi[:, :, None], phi[:, None, :], out=self._t_outer)
        np.multiply(phi, y[:, None], out=self._t_moment)
        np.multiply(y, y, out=self._t_energy)
        # [R, r, q, W] = d [R, r, q, W] + [phi phi^T, phi y, y^2, 1]
        self._s1 *= decay
        self._s1 += self._terms
        # R2 = d^2 R2 + phi phi^T
        self._s2 *= decay * decay
        self._s2 += self._terms[: lay.n_outer]
        return True

    def _start(self, x_ext: np.ndarray, accel: np.ndarray) -> None:
        """Fix the internal offsets at the first accepted sample (exact with a bias)."""
        lay = self._layout
        if self.bias:
            self._center = np.where(lay.is_regressor, x_ext[0, lay.index], 0.0)
            self._y0 = accel[0, lay.output].copy()
        else:
            self._center = np.zeros((lay.n_axes, lay.n))
            self._y0 = np.zeros(lay.n_axes)

    def estimates(self) -> list[AxisEstimate]:
        """Solve now: one ``AxisEstimate`` per axis of the model."""
        lay = self._layout
        R, r, q, W = _unpack(self._s1[None], lay.n_axes, lay.n)
        sol = _solve(self, R, r, q, self._s2.reshape(1, lay.n_axes, lay.n, lay.n), W)
        t = self._last_t if math.isfinite(self._last_t) else 0.0
        return latest_estimates(self.model, t, sol, self._held)

    # -- vectorized path -----------------------------------------------------------------
    def update_batch(
        self,
        t: np.ndarray,
        signals: np.ndarray,
        accel: np.ndarray,
        publish_period_s: float | None = 0.02,
        progress: Callable[[int, int], None] | None = None,
    ) -> RlsHistory:
        """Add a whole record at once; the same state and numbers as calling ``update``
        on each sample and ``estimates()`` at each publish instant.

        Estimates are published after the first accepted sample at or beyond each
        multiple of ``publish_period_s`` from the first one, and after the last
        (``None``: after every accepted sample). ``progress(done, total)`` is called
        between chunks if given.
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        signals = np.asarray(signals, dtype=float)
        accel = np.asarray(accel, dtype=float)
        if signals.shape != (t.size, N_SIGNALS) or accel.shape != (t.size, N_ACCEL):
            raise ValueError(
                f"signals must be (N, {N_SIGNALS}) and accel (N, {N_ACCEL}) matching t (N,)"
            )
        if publish_period_s is not None and not publish_period_s > 0:
            raise ValueError("publish_period_s must be positive (or None: every sample)")
        lay = self._layout
        with np.errstate(invalid="ignore"):
            usable = (
                np.isfinite(t)
                & np.all((signals >= _LOW) & (signals <= _HIGH), axis=1)
                & np.all(np.abs(accel) <= MAX_ACCEL_RAD_S2, axis=1)
            )
        # Accepted iff usable and later than every earlier usable sample (and the state's
        # last): exactly the per-sample rule, since rejected times never exceed that max.
        latest = np.maximum.accumulate(np.where(usable, t, -np.inf))
        before = np.concatenate(([self._last_t], np.maximum(latest[:-1], self._last_t)))
        keep = usable & (t > before)
        raw_index = np.nonzero(keep)[0]
        self.rejected_samples += int(t.size - raw_index.size)
        n = raw_index.size
        if n == 0:
            return _empty_history(self.model, self.accepted_samples, self.rejected_samples)
        tk = t[keep]
        x_ext = np.ones((n, N_SIGNALS + 1))
        x_ext[:, :N_SIGNALS] = signals[keep]
        ak = accel[keep]

        log_decay = np.empty(n)
        if self._center is None:
            self._start(x_ext[:1], ak[:1])
            log_decay[0] = 0.0  # the state is zero before the first sample
        else:
            log_decay[0] = self._log_lam * (tk[0] - self._last_t) / self.sample_period_s
        log_decay[1:] = self._log_lam * np.diff(tk) / self.sample_period_s

        publish = _publish_indices(tk, publish_period_s)
        m, na = lay.n, lay.n_axes
        # One cumulative sum carries R, r, q and W (decay d); another R2 (decay d^2).
        state1, state2 = self._s1, self._s2
        parts: list[_Solution] = []
        for i0, i1 in _chunks(log_decay):
            phi = (x_ext[i0:i1, lay.index] - self._center) * lay.inv_scale  # (c, na, m)
            y = ak[i0:i1, lay.output] - self._y0  # (c, na)
            c = i1 - i0
            outer = (phi[:, :, :, None] * phi[:, :, None, :]).reshape(c, -1)
            terms = np.concatenate(
                [outer, (phi * y[:, :, None]).reshape(c, -1), y * y, np.ones((c, 1))], axis=1
            )
            sel = publish[(publish >= i0) & (publish < i1)] - i0
            s1, state1 = _chunk_sums(terms, log_decay[i0:i1], state1, sel)
            s2, state2 = _chunk_sums(outer, 2 * log_decay[i0:i1], state2, sel)
            if sel.size:
                k = sel.size
                R, r, q, W = _unpack(s1, na, m)
                parts.append(_solve(self, R, r, q, s2.reshape(k, na, m, m), W))
            if progress is not None:
                progress(i1, n)
        sol = _concatenate(parts, na)
        k = publish.size

        # Store the end state: the live path continues from here.
        self._s1[:] = state1
        self._s2[:] = state2
        self._last_t = float(tk[-1])
        self.accepted_samples += n

        values = []
        for i in range(na):
            st = sol.status[i]
            # Hold the last good estimate (or the earlier held one) where not trusted.
            good = st == _OK
            last_good = np.maximum.accumulate(np.where(good, np.arange(k), -1))
            v = sol.values[i]
            held = np.where((last_good >= 0)[:, None], v[np.maximum(last_good, 0)],
                            self._held[i])
            if good.any():
                self._held[i] = held[-1].copy()
            values.append(held)
        return RlsHistory(
            model=self.model,
            t=tk[publish],
            raw_index=raw_index[publish],
            values=values,
            sigmas=sol.sigmas,
            status=[np.array(STATUS_CODES)[s] for s in sol.status],
            condition=sol.condition,
            fit_error=sol.fit_error,
            accepted_samples=self.accepted_samples,
            rejected_samples=self.rejected_samples,
        )


def _solve(
    est: RecursiveLeastSquares,
    R: np.ndarray,
    r: np.ndarray,
    q: np.ndarray,
    R2: np.ndarray,
    W: np.ndarray,
) -> _Solution:
    """The regularized solve, bounds and status at K instants at once.

    R, R2: (K, n_axes, n, n); r: (K, n_axes, n); q: (K, n_axes); W: (K,).
    """
    lay = est._layout
    k = R.shape[0]
    pi = est.regularization
    eye = np.eye(lay.n)
    # A = R + Pi ;  theta = A^-1 (r + Pi theta0)
    A = R + pi * eye
    A_inv = np.linalg.inv(A)  # SPD with eigenvalues >= Pi: always invertible
    theta = np.einsum("kaij,kaj->kai", A_inv, r + pi * est._theta0)
    # RSS_w = sum w (y - phi^T theta)^2 = q - 2 theta^T r + theta^T R theta
    rss = q - 2 * np.einsum("kai,kai->ka", theta, r) + np.einsum(
        "kai,kaij,kaj->ka", theta, R, theta
    )
    rss = np.maximum(rss, 0.0)  # rounding can take a perfect fit a hair below zero
    # dof = W - 2 tr(A^-1 R2) + tr(A^-1 R A^-1 R2), so that E[RSS_w] = sigma^2 dof
    AiR2 = A_inv @ R2
    dof = W[:, None] - 2 * np.einsum("kaii->ka", AiR2) + np.einsum(
        "kaij,kaji->ka", A_inv @ R, AiR2
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma2 = np.where(dof > 0, rss / dof, np.inf)
    # Cov = sigma^2 A^-1 R2 A^-1 (the weighted-least-squares sandwich)
    cov_core = np.einsum("kaij,kaji->kai", AiR2, A_inv)  # diag(A^-1 R2 A^-1)
    with np.errstate(invalid="ignore"):
        cov_diag = sigma2[:, :, None] * cov_core

    values, sigmas, conds, fits, statuses = [], [], [], [], []
    for a in range(lay.n_axes):
        s, width = lay.sizes[a], lay.widths[a]
        cond, info_min = _condition(R[:, a, :width, :width], s, lay.bias)
        status = np.full(k, _OK)
        status[~(cond <= est.max_condition)] = _UNEXCITED
        status[info_min < INFORMATION_MARGIN * pi] = _UNEXCITED
        status[(W < est.min_samples) | ~(dof[:, a] > 0)] = _WARMING
        good = status == _OK
        scale = lay.scale[a]
        cd = cov_diag[:, a, :s]
        finite_cov = np.all(np.isfinite(cd) & (cd >= 0), axis=1)
        with np.errstate(invalid="ignore"):
            sig = np.where((good & finite_cov)[:, None], np.sqrt(np.abs(cd)), np.inf) / scale
        vals = theta[:, a, :s] / scale
        values.append(np.where(np.isfinite(vals), vals, 0.0))
        sigmas.append(sig)
        conds.append(cond)
        with np.errstate(invalid="ignore"):
            fits.append(np.where(np.isfinite(sigma2[:, a]), np.sqrt(sigma2[:, a]), np.inf))
        statuses.append(status)
    return _Solution(values, sigmas, conds, fits, statuses)


def _condition(R: np.ndarray, s: int, bias: bool) -> tuple[np.ndarray, np.ndarray]:
    """Condition number of theta's column-normalized information, and a lower bound on
    its smallest eigenvalue before normalization (internal units), at K instants.

    With a bias the information of theta alone is the Schur complement
    ``S = R_xx - R_x1 R_1x / R_11`` (the forgetting-weighted covariance of the regressors
    times W): offsets on the signals do not change it.
    """
    S = R[:, :s, :s]
    if bias:
        b = R[:, :s, s]
        w = R[:, s, s]
        with np.errstate(divide="ignore", invalid="ignore"):
            S = S - b[:, :, None] * b[:, None, :] / np.where(w > 0, w, np.inf)[:, None, None]
    diag = np.einsum("kii->ki", S)
    # A column without variance (constant or absent regressor) cannot be told apart.
    scale_ok = np.all(diag > 1e-12 * np.maximum(np.einsum("kii->ki", R[:, :s, :s]), 1e-300),
                      axis=1)
    inv_norm = 1.0 / np.sqrt(np.where(scale_ok[:, None], diag, 1.0))
    Sn = S * inv_norm[:, :, None] * inv_norm[:, None, :]
    eig = np.linalg.eigvalsh(Sn)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(eig[:, 0] > 0, eig[:, -1] / eig[:, 0], np.inf)
    cond = np.where(scale_ok, cond, np.inf)
    # S = D Sn D with D = diag(S)^(1/2), so lambda_min(S) >= lambda_min(Sn) min(diag S):
    # a (conservative) bound that saves a second eigen-decomposition.
    info_min = np.where(scale_ok, np.maximum(eig[:, 0], 0.0) * diag.min(axis=1), 0.0)
    return cond, info_min


def _concatenate(parts: list[_Solution], n_axes: int) -> _Solution:
    """Join the per-chunk solutions along the time axis."""

    def join(field: str) -> list[np.ndarray]:
        return [np.concatenate([getattr(p, field)[a] for p in parts]) for a in range(n_axes)]

    return _Solution(
        join("values"), join("sigmas"), join("condition"), join("fit_error"), join("status")
    )


def _unpack(s1: np.ndarray, na: int, m: int):
    """(K, F) packed sums -> R (K, na, m, m), r (K, na, m), q (K, na), W (K,)."""
    k = s1.shape[0]
    o1, o2 = na * m * m, na * m * m + na * m
    return (
        s1[:, :o1].reshape(k, na, m, m),
        s1[:, o1:o2].reshape(k, na, m),
        s1[:, o2 : o2 + na],
        s1[:, -1],
    )


def _chunk_sums(
    terms: np.ndarray, log_decay: np.ndarray, start: np.ndarray, pick: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The recursion ``S_n = d_n S_{n-1} + terms_n`` over one chunk in closed form.

    With L_n = sum_{0<k<=n} log d_k inside the chunk (the first sample's own decay d_0
    is applied to the start state, so a long gap before the chunk cannot overflow),
    ``S_n = e^{L_n} (d_0 S_start + sum_{k<=n} e^{-L_k} terms_k)``; the chunk is short
    enough that e^{-L} stays within a few e-folds, so the cumulative sum is as precise
    as the recursion. Returns (S at the picked rows, S at the chunk's end).
    """
    L = np.cumsum(log_decay) - log_decay[0]
    base = math.exp(log_decay[0]) * start
    partial = np.cumsum(np.exp(-L)[:, None] * terms, axis=0)
    picked = np.exp(L[pick])[:, None] * (base[None, :] + partial[pick])
    end = math.exp(L[-1]) * (base + partial[-1])
    return picked, end


def _chunks(log_decay: np.ndarray, max_len: int = 1024, max_efolds: float = 3.0):
    """Split indices into chunks of bounded length and bounded decay after their first
    sample (whose own decay, however large, ``_chunk_sums`` applies to the start)."""
    n = log_decay.size
    cum = np.cumsum(-log_decay)
    i = 0
    while i < n:
        j = int(np.searchsorted(cum, cum[i] + max_efolds, side="right"))
        j = max(i + 1, min(j, i + max_len, n))
        yield i, j
        i = j


def _publish_indices(t: np.ndarray, period_s: float | None) -> np.ndarray:
    """First sample at or after each multiple of the period from t[0], and the last."""
    n = t.size
    if period_s is None:
        return np.arange(n)
    grid = t[0] + period_s * np.arange(int(np.floor((t[-1] - t[0]) / period_s)) + 1)
    publish = np.searchsorted(t, grid - 1e-12, side="left")
    return np.unique(np.concatenate([publish[publish < n], [n - 1]]))


def _prior_values(model: RegressionModel, prior: ModelParams | None) -> list[np.ndarray]:
    base = prior if prior is not None else ModelParams()
    return [np.array([base.value(model, p) for p in a.parameters]) for a in model.axes]


RlsHistory = EstimateHistory
"""The batch result (``gcs.estimator.model.EstimateHistory``)."""


def _empty_history(model: RegressionModel, accepted: int, rejected: int) -> RlsHistory:
    n_axes = len(model.axes)
    return RlsHistory(
        model=model,
        t=np.zeros(0),
        raw_index=np.zeros(0, dtype=int),
        values=[np.zeros((0, len(a.parameters))) for a in model.axes],
        sigmas=[np.zeros((0, len(a.parameters))) for a in model.axes],
        status=[np.zeros(0, dtype="<U10") for _ in range(n_axes)],
        condition=[np.zeros(0) for _ in range(n_axes)],
        fit_error=[np.zeros(0) for _ in range(n_axes)],
        accepted_samples=accepted,
        rejected_samples=rejected,
    )


def rls_batch(
    model: RegressionModel,
    t: np.ndarray,
    signals: np.ndarray,
    accel: np.ndarray,
    publish_period_s: float | None = 0.02,
    progress: Callable[[int, int], None] | None = None,
    **options,
) -> RlsHistory:
    """RLS over a whole record of aligned samples, vectorized over time.

    ``options`` are those of ``RecursiveLeastSquares`` (window_s, sample_period_s,
    bias, max_condition, min_samples, regularization, prior).
    """
    estimator = RecursiveLeastSquares(model, **options)
    return estimator.update_batch(t, signals, accel, publish_period_s, progress)
