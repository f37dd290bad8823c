"""The MAVLink contract (gcs.contract): each encoding and its decoding agree, the
parameter table is what the vehicle serves, and the station's estimator settings come
from the excitation parameters without designing the multisine."""

import math

import numpy as np
import pytest

from gcs.contract import excitation, parameters
from gcs.contract.estimates import (
    STATUS_CODES,
    change_text,
    estimate_values,
    parse_change,
    parse_estimate_name,
    status_name,
)
from gcs.estimator import multisine
from gcs.estimator.model import (
    ESTIMATE_STATUSES,
    PAPER_TRUTH,
    STATION_ONLY_STATUSES,
    AxisEstimate,
    plus_model,
)
from gcs.sim.params import ParameterStore


def test_status_codes_are_the_estimators_numbering():
    """The wire's codes are the estimators' own numbering, for every status an onboard
    estimator can have; the station's own judgements have no code."""
    onboard = [s for s in ESTIMATE_STATUSES if s not in STATION_ONLY_STATUSES]
    assert [STATUS_CODES[s] for s in onboard] == [ESTIMATE_STATUSES.index(s) for s in onboard]
    assert STATUS_CODES["ok"] == 0
    assert [status_name(STATUS_CODES[s]) for s in onboard] == onboard
    assert all(s not in STATUS_CODES for s in STATION_ONLY_STATUSES)
    assert all(status_name(ESTIMATE_STATUSES.index(s)) is None for s in STATION_ONLY_STATUSES)
    assert status_name(0.5) is None and status_name(float("nan")) is None
    assert status_name(len(ESTIMATE_STATUSES)) is None


def test_estimate_values_order_and_names():
    est = AxisEstimate("roll", 3.0, ("Ar", "Br", "Cr"), [-0.36, -0.095, 0.087],
                       [0.01, 0.002, math.inf], "ok", 2.0, 0.1)
    pairs = estimate_values(est)
    assert pairs == [("Ar", -0.36), ("Ar.sd", 0.01), ("Br", -0.095), ("Br.sd", 0.002),
                     ("Cr", 0.087), ("Cr.sd", math.inf), ("roll.st", 0.0)]
    kinds = [parse_estimate_name(n) for n, _ in pairs]
    assert kinds[1] == ("sigma", "Ar") and kinds[-1] == ("status", "roll")
    assert kinds[0] == ("value", "Ar")


@pytest.mark.parametrize(("motor", "change"), [(2, -0.29), (None, None), (4, 0.05)])
def test_change_text_parses_back(motor, change):
    text = change_text("pitch", 12.345, motor, change)
    assert len(text) <= 50
    fields = parse_change(text)
    assert fields.axis == "pitch" and fields.onset_t == pytest.approx(12.35)
    assert fields.motor == motor
    if change is None:
        assert fields.relative_change is None
    else:
        assert fields.relative_change == pytest.approx(change, abs=0.005)


@pytest.mark.parametrize("text", ["CHANGE sideways t=1.00 motor=1 change=-30%",
                                  "CHANGE roll t=1.00 motor=7 change=-30%",
                                  "CHANGE roll t=nan motor=1 change=-30%", "hello"])
def test_bad_change_texts_do_not_parse(text):
    assert parse_change(text) is None


def test_the_vehicle_serves_the_contracts_table():
    model = plus_model()
    store = ParameterStore(model, PAPER_TRUTH)
    table = parameters.parameter_table(model, PAPER_TRUTH)
    assert store.names() == list(table)
    for name, spec in table.items():
        assert store.get(name) == spec.default
    assert table["NDI_BR"].default == PAPER_TRUTH.value(model, "Br")
    assert table[parameters.COMMIT].integer and table[parameters.EXC_AXES].integer
    assert all(len(n) <= parameters.PARAM_ID_MAX_CHARS for n in table)


def test_spec_refuses_a_default_outside_its_range():
    with pytest.raises(ValueError, match="outside its range"):
        parameters.ParamSpec("X", 5.0, 0.0, 1.0, "bad")


def test_estimator_bins_are_the_designs_harmonics_without_designing(monkeypatch):
    params = {parameters.EXC_PERIOD: 10.0, parameters.EXC_FMIN: 0.1,
              parameters.EXC_FMAX: 1.5, parameters.FTR_LAMBDA: 0.998}
    design = excitation.excitation_design(params)
    monkeypatch.setattr(multisine, "design_multisine", lambda *a, **k: pytest.fail(
        "the station's estimator needs only the harmonics, not a design"))
    config = excitation.estimator_config(params)
    np.testing.assert_allclose(config.frequencies_hz, design.frequencies_hz())
    assert config.forgetting == pytest.approx(0.998, rel=1e-12)
    assert config.actuator == excitation.VEHICLE_ACTUATOR


def test_the_reference_at_an_instant_is_its_batch_from_its_phase_zero():
    """``ExcitationReference.at`` (a sample at a time, as the live estimators take it)
    equals ``batch`` over a record to 1e-12 of the amplitude: zero before the phase
    zero, each motor at its amplitude after (the plus frame's roll motors alone here)."""
    from gcs.controller.frames import geometry

    params = {parameters.EXC_AXES: 1.0}  # roll
    design = excitation.excitation_design(params)
    amplitudes = excitation.excitation_amplitudes_us(
        params, geometry("plus").torque_directions())
    reference = excitation.ExcitationReference(design, amplitudes, 12.3)
    t = np.arange(10.0, 40.0, 0.01)
    expected = reference.batch(t)
    got = np.array([reference.at(float(x)) for x in t])
    assert np.abs(got - expected).max() <= 1e-12 * amplitudes.max()
    assert np.all(got[t < 12.3] == 0.0)
    assert np.abs(got[t >= 12.3]).max(axis=0) == pytest.approx(amplitudes, rel=0.05)


def test_a_long_period_is_cheap_for_the_station():
    config = excitation.estimator_config({parameters.EXC_PERIOD: 60.0})
    assert len(config.frequencies_hz) == 85  # 0.1..1.5 Hz in 1/60 Hz steps


def test_missing_parameters_take_the_contracts_defaults():
    assert excitation.excited_axes({}) == ("roll", "pitch")  # EXC_AXES 3
    assert not excitation.excitation_on({})
    amps = excitation.excitation_amplitudes_us(
        {parameters.EXC_AXES: 4.0}, np.array([[0, -1, 0, 1], [1, 0, -1, 0], [1, -1, 1, -1]]))
    np.testing.assert_array_equal(amps, [60.0] * 4)


def test_the_station_picks_the_vehicles_harmonics_from_float32_parameters():
    """The vehicle designs from its own (float64) parameters, the station from what the
    wire carried (float32): the bins must be the same harmonics."""
    for period, f_min, f_max in ((10.0, 0.1, 1.5), (60.0, 0.1, 1.5), (7.0, 0.3, 2.2),
                                 (60.0, 0.05, 10.0)):
        vehicle = {parameters.EXC_PERIOD: period, parameters.EXC_FMIN: f_min,
                   parameters.EXC_FMAX: f_max}
        wire = {k: float(np.float32(v)) for k, v in vehicle.items()}
        assert (excitation.excitation_frequencies_hz(vehicle)
                == pytest.approx(excitation.excitation_frequencies_hz(wire), rel=1e-6))
        assert len(excitation.excitation_frequencies_hz(vehicle)) == len(
            excitation.excitation_frequencies_hz(wire))


# -- parameter values on the wire ------------------------------------------------------------
INTEGER_TYPES = {"UINT8": (0, 255), "INT8": (-128, 127), "UINT16": (0, 65535),
                 "INT16": (-32768, 32767), "UINT32": (0, 2**32 - 1), "INT32": (-1, 2**31 - 1)}


@pytest.mark.parametrize("type_name", sorted(INTEGER_TYPES))
def test_integers_travel_bytewise_and_come_back_exactly(type_name):
    from gcs.contract.dialect import mavlink

    param_type = getattr(mavlink, f"MAV_PARAM_TYPE_{type_name}")
    low, high = INTEGER_TYPES[type_name]
    for value in sorted({0, 1, 3, low, high, 127}):
        if not low <= value <= high:
            continue
        raw = parameters.encode_value(value, param_type)
        # the float carries the integer's little-endian bytes, then zeros
        packed = np.float32(raw).tobytes()
        size = int(type_name.lstrip("UINT")) // 8
        assert int.from_bytes(packed[:size], "little", signed=low < 0) == value
        assert packed[size:] == bytes(4 - size)
        assert parameters.decode_value(raw, param_type) == value
    with pytest.raises(ValueError, match="does not fit"):
        parameters.encode_value(high + 1, param_type)
    with pytest.raises(ValueError, match="not a whole number"):
        parameters.encode_value(2.5, param_type)


def test_reals_and_cast_integers_travel_as_themselves():
    real, int32 = parameters.REAL32, parameters.INT32
    assert parameters.encode_value(0.999, real) == 0.999
    assert parameters.encode_value(3, int32, bytewise=False) == 3.0  # ArduPilot
    assert parameters.decode_value(3.0, int32, bytewise=False) == 3.0
    assert parameters.decode_value(2.6, int32, bytewise=False) == 2.6  # not truncated
    assert parameters.encode_value(1, int32) == pytest.approx(1.4e-45)  # bits 0x00000001


def test_who_encodes_bytewise():
    from gcs.contract.dialect import mavlink

    assert not parameters.bytewise_encoding(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    for autopilot in (mavlink.MAV_AUTOPILOT_GENERIC, mavlink.MAV_AUTOPILOT_PX4, None):
        assert parameters.bytewise_encoding(autopilot)


def test_every_parameter_has_its_wire_type():
    table = parameters.parameter_table(plus_model(), PAPER_TRUTH)
    for name, spec in table.items():
        expected = parameters.INT32 if spec.integer else parameters.REAL32
        assert spec.param_type == expected
        assert parameters.param_type(name) == expected, name
    assert parameters.param_type("SOME_OTHER") is None  # not the contract's
    assert table[parameters.COMMITS].read_only and table[parameters.COMMITS].integer
    assert (table[parameters.COMMIT].minimum, table[parameters.COMMIT].maximum) == (0, 1)


def test_refusals_name_the_parameter_and_the_value_as_the_wire_carries_it():
    axes = parameters.spec(parameters.EXC_AXES)
    assert axes.refusal(2.6) == "is not a whole number (an integer parameter)"
    assert axes.refusal(9) == "outside [1.0, 7.0]"
    assert axes.refusal(math.nan) == "is not a finite number"
    assert axes.refusal(5) is None
    assert parameters.spec(parameters.COMMITS).refusal(0) == "is read-only"
    assert parameters.value_text(float(np.float32(2.6))) == "2.6"  # shortest float32
    assert parameters.value_text(1.0, integer=True) == "1"
    assert parameters.refusal_text("EXC_AXES", "2.6", axes.refusal(2.6)).startswith(
        parameters.refusal_head("EXC_AXES", "2.6"))
    with pytest.raises(ValueError, match="int32"):
        parameters.ParamSpec("X", 0.5, 0.0, 1.0, "bad", integer=True)


def test_a_heard_list_is_whole_only_when_every_index_is_in_and_a_new_count_starts_anew():
    from gcs.contract.parameters import MAX_PARAMETERS, HeardList

    heard = HeardList()
    assert heard.add("B", 2.0, 2, 1) is None
    assert heard.partial() == {"B": 2.0}
    assert heard.add("A", 1.0, 2, 0) == {"A": 1.0, "B": 2.0}  # in index order
    assert list(heard.add("A", 1.5, 2, 0)) == ["A", "B"]  # a value heard again
    assert heard.add("X", 0.0, 3, 2) is None and heard.partial() == {"X": 0.0}
    for count, index in ((0, 0), (2, 2), (2, -1), (MAX_PARAMETERS + 1, 0)):
        with pytest.raises(ValueError, match="no such list"):
            heard.add("Y", 0.0, count, index)
