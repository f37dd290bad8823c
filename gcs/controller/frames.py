"""Frame geometry: where each motor sits and which way its torque acts.

Conventions, stated once for the whole project:

- Body frame FRD: x forward, y right, z down. Rates p, q, r about x, y, z in rad/s.
- A motor at body position (x, y) producing thrust T (along -z) makes the torque
  ``r x F = (-y*T, x*T, 0)``: a motor on the right (+y) rolls left (negative roll),
  a motor at the rear (-x) pitches nose down (negative pitch).
- Its reaction (drag) torque acts about z with ``yaw_sign``: a propeller spinning
  clockwise seen from above pushes the body anticlockwise seen from above, which is
  negative about z-down, so CW motors have ``yaw_sign = -1`` and CCW motors ``+1``.

Plus frame, numbered as the paper (Fig. 1): P1 rear, P2 right, P3 front, P4 left; P1
and P3 spin CW, P2 and P4 CCW. With these, Br < 0, Cr > 0, Bp < 0, Cp > 0 (eq. 1).

X frame, numbered as ArduCopter: 1 front-right (CCW), 2 rear-left (CCW), 3 front-left
(CW), 4 rear-right (CW).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameGeometry:
    """Motor layout in units of the arm length (centre to motor axis)."""

    name: str
    motor_xy: np.ndarray  # (4, 2) body x, y of each motor / arm length
    yaw_sign: np.ndarray  # (4,) sign of each motor's reaction torque about body z

    def __post_init__(self) -> None:
        xy = np.asarray(self.motor_xy, dtype=float)
        signs = np.asarray(self.yaw_sign, dtype=float)
        if xy.shape != (4, 2) or signs.shape != (4,):
            raise ValueError("a quadrotor frame has 4 motors: motor_xy (4, 2), yaw_sign (4,)")
        object.__setattr__(self, "motor_xy", xy)
        object.__setattr__(self, "yaw_sign", signs)

    def torque_directions(self) -> np.ndarray:
        """(3, 4) signs/levers of each motor's torque per unit thrust (roll, pitch, yaw).

        Rows roll and pitch are ``-y`` and ``x`` (arm-length units); the yaw row is
        ``yaw_sign``. Multiplying by thrust slope, arm length and 1/inertia gives the
        effectiveness matrix ``B`` of ``gcs.estimator.model.ModelParams``.
        """
        return np.vstack([-self.motor_xy[:, 1], self.motor_xy[:, 0], self.yaw_sign])


_D = np.sqrt(0.5)

PLUS = FrameGeometry(
    "plus",
    motor_xy=[[-1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, -1.0]],
    yaw_sign=[-1.0, 1.0, -1.0, 1.0],
)
X = FrameGeometry(
    "x",
    motor_xy=[[_D, _D], [-_D, -_D], [_D, -_D], [-_D, _D]],
    yaw_sign=[1.0, 1.0, -1.0, -1.0],
)

FRAME_GEOMETRY = {"plus": PLUS, "x": X}


def geometry(frame: str) -> FrameGeometry:
    """The motor layout of a frame type; ValueError for an unknown one."""
    try:
        return FRAME_GEOMETRY[frame]
    except KeyError:
        raise ValueError(f"unknown frame {frame!r}; expected one of {tuple(FRAME_GEOMETRY)}")\
            from None


MATCH_TOLERANCE_RAD = np.radians(30.0)
"""A rotor matches one of a frame's motors when its direction from the centre is within
this angle of the motor's: airframes differ in arm length and in how wide their X is
(a wide X puts its front motors some 60 deg off the nose), not in which motor sits in
which quadrant. Under 45 deg, so no rotor can be near two motors of one frame."""


@dataclass(frozen=True)
class RotorMatch:
    """An autopilot's rotor layout matched to one of ours.

    frame: ``"plus"`` or ``"x"``. order: for each of our motors 1..4 (as ``geometry``
    numbers them), the autopilot's motor number (1-based) at that place with that spin.
    """

    frame: str
    order: tuple[int, int, int, int]


def match_rotors(rotors_xy: np.ndarray, ccw: np.ndarray) -> RotorMatch | None:
    """Which of our frames a quadrotor's rotors form, and in what order.

    ``rotors_xy`` (4, 2): each rotor's body x, y (FRD, any unit: only directions count),
    in the autopilot's motor order; ``ccw`` (4,): whether it spins counter-clockwise
    seen from above (so that its reaction torque is positive about z-down, the
    ``yaw_sign`` of +1 in this module's convention). Returns the frame whose every
    motor has exactly one rotor within ``MATCH_TOLERANCE_RAD`` of its direction with
    the same spin, and the order; None when no frame matches (another layout, or the
    same layout with the propellers turning the other way: the model's yaw signs
    would be wrong).
    """
    xy = np.asarray(rotors_xy, dtype=float)
    spins = np.asarray(ccw, dtype=bool)
    if xy.shape != (4, 2) or spins.shape != (4,) or not np.all(np.isfinite(xy)):
        return None
    if np.any(np.hypot(xy[:, 0], xy[:, 1]) == 0.0):
        return None  # a rotor at the centre has no direction
    theirs = np.arctan2(xy[:, 1], xy[:, 0])
    matches = []
    for frame in FRAME_GEOMETRY.values():
        ours = np.arctan2(frame.motor_xy[:, 1], frame.motor_xy[:, 0])
        order = []
        for k in range(4):
            gap = np.abs(np.angle(np.exp(1j * (theirs - ours[k]))))
            same_spin = spins == (frame.yaw_sign[k] > 0)
            found = np.flatnonzero((gap <= MATCH_TOLERANCE_RAD) & same_spin)
            if found.size != 1:
                break
            order.append(int(found[0]) + 1)
        if len(order) == 4 and len(set(order)) == 4:
            matches.append(RotorMatch(frame.name, tuple(order)))
    # a layout halfway between plus and X (rotated 22.5 deg) is neither
    return matches[0] if len(matches) == 1 else None
