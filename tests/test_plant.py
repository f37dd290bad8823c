"""The simulated vehicle's physics: linearization = truth, hover, rigid body, motors, ground."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.controller.frames import PLUS, X
from gcs.controller.rotations import quaternion_from_euler, rotation_from_quaternion
from gcs.estimator.model import PAPER_TRUTH, ModelParams
from gcs.sim.airframe import GRAVITY_M_S2, VehicleConfig
from gcs.sim.plant import Plant, PlantState, linearize


def quiet(config: VehicleConfig) -> VehicleConfig:
    return config.without_disturbances()


def x_frame_truth() -> ModelParams:
    """An X-frame model built by hand from ``frames.X``, distinct slopes per motor."""
    arm = 0.225
    slope = np.array([0.0120, 0.0126, 0.0117, 0.0123])  # dT_i/du, N/us
    inertia = np.array([0.021, 0.026, 0.043])
    kq = np.array([0.011, 0.012, 0.010, 0.0115])
    lever = X.torque_directions()  # rows -y, x (arm units), yaw_sign
    b = np.vstack(
        [
            lever[0] * arm * slope / inertia[0],
            lever[1] * arm * slope / inertia[1],
            lever[2] * kq * slope / inertia[2],
        ]
    )
    return ModelParams(damping=[-0.30, -0.33, -0.20], effectiveness=b)


def assert_model_equal(got: ModelParams, want: ModelParams) -> None:
    for g, w in [(got.damping, want.damping), (got.effectiveness, want.effectiveness)]:
        nonzero = w != 0
        np.testing.assert_allclose(g[nonzero], w[nonzero], rtol=1e-3)
        assert np.all(np.abs(g[~nonzero]) < 1e-9)


# -- linearization equals the truth ------------------------------------------------------


@pytest.mark.parametrize("expo", [0.0, 0.65, 1.0])
def test_paper_linearization_equals_paper_truth(expo):
    """Linearized thrust (default), ArduPilot's default expo, and a bare propeller."""
    config = VehicleConfig.paper(thrust_expo=expo)
    lin = linearize(config)
    assert_model_equal(lin, PAPER_TRUTH)
    # Much tighter than the requirement: the derivation is exact.
    np.testing.assert_allclose(lin.effectiveness, PAPER_TRUTH.effectiveness, atol=1e-12)
    np.testing.assert_allclose(lin.damping, PAPER_TRUTH.damping, atol=1e-9)


def test_paper_derived_constants():
    config = VehicleConfig.paper()
    assert config.frame == "plus" and config.mass_kg == 1.223 and config.arm_length_m == 0.225
    i_xx, i_yy, i_zz = config.inertia_kg_m2
    assert i_xx == pytest.approx(i_yy) and i_zz == pytest.approx(2 * i_xx)
    # what |B| ~ 0.09 rad/s^2/us implies for a 1.2 kg vehicle with linearized thrust
    assert 0.01 < i_xx < 0.05
    # the motors sit on the nominal plus cross
    np.testing.assert_allclose(config.motor_xy_m, PLUS.motor_xy * 0.225, atol=1e-12)
    # b = -A I
    np.testing.assert_allclose(config.damping_nm_s, -PAPER_TRUTH.damping * config.inertia_kg_m2)
    # hover trims differ per motor (slopes differ) but average hover_us
    hover = config.hover_commands_us()
    assert hover.mean() == pytest.approx(1500.0)
    assert np.ptp(hover) > 10.0 and np.all(np.abs(hover - 1500.0) < 50.0)


def test_x_frame_linearization_equals_its_model():
    truth = x_frame_truth()
    config = VehicleConfig.from_linear_model(truth, "x")
    assert_model_equal(linearize(config), truth)
    # a model built from X geometry keeps the arms on the nominal X (Iyy/Ixx recovered)
    np.testing.assert_allclose(config.motor_xy_m, X.motor_xy * 0.225, atol=1e-12)
    i_xx, i_yy, i_zz = config.inertia_kg_m2
    assert i_yy / i_xx == pytest.approx(0.026 / 0.021)
    assert i_zz == pytest.approx(i_xx + i_yy)
    # an explicit shape that disagrees with the model moves the arms, still exactly
    skewed = VehicleConfig.from_linear_model(truth, "x", inertia_shape=(1.0, 1.0, 2.0))
    assert_model_equal(linearize(skewed), truth)
    angles = np.degrees(np.arctan2(skewed.motor_xy_m[:, 1], skewed.motor_xy_m[:, 0]))
    nominal = np.degrees(np.arctan2(X.motor_xy[:, 1], X.motor_xy[:, 0]))
    assert np.all(np.abs(angles - nominal) < 10.0)
    np.testing.assert_allclose(np.linalg.norm(skewed.motor_xy_m, axis=1), 0.225)


def test_from_linear_model_inverts_a_directly_built_vehicle():
    """Independent path: build a vehicle from constants, linearize, invert, compare."""
    direct = VehicleConfig(
        frame="x",
        inertia_kg_m2=[0.018, 0.024, 0.040],
        kt_n=[11.5, 12.4, 12.0, 11.8],
        kq_m=[0.012, 0.010, 0.011, 0.013],
        damping_nm_s=[0.006, 0.008, 0.010],
    )
    lin = linearize(direct)
    rebuilt = VehicleConfig.from_linear_model(
        lin,
        "x",
        hover_us=float(direct.hover_commands_us().mean()),
        inertia_shape=tuple(direct.inertia_kg_m2 / direct.inertia_kg_m2[0]),
    )
    for name in ("inertia_kg_m2", "kt_n", "kq_m", "damping_nm_s", "motor_xy_m"):
        np.testing.assert_allclose(
            getattr(rebuilt, name), getattr(direct, name), rtol=1e-9, atol=1e-12, err_msg=name
        )
    np.testing.assert_allclose(rebuilt.hover_commands_us(), direct.hover_commands_us())


def test_from_linear_model_refuses_inconsistent_models():
    with pytest.raises(ValueError, match="layout|spin"):
        VehicleConfig.from_linear_model(PAPER_TRUTH, "x")  # plus model, X numbering
    with pytest.raises(ValueError, match="damping"):
        VehicleConfig.from_linear_model(ModelParams([0.1, -0.3, -0.3], PAPER_TRUTH.effectiveness))
    flipped = PAPER_TRUTH.effectiveness.copy()
    flipped[2] *= -1.0
    with pytest.raises(ValueError, match="spin"):
        VehicleConfig.from_linear_model(ModelParams(PAPER_TRUTH.damping, flipped))
    with pytest.raises(ValueError, match="mass_kg must be > 0"):
        VehicleConfig(mass_kg=-1.0)


# -- hover -------------------------------------------------------------------------------


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_hover_stays_put(frame):
    truth = PAPER_TRUTH if frame == "plus" else x_frame_truth()
    config = quiet(VehicleConfig.from_linear_model(truth, frame))
    # weight balance
    assert config.hover_thrusts_n().sum() == pytest.approx(config.mass_kg * GRAVITY_M_S2)
    np.testing.assert_allclose(
        config.thrust_n(config.hover_commands_us()), config.hover_thrusts_n(), rtol=1e-12
    )
    plant = Plant(config, np.random.default_rng(0), PlantState.hover(config, altitude_m=10.0))
    hover = config.hover_commands_us()
    assert np.all(np.abs(plant.angular_acceleration()) < 1e-12)
    plant.advance(10.0, hover)
    s = plant.state
    np.testing.assert_allclose(s.position_ned_m, [0.0, 0.0, -10.0], atol=1e-6)
    assert np.all(np.abs(s.velocity_ned_m_s) < 1e-7)
    assert np.all(np.abs(s.rates_frd_rad_s) < 1e-9)
    assert not plant.on_ground


# -- rigid body --------------------------------------------------------------------------


def test_free_rotation_conserves_angular_momentum():
    config = VehicleConfig(
        inertia_kg_m2=[0.02, 0.03, 0.05],
        damping_nm_s=[0.0, 0.0, 0.0],
        drag_n_s_m=[0.0, 0.0, 0.0],
        gyro_noise_std_rad_s=0.0,
        turbulence_std_nm=0.0,
    )
    inertia = config.inertia_kg_m2
    omega0 = np.array([1.0, -2.0, 0.5])
    start = PlantState(
        position_ned_m=[0.0, 0.0, -1000.0],
        quaternion_wxyz=quaternion_from_euler(0.3, -0.2, 1.0),
        rates_frd_rad_s=omega0,
    )
    plant = Plant(config, np.random.default_rng(0), start)

    def momentum_ned(s: PlantState) -> np.ndarray:
        return rotation_from_quaternion(s.quaternion_wxyz) @ (inertia * s.rates_frd_rad_s)

    h0 = momentum_ned(plant.state)
    e0 = 0.5 * float(omega0 @ (inertia * omega0))
    plant.advance(3.0, [1000.0] * 4)  # idle: no thrust, no motor torque
    s = plant.state
    np.testing.assert_allclose(momentum_ned(s), h0, rtol=1e-6, atol=1e-8)
    assert np.linalg.norm(inertia * s.rates_frd_rad_s) == pytest.approx(
        np.linalg.norm(h0), rel=1e-7
    )
    w = s.rates_frd_rad_s
    assert 0.5 * float(w @ (inertia * w)) == pytest.approx(e0, rel=1e-7)
    assert np.linalg.norm(s.quaternion_wxyz) == pytest.approx(1.0, abs=1e-12)
    # the gyroscopic term really acts: the body rates have changed a lot
    assert np.linalg.norm(w - omega0) > 0.5


# -- motors ------------------------------------------------------------------------------


def test_motor_lag_reaches_63_percent_in_30_ms():
    config = quiet(VehicleConfig.paper())
    hover = config.hover_commands_us()
    plant = Plant(config, np.random.default_rng(0), PlantState.hover(config))
    t0_thrust = plant.thrusts_n()[0]
    command = hover.copy()
    command[0] += 20.0
    final = config.thrust_n(command)[0]
    dt = 0.0002
    times, thrust = [], []
    for k in range(1, 1001):
        plant.step(dt, command)
        times.append(k * dt)
        thrust.append(plant.thrusts_n()[0])
    fraction = (np.array(thrust) - t0_thrust) / (final - t0_thrust)
    t63 = float(np.interp(1.0 - math.exp(-1.0), fraction, times))
    assert t63 == pytest.approx(0.030, abs=0.0015)
    # the lagged PWM itself is exactly first order
    plant2 = Plant(config, np.random.default_rng(0), PlantState.hover(config))
    plant2.advance(0.030, command, physics_dt=0.001)
    moved = (plant2.state.motor_us[0] - hover[0]) / 20.0
    assert moved == pytest.approx(1.0 - math.exp(-1.0), abs=1e-6)


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_single_motor_step_signs_follow_frame_conventions(frame):
    truth = PAPER_TRUTH if frame == "plus" else x_frame_truth()
    config = quiet(VehicleConfig.from_linear_model(truth, frame))
    expected = (PLUS if frame == "plus" else X).torque_directions()
    hover = config.hover_commands_us()
    for motor in range(4):
        plant = Plant(config, np.random.default_rng(0), PlantState.hover(config))
        command = hover.copy()
        command[motor] += 30.0
        plant.advance(0.1, command)
        rates = plant.state.rates_frd_rad_s
        for axis in range(3):
            if expected[axis, motor] == 0.0:
                assert abs(rates[axis]) < 1e-3 * np.max(np.abs(rates))
            else:
                assert np.sign(rates[axis]) == np.sign(expected[axis, motor]), (motor, axis)
    if frame == "plus":
        # the documented examples: right motor (P2) rolls left, rear motor (P1) pitches down
        assert expected[0, 1] < 0 and expected[1, 0] < 0


def test_thrust_saturates_at_2000_us():
    config = quiet(VehicleConfig.paper())
    np.testing.assert_allclose(config.thrust_n([2000.0] * 4), config.kt_n)
    np.testing.assert_allclose(config.thrust_n([2600.0] * 4), config.kt_n)
    np.testing.assert_allclose(config.thrust_n([900.0] * 4), 0.0)
    plant = Plant(config, np.random.default_rng(0), PlantState.hover(config))
    plant.advance(0.5, [2500.0] * 4)
    assert np.all(plant.state.motor_us <= 2000.0)
    np.testing.assert_allclose(plant.thrusts_n(), config.kt_n, rtol=1e-6)


def test_bad_commands_fail_safe_and_are_counted():
    config = quiet(VehicleConfig.paper())
    plant = Plant(config, np.random.default_rng(0), PlantState.hover(config))
    command = config.hover_commands_us()
    command[2] = np.nan
    plant.advance(0.5, command, physics_dt=0.01)
    assert plant.bad_commands == 1  # advance validates once
    assert plant.state.motor_us[2] < 1001.0
    assert np.all(np.isfinite(plant.state.position_ned_m))


def test_thrust_scale_cuts_effectiveness():
    config = quiet(VehicleConfig.paper())
    plant = Plant(config, np.random.default_rng(0), PlantState.hover(config))
    plant.set_thrust_scale([1.0, 0.7, 1.0, 1.0])
    np.testing.assert_allclose(plant.thrusts_n(), config.hover_thrusts_n() * [1, 0.7, 1, 1])
    # losing thrust on the right motor (P2) rolls the vehicle right
    assert plant.angular_acceleration()[0] > 0


# -- ground ------------------------------------------------------------------------------


def test_ground_idle_does_not_move_or_sink():
    config = VehicleConfig.paper()  # with noise and turbulence: the ground holds anyway
    plant = Plant(config, np.random.default_rng(3))
    assert plant.on_ground
    plant.advance(2.0, [1000.0] * 4)
    s = plant.state
    np.testing.assert_array_equal(s.position_ned_m, 0.0)
    np.testing.assert_array_equal(s.velocity_ned_m_s, 0.0)
    np.testing.assert_array_equal(s.rates_frd_rad_s, 0.0)
    # unbalanced commands below the weight: no spinning, no tipping
    plant.advance(2.0, [1450.0, 1300.0, 1480.0, 1200.0])
    s = plant.state
    np.testing.assert_array_equal(s.position_ned_m, 0.0)
    np.testing.assert_array_equal(s.rates_frd_rad_s, 0.0)
    np.testing.assert_array_equal(s.quaternion_wxyz, [1.0, 0.0, 0.0, 0.0])
    reading = plant.sense()
    assert reading.altitude_m == 0.0 and reading.vertical_speed_m_s == 0.0


def test_take_off_and_landing():
    config = quiet(VehicleConfig.paper())
    plant = Plant(config, np.random.default_rng(0))
    climb = config.hover_commands_us() + 40.0
    plant.advance(1.0, climb)
    assert not plant.on_ground and plant.sense().altitude_m > 0.1
    assert plant.sense().vertical_speed_m_s > 0.0
    plant.advance(3.0, [1000.0] * 4)  # motors off: falls and lands
    s = plant.state
    assert plant.on_ground and s.position_ned_m[2] == 0.0
    np.testing.assert_array_equal(s.velocity_ned_m_s, 0.0)
    roll, pitch, _ = s.euler_rad
    assert roll == 0.0 and pitch == 0.0


# -- randomness --------------------------------------------------------------------------


def _flight(seed: int) -> tuple[np.ndarray, np.ndarray]:
    config = VehicleConfig.paper()
    plant = Plant(config, np.random.default_rng(seed), PlantState.hover(config))
    hover = config.hover_commands_us()
    gyro = []
    for k in range(200):
        plant.advance(0.01, hover + 10.0 * math.sin(0.1 * k))
        gyro.append(plant.sense().gyro_rad_s)
    s = plant.state
    return np.array(gyro), np.concatenate([s.position_ned_m, s.quaternion_wxyz])


def test_deterministic_given_seed():
    g1, x1 = _flight(11)
    g2, x2 = _flight(11)
    np.testing.assert_array_equal(g1, g2)
    np.testing.assert_array_equal(x1, x2)
    g3, _ = _flight(12)
    assert not np.array_equal(g1, g3)


def test_gyro_noise_and_bias_statistics():
    std = np.array([0.01, 0.02, 0.005])
    bias = np.array([0.01, -0.004, 0.002])
    config = VehicleConfig.paper(gyro_noise_std_rad_s=std, gyro_bias_rad_s=bias)
    plant = Plant(config, np.random.default_rng(5))  # on the ground: true rates are zero
    n = 20000
    gyro = np.array([plant.sense().gyro_rad_s for _ in range(n)])
    assert np.all(np.abs(gyro.mean(axis=0) - bias) < 4.0 * std / math.sqrt(n))
    np.testing.assert_allclose(gyro.std(axis=0), std, rtol=0.03)


def test_turbulence_statistics_and_zeroing():
    sigma = np.array([0.004, 0.006, 0.002])
    config = VehicleConfig.paper(turbulence_std_nm=sigma, turbulence_time_s=0.2)
    plant = Plant(config, np.random.default_rng(9))  # on the ground: cheap steps
    dt = 0.01
    samples = []
    for _ in range(40000):
        plant.step(dt, [1000.0] * 4)
        samples.append(plant.turbulence_torque_nm)
    d = np.array(samples)
    np.testing.assert_allclose(d.std(axis=0), sigma, rtol=0.1)
    lag1 = [np.corrcoef(d[:-1, k], d[1:, k])[0, 1] for k in range(3)]
    np.testing.assert_allclose(lag1, math.exp(-dt / 0.2), atol=0.01)
    off = Plant(quiet(config), np.random.default_rng(9))
    off.step(dt, [1000.0] * 4)
    np.testing.assert_array_equal(off.turbulence_torque_nm, 0.0)


def test_an_output_cut_is_an_effectiveness_cut_with_linearized_thrust():
    """Linear thrust: the motor's slope is the same at any command, so scaling its
    output by 0.7 scales its effectiveness by 0.7 wherever it re-trims."""
    config = VehicleConfig.paper()
    u = np.array([1200.0, 1500.0, 1800.0])
    thrust = np.array([config.thrust_n(np.full(4, ui))[1] for ui in u])
    assert np.allclose(np.diff(thrust) / np.diff(u), (thrust[1] - thrust[0]) / 300.0)
