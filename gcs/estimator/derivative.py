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

Both a streaming form (``Slope6``, for the live loop; its window's arithmetic is
compiled, ``gcs.estimator.kernels.slope_window``) and a vectorized form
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
        from gcs.estimator.kernels import slope_window  # compiled: the live hot spot

        self._window = slope_window
        self.max_gap_s = float(max_gap_s)
        self._t = np.zeros(WINDOW)
        self._y = np.zeros((WINDOW, N_SIGNALS))
        self._count = 0  # samples in the window since the last restart
        self._head = 0  # ring-buffer slot of the next sample
        self._last_t = -np.inf
        self.restarts = 0

    def reset(self) -> None:
        self._count = 0
        self._head = 0

    def update(self, t: float, signals: np.ndarray) -> AlignedSample | None:
        """Add one sample; return the aligned sample once six are in the window.

        The caller guarantees finite values and increasing ``t`` (the estimator
        screens samples before they get here).
        """
        if self._count and t - self._last_t > self.max_gap_s:
            self.restarts += 1
            self.reset()
        head = self._head
        self._t[head] = t
        self._y[head] = signals
        self._head = (head + 1) % WINDOW
        self._last_t = t
        self._count += 1
        if self._count < WINDOW:
            return None
        # eq. 19 in the centred form, on times centred on the newest sample first
        # (differences of nearby times stay exact), and the matched weights
        # (``gcs.estimator.kernels.slope_window``; the same algebra as below).
        signals_out = np.empty(N_SIGNALS)
        accel = np.empty(N_RATES)
        t_aligned = self._window(self._t, self._y, float(t), N_RATES, signals_out, accel)
        return AlignedSample(t_aligned, signals_out, accel)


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
    a with sum(a) = 1, sum(a*s) = S3/(2*S2), sum(a*s^2) = S4/(3*S2): a = V^T (V V^T)^-1 c
    with V rows 1, s, s^2, the 3 x 3 system solved by Cramer's rule elementwise (as
    ``gcs.estimator.kernels.slope_window`` does for one window).
    """
    n = float(s.shape[1])
    s1, s2 = s.sum(axis=1), np.einsum("kw,kw->k", s, s)
    s3, s4 = (s**3).sum(axis=1), (s**4).sum(axis=1)
    c1, c2 = s3 / (2 * s2), s4 / (3 * s2)
    # gram = [[n, s1, s2], [s1, s2, s3], [s2, s3, s4]], right-hand side (1, c1, c2)
    minor = s2 * s4 - s3 * s3
    det = n * minor - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
    l0 = (minor - s1 * (c1 * s4 - s3 * c2) + s2 * (c1 * s3 - s2 * c2)) / det
    l1 = (n * (c1 * s4 - c2 * s3) - (s1 * s4 - s3 * s2) + s2 * (s1 * c2 - c1 * s2)) / det
    l2 = (n * (s2 * c2 - s3 * c1) - s1 * (s1 * c2 - c1 * s2) + (s1 * s3 - s2 * s2)) / det
    return l0[:, None] + l1[:, None] * s + l2[:, None] * s * s
