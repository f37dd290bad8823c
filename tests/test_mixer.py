"""Allocation, prioritized saturation and model checks (gcs.controller.mixer)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from gcs.controller import frames
from gcs.controller.mixer import (
    Allocation,
    MotorLimits,
    allocate,
    allocation_condition,
    check_model,
    mix,
    saturate,
)
from gcs.estimator.model import PAPER_TRUTH, ModelParams

MAGNITUDE = np.array([0.09, 0.09, 0.0012])  # rad/s^2/us per unit lever, roll/pitch/yaw
X_TRUTH = ModelParams(
    damping=[-0.36, -0.36, -0.30],
    effectiveness=frames.X.torque_directions() * MAGNITUDE[:, None],
)
SYMMETRIC_PLUS = ModelParams(
    damping=[-0.36, -0.36, -0.30],
    effectiveness=frames.PLUS.torque_directions() * MAGNITUDE[:, None],
)
MODELS = {"plus": PAPER_TRUTH, "x": X_TRUTH}


# -- allocation -------------------------------------------------------------------------


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_allocation_produces_the_demand_and_is_thrust_neutral(frame: str) -> None:
    b = MODELS[frame].effectiveness
    rng = np.random.default_rng(1)
    for demand in [np.array([3.0, -2.0, 0.5]), *rng.normal(0.0, 5.0, (20, 3))]:
        du = allocate(b, demand)
        np.testing.assert_allclose(b @ du, demand, rtol=0, atol=1e-9)
        assert abs(du.sum()) < 1e-9
        commands = allocate(b, demand, 1500.0)
        np.testing.assert_allclose(commands - 1500.0, du, atol=1e-9)


def test_symmetric_plus_is_the_shared_per_axis_split_of_eqs_11_18() -> None:
    b = SYMMETRIC_PLUS.effectiveness
    br, cr = b[0, 1], b[0, 3]
    bp, cp = b[1, 0], b[1, 2]
    by = b[2]
    a_r, a_p, a_y = 2.0, -1.5, 0.4
    # Eqs. 11-18 with each axis's demand shared between its motors (half per roll/pitch
    # motor, a quarter per yaw motor).
    shared = np.array(
        [
            a_p / (2 * bp) + a_y / (4 * by[0]),
            a_r / (2 * br) + a_y / (4 * by[1]),
            a_p / (2 * cp) + a_y / (4 * by[2]),
            a_r / (2 * cr) + a_y / (4 * by[3]),
        ]
    )
    np.testing.assert_allclose(allocate(b, [a_r, a_p, a_y]), shared, atol=1e-9)
    # As printed, every motor takes the whole demand: the pair doubles it, yaw x4.
    printed = np.array(
        [
            a_p / bp + a_y / by[0],
            a_r / br + a_y / by[1],
            a_p / cp + a_y / by[2],
            a_r / cr + a_y / by[3],
        ]
    )
    np.testing.assert_allclose(b @ printed, [2 * a_r, 2 * a_p, 4 * a_y], atol=1e-9)


def test_asymmetric_paper_model_differs_from_split_which_leaks() -> None:
    b = PAPER_TRUTH.effectiveness
    a = np.array([2.0, 0.0, 0.0])
    split = np.array([0.0, a[0] / (2 * b[0, 1]), 0.0, a[0] / (2 * b[0, 3])])
    assert abs(split.sum()) > 0.5  # the shared split changes the thrust (~1 us)
    exact = allocate(b, a)
    assert abs(exact.sum()) < 1e-9
    np.testing.assert_allclose(b @ exact, a, atol=1e-9)


def test_allocation_refuses_singular_models() -> None:
    b = PAPER_TRUTH.effectiveness.copy()
    b[2] = -0.0012  # every yaw term one sign: yaw row parallel to the thrust row
    assert allocation_condition(b) == np.inf or allocation_condition(b) > 1e12
    with pytest.raises(ValueError, match="singular or badly conditioned"):
        Allocation.from_effectiveness(b)
    b[2] = -np.abs(PAPER_TRUTH.effectiveness[2])  # nearly parallel: condition ~1400
    assert 1000.0 < allocation_condition(b) < 2000.0
    with pytest.raises(ValueError, match="singular or badly conditioned"):
        Allocation.from_effectiveness(b)
    with pytest.raises(ValueError, match="singular or badly conditioned"):
        allocate(np.zeros((3, 4)), [1.0, 0.0, 0.0])
    assert allocation_condition(SYMMETRIC_PLUS.effectiveness) == pytest.approx(1.0)
    assert allocation_condition(X_TRUTH.effectiveness) == pytest.approx(1.0)
    assert allocation_condition(PAPER_TRUTH.effectiveness) < 1.2


# -- saturation -------------------------------------------------------------------------


def _achieved(b: np.ndarray, motors: np.ndarray, collective: float, shift: float) -> np.ndarray:
    """Acceleration the increments produce about the applied collective."""
    return b @ (motors - (collective + shift))


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_no_saturation_passes_through(frame: str) -> None:
    alloc = Allocation.from_effectiveness(MODELS[frame].effectiveness)
    a = np.array([5.0, -3.0, 0.2])
    motors, report = mix(alloc, a, 1500.0)
    assert not report.saturated
    np.testing.assert_allclose(motors, 1500.0 + alloc.increments(a), atol=1e-9)


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_yaw_gives_way_first(frame: str) -> None:
    b = MODELS[frame].effectiveness
    alloc = Allocation.from_effectiveness(b)
    a = np.array([10.0, 5.0, 3.0])  # yaw alone wants ~600 us per motor
    motors, report = mix(alloc, a, 1500.0)
    rp, yaw = alloc.split(a)
    expected_k = min(
        np.min((2000.0 - (1500.0 + rp))[yaw > 0] / yaw[yaw > 0]),
        np.min((1000.0 - (1500.0 + rp))[yaw < 0] / yaw[yaw < 0]),
    )
    assert report.yaw_limited and not report.collective_limited and not report.rp_limited
    assert report.yaw_fraction == pytest.approx(expected_k, abs=1e-12)
    assert 0.0 < report.yaw_fraction < 1.0
    np.testing.assert_allclose(
        _achieved(b, motors, 1500.0, 0.0), [10.0, 5.0, 3.0 * expected_k], atol=1e-9
    )
    assert motors.max() == pytest.approx(2000.0) or motors.min() == pytest.approx(1000.0)


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_collective_shifts_before_roll_pitch_is_cut(frame: str) -> None:
    b = MODELS[frame].effectiveness
    alloc = Allocation.from_effectiveness(b)
    a = np.array([20.0, 0.0, 1.0])
    rp, _ = alloc.split(a)
    collective = 1950.0
    motors, report = mix(alloc, a, collective)
    assert report.collective_limited and not report.rp_limited
    # The least shift that fits roll/pitch; yaw keeps only leftover headroom (none here
    # on the top motor, so the top motor sits exactly at the limit).
    assert report.collective_shift_us == pytest.approx(2000.0 - (collective + rp.max()))
    assert motors.max() == pytest.approx(2000.0)
    achieved = _achieved(b, motors, collective, report.collective_shift_us)
    np.testing.assert_allclose(achieved[:2], a[:2], atol=1e-9)
    assert achieved[2] == pytest.approx(a[2] * report.yaw_fraction, abs=1e-9)

    # Below the range: the collective comes up.
    motors, report = mix(alloc, a, 1010.0)
    assert report.collective_shift_us == pytest.approx(1000.0 - (1010.0 + rp.min()))
    assert motors.min() == pytest.approx(1000.0)


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_roll_pitch_scaled_together_last(frame: str) -> None:
    b = MODELS[frame].effectiveness
    alloc = Allocation.from_effectiveness(b)
    a = np.array([150.0, -90.0, 2.0])  # roll/pitch spread alone exceeds 1000 us
    rp, _ = alloc.split(a)
    motors, report = mix(alloc, a, 1500.0)
    spread = rp.max() - rp.min()
    assert spread > 1000.0
    assert report.rp_fraction == pytest.approx(1000.0 / spread)
    assert report.yaw_fraction == pytest.approx(0.0, abs=1e-9)
    assert motors.min() == pytest.approx(1000.0) and motors.max() == pytest.approx(2000.0)
    achieved = _achieved(b, motors, 1500.0, report.collective_shift_us)
    # Direction of the roll/pitch demand kept: both scaled by the same fraction.
    np.testing.assert_allclose(achieved[:2], a[:2] * report.rp_fraction, atol=1e-9)


def test_outputs_always_within_limits_and_finite() -> None:
    rng = np.random.default_rng(7)
    limits = MotorLimits(1100.0, 1900.0)
    for frame in ("plus", "x"):
        alloc = Allocation.from_effectiveness(MODELS[frame].effectiveness)
        for _ in range(2000):
            a = rng.normal(0.0, 80.0, 3) * rng.choice([0.1, 1.0, 10.0])
            collective = rng.uniform(800.0, 2200.0)
            motors, report = mix(alloc, a, collective, limits)
            assert np.all(np.isfinite(motors))
            assert np.all(motors >= 1100.0) and np.all(motors <= 1900.0)
            assert 0.0 <= report.yaw_fraction <= 1.0 and 0.0 < report.rp_fraction <= 1.0


def test_non_finite_inputs_are_replaced_and_flagged() -> None:
    motors, report = saturate(float("nan"), np.full(4, np.nan), np.array([np.inf, 0, 0, 0]))
    assert report.invalid_input
    np.testing.assert_array_equal(motors, np.full(4, 1500.0))
    with pytest.raises(ValueError, match="motor limits need finite min_us < max_us"):
        MotorLimits(2000.0, 1000.0)


# -- model checks ---------------------------------------------------------------------


def test_check_model_accepts_good_models() -> None:
    assert check_model(PAPER_TRUTH, "plus") == []
    assert check_model(SYMMETRIC_PLUS, "plus") == []
    assert check_model(X_TRUTH, "x") == []
    assert check_model(PAPER_TRUTH.scaled_effectiveness(0.4), "plus") == []  # learning start


def test_check_model_flags_wrong_sign() -> None:
    b = PAPER_TRUTH.effectiveness.copy()
    b[0, 1] = -b[0, 1]  # Br positive: motor 2 (right) would roll right
    problems = check_model(ModelParams(PAPER_TRUTH.damping, b), "plus")
    assert len(problems) == 1 and "roll: motor 2" in problems[0] and "wrong sign" in problems[0]
    # An X model on a plus vehicle is wrong in sign and in structure.
    assert check_model(X_TRUTH, "plus")


def test_check_model_flags_zero_and_tiny_effectiveness() -> None:
    problems = check_model(ModelParams(PAPER_TRUTH.damping, np.zeros((3, 4))), "plus")
    assert sum("too small" in p for p in problems) == 8  # 2 roll + 2 pitch + 4 yaw terms
    assert any("singular" in p for p in problems)
    b = PAPER_TRUTH.effectiveness.copy()
    b[1, 2] = 0.001  # Cp two orders too small: a 90x gain blow-up on motor 3
    problems = check_model(ModelParams(PAPER_TRUTH.damping, b), "plus")
    assert problems and "pitch: motor 3" in problems[0]


def test_check_model_flags_non_finite() -> None:
    b = PAPER_TRUTH.effectiveness.copy()
    b[0, 3] = np.nan
    raw = SimpleNamespace(damping=np.array([-0.36, np.inf, -0.3]), effectiveness=b)
    problems = check_model(raw, "plus")
    assert any("pitch: damping is not finite" in p for p in problems)
    assert any("roll: motor 4" in p and "not finite" in p for p in problems)
    assert check_model(SimpleNamespace(damping=[0, 0], effectiveness=b), "plus")
    assert check_model(PAPER_TRUTH, "hexa")


def test_check_model_flags_singular_allocation() -> None:
    b = PAPER_TRUTH.effectiveness.copy()
    b[2] = [-0.0012, -0.0012, -0.0012, -0.0012]
    problems = check_model(ModelParams(PAPER_TRUTH.damping, b), "plus")
    assert any("singular" in p for p in problems)
