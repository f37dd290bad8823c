"""What the excitation parameters mean to both ends: the multisine, which motors it
drives, and the FTR estimator whose bins are its harmonics (docs/architecture.md §3).

The orthogonal multisine is a pure function of ``EXC_PERIOD``, ``EXC_FMIN`` and
``EXC_FMAX`` (``gcs.estimator.multisine``): the vehicle flies it, and the station,
knowing the same parameters, uses its harmonics as the estimator's bins without being
told them. The harmonics need no phase optimisation (``harmonic_indices``), so the
station's estimator configuration is cheap to build; only the vehicle needs the
optimised phases, for the signal itself.

The contract vehicle's actuator: telemetry reports the command computed at a tick,
which a zero-order hold applies until the next one (half a tick late on average), and
the motors follow it with a first-order lag. Both ends compensate the same response,
``exp(-s*delay) / (1 + s*lag)`` (``gcs.estimator.actuator``), in their estimators;
``VEHICLE_ACTUATOR`` is the simulated vehicle's, the default for a vehicle that speaks
the contract (another vehicle's motors are not assumed to be these).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from gcs.contract.dialect import CONTROL_RATE_HZ
from gcs.contract.parameters import (
    EXC_AMP_RP,
    EXC_AMP_Y,
    EXC_AXES,
    EXC_ENABLE,
    EXC_FMAX,
    EXC_FMIN,
    EXC_PERIOD,
    FTR_LAMBDA,
    value_or_default,
)
from gcs.estimator.actuator import Actuator
from gcs.estimator.ftr import FtrConfig, window_of
from gcs.estimator.model import AXES
from gcs.estimator.multisine import (
    MultisineDesign,
    check_design,
    design_multisine,
    harmonic_indices,
)

VEHICLE_ACTUATOR = Actuator(delay_s=0.5 / CONTROL_RATE_HZ, lag_s=0.03)
"""The simulated vehicle's actuator: half a control tick of zero-order hold, and its
motors' 30 ms time constant."""
AXIS_BITS = {"roll": 1, "pitch": 2, "yaw": 4}
"""``EXC_AXES`` bits."""
N_MOTORS = 4
MAX_BINS = 200
"""More harmonics than this make an estimator too slow for a live station: refused."""


def excitation_settings(params: Mapping[str, float]) -> tuple[float, float, float]:
    """(period s, lowest Hz, highest Hz): all that makes the multisine's shape."""
    return (value_or_default(params, EXC_PERIOD), value_or_default(params, EXC_FMIN),
            value_or_default(params, EXC_FMAX))


def excitation_frequencies_hz(params: Mapping[str, float]) -> tuple[float, ...]:
    """Every harmonic the multisine of ``params`` uses, sorted (the estimator's bins)."""
    period, f_min, f_max = excitation_settings(params)
    return tuple((harmonic_indices(period, f_min, f_max) / period).tolist())


def excitation_design(params: Mapping[str, float],
                      control_rate_hz: float = CONTROL_RATE_HZ) -> MultisineDesign:
    """The unit-amplitude multisine of ``params``, one input per motor (cached by its
    settings; the first build of a new one optimises phases and takes seconds)."""
    period, f_min, f_max = excitation_settings(params)
    return design_multisine(N_MOTORS, period_s=period, f_min_hz=f_min, f_max_hz=f_max,
                            sample_period_s=1.0 / control_rate_hz, amplitude=1.0)


def excitation_refusal(params: Mapping[str, float],
                       control_rate_hz: float = CONTROL_RATE_HZ) -> str | None:
    """Why the multisine of ``params`` cannot be flown and estimated (None if it can):
    each shape parameter may be in its range while together they leave fewer harmonics
    than motors, or more than the estimators take (``MAX_BINS``)."""
    period, f_min, f_max = excitation_settings(params)
    try:
        check_design(N_MOTORS, period, f_min, f_max, 1.0 / control_rate_hz)
    except ValueError as exc:
        return str(exc)
    count = harmonic_indices(period, f_min, f_max).size
    if count > MAX_BINS:
        return (f"{f_min:g}-{f_max:g} Hz over a {period:g} s period makes {count} harmonics; "
                f"the estimators take at most {MAX_BINS} (shorten EXC_PERIOD or the band)")
    return None


def excitation_on(params: Mapping[str, float]) -> bool:
    return value_or_default(params, EXC_ENABLE) == 1.0


def excited_axes(params: Mapping[str, float]) -> tuple[str, ...]:
    """The axes ``EXC_AXES`` selects (whether or not the excitation is on)."""
    bits = int(value_or_default(params, EXC_AXES))
    return tuple(a for a in AXES if bits & AXIS_BITS[a])


def excitation_amplitudes_us(params: Mapping[str, float],
                             torque_directions: np.ndarray) -> np.ndarray:
    """(4,) multisine amplitude per motor: every motor that serves an excited axis
    (``torque_directions`` (3, 4), the frame's) gets that axis's amplitude, the larger
    one where axes share a motor."""
    amp_rp = value_or_default(params, EXC_AMP_RP)
    amp_y = value_or_default(params, EXC_AMP_Y)
    amps = np.zeros(N_MOTORS)
    for axis in excited_axes(params):
        serves = np.abs(torque_directions[AXES.index(axis)]) > 1e-9
        amps[serves] = np.maximum(amps[serves], amp_y if axis == "yaw" else amp_rp)
    return amps


def estimator_config(params: Mapping[str, float], actuator: Actuator = VEHICLE_ACTUATOR,
                     control_rate_hz: float = CONTROL_RATE_HZ) -> FtrConfig:
    """The FTR settings for a vehicle with ``params``: the multisine's harmonics as
    bins, ``FTR_LAMBDA`` per control tick, and the actuator (ValueError for an
    excitation with more than ``MAX_BINS`` harmonics, or settings FTR refuses)."""
    bins = excitation_frequencies_hz(params)
    if len(bins) > MAX_BINS:
        raise ValueError(f"the excitation has {len(bins)} harmonics; the station estimates "
                         f"with at most {MAX_BINS} (shorten EXC_PERIOD or the band)")
    return FtrConfig(
        frequencies_hz=bins,
        window_s=window_of(value_or_default(params, FTR_LAMBDA), 1.0 / control_rate_hz),
        sample_period_s=1.0 / control_rate_hz,
        actuator=actuator,
    )


class ExcitationReference:
    """The multisine as it appears in the reported motor commands: ``at(t)`` is the
    (4,) excitation, in us, in the commands reported at vehicle time ``t``, from the
    vehicle's announced phase-zero time (``gcs.contract.estimates``: ``exc``), its
    EXC_* parameters and its frame (which motors serve which excited axis).

    ``design`` is the unit-amplitude multisine (``excitation_design``: building a new
    one optimises phases and takes seconds, so a station builds it off its hot paths).
    Before the phase zero the excitation is zero.
    """

    def __init__(self, design: MultisineDesign, amplitudes_us: np.ndarray,
                 reference_t: float) -> None:
        self.design = design
        self.amplitudes_us = np.asarray(amplitudes_us, dtype=float).copy()
        self.reference_t = float(reference_t)

    def at(self, t: float) -> np.ndarray:
        s = t - self.reference_t
        if s < 0.0:
            return np.zeros(N_MOTORS)
        return self.design.at(s, self.amplitudes_us)

    def batch(self, t: np.ndarray) -> np.ndarray:
        """(N, 4) for the times ``t`` (N,)."""
        t = np.asarray(t, dtype=float)
        out = self.design.signals(t - self.reference_t) * self.amplitudes_us
        out[t < self.reference_t] = 0.0
        return out


def excitation_segments(announcements) -> list[tuple[float, float]]:
    """The spans ``[start, stop)`` (vehicle time, s) during which the excitation ran,
    from the vehicle's announcements ``(t, on)`` (``gcs.contract.estimates``: an ``on``
    carries the phase-zero time and repeats; an ``off`` carries when it stopped). A
    span still open at the end has ``stop`` = inf."""
    spans: list[tuple[float, float]] = []
    start = None
    for t, on in sorted(announcements, key=lambda a: a[0]):
        if on and start is None:
            start = t
        elif on and start is not None and t != start:
            spans.append((start, t))  # a new phase zero: the old excitation stopped
            start = t
        elif not on and start is not None and t >= start:
            spans.append((start, t))
            start = None
    if start is not None:
        spans.append((start, float("inf")))
    return spans


def reference_signal(params: Mapping[str, float], torque_directions: np.ndarray,
                     announcements, t: np.ndarray,
                     control_rate_hz: float = CONTROL_RATE_HZ) -> np.ndarray:
    """(N, 4) the excitation in the commands reported at the times ``t``, NaN rows where
    none ran: the multisine of ``params`` (designed here: seconds for a new design),
    the amplitudes of their EXC_AXES on the frame's motors, phased by the
    announcements."""
    t = np.asarray(t, dtype=float)
    out = np.full((t.size, N_MOTORS), np.nan)
    spans = excitation_segments(announcements)
    if not spans:
        return out
    design = excitation_design(params, control_rate_hz)
    amplitudes = excitation_amplitudes_us(params, torque_directions)
    for start, stop in spans:
        inside = (t >= start) & (t < stop)
        if inside.any():
            out[inside] = ExcitationReference(design, amplitudes, start).batch(t[inside])
    return out
