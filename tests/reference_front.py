"""An independent numpy implementation of the sample front end's algebra, vectorized
over a record, for the tests to hold the compiled front end (``gcs.estimator.preprocess``)
against: the actuator's response (``gcs.estimator.actuator``) by ``np.interp`` and a
closed-form lag recursion, the eq. 19 slope and its matched weights
(``gcs.estimator.derivative``) by sliding windows.
"""

from __future__ import annotations

import numpy as np

from gcs.estimator.actuator import check_actuator, settling_time_s
from gcs.estimator.derivative import N_RATES, N_SIGNALS, WINDOW

MOTOR_COLUMNS = slice(3, 7)


def _lag_coefficients(h: np.ndarray | float, lag_s: float):
    a = np.exp(-h / lag_s)
    return a, 1.0 - a, 1.0 - lag_s * (1.0 - a) / h


def _segment_starts(t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Index of the first sample of each run without a gap over ``max_gap_s``."""
    return np.concatenate(([0], np.nonzero(np.diff(t) > max_gap_s)[0] + 1)) if t.size else \
        np.zeros(0, dtype=int)


def actuator_batch(t: np.ndarray, signals: np.ndarray, delay_s: float,
                   lag_s: float, max_gap_s: float = np.inf) -> np.ndarray:
    """The motor columns of ``signals`` (N, 7) through the actuator response, on the
    strictly increasing times ``t``, restarting after each gap over ``max_gap_s``;
    a new array (``settled_mask`` tells which rows are usable)."""
    check_actuator(delay_s, lag_s)
    t = np.asarray(t, dtype=float)
    out = np.array(signals, dtype=float)
    starts = _segment_starts(t, max_gap_s)
    for i0, i1 in zip(starts, np.append(starts[1:], t.size), strict=True):
        out[i0:i1, MOTOR_COLUMNS] = _segment_response(t[i0:i1], out[i0:i1, MOTOR_COLUMNS],
                                                      delay_s, lag_s)
    return out


def settled_mask(t: np.ndarray, delay_s: float, lag_s: float,
                 max_gap_s: float = np.inf) -> np.ndarray:
    """Rows of ``actuator_batch`` at least ``settling_time_s`` after their start."""
    t = np.asarray(t, dtype=float)
    starts = _segment_starts(t, max_gap_s)
    if t.size == 0:
        return np.zeros(0, dtype=bool)
    start_of = t[starts][np.searchsorted(starts, np.arange(t.size), side="right") - 1]
    return t - start_of >= settling_time_s(delay_s, lag_s)


def _segment_response(t: np.ndarray, u: np.ndarray, delay_s: float,
                      lag_s: float) -> np.ndarray:
    u = np.array(u, dtype=float)
    if delay_s > 0 and t.size:
        for c in range(u.shape[1]):
            u[:, c] = np.interp(t - delay_s, t, u[:, c])
    if lag_s > 0 and t.size > 1:
        a, one_minus_a, gain_new = _lag_coefficients(np.diff(t), lag_s)
        drive = one_minus_a[:, None] * u[:-1] + gain_new[:, None] * np.diff(u, axis=0)
        x = np.empty_like(u)
        x[0] = u[0]
        for k in range(a.size):  # a recursion with time-varying coefficients
            x[k + 1] = a[k] * x[k] + drive[k]
        u = x
    return u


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
