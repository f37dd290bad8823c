"""Angular acceleration by the six-point moving least-squares slope (paper eq. 19).

The slope of the least-squares line through the last six gyro samples,

    slope = (6*sum(w_k*t_k) - sum(w_k)*sum(t_k)) / (6*sum(t_k^2) - (sum(t_k))^2)   (eq. 19)

is computed here on the samples' real timestamps, in the algebraically equal centred
form ``sum((t_k - t_bar)*(w_k - w_bar)) / sum((t_k - t_bar)^2)``, which does not lose
precision when t is an hour of seconds (eq. 19 as printed subtracts two numbers of
order 6*t^2).

Lag: the slope of a least-squares line is the derivative of that line, and the
line is best at the window's centroid ``t_bar`` -- 2.5 samples behind the newest
sample at an even rate. Pairing the slope with the newest motor commands (as a
literal reading of the paper does) would add a 25 ms delay to the regressors and a
phase error of up to 13 degrees at 1.5 Hz. Instead every regressor is taken over the
same window, referred to the same instant.

Matching filters: the slope is a linear functional of the window, ``sum(s_k*y_k) /
sum(s_k^2)`` with ``s_k = t_k - t_bar``. Expanding y in a Taylor series about t_bar,
``y = y0 + y1*s + y2*s^2/2 + y3*s^3/6``, it returns

    slope = y1 + y2 * S3/(2*S2) + y3 * S4/(6*S2)          (S_n = sum(s_k^n))

The regressors are taken as a weighted mean ``sum(a_k*y_k)`` whose weights make it the
*same* filter applied to y instead of y_dot: ``sum(a_k) = 1``, ``sum(a_k*s_k) =
S3/(2*S2)``, ``sum(a_k*s_k^2) = S4/(3*S2)`` (minimum-norm weights; for an even rate they
are 0.057, 0.189, 0.255, 0.255, 0.189, 0.057). Then ``slope(y) = mean_a(y_dot)`` to third
order for any spacing, so the regression ``p_dot = A*p + B*u`` holds between the
filtered signals with no gain or phase error. (The plain window mean -- the line's
value at t_bar -- would leave a 0.55 % gain mismatch at 1.5 Hz and, with jittered
samples, a phase error.)

A gap longer than ``max_gap_s`` between two samples (a lost link) restarts the
window, so no slope is ever taken across it.

Both a streaming form (``Slope6``, for the live loop) and a vectorized form
(``slope6_batch``, for replay) are given; they produce the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.estimator.model import RATE_SIGNALS, SIGNALS

WINDOW = 6
N_SIGNALS = len(SIGNALS)
N_RATES = len(RATE_SIGNALS)


@dataclass(frozen=True)
class AlignedSample:
    """Signals and angular accelerations referring to the same instant ``t``.

    signals: (7,) p, q, r, u1..u4 (rad/s, us), each the moment-matched window mean.
    accel:   (3,) p_dot, q_dot, r_dot (rad/s^2), the eq. 19 slopes.
    """

    t: float
    signals: np.ndarray
    accel: np.ndarray


class Slope6:
    """Streaming six-point least-squares slope with centroid alignment (eq. 19)."""

    def __init__(self, max_gap_s: float = 0.1) -> None:
        if not max_gap_s > 0:
            raise ValueError("max_gap_s must be positive")
        self.max_gap_s = float(max_gap_s)
        self._t = np.zeros(WINDOW)
        self._y = np.zeros((WINDOW, N_SIGNALS))
        self._count = 0  # samples in the window since the last restart
        self._head = 0  # ring-buffer slot of the next sample
        self.restarts = 0

    def reset(self) -> None:
        self._count = 0
        self._head = 0

    def update(self, t: float, signals: np.ndarray) -> AlignedSample | None:
        """Add one sample; return the aligned sample once six are in the window.

        The caller guarantees finite values and increasing ``t`` (the estimator
        screens samples before they get here).
        """
        if self._count:
            last = self._t[(self._head - 1) % WINDOW]
            if t - last > self.max_gap_s:
                self.restarts += 1
                self.reset()
        self._t[self._head] = t
        self._y[self._head] = signals
        self._head = (self._head + 1) % WINDOW
        self._count += 1
        if self._count < WINDOW:
            return None
        # Centre on the newest sample first: differences of nearby times stay exact.
        tc = self._t - t
        t_bar = tc.mean()
        s = tc - t_bar
        # eq. 19, centred form: slope = sum(s * (w - w_bar)) / sum(s^2)
        rates = self._y[:, :N_RATES]
        accel = s @ (rates - rates.mean(axis=0)) / (s @ s)
        weights = _matched_weights_one(s.tolist())
        return AlignedSample(t + t_bar, weights @ self._y, accel)


def slope6_batch(
    t: np.ndarray, signals: np.ndarray, max_gap_s: float = 0.1
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vectorized ``Slope6`` over a whole record.

    Returns ``(t_aligned (K,), signals_aligned (K, 7), accel (K, 3), newest (K,))`` with
    exactly the samples the streaming form would emit (windows spanning a gap are
    skipped, and after a gap the first five samples only refill the window);
    ``newest[k]`` is the index of the input sample that completed window k.
    """
    t = np.asarray(t, dtype=float)
    signals = np.asarray(signals, dtype=float)
    n = t.shape[0]
    if n < WINDOW:
        return (
            np.zeros(0),
            np.zeros((0, N_SIGNALS)),
            np.zeros((0, N_RATES)),
            np.zeros(0, dtype=int),
        )
    t_win = np.lib.stride_tricks.sliding_window_view(t, WINDOW)  # (K, 6)
    y_win = np.lib.stride_tricks.sliding_window_view(signals, WINDOW, axis=0)  # (K, 7, 6)
    gaps = np.diff(t) > max_gap_s
    # A window is valid when none of its five internal steps is a gap.
    gap_count = np.concatenate([[0], np.cumsum(gaps)])
    valid = (gap_count[WINDOW - 1 :] - gap_count[: n - WINDOW + 1]) == 0
    t_win = t_win[valid]
    y_win = y_win[valid]
    newest = t_win[:, -1:]
    tc = t_win - newest
    t_bar = tc.mean(axis=1, keepdims=True)
    s = tc - t_bar
    rates = y_win[:, :N_RATES, :]
    rates = rates - rates.mean(axis=2, keepdims=True)
    accel = np.einsum("kw,kaw->ka", s, rates) / np.einsum("kw,kw->k", s, s)[:, None]
    aligned = np.einsum("kw,kaw->ka", matched_weights(s), y_win)
    completed_by = np.nonzero(valid)[0] + WINDOW - 1
    return (newest + t_bar)[:, 0], aligned, accel, completed_by


def matched_weights(s: np.ndarray) -> np.ndarray:
    """Minimum-norm window weights that match the slope's filter (see module doc).

    s: (K, 6) sample times relative to each window's centroid. Returns (K, 6) weights
    a with sum(a) = 1, sum(a*s) = S3/(2*S2), sum(a*s^2) = S4/(3*S2).
    """
    s2 = np.einsum("kw,kw->k", s, s)
    V = np.stack([np.ones_like(s), s, s * s], axis=1)  # (K, 3, 6)
    c = np.stack([np.ones_like(s2), (s**3).sum(axis=1) / (2 * s2), (s**4).sum(axis=1) / (3 * s2)],
                 axis=1)
    # a = V^T (V V^T)^-1 c
    gram = V @ np.swapaxes(V, 1, 2)
    return np.einsum("kiw,ki->kw", V, np.linalg.solve(gram, c[:, :, None])[:, :, 0])


def _matched_weights_one(s: list[float]) -> np.ndarray:
    """``matched_weights`` for one window in plain floats (the live path's hot spot:
    numpy's per-call overhead on 3 x 3 systems dominates there). Same algebra:
    ``a = V^T (V V^T)^-1 c`` with V rows 1, s, s^2, solved by Cramer's rule."""
    s1 = sum(s)
    s2 = sum(x * x for x in s)
    s3 = sum(x * x * x for x in s)
    s4 = sum(x**4 for x in s)
    n = float(len(s))
    # gram = [[n, S1, S2], [S1, S2, S3], [S2, S3, S4]]; rhs c
    c0, c1, c2 = 1.0, s3 / (2.0 * s2), s4 / (3.0 * s2)
    g = ((n, s1, s2), (s1, s2, s3), (s2, s3, s4))

    def det(m) -> float:
        return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))

    d = det(g)
    rhs = (c0, c1, c2)
    lam = []
    for col in range(3):
        m = [list(row) for row in g]
        for r in range(3):
            m[r][col] = rhs[r]
        lam.append(det(m) / d)
    return np.array([lam[0] + lam[1] * x + lam[2] * x * x for x in s])
