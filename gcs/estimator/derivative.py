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

The slope is computed once, for every estimator, by the sample front end
(``gcs.estimator.preprocess``; the window's arithmetic is
``gcs.estimator.kernels.slope_window``). The tests hold it against a vectorized numpy
form of the algebra above.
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
