"""Control allocation and prioritized saturation for the NDI law (eqs. 3, 7, 11-18).

The model (eqs. 4-6) about trim, per axis, FRD body frame::

    omega_dot = A * omega + B @ (u - u_trim) + D

with ``omega = [p, q, r]`` (rad/s), ``A = ModelParams.damping`` (3,) in 1/s,
``B = ModelParams.effectiveness`` (3, 4) in rad/s^2 per PWM microsecond and ``u`` the
four motor commands (1000-2000 us). Given an angular-acceleration demand ``a`` (3,)
in rad/s^2 (the NDI's ``v - A*omega``, eq. 3), the motor increments ``du`` (4,) about
the collective solve the square system::

    [ B       ]        [ a ]
    [ 1 1 1 1 ] du  =  [ 0 ]          i.e.  du = M^-1 [a; 0],  M = [B; 1 1 1 1]

so that ``B @ du = a`` exactly and ``sum(du) = 0``: the attitude demand does not
change the total thrust (the collective, set by the altitude loop, does).

Relation to the paper (eqs. 7, 11-18). The paper inverts each axis separately and
gives each motor of the axis the whole demand::

    P2r = (v_phi - Ar*p) / Br,      P4r = (v_phi - Ar*p) / Cr          (13), (17)
    P1p = (v_theta - Ap*q) / Bp,    P3p = (v_theta - Ap*q) / Cp        (11), (15)
    Piy = (v_psi - Ay*r) / By_i,    i = 1..4                           (12, 14, 16, 18)

As printed, ``Br*P2r + Cr*P4r = 2*(v_phi - Ar*p)``: the motor pair produces twice the
demand (and the four yaw motors four times the yaw demand), so the printed law is ours
with the roll/pitch gains doubled and the yaw gains quadrupled. We share the demand
instead: ``P2r = a_r / (2*Br)``, ``P4r = a_r / (2*Cr)``, ``P1p = a_p / (2*Bp)``,
``P3p = a_p / (2*Cp)``, ``Piy = a_y / (4*By_i)``. For a symmetric plus frame
(``Br = -Cr``, ``Bp = -Cp``, ``|By_i|`` equal with the signs of eq. 1) this shared
split *is* the exact solution ``M^-1 [a; 0]`` above: each pair is thrust-neutral and
the yaw shares cancel in roll, pitch and thrust. For an asymmetric model (the paper's
``Br = -0.095``, ``Cr = 0.087``) the per-axis split is neither thrust-neutral
(``P2r + P4r = a_r/2 * (1/Br + 1/Cr) != 0``) nor decoupled (the yaw shares leak into
roll and pitch); the 4x4 inverse is the split plus the small correction that removes
both, and it applies unchanged to an X frame where every motor serves every axis.

Saturation (``saturate``). When ``collective + du`` leaves the motor limits, authority
is given up in this order, and what was given up is reported (``SaturationReport``):

1. yaw: the yaw share is scaled down (weakest axis, slowest to matter);
2. collective: shifted the least amount that fits the roll/pitch increments (attitude
   is kept, an altitude error is accepted); yaw then keeps any headroom left;
3. roll/pitch: scaled down together (the direction of the demand is kept) until their
   spread fits the range, centred in it; yaw gets whatever is left (usually nothing).

The output is always within the limits and finite.

Model checks (``check_model``) run before a model is pushed to the vehicle and before
the firmware adopts onboard estimates; an allocation (``Allocation``) is built once,
at validation time, so the control loop never inverts or raises.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.controller.frames import geometry
from gcs.estimator.model import AXES

MAX_CONDITION = 100.0
"""Largest accepted condition number of the row-normalized allocation matrix ``M``.

A symmetric plus or X frame gives exactly 1 (its rows are orthogonal); the paper's
asymmetric model about 1.05. Near-collinear rows (e.g. all yaw terms of one sign,
which makes the yaw row parallel to the thrust row) push it towards infinity.
"""


@dataclass(frozen=True)
class MotorLimits:
    """Motor command range in PWM microseconds (SERVO_OUTPUT_RAW units)."""

    min_us: float = 1000.0
    max_us: float = 2000.0

    def __post_init__(self) -> None:
        lo, hi = float(self.min_us), float(self.max_us)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"motor limits need finite min_us < max_us, got {lo}, {hi}")
        object.__setattr__(self, "min_us", lo)
        object.__setattr__(self, "max_us", hi)

    @property
    def span_us(self) -> float:
        return self.max_us - self.min_us


@dataclass(frozen=True)
class SaturationReport:
    """What the saturation gave up on one tick (for telemetry and anti-windup).

    yaw_fraction:        fraction of the yaw increments delivered, 0..1 (1: all).
    collective_shift_us: collective actually applied minus collective commanded, us.
    rp_fraction:         fraction of the roll/pitch increments delivered, 0..1.
    invalid_input:       a non-finite input was replaced (zero increments; a
                         non-finite collective by the middle of the range).
    """

    yaw_fraction: float = 1.0
    collective_shift_us: float = 0.0
    rp_fraction: float = 1.0
    invalid_input: bool = False

    @property
    def yaw_limited(self) -> bool:
        return self.yaw_fraction < 1.0

    @property
    def collective_limited(self) -> bool:
        return self.collective_shift_us != 0.0

    @property
    def rp_limited(self) -> bool:
        return self.rp_fraction < 1.0

    @property
    def saturated(self) -> bool:
        return self.yaw_limited or self.collective_limited or self.rp_limited


NOT_SATURATED = SaturationReport()
DEFAULT_LIMITS = MotorLimits()


# -- allocation -------------------------------------------------------------------------


def allocation_matrix(effectiveness: np.ndarray) -> np.ndarray:
    """``M = [B; 1 1 1 1]`` (4, 4): three torque rows and the thrust-sum row."""
    b = np.asarray(effectiveness, dtype=float)
    if b.shape != (3, 4):
        raise ValueError(f"effectiveness must be (3, 4), got {b.shape}")
    return np.vstack([b, np.ones((1, 4))])


def allocation_condition(effectiveness: np.ndarray) -> float:
    """Condition number of ``M`` with each row scaled to unit norm (``inf`` if singular).

    Rows are normalized because their units differ by orders of magnitude (yaw terms
    are ~100x smaller than roll/pitch terms, the thrust row is dimensionless); the raw
    condition number would measure that scaling, not how independent the rows are.
    """
    m = allocation_matrix(effectiveness)
    if not np.all(np.isfinite(m)):
        return float("inf")
    norms = np.linalg.norm(m, axis=1)
    if np.any(norms == 0.0):
        return float("inf")
    cond = float(np.linalg.cond(m / norms[:, None]))
    return cond if np.isfinite(cond) else float("inf")


@dataclass(frozen=True)
class Allocation:
    """The inverse of ``M = [B; 1 1 1 1]``, built and checked once per model.

    ``inverse[:, k]`` for k = 0, 1, 2 are the motor increments per rad/s^2 of roll,
    pitch and yaw demand; column 3 (per unit of thrust sum) is unused by the NDI since
    the attitude demand is thrust-neutral.
    """

    effectiveness: np.ndarray
    inverse: np.ndarray
    condition: float

    @classmethod
    def from_effectiveness(
        cls, effectiveness: np.ndarray, max_condition: float = MAX_CONDITION
    ) -> Allocation:
        """Invert ``M``; ``ValueError`` if it is non-finite, singular or ill-conditioned."""
        b = np.array(effectiveness, dtype=float)
        if b.shape != (3, 4):
            raise ValueError(f"effectiveness must be (3, 4), got {b.shape}")
        if not np.all(np.isfinite(b)):
            raise ValueError("effectiveness is not finite")
        condition = allocation_condition(b)
        if not condition <= max_condition:
            raise ValueError(
                f"allocation [B; 1 1 1 1] is singular or badly conditioned "
                f"(condition {condition:.3g} > {max_condition:.3g})"
            )
        inverse = np.linalg.inv(allocation_matrix(b))
        b.setflags(write=False)
        inverse.setflags(write=False)
        return cls(b, inverse, condition)

    def increments(self, accel_demand: np.ndarray) -> np.ndarray:
        """``du = M^-1 [a; 0]``: motor increments (4,) in us for ``a`` (3,) in rad/s^2."""
        return self.inverse[:, :3] @ np.asarray(accel_demand, dtype=float)

    def split(self, accel_demand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The increments as (roll+pitch part, yaw part), the split ``saturate`` needs."""
        a = np.asarray(accel_demand, dtype=float)
        return self.inverse[:, :2] @ a[:2], self.inverse[:, 2] * a[2]


def allocate(
    effectiveness: np.ndarray, accel_demand: np.ndarray, collective_us: float = 0.0
) -> np.ndarray:
    """Motor commands about ``collective_us`` that produce ``accel_demand`` (eqs. 3, 7).

    Returns ``collective_us + du`` (4,) with ``du = M^-1 [a; 0]`` (see the module
    docstring): ``B @ du = a`` and ``sum(du) = 0``. With the default
    ``collective_us = 0`` the result is the increments themselves. No saturation is
    applied (see ``saturate``).

    This builds and checks the inverse on every call and raises ``ValueError`` for a
    singular or badly conditioned model: it is for validation and offline use. A
    control loop builds an ``Allocation`` once and calls its ``increments``.
    """
    return float(collective_us) + Allocation.from_effectiveness(effectiveness).increments(
        accel_demand
    )


# -- saturation -------------------------------------------------------------------------


def _largest_fraction(base: np.ndarray, delta: np.ndarray, limits: MotorLimits) -> float:
    """Largest k in [0, 1] with ``base + k*delta`` inside the limits (base inside)."""
    k = 1.0
    up = delta > 0.0
    down = delta < 0.0
    if np.any(up):
        k = min(k, float(np.min((limits.max_us - base[up]) / delta[up])))
    if np.any(down):
        k = min(k, float(np.min((limits.min_us - base[down]) / delta[down])))
    return max(k, 0.0)


def saturate(
    collective_us: float,
    rp_increments_us: np.ndarray,
    yaw_increments_us: np.ndarray,
    limits: MotorLimits = DEFAULT_LIMITS,
) -> tuple[np.ndarray, SaturationReport]:
    """Motor commands inside ``limits``, giving up yaw, then collective, then roll/pitch.

    ``rp_increments_us`` and ``yaw_increments_us`` (4,) are the roll+pitch and yaw
    parts of the allocation (``Allocation.split``). Returns the commands (4,) and the
    report. Never raises on finite-or-not numbers and never returns NaN.
    """
    invalid = False
    rp = np.asarray(rp_increments_us, dtype=float)
    yaw = np.asarray(yaw_increments_us, dtype=float)
    collective = float(collective_us)
    if not np.all(np.isfinite(rp)):
        rp, invalid = np.zeros(4), True
    if not np.all(np.isfinite(yaw)):
        yaw, invalid = np.zeros(4), True
    if not np.isfinite(collective):
        collective, invalid = 0.5 * (limits.min_us + limits.max_us), True

    rp_fraction = 1.0
    spread = float(np.max(rp) - np.min(rp))
    if spread > limits.span_us:
        # Step 3: even the best collective cannot fit roll/pitch. Scaling both together
        # keeps the direction of the attitude demand; the scaled set fills the range.
        rp_fraction = limits.span_us / spread
        rp = rp * rp_fraction
        applied = limits.min_us - float(np.min(rp))
    else:
        base = collective + rp
        if np.max(base) > limits.max_us:
            # Step 2: yaw cannot make room for roll/pitch; lower the collective the least.
            applied = collective + (limits.max_us - float(np.max(base)))
        elif np.min(base) < limits.min_us:
            applied = collective + (limits.min_us - float(np.min(base)))
        else:
            applied = collective
    base = applied + rp
    # Step 1 (and the leftovers of 2, 3): yaw takes what headroom remains.
    yaw_fraction = _largest_fraction(base, yaw, limits)
    motors = np.clip(base + yaw_fraction * yaw, limits.min_us, limits.max_us)
    report = SaturationReport(
        yaw_fraction=yaw_fraction,
        collective_shift_us=applied - collective,
        rp_fraction=rp_fraction,
        invalid_input=invalid,
    )
    return motors, report


def mix(
    allocation: Allocation,
    accel_demand: np.ndarray,
    collective_us: float,
    limits: MotorLimits = DEFAULT_LIMITS,
) -> tuple[np.ndarray, SaturationReport]:
    """Allocate ``accel_demand`` (3,) about ``collective_us`` and saturate: (4,), report."""
    rp, yaw = allocation.split(accel_demand)
    return saturate(collective_us, rp, yaw, limits)


# -- model checks -----------------------------------------------------------------------


@dataclass(frozen=True)
class ModelCheckLimits:
    """Plausibility bounds for a model before the NDI may fly it.

    min_rp/min_yaw_effectiveness: smallest |B| (rad/s^2/us) where the frame geometry
        says a motor acts on roll/pitch or yaw. Nominal roll/pitch ~0.09, yaw ~0.001;
        the paper's learning flight started from 0.03, which must still be accepted.
        A too-small B makes the inversion command huge increments (a gain blow-up).
    max_rp/max_yaw_effectiveness: largest plausible |B| (10x nominal or more).
    max_damping: largest plausible |A| (1/s); the paper's estimates wander up to ~20.
    cross_ratio: on a frame where the geometry says a motor does not act on an axis,
        its |B| must stay below this fraction of the smallest on-axis |B| of that axis
        (larger means the model was identified for another frame type).
    max_condition: see ``MAX_CONDITION``.
    """

    min_rp_effectiveness: float = 0.01
    min_yaw_effectiveness: float = 1e-4
    max_rp_effectiveness: float = 1.0
    max_yaw_effectiveness: float = 0.05
    max_damping: float = 50.0
    cross_ratio: float = 0.5
    max_condition: float = MAX_CONDITION


DEFAULT_CHECKS = ModelCheckLimits()


def check_model(params: Any, frame: str, limits: ModelCheckLimits = DEFAULT_CHECKS) -> list[str]:
    """Problems that make ``params`` unfit for the NDI on ``frame``; empty if fit.

    ``params`` is a ``ModelParams`` or anything with ``damping`` (3,) and
    ``effectiveness`` (3, 4) (raw values off the wire are checked before a
    ``ModelParams`` is built). Checks, against ``frames.torque_directions()``:
    finite values, signs that match the geometry (eq. 1: a motor on the right rolls
    left, ...), magnitudes within ``limits``, no large terms where the frame has
    none, and an invertible, well-conditioned allocation ``[B; 1 1 1 1]``.
    """
    try:
        directions = geometry(frame).torque_directions()
    except ValueError as exc:
        return [str(exc)]
    try:
        damping = np.asarray(params.damping, dtype=float).reshape(-1)
        b = np.asarray(params.effectiveness, dtype=float)
    except (AttributeError, TypeError, ValueError) as exc:
        return [f"not a model parameter set: {exc}"]
    if damping.shape != (3,) or b.shape != (3, 4):
        return [f"damping must be (3,), effectiveness (3, 4); got {damping.shape}, {b.shape}"]

    problems: list[str] = []
    for i, axis in enumerate(AXES):
        if not np.isfinite(damping[i]):
            problems.append(f"{axis}: damping is not finite ({damping[i]})")
        elif abs(damping[i]) > limits.max_damping:
            problems.append(
                f"{axis}: |damping| {abs(damping[i]):.3g} 1/s exceeds {limits.max_damping:g}"
            )
    for i, axis in enumerate(AXES):
        lo = limits.min_yaw_effectiveness if axis == "yaw" else limits.min_rp_effectiveness
        hi = limits.max_yaw_effectiveness if axis == "yaw" else limits.max_rp_effectiveness
        on_axis = np.abs(directions[i]) > 1e-9
        for j in range(4):
            value = b[i, j]
            where = f"{axis}: motor {j + 1} effectiveness {value:+.4g}"
            if not np.isfinite(value):
                problems.append(f"{where} is not finite")
            elif on_axis[j]:
                expected = np.sign(directions[i, j])
                if abs(value) < lo:
                    problems.append(f"{where} is too small (|B| < {lo:g} rad/s^2/us)")
                elif np.sign(value) != expected:
                    sense = "positive" if expected > 0 else "negative"
                    problems.append(
                        f"{where} has the wrong sign for a {frame} frame (geometry says {sense})"
                    )
                elif abs(value) > hi:
                    problems.append(f"{where} is implausibly large (|B| > {hi:g})")
        on_values = np.abs(b[i, on_axis])
        if np.all(np.isfinite(b[i])) and on_values.size and np.any(~on_axis):
            cross_bound = limits.cross_ratio * float(np.min(on_values))
            for j in np.flatnonzero(~on_axis):
                if abs(b[i, j]) > max(cross_bound, lo):
                    problems.append(
                        f"{axis}: motor {j + 1} effectiveness {b[i, j]:+.4g} where a {frame} "
                        f"frame has none (model identified for another frame?)"
                    )
    if np.all(np.isfinite(b)):
        condition = allocation_condition(b)
        if not condition <= limits.max_condition:
            problems.append(
                f"allocation [B; 1 1 1 1] is singular or badly conditioned "
                f"(condition {condition:.3g} > {limits.max_condition:g})"
            )
    return problems
