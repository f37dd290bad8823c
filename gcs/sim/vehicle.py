"""The simulated vehicle: plant + onboard firmware, advanced one control tick at a time.

``SimulatedVehicle.step()`` reads the IMU, runs the firmware and integrates the
plant for one control period with the firmware's commands and fault. It has no
clock of its own: the headless scenarios call it in a tight loop (faster than real
time), a real-time runner calls it on a timer and the MAVLink endpoint reads its
telemetry in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.controller.ndi import NdiGains
from gcs.estimator.model import PAPER_TRUTH, ModelParams
from gcs.sim.airframe import VehicleConfig
from gcs.sim.firmware import Firmware, FirmwareConfig, TickOutput
from gcs.sim.plant import ImuReading, Plant, PlantState


@dataclass(frozen=True)
class TickRecord:
    """One tick as the flight log keeps it: what was sensed, commanded and true."""

    imu: ImuReading
    out: TickOutput
    true_rates: np.ndarray
    true_accel: np.ndarray


class SimulatedVehicle:
    def __init__(
        self,
        truth: ModelParams = PAPER_TRUTH,
        initial_model: ModelParams | None = None,
        firmware_config: FirmwareConfig | None = None,
        vehicle_config: VehicleConfig | None = None,
        gains: NdiGains | None = None,
        param_overrides: dict[str, float] | None = None,
        seed: int = 0,
        start_altitude_m: float = 0.0,
    ) -> None:
        rng = np.random.default_rng(seed)
        plant_rng, firmware_rng = rng.spawn(2)
        fw_config = firmware_config or FirmwareConfig()
        self.vehicle_config = vehicle_config or VehicleConfig.from_linear_model(
            truth, fw_config.frame
        )
        self.truth = truth
        state = (
            PlantState.hover(self.vehicle_config, start_altitude_m)
            if start_altitude_m > 0
            else PlantState()
        )
        self.plant = Plant(self.vehicle_config, plant_rng, state)
        hover_us = float(np.mean(self.vehicle_config.hover_commands_us()))
        # The firmware's hover trim starts from the vehicle's nominal value; the
        # altitude loop's integral learns the rest.
        base_gains = gains or NdiGains(hover_us=hover_us)
        self.firmware = Firmware(
            initial_model=initial_model if initial_model is not None else truth,
            config=fw_config,
            gains=base_gains,
            param_overrides=param_overrides,
            rng=firmware_rng,
        )
        self.dt = 1.0 / fw_config.control_rate_hz
        self.ticks = 0

    @property
    def t(self) -> float:
        return self.plant.t_s

    def step(self) -> TickRecord:
        imu = self.plant.sense()
        true_rates = np.array(self.plant.state.rates_frd_rad_s)
        true_accel = self.plant.angular_acceleration()
        out = self.firmware.tick(imu)
        self.plant.advance(self.dt, out.applied_us)
        self.ticks += 1
        return TickRecord(imu, out, true_rates, true_accel)

    def true_model(self) -> ModelParams:
        """The model the plant follows now: a motor whose output is scaled by s has s
        times its effectiveness once re-trimmed (see ``gcs.sim.firmware``)."""
        return ModelParams(
            self.truth.damping, self.truth.effectiveness * self.firmware.output_scale[None, :]
        )
