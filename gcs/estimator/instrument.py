"""Is the fit the excitation's, or the feedback's? A closed-loop check of FTR against
the known multisine.

Why. In closed loop the motor commands are the controller's answer to what moves the
vehicle, turbulence included: ``u = e + u_fb``, with ``u_fb`` correlated with the
equation error. Least squares (eq. 24) then mistakes the controller for the vehicle:
without excitation the simulated flight's B came out 80 % low inside 2-sigma bounds
of 10 %, and residual-based bounds (eq. 25, or the sandwich) cannot show it. Only a
signal from outside the loop can tell: the excitation ``e`` the vehicle adds to its
commands, which the station knows exactly (the EXC_* parameters and the announced
phase zero, ``gcs.contract.excitation``) and the vehicle knows of itself.

The measure. Per motor j of an axis, at the multisine's own harmonics of that motor
(the bins where its excitation's transform is at least half its largest), the
excitation's energy against the rest of the command's:

    share_j = sum |E_j(w)|^2 / sum |U_j(w) - E_j(w)|^2        (w: motor j's harmonics)

with U_j and E_j the windowed transforms (eq. 20, the fit's own forgetting, mean
removal, actuator and slope alignment). The rest, ``U - E``, is the feedback: its
answer to the excitation (about as large as the excitation itself, at the loop's
bandwidth and below: the controller opposes what the excitation does) and its answer
to the turbulence. So the share is about 1 when the excitation drives the loop and
falls toward 0 as the turbulence's share of the commands grows, which is when least
squares is biased. An axis's share pools its motors (less noisy than each alone).

Calibrated on the simulated vehicle (excitation amplitude swept from 40 us down to
2 us, the bias of the fit against its own 2-sigma bound): ``MIN_SHARE`` is where the
fits start to miss the truth by more than their bounds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs.estimator.model import MOTOR_SIGNALS, AxisModel

MIN_SHARE = 0.2
"""An axis whose commands carry less excitation than this, against the feedback, at
the excitation's frequencies, is feedback-dominated."""
MIN_EXCITED_FRACTION = 0.5
"""Of the window's (forgetting-weighted) samples, at least this share must have had
the excitation on, or the axis is not excited."""
OWN_BIN_LEVEL = 0.5
"""A bin is a motor's own when its excitation's transform is at least this fraction of
its largest."""


@dataclass(frozen=True)
class ExcitationCheck:
    """What the excitation says of one axis's fit.

    excited_fraction: forgetting-weighted share of the window's samples taken while
    the excitation ran (0: none, or the excitation is off now). share: the axis's
    excitation-to-feedback energy ratio at the excitation's frequencies (module
    docstring), None when it cannot be made; shares: the same per motor term.
    """

    excited_fraction: float
    share: float | None = None
    shares: dict[str, float] = field(default_factory=dict)

    def judge(self) -> tuple[str, str]:
        """(status, reason): ``not_excited``, ``feedback_dominated`` or ``ok``."""
        if self.excited_fraction <= 0.0:
            return "not_excited", "no excitation now"
        if self.excited_fraction < MIN_EXCITED_FRACTION:
            part = f"{100 * self.excited_fraction:.0f} %"
            return "not_excited", f"the excitation ran for {part} of the estimator's window"
        if self.share is None:
            return "not_excited", "the excitation does not reach this axis's motors"
        if not self.share >= MIN_SHARE:
            return "feedback_dominated", (
                f"the excitation is {self.share:.2f} of the feedback's activity at its "
                f"frequencies (at least {MIN_SHARE:g} needed): the loop biases the fit")
        return "ok", ""


class ExcitationMonitor:
    """The running check of one set of axes: ``add(t, motors, excitation)`` per sample,
    ``check(axis)`` at publish time (see the module docstring).

    motors: the (4,) commands reported (us); excitation: the (4,) excitation in them
    (us), None while there is none. Both pass through the same band filter
    (``band_filter``: a Butterworth low-pass just above the top bin, so content above
    the band, such as a limit cycle, does not leak into the bins through the short
    window of a fresh fit), then the fit's transform (eq. 20: its bins, its forgetting
    per ``sample_period_s``, on the samples' times).
    """

    def __init__(self, frequencies_hz, forgetting: float, sample_period_s: float) -> None:
        self.w = 2 * np.pi * np.asarray(frequencies_hz, dtype=float)
        self.forgetting = float(forgetting)
        self.sample_period_s = float(sample_period_s)
        self._sos = np.ascontiguousarray(
            band_filter(float(np.max(frequencies_hz)), sample_period_s))
        from scipy.signal import sosfilt_zi

        from gcs.estimator import kernels

        self._step = kernels.monitor_step  # compiled: numpy's small calls cost 20 us a sample
        self._zi_step = sosfilt_zi(self._sos)  # (sections, 2): the state a unit step holds
        self._zi: np.ndarray | None = None  # the filter runs on, across resets
        self._x = np.zeros(2 * len(MOTOR_SIGNALS))  # a sample's commands and excitation
        self.reset()

    def reset(self) -> None:
        """Forget the window (a restarted fit). The band filter runs on: restarted, its
        transient would ring in the band and read as feedback."""
        n = 2 * len(MOTOR_SIGNALS)
        # columns: the constant 1 (for the mean removal), the commands, the excitation;
        # row 0 is w = 0
        self._spectra = np.zeros((self.w.size + 1, n + 1), dtype=complex)
        self._y = np.ones(n + 1)
        self._excited_weight = 0.0
        self._excited_now = False
        self._last_t: float | None = None

    def add(self, t: float, motors: np.ndarray, excitation: np.ndarray | None) -> None:
        n = len(MOTOR_SIGNALS)
        x = self._x  # one array of one type into the kernel, whatever the caller's are
        x[:n] = motors
        if excitation is None:
            x[n:] = 0.0
        else:
            x[n:] = excitation
        if self._zi is None:  # start as if the signals had always been where they are
            self._zi = self._zi_step[:, :, None] * x[None, None, :]
        t = float(t)
        decay = 0.0 if self._last_t is None else self.forgetting ** (
            (t - self._last_t) / self.sample_period_s)
        self._last_t = t
        excited = excitation is not None
        self._excited_weight = decay * self._excited_weight + (1.0 if excited else 0.0)
        self._excited_now = excited
        # the band filter, then eq. 20 for each column
        self._step(self._sos, self._zi, x, t, decay, self.w, self._y, self._spectra)

    def run(self, t: np.ndarray, motors: np.ndarray, excitation: np.ndarray) -> None:
        """``add`` over a whole record at once (the same numbers, to rounding): t (N,),
        motors (N, 4), excitation (N, 4) with NaN rows where there is none. As live, the
        window starts afresh where the excitation last started; the filter runs on."""
        from scipy.signal import sosfilt

        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return
        excited = ~np.isnan(excitation).any(axis=1)
        x = np.concatenate([motors, np.where(excited[:, None], excitation, 0.0)], axis=1)
        if self._zi is None:
            self._zi = self._zi_step[:, :, None] * x[0][None, None, :]
        y, zi = sosfilt(self._sos, x, axis=0, zi=self._zi)
        self._zi = np.ascontiguousarray(zi)  # the layout ``add``'s kernel is compiled for
        starts = np.flatnonzero(excited & ~np.concatenate([[False], excited[:-1]]))
        first = int(starts[-1]) if starts.size else 0
        if first > 0:
            self.reset()
        t, y, excited = t[first:], y[first:], excited[first:]
        if self._last_t is not None:  # what came before decays to this record's end
            self._spectra *= self.forgetting ** ((t[-1] - self._last_t) / self.sample_period_s)
            self._excited_weight *= self.forgetting ** (
                (t[-1] - self._last_t) / self.sample_period_s)
        weights = self.forgetting ** ((t[-1] - t) / self.sample_period_s)
        columns = np.concatenate([np.ones((t.size, 1)), y], axis=1) * weights[:, None]
        self._spectra[0] += columns.sum(axis=0)
        for i0 in range(0, t.size, 20_000):  # phasors a chunk at a time: bounded memory
            i1 = i0 + 20_000
            phasors = np.exp(-1j * np.outer(self.w, t[i0:i1]))
            self._spectra[1:] += phasors @ columns[i0:i1]
        self._excited_weight += float(weights[excited].sum())
        self._excited_now = bool(excited[-1])
        self._last_t = float(t[-1])

    def check(self, axis: AxisModel) -> ExcitationCheck:
        return self.checks([axis])[0]

    def checks(self, axes: Sequence[AxisModel]) -> list[ExcitationCheck]:
        """``check`` of each of ``axes``, from one set of transforms."""
        weight = self._spectra[0, 0].real
        excited = self._excited_weight / weight if (self._excited_now and weight > 0) else 0.0
        if excited <= 0.0:
            return [ExcitationCheck(excited) for _ in axes]
        transforms = self.transforms()
        return [check_axis(axis, *transforms, excited) for axis in axes]

    def transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """(U, E): the (M, 4) band-filtered transforms of the commands and of the
        excitation, each with its window mean removed (as the fit's ``window_mean``)."""
        spectra = self._spectra
        mean = spectra[0, 1:].real / spectra[0, 0].real
        data = spectra[1:, 1:] - spectra[1:, :1] * mean[None, :]
        n = len(MOTOR_SIGNALS)
        return data[:, :n], data[:, n:]


def load_filters() -> None:
    """Import the filters now: scipy.signal is tens of MB and most of a second, which a
    station pays at its start rather than when the vehicle's parameters arrive (an
    offline estimate that never checks excitation never pays it)."""
    import scipy.signal  # noqa: F401


def band_filter(top_bin_hz: float, sample_period_s: float) -> np.ndarray:
    """Second-order sections of the monitor's low-pass: 6th-order Butterworth at 1.2
    times the top bin (its gain at the bins cancels out of the ratio; a limit cycle
    at twice the top bin is cut 60-fold)."""
    from scipy.signal import butter

    nyquist = 0.5 / sample_period_s
    cutoff = min(1.2 * top_bin_hz, 0.9 * nyquist)
    return butter(6, cutoff / nyquist, output="sos")


def check_axis(axis: AxisModel, U: np.ndarray, E: np.ndarray,
               excited_fraction: float) -> ExcitationCheck:
    """The check of one axis from the transforms (module docstring): U, E (M, 4) the
    motors' commands and excitations, band-filtered, window mean removed."""
    if excited_fraction <= 0.0:
        return ExcitationCheck(excited_fraction)
    shares = {}
    excitation_energy = feedback_energy = 0.0
    for k, regressor in enumerate(axis.regressors):
        if regressor not in MOTOR_SIGNALS:
            continue
        j = MOTOR_SIGNALS.index(regressor)
        e = E[:, j]
        size = np.abs(e)
        if not size.max() > 0:
            continue
        own = size >= OWN_BIN_LEVEL * size.max()
        excited = float(np.sum(size[own] ** 2))
        feedback = float(np.sum(np.abs(U[own, j] - e[own]) ** 2))
        shares[axis.parameters[k]] = excited / feedback if feedback > 0 else float("inf")
        excitation_energy += excited
        feedback_energy += feedback
    if not shares:
        return ExcitationCheck(excited_fraction)
    share = excitation_energy / feedback_energy if feedback_energy > 0 else float("inf")
    return ExcitationCheck(excited_fraction, share, shares)
