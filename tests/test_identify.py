"""The identification of a vehicle that is not ours (gcs.estimator.identify), on simulated
vehicles with known truth (gcs.sim.vehicles: the real plant, motors with a lag and a
delay nobody tells the estimator, a pilot's sweeps through the rate loop), flown
headless in simulated time: lag and delay recovered, the band where the sweep put its
power, an X frame usable on what the data determine, a hover never usable, a wrong
model said not to explain its axis, and the forgetting's window the same at any rate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.controller.frames import geometry
from gcs.estimator.actuator import NO_ACTUATOR, Actuator
from gcs.estimator.ftr import FourierRegression, FtrConfig, ftr_batch
from gcs.estimator.identify import identify
from gcs.estimator.model import model_for, plus_model
from gcs.estimator.preprocess import preprocess_record
from gcs.estimator.verdict import axis_verdict
from gcs.logs import read_log
from gcs.sim.inputs import PilotSweep
from gcs.sim.vehicles import Hover, VehicleDescription, base_truth, fly_vehicle, tuned_gains

SWEEP = PilotSweep(axes=("roll", "pitch", "yaw"), frequencies=7, cycles=2, pause_s=2.0)
WITH_HEAVE = PilotSweep(axes=("roll", "pitch", "yaw", "heave"), frequencies=7, cycles=2,
                        pause_s=2.0)


def _vehicle(frame: str, lag_s: float, delay_s: float, rate_hz: float,
             excitation=SWEEP) -> VehicleDescription:
    truth = base_truth(frame)
    return VehicleDescription(
        frame=frame, damping=truth.damping, effectiveness=truth.effectiveness,
        motor_lag_s=lag_s, motor_delay_s=delay_s, rate_hz=rate_hz, excitation=excitation,
        gains=tuned_gains(lag_s, delay_s, rate_hz), name=f"{frame} {lag_s} {delay_s}")


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Flown once for the module: an X frame with slow motors at 250 Hz swept on every
    axis and on heave, a plus frame at 125 Hz swept without heave, and a hover held by
    feedback alone."""
    root = tmp_path_factory.mktemp("unknown")
    out = {}
    for name, description in (
        ("x", _vehicle("x", 0.065, 0.012, 250.0, WITH_HEAVE)),
        ("plus", _vehicle("plus", 0.045, 0.004, 125.0)),
        ("hover", _vehicle("x", 0.05, 0.01, 200.0, Hover())),
    ):
        flown = fly_vehicle(description, root / name, seed=3, formats=("csv",),
                            duration_s=40.0 if name == "hover" else None)
        out[name] = (read_log(flown.csv_path, frame=description.frame), flown.truth)
    return out


def _identify(log, frame: str, **kwargs):
    tau, xs, accel, _, _, _ = preprocess_record(log.t, log.signals, NO_ACTUATOR, 0.1)
    period = float(np.median(np.diff(log.t)))
    model = model_for(frame)
    return identify(tau, xs, accel, period, model, geometry(frame).torque_directions(),
                    **kwargs), model


@pytest.mark.parametrize("name", ["x", "plus"])
def test_lag_and_delay_are_recovered_with_honest_bounds(flights, name):
    log, truth = flights[name]
    ident, _ = _identify(log, truth["frame"])
    actuator = ident.actuator
    assert actuator.lag_from == actuator.delay_from == "identified"
    lag, delay = truth["motor_lag_s"], truth["effective_delay_s"]
    assert abs(actuator.lag_s - lag) < 0.010 and abs(actuator.delay_s - delay) < 0.010
    assert abs(actuator.lag_s - lag) <= 3 * actuator.lag_sd_s
    assert abs(actuator.delay_s - delay) <= 3 * actuator.delay_sd_s
    assert actuator.lag_sd_s < 0.01 and actuator.delay_sd_s < 0.01


@pytest.mark.parametrize("name", ["x", "plus"])
def test_roll_and_pitch_are_usable_and_within_their_bounds(flights, name):
    log, truth = flights[name]
    ident, model = _identify(log, truth["frame"])
    for est in ident.estimates(model)[:2]:  # roll, pitch
        verdict = axis_verdict(est, model)
        assert verdict.usable, verdict.describe()
        for param in est.parameters:
            if param.startswith("A"):
                continue
            true, value = truth["parameters"][param], est.named()[param]
            sigma = est.named_sigmas()[param]
            assert abs(value / true - 1) < 0.06, (param, value, true)
            assert abs(value - true) <= 3 * sigma, (param, value, true, sigma)


def test_the_band_is_where_the_sweep_put_its_power(flights):
    log, truth = flights["x"]
    ident, _ = _identify(log, "x")
    for axis in ("roll", "pitch"):
        excitation = ident.axes[axis].excitation
        lo, hi = excitation.band_range_hz
        band = np.array(excitation.band_hz)
        assert lo <= 0.8 and hi >= 6.0, (axis, lo, hi)
        # most of the sweep's band is in, and little beyond twice its top
        inside = np.mean((band >= 0.5) & (band <= 8.0))
        assert inside > 0.6 and np.sum((band >= 0.5) & (band <= 8.0)) > 60
        # the stretches are where the pilot swept that axis
        segments = [s for s in truth["flight"]["segments"] if s["axis"] == axis]
        start, end = segments[0]["start_s"], segments[-1]["start_s"] + segments[-1][
            "duration_s"]
        stretch = excitation.stretches
        assert any(a <= start + 2.5 and b >= end - 2.5 for a, b in stretch), (stretch, start,
                                                                               end)


def test_an_x_frame_is_usable_on_what_its_data_determine(flights):
    """Four motors in every axis: the information matrix's condition number is over the
    fixed limit an FTR would refuse at, yet the data determine every roll and pitch
    term to a few per cent, and the verdict rests on that."""
    log, truth = flights["x"]
    ident, model = _identify(log, "x")
    stretches = ident.stretches
    keep = np.zeros(log.t.size, dtype=bool)
    for a, b in stretches:
        keep |= (log.t >= a) & (log.t < b)
    bins = np.round(np.arange(0.3, 8.0, 0.1), 6)
    config = FtrConfig(frequencies_hz=tuple(bins), window_s=math.inf,
                       sample_period_s=float(np.median(np.diff(log.t))),
                       actuator=ident.actuator)
    history = ftr_batch(model.select(("roll",)), config, log.t[keep], log.signals[keep],
                        publish_period_s=100.0)
    assert history.condition[0][-1] > config.max_condition  # the old rule: "unexcited"
    roll = ident.estimates(model)[0]
    assert axis_verdict(roll, model).usable
    report = ident.axes["roll"]
    own = report.own
    assert own.name == "roll" and 2 * own.sigma < 0.03 * own.value
    assert report.undetermined == ()
    for p in ("Br1", "Br2", "Br3", "Br4"):
        assert abs(roll.named()[p] / truth["parameters"][p] - 1) < 0.03
    assert report.assumed == ()  # the heave sweep drove every motor together
    # the same flight cut before its heave sweep: nothing drove every motor together,
    # and that part is taken as the symmetric frame's, saying so
    heave = min(s["start_s"] for s in truth["flight"]["segments"] if s["axis"] == "heave")
    before = log.t < heave
    cut = type(log)(**{**vars(log), "t": log.t[before], "signals": log.signals[before]})
    ident, _ = _identify(cut, "x")
    assert ident.axes["roll"].assumed == ("collective",)
    assert "assumed as the symmetric frame's" in " ".join(ident.axes["roll"].notes())


def test_a_heave_sweep_determines_the_collective_part_and_every_motor(flights):
    """With every motor driven together too (a pilot's throttle sweep), nothing is
    assumed: each axis's collective part comes from the heave stretches, and every
    motor's roll and pitch term is within 2 % of the truth and its 2σ."""
    log, truth = flights["x"]
    ident, model = _identify(log, "x")
    errors = []
    for est in ident.estimates(model)[:2]:
        report = ident.axes[est.axis]
        assert report.assumed == () and report.undetermined == (), est.axis
        assert axis_verdict(est, model).usable
        for p in est.parameters:
            if p.startswith("A"):
                continue
            true, value, sigma = truth["parameters"][p], est.named()[p], est.named_sigmas()[p]
            errors.append(abs(value / true - 1))
            assert abs(value - true) <= 3 * sigma, (p, value, true, sigma)
            assert 2 * sigma < 0.06 * abs(true), (p, sigma)
    print(f"\nx frame with heave: motor terms within {100 * max(errors):.1f} % "
          f"(median {100 * np.median(errors):.1f} %)")
    assert max(errors) < 0.02


def test_a_hover_held_by_feedback_is_never_usable(flights):
    log, truth = flights["hover"]
    ident, model = _identify(log, "x")
    for est in ident.estimates(model):
        verdict = axis_verdict(est, model)
        assert not verdict.usable and verdict.word == "not excited"
        assert "no input from outside the loop" in verdict.reasons[0]


def test_a_model_that_does_not_fit_says_so(flights):
    """The plus frame's log with its motor commands logged 0.3 s late (two streams of a log
    on clocks that disagree) estimated with the vehicle's true actuator: the commands are
    as coherent with the response as before (a delay is a phase), so the axis counts as
    excited, but the regression explains little of what it did not see, and the verdict
    says the model does not explain the axis."""
    log, truth = flights["plus"]
    late = log.signals.copy()
    for c in range(3, 7):
        late[:, c] = np.interp(log.t - 0.3, log.t, log.signals[:, c])
    actuator = Actuator(truth["effective_delay_s"], truth["motor_lag_s"])
    tau, xs, accel, _, _, _ = preprocess_record(log.t, late, NO_ACTUATOR, 0.1)
    model = plus_model()
    ident = identify(tau, xs, accel, float(np.median(np.diff(log.t))), model,
                     geometry("plus").torque_directions(), fixed=actuator)
    roll = ident.estimates(model)[0]
    verdict = axis_verdict(roll, model)
    assert ident.axes["roll"].excitation.excited
    assert not verdict.usable and verdict.word == "model does not explain", verdict.describe()
    assert ident.axes["roll"].quality.explained < 0.6
    # the same log as logged is explained
    right, _ = _identify(log, "plus", fixed=actuator)
    assert right.axes["roll"].quality.explained > 0.9


def test_the_forgetting_window_is_the_same_at_50_hz_and_1_khz():
    """A 10 s window forgets a sample 10 s old to 1/e whatever the rate: the transforms of
    one continuous signal sampled at 50 Hz and at 1 kHz agree (each times its period),
    where the paper's lam = 0.999 per sample makes a 20 s and a 1 s window."""
    def spectrum(rate_hz: float, **config) -> complex:
        t = np.arange(0.0, 40.0, 1.0 / rate_hz)
        signals = np.zeros((t.size, 7))
        signals[:, 0] = 0.3 * np.sin(2 * np.pi * 0.5 * t) * np.exp(-0.02 * t)
        signals[:, 3:] = 1500.0
        est = FourierRegression(plus_model(), FtrConfig(
            frequencies_hz=(0.5, 1.0), sample_period_s=1.0 / rate_hz, **config))
        for ti, si in zip(t, signals, strict=True):
            est.update(ti, si)
        return est.spectrum("p")[0] / rate_hz

    slow, fast = spectrum(50.0, window_s=10.0), spectrum(1000.0, window_s=10.0)
    assert abs(slow - fast) < 0.01 * abs(fast)
    assert FtrConfig(sample_period_s=0.02, window_s=10.0).forgetting ** 500 == \
        pytest.approx(math.exp(-1.0))
    from gcs.estimator.ftr import window_of

    per_sample_slow = spectrum(50.0, window_s=window_of(0.999, 0.02))
    per_sample_fast = spectrum(1000.0, window_s=window_of(0.999, 0.001))
    assert abs(per_sample_slow - per_sample_fast) > 0.2 * abs(per_sample_fast)


def test_the_fleet_table_carries_the_identification(flights, tmp_path):
    """``gcs fleet``'s row of a log that is not ours: the excitation identified from the
    data, the band, the held-out share explained, what is undetermined, and the
    actuator with its 2σ and where it came from."""
    from gcs.fleet import FIXED_COLUMNS, FleetLog, estimate_log, table
    from gcs.logs import build_log, write_csv_log

    log, truth = flights["x"]
    path = tmp_path / "x.csv"
    write_csv_log(build_log(log.t, log.signals, source="sim"), path)
    rows = estimate_log(FleetLog(str(path), "quad-x", "2026-12-24T10:00:00", "test"),
                        {"frame": "x"})
    assert [r["axis"] for r in rows] == ["roll", "pitch", "yaw"] and rows[0]["error"] is None
    roll = rows[0]
    assert roll["excitation"] == "identified" and roll["trusted"]
    lo, hi = (float(v) for v in roll["band_hz"].split("-"))
    assert lo < 1.0 and hi > 6.0
    assert roll["explained_held_out"] > 0.9 and roll["undetermined"] == ""
    assert roll["actuator_from"] == "identified"
    assert abs(roll["actuator_lag_ms"] - 1e3 * truth["motor_lag_s"]) < 10.0
    assert 0 < roll["actuator_lag_2sigma_ms"] < 20.0
    assert abs(roll["actuator_delay_ms"] - 1e3 * truth["effective_delay_s"]) < 10.0
    assert {name for name, _ in FIXED_COLUMNS} <= set(roll)
    assert table(rows).num_rows == 3  # the Parquet schema takes the new columns
