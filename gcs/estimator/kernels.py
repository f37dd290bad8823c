"""Compiled kernels (numba) of the FTR estimator and its front end.

Why compiled. The live update must cost at most 20 us a sample and a solve at most
0.1 ms; replaying a one-hour 100 Hz log (360,000 samples, 180,000 publish instants,
3 axes) must take at most one second. In numpy every call costs about a microsecond
of overhead, and a single vectorized pass over the per-sample spectra of an hour
(36 bins x 11 columns) costs 0.4 s, its cumulative sum another 0.7 s, the phasors 0.3 s
and a batched ``eigvalsh`` for 180,000 5 x 5 matrices 0.25 s (measured on the 2-core
bench machine): numpy cannot reach the budget however the work is arranged. These
loops run once per sample or per publish instant on a few hundred numbers, which is
what a compiler does well.

What is here (the algebra is in ``gcs.estimator.ftr``'s module docstring, section 5):

- small dense linear algebra for the per-axis solves: eigenvalue extremes by cyclic
  Jacobi (the condition number), Gauss-Jordan inverse;
- ``fit_axis`` and ``bounds_axis``: eqs. 24-25 and the corrected bounds of one axis
  from its normal equations, shared by both paths;
- ``transform_step`` and ``solve_direct``: the live ``FourierRegression``'s eq. 20
  update and its direct solve (spectra, kernel matrices, residuals, as written);
- ``slope_window``: the six-point slope (eq. 19) of one window, for ``Slope6``;
- ``lag_recursion``: the actuator's first-order lag over a record;
- ``batch_run``: ``ftr_batch``'s whole pipeline over a chunk of raw samples
  (screening, actuator, slope, eq. 20 and the recursive moments, publishing), a
  separate implementation from the live path's so that the tests cross-check them.

Arrays in, arrays out: no Python object crosses the boundary. Everything is compiled
on first use and cached on disk (numba ``cache=True``); ``error_model="numpy"`` gives
IEEE results (inf, nan) where numpy would, instead of exceptions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Status codes, as gcs.estimator.model.ESTIMATE_STATUSES (checked there at import).
WARMING_UP, UNEXCITED, OK = 0, 1, 2

_JIT = dict(cache=True, error_model="numpy", nogil=True)


# -- small dense linear algebra ----------------------------------------------------------
@njit(**_JIT)
def eig_extremes(a, n):
    """(smallest, largest) eigenvalue of the symmetric leading n x n block of ``a``
    (overwritten), by cyclic Jacobi rotations to machine precision."""
    for _sweep in range(64):
        off = 0.0
        diag = 0.0
        for p in range(n):
            diag += a[p, p] * a[p, p]
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if off <= 1e-34 * diag or off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                app = a[p, p]
                aqq = a[q, q]
                theta = (aqq - app) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                tau = s / (1.0 + c)
                a[p, p] = app - t * apq
                a[q, q] = aqq + t * apq
                a[p, q] = 0.0
                a[q, p] = 0.0
                for r in range(n):
                    if r != p and r != q:
                        arp = a[r, p]
                        arq = a[r, q]
                        a[r, p] = arp - s * (arq + tau * arp)
                        a[r, q] = arq + s * (arp - tau * arq)
                        a[p, r] = a[r, p]
                        a[q, r] = a[r, q]
    lo = a[0, 0]
    hi = a[0, 0]
    for p in range(1, n):
        lo = min(lo, a[p, p])
        hi = max(hi, a[p, p])
    return lo, hi


@njit(**_JIT)
def invert(a, n, out, work):
    """``out[:n, :n] = inverse(a[:n, :n])`` by Gauss-Jordan elimination with partial
    pivoting (``work``: n x 2n scratch)."""
    for i in range(n):
        for j in range(n):
            work[i, j] = a[i, j]
            work[i, n + j] = 1.0 if i == j else 0.0
    for col in range(n):
        piv = col
        best = abs(work[col, col])
        for r in range(col + 1, n):
            if abs(work[r, col]) > best:
                best = abs(work[r, col])
                piv = r
        if piv != col:
            for j in range(2 * n):
                tmp = work[col, j]
                work[col, j] = work[piv, j]
                work[piv, j] = tmp
        inv_p = 1.0 / work[col, col]
        for j in range(2 * n):
            work[col, j] *= inv_p
        for r in range(n):
            if r != col:
                f = work[r, col]
                if f != 0.0:
                    for j in range(2 * n):
                        work[r, j] -= f * work[col, j]
    for i in range(n):
        for j in range(n):
            out[i, j] = work[i, n + j]


# -- eqs. 24-25 for one axis -------------------------------------------------------------
@njit(**_JIT)
def fit_axis(A, b, n, a_inv, gamma, an, work, work2):
    """eq. 24 on column-normalized normal equations: fills ``a_inv`` ([Re X^H X]^-1) and
    ``gamma``; returns (condition number, solvable).

    The condition number is that of the normalized information matrix (collinearity,
    not units); above 1e12 the system is not solved (the identity stands in, so nothing
    overflows) and the caller flags the axis.
    """
    scale_ok = True
    for i in range(n):
        d = A[i, i]
        if not (d > 1e-300 and math.isfinite(d)):
            scale_ok = False
    norm = work2[0]
    for i in range(n):
        norm[i] = 1.0 / math.sqrt(A[i, i]) if scale_ok else 1.0
    finite = True
    for i in range(n):
        for j in range(n):
            an[i, j] = A[i, j] * norm[i] * norm[j]
            work[i, j] = an[i, j]
            if not math.isfinite(an[i, j]):
                finite = False
    if finite:
        lo, hi = eig_extremes(work, n)
        cond = hi / lo if lo > 0.0 else np.inf
    else:
        cond = np.inf
    if not scale_ok:
        cond = np.inf
    solvable = math.isfinite(cond) and cond < 1e12
    if not solvable:
        for i in range(n):
            for j in range(n):
                an[i, j] = 1.0 if i == j else 0.0
    invert(an, n, a_inv, work)
    for i in range(n):
        for j in range(n):
            a_inv[i, j] *= norm[i] * norm[j]
    for i in range(n):
        g = 0.0
        for j in range(n):
            g += a_inv[i, j] * b[j]
        gamma[i] = g
    return cond, solvable


@njit(**_JIT)
def bounds_axis(a_inv, n, rss, ms, trace, k0, m_bins, corrected, cond, solvable, n_eff,
                required, max_condition, sig_out, work):
    """Status, sigmas (``sig_out``) and fit error of one axis (module doc of ftr, items
    3-4): the sandwich ``sigma^2 A^-1 M A^-1`` with ``sigma^2 = RSS / (tr(Omega) -
    tr(A^-1 M))``, or eq. 25. Returns (status, fit_error)."""
    cov = work[0]
    if corrected:
        tr = 0.0
        for i in range(n):
            for j in range(n):
                tr += a_inv[i, j] * ms[j, i]
        dof = trace - tr
        sigma2 = rss / dof if dof > 0 else np.inf
        for i in range(n):
            acc = 0.0
            for j in range(n):
                row = 0.0
                for l in range(n):
                    row += ms[j, l] * a_inv[l, i]
                acc += a_inv[i, j] * row
            cov[i] = sigma2 * acc
    else:
        dof25 = m_bins - n
        sigma2_25 = rss / dof25 if dof25 > 0 else np.inf
        for i in range(n):
            cov[i] = sigma2_25 * a_inv[i, i]
        sigma2 = rss / ((2 * m_bins - n) * max(k0, 1e-300) / 2)
    status = OK
    if cond > max_condition or not solvable:
        status = UNEXCITED
    if n_eff < required or 2 * m_bins <= n:
        status = WARMING_UP
    finite_cov = True
    for i in range(n):
        if not (math.isfinite(cov[i]) and cov[i] >= 0):
            finite_cov = False
    for i in range(n):
        sig_out[i] = math.sqrt(abs(cov[i])) if (status == OK and finite_cov) else np.inf
    fit = math.sqrt(abs(sigma2)) if math.isfinite(sigma2) else np.inf
    return status, fit


# -- the live path -----------------------------------------------------------------------
@njit(**_JIT)
def transform_step(spectra, kernel, w, k_a, k_b, k_conj, tau, signals, accel, decay, phasor):
    """eq. 20 for one sample y = [1, signals, accel], in place: ``X = d X + y
    exp(-j w tau)`` at w = 0 and the bins, and the weights' kernel ``K(v) = d^2 K(v) +
    exp(-j v tau)``.

    Kernel frequency k is ``w[k_a[k]] +- w[k_b[k]]`` (minus where ``k_conj``; index
    ``w.size`` stands for w = 0), so its phasor is a product of bin phasors.
    """
    m = w.size
    for a in range(m):
        ph = w[a] * tau
        phasor[a] = complex(math.cos(ph), -math.sin(ph))
    phasor[m] = 1.0
    n_sig = signals.size
    n_cols = 1 + n_sig + accel.size
    y = np.empty(n_cols)
    y[0] = 1.0
    for c in range(n_sig):
        y[1 + c] = signals[c]
    for c in range(accel.size):
        y[1 + n_sig + c] = accel[c]
    for c in range(n_cols):
        spectra[0, c] = spectra[0, c] * decay + y[c]
    for a in range(m):
        p = phasor[a]
        for c in range(n_cols):
            spectra[a + 1, c] = spectra[a + 1, c] * decay + p * y[c]
    d2 = decay * decay
    for k in range(kernel.size):
        pb = phasor[k_b[k]]
        if k_conj[k]:
            pb = pb.conjugate()
        kernel[k] = kernel[k] * d2 + phasor[k_a[k]] * pb


@njit(**_JIT)
def sandwich(X, s, px, qx, g, kb, k0, mean_removed, ms):
    """``ms = 1/2 Re(X^H P~ X + X^H Q~ conj(X))`` for the s columns of X (m x s) given
    ``px = P X`` and ``qx = Q conj(X)``; with the mean removal the rank-one terms of
    ``P~ = P - k g^H - g k^H + k0 g g^H`` (Q~ likewise with transposes) are applied
    after the projection, so no m x m correction is formed."""
    m = X.shape[0]
    for p in range(s):
        for q in range(s):
            xpx = 0.0j
            xqx = 0.0j
            for a in range(m):
                xc = X[a, p].conjugate()
                xpx += xc * px[a, q]
                xqx += xc * qx[a, q]
            if mean_removed:
                hp = 0.0j
                hq = 0.0j
                kp = 0.0j
                kq = 0.0j
                for a in range(m):
                    hp += X[a, p].conjugate() * g[a]
                    hq += X[a, q].conjugate() * g[a]
                    kp += X[a, p].conjugate() * kb[a]
                    kq += X[a, q].conjugate() * kb[a]
                xpx = xpx - kp * hq.conjugate() - hp * kq.conjugate() + k0 * hp * hq.conjugate()
                xqx = xqx - kp * hq - hp * kq + k0 * hp * hq
            ms[p, q] = 0.5 * (xpx + xqx).real


@njit(**_JIT)
def solve_direct(spectra, kernel, first, has_first, w, idx_d, conj_d, idx_s, idx_b, idx_0,
                 bias_mode, corrected, slope6, required, max_condition,
                 union_cols, ax_n, ax_pos, ax_z, par_off, fixed, fixed_val, fixed_sig,
                 out_val, out_sig, out_status, out_cond, out_fit):
    """Eqs. 24-25 now, for every axis, straight from the spectra and the kernel (the live
    path): bias removal on the bins, ``Re(X^H X)``, the explicit residual, and the
    corrected bounds' ``X^H P X``, ``X^H Q conj(X)`` with the kernel matrices formed.

    bias_mode 0/1/2: window_mean, first_sample, none. ``union_cols``: data columns
    (signal index) of every regressor of every axis; ``ax_pos[i, :ax_n[i]]`` an axis's
    regressors as positions in it; ``ax_z[i]``: the data column of its output (slope6:
    the acceleration's, jw: the rate's). ``fixed`` (per parameter, flat): held at
    ``fixed_val`` with ``fixed_sig``.
    """
    m = w.size
    n_data = spectra.shape[1] - 1
    weight = spectra[0, 0].real
    w_safe = weight if weight > 0 else 1.0
    offset = np.zeros(n_data)
    if bias_mode == 0:
        for c in range(n_data):
            offset[c] = spectra[0, c + 1].real / w_safe
    elif bias_mode == 1 and has_first:
        for c in range(n_data):
            offset[c] = first[c]
    data = np.empty((m, n_data), dtype=np.complex128)
    for a in range(m):
        one = spectra[a + 1, 0]
        for c in range(n_data):
            data[a, c] = spectra[a + 1, c + 1] - one * offset[c]
    n_u = union_cols.size
    cols = np.empty((m, n_u), dtype=np.complex128)
    for a in range(m):
        for j in range(n_u):
            cols[a, j] = data[a, union_cols[j]]
    mean_removed = bias_mode == 0
    k0 = kernel[idx_0].real
    trace = m * k0
    g = np.zeros(m, dtype=np.complex128)
    kb = np.zeros(m, dtype=np.complex128)
    px = np.zeros((m, n_u), dtype=np.complex128)
    qx = np.zeros((m, n_u), dtype=np.complex128)
    if corrected:
        P = np.empty((m, m), dtype=np.complex128)
        Q = np.empty((m, m), dtype=np.complex128)
        for a in range(m):
            for b in range(m):
                v = kernel[idx_d[a, b]]
                P[a, b] = v.conjugate() if conj_d[a, b] else v
                Q[a, b] = kernel[idx_s[a, b]]
        px = P @ cols  # P X
        qx = Q @ np.conj(cols)  # Q conj(X)
        if mean_removed:
            gk = 0.0
            gg = 0.0
            for a in range(m):
                g[a] = spectra[a + 1, 0] / w_safe
                kb[a] = kernel[idx_b[a]]
                gk += (kb[a] * g[a].conjugate()).real
                gg += (g[a] * g[a].conjugate()).real
            trace = trace - 2 * gk + k0 * gg
    s_max = ax_pos.shape[1]
    X = np.empty((m, s_max), dtype=np.complex128)
    Z = np.empty(m, dtype=np.complex128)
    A = np.empty((s_max, s_max))
    bvec = np.empty(s_max)
    a_inv = np.empty((s_max, s_max))
    an = np.empty((s_max, s_max))
    gamma = np.empty(s_max)
    work = np.empty((s_max, 2 * s_max))
    work2 = np.empty((1, s_max))
    ms = np.zeros((s_max, s_max))
    sig = np.empty(s_max)
    free = np.empty(s_max, dtype=np.int64)
    px_sel = np.empty((m, s_max), dtype=np.complex128)
    qx_sel = np.empty((m, s_max), dtype=np.complex128)
    for i in range(ax_n.size):
        off = par_off[i]
        zc = ax_z[i]
        for a in range(m):
            if slope6:
                Z[a] = data[a, zc]
            else:
                Z[a] = 1j * w[a] * data[a, zc]
        s = 0
        for j in range(ax_n[i]):
            if fixed[off + j]:
                value = fixed_val[off + j]
                pos = ax_pos[i, j]
                for a in range(m):
                    Z[a] -= cols[a, pos] * value
            else:
                free[s] = j
                s += 1
        for jj in range(s):
            pos = ax_pos[i, free[jj]]
            for a in range(m):
                X[a, jj] = cols[a, pos]
        for p in range(s):
            acc_b = 0.0
            for a in range(m):
                acc_b += (X[a, p].conjugate() * Z[a]).real
            bvec[p] = acc_b
            for q in range(s):
                acc = 0.0
                for a in range(m):
                    acc += (X[a, p].conjugate() * X[a, q]).real
                A[p, q] = acc
        cond, solvable = fit_axis(A, bvec, s, a_inv, gamma, an, work, work2)
        rss = 0.0
        for a in range(m):
            r = Z[a]
            for p in range(s):
                r -= X[a, p] * gamma[p]
            rss += (r * r.conjugate()).real
        if corrected:
            for q in range(s):
                pq = ax_pos[i, free[q]]
                for a in range(m):
                    px_sel[a, q] = px[a, pq]
                    qx_sel[a, q] = qx[a, pq]
            sandwich(X, s, px_sel, qx_sel, g, kb, k0, mean_removed, ms)
        status, fit = bounds_axis(a_inv, s, rss, ms, trace, k0, m, corrected, cond,
                                  solvable, weight, required, max_condition, sig, work2)
        for j in range(ax_n[i]):
            if fixed[off + j]:
                out_val[off + j] = fixed_val[off + j]
                out_sig[off + j] = fixed_sig[off + j]
        for jj in range(s):
            j = free[jj]
            out_val[off + j] = gamma[jj] if math.isfinite(gamma[jj]) else 0.0
            out_sig[off + j] = sig[jj]
        out_status[i] = status
        out_cond[i] = cond
        out_fit[i] = fit


@njit(**_JIT)
def slope_window(t_win, y_win, t_new, n_rates, signals_out, accel_out):
    """eq. 19 on one window (slot order does not matter), centred on the newest time:
    fills the moment-matched window means and the slopes; returns the aligned time.
    See ``gcs.estimator.derivative`` for the algebra."""
    n = t_win.size
    tc_mean = 0.0
    for k in range(n):
        tc_mean += t_win[k] - t_new
    tc_mean /= n
    s = np.empty(n)
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    s4 = 0.0
    for k in range(n):
        x = (t_win[k] - t_new) - tc_mean
        s[k] = x
        s1 += x
        s2 += x * x
        s3 += x * x * x
        s4 += x * x * x * x
    # matched weights a = V^T (V V^T)^-1 c, V rows 1, s, s^2 (Cramer's rule)
    g00, g01, g02 = float(n), s1, s2
    g11, g12, g22 = s2, s3, s4
    c0, c1, c2 = 1.0, s3 / (2.0 * s2), s4 / (3.0 * s2)
    det = (g00 * (g11 * g22 - g12 * g12) - g01 * (g01 * g22 - g12 * g02)
           + g02 * (g01 * g12 - g11 * g02))
    l0 = (c0 * (g11 * g22 - g12 * g12) - g01 * (c1 * g22 - g12 * c2)
          + g02 * (c1 * g12 - g11 * c2)) / det
    l1 = (g00 * (c1 * g22 - c2 * g12) - c0 * (g01 * g22 - g12 * g02)
          + g02 * (g01 * c2 - c1 * g02)) / det
    l2 = (g00 * (g11 * c2 - g12 * c1) - g01 * (g01 * c2 - c1 * g02)
          + c0 * (g01 * g12 - g11 * g02)) / det
    n_sig = y_win.shape[1]
    for c in range(n_sig):
        acc = 0.0
        for k in range(n):
            acc += (l0 + l1 * s[k] + l2 * s[k] * s[k]) * y_win[k, c]
        signals_out[c] = acc
    for c in range(n_rates):
        mean = 0.0
        for k in range(n):
            mean += y_win[k, c]
        mean /= n
        acc = 0.0
        for k in range(n):
            acc += s[k] * (y_win[k, c] - mean)
        accel_out[c] = acc / s2
    return t_new + tc_mean


@njit(**_JIT)
def lag_recursion(a, drive, x):
    """``x[k + 1] = a[k] x[k] + drive[k]`` in place over the rows of x (x[0] given)."""
    for k in range(a.size):
        for c in range(x.shape[1]):
            x[k + 1, c] = a[k] * x[k, c] + drive[k, c]


# -- the batch path ----------------------------------------------------------------------
# Float state (fs) and integer state (ist) slots of ``batch_run``.
FS_LAST_RAW_T, FS_ACT_LAST_T, FS_ACT_START_T, FS_LAST_TAU, FS_TAU0 = 0, 1, 2, 3, 4
FS_SIZE = 5
(IS_ACCEPTED, IS_REJECTED, IS_ACT_HAS_LAST, IS_ACT_STARTED, IS_HIST_N, IS_HIST_HEAD,
 IS_SLOPE_COUNT, IS_SLOPE_HEAD, IS_TRANSFORMED, IS_PUBLISH_K) = range(10)
IS_SIZE = 10
# Float settings (cf) and integer settings (ci).
(CF_LAMBDA, CF_TS, CF_MAX_GAP, CF_DELAY, CF_LAG, CF_SETTLING, CF_PERIOD, CF_MAX_COND,
 CF_REQUIRED, CF_MAX_RATE, CF_PWM_LO, CF_PWM_HI) = range(12)
CF_SIZE = 12
CI_SLOPE6, CI_BIAS, CI_CORRECTED, CI_GRID = range(4)
CI_SIZE = 4
T_COLS = 8  # One and the 7 signals: the columns the sandwich can involve
SEED_EVERY = 8  # bin phasors are computed directly every this many bins (grid layout)


DIRECT_ABOVE = 1e4
"""Where ``cond * tr(Omega) / dof`` exceeds this (a window of a fraction of a second:
the fit absorbs nearly all the noise dimensions), an axis is solved from the spectra
and the kernel matrices directly, as the live path does, instead of from the moments."""
RSS_FROM_MOMENTS = 1e-4
"""Below this fraction of Z^H Z the residual is formed from the spectra instead of
``Z^H Z - 2 gamma^T b + gamma^T A gamma`` (which then cancels to more than ~4 digits:
a nearly exact fit, as right after warm-up)."""


@njit(**_JIT)
def _bin_phasors(w, tau, grid, pr, pi):
    """exp(-j w tau) for the bins (pr + j pi); on an equally spaced grid only every
    SEED_EVERY-th directly and the rest by steps of exp(-j dw tau) from it (phase error
    a few 1e-13 rad, the size of the rounding of w*tau itself after an hour)."""
    m = w.size
    if grid and m > 1:
        dw = (w[m - 1] - w[0]) / (m - 1)
        ph = dw * tau
        sr = math.cos(ph)
        si = -math.sin(ph)
        for a in range(m):
            if a % SEED_EVERY == 0:
                ph = w[a] * tau
                pr[a] = math.cos(ph)
                pi[a] = -math.sin(ph)
            else:
                pr[a] = pr[a - 1] * sr - pi[a - 1] * si
                pi[a] = pr[a - 1] * si + pi[a - 1] * sr
    else:
        for a in range(m):
            ph = w[a] * tau
            pr[a] = math.cos(ph)
            pi[a] = -math.sin(ph)
    pr[m] = 1.0
    pi[m] = 0.0


@njit(**_JIT)
def _kernel_phasors(grid, m, k_a, k_b, k_conj, pr, pi, kpr, kpi):
    """The kernel frequencies' phasors from the bins' (``kernels`` module doc)."""
    if grid:
        # K(d dw): phi_d conj(phi_0); K(2 w0 + s dw): phi_s phi_0, then phi_{m-1}
        # phi_{s-m+1}; K(w_a): phi_a (layout of ftr._grid_kernel)
        r0 = pr[0]
        i0 = pi[0]
        kpr[0] = 1.0
        kpi[0] = 0.0
        for d in range(1, m):
            kpr[d] = pr[d] * r0 + pi[d] * i0
            kpi[d] = pi[d] * r0 - pr[d] * i0
        for s in range(m):
            kpr[m + s] = pr[s] * r0 - pi[s] * i0
            kpi[m + s] = pr[s] * i0 + pi[s] * r0
        rl = pr[m - 1]
        il = pi[m - 1]
        for s in range(m, 2 * m - 1):
            j = s - m + 1
            kpr[m + s] = pr[j] * rl - pi[j] * il
            kpi[m + s] = pr[j] * il + pi[j] * rl
        for a in range(m):
            kpr[3 * m - 1 + a] = pr[a]
            kpi[3 * m - 1 + a] = pi[a]
    else:
        for k in range(k_a.size):
            ar = pr[k_a[k]]
            ai = pi[k_a[k]]
            br = pr[k_b[k]]
            bi = -pi[k_b[k]] if k_conj[k] else pi[k_b[k]]
            kpr[k] = ar * br - ai * bi
            kpi[k] = ar * bi + ai * br


@njit(**_JIT)
def _moments_step(tau, y, decay, w, grid, slope6, k_a, k_b, k_conj, idx_d, conj_d, idx_s,
                  idx_b, Xr, Xi, Kr, Ki, G, T, R, Gw, Gw2, pr, pi, kpr, kpi, krr, kri, hrr,
                  hri, u, v, uw, uw2, pdr, pdi, psr, psi):
    """eq. 20 and the recursive moments for one transformed sample (ftr module doc,
    section 5): with the state decayed to this sample (X^-, K^-), the new sample's
    real-form phasor g and the noise kernel's G^- g (``hr``, in the sample's frame),

        Gamma = Gamma^- + u y^T + y u^T + m y y^T                   (Re X^H X)
        T     = T^- + u u^T + w y^T + y w^T + (s2 + m^2) y y^T      (Y^T G Y)
        R     = R^- + u + (s_k + m) y                               (Re X^H k)

    u = Re(X^-^H phi), v = Re(X^-^H G^- g), w = v + m u, s2 = g^T G^- g, s_k = Re(phi^H k^-);
    with the jw derivative also the weighted Grams Re(X^H diag(j w) X), Re(X^H diag(w^2) X).
    Spectra and kernel are held as real and imaginary parts (the loops vectorize).
    """
    m = w.size
    n_cols = y.size
    nk = Kr.size
    d2 = decay * decay
    _bin_phasors(w, tau, grid, pr, pi)
    _kernel_phasors(grid, m, k_a, k_b, k_conj, pr, pi, kpr, kpi)
    # the decayed kernel, and seen from this sample: K(v) exp(+j v tau)
    for k in range(nk):
        a_r = Kr[k] * d2
        a_i = Ki[k] * d2
        krr[k] = a_r * kpr[k] + a_i * kpi[k]
        kri[k] = a_i * kpr[k] - a_r * kpi[k]
        Kr[k] = a_r + kpr[k]  # and the sample added (eq. 20 for the weights)
        Ki[k] = a_i + kpi[k]
    # hr_a = 1/2 sum_b [Kr(w_a - w_b) + Kr(w_a + w_b)]: G^- g at bin a, in this frame
    s_k = 0.0
    if grid:
        # Toeplitz and Hankel in the bin index: window sums of prefix sums, O(m)
        acc_r = 0.0
        acc_i = 0.0
        for d in range(m):
            acc_r += krr[d]
            acc_i += kri[d]
            pdr[d] = acc_r
            pdi[d] = acc_i
        acc_r = 0.0
        acc_i = 0.0
        for s in range(2 * m - 1):
            acc_r += krr[m + s]
            acc_i += kri[m + s]
            psr[s] = acc_r
            psi[s] = acc_i
        for a in range(m):
            # sum over b of K(w_a - w_b): d >= 0 up to a, and conj of d = 1..m-1-a
            dr = pdr[a] + (pdr[m - 1 - a] - krr[0])
            di = pdi[a] - (pdi[m - 1 - a] - kri[0])
            sr = psr[a + m - 1]
            si = psi[a + m - 1]
            if a > 0:
                sr -= psr[a - 1]
                si -= psi[a - 1]
            hrr[a] = 0.5 * (dr + sr)
            hri[a] = 0.5 * (di + si)
            s_k += krr[3 * m - 1 + a]
    else:
        for a in range(m):
            acc_r = 0.0
            acc_i = 0.0
            for b in range(m):
                kd = idx_d[a, b]
                ks = idx_s[a, b]
                acc_r += krr[kd] + krr[ks]
                acc_i += (-kri[kd] if conj_d[a, b] else kri[kd]) + kri[ks]
            hrr[a] = 0.5 * acc_r
            hri[a] = 0.5 * acc_i
            s_k += krr[idx_b[a]]
    s2 = 0.0
    for a in range(m):
        s2 += hrr[a]
    # one pass over the spectra: decay, project on the new phasor, add the sample
    for c in range(n_cols):
        u[c] = 0.0
        Xr[0, c] = Xr[0, c] * decay + y[c]
    for c in range(T_COLS):
        v[c] = 0.0
        uw[c] = 0.0
        uw2[c] = 0.0
    for a in range(m):
        p_r = pr[a]
        p_i = pi[a]
        h_r = hrr[a]
        h_i = hri[a]
        wa = w[a]
        row_r = Xr[a + 1]
        row_i = Xi[a + 1]
        for c in range(T_COLS):
            xr = row_r[c] * decay
            xi = row_i[c] * decay
            qr = xr * p_r + xi * p_i  # conj(X) phi
            qi = xr * p_i - xi * p_r
            u[c] += qr
            v[c] += qr * h_r - qi * h_i
            uw[c] -= qi * wa  # Re(conj(X) j w phi)
            uw2[c] += qr * (wa * wa)  # Re(conj(X) w^2 phi)
            row_r[c] = xr + p_r * y[c]
            row_i[c] = xi + p_i * y[c]
        for c in range(T_COLS, n_cols):
            xr = row_r[c] * decay
            xi = row_i[c] * decay
            u[c] += xr * p_r + xi * p_i
            row_r[c] = xr + p_r * y[c]
            row_i[c] = xi + p_i * y[c]
    mf = float(m)
    for c in range(n_cols):
        for d in range(c, n_cols):
            g = G[c, d] * d2 + u[c] * y[d] + y[c] * u[d] + mf * y[c] * y[d]
            G[c, d] = g
            G[d, c] = g
    d4 = d2 * d2
    d3 = d2 * decay
    c_yy = s2 + mf * mf
    for c in range(T_COLS):
        wc = v[c] + mf * u[c]
        for d in range(c, T_COLS):
            wd = v[d] + mf * u[d]
            tt = T[c, d] * d4 + u[c] * u[d] + wc * y[d] + y[c] * wd + c_yy * y[c] * y[d]
            T[c, d] = tt
            T[d, c] = tt
        R[c] = R[c] * d3 + u[c] + (s_k + mf) * y[c]
    if not slope6:
        sw2 = 0.0
        for a in range(m):
            sw2 += w[a] * w[a]
        for c in range(T_COLS):
            for d in range(T_COLS):
                Gw[c, d] = Gw[c, d] * d2 + uw[c] * y[d] - y[c] * uw[d]
                Gw2[c, d] = Gw2[c, d] * d2 + uw2[c] * y[d] + y[c] * uw2[d] + sw2 * y[c] * y[d]


@njit(**_JIT)
def _solve_moments(slope6, bias, corrected, required, max_condition, w, grid, idx_d, conj_d,
                   idx_s, idx_b, Xr, Xi, Kr, Ki, G, T, R, Gw, Gw2, ref, ax_n, ax_reg, ax_out,
                   par_off, held, row, out_val, out_sig, out_status, out_cond, out_fit, mbar,
                   Gd, Md, beta, rk, A, bvec, a_inv, an, gamma, ms, sig, work, work2):
    """Eqs. 24-25 and the corrected bounds of every axis from the moments (ftr module
    doc, section 5): the bias removal ``X~ = X - One mbar^T`` applied to Gamma, T, R by
    congruence, then ``fit_axis`` and ``bounds_axis``; the held values updated."""
    m = w.size
    n_cols = G.shape[0]
    one0 = Xr[0, 0]
    w_safe = one0 if one0 > 0 else 1.0
    k0 = Kr[0]
    mbar[0] = 0.0  # bias offsets per column, in the shifted coordinates
    for c in range(1, n_cols):
        if bias == 0:
            mbar[c] = Xr[0, c] / w_safe
        elif bias == 2:
            mbar[c] = -ref[c - 1]
        else:
            mbar[c] = 0.0  # first_sample: the shift is the first sample
    for c in range(1, n_cols):
        for d in range(1, n_cols):
            Gd[c, d] = (G[c, d] - mbar[c] * G[0, d] - G[c, 0] * mbar[d]
                        + mbar[c] * mbar[d] * G[0, 0])
    trace = m * k0
    if corrected:
        for c in range(1, T_COLS):
            for d in range(1, T_COLS):
                Md[c, d] = (T[c, d] - mbar[c] * T[0, d] - T[c, 0] * mbar[d]
                            + mbar[c] * mbar[d] * T[0, 0])
        if bias == 0:
            for c in range(1, T_COLS):
                beta[c] = (G[c, 0] - mbar[c] * G[0, 0]) / w_safe  # Re(X~^H g)
                rk[c] = R[c] - mbar[c] * R[0]  # Re(X~^H k)
            for c in range(1, T_COLS):
                for d in range(1, T_COLS):
                    Md[c, d] += -rk[c] * beta[d] - beta[c] * rk[d] + k0 * beta[c] * beta[d]
            trace = trace - 2 * R[0] / w_safe + k0 * G[0, 0] / (w_safe * w_safe)
    for i in range(ax_n.size):
        s = ax_n[i]
        rc = 1 + ax_out[i]  # the rate's column
        zc = 1 + 7 + ax_out[i]  # slope6: the acceleration's column
        for p in range(s):
            cp = ax_reg[i, p]
            for q in range(s):
                A[p, q] = Gd[cp, ax_reg[i, q]]
                ms[p, q] = Md[cp, ax_reg[i, q]] if corrected else 0.0
        if slope6:
            for p in range(s):
                bvec[p] = Gd[ax_reg[i, p], zc]
            zz = Gd[zc, zc]
        else:
            # Z = j w X~_rate: b = Re(X~^H diag(j w) X~_r), Z^H Z = Re(X~_r^H diag(w^2) X~_r)
            mr = mbar[rc]
            for p in range(s):
                c = ax_reg[i, p]
                mc = mbar[c]
                bvec[p] = Gw[c, rc] - mr * Gw[c, 0] - mc * Gw[0, rc] + mc * mr * Gw[0, 0]
            zz = Gw2[rc, rc] - 2 * mr * Gw2[0, rc] + mr * mr * Gw2[0, 0]
        cond, solvable = fit_axis(A, bvec, s, a_inv, gamma, an, work, work2)
        trusted = (solvable and cond <= max_condition and one0 >= required and 2 * m > s)
        direct = False
        if corrected and trusted:
            # dof = tr(Omega) - tr(A^-1 M) cancels while the window is short (just after a
            # start): then A's last digits, amplified by the condition number, would show
            tr = 0.0
            for p in range(s):
                for q in range(s):
                    tr += a_inv[p, q] * ms[q, p]
            dof = trace - tr
            direct = not (dof > 0 and cond * trace < DIRECT_ABOVE * dof)
        if direct:
            _direct_axis(slope6, bias == 0, w, grid, idx_d, conj_d, idx_s, idx_b, Xr, Xi, Kr,
                         Ki, mbar, ax_reg, i, s, rc, zc, A, bvec, ms)
            cond, solvable = fit_axis(A, bvec, s, a_inv, gamma, an, work, work2)
            rss = _explicit_rss(slope6, w, Xr, Xi, mbar, ax_reg, i, s, rc, zc, gamma)
        else:
            # |Z - X gamma|^2 = Z^H Z - 2 gamma^T b + gamma^T A gamma, unless that cancels
            rss = zz
            for p in range(s):
                rss -= 2 * gamma[p] * bvec[p]
                for q in range(s):
                    rss += gamma[p] * A[p, q] * gamma[q]
            if not rss > RSS_FROM_MOMENTS * zz:
                rss = _explicit_rss(slope6, w, Xr, Xi, mbar, ax_reg, i, s, rc, zc, gamma)
        status, fit = bounds_axis(a_inv, s, rss, ms, trace, k0, m, corrected, cond,
                                  solvable, one0, required, max_condition, sig, work2)
        off = par_off[i]
        if status == OK:
            for p in range(s):
                held[off + p] = gamma[p] if math.isfinite(gamma[p]) else 0.0
        for p in range(s):
            out_val[row, off + p] = held[off + p]
            out_sig[row, off + p] = sig[p]
        out_status[row, i] = status
        out_cond[row, i] = cond
        out_fit[row, i] = fit


@njit(**_JIT)
def _direct_axis(slope6, mean_removed, w, grid, idx_d, conj_d, idx_s, idx_b, Xr, Xi, Kr, Ki,
                 mbar, ax_reg, i, s, rc, zc, A, bvec, ms):
    """A, b and the sandwich of axis i formed from the debiased spectra and the m x m
    kernel matrices (the live path's way; used where the moments cancel)."""
    m = w.size
    one0 = Xr[0, 0]
    w_safe = one0 if one0 > 0 else 1.0
    X = np.empty((m, s), dtype=np.complex128)
    Z = np.empty(m, dtype=np.complex128)
    for a in range(m):
        one = complex(Xr[a + 1, 0], Xi[a + 1, 0])
        for p in range(s):
            c = ax_reg[i, p]
            X[a, p] = complex(Xr[a + 1, c], Xi[a + 1, c]) - one * mbar[c]
        if slope6:
            Z[a] = complex(Xr[a + 1, zc], Xi[a + 1, zc]) - one * mbar[zc]
        else:
            Z[a] = 1j * w[a] * (complex(Xr[a + 1, rc], Xi[a + 1, rc]) - one * mbar[rc])
    for p in range(s):
        acc_b = 0.0
        for a in range(m):
            acc_b += (X[a, p].conjugate() * Z[a]).real
        bvec[p] = acc_b
        for q in range(s):
            acc = 0.0
            for a in range(m):
                acc += (X[a, p].conjugate() * X[a, q]).real
            A[p, q] = acc
    K = np.empty(Kr.size, dtype=np.complex128)
    for k in range(Kr.size):
        K[k] = complex(Kr[k], Ki[k])
    g = np.empty(m, dtype=np.complex128)
    kb = np.empty(m, dtype=np.complex128)
    px = np.zeros((m, s), dtype=np.complex128)
    qx = np.zeros((m, s), dtype=np.complex128)
    for a in range(m):
        g[a] = complex(Xr[a + 1, 0], Xi[a + 1, 0]) / w_safe
        kb[a] = K[3 * m - 1 + a] if grid else K[idx_b[a]]
        for b in range(m):
            if grid:
                pab = K[a - b] if a >= b else K[b - a].conjugate()
                qab = K[m + a + b]
            else:
                pab = K[idx_d[a, b]].conjugate() if conj_d[a, b] else K[idx_d[a, b]]
                qab = K[idx_s[a, b]]
            for p in range(s):
                px[a, p] += pab * X[b, p]
                qx[a, p] += qab * X[b, p].conjugate()
    sandwich(X, s, px, qx, g, kb, K[0].real, mean_removed, ms)


@njit(**_JIT)
def _explicit_rss(slope6, w, Xr, Xi, mbar, ax_reg, i, s, rc, zc, gamma):
    """``sum_a |Z_a - X~_a gamma|^2`` from the debiased spectra (X~ = X - One mbar^T)."""
    m = w.size
    # Z - X~ gamma = Z_raw - X gamma - One (mbar_z - mbar^T gamma), per bin
    rss = 0.0
    for a in range(m):
        one_r = Xr[a + 1, 0]
        one_i = Xi[a + 1, 0]
        if slope6:
            zr = Xr[a + 1, zc] - one_r * mbar[zc]
            zi = Xi[a + 1, zc] - one_i * mbar[zc]
        else:
            xr = Xr[a + 1, rc] - one_r * mbar[rc]
            xi = Xi[a + 1, rc] - one_i * mbar[rc]
            zr = -w[a] * xi  # j w X~
            zi = w[a] * xr
        for p in range(s):
            c = ax_reg[i, p]
            zr -= (Xr[a + 1, c] - one_r * mbar[c]) * gamma[p]
            zi -= (Xi[a + 1, c] - one_i * mbar[c]) * gamma[p]
        rss += zr * zr + zi * zi
    return rss


@njit(**_JIT)
def batch_run(t, signals, i0, i1, ci, cf, w, k_a, k_b, k_conj, idx_d, conj_d, idx_s, idx_b,
              ax_n, ax_reg, ax_out, par_off, fs, ist, act_v, act_x, hist_t, hist_u,
              slope_t, slope_y, ref, Xr, Xi, Kr, Ki, G, T, R, Gw, Gw2, held,
              out_t, out_raw, out_k, out_val, out_sig, out_status, out_cond, out_fit):
    """``ftr_batch`` over raw samples i0..i1-1, state carried in the arrays between calls.

    Per sample, as ``FourierRegression.update`` does it: screening (finite, in range,
    later than the last accepted), the actuator (delay by interpolation, first-order
    lag, restart after a gap, settling), the six-point slope (restart after a gap),
    then eq. 20 and the recursive moments; at each publish instant (the first
    transformed sample at or after each multiple of the publish period from the first
    one) every axis is solved and a history row written.

    Returns (rows written, index reached): the index is i1 unless the actuator's delay
    history is full, when the caller grows it and calls again from there.
    """
    slope6 = ci[CI_SLOPE6] == 1
    bias = ci[CI_BIAS]
    corrected = ci[CI_CORRECTED] == 1
    grid = ci[CI_GRID] == 1
    lam = cf[CF_LAMBDA]
    ts = cf[CF_TS]
    max_gap = cf[CF_MAX_GAP]
    delay = cf[CF_DELAY]
    lag = cf[CF_LAG]
    settling = cf[CF_SETTLING]
    period = cf[CF_PERIOD]
    max_rate = cf[CF_MAX_RATE]
    pwm_lo = cf[CF_PWM_LO]
    pwm_hi = cf[CF_PWM_HI]
    required = cf[CF_REQUIRED]
    max_condition = cf[CF_MAX_COND]
    identity = delay == 0.0 and lag == 0.0
    m = w.size
    n_sig = signals.shape[1]
    n_cols = Xr.shape[1]
    nk = Kr.size
    cap = hist_t.size
    # scratch, allocated once per call
    sig = np.empty(n_sig)
    y = np.empty(n_cols)
    xs = np.empty(n_sig)
    accel = np.empty(3)
    vnew = np.empty(4)
    pr = np.empty(m + 1)
    pi = np.empty(m + 1)
    kpr = np.empty(nk)
    kpi = np.empty(nk)
    krr = np.empty(nk)
    kri = np.empty(nk)
    hrr = np.empty(m)
    hri = np.empty(m)
    u = np.empty(n_cols)
    v = np.empty(T_COLS)
    uw = np.empty(T_COLS)
    uw2 = np.empty(T_COLS)
    pdr = np.empty(m)
    pdi = np.empty(m)
    psr = np.empty(2 * m)
    psi = np.empty(2 * m)
    s_max = ax_reg.shape[1]
    mbar = np.empty(n_cols)
    Gd = np.empty((n_cols, n_cols))
    Md = np.empty((T_COLS, T_COLS))
    beta = np.empty(T_COLS)
    rk = np.empty(T_COLS)
    A = np.empty((s_max, s_max))
    bvec = np.empty(s_max)
    a_inv = np.empty((s_max, s_max))
    an = np.empty((s_max, s_max))
    gamma = np.empty(s_max)
    ms = np.empty((s_max, s_max))
    sigv = np.empty(s_max)
    work = np.empty((s_max, 2 * s_max))
    work2 = np.empty((1, s_max))
    rows = 0
    for i in range(i0, i1):
        if delay > 0 and ist[IS_HIST_N] >= cap:
            return rows, i
        ti = t[i]
        # -- screening (sample_is_usable)
        ok = math.isfinite(ti) and ti > fs[FS_LAST_RAW_T]
        if ok:
            for c in range(3):
                if not abs(signals[i, c]) <= max_rate:
                    ok = False
            for c in range(3, n_sig):
                x = signals[i, c]
                if not (x >= pwm_lo and x <= pwm_hi):
                    ok = False
        if not ok:
            ist[IS_REJECTED] += 1
            continue
        fs[FS_LAST_RAW_T] = ti
        ist[IS_ACCEPTED] += 1
        for c in range(n_sig):
            sig[c] = signals[i, c]
        # -- actuator (ActuatorModel.update)
        if ist[IS_ACT_HAS_LAST] == 1 and ti - fs[FS_ACT_LAST_T] > max_gap:
            ist[IS_ACT_HAS_LAST] = 0
            ist[IS_ACT_STARTED] = 0
            ist[IS_HIST_N] = 0
            ist[IS_HIST_HEAD] = 0
        if ist[IS_ACT_STARTED] == 0:
            fs[FS_ACT_START_T] = ti
            ist[IS_ACT_STARTED] = 1
        settled = ti - fs[FS_ACT_START_T] >= settling
        if not identity:
            if delay == 0.0:
                for c in range(4):
                    vnew[c] = sig[3 + c]
            else:
                # append, then drop what is older than the last sample at or before t - delay
                slot = (ist[IS_HIST_HEAD] + ist[IS_HIST_N]) % cap
                hist_t[slot] = ti
                for c in range(4):
                    hist_u[slot, c] = sig[3 + c]
                ist[IS_HIST_N] += 1
                target = ti - delay
                while ist[IS_HIST_N] > 1 and hist_t[(ist[IS_HIST_HEAD] + 1) % cap] <= target:
                    ist[IS_HIST_HEAD] = (ist[IS_HIST_HEAD] + 1) % cap
                    ist[IS_HIST_N] -= 1
                h0 = ist[IS_HIST_HEAD]
                t0 = hist_t[h0]
                if target <= t0:
                    for c in range(4):
                        vnew[c] = hist_u[h0, c]
                else:
                    h1 = (h0 + 1) % cap
                    frac = (target - t0) / (hist_t[h1] - t0)
                    for c in range(4):
                        vnew[c] = hist_u[h0, c] + frac * (hist_u[h1, c] - hist_u[h0, c])
            if lag > 0 and ist[IS_ACT_HAS_LAST] == 1:
                h = ti - fs[FS_ACT_LAST_T]
                a = math.exp(-h / lag)
                one_minus_a = 1.0 - a
                gain_new = 1.0 - lag * one_minus_a / h
                for c in range(4):
                    act_x[c] = a * act_x[c] + (one_minus_a * act_v[c]
                                               + gain_new * (vnew[c] - act_v[c]))
                    act_v[c] = vnew[c]
            else:
                for c in range(4):
                    act_x[c] = vnew[c]
                    act_v[c] = vnew[c]
            fs[FS_ACT_LAST_T] = ti
            ist[IS_ACT_HAS_LAST] = 1
            for c in range(4):
                sig[3 + c] = act_x[c]
        if not settled:
            continue
        # -- slope (Slope6.update) or the samples themselves (jw)
        y[0] = 1.0
        if slope6:
            count = ist[IS_SLOPE_COUNT]
            head = ist[IS_SLOPE_HEAD]
            if count > 0 and ti - slope_t[(head + 5) % 6] > max_gap:
                count = 0
                head = 0
            slope_t[head] = ti
            for c in range(n_sig):
                slope_y[head, c] = sig[c]
            head = (head + 1) % 6
            count += 1
            ist[IS_SLOPE_COUNT] = count
            ist[IS_SLOPE_HEAD] = head
            if count < 6:
                continue
            tau = slope_window(slope_t, slope_y, ti, 3, xs, accel)
            for c in range(n_sig):
                y[1 + c] = xs[c]
            for c in range(3):
                y[1 + n_sig + c] = accel[c]
        else:
            tau = ti
            for c in range(n_sig):
                y[1 + c] = sig[c]
        # -- eq. 20 and the moments, on data shifted by the first transformed sample
        if ist[IS_TRANSFORMED] == 0:
            decay = 0.0
            for c in range(n_cols - 1):
                ref[c] = y[1 + c]
            fs[FS_TAU0] = tau
            ist[IS_PUBLISH_K] = 0
        else:
            decay = lam ** ((tau - fs[FS_LAST_TAU]) / ts)
        fs[FS_LAST_TAU] = tau
        ist[IS_TRANSFORMED] += 1
        for c in range(n_cols - 1):
            y[1 + c] -= ref[c]
        _moments_step(tau, y, decay, w, grid, slope6, k_a, k_b, k_conj, idx_d, conj_d, idx_s,
                      idx_b, Xr, Xi, Kr, Ki, G, T, R, Gw, Gw2, pr, pi, kpr, kpi, krr, kri,
                      hrr, hri, u, v, uw, uw2, pdr, pdi, psr, psi)
        # -- publish: the first sample at or after each grid time tau0 + k * period
        k = ist[IS_PUBLISH_K]
        if tau >= fs[FS_TAU0] + period * k - 1e-12:
            _solve_moments(slope6, bias, corrected, required, max_condition, w, grid, idx_d,
                           conj_d, idx_s, idx_b, Xr, Xi, Kr, Ki, G, T, R, Gw, Gw2, ref, ax_n,
                           ax_reg, ax_out, par_off, held, rows, out_val, out_sig, out_status,
                           out_cond, out_fit, mbar, Gd, Md, beta, rk, A, bvec, a_inv, an, gamma,
                           ms, sigv, work, work2)
            out_t[rows] = tau
            out_raw[rows] = i
            out_k[rows] = k
            rows += 1
            jump = int((tau - fs[FS_TAU0]) / period) - 1
            k = jump if jump > k + 1 else k + 1
            while fs[FS_TAU0] + period * k - 1e-12 <= tau:
                k += 1
            ist[IS_PUBLISH_K] = k
    return rows, i1
