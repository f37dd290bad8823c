"""Attitude math against an independent construction: ``Rz(yaw) Ry(pitch) Rx(roll)``
built from elementary rotation matrices, and MAVLink's FRD-in-NED sense of each angle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.controller.rotations import (
    euler_from_quaternion,
    quaternion_from_euler,
    rotation_from_quaternion,
)


def rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_euler_angles_zyx():
    roll, pitch, yaw = 0.4, -0.3, 2.5
    q = quaternion_from_euler(roll, pitch, yaw)
    assert euler_from_quaternion(q) == pytest.approx((roll, pitch, yaw), abs=1e-12)
    np.testing.assert_allclose(
        rotation_from_quaternion(q), rz(yaw) @ ry(pitch) @ rx(roll), atol=1e-12
    )


def test_round_trip_over_the_whole_range_and_unit_norm():
    rng = np.random.default_rng(0)
    for _ in range(200):
        roll, yaw = rng.uniform(-math.pi + 1e-6, math.pi - 1e-6, 2)
        pitch = rng.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        q = quaternion_from_euler(roll, pitch, yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        assert euler_from_quaternion(q) == pytest.approx((roll, pitch, yaw), abs=1e-9)
        r = rotation_from_quaternion(q)
        np.testing.assert_allclose(r, rz(yaw) @ ry(pitch) @ rx(roll), atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        # q and -q are the same rotation
        np.testing.assert_allclose(rotation_from_quaternion(-q), r, atol=1e-12)


def test_each_angle_turns_the_body_as_mavlink_says():
    nose, right_wing = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    # yaw +90 deg: the nose points east
    r = rotation_from_quaternion(quaternion_from_euler(0.0, 0.0, math.pi / 2))
    np.testing.assert_allclose(r @ nose, [0.0, 1.0, 0.0], atol=1e-12)
    # pitch up: the nose rises (negative down component)
    r = rotation_from_quaternion(quaternion_from_euler(0.0, 0.3, 0.0))
    assert (r @ nose)[2] == pytest.approx(-math.sin(0.3))
    # roll right: the right wing drops (positive down component)
    r = rotation_from_quaternion(quaternion_from_euler(0.3, 0.0, 0.0))
    assert (r @ right_wing)[2] == pytest.approx(math.sin(0.3))


def test_pitch_at_the_gimbal_limit_stays_finite():
    """Rounding can push |R31| just past 1 at pitch +-90 deg; the angle is clamped."""
    for pitch in (math.pi / 2, -math.pi / 2):
        q = quaternion_from_euler(0.0, pitch, 0.0) * (1.0 + 1e-12)
        _, got, _ = euler_from_quaternion(q)
        assert got == pytest.approx(pitch, abs=1e-5)
