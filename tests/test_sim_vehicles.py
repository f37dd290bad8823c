"""Simulated vehicles that are not the paper's (gcs.sim.vehicles, gcs.sim.inputs): the
actuator's lag and delay as the plant flies them, the loop and telemetry rate, the
pilot's sweeps and the autopilot's chirp through the feedback loop, the random draw
the unknown-vehicle bench flies, and the headless flights' logs and truth."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs import cli
from gcs.contract.dialect import STATION_COMPONENT_ID, STATION_SYSTEM_ID, connect
from gcs.controller.frames import geometry
from gcs.estimator.model import PAPER_TRUTH
from gcs.logs import read_log
from gcs.sim.airframe import VehicleConfig
from gcs.sim.inputs import (
    MIXER_FULL_SCALE_US,
    SID_DELAY_S,
    Doublets,
    PilotSweep,
    SystemIdChirp,
    SystemIdWaveform,
)
from gcs.sim.plant import Plant, PlantState
from gcs.sim.vehicle import SimulatedVehicle
from gcs.sim.vehicles import (
    TUNE_GAIN_MARGIN,
    TUNE_PHASE_MARGIN_DEG,
    Hover,
    UnknownVehicleRanges,
    VehicleDescription,
    base_truth,
    draw_unknown_vehicle,
    fly_vehicle,
    rate_loop_margins,
)

STEP_US = 50.0


# -- the actuator: lag and delay from a step -------------------------------------------


def _step_response(lag_s: float, delay_s: float, tick_s: float, ticks: int,
                   step_tick: int) -> tuple[np.ndarray, np.ndarray]:
    """Motor 1's applied PWM after each tick of a quiet plant in hover, its command
    stepped by STEP_US at ``step_tick``; (times, motor 1 - its hover command)."""
    config = VehicleConfig.paper(motor_lag_s=lag_s,
                                 motor_delay_s=delay_s).without_disturbances()
    plant = Plant(config, np.random.default_rng(0), PlantState.hover(config, 10.0))
    hover = config.hover_commands_us()
    t, u = [], []
    for k in range(ticks):
        command = hover + (np.array([STEP_US, 0, 0, 0]) if k >= step_tick else 0.0)
        plant.advance(tick_s, command, physics_dt=0.0005)
        t.append(plant.t_s)
        u.append(plant.state.motor_us[0] - hover[0])
    return np.array(t), np.array(u)


@pytest.mark.parametrize("lag_s, delay_s", [(0.030, 0.0), (0.065, 0.013), (0.090, 0.020)])
def test_a_step_shows_the_motor_lag_and_delay(lag_s, delay_s):
    """Measured from the response alone: the delay as the time from the step to the
    first movement, the lag as the further time to 63.2 % of the step."""
    tick_s, step_tick = 0.0005, 200
    t, u = _step_response(lag_s, delay_s, tick_s, 2000, step_tick)
    t_step = step_tick * tick_s
    moved = t[np.argmax(np.abs(u) > 1e-9)]
    measured_delay = moved - tick_s - t_step  # it moved during the tick ending at `moved`
    assert measured_delay == pytest.approx(delay_s, abs=tick_s + 1e-9)
    k = int(np.argmax(u >= STEP_US * (1 - math.exp(-1))))
    t63 = np.interp(STEP_US * (1 - math.exp(-1)), u[k - 1:k + 1], t[k - 1:k + 1])
    assert t63 - t_step - delay_s == pytest.approx(lag_s, abs=2e-4)
    assert u[-1] == pytest.approx(STEP_US, rel=2e-3)


def test_a_delay_that_ends_inside_a_tick_takes_effect_there():
    """A 13 ms delay at 100 Hz: the step given at 0.10 s starts at 0.113 s, inside the
    tick from 0.11 s; after that tick the motor is exactly 7 ms into its lag."""
    lag, delay = 0.05, 0.013
    t, u = _step_response(lag, delay, 0.01, 14, 10)
    assert np.all(u[:11] == 0.0)  # ticks ending at 0.01 ... 0.11 s
    assert u[11] == pytest.approx(STEP_US * (1 - math.exp(-0.007 / lag)), rel=1e-6)
    assert u[12] == pytest.approx(STEP_US * (1 - math.exp(-0.017 / lag)), rel=1e-6)


def test_the_paper_vehicle_is_unchanged_by_default():
    """``VehicleDescription()`` builds exactly ``SimulatedVehicle()``: tick by tick the
    same commands and gyro, bit for bit."""
    a = SimulatedVehicle(seed=5)
    b = VehicleDescription().build(seed=5)
    for _ in range(300):
        ra, rb = a.step(), b.step()
        assert np.array_equal(ra.out.motor_us, rb.out.motor_us)
        assert np.array_equal(ra.imu.gyro_rad_s, rb.imu.gyro_rad_s)
    assert VehicleDescription().ndi_gains() == {}


def test_the_onboard_software_keeps_its_configured_actuator():
    """The truth's lag and delay reach the plant only: the vehicle's own estimator keeps
    the configured 30 ms and half a tick, and no parameter tells the station."""
    d = VehicleDescription(motor_lag_s=0.072, motor_delay_s=0.015, rate_hz=400.0)
    vehicle = d.build(seed=1)
    assert vehicle.plant.config.motor_lag_s == 0.072
    assert vehicle.plant.config.motor_delay_s == 0.015
    assert vehicle.firmware.config.actuator.lag_s == 0.03
    assert vehicle.firmware.config.actuator.delay_s == pytest.approx(0.5 / 400.0)
    assert not [n for n in vehicle.firmware.params.names() if "LAG" in n or "DELAY" in n]
    assert d.truth_dict()["effective_delay_s"] == pytest.approx(0.015 + 0.00125)


# -- the loop and telemetry rate -------------------------------------------------------


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_gcs_sim_streams_at_its_imu_rate_over_udp():
    """A real ``gcs sim --imu-rate-hz 250`` process (slow motors, pilot sweeps) on
    loopback UDP: HIGHRES_IMU, SERVO_OUTPUT_RAW and ATTITUDE at 250 Hz of its own
    clock, each 4 ms after the last, and about 250 a second of wall time."""
    port = _free_udp_port()
    station = connect(f"udpin:127.0.0.1:{port}", STATION_SYSTEM_ID, STATION_COMPONENT_ID)
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "sim", "--connect", f"udpout:127.0.0.1:{port}",
         "--duration", "2.5", "--imu-rate-hz", "250", "--motor-lag-ms", "60",
         "--input-delay-ms", "10", "--excitation", "sweep", "--no-onboard-estimation"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    imu, servo, attitude, wall = [], [], [], []
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            msg = station.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                if proc.poll() is not None:
                    break
                continue
            kind = msg.get_type()
            if kind == "HIGHRES_IMU":
                imu.append(msg.time_usec)
                wall.append(time.monotonic())
            elif kind == "SERVO_OUTPUT_RAW":
                servo.append(msg.time_usec)
            elif kind == "ATTITUDE":
                attitude.append(msg.time_boot_ms)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        station.close()
    assert proc.returncode == 0, err
    assert "250 Hz" in out and "60 ms lag + 10 ms delay" in out and "sweep" in out
    assert len(imu) >= 400  # 2.5 s at 250 Hz, less the start
    assert set(np.diff(imu)) == {4000}
    assert set(np.diff(servo)) == {4000} and servo[0] in imu
    assert set(np.diff(attitude)) == {4}
    wall_rate = (len(wall) - 1) / (wall[-1] - wall[0])
    assert 200 < wall_rate < 300


def test_the_endpoint_streams_each_tick_at_1000_hz():
    """In process, stepped by hand: a 1 kHz vehicle sends its per-tick telemetry every
    millisecond of its clock."""
    from endpoint_link import Link

    vehicle = VehicleDescription(rate_hz=1000.0, motor_lag_s=0.04).build(
        seed=2, start_altitude_m=1.0)
    link = Link(vehicle)
    try:
        got = link.tick(300)
    finally:
        link.close()
    imu = [m.time_usec for m in got if m.get_type() == "HIGHRES_IMU"]
    assert len(imu) >= 290 and set(np.diff(imu)) == {1000}
    assert vehicle.dt == 0.001


# -- excitation through the feedback loop ---------------------------------------------


def _axis_power(t: np.ndarray, motors: np.ndarray, frame: str):
    """(frequencies, one-sided power per axis) of the commands resolved onto each axis's
    torque direction, mean removed (an independent periodogram: plain numpy)."""
    d = geometry(frame).torque_directions()
    x = motors @ (d / (d * d).sum(axis=1, keepdims=True)).T
    x = x - x.mean(axis=0)
    f = np.fft.rfftfreq(x.shape[0], float(np.median(np.diff(t))))
    return f, np.abs(np.fft.rfft(x, axis=0)) ** 2


SHORT_SWEEP = PilotSweep(axes=("roll",), band_hz=(0.5, 8.0), frequencies=5, cycles=2,
                         pause_s=1.0)


@pytest.fixture(scope="module")
def sweep_and_hover(tmp_path_factory):
    """A 200 Hz vehicle with slow motors flown through a short roll sweep, and the same
    vehicle hovering for as long."""
    d = VehicleDescription(motor_lag_s=0.06, motor_delay_s=0.01, rate_hz=200.0,
                           excitation=SHORT_SWEEP)
    sweep = fly_vehicle(d, tmp_path_factory.mktemp("sweep"), seed=4, formats=("csv",),
                        settle_s=3.0, lead_s=1.0)
    hover = fly_vehicle(dataclasses.replace(d, excitation=Hover()),
                        tmp_path_factory.mktemp("hover"), seed=4, formats=("csv",),
                        settle_s=3.0, duration_s=sweep.duration_s)
    return sweep, hover


def test_a_sweep_puts_its_power_in_its_band_on_the_axis_flown(sweep_and_hover):
    sweep, _ = sweep_and_hover
    log = read_log(sweep.csv_path)
    [segment] = sweep.truth["flight"]["segments"]
    inside = (log.t >= segment["start_s"]) & (log.t < segment["start_s"]
                                               + segment["duration_s"])
    f, power = _axis_power(log.t[inside], log.signals[inside, 3:], "plus")
    band = (f >= 0.5) & (f <= 8.0)
    roll, pitch = power[:, 0], power[:, 1]
    assert roll[band].sum() / roll[1:].sum() > 0.9  # the sweep's power is in its band
    assert pitch[band].sum() < 0.05 * roll[band].sum()  # on the axis flown
    in_band_rms_us = math.sqrt(2 * roll[band].sum()) / inside.sum()
    assert in_band_rms_us > 5.0
    # the band's low and high halves both flown (log-spaced dwells; the high one's
    # few short cycles carry less energy, as a pilot's do)
    low, high = roll[(f >= 0.5) & (f < 2.0)].sum(), roll[(f >= 2.0) & (f <= 8.0)].sum()
    assert min(low, high) > 0.1 * roll[band].sum(), (low, high)


def test_a_hover_held_by_feedback_carries_no_such_power(sweep_and_hover):
    sweep, hover = sweep_and_hover
    rms = [read_log(flight.csv_path) for flight in (sweep, hover)]
    band_rms = []
    for log in rms:
        f, power = _axis_power(log.t, log.signals[:, 3:], "plus")
        band = (f >= 0.5) & (f <= 8.0)
        band_rms.append(math.sqrt(2 * power[band, 0].sum()) / log.t.size)
    assert band_rms[1] < 0.1 * band_rms[0], band_rms
    assert hover.truth["flight"]["segments"] == []


def test_the_sweep_program_is_a_pilots():
    """Log-spaced frequencies low to high, whole cycles, irregular but bounded, one axis
    at a time with pauses; the same seed flies the same program."""
    sweep = PilotSweep()
    a = sweep.program(np.random.default_rng(3))
    b = sweep.program(np.random.default_rng(3))
    assert [s.describe() for s in a.segments] == [s.describe() for s in b.segments]
    assert [s.axis for s in a.segments] == ["roll", "pitch", "yaw"]
    for first, second in zip(a.segments, a.segments[1:], strict=False):
        assert second.start_s - first.end_s == pytest.approx(sweep.pause_s)
    cycles = a.segments[0].cycles
    freqs = 1.0 / cycles[:, 1]
    nominal = np.repeat(sweep.frequencies_hz(), sweep.cycles)
    assert np.all(np.abs(freqs / nominal - 1) <= 0.26)  # the hand's timing
    assert np.std(freqs / nominal) > 0.01  # ... which is not a signal generator's
    assert 0.5 * 0.75 < freqs.min() and freqs.max() < 8.0 * 1.3
    amps = cycles[:, 2]
    assert 0.5 / 1.5 <= amps.min() and amps.max() <= 0.5 * 1.5 and np.std(amps) > 0.02
    # whole cycles: zero at each cycle's start and end
    seg = a.segments[0]
    assert all(abs(seg.value(t0 + 1e-9)) < 1e-6 for t0 in cycles[:, 0])


def test_systemid_chirp_follows_arducopters_waveform():
    """After SYSTEMID's 1 s delay: two cycles at SID_F_START_HZ, then a frequency rising
    exponentially to SID_F_STOP_HZ at SID_T_REC; faded in and out."""
    w = SystemIdWaveform(magnitude=2.0, f_start_hz=0.5, f_stop_hz=8.0, t_fade_in_s=3.0,
                         t_rec_s=30.0, t_fade_out_s=2.0)
    t_c = 2.0 / 0.5
    assert w.frequency_hz(SID_DELAY_S + 1.0) == 0.5
    assert w.frequency_hz(SID_DELAY_S + t_c) == 0.5
    assert w.frequency_hz(SID_DELAY_S + 30.0) == pytest.approx(8.0)
    middle = t_c + 0.5 * (30.0 - t_c)
    assert w.frequency_hz(SID_DELAY_S + middle) == pytest.approx(2.0)  # geometric mean
    t = np.arange(0.0, SID_DELAY_S + 31.0, 1e-4)
    s = np.array([w.value(x) for x in t])
    assert np.all(s[t <= SID_DELAY_S] == 0) and np.all(s[t > SID_DELAY_S + 30.0] == 0)
    assert np.max(np.abs(s)) == pytest.approx(2.0, abs=1e-3)
    # zero crossings: their spacing is half the instantaneous period
    zeros = t[1:][np.diff(np.signbit(s)) & (np.abs(s[1:]) < 0.5) & (t[1:] > SID_DELAY_S)]
    for k in (3, len(zeros) // 2, len(zeros) - 5):
        mid = 0.5 * (zeros[k] + zeros[k + 1])
        assert zeros[k + 1] - zeros[k] == pytest.approx(0.5 / w.frequency_hz(mid), rel=0.02)
    # the fade in: half amplitude at half the fade time
    env = np.max(np.abs(s[(t > SID_DELAY_S + 1.0) & (t < SID_DELAY_S + 2.0)]))
    assert env < 2.0 * (0.5 - 0.5 * math.cos(math.pi * 2.0 / 3.0)) + 1e-6
    with pytest.raises(ValueError, match="SID_T_REC"):
        SystemIdChirp(sid_t_rec=3.0)  # not more than the two start cycles (4 s)


def test_a_mixer_chirp_is_added_past_the_controller():
    """SID_AXIS 10 (mixer roll): the motors get the NDI's commands plus the waveform
    times MIXER_FULL_SCALE_US in the roll direction, exactly; the other axes get none.
    (The commands written at a tick are those the last tick computed.)"""
    chirp = SystemIdChirp(sid_axis=(10,), sid_magnitude=(0.04,), sid_t_rec=8.0,
                          sid_t_fade_in=1.0, pause_s=0.0)
    vehicle = VehicleDescription(excitation=chirp).build(seed=1, start_altitude_m=1.0,
                                                         test_input_lead_s=0.0)
    records = [vehicle.step().out for _ in range(900)]
    written = np.array([r.motor_us for r in records[1:]])
    computed = np.array([r.ndi.motor_us for r in records[:-1]])
    signal = np.array([r.test_input for r in records[:-1]])
    roll = np.array([0.0, -1.0, 0.0, 1.0])  # the plus frame's -y of each motor
    assert np.count_nonzero(signal[:, 0]) > 700 and not np.any(signal[:, 1:])
    np.testing.assert_allclose(written - computed,
                               MIXER_FULL_SCALE_US * signal[:, :1] * roll, atol=1e-9)
    assert np.max(np.abs(signal[:, 0])) == pytest.approx(0.04, rel=0.02)


def test_an_attitude_doublet_is_tracked_by_the_attitude_loop():
    """A doublet on the attitude setpoint (a stabilized mode): the vehicle's roll goes to
    the stick's level and back through its own feedback."""
    doublet = Doublets(axes=("roll",), shape="doublet", pulse_s=1.0, amplitude=0.1,
                       injection="attitude", repeats=1, irregularity=0.0, pause_s=0.0)
    vehicle = VehicleDescription(excitation=doublet).build(
        seed=0, start_altitude_m=1.0, test_input_lead_s=0.0)
    for _ in range(300):  # settle the hover's trim first... then the doublet starts
        vehicle.step()
    roll, signal = [], []
    for _ in range(300):
        rec = vehicle.step()
        roll.append(rec.out.attitude_rad[0])
        signal.append(rec.out.test_input[0])
    roll, signal = np.array(roll), np.array(signal)
    up, down = signal > 0.09, signal < -0.09
    assert up.sum() > 80 and down.sum() > 80
    assert np.mean(roll[up][-20:]) == pytest.approx(0.1, abs=0.02)
    assert np.mean(roll[down][-20:]) == pytest.approx(-0.1, abs=0.02)


# -- the draw the bench flies ----------------------------------------------------------


def test_draw_unknown_vehicles_within_the_ranges_and_by_seed():
    ranges = UnknownVehicleRanges()
    rng = np.random.default_rng(7)
    drawn = [draw_unknown_vehicle(rng) for _ in range(40)]
    for d in drawn:
        assert 0.030 <= d.motor_lag_s <= 0.090 and 0.0 <= d.motor_delay_s <= 0.020
        assert 100.0 <= d.rate_hz <= 1000.0 and d.rate_hz == round(d.rate_hz)
        base = base_truth(d.frame)
        serving = base.effectiveness != 0
        ratio = d.effectiveness[serving] / base.effectiveness[serving]
        assert np.all((ratio >= 0.6 * 0.9 - 1e-12) & (ratio <= 1.6 * 1.1 + 1e-12))
        damping = d.damping / base.damping
        assert np.all((damping >= 0.5) & (damping <= 1.5))
        assert isinstance(d.excitation, PilotSweep)
        assert d.excitation.band_hz == (0.5, 8.0) and d.excitation.injection == "rate"
        g = d.ndi_gains()
        pm, gm, _ = rate_loop_margins(g["NDI_KP_RP"], g["NDI_KD_RP"], g["NDI_KI_RP"],
                                      d.motor_lag_s, d.motor_delay_s, d.rate_hz)
        assert pm >= TUNE_PHASE_MARGIN_DEG - 0.5 and gm >= TUNE_GAIN_MARGIN - 0.01
        VehicleConfig.from_linear_model(d.truth, d.frame)  # an airframe exists for it
    # the ranges are used, not a corner of them
    lags = [d.motor_lag_s for d in drawn]
    rates = [d.rate_hz for d in drawn]
    assert max(lags) - min(lags) > 0.04 and max(rates) / min(rates) > 4
    assert {d.frame for d in drawn} == set(ranges.frames)
    # reproducible by seed, and the seed matters
    again = [draw_unknown_vehicle(np.random.default_rng(7)) for _ in range(1)]
    assert json.dumps(again[0].truth_dict()) == json.dumps(drawn[0].truth_dict())
    other = draw_unknown_vehicle(np.random.default_rng(8))
    assert other.truth_dict() != drawn[0].truth_dict()


def test_draw_ranges_are_checked():
    with pytest.raises(ValueError, match="excitations"):
        UnknownVehicleRanges(excitations=("wobble",))
    with pytest.raises(ValueError, match="rate_hz"):
        UnknownVehicleRanges(rate_hz=(10.0, 100.0))
    d = draw_unknown_vehicle(np.random.default_rng(0), UnknownVehicleRanges(
        excitations=("chirp",), frames=("x",), rate_hz=(250.0, 250.0)))
    assert d.frame == "x" and d.rate_hz == 250.0 and d.excitation.kind == "chirp"


# -- headless flights into logs --------------------------------------------------------


def test_a_headless_flight_is_read_back_at_its_rate_with_its_truth(tmp_path):
    d = VehicleDescription(frame="x", effectiveness=base_truth("x").effectiveness,
                           motor_lag_s=0.045, motor_delay_s=0.007, rate_hz=333.0,
                           excitation=SHORT_SWEEP).scaled((1.3, 0.8, 1.1), (1, 1.05, 0.95, 1))
    flight = fly_vehicle(d, tmp_path, seed=9, duration_s=3.0, settle_s=0.5)
    n = round(3.0 * 333.0)
    for path in (flight.csv_path, flight.tlog_path):
        log = read_log(path)
        assert abs(len(log) - n) <= 1, path
        assert float(np.median(np.diff(log.t))) == pytest.approx(1 / 333.0, abs=1e-6)
        assert log.duration_s == pytest.approx(3.0, abs=2 / 333.0)
        assert log.t[0] == pytest.approx(0.5, abs=2 / 333.0)  # after the settling
    csv, tlog = read_log(flight.csv_path), read_log(flight.tlog_path)
    np.testing.assert_allclose(tlog.signals[:, :3], csv.signals[:, :3], atol=1e-6)
    np.testing.assert_allclose(tlog.signals[:, 3:], np.round(csv.signals[:, 3:]), atol=0.5)
    truth = json.loads(flight.truth_path.read_text())
    assert truth == flight.truth
    assert truth["rate_hz"] == 333.0 and truth["motor_lag_s"] == 0.045
    assert truth["motor_delay_s"] == 0.007 and truth["frame"] == "x"
    np.testing.assert_allclose(truth["effectiveness"], d.effectiveness)
    assert truth["parameters"]["Br1"] == pytest.approx(d.effectiveness[0, 0])
    assert truth["flight"]["samples"] == len(csv)
    assert truth["flight"]["files"] == {"csv": "flight.csv", "tlog": "flight.tlog"}


def test_gcs_scenario_unknown_flies_a_drawn_vehicle_and_prints_its_truth(tmp_path, capsys):
    code = cli.main(["scenario", "unknown", "--seed", "0", "--duration", "2",
                     "--out", str(tmp_path), "--json"])
    assert code == 0
    truth = json.loads(capsys.readouterr().out)
    drawn = draw_unknown_vehicle(np.random.default_rng(0), name="unknown-0")
    assert truth["parameters"] == drawn.truth_dict()["parameters"]
    assert truth["motor_lag_s"] == drawn.motor_lag_s
    assert {p.name for p in Path(tmp_path).iterdir()} == {"flight.csv", "flight.tlog",
                                                         "truth.json"}
    assert read_log(tmp_path / "flight.csv").duration_s == pytest.approx(2.0, abs=0.02)
    code = cli.main(["scenario", "unknown", "--duration", "-1", "--out", str(tmp_path)])
    assert code == 2


@pytest.mark.parametrize("argv, message", [
    (["--motor-lag-ms", "0"], "--motor-lag-ms"),
    (["--imu-rate-hz", "5000"], "--imu-rate-hz"),
    (["--excitation", "sweep", "--sweep-band", "8"], "--sweep-band"),
    (["--excitation", "sweep", "--sweep-axes", "roll,wobble"], "--sweep-axes"),
    (["--excitation", "chirp", "--sid-axis", "14"], "--sid-axis"),
    (["--excitation", "sweep", "--sweep-axes", "heave,heave"], "--sweep-axes"),
    (["--excitation", "sweep", "--sweep-amplitude", "1,2"], "--sweep-amplitude"),
    (["--excitation", "chirp", "--sid-t-rec", "2"], "SID_T_REC"),
    (["--excite", "--excitation", "sweep"], "--excite"),
    (["--b-scale", "1,0,1"], "--b-scale"),
])
def test_gcs_sim_refuses_a_bad_vehicle_in_one_line(argv, message, capsys):
    assert cli.main(["sim", "--duration", "1", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gcs sim: error:") and message in err[0]


def test_the_paper_truth_is_the_default_description():
    d = VehicleDescription()
    np.testing.assert_array_equal(d.effectiveness, PAPER_TRUTH.effectiveness)
    assert d.truth_dict()["gains"] == "contract defaults"
    assert d.is_paper_actuator and d.gyro_noise() == 0.01
