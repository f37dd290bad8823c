"""Heave as a test-input axis (gcs.sim.inputs, gcs.sim.firmware, gcs.sim.vehicles): a
pilot's throttle sweep or doublets on the collective the altitude hold computes, and
SYSTEMID's SID_AXIS 13 (mixer thrust). For an X frame every motor serves every axis;
the four combinations of the motors (roll, pitch, yaw and all four together) are each
driven from outside the loop only when heave is flown too."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from gcs import cli
from gcs.controller.frames import geometry
from gcs.estimator.model import AXES
from gcs.sim.command import description_from_arguments
from gcs.sim.inputs import (
    HEAVE_AMPLITUDE_US,
    INPUT_AXES,
    MIXER_THRUST_FULL_SCALE_US,
    SID_AXES,
    Doublets,
    PilotSweep,
    Segment,
    SystemIdChirp,
)
from gcs.sim.vehicles import (
    Hover,
    UnknownVehicleRanges,
    VehicleDescription,
    base_truth,
    draw_unknown_vehicle,
    fly_vehicle,
)

BAND_HZ = (0.5, 8.0)
LEAD_S = 4.0
HEAVE = INPUT_AXES.index("heave")


def _combination_rms_us(motors: np.ndarray, dt: float, frame: str) -> np.ndarray:
    """(4,) in-band RMS (us) of the commands resolved onto roll, pitch, yaw (the frame's
    torque directions) and the collective (all four together), mean removed: an
    independent periodogram in plain numpy."""
    d = np.vstack([geometry(frame).torque_directions(), np.ones(4)])
    x = motors @ (d / (d * d).sum(axis=1, keepdims=True)).T
    x = x - x.mean(axis=0)
    f = np.fft.rfftfreq(x.shape[0], dt)
    power = 2.0 * np.abs(np.fft.rfft(x, axis=0)) ** 2 / x.shape[0] ** 2
    band = (f >= BAND_HZ[0]) & (f <= BAND_HZ[1])
    return np.sqrt(power[band].sum(axis=0))


def _fly(description: VehicleDescription, seed: int, ticks: int | None = None) -> dict:
    """Fly ``description`` from a hover at 1 m, its test input once from LEAD_S: each
    tick's commands, altitude, test-input signal and the NDI's collective."""
    vehicle = description.build(seed, start_altitude_m=1.0, repeat=False,
                                test_input_lead_s=LEAD_S)
    player = vehicle.firmware.test_input
    rows = []
    for _ in range(ticks or int(120.0 / vehicle.dt)):
        rec = vehicle.step()
        rows.append((rec.out.t, *rec.out.motor_us, rec.imu.altitude_m, *rec.out.test_input,
                     rec.out.ndi.collective_us))
        if ticks is None and player.finished:
            break
    a = np.array(rows)
    return {"t": a[:, 0], "motors": a[:, 1:5], "altitude": a[:, 5], "signal": a[:, 6:10],
            "collective": a[:, 10], "dt": vehicle.dt, "vehicle": vehicle,
            "limits": vehicle.firmware.ndi.gains.limits}


X_VEHICLE = VehicleDescription(frame="x", effectiveness=base_truth("x").effectiveness,
                               motor_lag_s=0.05, motor_delay_s=0.01, rate_hz=200.0,
                               excitation=PilotSweep(axes=("heave",)))


@pytest.fixture(scope="module")
def heave_and_hover():
    """An X frame at 200 Hz with slow motors flown through a pilot's heave sweep (its
    default 30 us of throttle, 0.5-8 Hz), and the same vehicle hovering as long."""
    heave = _fly(X_VEHICLE, seed=3)
    hover = _fly(dataclasses.replace(X_VEHICLE, excitation=Hover()), seed=3,
                 ticks=heave["t"].size)
    [(start, program)] = heave["vehicle"].firmware.test_input.programs
    [segment] = program.segments
    inside = (heave["t"] >= start + segment.start_s) & (heave["t"] < start + segment.end_s)
    return heave, hover, inside, segment


def test_a_heave_sweep_drives_all_four_motors_together(heave_and_hover):
    """During the heave sweep the collective's command power in band is far above the
    hover's (about 24 us against 0.01); roll's, pitch's and yaw's are the hover's."""
    heave, hover, inside, segment = heave_and_hover
    assert segment.axis == "heave" and segment.injection == "collective"
    flown = _combination_rms_us(heave["motors"][inside], heave["dt"], "x")
    held = _combination_rms_us(hover["motors"][inside], hover["dt"], "x")
    assert flown[HEAVE] > 10.0 and flown[HEAVE] > 100.0 * held[HEAVE], (flown, held)
    for k, axis in enumerate(AXES):
        assert flown[k] < 1.2 * held[k] + 0.2, (axis, flown, held)
        assert flown[k] < 0.3 * flown[HEAVE], (axis, flown)


def test_a_heave_sweep_keeps_the_vehicle_flying_in_a_closed_loop(heave_and_hover):
    """The sweep moves the vehicle a few centimetres up and down (never near the ground),
    the motors stay off their limits, and the altitude hold answers what the throttle
    does: the collective it computes itself carries in-band power too."""
    heave, hover, inside, _ = heave_and_hover
    altitude = heave["altitude"][inside]
    assert 0.85 < altitude.min() and altitude.max() < 1.15, (altitude.min(), altitude.max())
    assert altitude.max() - altitude.min() > 0.04  # ... and it does move it
    limits = heave["limits"]
    at_limit = np.any((heave["motors"] <= limits.min_us) | (heave["motors"] >= limits.max_us),
                      axis=1)
    assert at_limit[inside].mean() < 0.01
    throttle = heave["signal"][inside, HEAVE]
    assert np.max(np.abs(throttle)) == pytest.approx(HEAVE_AMPLITUDE_US, rel=0.5)
    assert not np.any(heave["signal"][:, :3])
    own = heave["collective"][inside] - throttle  # the altitude hold's part

    def in_band(x):
        return _combination_rms_us(np.repeat(x[:, None], 4, axis=1), heave["dt"], "x")[HEAVE]

    held = hover["collective"][inside]
    assert in_band(own) > 0.2 * in_band(throttle) and in_band(own) > 100.0 * in_band(held)


def test_systemid_axis_13_adds_its_waveform_to_every_motor():
    """SID_AXIS 13 (mixer thrust): the waveform, SID_MAGNITUDE a fraction of the thrust
    range (the whole 1000 us), added to every motor past the controller, exactly; the
    rotations get none. (The commands written at a tick are those the last computed.)"""
    assert SID_AXES[13] == ("heave", "mixer") and MIXER_THRUST_FULL_SCALE_US == 1000.0
    chirp = SystemIdChirp(sid_axis=(13,), sid_t_rec=8.0, sid_t_fade_in=1.0, pause_s=0.0)
    assert chirp.sid_magnitude == (0.03,)  # SYSTEMID's 0-1: 30 us on every motor
    [segment] = chirp.program(np.random.default_rng(0)).segments
    assert segment.chirp.magnitude == 0.03 and segment.unit == "thrust range fraction"
    vehicle = VehicleDescription(excitation=chirp).build(seed=1, start_altitude_m=1.0,
                                                         test_input_lead_s=0.0, repeat=False)
    records = [vehicle.step().out for _ in range(950)]
    written = np.array([r.motor_us for r in records[1:]])
    computed = np.array([r.ndi.motor_us for r in records[:-1]])
    signal = np.array([r.test_input for r in records[:-1]])
    assert np.count_nonzero(signal[:, HEAVE]) > 750 and not np.any(signal[:, :3])
    np.testing.assert_allclose(written - computed,
                               MIXER_THRUST_FULL_SCALE_US * signal[:, HEAVE:] * np.ones(4),
                               atol=1e-9)
    assert np.max(np.abs(signal[:, HEAVE])) == pytest.approx(0.03, rel=0.02)
    [(start, _)] = vehicle.firmware.test_input.programs  # SYSTEMID's, sample for sample
    expected = [segment.value(r.t - start) for r in records[:-1]]
    np.testing.assert_allclose(signal[:, HEAVE], expected, atol=1e-12)


def test_heave_in_a_pilots_sweep_and_doublets():
    """Heave is a fourth axis: flown in the order asked, its amplitude in us of collective
    (a fourth entry; the throttle's default when three are given), the same at every
    frequency whatever the sticks' injection, a fraction of the thrust range at the
    mixer. Roll, pitch and yaw are as before."""
    sweep = PilotSweep(axes=INPUT_AXES, injection="attitude")
    assert sweep.amplitude == (0.5, 0.5, 0.08, HEAVE_AMPLITUDE_US)
    program = sweep.program(np.random.default_rng(4))
    assert [s.axis for s in program.segments] == list(INPUT_AXES)
    heave = program.segments[-1]
    assert heave.injection == "collective" and heave.unit == "us"
    amps = heave.cycles[:, 2]
    assert 30.0 / 1.5 <= amps.min() and amps.max() <= 30.0 * 1.5  # not an angle: not / w
    assert program.segments[0].unit == "rad"
    assert program.segments[-2].start_s - program.segments[-3].end_s == sweep.pause_s
    assert heave.start_s - program.segments[-2].end_s == pytest.approx(sweep.pause_s)
    # the rotations fly as they did without heave (the same draws, in the same order)
    rotations = PilotSweep(injection="attitude").program(np.random.default_rng(4))
    assert ([s.describe() for s in rotations.segments]
            == [s.describe() for s in program.segments[:3]])
    assert PilotSweep(amplitude=0.2).amplitude == (0.2, 0.2, 0.2, HEAVE_AMPLITUDE_US)
    assert PilotSweep(amplitude=(0.5, 0.5, 0.08, 12.0)).amplitude[HEAVE] == 12.0
    with pytest.raises(ValueError, match="four"):
        PilotSweep(amplitude=(0.5, 0.5))
    mixer = Doublets(axes=("heave",), injection="mixer").program(np.random.default_rng(0))
    assert {s.injection for s in mixer.segments} == {"mixer"}
    assert max(abs(s.knots[:, 1]).max() for s in mixer.segments) == pytest.approx(
        HEAVE_AMPLITUDE_US / MIXER_THRUST_FULL_SCALE_US, rel=0.5)
    doublets = Doublets(axes=("roll", "heave"), amplitude=(0.4, 0.4, 0.08, 25.0), repeats=2)
    flown = doublets.program(np.random.default_rng(1)).segments
    assert [s.axis for s in flown] == ["roll", "roll", "heave", "heave"]
    assert [s.injection for s in flown] == ["rate", "rate", "collective", "collective"]
    with pytest.raises(ValueError, match="heave's"):
        Segment("heave", "rate", 0.0, 1.0, "x", knots=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="injection"):
        Segment("roll", "collective", 0.0, 1.0, "x", knots=np.zeros((2, 2)))


def test_a_drawn_vehicle_flies_heave_by_default_and_none_with_heave_off():
    """By default the sweeps and doublets fly roll, pitch, yaw then heave (20-40 us) and
    the chirp SID_AXIS 7, 8, 9 then 13 (the same over 1000 us); with heave off the same
    vehicle flies the rotations alone; the same seed draws the same."""
    for seed in range(4):
        for kind in ("sweep", "doublet", "chirp"):
            ranges = UnknownVehicleRanges(excitations=(kind,))
            drawn = draw_unknown_vehicle(np.random.default_rng(seed), ranges)
            without = draw_unknown_vehicle(np.random.default_rng(seed),
                                           dataclasses.replace(ranges, heave=False))
            again = draw_unknown_vehicle(np.random.default_rng(seed), ranges)
            assert json.dumps(again.truth_dict()) == json.dumps(drawn.truth_dict())
            a, b = drawn.truth_dict(), without.truth_dict()
            assert {k: v for k, v in a.items() if k != "excitation"} == {
                k: v for k, v in b.items() if k != "excitation"}
            e, w = drawn.excitation, without.excitation
            if kind == "chirp":
                assert e.sid_axis == (7, 8, 9, 13) and w.sid_axis == (7, 8, 9)
                assert e.sid_magnitude[:3] == w.sid_magnitude
                assert 0.020 <= e.sid_magnitude[3] <= 0.040
            else:
                assert e.axes == INPUT_AXES and w.axes == AXES
                assert e.amplitude[:3] == w.amplitude[:3]
                assert 20.0 <= e.amplitude[HEAVE] <= 40.0
    heave_us = {draw_unknown_vehicle(np.random.default_rng(s)).excitation.amplitude[HEAVE]
                for s in range(8)}
    assert max(heave_us) - min(heave_us) > 5.0  # drawn, not fixed


def test_a_drawn_vehicles_truth_lists_its_heave_segments(tmp_path):
    """``truth.json``: the doublets' heave segments after the yaw ones (us of collective),
    none with heave off; the collective's command power in band well above what the
    rotations' doublets alone put on it (the altitude hold answering their tilt)."""
    collective = {}
    for heave in (True, False):
        ranges = UnknownVehicleRanges(excitations=("doublet",), rate_hz=(100.0, 100.0),
                                      heave=heave)
        description = draw_unknown_vehicle(np.random.default_rng(5), ranges)
        flight = fly_vehicle(description, tmp_path / str(heave), seed=5, formats=("csv",),
                             settle_s=3.0, lead_s=1.0)
        truth = json.loads(flight.truth_path.read_text())
        segments = truth["flight"]["segments"]
        repeats = description.excitation.repeats
        assert [s["axis"] for s in segments] == [
            a for a in (INPUT_AXES if heave else AXES) for _ in range(repeats)]
        for s in segments:
            assert s["unit"] == ("us" if s["axis"] == "heave" else "rad/s")
            if s["axis"] == "heave":
                assert s["injection"] == "collective"
                assert s["peak"] <= 1.5 * description.excitation.amplitude[HEAVE]
        collective[heave] = truth["flight"]["command_rms_us"]["heave"]["in_band"]
        assert truth["flight"]["saturated_fraction"] < 0.01
    assert collective[True] > 1.4 * collective[False], collective


def test_gcs_sim_flies_heave_and_sid_axis_13():
    """``--sweep-axes`` takes heave (a fourth ``--sweep-amplitude``, us), ``--sid-axis
    13`` is SYSTEMID's mixer thrust with its own SID_MAGNITUDE default."""
    def describe(*argv):
        args = cli.build_parser("sim").parse_args(["sim", *argv])
        return description_from_arguments(args)

    sweep = describe("--excitation", "sweep", "--sweep-axes", "roll,heave",
                     "--sweep-amplitude", "0.4,0.4,0.08,25").excitation
    assert sweep.axes == ("roll", "heave") and sweep.amplitude[HEAVE] == 25.0
    doublet = describe("--excitation", "doublet", "--sweep-axes", "heave").excitation
    assert doublet.axes == ("heave",) and doublet.amplitude[HEAVE] == HEAVE_AMPLITUDE_US
    chirp = describe("--excitation", "chirp", "--sid-axis", "13").excitation
    assert chirp.sid_axis == (13,) and chirp.sid_magnitude == (0.03,)
    four = describe("--excitation", "chirp", "--sid-axis", "7,8,9,13").excitation
    assert four.sid_magnitude == (25.0, 25.0, 4.0, 0.03)
    given = describe("--excitation", "chirp", "--sid-axis", "13", "--sid-magnitude", "0.05")
    assert given.excitation.sid_magnitude == (0.05,)
    assert math.isclose(describe("--excitation", "chirp").excitation.sid_magnitude[2], 4.0)
