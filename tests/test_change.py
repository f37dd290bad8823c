"""Change detection, motor isolation and re-identification (gcs.estimator.change).

In flight: the simulated vehicle (truth ``PAPER_TRUTH``; after a cut,
``SimulatedVehicle.true_model()``) flies an excited hover with the onboard
estimator on, as in the paper's failure flight. Off flight: ``isolate_motor`` on
synthetic innovations whose cause is known exactly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
import pytest

from gcs.estimator.change import ChangeEvent, isolate_motor
from gcs.estimator.model import SIGNAL_INDEX, AxisEstimate, AxisModel, plus_model
from gcs.sim.firmware import FAILURE_TYPE_WRONG, FAILURE_UNIT_SYSTEM_MOTOR
from gcs.sim.vehicle import SimulatedVehicle

MODEL = plus_model()
ROLL = MODEL.axis("roll")
PITCH = MODEL.axis("pitch")
PARAMETER_OF_MOTOR = {1: "Bp", 2: "Br", 3: "Cp", 4: "Cr"}
AXIS_OF_MOTOR = {1: "pitch", 2: "roll", 3: "pitch", 4: "roll"}
SEED = 0
ESTIMATION_BEFORE_CUT_S = 10.0  # as the failure scenario: detection is armed by then


@dataclass
class Flight:
    """An excited hover with onboard estimation, recorded per tick."""

    vehicle: SimulatedVehicle
    estimation_start: float = 0.0
    cut_t: float | None = None
    # (t, estimates) at every tick, the first tick's view of each new event, and the
    # (t, motor named) of every tick's view of the first event
    estimates: list[tuple[float, list[AxisEstimate]]] = field(default_factory=list)
    first_seen: list[tuple[float, ChangeEvent]] = field(default_factory=list)
    first_event_motor: list[tuple[float, int | None]] = field(default_factory=list)

    def fly(self, seconds: float) -> None:
        v = self.vehicle
        for _ in range(int(round(seconds / v.dt))):
            v.step()
            events = v.firmware.events
            if len(events) > len(self.first_seen):
                self.first_seen += [(v.t, e) for e in events[len(self.first_seen):]]
            if events:
                self.first_event_motor.append((v.t, events[0].motor))
            self.estimates.append((v.t, v.firmware.estimates))

    def published(self, name: str, when: float) -> float:
        """The published value of ``name`` at the first tick at or after ``when``."""
        for t, estimates in self.estimates:
            if t >= when - 1e-9:
                for e in estimates:
                    if name in e.parameters:
                        return e.named()[name]
        raise AssertionError(f"no estimate of {name} at {when}")


def excited_hover(seed: int = SEED, start_after_s: float | None = None) -> Flight:
    """Excitation from power-up; estimation from lift-off (or ``start_after_s``)."""
    v = SimulatedVehicle(seed=seed, param_overrides={"EXC_ENABLE": 1, "SYS_FAILURE_EN": 1})
    flight = Flight(v)
    if start_after_s is None:
        while v.plant.state.position_ned_m[2] > -0.05:  # lift-off
            v.step()
            assert v.t < 5.0
    else:
        flight.fly(start_after_s)
    v.firmware.start_estimation()
    flight.estimation_start = v.t
    return flight


def cut_flight(motor: int, seed: int = SEED, start_after_s: float | None = None) -> Flight:
    flight = excited_hover(seed, start_after_s)
    flight.fly(ESTIMATION_BEFORE_CUT_S)
    fw = flight.vehicle.firmware
    assert fw.events == [], [e.describe() for e in fw.events]
    flight.cut_t = flight.vehicle.t
    assert fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, motor) == 0
    flight.fly(1.0)
    return flight


@pytest.fixture(scope="module")
def fault_free() -> Flight:
    flight = excited_hover()
    flight.fly(60.0)
    return flight


@pytest.fixture(scope="module")
def cut_motor_2() -> Flight:
    return cut_flight(2)


@pytest.fixture(scope="module")
def cut_motor_3() -> Flight:
    return cut_flight(3)


# -- in flight -----------------------------------------------------------------------


def test_no_change_event_in_60s_of_fault_free_flight(fault_free):
    """60 s of excited, fault-free hover (turbulence, gyro noise, 40 us multisine):
    the detector stays silent on every axis, while the estimates are trusted (so
    detection was armed: a silent detector that never ran would prove nothing)."""
    fw = fault_free.vehicle.firmware
    assert [e.describe() for e in fw.events] == []
    assert fault_free.vehicle.t - fault_free.estimation_start == pytest.approx(60.0, abs=0.02)
    assert all(e.ok for e in fw.estimates)
    truth = fault_free.vehicle.true_model()
    for p in ("Br", "Cr", "Bp", "Cp"):
        est = fault_free.published(p, fault_free.vehicle.t)
        assert est == pytest.approx(truth.value(MODEL, p), rel=0.05), p


def _check_cut(flight: Flight, motor: int) -> None:
    fw = flight.vehicle.firmware
    cut = flight.cut_t
    assert cut is not None
    parameter = PARAMETER_OF_MOTOR[motor]
    assert [e.axis for e in fw.events] == [AXIS_OF_MOTOR[motor]], \
        [e.describe() for e in fw.events]
    event = fw.events[0]
    seen_t, _ = flight.first_seen[0]
    # detected within 0.3 s (onboard, as the sample arrives), onset dated at the cut
    assert event.detected_t - cut < 0.3
    assert seen_t - cut < 0.3
    assert abs(event.onset_t - cut) < 0.1
    # isolated to the cut motor, about -30 % of its pre-change value
    assert event.motor == motor and event.parameter == parameter
    assert -0.4 < event.relative_change < -0.2, event.describe()
    assert event.explained > 0.6
    # the published estimate within 10 % of the cut truth 0.5 s after the cut ...
    true_value = flight.vehicle.true_model().value(MODEL, parameter)
    before_value = event.before.named()[parameter]
    assert true_value == pytest.approx(0.7 * before_value, rel=0.05)  # the truth did move
    at_half = flight.published(parameter, cut + 0.5)
    assert abs(at_half / true_value - 1) < 0.10, (at_half, true_value)
    # ... and the other motor of the axis not dragged along (within 10 % of its truth)
    other = next(p for p in flight.vehicle.firmware.model.axis(event.axis).parameters
                 if p not in ("Ar", "Ap", parameter))
    other_truth = flight.vehicle.true_model().value(MODEL, other)
    assert abs(flight.published(other, cut + 0.5) / other_truth - 1) < 0.10


def test_roll_motor_cut_detected_isolated_and_reidentified(cut_motor_2):
    """30 % output cut on motor 2 (plus frame, Br): detected within 0.3 s, isolated to
    motor 2 at -20..-40 %, and the published Br within 10 % of 0.7 x Br 0.5 s on."""
    _check_cut(cut_motor_2, 2)


def test_pitch_motor_cut_detected_isolated_and_reidentified(cut_motor_3):
    """The same for motor 3 (pitch, Cp)."""
    _check_cut(cut_motor_3, 3)


def test_event_names_the_cut_motor_within_0_15_s_and_never_another(cut_motor_2, cut_motor_3):
    """The alarm may come before six innovations exist to isolate a motor (it is raised
    as soon as the change is certain); the cut motor is then named within 0.15 s of
    the cut, with a loss, and no view of the event ever names another motor."""
    for flight, motor in ((cut_motor_2, 2), (cut_motor_3, 3)):
        named = [(t, m) for t, m in flight.first_event_motor if m is not None]
        assert named, flight.first_seen[0][1].describe()
        assert named[0][0] - flight.cut_t < 0.15
        assert {m for _, m in named} == {motor}
        event = flight.vehicle.firmware.events[0]
        assert event.relative_change < -0.1, event.describe()


def test_other_axes_quiet_after_the_cut(cut_motor_2):
    """A roll motor cut raises no pitch or yaw event in the second after it."""
    assert {e.axis for e in cut_motor_2.vehicle.firmware.events} == {"roll"}


def test_pitch_motor_cut_isolated_on_another_seed():
    """The pitch cut of ``test_pitch_motor_cut_...`` on seed 4, estimation started
    1.0 s after power-up (on the ground) instead of at lift-off. (Before isolation
    took motors to fail weaker only, motor 1 was named here with a +13 % gain.)"""
    _check_cut(cut_flight(3, seed=4, start_after_s=1.0), 3)


def test_a_recovery_is_named_even_when_the_loss_came_early():
    """Motor 2 cut 6 s into estimation, while the detector still learns its reference
    level: the alarm comes 0.7 s late, against a fit the faulted data have already
    pulled (Br -0.017 for -0.095), so the loss it names is right as a fraction (-27 %)
    but not as a value. The motor's way back is remembered as that fraction, and the
    recovery 10 s later is motor 2's (with the pulled value remembered, it was read as
    motor 4 losing 29 %)."""
    from gcs.sim.scenarios import run_recovery

    metrics = run_recovery(seed=0, motor=2, before_s=6.0, after_s=4.0).metrics
    assert metrics["other_motor_named"] == [], metrics["events"]
    assert metrics["recovery_named"], metrics["events"]
    assert metrics["recovery_alarm_delay_s"] < 0.3


def test_a_cut_four_seconds_into_estimation_is_seen():
    """The detector learns its reference level during the warm-up's last two seconds, so
    it tests from 3 s after the first trusted fit (before, from 5 s: a cut 4 s into
    estimation went unseen, and its clearing later read as motor 4 losing 16 %)."""
    from gcs.sim.scenarios import run_recovery

    result = run_recovery(seed=0, motor=2, before_s=4.0, after_s=4.0)
    metrics, cut = result.metrics, result.record.marks["failure"]
    assert metrics["other_motor_named"] == [] and metrics["recovery_named"], metrics["events"]
    first = metrics["events"][0]
    assert "motor 2 effectiveness -" in first, metrics["events"]
    onset = float(re.search(r"t = ([\d.]+) s", first).group(1))
    assert onset - cut < 1.0, (onset, cut)


def test_a_motor_down_stays_known_across_a_new_forgetting_factor():
    """Motor 2 cut, then FTR_LAMBDA changed (the onboard estimator is made afresh),
    then the cut cleared: the new estimator knows motor 2 is down, so its return is
    named as motor 2's recovery (made afresh without that, it was read as motor 4
    losing 29 %)."""
    from gcs.contract import parameters as P
    from gcs.contract.commands import FAILURE_TYPE_OK
    from gcs.sim.scenarios import _Flight

    flight = _Flight(0)
    flight.fly_until_liftoff()
    flight.set(P.EXC_ENABLE, 1)
    flight.firmware.start_estimation()
    flight.fly(10.0)
    firmware = flight.firmware
    assert firmware.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2) == 0
    flight.fly(3.0)
    before = firmware._estimator
    assert before.motor_losses() == {"roll": {1: pytest.approx(0.7, abs=0.05)}}
    flight.set(P.FTR_LAMBDA, 0.998)
    flight.fly(7.0)
    assert firmware._estimator is not before
    cleared = flight.vehicle.t
    assert firmware.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OK, 2) == 0
    flight.fly(4.0)
    after = [e for e in firmware.events if e.onset_t >= cleared - 0.1]
    assert [e.motor for e in after] == [2], [e.describe() for e in firmware.events]
    assert after[0].recovery and after[0].relative_change > 0.2, after[0].describe()


# -- isolate_motor on synthetic innovations --------------------------------------


def _synthetic_roll(n: int = 60, seed: int = 0, model_sigma: float = 0.0005):
    """Aligned signals of a hover: u2, u4 about 1480 / 1470 us with 40 us of orthogonal
    excitation, the rest constant, sampled at 100 Hz (n samples)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    signals = np.zeros((n, 7))
    signals[:, SIGNAL_INDEX["p"]] = 0.05 * rng.standard_normal(n)
    signals[:, SIGNAL_INDEX["u1"]] = 1490.0
    signals[:, SIGNAL_INDEX["u3"]] = 1490.0
    signals[:, SIGNAL_INDEX["u2"]] = 1480.0 + 40.0 * np.sin(2 * np.pi * 1.3 * t)
    signals[:, SIGNAL_INDEX["u4"]] = 1470.0 + 40.0 * np.cos(2 * np.pi * 0.7 * t + 0.4)
    x_bar = signals.mean(axis=0)
    before = AxisEstimate("roll", 0.0, ROLL.parameters, [-0.36, -0.095, 0.087],
                          [0.02, model_sigma, model_sigma], "ok", 1.2, 0.3)
    return signals, x_bar, before, rng


@pytest.mark.parametrize(("motor", "index", "d_b"), [(2, 1, +0.0285), (4, 2, -0.0261)])
def test_isolate_motor_recovers_the_change(motor, index, d_b):
    """eps = dB (u_i - 1000) + noise (0.3 rad/s^2): the right motor, dB to 1 %, most of
    the energy explained, and the truth inside 3 sigma."""
    signals, x_bar, before, rng = _synthetic_roll()
    lever = signals[:, SIGNAL_INDEX[f"u{motor}"]] - 1000.0
    eps = d_b * lever + 0.3 * rng.standard_normal(lever.size)
    found = isolate_motor(ROLL, before, eps, signals, x_bar, 1000.0, 0.6)
    assert found is not None
    assert found.index == index
    true_new = before.values[index] + d_b
    assert found.value == pytest.approx(true_new, rel=0.01)
    assert abs(found.value - true_new) < 3 * found.sigma
    assert found.sigma < 0.05 * abs(true_new)
    assert found.explained > 0.95
    assert found.samples == lever.size


def test_isolate_motor_sigma_is_honest_over_noise_draws():
    """Over 200 noise draws (the pre-change model exact and known to be, sigma 1e-6)
    the isolated value lies within 2 sigma of the truth at least 95 % of the time, and
    the standard error is the white-noise one inflated by sqrt(6) (one independent
    innovation per six-sample slope window, as documented): 2-3x the spread here."""
    errors, sigmas = [], []
    for seed in range(200):
        signals, x_bar, before, rng = _synthetic_roll(seed=seed, model_sigma=1e-6)
        lever = signals[:, SIGNAL_INDEX["u2"]] - 1000.0
        eps = 0.0285 * lever + 0.5 * rng.standard_normal(lever.size)
        found = isolate_motor(ROLL, before, eps, signals, x_bar, 1000.0, 0.6)
        assert found is not None and found.index == 1
        errors.append(found.value - (-0.095 + 0.0285))
        sigmas.append(found.sigma)
    errors, sigmas = np.array(errors), np.array(sigmas)
    assert np.mean(np.abs(errors) <= 2 * sigmas) >= 0.95
    assert 2.0 * np.std(errors) < np.median(sigmas) < 3.0 * np.std(errors)


def test_isolate_motor_never_reports_a_loss_as_a_gain_of_the_other_motor():
    """A 30 % loss on motor 2 with innovation noise 2 rad/s^2 (the trim step is
    ~14 rad/s^2): motor 2 must be named in every draw, never motor 4 with a gain."""
    wrong = []
    for seed in range(200):
        signals, x_bar, before, rng = _synthetic_roll(seed=seed)
        lever = signals[:, SIGNAL_INDEX["u2"]] - 1000.0
        eps = 0.0285 * lever + 2.0 * rng.standard_normal(lever.size)
        found = isolate_motor(ROLL, before, eps, signals, x_bar, 1000.0, 0.6)
        if found is not None and found.index != 1:
            wrong.append((seed, found.value / before.values[found.index] - 1, found.sigma))
    assert wrong == []


def test_isolate_motor_names_no_motor_for_noise():
    """Pure noise (zero mean, no lever): no single-motor hypothesis explains 60 % of
    the energy, so no motor is named."""
    for seed in range(20):
        signals, x_bar, before, rng = _synthetic_roll(seed=seed)
        eps = 0.5 * rng.standard_normal(signals.shape[0])
        eps -= eps.mean()
        assert isolate_motor(ROLL, before, eps, signals, x_bar, 1000.0, 0.6) is None


def test_isolate_motor_needs_six_samples_and_only_tries_motors():
    """Known truth, no noise: eps = dB (u2 - u0) exactly. Five innovations give no
    verdict; six give motor 2 with the new value exactly and all the energy explained.
    A damping change is no motor's; a regressor that is not a motor is never a
    hypothesis, even when it would explain everything."""
    signals, x_bar, before, _ = _synthetic_roll()
    d_b = 0.0285  # Br -0.095 -> -0.0665: a 30 % loss
    eps = d_b * (signals[:, SIGNAL_INDEX["u2"]] - 1000.0)
    assert isolate_motor(ROLL, before, eps[:5], signals[:5], x_bar, 1000.0, 0.6) is None
    found = isolate_motor(ROLL, before, eps[:6], signals[:6], x_bar, 1000.0, 0.6)
    assert found is not None
    assert (found.index, found.samples) == (1, 6)
    assert found.value == pytest.approx(before.values[1] + d_b, abs=1e-12)
    assert found.explained == pytest.approx(1.0, abs=1e-12)
    # eps = 2 p: a damping change; neither motor's lever explains it
    p = signals[:, SIGNAL_INDEX["p"]]
    assert isolate_motor(ROLL, before, 2.0 * p, signals, x_bar, 1000.0, 0.6) is None
    # an axis whose only regressor is p, and eps exactly its "lever" p - u0: not a motor
    damping_only = AxisModel("roll", "p", ("p",), ("Ar",))
    prior = AxisEstimate("roll", 0.0, ("Ar",), [-0.36], [0.02], "ok", 1.0, 0.3)
    eps_p = -0.01 * (p - 1000.0)  # 3 % more, inside max_gain: were p a motor, it is named
    assert isolate_motor(damping_only, prior, eps_p, signals, x_bar, 1000.0, 0.6) is None


def test_isolate_motor_pitch_axis():
    """The pitch axis (Bp motor 1, Cp motor 3): a Cp loss of 30 % is found on motor 3."""
    n = 60
    rng = np.random.default_rng(3)
    t = np.arange(n) * 0.01
    signals = np.zeros((n, 7))
    signals[:, SIGNAL_INDEX["u1"]] = 1500.0 + 40.0 * np.sin(2 * np.pi * 0.9 * t)
    signals[:, SIGNAL_INDEX["u3"]] = 1490.0 + 40.0 * np.sin(2 * np.pi * 1.1 * t + 1.0)
    signals[:, SIGNAL_INDEX["q"]] = 0.05 * rng.standard_normal(n)
    before = AxisEstimate("pitch", 0.0, PITCH.parameters, [-0.36, -0.075, 0.079],
                          [0.02, 0.0005, 0.0005], "ok", 1.1, 0.3)
    lever = signals[:, SIGNAL_INDEX["u3"]] - 1000.0
    eps = -0.3 * 0.079 * lever + 0.3 * rng.standard_normal(n)
    found = isolate_motor(PITCH, before, eps, signals, signals.mean(axis=0), 1000.0, 0.6)
    assert found is not None and found.index == 2
    assert found.value / 0.079 - 1 == pytest.approx(-0.3, abs=0.01)


# -- the event's text ----------------------------------------------------------------


def test_describe_says_which_motor_and_how_much():
    """"roll model changed at t = 10.20 s: motor 2 effectiveness -30%"."""
    before = AxisEstimate("roll", 10.0, ROLL.parameters, [-0.36, -0.095, 0.087],
                          [0.02, 0.001, 0.001], "ok", 1.0, 0.3)
    event = ChangeEvent("roll", 10.2, 10.26, before, motor=2, parameter="Br",
                        value=-0.0665, sigma=0.002, explained=0.95)
    assert event.relative_change == pytest.approx(-0.3)
    assert event.describe() == "roll model changed at t = 10.20 s: motor 2 effectiveness -30%"
    unexplained = ChangeEvent("pitch", 3.0, 3.1, before)
    assert unexplained.relative_change is None
    assert unexplained.describe() == (
        "pitch model changed at t = 3.00 s (no single motor explains it)")


def test_flight_event_text(cut_motor_2, cut_motor_3):
    """The in-flight events read "motor N effectiveness -3x%" (or -2x%)."""
    for flight, motor in ((cut_motor_2, 2), (cut_motor_3, 3)):
        text = flight.vehicle.firmware.events[0].describe()
        assert re.search(rf": motor {motor} effectiveness -[23]\d%$", text), text
