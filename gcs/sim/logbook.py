"""Simulated flights written as the station records them: one ``.tlog`` per flight.

A flight-test fleet's evening work starts from a folder of logs. ``fly_tlog`` makes one
such log with known truth: the simulated vehicle (``SimulatedVehicle``, its firmware,
NDI and multisine excitation) hovers and flies with the excitation on, and every packet
its MAVLink endpoint sends (HEARTBEAT, SYS_STATUS, HIGHRES_IMU, SERVO_OUTPUT_RAW,
ATTITUDE, the parameters and the excitation's announcements) is written with a stamp,
in the tlog format of ``gcs.logs.tlogformat``, as a station's recorder would have: the
whole parameter list first (the station asks for it when it connects), integers with
their MAVLink types, packed bytewise as the vehicle sends them. No socket carries the
packets: the endpoint's connection writes to the file.

A degraded motor is the firmware's fault injection (MAV_CMD_INJECT_FAILURE, "wrong"
output, scaled by FAIL_MOT_SCALE: 0.7 by default, a 30 % loss) from the first tick;
the commands in the log stay the controller's nominal ones (docs/architecture.md §5), and the
flight's truth is the vehicle's model with that motor's effectiveness scaled.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gcs.contract import parameters as P
from gcs.contract.commands import FAILURE_TYPE_WRONG, FAILURE_UNIT_SYSTEM_MOTOR
from gcs.estimator.model import PAPER_TRUTH, ModelParams
from gcs.logs.tlogformat import encode_record
from gcs.sim.endpoint import VehicleEndpoint
from gcs.sim.vehicle import SimulatedVehicle

ALL_AXES = 7.0  # EXC_AXES bitmask: roll, pitch and yaw


@dataclass(frozen=True)
class LoggedFlight:
    """What ``fly_tlog`` wrote: the file, its packets, and the flight's truth."""

    path: Path
    packets: int
    truth: ModelParams
    degraded_motor: int | None
    motor_scale: float


class _FileLink:
    """Stands in for the endpoint connection's ``write``: each packet as a tlog record,
    stamped ``wall_start_s`` + the vehicle's time."""

    def __init__(self, file, vehicle: SimulatedVehicle, wall_start_s: float) -> None:
        self.file = file
        self.vehicle = vehicle
        self.wall_start_s = wall_start_s
        self.packets = 0

    def write(self, packet: bytes) -> None:
        self.file.write(encode_record(self.wall_start_s + self.vehicle.t, bytes(packet)))
        self.packets += 1


def fly_tlog(
    path: str | Path,
    *,
    seed: int = 0,
    duration_s: float = 30.0,
    wall_start_s: float = 1.78e9,
    degraded_motor: int | None = None,
    motor_scale: float = 0.7,
    truth: ModelParams = PAPER_TRUTH,
    excited_axes: float = ALL_AXES,
) -> LoggedFlight:
    """Fly ``duration_s`` of excited hover and write it to ``path`` (a ``.tlog``).

    seed:           the flight's noise, turbulence and sensor errors.
    wall_start_s:   the station's clock at the first packet, s since the Unix epoch (the
                    log's date).
    degraded_motor: 1..4 to fly with that motor's output scaled by ``motor_scale``
                    (docs/architecture.md §5's fault injection), None for a healthy vehicle.
    truth:          the vehicle's linearized model before any degradation.
    """
    if not duration_s > 0:
        raise ValueError("duration_s must be positive")
    if degraded_motor is not None and degraded_motor not in (1, 2, 3, 4):
        raise ValueError("degraded_motor must be 1..4 or None")
    path = Path(path)
    overrides = {P.SYS_FAILURE_EN: 1.0, P.EXC_AXES: excited_axes,
                 P.FAIL_MOT_SCALE: motor_scale}
    vehicle = SimulatedVehicle(truth=truth, seed=seed, start_altitude_m=1.0,
                               param_overrides=overrides)
    # the endpoint's socket is never used: its connection's writes go to the file
    endpoint = VehicleEndpoint(vehicle, "udpout:127.0.0.1:9")
    with path.open("wb") as file:
        link = _FileLink(file, vehicle, wall_start_s)
        endpoint.conn.write = link.write
        try:
            if degraded_motor is not None:
                vehicle.firmware.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG,
                                                degraded_motor)
            result = vehicle.firmware.params.set(P.EXC_ENABLE, 1.0)
            if not result.accepted:
                raise ValueError(result.message)
            endpoint.send_parameter_list()  # what a station's PARAM_REQUEST_LIST gets
            for _ in range(int(round(duration_s / vehicle.dt))):
                endpoint.on_tick(vehicle.step())
        finally:
            endpoint.conn.close()
    return LoggedFlight(path, link.packets, vehicle.true_model(), degraded_motor, motor_scale)
