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

- small dense linear algebra for the per-axis solves: eigenvalue extremes
  (Householder + implicit QL, or Jacobi across a block of instants), Cholesky and
  Gauss-Jordan inverses, all on planes of one scratch array;
- ``fit_axis`` and ``bounds_axis``: eqs. 24-25 and the corrected bounds of one axis
  from its normal equations, shared by both paths;
- ``transform_step`` and ``solve_direct``: the live ``FourierRegression``'s eq. 20
  update and its direct solve (spectra, kernel matrices, residuals, as written);
- ``slope_window``: the six-point slope (eq. 19) of one window;
- ``monitor_step`` and ``multisine_at``: the excitation's per-sample pieces, the check
  against it (``gcs.estimator.instrument``: its band filter and eq. 20) and the
  multisine at one instant (``gcs.estimator.multisine``), each about a microsecond where
  numpy's small calls took 20 and 6;
- ``front_step``: the sample front end every estimator shares (screening, actuator,
  settling, slope; ``gcs.estimator.preprocess``), in strict arithmetic, inlined into its
  three drivers: ``front_sample`` (the live estimators, a sample a call), ``front_run``
  (a record into arrays) and ``batch_run``;
- ``block_transforms``: eq. 20 without forgetting over blocks of a record, on a dense
  grid of bins, for the identification of a vehicle that is not ours;
- ``batch_run``: ``ftr_batch``'s whole pipeline over a chunk of raw samples: the
  front end, then ``_moments_run`` (eq. 20, the recursive moments, the publish
  instants' solves) whose sums over bins may reassociate; a separate implementation of
  eqs. 20-25 from the live path's, so that the tests cross-check the two.

Arrays in, arrays out: no Python object crosses the boundary. Everything is compiled
on first use (about a minute) and cached on disk (numba ``cache=True``; ``make``
compiles it at install with ``gcs.estimator.ftr.compile_kernels``, which also compiles
``batch_run`` ahead of time, ``gcs.estimator.ahead``, so a new ``gcs estimate`` process
need not start numba);
``error_model="numpy"`` gives IEEE results (inf, nan) where numpy would, instead of
exceptions.

Cost model (measured): passing an array to a compiled call, or making a view of one,
costs an atomic reference-count update (~10 ns a pair); at 540,000 calls an hour the
hot paths therefore take few, packed arrays, and small matrices live on planes of one
scratch array (``M[P_A]``, ``V[V_GAMMA]``) instead of being passed or sliced.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Status codes of the kernels' outputs and their names (``STATUS_NAMES[code]``), kept
# here: compiled code is cached per source file, so it must not depend on constants
# defined in another module (a change there would not invalidate the cache).
WARMING_UP, UNEXCITED, OK = 0, 1, 2
STATUS_NAMES = ("warming_up", "unexcited", "ok")

_JIT = dict(cache=True, error_model="numpy", nogil=True)
# Small helpers are inlined into their callers: a call passing arrays costs an atomic
# reference-count update per array, which dominated the loops before.
_INLINE = dict(_JIT, inline="always")


# -- small dense linear algebra on scratch planes ----------------------------------------
# Planes of the matrix scratch M (each at least s x 2s) and rows of the vector scratch V.
P_A, P_AINV, P_AN, P_MS, P_WORK, P_EIG, P_GD, P_MD = range(8)
M_PLANES = 8
V_B, V_GAMMA, V_SIG, V_NORM, V_COV, V_MBAR, V_BETA, V_RK = range(8)
V_ROWS = 8


@njit(**_INLINE)
def eig_extremes(M, p, n):
    """(smallest, largest) eigenvalue of the symmetric n x n matrix ``M[p]`` (overwritten):
    Householder reduction to tridiagonal form, then implicit QL with shifts, eigenvalues
    only (EISPACK tred2/tql1, as LAPACK's dsytrd/dsterf)."""
    d = np.empty(n)
    e = np.empty(n)
    # -- tridiagonalize (lower triangle used)
    for i in range(n - 1, 0, -1):
        l = i - 1
        h = 0.0
        if l > 0:
            scale = 0.0
            for k in range(l + 1):
                scale += abs(M[p, i, k])
            if scale == 0.0:
                e[i] = M[p, i, l]
            else:
                for k in range(l + 1):
                    M[p, i, k] /= scale
                    h += M[p, i, k] * M[p, i, k]
                f = M[p, i, l]
                g = -math.sqrt(h) if f >= 0.0 else math.sqrt(h)
                e[i] = scale * g
                h -= f * g
                M[p, i, l] = f - g
                f = 0.0
                for j in range(l + 1):
                    g = 0.0
                    for k in range(j + 1):
                        g += M[p, j, k] * M[p, i, k]
                    for k in range(j + 1, l + 1):
                        g += M[p, k, j] * M[p, i, k]
                    e[j] = g / h
                    f += e[j] * M[p, i, j]
                hh = f / (h + h)
                for j in range(l + 1):
                    f = M[p, i, j]
                    g = e[j] - hh * f
                    e[j] = g
                    for k in range(j + 1):
                        M[p, j, k] -= f * e[k] + g * M[p, i, k]
        else:
            e[i] = M[p, i, l]
        d[i] = h
    for i in range(n):
        d[i] = M[p, i, i]
    # -- implicit QL on the tridiagonal (d, e)
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    for l in range(n):
        for _iteration in range(60):
            m = l
            while m < n - 1:
                dd = abs(d[m]) + abs(d[m + 1])
                if abs(e[m]) <= 1e-16 * dd:
                    break
                m += 1
            if m == l:
                break
            g = (d[l + 1] - d[l]) / (2.0 * e[l])
            r = math.hypot(g, 1.0)
            g = d[m] - d[l] + e[l] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            q = 0.0
            i = m - 1
            underflow = False
            while i >= l:
                f = s * e[i]
                b = c * e[i]
                r = math.hypot(f, g)
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= q
                    e[m] = 0.0
                    underflow = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - q
                r = (d[i] - g) * s + 2.0 * c * b
                q = s * r
                d[i + 1] = g + q
                g = c * r - b
                i -= 1
            if underflow:
                continue
            d[l] -= q
            e[l] = g
            e[m] = 0.0
    lo = d[0]
    hi = d[0]
    for i in range(1, n):
        lo = min(lo, d[i])
        hi = max(hi, d[i])
    return lo, hi


@njit(**_INLINE)
def spd_inverse(M, src, dst, wk, n):
    """``M[dst] = inverse(M[src])`` for a symmetric positive definite n x n matrix, by
    Cholesky (``M[wk]`` scratch); False (``M[dst]`` undefined) if a pivot is not
    positive."""
    for j in range(n):
        acc = M[src, j, j]
        for k in range(j):
            acc -= M[wk, j, k] * M[wk, j, k]
        if not acc > 0.0:
            return False
        M[wk, j, j] = math.sqrt(acc)
        for i in range(j + 1, n):
            acc = M[src, i, j]
            for k in range(j):
                acc -= M[wk, i, k] * M[wk, j, k]
            M[wk, i, j] = acc / M[wk, j, j]
    # W = L^-1 (lower), kept transposed in columns n.. of the scratch: W[i, j] at (j, n + i)
    for j in range(n):
        M[wk, j, n + j] = 1.0 / M[wk, j, j]
        for i in range(j + 1, n):
            acc = 0.0
            for k in range(j, i):
                acc -= M[wk, i, k] * M[wk, j, n + k]
            M[wk, j, n + i] = acc / M[wk, i, i]
    # inverse = W^T W
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(j, n):
                acc += M[wk, i, n + k] * M[wk, j, n + k]
            M[dst, i, j] = acc
            M[dst, j, i] = acc
    return True


@njit(**_INLINE)
def invert(M, src, dst, wk, n):
    """``M[dst] = inverse(M[src])`` by Gauss-Jordan elimination with partial pivoting
    (``M[wk]``: n x 2n scratch)."""
    for i in range(n):
        for j in range(n):
            M[wk, i, j] = M[src, i, j]
            M[wk, i, n + j] = 1.0 if i == j else 0.0
    for col in range(n):
        piv = col
        best = abs(M[wk, col, col])
        for r in range(col + 1, n):
            if abs(M[wk, r, col]) > best:
                best = abs(M[wk, r, col])
                piv = r
        if piv != col:
            for j in range(2 * n):
                tmp = M[wk, col, j]
                M[wk, col, j] = M[wk, piv, j]
                M[wk, piv, j] = tmp
        inv_p = 1.0 / M[wk, col, col]
        for j in range(2 * n):
            M[wk, col, j] *= inv_p
        for r in range(n):
            if r != col:
                f = M[wk, r, col]
                if f != 0.0:
                    for j in range(2 * n):
                        M[wk, r, j] -= f * M[wk, col, j]
    for i in range(n):
        for j in range(n):
            M[dst, i, j] = M[wk, i, n + j]


@njit(**_INLINE)
def _trace_product(M, pa, pb, n):
    """tr(M[pa] M[pb]) for n x n planes."""
    tr = 0.0
    for p in range(n):
        for q in range(n):
            tr += M[pa, p, q] * M[pb, q, p]
    return tr


# -- eqs. 24-25 for one axis -------------------------------------------------------------
@njit(**_INLINE)
def normal_equations(X, Z, s, m, V, M):
    """Eq. 24's normal equations of the first ``s`` columns of X (m bins) against Z:
    ``M[P_A] = Re(X^H X)``, ``V[V_B] = Re(X^H Z)``."""
    for p in range(s):
        acc_b = 0.0
        for a in range(m):
            acc_b += (X[a, p].conjugate() * Z[a]).real
        V[V_B, p] = acc_b
        for q in range(s):
            acc = 0.0
            for a in range(m):
                acc += (X[a, p].conjugate() * X[a, q]).real
            M[P_A, p, q] = acc


@njit(**_JIT)
def fit_axis(M, V, n):
    """eq. 24 on column-normalized normal equations ``M[P_A] gamma = V[V_B]``: fills
    ``M[P_AINV]`` ([Re X^H X]^-1), ``M[P_AN]`` (the normalized matrix) and ``V[V_GAMMA]``;
    returns (condition number, solvable).

    The condition number is that of the normalized information matrix (collinearity,
    not units); above 1e12 the system is not solved (the identity stands in, so nothing
    overflows) and the caller flags the axis.
    """
    scale_ok = True
    for i in range(n):
        d = M[P_A, i, i]
        if not (d > 1e-300 and math.isfinite(d)):
            scale_ok = False
    for i in range(n):
        V[V_NORM, i] = 1.0 / math.sqrt(M[P_A, i, i]) if scale_ok else 1.0
    finite = True
    for i in range(n):
        for j in range(n):
            v = M[P_A, i, j] * V[V_NORM, i] * V[V_NORM, j]
            M[P_AN, i, j] = v
            M[P_EIG, i, j] = v
            if not math.isfinite(v):
                finite = False
    if finite:
        lo, hi = eig_extremes(M, P_EIG, n)
        cond = hi / lo if lo > 0.0 else np.inf
    else:
        cond = np.inf
    if not scale_ok:
        cond = np.inf
    solvable = math.isfinite(cond) and cond < 1e12
    if not solvable:
        for i in range(n):
            for j in range(n):
                M[P_EIG, i, j] = 1.0 if i == j else 0.0
        invert(M, P_EIG, P_AINV, P_WORK, n)
    elif not spd_inverse(M, P_AN, P_AINV, P_WORK, n):
        invert(M, P_AN, P_AINV, P_WORK, n)
    for i in range(n):
        for j in range(n):
            M[P_AINV, i, j] *= V[V_NORM, i] * V[V_NORM, j]
    for i in range(n):
        g = 0.0
        for j in range(n):
            g += M[P_AINV, i, j] * V[V_B, j]
        V[V_GAMMA, i] = g
    return cond, solvable


@njit(**_INLINE)
def bounds_axis(M, V, n, rss, trace, k0, m_bins, corrected, cond, solvable, n_eff,
                required, max_condition):
    """Status, sigmas (``V[V_SIG]``) and fit error of one axis (ftr module doc, items
    3-4) from ``M[P_AINV]`` and the sandwich's middle ``M[P_MS]``: ``sigma^2 A^-1 M A^-1``
    with ``sigma^2 = RSS / (tr(Omega) - tr(A^-1 M))``, or eq. 25. Returns (status, fit)."""
    if corrected:
        dof = trace - _trace_product(M, P_AINV, P_MS, n)
        sigma2 = rss / dof if dof > 0 else np.inf
        for i in range(n):
            acc = 0.0
            for j in range(n):
                row = 0.0
                for l in range(n):
                    row += M[P_MS, j, l] * M[P_AINV, l, i]
                acc += M[P_AINV, i, j] * row
            V[V_COV, i] = sigma2 * acc
    else:
        dof25 = m_bins - n
        sigma2_25 = rss / dof25 if dof25 > 0 else np.inf
        for i in range(n):
            V[V_COV, i] = sigma2_25 * M[P_AINV, i, i]
        sigma2 = rss / ((2 * m_bins - n) * max(k0, 1e-300) / 2)
    status = OK
    if cond > max_condition or not solvable:
        status = UNEXCITED
    if n_eff < required or 2 * m_bins <= n:
        status = WARMING_UP
    finite_cov = True
    for i in range(n):
        if not (math.isfinite(V[V_COV, i]) and V[V_COV, i] >= 0):
            finite_cov = False
    for i in range(n):
        good = status == OK and finite_cov
        V[V_SIG, i] = math.sqrt(abs(V[V_COV, i])) if good else np.inf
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
def sandwich(X, s, px, qx, g, kb, k0, mean_removed, M):
    """``M[P_MS] = 1/2 Re(X^H P~ X + X^H Q~ conj(X))`` for the s columns of X (m x s)
    given ``px = P X`` and ``qx = Q conj(X)``; with the mean removal the rank-one terms
    of ``P~ = P - k g^H - g k^H + k0 g g^H`` (Q~ likewise with transposes) are applied
    after the projection (h = X^H g, kx = X^H k), so no m x m correction is formed."""
    m = X.shape[0]
    h = np.zeros(s, dtype=np.complex128)
    kx = np.zeros(s, dtype=np.complex128)
    if mean_removed:
        for p in range(s):
            for a in range(m):
                xc = X[a, p].conjugate()
                h[p] += xc * g[a]
                kx[p] += xc * kb[a]
    for p in range(s):
        for q in range(s):
            xpx = 0.0j
            xqx = 0.0j
            for a in range(m):
                xc = X[a, p].conjugate()
                xpx += xc * px[a, q]
                xqx += xc * qx[a, q]
            if mean_removed:
                xpx = (xpx - kx[p] * h[q].conjugate() - h[p] * kx[q].conjugate()
                       + k0 * h[p] * h[q].conjugate())
                xqx = xqx - kx[p] * h[q] - h[p] * kx[q] + k0 * h[p] * h[q]
            M[P_MS, p, q] = 0.5 * (xpx + xqx).real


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
    Mx = np.zeros((M_PLANES, s_max, 2 * s_max))
    V = np.zeros((V_ROWS, s_max))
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
        normal_equations(X, Z, s, m, V, Mx)
        cond, solvable = fit_axis(Mx, V, s)
        rss = 0.0
        for a in range(m):
            r = Z[a]
            for p in range(s):
                r -= X[a, p] * V[V_GAMMA, p]
            rss += (r * r.conjugate()).real
        if corrected:
            for q in range(s):
                pq = ax_pos[i, free[q]]
                for a in range(m):
                    px_sel[a, q] = px[a, pq]
                    qx_sel[a, q] = qx[a, pq]
            sandwich(X, s, px_sel, qx_sel, g, kb, k0, mean_removed, Mx)
        status, fit = bounds_axis(Mx, V, s, rss, trace, k0, m, corrected, cond, solvable,
                                  weight, required, max_condition)
        for j in range(ax_n[i]):
            if fixed[off + j]:
                out_val[off + j] = fixed_val[off + j]
                out_sig[off + j] = fixed_sig[off + j]
        for jj in range(s):
            j = free[jj]
            gj = V[V_GAMMA, jj]
            out_val[off + j] = gj if math.isfinite(gj) else 0.0
            out_sig[off + j] = V[V_SIG, jj]
        out_status[i] = status
        out_cond[i] = cond
        out_fit[i] = fit


@njit(**_INLINE)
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
def block_transforms(t, y, t_ref, w0, dw, m, block, out):
    """eq. 20 without forgetting, per block of samples, on equally spaced bins
    ``w_a = w0 + a dw`` (a < m): ``out[b, a, c] += y[i, c] exp(-j w_a (t_i - t_ref))`` for
    each sample i of block ``block[i]`` (-1: none). The bin phasors are rotated from the
    first one (two trigonometric calls a sample, not m): the identification's dense grids
    over whole records (``gcs.estimator.identify``)."""
    n_cols = y.shape[1]
    for i in range(t.size):
        b = block[i]
        if b < 0:
            continue
        tau = t[i] - t_ref
        p = complex(math.cos(w0 * tau), -math.sin(w0 * tau))
        step = complex(math.cos(dw * tau), -math.sin(dw * tau))
        for a in range(m):
            for c in range(n_cols):
                out[b, a, c] += p * y[i, c]
            p *= step


# -- the excitation's per-sample pieces --------------------------------------------------
@njit(**_JIT)
def monitor_step(sos, zi, x, t, decay, w, y, spectra):
    """One sample of ``gcs.estimator.instrument.ExcitationMonitor``, in place: the
    channels ``x`` (the 4 commands, then the 4 excitations, us) through the band filter's
    second-order sections ``sos`` (transposed direct form II, the arithmetic of
    ``scipy.signal.sosfilt``; ``zi`` (sections, 2, channels) its state) into
    ``y[1:]`` (``y[0]`` is the constant 1 of the mean removal), then eq. 20 for every
    column: ``X = d X + y exp(-j w t)`` at w = 0 (row 0) and the bins ``w``."""
    for c in range(x.size):
        v = x[c]
        for k in range(sos.shape[0]):
            out = sos[k, 0] * v + zi[k, 0, c]
            zi[k, 0, c] = sos[k, 1] * v - sos[k, 4] * out + zi[k, 1, c]
            zi[k, 1, c] = sos[k, 2] * v - sos[k, 5] * out
            v = out
        y[1 + c] = v
    n_cols = y.size
    for c in range(n_cols):
        spectra[0, c] = spectra[0, c] * decay + y[c]
    for a in range(w.size):
        ph = w[a] * t
        p = complex(math.cos(ph), -math.sin(ph))
        for c in range(n_cols):
            spectra[a + 1, c] = spectra[a + 1, c] * decay + p * y[c]


@njit(**_JIT)
def multisine_at(t, period_s, terms, scale, out):
    """A multisine at the one instant ``t`` (s), in place: ``out[j] = scale[j] * sum over
    input j's components i of a_i sin(2 pi k_i s + phi_i)``, ``s = (t mod T) / T``
    (``gcs.estimator.multisine``), with the components' ``terms`` packed in rows: k,
    phi, a and the input (as a float)."""
    s = (t % period_s) / period_s
    for j in range(out.size):
        out[j] = 0.0
    for i in range(terms.shape[1]):
        phase = 2.0 * math.pi * (s * terms[0, i]) + terms[1, i]
        out[int(terms[3, i])] += terms[2, i] * math.sin(phase)
    for j in range(out.size):
        out[j] *= scale[j]

# -- the batch path ----------------------------------------------------------------------
# Float state (fs) and integer state (ist) slots of ``batch_run``.
FS_LAST_RAW_T, FS_ACT_LAST_T, FS_ACT_START_T, FS_LAST_TAU, FS_TAU0 = 0, 1, 2, 3, 4
FS_SIZE = 5
(IS_ACCEPTED, IS_REJECTED, IS_ACT_HAS_LAST, IS_ACT_STARTED, IS_HIST_N, IS_HIST_HEAD,
 IS_SLOPE_COUNT, IS_SLOPE_HEAD, IS_TRANSFORMED, IS_PUBLISH_K) = range(10)
IS_SIZE = 10
# Float settings (cf) and integer settings (ci).
(CF_LAMBDA, CF_TS, CF_MAX_GAP, CF_DELAY, CF_LAG, CF_SETTLING, CF_PERIOD, CF_MAX_COND,
 CF_REQUIRED, CF_MAX_RATE, CF_PWM_LO, CF_PWM_HI, CF_FIT_FROM) = range(13)
CF_SIZE = 13
CI_SLOPE6, CI_BIAS, CI_CORRECTED, CI_GRID = range(4)
CI_SIZE = 4
T_COLS = 8  # One and the 7 signals: the columns the sandwich can involve
SEED_EVERY = 8  # bin phasors are computed directly every this many bins (grid layout)
BLOCK = 256
"""Publish instants whose condition numbers are computed together (vectorized)."""
DEFER_BELOW = 1e10
"""An axis whose condition number is surely below this (``s tr(An^-1)``, an upper
bound) is solved at once and its condition number (hence its status) settled with its
block; otherwise at once, exactly (it may be unsolvable, > 1e12)."""
DIRECT_ABOVE = 1e4
"""Where ``cond * tr(Omega) / dof`` exceeds this (a window of a fraction of a second:
the fit absorbs nearly all the noise dimensions), an axis is solved from the spectra
and the kernel matrices directly, as the live path does, instead of from the moments."""
RSS_FROM_MOMENTS = 1e-4
"""Below this fraction of Z^H Z the residual is formed from the spectra instead of
``Z^H Z - 2 gamma^T b + gamma^T A gamma`` (which then cancels to more than ~4 digits:
a nearly exact fit, as right after warm-up)."""
_FAST = dict(_JIT, fastmath={"reassoc", "contract"})  # sums over bins may reassociate


# -- the sample front end, one implementation for every driver -----------------------------
# What every estimator does to a raw sample before eq. 20 (``gcs.estimator.preprocess``):
# screening, the actuator, settling, the six-point slope (eq. 19). ``front_step`` is inlined
# into ``batch_run`` (``ftr_batch``), ``front_sample`` (the live estimators, a sample a
# call) and ``front_run`` (a whole record, for RLS and the actuator's identification), so
# the three drivers cannot disagree. What came of a sample:
FRONT_REJECTED, FRONT_FULL, FRONT_UNSETTLED, FRONT_FILLING, FRONT_READY = range(5)
"""Refused by the screening; not taken (the delay history is full: grow it and call
again); accepted while the motors' state is still a guess (within the actuator's settling
time of a start or a gap); settled, filling the slope window; an aligned sample out."""


@njit(**_INLINE)
def front_step(ti, signals, i, slope6, cf, fs, ist, act_v, act_x, hist_t, hist_u, slope_t,
               slope_y, sig, xs, accel):
    """One raw sample (``signals[i]`` at time ``ti``) through the front end, its state in
    the arrays (slots ``FS_*`` / ``IS_*``; settings ``CF_*``). Returns (code, tau): with
    ``FRONT_READY`` the aligned sample is ``tau``, ``xs`` (the moment-matched signals) and
    ``accel`` (the slopes; with the jw derivative tau is ti and xs the signals); from
    ``FRONT_UNSETTLED`` on, ``sig`` holds the sample through the actuator."""
    max_gap = cf[CF_MAX_GAP]
    delay = cf[CF_DELAY]
    lag = cf[CF_LAG]
    n_sig = signals.shape[1]
    cap = hist_t.size
    if delay > 0 and ist[IS_HIST_N] >= cap:
        return FRONT_FULL, ti
    # -- screening: finite, in physical range, later than the last accepted sample
    ok = math.isfinite(ti) and ti > fs[FS_LAST_RAW_T]
    if ok:
        max_rate = cf[CF_MAX_RATE]
        for c in range(3):
            if not abs(signals[i, c]) <= max_rate:  # False for NaN too
                ok = False
        pwm_lo = cf[CF_PWM_LO]
        pwm_hi = cf[CF_PWM_HI]
        for c in range(3, n_sig):
            x = signals[i, c]
            if not (x >= pwm_lo and x <= pwm_hi):
                ok = False
    if not ok:
        ist[IS_REJECTED] += 1
        return FRONT_REJECTED, ti
    fs[FS_LAST_RAW_T] = ti
    ist[IS_ACCEPTED] += 1
    for c in range(n_sig):
        sig[c] = signals[i, c]
    # -- the actuator exp(-s delay) / (1 + s lag) on the motor columns
    # (``gcs.estimator.actuator``), restarted after a gap
    if ist[IS_ACT_HAS_LAST] == 1 and ti - fs[FS_ACT_LAST_T] > max_gap:
        ist[IS_ACT_HAS_LAST] = 0
        ist[IS_ACT_STARTED] = 0
        ist[IS_HIST_N] = 0
        ist[IS_HIST_HEAD] = 0
    if ist[IS_ACT_STARTED] == 0:
        fs[FS_ACT_START_T] = ti
        ist[IS_ACT_STARTED] = 1
    settled = ti - fs[FS_ACT_START_T] >= cf[CF_SETTLING]
    if not (delay == 0.0 and lag == 0.0):
        if delay > 0.0:
            # append, then drop what is older than the last sample at or before t - delay,
            # and interpolate at t - delay (held at the first value before the start)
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
            if target > t0:
                h1 = (h0 + 1) % cap
                frac = (target - t0) / (hist_t[h1] - t0)
                for c in range(4):
                    sig[3 + c] = hist_u[h0, c] + frac * (hist_u[h1, c] - hist_u[h0, c])
            else:
                for c in range(4):
                    sig[3 + c] = hist_u[h0, c]
        if lag > 0 and ist[IS_ACT_HAS_LAST] == 1:
            # exact for an input linear between samples:
            # x_k = a x_{k-1} + (1 - a) v_{k-1} + (v_k - v_{k-1}) (1 - lag (1 - a) / h)
            h = ti - fs[FS_ACT_LAST_T]
            a = math.exp(-h / lag)
            one_minus_a = 1.0 - a
            gain_new = 1.0 - lag * one_minus_a / h
            for c in range(4):
                v = sig[3 + c]
                act_x[c] = a * act_x[c] + (one_minus_a * act_v[c] + gain_new * (v - act_v[c]))
                act_v[c] = v
        else:
            for c in range(4):
                act_x[c] = sig[3 + c]
                act_v[c] = sig[3 + c]
        fs[FS_ACT_LAST_T] = ti
        ist[IS_ACT_HAS_LAST] = 1
        for c in range(4):
            sig[3 + c] = act_x[c]
    if not settled:
        return FRONT_UNSETTLED, ti
    if not slope6:
        for c in range(n_sig):
            xs[c] = sig[c]
        return FRONT_READY, ti
    # -- the six-point slope (eq. 19), restarted after a gap
    count = ist[IS_SLOPE_COUNT]
    head = ist[IS_SLOPE_HEAD]
    if count > 0 and ti - slope_t[(head + 5) % 6] > max_gap:
        count = 0
        head = 0
    slope_t[head] = ti
    for c in range(n_sig):
        slope_y[head, c] = sig[c]
    ist[IS_SLOPE_HEAD] = (head + 1) % 6
    ist[IS_SLOPE_COUNT] = count + 1
    if count + 1 < 6:
        return FRONT_FILLING, ti
    return FRONT_READY, slope_window(slope_t, slope_y, ti, 3, xs, accel)


@njit(**_JIT)
def front_sample(ti, signals, slope6, cf, fs, ist, act_v, act_x, hist_t, hist_u, slope_t,
                 slope_y, sig, xs, accel):
    """``front_step`` of the sample ``signals[0]``: the live estimators' driver."""
    return front_step(ti, signals, 0, slope6, cf, fs, ist, act_v, act_x, hist_t, hist_u,
                      slope_t, slope_y, sig, xs, accel)


@njit(**_JIT)
def front_run(t, signals, i0, i1, slope6, cf, fs, ist, act_v, act_x, hist_t, hist_u,
              slope_t, slope_y, out_tau, out_xs, out_accel, out_raw):
    """``front_step`` over raw samples i0..i1-1 (a record's driver): the aligned samples
    into ``out_*`` (at least i1 - i0 rows; ``out_raw`` the index of the raw sample that
    completed each). Returns (aligned samples written, index reached): the index is i1
    unless the delay history is full (grow it and call again from there)."""
    n_sig = signals.shape[1]
    sig = np.empty(n_sig)
    xs = np.empty(n_sig)
    accel = np.empty(3)
    n = 0
    for i in range(i0, i1):
        code, tau = front_step(t[i], signals, i, slope6, cf, fs, ist, act_v, act_x, hist_t,
                               hist_u, slope_t, slope_y, sig, xs, accel)
        if code == FRONT_FULL:
            return n, i
        if code != FRONT_READY:
            continue
        out_tau[n] = tau
        for c in range(n_sig):
            out_xs[n, c] = xs[c]
        for c in range(3):
            out_accel[n, c] = accel[c] if slope6 else 0.0
        out_raw[n] = i
        n += 1
    return n, i1


# Scratch rows of ``_moments_step`` (one 2-D array, so one argument).
(SC_PR, SC_PI, SC_KPR, SC_KPI, SC_KRR, SC_KRI, SC_HRR, SC_HRI, SC_U, SC_V, SC_UW, SC_UW2,
 SC_PDR, SC_PDI, SC_PSR, SC_PSI) = range(16)
SC_ROWS = 16
# Planes of the moments array ``mom`` (C x C each; T, Gw, Gw2 use T_COLS x T_COLS, R a row).
MOM_G, MOM_T, MOM_GW, MOM_GW2, MOM_R = range(5)
MOM_PLANES = 5


@njit(**_INLINE)
def _bin_phasors(w, tau, grid, sc):
    """exp(-j w tau) for the bins (sc rows SC_PR + j SC_PI); on an equally spaced grid
    only every SEED_EVERY-th directly and the rest by steps of exp(-j dw tau) from it
    (phase error a few 1e-13 rad, the size of the rounding of w*tau itself after an hour)."""
    m = w.size
    if grid and m > 1:
        dw = (w[m - 1] - w[0]) / (m - 1)
        ph = dw * tau
        sr = math.cos(ph)
        si = -math.sin(ph)
        for a in range(m):
            if a % SEED_EVERY == 0:
                ph = w[a] * tau
                sc[SC_PR, a] = math.cos(ph)
                sc[SC_PI, a] = -math.sin(ph)
            else:
                pr = sc[SC_PR, a - 1]
                pi = sc[SC_PI, a - 1]
                sc[SC_PR, a] = pr * sr - pi * si
                sc[SC_PI, a] = pr * si + pi * sr
    else:
        for a in range(m):
            ph = w[a] * tau
            sc[SC_PR, a] = math.cos(ph)
            sc[SC_PI, a] = -math.sin(ph)
    sc[SC_PR, m] = 1.0
    sc[SC_PI, m] = 0.0


@njit(**_INLINE)
def _kernel_phasors(grid, m, klay, sc):
    """The kernel frequencies' phasors from the bins' (``ftr._KernelLayout``; ``klay``
    rows: a, b, conj)."""
    if grid:
        # K(d dw): phi_d conj(phi_0); K(2 w0 + s dw): phi_s phi_0, then phi_{m-1}
        # phi_{s-m+1}; K(w_a): phi_a (the layout of ftr._grid_kernel)
        r0 = sc[SC_PR, 0]
        i0 = sc[SC_PI, 0]
        sc[SC_KPR, 0] = 1.0
        sc[SC_KPI, 0] = 0.0
        for d in range(1, m):
            pr = sc[SC_PR, d]
            pi = sc[SC_PI, d]
            sc[SC_KPR, d] = pr * r0 + pi * i0
            sc[SC_KPI, d] = pi * r0 - pr * i0
        for s in range(m):
            pr = sc[SC_PR, s]
            pi = sc[SC_PI, s]
            sc[SC_KPR, m + s] = pr * r0 - pi * i0
            sc[SC_KPI, m + s] = pr * i0 + pi * r0
        rl = sc[SC_PR, m - 1]
        il = sc[SC_PI, m - 1]
        for s in range(m, 2 * m - 1):
            pr = sc[SC_PR, s - m + 1]
            pi = sc[SC_PI, s - m + 1]
            sc[SC_KPR, m + s] = pr * rl - pi * il
            sc[SC_KPI, m + s] = pr * il + pi * rl
        for a in range(m):
            sc[SC_KPR, 3 * m - 1 + a] = sc[SC_PR, a]
            sc[SC_KPI, 3 * m - 1 + a] = sc[SC_PI, a]
    else:
        for k in range(klay.shape[1]):
            ar = sc[SC_PR, klay[0, k]]
            ai = sc[SC_PI, klay[0, k]]
            br = sc[SC_PR, klay[1, k]]
            bi = -sc[SC_PI, klay[1, k]] if klay[2, k] else sc[SC_PI, klay[1, k]]
            sc[SC_KPR, k] = ar * br - ai * bi
            sc[SC_KPI, k] = ar * bi + ai * br


@njit(**_INLINE)
def _moments_step(tau, y, decay, w, grid, slope6, klay, kidx, X2, K2, mom, sc):
    """eq. 20 and the recursive moments for one transformed sample (ftr module doc,
    section 5): with the state decayed to this sample (X^-, K^-), the new sample's
    real-form phasor g and the noise kernel's G^- g (``hr``, in the sample's frame),

        Gamma = Gamma^- + u y^T + y u^T + m y y^T                   (Re X^H X)
        T     = T^- + u u^T + w y^T + y w^T + (s2 + m^2) y y^T      (Y^T G Y)
        R     = R^- + u + (s_k + m) y                               (Re X^H k)

    u = Re(X^-^H phi), v = Re(X^-^H G^- g), w = v + m u, s2 = g^T G^- g, s_k = Re(phi^H k^-);
    with the jw derivative also the weighted Grams Re(X^H diag(j w) X), Re(X^H diag(w^2) X).
    Spectra ``X2`` (real, imaginary; a row per column, w = 0 then the bins) and kernel
    ``K2`` are held as real numbers so the loops over bins vectorize (inlined into
    ``_moments_run``, whose flags let the sums over bins reassociate); ``kidx`` holds
    the kernel's index matrices (idx_d, conj_d, idx_s, idx_b in [3, 0]) for unequal bins.
    """
    m = w.size
    n_cols = y.size
    nk = K2.shape[1]
    d2 = decay * decay
    _bin_phasors(w, tau, grid, sc)
    _kernel_phasors(grid, m, klay, sc)
    # the decayed kernel seen from this sample, K(v) exp(+j v tau); then the sample added
    for k in range(nk):
        a_r = K2[0, k] * d2
        a_i = K2[1, k] * d2
        pr = sc[SC_KPR, k]
        pi = sc[SC_KPI, k]
        sc[SC_KRR, k] = a_r * pr + a_i * pi
        sc[SC_KRI, k] = a_i * pr - a_r * pi
        K2[0, k] = a_r + pr
        K2[1, k] = a_i + pi
    # hr_a = 1/2 sum_b [Kr(w_a - w_b) + Kr(w_a + w_b)]: G^- g at bin a, in this frame
    s_k = 0.0
    if grid:
        # Toeplitz and Hankel in the bin index: window sums of prefix sums, O(m)
        acc_r = 0.0
        acc_i = 0.0
        for d in range(m):
            acc_r += sc[SC_KRR, d]
            acc_i += sc[SC_KRI, d]
            sc[SC_PDR, d] = acc_r
            sc[SC_PDI, d] = acc_i
        acc_r = 0.0
        acc_i = 0.0
        for s in range(2 * m - 1):
            acc_r += sc[SC_KRR, m + s]
            acc_i += sc[SC_KRI, m + s]
            sc[SC_PSR, s] = acc_r
            sc[SC_PSI, s] = acc_i
        k0r = sc[SC_KRR, 0]
        k0i = sc[SC_KRI, 0]
        for a in range(m):
            # sum over b of K(w_a - w_b): d >= 0 up to a, and conj of d = 1..m-1-a
            dr = sc[SC_PDR, a] + (sc[SC_PDR, m - 1 - a] - k0r)
            di = sc[SC_PDI, a] - (sc[SC_PDI, m - 1 - a] - k0i)
            sr = sc[SC_PSR, a + m - 1]
            si = sc[SC_PSI, a + m - 1]
            if a > 0:
                sr -= sc[SC_PSR, a - 1]
                si -= sc[SC_PSI, a - 1]
            sc[SC_HRR, a] = 0.5 * (dr + sr)
            sc[SC_HRI, a] = 0.5 * (di + si)
            s_k += sc[SC_KRR, 3 * m - 1 + a]
    else:
        for a in range(m):
            acc_r = 0.0
            acc_i = 0.0
            for b in range(m):
                kd = kidx[0, a, b]
                ks = kidx[2, a, b]
                acc_r += sc[SC_KRR, kd] + sc[SC_KRR, ks]
                kdi = sc[SC_KRI, kd]
                acc_i += (-kdi if kidx[1, a, b] else kdi) + sc[SC_KRI, ks]
            sc[SC_HRR, a] = 0.5 * acc_r
            sc[SC_HRI, a] = 0.5 * acc_i
            s_k += sc[SC_KRR, kidx[3, 0, a]]
    s2 = 0.0
    for a in range(m):
        s2 += sc[SC_HRR, a]
    # one pass over each column's spectrum: decay, project on the new phasor, add
    for c in range(n_cols):
        yc = y[c]
        X2[0, c, 0] = X2[0, c, 0] * decay + yc  # w = 0 (real)
        su = 0.0
        if c >= T_COLS:
            for a in range(m):
                xr = X2[0, c, a + 1] * decay
                xi = X2[1, c, a + 1] * decay
                pr = sc[SC_PR, a]
                pi = sc[SC_PI, a]
                su += xr * pr + xi * pi  # Re(conj(X) phi)
                X2[0, c, a + 1] = xr + pr * yc
                X2[1, c, a + 1] = xi + pi * yc
            sc[SC_U, c] = su
        elif slope6:
            sv = 0.0
            for a in range(m):
                xr = X2[0, c, a + 1] * decay
                xi = X2[1, c, a + 1] * decay
                pr = sc[SC_PR, a]
                pi = sc[SC_PI, a]
                qr = xr * pr + xi * pi
                qi = xr * pi - xi * pr
                su += qr
                sv += qr * sc[SC_HRR, a] - qi * sc[SC_HRI, a]  # Re(conj(X) phi hr)
                X2[0, c, a + 1] = xr + pr * yc
                X2[1, c, a + 1] = xi + pi * yc
            sc[SC_U, c] = su
            sc[SC_V, c] = sv
        else:
            sv = 0.0
            suw = 0.0
            suw2 = 0.0
            for a in range(m):
                xr = X2[0, c, a + 1] * decay
                xi = X2[1, c, a + 1] * decay
                pr = sc[SC_PR, a]
                pi = sc[SC_PI, a]
                qr = xr * pr + xi * pi
                qi = xr * pi - xi * pr
                su += qr
                sv += qr * sc[SC_HRR, a] - qi * sc[SC_HRI, a]
                suw -= qi * w[a]  # Re(conj(X) j w phi)
                suw2 += qr * (w[a] * w[a])  # Re(conj(X) w^2 phi)
                X2[0, c, a + 1] = xr + pr * yc
                X2[1, c, a + 1] = xi + pi * yc
            sc[SC_U, c] = su
            sc[SC_V, c] = sv
            sc[SC_UW, c] = suw
            sc[SC_UW2, c] = suw2
    mf = float(m)
    for c in range(n_cols):
        uc = sc[SC_U, c]
        for d in range(c, n_cols):
            g = (mom[MOM_G, c, d] * d2 + uc * y[d] + y[c] * sc[SC_U, d]
                 + mf * y[c] * y[d])
            mom[MOM_G, c, d] = g
            mom[MOM_G, d, c] = g
    d4 = d2 * d2
    d3 = d2 * decay
    c_yy = s2 + mf * mf
    for c in range(T_COLS):
        uc = sc[SC_U, c]
        wc = sc[SC_V, c] + mf * uc
        for d in range(c, T_COLS):
            ud = sc[SC_U, d]
            wd = sc[SC_V, d] + mf * ud
            tt = (mom[MOM_T, c, d] * d4 + uc * ud + wc * y[d] + y[c] * wd
                  + c_yy * y[c] * y[d])
            mom[MOM_T, c, d] = tt
            mom[MOM_T, d, c] = tt
        mom[MOM_R, 0, c] = mom[MOM_R, 0, c] * d3 + uc + (s_k + mf) * y[c]
    if not slope6:
        sw2 = 0.0
        for a in range(m):
            sw2 += w[a] * w[a]
        for c in range(T_COLS):
            for d in range(T_COLS):
                mom[MOM_GW, c, d] = (mom[MOM_GW, c, d] * d2 + sc[SC_UW, c] * y[d]
                                     - y[c] * sc[SC_UW, d])
                mom[MOM_GW2, c, d] = (mom[MOM_GW2, c, d] * d2 + sc[SC_UW2, c] * y[d]
                                      + y[c] * sc[SC_UW2, d] + sw2 * y[c] * y[d])


@njit(**_JIT)
def _cond_block(ab, s, count, cond):
    """Condition numbers of ``count`` symmetric s x s matrices ``ab[:s, :s, r]`` (r
    contiguous): cyclic Jacobi with each rotation applied to every matrix of the block at
    once (the loops over r vectorize), to machine precision. Works on a packed copy of
    the upper triangles, so no two writes of a loop can alias."""
    n_tri = s * (s + 1) // 2
    slot = np.empty((s, s), dtype=np.int64)
    j = 0
    for p in range(s):
        for q in range(p, s):
            slot[p, q] = j
            slot[q, p] = j
            j += 1
    u = np.empty((n_tri, count))
    for p in range(s):
        for q in range(p, s):
            for r in range(count):
                u[slot[p, q], r] = ab[p, q, r]
    s_ = np.empty(count)
    t_ = np.empty(count)
    tau_ = np.empty(count)
    for sweep in range(30):
        if sweep >= 2:
            done = True
            for r in range(count):
                off = 0.0
                diag = 0.0
                for p in range(s):
                    diag += u[slot[p, p], r] * u[slot[p, p], r]
                    for q in range(p + 1, s):
                        off += u[slot[p, q], r] * u[slot[p, q], r]
                if off > 1e-34 * diag:
                    done = False
                    break
            if done:
                break
        for p in range(s - 1):
            for q in range(p + 1, s):
                pp = slot[p, p]
                qq = slot[q, q]
                pq = slot[p, q]
                for r in range(count):
                    apq = u[pq, r]
                    theta = (u[qq, r] - u[pp, r]) / (2.0 * apq)
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    t = math.copysign(t, theta)
                    t = t if (apq != 0.0 and math.isfinite(t)) else 0.0
                    c = 1.0 / math.sqrt(t * t + 1.0)
                    sn = t * c
                    t_[r] = t
                    s_[r] = sn
                    tau_[r] = sn / (1.0 + c)
                    u[pp, r] -= t * apq
                    u[qq, r] += t * apq
                    u[pq, r] = 0.0
                for k in range(s):
                    if k != p and k != q:
                        kp = slot[k, p]
                        kq = slot[k, q]
                        for r in range(count):
                            akp = u[kp, r]
                            akq = u[kq, r]
                            u[kp, r] = akp - s_[r] * (akq + tau_[r] * akp)
                            u[kq, r] = akq + s_[r] * (akp - tau_[r] * akq)
    for r in range(count):
        lo = u[slot[0, 0], r]
        hi = lo
        for p in range(1, s):
            lo = min(lo, u[slot[p, p], r])
            hi = max(hi, u[slot[p, p], r])
        cond[r] = hi / lo if lo > 0.0 else np.inf


@njit(**_JIT)
def _finalize(r0, r1, ax_n, par_off, max_condition, held, pending, abuf, out_val, out_sig,
              out_status, out_cond):
    """Settle rows r0..r1-1: the condition numbers left to the block (``pending``), the
    statuses they decide (over ``max_condition``: unexcited, bounds infinite), then the
    held values in row order (an untrusted axis reports its last trusted fit)."""
    count = r1 - r0
    if count <= 0:
        return
    cond = np.empty(count)
    for i in range(ax_n.size):
        s = ax_n[i]
        any_pending = False
        for r in range(count):
            if pending[r, i]:
                any_pending = True
            else:
                for p in range(s):  # a harmless stand-in for a settled row
                    for q in range(s):
                        abuf[i, p, q, r] = 1.0 if p == q else 0.0
        if not any_pending:
            continue
        _cond_block(abuf[i], s, count, cond)
        off = par_off[i]
        for r in range(count):
            if pending[r, i]:
                row = r0 + r
                out_cond[row, i] = cond[r]
                if out_status[row, i] == OK and cond[r] > max_condition:
                    out_status[row, i] = UNEXCITED
                    for p in range(s):
                        out_sig[row, off + p] = np.inf
    for row in range(r0, r1):
        for i in range(ax_n.size):
            off = par_off[i]
            if out_status[row, i] == OK:
                for p in range(ax_n[i]):
                    held[off + p] = out_val[row, off + p]
            else:
                for p in range(ax_n[i]):
                    out_val[row, off + p] = held[off + p]


@njit(**_INLINE)
def _solve_moments(slope6, bias, corrected, grid, required, max_condition, w, ref, kidx,
                   axl, X2, K2, mom, rowf, rowi, V, M):
    """Eqs. 24-25 and the corrected bounds of every axis at one publish instant, from
    the moments (ftr module doc, section 5): the bias removal ``X~ = X - One mbar^T``
    applied to Gamma, T, R by congruence, the Cholesky solve, the bounds.

    Writes one history row into ``rowf`` (values, sigmas, condition numbers, fit errors,
    then each axis's normalized information matrix) and ``rowi`` (statuses, then
    whether the condition number is left to the block: when an upper bound shows the
    axis solvable). Values are the raw fits (the held ones come with the block).
    ``axl`` rows: s, output, parameter offset, regressor columns of y; ``V`` and ``M``
    are the scratch (planes ``V_*``, ``P_*``). Inlined into ``_moments_run``; no array
    view is made on the common path.
    """
    n_axes = axl.shape[0]
    n_par = 0
    for i in range(n_axes):
        n_par += axl[i, 0]
    s_max = axl.shape[1] - 3
    m = w.size
    n_cols = mom.shape[1]
    one0 = X2[0, 0, 0]
    w_safe = one0 if one0 > 0 else 1.0
    k0 = K2[0, 0]
    V[V_MBAR, 0] = 0.0  # bias offsets per column, in the shifted coordinates
    for c in range(1, n_cols):
        if bias == 0:
            V[V_MBAR, c] = X2[0, c, 0] / w_safe
        elif bias == 2:
            V[V_MBAR, c] = -ref[c - 1]
        else:
            V[V_MBAR, c] = 0.0  # first_sample: the shift is the first sample
    for c in range(1, n_cols):
        mc = V[V_MBAR, c]
        for d in range(c, n_cols):
            md = V[V_MBAR, d]
            gd = (mom[MOM_G, c, d] - mc * mom[MOM_G, 0, d] - mom[MOM_G, c, 0] * md
                  + mc * md * mom[MOM_G, 0, 0])
            M[P_GD, c, d] = gd
            M[P_GD, d, c] = gd
    trace = m * k0
    if corrected:
        for c in range(1, T_COLS):
            mc = V[V_MBAR, c]
            for d in range(c, T_COLS):
                md = V[V_MBAR, d]
                t = (mom[MOM_T, c, d] - mc * mom[MOM_T, 0, d] - mom[MOM_T, c, 0] * md
                     + mc * md * mom[MOM_T, 0, 0])
                M[P_MD, c, d] = t
                M[P_MD, d, c] = t
        if bias == 0:
            g00 = mom[MOM_G, 0, 0]
            r0 = mom[MOM_R, 0, 0]
            for c in range(1, T_COLS):
                mc = V[V_MBAR, c]
                V[V_BETA, c] = (mom[MOM_G, c, 0] - mc * g00) / w_safe  # Re(X~^H g)
                V[V_RK, c] = mom[MOM_R, 0, c] - mc * r0  # Re(X~^H k)
            for c in range(1, T_COLS):
                for d in range(1, T_COLS):
                    M[P_MD, c, d] += (-V[V_RK, c] * V[V_BETA, d] - V[V_BETA, c] * V[V_RK, d]
                                      + k0 * V[V_BETA, c] * V[V_BETA, d])
            trace = trace - 2 * r0 / w_safe + k0 * g00 / (w_safe * w_safe)
    an_at = 2 * n_par + 2 * n_axes  # where the normalized matrices go in rowf
    for i in range(n_axes):
        s = axl[i, 0]
        rc = 1 + axl[i, 1]  # the rate's column
        zc = 1 + 7 + axl[i, 1]  # slope6: the acceleration's column
        for p in range(s):
            cp = axl[i, 3 + p]
            for q in range(s):
                M[P_A, p, q] = M[P_GD, cp, axl[i, 3 + q]]
                M[P_MS, p, q] = M[P_MD, cp, axl[i, 3 + q]] if corrected else 0.0
        if slope6:
            for p in range(s):
                V[V_B, p] = M[P_GD, axl[i, 3 + p], zc]
            zz = M[P_GD, zc, zc]
        else:
            # Z = j w X~_rate: b = Re(X~^H diag(j w) X~_r), Z^H Z = Re(X~_r^H diag(w^2) X~_r)
            mr = V[V_MBAR, rc]
            for p in range(s):
                c = axl[i, 3 + p]
                mc = V[V_MBAR, c]
                V[V_B, p] = (mom[MOM_GW, c, rc] - mr * mom[MOM_GW, c, 0]
                             - mc * mom[MOM_GW, 0, rc] + mc * mr * mom[MOM_GW, 0, 0])
            zz = (mom[MOM_GW2, rc, rc] - 2 * mr * mom[MOM_GW2, 0, rc]
                  + mr * mr * mom[MOM_GW2, 0, 0])
        warming = one0 < required or 2 * m <= s
        # eq. 24 on the column-normalized equations; cond <= s tr(An^-1) (unit diagonal)
        scale_ok = True
        for p in range(s):
            if not (M[P_A, p, p] > 1e-300 and math.isfinite(M[P_A, p, p])):
                scale_ok = False
        cond_bound = np.inf
        if scale_ok:
            for p in range(s):
                V[V_NORM, p] = 1.0 / math.sqrt(M[P_A, p, p])
            for p in range(s):
                for q in range(s):
                    M[P_AN, p, q] = M[P_A, p, q] * V[V_NORM, p] * V[V_NORM, q]
            if spd_inverse(M, P_AN, P_AINV, P_WORK, s):
                tr_inv = 0.0
                for p in range(s):
                    tr_inv += M[P_AINV, p, p]
                cond_bound = s * tr_inv
        deferred = cond_bound < DEFER_BELOW
        cond = 1.0  # a stand-in while deferred: the block settles it
        solvable = True
        if deferred:
            for p in range(s):
                for q in range(s):
                    rowf[an_at + (i * s_max + p) * s_max + q] = M[P_AN, p, q]
                    M[P_AINV, p, q] *= V[V_NORM, p] * V[V_NORM, q]
            for p in range(s):
                acc = 0.0
                for q in range(s):
                    acc += M[P_AINV, p, q] * V[V_B, q]
                V[V_GAMMA, p] = acc
        direct = False
        if corrected and not warming:
            if deferred:
                dof = trace - _trace_product(M, P_AINV, P_MS, s)
                if not (dof > 0 and cond_bound * trace < DIRECT_ABOVE * dof):
                    deferred = False  # look closer: is it trusted, and does it cancel?
            if not deferred:
                cond, solvable = fit_axis(M, V, s)
                if solvable and cond <= max_condition:
                    dof = trace - _trace_product(M, P_AINV, P_MS, s)
                    direct = not (dof > 0 and cond * trace < DIRECT_ABOVE * dof)
        elif not deferred:
            cond, solvable = fit_axis(M, V, s)
        if direct:
            _direct_axis(slope6, bias == 0, w, grid, kidx, X2, K2, axl, i, M, V)
            cond, solvable = fit_axis(M, V, s)
            rss = _explicit_rss(slope6, w, X2, axl, i, V)
        else:
            # |Z - X gamma|^2 = Z^H Z - 2 gamma^T b + gamma^T A gamma, unless that cancels
            rss = zz
            for p in range(s):
                gp = V[V_GAMMA, p]
                rss -= 2 * gp * V[V_B, p]
                for q in range(s):
                    rss += gp * M[P_A, p, q] * V[V_GAMMA, q]
            if not rss > RSS_FROM_MOMENTS * zz:
                rss = _explicit_rss(slope6, w, X2, axl, i, V)
        status, fit = bounds_axis(M, V, s, rss, trace, k0, m, corrected, cond, solvable, one0,
                                  required, max_condition)
        off = axl[i, 2]
        for p in range(s):
            gp = V[V_GAMMA, p]
            rowf[off + p] = gp if math.isfinite(gp) else 0.0
            rowf[n_par + off + p] = V[V_SIG, p]
        rowf[2 * n_par + i] = cond
        rowf[2 * n_par + n_axes + i] = fit
        rowi[i] = status
        rowi[n_axes + i] = deferred


@njit(**_JIT)
def _direct_axis(slope6, mean_removed, w, grid, kidx, X2, K2, axl, i, M, V):
    """``M[P_A]``, ``V[V_B]`` and the sandwich ``M[P_MS]`` of axis i formed from the
    debiased spectra and the m x m kernel matrices (the live path's way; used where the
    moments cancel)."""
    m = w.size
    s = axl[i, 0]
    rc = 1 + axl[i, 1]
    zc = 1 + 7 + axl[i, 1]
    one0 = X2[0, 0, 0]
    w_safe = one0 if one0 > 0 else 1.0
    X = np.empty((m, s), dtype=np.complex128)
    Z = np.empty(m, dtype=np.complex128)
    for a in range(m):
        one = complex(X2[0, 0, a + 1], X2[1, 0, a + 1])
        for p in range(s):
            c = axl[i, 3 + p]
            X[a, p] = complex(X2[0, c, a + 1], X2[1, c, a + 1]) - one * V[V_MBAR, c]
        if slope6:
            Z[a] = complex(X2[0, zc, a + 1], X2[1, zc, a + 1]) - one * V[V_MBAR, zc]
        else:
            Z[a] = 1j * w[a] * (complex(X2[0, rc, a + 1], X2[1, rc, a + 1])
                                - one * V[V_MBAR, rc])
    normal_equations(X, Z, s, m, V, M)
    K = np.empty(K2.shape[1], dtype=np.complex128)
    for k in range(K2.shape[1]):
        K[k] = complex(K2[0, k], K2[1, k])
    g = np.empty(m, dtype=np.complex128)
    kb = np.empty(m, dtype=np.complex128)
    px = np.zeros((m, s), dtype=np.complex128)
    qx = np.zeros((m, s), dtype=np.complex128)
    for a in range(m):
        g[a] = complex(X2[0, 0, a + 1], X2[1, 0, a + 1]) / w_safe
        kb[a] = K[3 * m - 1 + a] if grid else K[kidx[3, 0, a]]
        for b in range(m):
            if grid:
                pab = K[a - b] if a >= b else K[b - a].conjugate()
                qab = K[m + a + b]
            else:
                kd = K[kidx[0, a, b]]
                pab = kd.conjugate() if kidx[1, a, b] else kd
                qab = K[kidx[2, a, b]]
            for p in range(s):
                px[a, p] += pab * X[b, p]
                qx[a, p] += qab * X[b, p].conjugate()
    sandwich(X, s, px, qx, g, kb, K[0].real, mean_removed, M)


@njit(**_JIT)
def _explicit_rss(slope6, w, X2, axl, i, V):
    """``sum_a |Z_a - X~_a gamma|^2`` from the debiased spectra (X~ = X - One mbar^T)."""
    m = w.size
    s = axl[i, 0]
    rc = 1 + axl[i, 1]
    zc = 1 + 7 + axl[i, 1]
    rss = 0.0
    for a in range(m):
        one_r = X2[0, 0, a + 1]
        one_i = X2[1, 0, a + 1]
        if slope6:
            zr = X2[0, zc, a + 1] - one_r * V[V_MBAR, zc]
            zi = X2[1, zc, a + 1] - one_i * V[V_MBAR, zc]
        else:
            xr = X2[0, rc, a + 1] - one_r * V[V_MBAR, rc]
            xi = X2[1, rc, a + 1] - one_i * V[V_MBAR, rc]
            zr = -w[a] * xi  # j w X~
            zi = w[a] * xr
        for p in range(s):
            c = axl[i, 3 + p]
            g = V[V_GAMMA, p]
            zr -= (X2[0, c, a + 1] - one_r * V[V_MBAR, c]) * g
            zi -= (X2[1, c, a + 1] - one_i * V[V_MBAR, c]) * g
        rss += zr * zr + zi * zi
    return rss


@njit(**_FAST)
def _moments_run(n, buf_tau, buf_y, buf_decay, buf_raw, buf_k, ci, cf, w, klay, kidx, axl,
                 X2, K2, mom, ref, held, out_t, out_raw, out_k, out_val, out_sig, out_status,
                 out_cond, out_fit):
    """eq. 20, the moments and the publish instants' solves for ``n`` transformed
    samples (``buf_*``: time, shifted values, decay, raw index, grid index or -1),
    writing history rows from the first; returns the rows written. One call per chunk,
    the per-sample step and the solve inlined: no per-sample call, no reference-count
    traffic, and the sums over bins may reassociate (they vectorize)."""
    slope6 = ci[CI_SLOPE6] == 1
    bias = ci[CI_BIAS]
    corrected = ci[CI_CORRECTED] == 1
    grid = ci[CI_GRID] == 1
    required = cf[CF_REQUIRED]
    max_condition = cf[CF_MAX_COND]
    m = w.size
    n_cols = X2.shape[1]
    nk = K2.shape[1]
    n_axes = axl.shape[0]
    s_max = axl.shape[1] - 3
    n_par = out_val.shape[1]
    sc = np.zeros((SC_ROWS, max(nk, 2 * m + 1, n_cols)))
    side = max(n_cols, 2 * s_max)
    V = np.zeros((V_ROWS, side))
    M = np.zeros((M_PLANES, side, side))
    rowf = np.zeros(2 * n_par + 2 * n_axes + n_axes * s_max * s_max)
    rowi = np.zeros(2 * n_axes, dtype=np.int64)
    pending = np.zeros((BLOCK, n_axes), dtype=np.bool_)
    abuf = np.empty((n_axes, s_max, s_max, BLOCK))
    ax_n = axl[:, 0]
    par_off = axl[:, 2]
    an_at = 2 * n_par + 2 * n_axes
    rows = 0
    settled_rows = 0
    for j in range(n):
        tau = buf_tau[j]
        y = buf_y[j]
        _moments_step(tau, y, buf_decay[j], w, grid, slope6, klay, kidx, X2, K2, mom, sc)
        if buf_k[j] < 0:
            continue
        _solve_moments(slope6, bias, corrected, grid, required, max_condition, w, ref, kidx,
                       axl, X2, K2, mom, rowf, rowi, V, M)
        brow = rows - settled_rows
        for q in range(n_par):
            out_val[rows, q] = rowf[q]
            out_sig[rows, q] = rowf[n_par + q]
        for ia in range(n_axes):
            out_cond[rows, ia] = rowf[2 * n_par + ia]
            out_fit[rows, ia] = rowf[2 * n_par + n_axes + ia]
            out_status[rows, ia] = rowi[ia]
            pending[brow, ia] = rowi[n_axes + ia] == 1
            if pending[brow, ia]:
                for p in range(ax_n[ia]):
                    for q in range(ax_n[ia]):
                        abuf[ia, p, q, brow] = rowf[an_at + (ia * s_max + p) * s_max + q]
        out_t[rows] = tau
        out_raw[rows] = buf_raw[j]
        out_k[rows] = buf_k[j]
        rows += 1
        if rows - settled_rows == BLOCK:
            _finalize(settled_rows, rows, ax_n, par_off, max_condition, held, pending, abuf,
                      out_val, out_sig, out_status, out_cond)
            settled_rows = rows
    _finalize(settled_rows, rows, ax_n, par_off, max_condition, held, pending, abuf, out_val,
              out_sig, out_status, out_cond)
    return rows


@njit(**_JIT)
def batch_run(t, signals, i0, i1, ci, cf, w, klay, kidx, axl, fs, ist, act_v, act_x, hist_t,
              hist_u, slope_t, slope_y, ref, X2, K2, mom, held, buf_tau, buf_y, buf_decay,
              buf_raw, buf_k, out_t, out_raw, out_k, out_val, out_sig, out_status, out_cond,
              out_fit):
    """``ftr_batch`` over raw samples i0..i1-1, state carried in the arrays between calls.

    Per sample, the front end every estimator shares (``front_step``: screening, the
    actuator, settling, the six-point slope); the transformed samples (``buf_*``, at
    least i1 - i0 long) then go through eq. 20, the recursive moments and, at each
    publish instant (the first transformed sample at or after each multiple of the
    publish period from the first one), the solve of every axis (``_moments_run``);
    statuses and held values are settled block by block.

    Returns (rows written, index reached): the index is i1 unless the actuator's delay
    history is full, when the caller grows it and calls again from there.
    """
    slope6 = ci[CI_SLOPE6] == 1
    lam = cf[CF_LAMBDA]
    ts = cf[CF_TS]
    period = cf[CF_PERIOD]
    n_sig = signals.shape[1]
    n_cols = X2.shape[1]
    sig = np.empty(n_sig)
    xs = np.empty(n_sig)
    accel = np.empty(3)
    nb = 0
    reached = i1
    for i in range(i0, i1):
        code, tau = front_step(t[i], signals, i, slope6, cf, fs, ist, act_v, act_x, hist_t,
                               hist_u, slope_t, slope_y, sig, xs, accel)
        if code == FRONT_FULL:
            reached = i
            break
        if code != FRONT_READY or tau < cf[CF_FIT_FROM]:
            continue  # (before the fit's start the front end runs, the fit does not)
        y = buf_y[nb]
        y[0] = 1.0
        for c in range(n_sig):
            y[1 + c] = xs[c]
        if slope6:
            for c in range(3):
                y[1 + n_sig + c] = accel[c]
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
        # -- publish: the first sample at or after each grid time tau0 + k * period
        k = ist[IS_PUBLISH_K]
        buf_tau[nb] = tau
        buf_decay[nb] = decay
        buf_raw[nb] = i
        buf_k[nb] = -1
        if tau >= fs[FS_TAU0] + period * k - 1e-12:
            buf_k[nb] = k
            jump = int((tau - fs[FS_TAU0]) / period) - 1
            k = jump if jump > k + 1 else k + 1
            while fs[FS_TAU0] + period * k - 1e-12 <= tau:
                k += 1
            ist[IS_PUBLISH_K] = k
        nb += 1
    rows = _moments_run(nb, buf_tau, buf_y, buf_decay, buf_raw, buf_k, ci, cf, w, klay, kidx,
                        axl, X2, K2, mom, ref, held, out_t, out_raw, out_k, out_val,
                        out_sig, out_status, out_cond, out_fit)
    return rows, reached
