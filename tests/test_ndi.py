"""The NDI law (gcs.controller.ndi) in closed loop against the linear model (eqs. 4-10)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from gcs.controller import frames
from gcs.controller.ndi import (
    GRAVITY_M_S2,
    ModelRejected,
    NdiController,
    NdiGains,
    Setpoint,
)
from gcs.estimator.model import PAPER_TRUTH, ModelParams

X_TRUTH = ModelParams(
    damping=[-0.36, -0.36, -0.30],
    effectiveness=frames.X.torque_directions() * np.array([0.09, 0.09, 0.0012])[:, None],
)
TRUTH = {"plus": PAPER_TRUTH, "x": X_TRUTH}
TRIM_US = 1500.0
STEP_RAD = 0.2


@dataclass
class Run:
    t: np.ndarray
    attitude: np.ndarray  # (n, 3)
    rates: np.ndarray  # (n, 3)
    motors: np.ndarray  # (n, 4)


def fly(
    truth: ModelParams,
    controller: NdiController,
    setpoint: Setpoint,
    t_end_s: float = 3.0,
    dt_s: float = 1e-4,
    control_period_s: float = 1e-4,
    motor_lag_s: float = 0.0,
) -> Run:
    """Integrate ``omega_dot = A omega + B (u - u_trim)``, attitude from the rates.

    The controller runs every ``control_period_s`` with its output held in between
    (a 100 Hz loop is 0.01); ``motor_lag_s`` adds a first-order motor lag.
    """
    every = max(1, round(control_period_s / dt_s))
    n = round(t_end_s / dt_s)
    omega = np.zeros(3)
    attitude = np.zeros(3)
    motors = np.full(4, TRIM_US)
    command = motors.copy()
    t_log, att_log, rate_log, motor_log = [], [], [], []
    for k in range(n):
        t = k * dt_s
        if k % every == 0:
            command = controller.update(t, attitude, omega, setpoint).motor_us
        if motor_lag_s > 0.0:
            motors = motors + dt_s / motor_lag_s * (command - motors)
        else:
            motors = command
        omega_dot = truth.damping * omega + truth.effectiveness @ (motors - TRIM_US)
        # Semi-implicit Euler: the rate first, then the angle from the new rate.
        omega = omega + omega_dot * dt_s
        attitude = attitude + omega * dt_s
        t_log.append(t + dt_s)
        att_log.append(attitude.copy())
        rate_log.append(omega.copy())
        motor_log.append(motors.copy())
    return Run(np.array(t_log), np.array(att_log), np.array(rate_log), np.array(motor_log))


def second_order_step(t: np.ndarray, wn: float, zeta: float) -> np.ndarray:
    """Unit step response of ``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (underdamped)."""
    wd = wn * np.sqrt(1.0 - zeta**2)
    return 1.0 - np.exp(-zeta * wn * t) * (
        np.cos(wd * t) + zeta / np.sqrt(1.0 - zeta**2) * np.sin(wd * t)
    )


def overshoot(y: np.ndarray, final: float) -> float:
    return float((y.max() - final) / final)


def settling_time(t: np.ndarray, y: np.ndarray, final: float, band: float = 0.02) -> float:
    outside = np.flatnonzero(np.abs(y - final) > band * abs(final))
    return float(t[outside[-1] + 1]) if outside.size else 0.0


def roll_step(frame: str, model: ModelParams, **kwargs: float) -> Run:
    controller = NdiController(model, frame, NdiGains())
    return fly(TRUTH[frame], controller, Setpoint(attitude_rad=[STEP_RAD, 0.0, 0.0]), **kwargs)


# -- gains ------------------------------------------------------------------------------


def test_default_gains_give_the_documented_poles() -> None:
    g = NdiGains()
    wn, zeta = np.sqrt(g.kp_rp), g.kd_rp / (2 * np.sqrt(g.kp_rp))
    assert (wn, zeta) == pytest.approx((6.0, 0.8))
    np.testing.assert_allclose(
        sorted(g.attitude_poles()["roll_pitch"], key=np.imag), [-4.8 - 3.6j, -4.8 + 3.6j]
    )
    assert np.sqrt(g.kp_yaw) == pytest.approx(2.0)
    assert g.kd_yaw / (2 * np.sqrt(g.kp_yaw)) == pytest.approx(0.9)
    np.testing.assert_allclose(sorted(g.altitude_poles().real), [-1.6, -1.6, -0.5], atol=1e-9)
    placed = NdiGains.from_poles(6.0, 0.8, 2.0, 0.9)
    np.testing.assert_allclose(np.r_[placed.kp, placed.kd], np.r_[g.kp, g.kd], rtol=1e-12)
    with pytest.raises(ValueError, match="kp_rp must be positive"):
        NdiGains(kp_rp=-1.0)
    with pytest.raises(ValueError, match="hover_us 2100.0 must lie inside the motor limits"):
        NdiGains(hover_us=2100.0)


# -- closed loop: exact model -----------------------------------------------------------


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_roll_step_follows_the_designed_second_order(frame: str) -> None:
    g = NdiGains()
    wn, zeta = np.sqrt(g.kp_rp), g.kd_rp / (2 * np.sqrt(g.kp_rp))
    run = roll_step(frame, TRUTH[frame])
    roll = run.attitude[:, 0]
    reference = STEP_RAD * second_order_step(run.t, wn, zeta)
    # The whole trajectory, not just two numbers: the inversion is exact.
    assert np.max(np.abs(roll - reference)) < 2e-4
    predicted_overshoot = np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))  # 1.52 %
    assert overshoot(roll, STEP_RAD) == pytest.approx(predicted_overshoot, abs=1e-3)
    predicted_settling = settling_time(run.t, reference, STEP_RAD)  # 0.63 s
    assert settling_time(run.t, roll, STEP_RAD) == pytest.approx(predicted_settling, abs=0.01)
    # Peak time of the underdamped response, pi / wd.
    assert run.t[np.argmax(roll)] == pytest.approx(np.pi / (wn * np.sqrt(1 - zeta**2)), abs=0.01)
    # Decoupled: pitch and yaw stay put; the thrust stays at trim in level flight.
    assert np.max(np.abs(run.attitude[:, 1:])) < 1e-6
    assert np.all(run.motors >= 1000.0) and np.all(run.motors <= 2000.0)


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_roll_step_at_100_hz_with_motor_lag_stays_close(frame: str) -> None:
    run = roll_step(frame, TRUTH[frame], dt_s=1e-3, control_period_s=0.01, motor_lag_s=0.03)
    roll = run.attitude[:, 0]
    assert overshoot(roll, STEP_RAD) < 0.03
    assert settling_time(run.t, roll, STEP_RAD) < 0.7
    assert abs(roll[-1] - STEP_RAD) < 1e-3


# -- closed loop: model wrong by half (the learning flight's start) ---------------------


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_half_model_tracks_visibly_worse(frame: str) -> None:
    """B at 0.5x in the controller doubles the loop gain: s^2 + 2 Kd s + 2 Kp.

    That is wn = 8.5 rad/s, zeta = 1.13 (overdamped): the response leaves the designed
    one, settles later and works the motors twice as hard.
    """
    g = NdiGains()
    wn, zeta = np.sqrt(g.kp_rp), g.kd_rp / (2 * np.sqrt(g.kp_rp))
    good = roll_step(frame, TRUTH[frame], dt_s=1e-3)
    half = roll_step(frame, TRUTH[frame].scaled_effectiveness(0.5), dt_s=1e-3)
    reference = STEP_RAD * second_order_step(good.t, wn, zeta)

    def rms(run: Run) -> float:
        return float(np.sqrt(np.mean((run.attitude[:, 0] - reference) ** 2)))

    # Model-following error against the designed response: ~0 vs several mrad.
    assert rms(good) < 2e-4
    assert rms(half) > 5e-3 and rms(half) > 30 * rms(good)
    t_good = settling_time(good.t, good.attitude[:, 0], STEP_RAD)
    t_half = settling_time(half.t, half.attitude[:, 0], STEP_RAD)
    assert t_half > t_good + 0.15  # 0.63 s -> 0.83 s
    # The doubled loop: its poles are where the half model puts them.
    k = 2.0
    wn2, zeta2 = np.sqrt(k * g.kp_rp), k * g.kd_rp / (2 * np.sqrt(k * g.kp_rp))
    assert zeta2 > 1.0
    r1, r2 = np.roots([1.0, 2 * zeta2 * wn2, wn2**2])
    t = half.t
    analytic = STEP_RAD * (1 - (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r2 - r1))
    assert np.max(np.abs(half.attitude[:, 0] - analytic)) < 2e-3
    # Twice the motor activity for the same step.
    peak = lambda run: np.max(np.abs(run.motors - TRIM_US))  # noqa: E731
    assert peak(half) > 1.9 * peak(good)


def test_half_model_with_motor_lag_works_the_rates_harder() -> None:
    """At 100 Hz with the 30 ms motor lag: still overdamped, but slower and rate-hungrier.

    Measured: rate peak 0.74 vs 0.60 rad/s, 2 % settling 0.85 vs 0.58 s. (This linear
    plant has too little delay to ring; the doubled gain costs 5 deg of phase margin.)
    """
    kwargs = {"dt_s": 1e-3, "control_period_s": 0.01, "motor_lag_s": 0.03}
    good = roll_step("plus", PAPER_TRUTH, **kwargs)
    half = roll_step("plus", PAPER_TRUTH.scaled_effectiveness(0.5), **kwargs)
    assert half.rates[:, 0].max() > 1.15 * good.rates[:, 0].max()
    t_good = settling_time(good.t, good.attitude[:, 0], STEP_RAD)
    t_half = settling_time(half.t, half.attitude[:, 0], STEP_RAD)
    assert t_half > t_good + 0.2


# -- saturation and thrust in the loop ------------------------------------------------


def test_big_yaw_step_gives_up_yaw_not_roll() -> None:
    controller = NdiController(PAPER_TRUTH, "plus")
    out = controller.update(0.0, np.zeros(3), np.zeros(3), Setpoint(attitude_rad=[0.1, 0.0, 3.0]))
    assert out.saturation.yaw_limited and not out.saturation.rp_limited
    achieved = PAPER_TRUTH.effectiveness @ out.increments_us
    assert achieved[0] == pytest.approx(out.accel_demand[0], abs=1e-9)
    assert np.all(out.motor_us >= 1000.0) and np.all(out.motor_us <= 2000.0)


def test_yaw_error_wraps_the_short_way() -> None:
    controller = NdiController(PAPER_TRUTH, "plus")
    out = controller.update(
        0.0, [0.0, 0.0, -np.pi + 0.1], np.zeros(3), Setpoint(attitude_rad=[0, 0, np.pi - 0.1])
    )
    assert out.virtual_input[2] == pytest.approx(NdiGains().kp_yaw * -0.2)


def test_tilt_compensation_and_collective_coupling() -> None:
    g = NdiGains()
    controller = NdiController(PAPER_TRUTH, "plus", g)
    roll = 0.3
    out = controller.update(0.0, [roll, 0.0, 0.0], np.zeros(3), Setpoint([roll, 0.0, 0.0]))
    expected = g.zero_thrust_us + (g.hover_us - g.zero_thrust_us) / np.cos(roll)
    assert out.collective_us == pytest.approx(expected)
    # No attitude error, yet the demand cancels the torque the raised collective makes
    # through the model's unequal Br, Cr (B @ 1 != 0 on the paper's plus frame).
    row_sums = PAPER_TRUTH.effectiveness.sum(axis=1)
    np.testing.assert_allclose(out.accel_demand, -row_sums * (expected - g.hover_us))
    np.testing.assert_allclose(
        PAPER_TRUTH.effectiveness @ (out.motor_us - g.hover_us), np.zeros(3), atol=1e-9
    )


def test_altitude_hold_learns_the_hover_trim() -> None:
    """Vertical plant: h_ddot = g * (u - u0) / (u_hover_true - u0) - g, level flight."""
    g = NdiGains()  # believes hover at 1500 us
    true_hover = 1560.0
    controller = NdiController(PAPER_TRUTH, "plus", g)
    setpoint = Setpoint(altitude_m=1.0)
    h, h_dot, dt = 0.0, 0.0, 0.01
    for k in range(3000):
        out = controller.update(k * dt, np.zeros(3), np.zeros(3), setpoint, -h, -h_dot)
        thrust = np.mean(out.motor_us)
        h_ddot = GRAVITY_M_S2 * ((thrust - g.zero_thrust_us) / (true_hover - 1000.0) - 1.0)
        h_dot += h_ddot * dt
        h += h_dot * dt
    assert out.altitude_hold
    assert h == pytest.approx(1.0, abs=1e-3)
    assert out.hover_trim_us == pytest.approx(true_hover, abs=0.5)


def test_a_pilots_throttle_is_added_to_the_collective() -> None:
    """``Setpoint.collective_us``: the thrust loop's collective plus the throttle, spread
    over the four motors (the thrust-neutral allocation adds nothing to their mean);
    the torque the model predicts from it is cancelled with the rest (eq. 7's row-sum
    term: the paper's plus frame has ``Br != -Cr``), and the altitude loop runs on."""
    assert np.any(PAPER_TRUTH.effectiveness.sum(axis=1) != 0)
    state = (0.0, [0.01, -0.02, 0.3], [0.05, 0.0, -0.02])
    outs = []
    for throttle in (0.0, 30.0):
        controller = NdiController(PAPER_TRUTH, "plus")
        setpoint = Setpoint(attitude_rad=[0.0, 0.0, 0.3], altitude_m=1.0,
                            collective_us=throttle)
        outs.append(controller.update(*state, setpoint, z_ned_m=-0.98, vz_ned_m_s=0.1))
    still, pushed = outs
    assert pushed.altitude_hold and not pushed.saturation.saturated
    assert pushed.collective_us - still.collective_us == pytest.approx(30.0, abs=1e-9)
    assert np.mean(pushed.motor_us) - np.mean(still.motor_us) == pytest.approx(30.0, abs=1e-9)
    np.testing.assert_allclose(
        pushed.accel_demand - still.accel_demand,
        -PAPER_TRUTH.effectiveness.sum(axis=1) * 30.0, atol=1e-9)
    np.testing.assert_allclose(
        PAPER_TRUTH.effectiveness @ (pushed.motor_us - still.motor_us), 0.0, atol=1e-9)
    assert Setpoint().collective_us == 0.0


# -- bad inputs and bad models ----------------------------------------------------------


@pytest.mark.parametrize(
    ("attitude", "rates", "setpoint", "flag"),
    [
        ([np.nan, 0.0, 0.0], [0.0, 0.0, 0.0], Setpoint(), "attitude"),
        ([0.0, 0.0, 0.0], [0.0, np.inf, 0.0], Setpoint(), "rates"),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], Setpoint([np.nan, 0, 0]), "setpoint"),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], Setpoint(collective_us=np.inf), "setpoint"),
        ([0.0, 0.0], [0.0, 0.0, 0.0], Setpoint(), "attitude"),
        (None, [0.0, 0.0, 0.0], None, "attitude"),
    ],
)
def test_nan_inputs_give_a_safe_output_and_a_flag(attitude, rates, setpoint, flag) -> None:
    controller = NdiController(PAPER_TRUTH, "plus")
    out = controller.update(0.0, attitude, rates, setpoint)
    assert out.invalid_input and flag in out.invalid_inputs
    np.testing.assert_array_equal(out.motor_us, np.full(4, 1500.0))
    np.testing.assert_array_equal(out.increments_us, np.zeros(4))
    assert controller.invalid_count == 1
    # The next good sample is flown normally.
    good = controller.update(0.01, [0.1, 0, 0], np.zeros(3), Setpoint())
    assert not good.invalid_input and np.all(np.isfinite(good.motor_us))


def test_bad_altitude_keeps_attitude_control_and_holds_thrust() -> None:
    controller = NdiController(PAPER_TRUTH, "plus")
    out = controller.update(
        0.0, [0.1, 0.0, 0.0], np.zeros(3), Setpoint(altitude_m=1.0), z_ned_m=float("nan")
    )
    assert out.invalid_inputs == ("altitude",) and not out.altitude_hold
    assert out.collective_us == pytest.approx(1000.0 + 500.0 / np.cos(0.1))
    assert out.virtual_input[0] == pytest.approx(-NdiGains().kp_rp * 0.1)
    assert np.all(np.isfinite(out.motor_us))


def test_nan_time_does_not_corrupt_the_integral() -> None:
    controller = NdiController(PAPER_TRUTH, "plus")
    for t in (0.0, float("nan"), 0.01, 0.02):
        out = controller.update(t, np.zeros(3), np.zeros(3), Setpoint(altitude_m=1.0), 0.0, 0.0)
        assert np.all(np.isfinite(out.motor_us))
    assert np.isfinite(out.hover_trim_us)


def test_set_model_is_all_or_nothing() -> None:
    controller = NdiController(PAPER_TRUTH, "plus")
    before = controller.allocation
    bad_b = PAPER_TRUTH.effectiveness.copy()
    bad_b[0, 1] = 0.095  # wrong sign on motor 2
    with pytest.raises(ModelRejected, match="motor 2 effectiveness .* wrong sign") as info:
        controller.set_model(ModelParams(PAPER_TRUTH.damping, bad_b))
    assert "roll: motor 2" in info.value.problems[0]
    assert controller.params is PAPER_TRUTH and controller.allocation is before
    assert not controller.adopt_model(ModelParams(PAPER_TRUTH.damping, np.zeros((3, 4))))
    assert controller.params is PAPER_TRUTH
    learned = PAPER_TRUTH.scaled_effectiveness(0.7)
    assert controller.adopt_model(learned)
    assert controller.params is learned
    np.testing.assert_allclose(
        controller.allocation.effectiveness @ controller.allocation.increments([1.0, 2.0, 0.1]),
        [1.0, 2.0, 0.1],
    )
    with pytest.raises(ValueError, match="wrong sign for a plus frame"):
        NdiController(X_TRUTH, "plus")
    with pytest.raises(ValueError, match="unknown frame 'hexa'"):
        NdiController(PAPER_TRUTH, "hexa")
