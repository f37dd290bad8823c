"""Simulated flights written as the station records them: one ``.tlog`` per flight.

A flight-test fleet's evening work starts from a folder of logs. ``fly_tlog`` makes one
such log with known truth: the simulated vehicle (``SimulatedVehicle``, its firmware,
NDI and multisine excitation) hovers and flies with the excitation on, and every packet
its MAVLink endpoint sends (HEARTBEAT, SYS_STATUS, HIGHRES_IMU, SERVO_OUTPUT_RAW,
ATTITUDE, the parameters and the excitation's announcements) is written with a stamp,
in the tlog format of ``gcs.logs.tlogformat``, as a station's recorder would have: the
whole parameter list first (the station asks for it when it connects), integers with
their MAVLink types, packed bytewise as the vehicle sends them. No socket carries the
packets: the endpoint's connection writes to the file (``TlogRecorder``, which
``gcs.sim.vehicles`` uses for any vehicle's flight).

``fly_linear_csv`` is the cheap kind, for tools that read many logs (``gcs fleet``,
``gcs campaign``) and their benches: the paper's linear model flown closed loop with a
rate damper, solved in closed form (vectorized, a thousand times faster than the
simulated vehicle), written as a CSV log.

A degraded motor is the firmware's fault injection (MAV_CMD_INJECT_FAILURE, "wrong"
output, scaled by FAIL_MOT_SCALE: 0.7 by default, a 30 % loss) from the first tick;
the commands in the log stay the controller's nominal ones (docs/architecture.md §5), and the
flight's truth is the vehicle's model with that motor's effectiveness scaled.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.contract import parameters as P
from gcs.contract.commands import FAILURE_TYPE_WRONG, FAILURE_UNIT_SYSTEM_MOTOR
from gcs.estimator.model import PAPER_TRUTH, ModelParams
from gcs.logs.tlogformat import encode_record
from gcs.sim.endpoint import VehicleEndpoint
from gcs.sim.vehicle import SimulatedVehicle, TickRecord

ALL_AXES = 7.0  # EXC_AXES bitmask: roll, pitch and yaw


@dataclass(frozen=True)
class LoggedFlight:
    """What ``fly_tlog`` wrote: the file, its packets, and the flight's truth."""

    path: Path
    packets: int
    truth: ModelParams
    degraded_motor: int | None
    motor_scale: float


class TlogRecorder:
    """A vehicle's MAVLink endpoint writing to a ``.tlog`` instead of a socket: every
    packet it sends, stamped ``wall_start_s`` + the vehicle's time, as a station's
    recorder writes them. ``on_tick(record)`` after each ``vehicle.step()``; close it
    (or use it as a context manager) to finish the file."""

    def __init__(self, vehicle: SimulatedVehicle, path: str | Path,
                 wall_start_s: float = 1.78e9) -> None:
        self.vehicle = vehicle
        self.path = Path(path)
        self.wall_start_s = wall_start_s
        self.packets = 0
        # the endpoint's socket is never used: its connection's writes go to the file
        self.endpoint = VehicleEndpoint(vehicle, "udpout:127.0.0.1:9")
        self._file = self.path.open("wb")
        self.endpoint.conn.write = self._write

    def _write(self, packet: bytes) -> None:
        self._file.write(encode_record(self.wall_start_s + self.vehicle.t, bytes(packet)))
        self.packets += 1

    def on_tick(self, record: TickRecord) -> None:
        self.endpoint.on_tick(record)

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
            self.endpoint.conn.close()

    def __enter__(self) -> TlogRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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
    overrides = {P.SYS_FAILURE_EN: 1.0, P.EXC_AXES: excited_axes,
                 P.FAIL_MOT_SCALE: motor_scale}
    vehicle = SimulatedVehicle(truth=truth, seed=seed, start_altitude_m=1.0,
                               param_overrides=overrides)
    with TlogRecorder(vehicle, path, wall_start_s) as recorder:
        if degraded_motor is not None:
            vehicle.firmware.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG,
                                            degraded_motor)
        result = vehicle.firmware.params.set(P.EXC_ENABLE, 1.0)
        if not result.accepted:
            raise ValueError(result.message)
        recorder.endpoint.send_parameter_list()  # what a station's PARAM_REQUEST_LIST gets
        for _ in range(int(round(duration_s / vehicle.dt))):
            recorder.on_tick(vehicle.step())
    return LoggedFlight(Path(path), recorder.packets, vehicle.true_model(), degraded_motor,
                        motor_scale)


LINEAR_DAMPER_PER_S = (8.0, 8.0, 2.0)
"""``fly_linear_csv``'s rate damper: the closed loop's added damping per axis, 1/s."""
LINEAR_EQUATION_NOISE = (0.3, 0.3, 0.02)  # rad/s^2 RMS per sample period
LINEAR_GYRO_NOISE_RAD_S = 0.002
LINEAR_GYRO_BIAS_RAD_S = (0.01, -0.008, 0.004)
LINEAR_TRIM_US = 1500.0


def fly_linear_csv(
    path: str | Path,
    *,
    seed: int = 0,
    duration_s: float = 60.0,
    degraded_motor: int | None = None,
    motor_scale: float = 0.7,
    truth: ModelParams = PAPER_TRUTH,
    rate_hz: float = 100.0,
    quiet_s: float = 8.0,
    excited_s: float = 60.0,
    amplitude_us: float = 40.0,
) -> ModelParams:
    """Fly the linear rate model (eqs. 4-6 with ``truth``) for ``duration_s`` and write
    it to ``path`` as a CSV log (``t,p,q,r,u1..u4``); returns the flight's truth.

        omega_dot = A omega + B_true (u - trim) + w,   u = trim + g(t) e(t) - K omega

    K = B^+ diag(kd) is the controller's rate damper for the *nominal* B (so B K =
    diag(kd)); B_true has ``degraded_motor``'s column scaled by ``motor_scale`` (the
    controller does not know, and the logged commands are its own). e is the orthogonal
    multisine of the vehicle (4 inputs, 0.1-1.5 Hz, T = 10 s, ``amplitude_us`` per
    motor), switched on by g for ``excited_s`` after every ``quiet_s`` of hover, so an
    estimator that looks for inputs from outside the loop finds each burst against the
    hover before it. The commands are held over each sample period (a digital
    controller's zero-order hold) and the closed loop is solved exactly over it in its
    eigenbasis (one first-order filter per mode). w is white equation noise, the gyro
    has noise and a bias.
    """
    from scipy.signal import lfilter

    from gcs.estimator.multisine import design_multisine
    from gcs.logs import build_log, write_csv_log

    if not duration_s > 0 or not rate_hz > 0:
        raise ValueError("duration_s and rate_hz must be positive")
    if degraded_motor is not None and degraded_motor not in (1, 2, 3, 4):
        raise ValueError("degraded_motor must be 1..4 or None")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    nominal = np.asarray(truth.effectiveness, dtype=float)
    actual = nominal.copy()
    if degraded_motor is not None:
        actual[:, degraded_motor - 1] *= motor_scale
    gain = nominal.T @ np.linalg.solve(nominal @ nominal.T, np.diag(LINEAR_DAMPER_PER_S))
    closed = np.diag(np.asarray(truth.damping, dtype=float)) - actual @ gain
    modes, basis = np.linalg.eig(closed)
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) * dt
    design = design_multisine(4, 10.0, 0.1, 1.5, dt, amplitude_us)
    on = (t % (quiet_s + excited_s)) >= quiet_s
    excitation = design.signals(t) * on[:, None]
    forcing = excitation @ actual.T + rng.standard_normal((n, 3)) * LINEAR_EQUATION_NOISE
    # x_{k+1} = e^{M dt} x_k + M^-1 (e^{M dt} - 1) f_k, mode by mode
    step = np.exp(modes * dt)
    gain_per_mode = (step - 1.0) / modes
    in_modes = forcing @ np.linalg.inv(basis).T
    z = np.zeros((n, 3), dtype=complex)
    for j in range(3):
        z[1:, j] = lfilter([gain_per_mode[j]], [1.0, -step[j]], in_modes[:-1, j])
    omega = (z @ basis.T).real
    commands = np.rint(LINEAR_TRIM_US + excitation - omega @ gain.T)
    gyro = (omega + LINEAR_GYRO_BIAS_RAD_S
            + LINEAR_GYRO_NOISE_RAD_S * rng.standard_normal((n, 3)))
    write_csv_log(build_log(t + dt, np.column_stack([gyro, commands]), source=str(path),
                            frame="plus"), path)
    return ModelParams(truth.damping, actual)
