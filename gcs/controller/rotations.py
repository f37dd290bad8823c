"""Attitude as a quaternion, a rotation matrix and ZYX Euler angles (pure math, no I/O).

Conventions, stated once for the project's attitude (the frames themselves are in
``gcs.controller.frames``):

- The body frame is FRD (x forward, y right, z down), the world frame NED.
- A quaternion is ``wxyz`` (scalar first) and a unit quaternion stands for
  ``R_ned_body``: it rotates body vectors into NED, ``v_ned = R_ned_body v_body``.
- Euler angles are ZYX (yaw psi, then pitch theta, then roll phi), radians:

      R_ned_body = Rz(psi) Ry(theta) Rx(phi)
      phi = atan2(R32, R33)    theta = -asin(R31)    psi = atan2(R21, R11)

  as MAVLink's ATTITUDE reports them.

``q`` and ``-q`` are the same rotation; these functions do not pick a sign.
"""

from __future__ import annotations

import math

import numpy as np


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """(4,) unit ``wxyz`` of ``R_ned_body = Rz(yaw) Ry(pitch) Rx(roll)`` (ZYX Euler angles)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quaternion(q_wxyz: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad, ZYX, of the rotation ``R_ned_body`` given as unit ``wxyz``."""
    w, x, y, z = (float(c) for c in q_wxyz)
    r31 = 2.0 * (x * z - w * y)
    roll = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    pitch = -math.asin(max(-1.0, min(1.0, r31)))  # clamp: rounding can push |R31| past 1
    yaw = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_from_quaternion(q_wxyz: np.ndarray) -> np.ndarray:
    """(3, 3) ``R_ned_body`` of a unit quaternion ``wxyz``."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
