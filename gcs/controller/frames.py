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
