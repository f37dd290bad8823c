"""An X frame, ArduCopter's numbering: every motor enters every axis, and the whole
chain (plant, NDI, excitation, onboard FTR) identifies all four per axis."""

import numpy as np
import pytest

from gcs.controller.frames import X
from gcs.estimator.model import ModelParams, x_model
from gcs.sim.airframe import VehicleConfig
from gcs.sim.firmware import FirmwareConfig
from gcs.sim.plant import linearize
from gcs.sim.vehicle import SimulatedVehicle

DIRECTIONS = X.torque_directions()
TRUTH = ModelParams(
    damping=[-0.36, -0.36, -0.30],
    effectiveness=np.vstack([DIRECTIONS[0] * 0.09, DIRECTIONS[1] * 0.085,
                             DIRECTIONS[2] * 0.0012]),
)


@pytest.fixture(scope="module")
def flight():
    vehicle = SimulatedVehicle(truth=TRUTH, firmware_config=FirmwareConfig(frame="x"), seed=1)
    while vehicle.plant.state.position_ned_m[2] > -0.05:
        vehicle.step()
    vehicle.firmware.params.set("EXC_ENABLE", 1)
    vehicle.firmware.start_estimation()
    for _ in range(3000):  # 30 s of excited hover
        vehicle.step()
    return vehicle


def test_the_x_plant_linearizes_to_its_model():
    lin = linearize(VehicleConfig.from_linear_model(TRUTH, "x"))
    np.testing.assert_allclose(lin.effectiveness, TRUTH.effectiveness, atol=1e-12)


def test_all_four_motors_identified_in_roll_and_pitch(flight):
    model = x_model()
    truth = TRUTH.named(model)
    estimates = {e.axis: e for e in flight.firmware.estimates}
    inside = 0
    for axis in ("roll", "pitch"):
        est = estimates[axis]
        assert est.status == "ok"
        for name, value, sigma in zip(est.parameters, est.values, est.sigmas, strict=True):
            if name.startswith("A"):
                continue
            error = (value - truth[name]) / abs(truth[name])
            assert abs(error) < 0.05, f"{name} off by {error:+.1%} (2 sigma {2 * sigma:.4f})"
            inside += abs(value - truth[name]) <= 2 * sigma
    assert inside >= 6, f"only {inside} of 8 motor terms inside their 2-sigma band"
    assert flight.firmware.events == []
