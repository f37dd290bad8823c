"""The vehicle's onboard software: the code a companion computer would run.

Each control tick (100 Hz by default), in the order the paper's vehicle runs it:

    sensors -> NDI (eqs. 7-18) -> + multisine excitation -> nominal motor commands
            -> fault (one motor's output scaled by FAIL_MOT_SCALE) -> motors
    nominal commands + gyro -> (serial link) -> onboard FTR -> [FTR_ADAPT] -> NDI model

The fault acts downstream of the nominal commands, as in the paper ("cutting single
motor output command by 30 %"): telemetry and the onboard estimator see the commands
the controller asked for, the motor gets ``u0 + scale * (u - u0)`` (u0 = 1000 us, the
zero-thrust command). With thrust quadratic in the command, the vehicle re-trims
that motor higher and its effectiveness at the new trim is exactly ``scale`` times
the old one: a 30 % cut of the output is a 30 % cut of B.

Arming and modes. Armed (the default at power-up, so ``gcs sim``, ``gcs demo`` and
the scenarios fly at once), the loop above runs and the vehicle takes off to and holds
``altitude_setpoint_m``. Disarmed, the motors get the zero-thrust command (idle: no
thrust, the vehicle stays on the ground), there is no excitation and the NDI's memory
(integrals) is cleared, so arming starts it afresh. A disarm is refused in the air
unless forced (the motors stop and the vehicle falls). Modes (``VEHICLE_MODES``):
ATTITUDE holds level attitude and the altitude setpoint; LAND descends at
``land_speed_m_s`` and disarms once the vehicle has been on the ground for
``land_disarm_s``.

The firmware does not know how it is clocked: ``tick(imu)`` is called by a headless
runner (faster than real time) or by a real-time loop alike. The NDI's gains come
from the parameter store (``NDI_K*``), its hover trim and altitude loop from the
``NdiGains`` it was built with.

Adaptation gate. With ``FTR_ADAPT = 1`` an axis's estimates replace the NDI's model
only when the estimator trusts the fit (status ok, which includes the check against
the firmware's own excitation: never a fit the feedback biased; or restarting after a
change, on the isolation fit, see ``ADAPTABLE``), every motor term of that axis is
tight (2 sigma under ``adapt_rel_bound`` of its value) and the resulting model passes
``check_model``: an estimate restarting after a fault is adopted as soon as it is
good, never before, and never one motor of an axis without the others.

A looser bound (``adapt_reject_bound``) applies when the data reject the model being
flown: some motor term of the axis lies more than 3 sigma from what the NDI uses. An
over-gained NDI ringing in a limit cycle (the learning flight) gives the estimator
its hardest data, with honest bounds of 10-20 % for seconds; a 15 %-good model is
then far better than a 50 %-wrong one, and adopting it ends the ringing and with it
the bad data (measured in the ringing learning flight: adoption 0.5-8 s later
without this rule).
"""

from __future__ import annotations

import dataclasses
import heapq
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from gcs.contract import parameters as P
from gcs.contract.commands import (
    ARM_DISARM_FORCE,
    FAILURE_TYPE_OFF,
    FAILURE_TYPE_OK,
    FAILURE_TYPE_WRONG,
    FAILURE_UNIT_SYSTEM_MOTOR,
    MavResult,
)
from gcs.contract.dialect import MODE_ATTITUDE, MODE_LAND, VEHICLE_MODES
from gcs.contract.excitation import (
    VEHICLE_ACTUATOR,
    estimator_config,
    excitation_amplitudes_us,
    excitation_design,
    excitation_on,
)
from gcs.controller.frames import geometry
from gcs.controller.mixer import check_model
from gcs.controller.ndi import NdiController, NdiGains, NdiOutput, Setpoint
from gcs.estimator.actuator import Actuator
from gcs.estimator.change import ChangeDetectingEstimator, ChangeDetectorConfig, ChangeEvent
from gcs.estimator.ftr import FtrConfig, load_live_kernels
from gcs.estimator.model import (
    AxisEstimate,
    ModelParams,
    RegressionModel,
    model_for,
)
from gcs.estimator.multisine import MultisineDesign
from gcs.sim.inputs import (
    INPUT_AXES,
    MIXER_FULL_SCALE_US,
    MIXER_THRUST_FULL_SCALE_US,
    InputPlayer,
    TestInput,
)
from gcs.sim.params import ParameterStore
from gcs.sim.plant import ImuReading

ADAPTABLE = ("ok", "restarting", "feedback_dominated")
"""Statuses whose estimates the adaptation gate considers (never one not excited: a
fit of the controller's answer to turbulence is biased whatever its bounds say). A
restarting axis's isolated term (the trim step after a change, with its honest
bound) is what recovers the vehicle from a motor fault fastest; and an over-gained
NDI ringing in a limit cycle is feedback the excitation check cannot tell from the
turbulence's, while its fit is good (the actuator model makes the ringing satisfy the
regression) and adopting it is what ends the ringing. The operator's verdict
(``gcs.estimator.verdict``) waits for both; the vehicle's tightness gate does not."""

# The NDI gains the parameters set, and the NdiGains fields they set.
GAIN_PARAMS = (P.KP_RP, P.KD_RP, P.KP_Y, P.KD_Y, P.KI_RP, P.KI_Y)
GAIN_FIELDS = ("kp_rp", "kd_rp", "kp_yaw", "kd_yaw", "ki_rp", "ki_yaw")


@dataclass(frozen=True)
class SerialLinkConfig:
    """The link between flight controller and companion computer (the paper's serial
    line lost packets and added a ~1 s buffer delay). Zero delay and no drops: ideal."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    drop_probability: float = 0.0

    def __post_init__(self) -> None:
        if self.delay_s < 0 or self.jitter_s < 0 or not 0 <= self.drop_probability < 1:
            raise ValueError("serial link: delay, jitter >= 0 and drop probability in [0, 1)")


class SerialLink:
    """Delivers (t, payload) after delay + jitter, drops some; keeps order of delivery
    by arrival time (a late packet may overtake an earlier one, as on a real link)."""

    def __init__(self, config: SerialLinkConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._queue: list[tuple[float, int, object]] = []
        self._seq = 0
        self.dropped = 0

    def send(self, t: float, payload: object) -> None:
        c = self.config
        if c.drop_probability and self._rng.uniform() < c.drop_probability:
            self.dropped += 1
            return
        arrival = t + c.delay_s + (self._rng.uniform(0, c.jitter_s) if c.jitter_s else 0.0)
        heapq.heappush(self._queue, (arrival, self._seq, payload))
        self._seq += 1

    def receive(self, t: float) -> list[object]:
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        return out


class LowPass2:
    """Second-order Butterworth low-pass (bilinear transform, pre-warped), per axis."""

    def __init__(self, cutoff_hz: float, sample_rate_hz: float) -> None:
        if not 0 < cutoff_hz < 0.5 * sample_rate_hz:
            raise ValueError("gyro filter cutoff must be between 0 and Nyquist")
        k = np.tan(np.pi * cutoff_hz / sample_rate_hz)
        norm = 1.0 / (1.0 + np.sqrt(2.0) * k + k * k)
        self.b = np.array([k * k, 2 * k * k, k * k]) * norm
        self.a = np.array([2.0 * (k * k - 1.0), 1.0 - np.sqrt(2.0) * k + k * k]) * norm
        self._x = self._y = None

    def update(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            return x  # the NDI flags it; the filter state stays clean
        if self._x is None:
            self._x = [x.copy(), x.copy()]
            self._y = [x.copy(), x.copy()]
        y = (self.b[0] * x + self.b[1] * self._x[0] + self.b[2] * self._x[1]
             - self.a[0] * self._y[0] - self.a[1] * self._y[1])
        self._x = [x.copy(), self._x[0]]
        self._y = [y, self._y[0]]
        return y


@dataclass(frozen=True)
class FirmwareConfig:
    """Onboard settings that are not MAVLink parameters.

    control_rate_hz:  control loop and telemetry rate. The loop is a one-tick pipeline
                      (each tick writes the command the previous one computed), as a
                      flight controller's is; with the gyro filter and the motor lag
                      that is the latency the NDI's gains must respect.
    gyro_lpf_hz:      second-order Butterworth on the gyro for the controller (the
                      estimator and telemetry get the raw gyro); 20 Hz, ArduCopter's
                      default gyro filter.
    sensor_delay_ticks: ticks from a sensor sample to the controller using it (the
                      attitude filter's pipeline). With the output pipeline, the
                      filter and the 30 ms motors the rate loop has a gain margin of
                      about 1.9: an NDI whose B is half the truth doubles the loop gain
                      and rings in a limit cycle (~3.7 Hz) as the paper's vehicle did
                      in its learning flight; the estimator is not affected (it sees
                      the raw gyro at its own time stamp).
    publish_rate_hz:  onboard estimates per second (the paper: 50 Hz).
    actuator:         the actuator the onboard estimator compensates (zero-order hold
                      of the command = half a tick; motor time constant).
    adapt_rel_bound:  FTR_ADAPT adopts a motor term only when 2 sigma < this x |value|,
    adapt_reject_bound: or < this x |value| when the flown model is rejected (above).
    adapt_damping_bound: ... and a damping term only when 2 sigma < this (1/s).
    altitude_setpoint_m: the altitude ATTITUDE mode holds (takes off to), m.
    armed:            armed at power-up (True: flies at once, as the scenarios need).
    land_speed_m_s / land_disarm_s: LAND's descent rate, and how long it waits on the
                      ground before it disarms.
    landed_altitude_m: below this altitude the vehicle is on the ground (disarm allowed).
    test_input:       a pilot's sweeps or doublets, or the autopilot's SYSTEMID chirp
                      (``gcs.sim.inputs``), flown through the NDI's setpoints (or its
                      mixer; heave through the collective the altitude hold computes,
                      or the mixer's thrust) in ATTITUDE mode, from ``test_input_lead_s``
                      after the vehicle first reaches its hover altitude; None: the
                      setpoints are the hover's alone.
    test_input_repeat: fly the test input again (a new realisation) after each flight of
                      it; False: once.
    """

    frame: str = "plus"
    control_rate_hz: float = 100.0
    gyro_lpf_hz: float = 20.0
    sensor_delay_ticks: int = 1
    publish_rate_hz: float = 50.0
    actuator: Actuator = VEHICLE_ACTUATOR
    adapt_rel_bound: float = 0.1
    adapt_reject_bound: float = 0.3
    adapt_damping_bound: float = 0.3
    estimated_axes: tuple[str, ...] = ("roll", "pitch", "yaw")
    serial: SerialLinkConfig = field(default_factory=SerialLinkConfig)
    detector: ChangeDetectorConfig = field(default_factory=ChangeDetectorConfig)
    altitude_setpoint_m: float = 1.0
    armed: bool = True
    land_speed_m_s: float = 0.5
    land_disarm_s: float = 1.0
    landed_altitude_m: float = 0.05
    test_input: TestInput | None = None
    test_input_lead_s: float = 3.0
    test_input_repeat: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.sensor_delay_ticks, int) and self.sensor_delay_ticks >= 0):
            raise ValueError("sensor_delay_ticks must be a whole number of ticks >= 0")
        if not (self.land_speed_m_s > 0 and self.land_disarm_s >= 0
                and self.landed_altitude_m > 0):
            raise ValueError("land_speed_m_s and landed_altitude_m must be positive, "
                             "land_disarm_s >= 0")
        if not self.test_input_lead_s >= 0:
            raise ValueError("test_input_lead_s must be >= 0")


@dataclass(frozen=True)
class TickOutput:
    """What one tick produced.

    motor_us:       (4,) nominal commands (NDI + excitation), as telemetry reports them.
    applied_us:     (4,) what the motors get (after an injected fault).
    output_scale:   (4,) each motor's output scale (1 healthy; FAIL_MOT_SCALE when cut).
    ndi:            the controller's output (before excitation).
    excitation_us:  (4,) the multisine added this tick.
    test_input:     (4,) the test input's signal per input axis this tick (roll, pitch,
                    yaw, heave: ``gcs.sim.inputs.INPUT_AXES``; rad, rad/s, us of
                    collective or a mixer fraction, by its injection), zeros without one.
    """

    t: float
    motor_us: np.ndarray
    applied_us: np.ndarray
    output_scale: np.ndarray
    ndi: NdiOutput
    excitation_us: np.ndarray
    gyro_rad_s: np.ndarray
    attitude_rad: np.ndarray
    test_input: np.ndarray = field(default_factory=lambda: np.zeros(len(INPUT_AXES)))


class Firmware:
    """NDI + excitation + fault injection + parameters + onboard FTR."""

    def __init__(
        self,
        initial_model: ModelParams,
        config: FirmwareConfig | None = None,
        gains: NdiGains | None = None,
        param_overrides: dict[str, float] | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config or FirmwareConfig()
        load_live_kernels()  # now, not in the control loop when estimation starts
        self.model: RegressionModel = model_for(self.config.frame)
        self.geometry = geometry(self.config.frame)
        self._rng = rng or np.random.default_rng(0)
        base_gains = gains or NdiGains()
        self.params = ParameterStore(
            self.model,
            initial_model,
            commit_check=lambda m: check_model(m, self.config.frame),
            overrides=param_overrides,
        )
        self.ndi = NdiController(initial_model, self.config.frame, base_gains)
        self._gains_key: tuple[float, ...] | None = None  # applied on the first tick
        self._applied_version = -1  # the parameters' version the loop last applied
        # (the parameters' version, excitation on, its amplitudes per motor): per change
        self._excitation_settings: tuple[int, bool, np.ndarray | None] | None = None
        self._commits_seen = 0
        self._output_scale = np.ones(4)
        self._pending: np.ndarray | None = None
        self._pending_excitation: np.ndarray | None = None
        self._gyro_filter = LowPass2(self.config.gyro_lpf_hz, self.config.control_rate_hz)
        # (attitude, filtered gyro) of the last ticks; the controller uses the oldest
        self._sensed: deque[tuple[np.ndarray, np.ndarray]] = deque(
            maxlen=self.config.sensor_delay_ticks + 1)
        self._excitation_start: float | None = None
        self._design_key: tuple | None = None
        self._design: MultisineDesign | None = None
        self._yaw_hold: float | None = None
        self._estimation_on = False
        self._estimator: ChangeDetectingEstimator | None = None
        # what the onboard estimator was built from: the forgetting factor and the
        # excitation's harmonics (its bins); either changing builds it afresh
        self._estimator_key: tuple[float, ...] | None = None
        self._link = SerialLink(self.config.serial, self._rng)
        self._ticks = 0
        self._publish_every = max(1, round(self.config.control_rate_hz
                                           / self.config.publish_rate_hz))
        self.estimates: list[AxisEstimate] = []
        self._past_events: list[ChangeEvent] = []
        self.adoptions = 0
        self.t = 0.0
        self.armed = bool(self.config.armed)
        self.mode = MODE_ATTITUDE
        self._altitude_m = 0.0  # the last sensed altitude (is it on the ground?)
        self._land_setpoint_m: float | None = None
        self._landed_since: float | None = None
        # the test input: its own random stream (spawning draws nothing from the serial
        # link's), started once the vehicle reaches its hover altitude
        self.test_input: InputPlayer | None = None
        if self.config.test_input is not None:
            self.test_input = InputPlayer(self.config.test_input, self._rng.spawn(1)[0],
                                          repeat=self.config.test_input_repeat)
        self._hover_reached_t: float | None = None
        self._mixer_directions = self._unit_rows(self.geometry.torque_directions())

    # -- operator-facing actions (the MAVLink endpoint maps commands to these) --------
    def inject_failure(self, unit: int, failure_type: int, motor: int) -> int:
        """MAV_CMD_INJECT_FAILURE: returns a MAV_RESULT."""
        if unit != FAILURE_UNIT_SYSTEM_MOTOR:
            return MavResult.UNSUPPORTED
        if self.params.get(P.SYS_FAILURE_EN) != 1.0:
            return MavResult.DENIED
        if motor not in range(0, 5):
            return MavResult.FAILED
        scale = {
            FAILURE_TYPE_OK: 1.0,
            FAILURE_TYPE_WRONG: self.params.get(P.FAIL_MOT_SCALE),
            FAILURE_TYPE_OFF: 0.0,
        }.get(failure_type)
        if scale is None:
            return MavResult.UNSUPPORTED
        motors = range(4) if motor == 0 else [motor - 1]
        for m in motors:
            self._output_scale[m] = scale
        return MavResult.ACCEPTED

    @property
    def landed(self) -> bool:
        """On the ground (below ``landed_altitude_m``), as the firmware last sensed it."""
        return self._altitude_m < self.config.landed_altitude_m

    def arm(self, arm: bool, force: float = 0.0) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM: returns a MAV_RESULT. Arming an armed vehicle
        (or disarming a disarmed one) is accepted and changes nothing; a disarm in the
        air is DENIED unless ``force`` is ARM_DISARM_FORCE (then the motors stop)."""
        if arm:
            if not self.armed:
                self.armed = True
                self.ndi.reset()
                self._yaw_hold = None  # hold the heading it has now
                self._landed_since = None
            return MavResult.ACCEPTED
        if self.armed and not self.landed and force != ARM_DISARM_FORCE:
            return MavResult.DENIED
        self.armed = False
        return MavResult.ACCEPTED

    def set_mode(self, custom_mode: int) -> int:
        """MAV_CMD_DO_SET_MODE / SET_MODE: ACCEPTED for a mode of ``VEHICLE_MODES``
        (again: no change), DENIED for another."""
        if custom_mode not in VEHICLE_MODES:
            return MavResult.DENIED
        if custom_mode != self.mode:
            self.mode = custom_mode
            self._land_setpoint_m = None
            self._landed_since = None
        return MavResult.ACCEPTED

    def start_estimation(self) -> None:
        """Start (or restart) the onboard FTR from now."""
        self._estimator = self._new_estimator()
        self._estimation_on = True

    @property
    def events(self) -> list[ChangeEvent]:
        """Change events of this flight, oldest first (each refined as its motor
        isolation gathers evidence)."""
        return self._past_events + (self._estimator.events if self._estimator else [])

    def stop_estimation(self) -> None:
        self._estimation_on = False

    @property
    def output_scale(self) -> np.ndarray:
        return self._output_scale.copy()

    @property
    def excitation_design(self) -> MultisineDesign:
        self._refresh_design()
        assert self._design is not None
        return self._design

    @property
    def excitation_reference_t(self) -> float | None:
        """While the excitation runs: the time at which the multisine's phase zero is in
        the reported motor commands (telemetry reports a tick's commands one tick after
        they were computed); None while it is off. The station rebuilds the excitation
        from this and the EXC_* parameters (``gcs.contract.excitation``)."""
        if self._excitation_start is None:
            return None
        return self._excitation_start + 1.0 / self.config.control_rate_hz

    def excitation_amplitudes_us(self) -> np.ndarray:
        """(4,) multisine amplitude per motor from EXC_AXES, EXC_AMP_RP, EXC_AMP_Y."""
        return excitation_amplitudes_us(self.params.snapshot(),
                                        self.geometry.torque_directions())

    def estimator_config(self) -> FtrConfig:
        """The onboard FTR settings: the excitation's harmonics as bins
        (docs/architecture.md §3)."""
        return estimator_config(self.params.snapshot(), self.config.actuator,
                                self.config.control_rate_hz)

    # -- the loop -------------------------------------------------------------------
    def tick(self, imu: ImuReading) -> TickOutput:
        t = imu.t_s
        self.t = t
        self._apply_parameters()
        attitude = np.array([imu.roll_rad, imu.pitch_rad, imu.yaw_rad])
        if np.isfinite(imu.altitude_m):
            self._altitude_m = float(imu.altitude_m)
        if self._yaw_hold is None and np.isfinite(imu.yaw_rad):
            self._yaw_hold = float(imu.yaw_rad)
        offsets = self._test_input_offsets(t)
        if offsets is None:
            setpoint = Setpoint(
                attitude_rad=[0.0, 0.0, self._yaw_hold or 0.0],
                altitude_m=self._altitude_setpoint(t),
            )
        else:
            setpoint = Setpoint(  # a pilot's throttle on heave: on the collective
                attitude_rad=offsets.attitude_rad + [0.0, 0.0, self._yaw_hold or 0.0],
                rates_rad_s=offsets.rates_rad_s,
                altitude_m=self._altitude_setpoint(t),
                collective_us=offsets.collective_us,
            )
        self._sensed.append((attitude, self._gyro_filter.update(imu.gyro_rad_s)))
        sensed_attitude, sensed_gyro = self._sensed[0]
        out = self.ndi.update(
            t, sensed_attitude, sensed_gyro, setpoint,
            z_ned_m=-imu.altitude_m, vz_ned_m_s=-imu.vertical_speed_m_s,
        )
        limits = self.ndi.gains.limits
        if self.armed:
            excitation = self._excitation(t)
            commands = out.motor_us + excitation
            if offsets is not None and np.any(offsets.mixer):
                commands = commands + MIXER_FULL_SCALE_US * (offsets.mixer
                                                             @ self._mixer_directions)
            if offsets is not None and offsets.mixer_thrust:  # SYSTEMID 13: every motor
                commands = commands + MIXER_THRUST_FULL_SCALE_US * offsets.mixer_thrust
            computed = np.clip(commands, limits.min_us, limits.max_us)
        else:  # idle: no thrust, no excitation, and no memory for the NDI to wake with
            self.ndi.reset()
            self._excitation_start = None
            excitation = np.zeros(4)
            computed = np.full(4, self.ndi.gains.zero_thrust_us)
        # One-tick pipeline: this tick writes what the last tick computed. Telemetry and
        # the estimator report what is written, when it is written.
        motors = self._pending if self._pending is not None else computed
        # the excitation in what is written now: the one computed with it, a tick ago
        reference = self._pending_excitation if self._pending is not None else (
            excitation if self._excitation_start is not None else None)
        self._pending = computed
        self._pending_excitation = excitation if self._excitation_start is not None else None

        if self._estimation_on:
            sample = np.concatenate([imu.gyro_rad_s, motors])
            self._link.send(t, (t, sample, reference))
            assert self._estimator is not None
            for ts, s, ref in self._link.receive(t):
                self._estimator.update(ts, s, ref)
            self._ticks += 1
            if self._ticks % self._publish_every == 0:
                self.estimates = self._estimator.estimates()
                if self.params.get(P.FTR_ADAPT) == 1.0:
                    self._adapt(self.estimates)
        scale = self._output_scale
        applied = limits.min_us + scale * (motors - limits.min_us)
        return TickOutput(t, motors, applied, scale.copy(), out, excitation,
                          np.asarray(imu.gyro_rad_s, dtype=float).copy(), attitude,
                          offsets.signal if offsets is not None
                          else np.zeros(len(INPUT_AXES)))

    # -- internals ------------------------------------------------------------------
    @staticmethod
    def _unit_rows(directions: np.ndarray) -> np.ndarray:
        """(3, 4) torque directions scaled so each axis's largest entry is 1: a mixer
        input of 1 moves that axis's busiest motor by ``MIXER_FULL_SCALE_US``."""
        return directions / np.max(np.abs(directions), axis=1, keepdims=True)

    def _test_input_offsets(self, t: float):
        """The test input's setpoint offsets this tick (None: none flying). It starts
        ``test_input_lead_s`` after the vehicle first comes within 10 % of its hover
        altitude in ATTITUDE mode, flies only there, armed, and starts afresh after a
        disarm."""
        player = self.test_input
        if player is None:
            return None
        if not self.armed or self.mode != MODE_ATTITUDE:
            player.reset()
            if not self.armed:
                self._hover_reached_t = None
                player.programs.clear()
            return None
        if not player.started:
            if self._hover_reached_t is None:
                if self._altitude_m >= 0.9 * self.config.altitude_setpoint_m:
                    self._hover_reached_t = t
                return None
            if t - self._hover_reached_t < self.config.test_input_lead_s - 1e-9:
                return None
            player.start(t)
        return player.offsets(t)

    def _altitude_setpoint(self, t: float) -> float:
        """ATTITUDE: the configured altitude. LAND: a setpoint descending from where
        the vehicle is at ``land_speed_m_s`` (to below the ground, so it settles on
        it), and a disarm after ``land_disarm_s`` on the ground."""
        if self.mode != MODE_LAND:
            return self.config.altitude_setpoint_m
        dt = 1.0 / self.config.control_rate_hz
        start = self._altitude_m if self._land_setpoint_m is None else self._land_setpoint_m
        self._land_setpoint_m = max(start - self.config.land_speed_m_s * dt, -0.5)
        if self.armed and self.landed:
            if self._landed_since is None:
                self._landed_since = t
            elif t - self._landed_since >= self.config.land_disarm_s - 1e-9:
                self.armed = False
        else:
            self._landed_since = None
        return self._land_setpoint_m

    def _new_estimator(self) -> ChangeDetectingEstimator:
        losses = None
        if self._estimator is not None:
            self._past_events += self._estimator.events
            losses = self._estimator.motor_losses()  # a motor down stays known to be
        self._estimator_key = self._estimator_settings()
        return ChangeDetectingEstimator(
            self.model.select(self.config.estimated_axes),
            self.estimator_config(),
            self.config.detector,
            prior=self.ndi.params,
            check_excitation=True,  # it knows its own excitation exactly
            losses=losses,
        )

    def _gain_values(self) -> tuple[float, ...]:
        return tuple(self.params.get(n) for n in GAIN_PARAMS)

    def _apply_parameters(self) -> None:
        version = self.params.version
        if version == self._applied_version:
            return  # nothing changed since the last tick
        self._applied_version = version
        gains = self._gain_values()
        if gains != self._gains_key:
            self._gains_key = gains
            self.ndi.set_gains(
                dataclasses.replace(self.ndi.gains, **dict(zip(GAIN_FIELDS, gains, strict=True)))
            )
        # The store's own count, not the NDI_COMMIT read-back: a refused commit reads
        # -1 and must leave the NDI alone (not re-apply the last committed model over
        # one that FTR_ADAPT adopted since).
        commits = self.params.commits
        if commits != self._commits_seen:
            self._commits_seen = commits
            self.ndi.adopt_model(self.params.committed_model)
        if (
            self._estimation_on
            and self._estimator_key is not None
            and self._estimator_settings() != self._estimator_key
        ):
            self._estimator = self._new_estimator()

    def _estimator_settings(self) -> tuple[float, ...]:
        return tuple(self.params.get(n) for n in P.ESTIMATOR_PARAMETERS)

    def _refresh_design(self) -> None:
        key = tuple(self.params.get(n) for n in P.EXCITATION_SHAPE)
        if key != self._design_key:
            self._design_key = key
            self._design = excitation_design(self.params.snapshot(),
                                             self.config.control_rate_hz)

    def _excitation(self, t: float) -> np.ndarray:
        version = self.params.version
        if self._excitation_settings is None or self._excitation_settings[0] != version:
            on = excitation_on(self.params.snapshot())
            if on:
                self._refresh_design()
            self._excitation_settings = (version, on,
                                         self.excitation_amplitudes_us() if on else None)
        _, on, amplitudes = self._excitation_settings
        if not on:
            self._excitation_start = None
            return np.zeros(4)
        assert self._design is not None
        if self._excitation_start is None:
            self._excitation_start = t  # the design starts and ends near zero
        return self._design.at(t - self._excitation_start, amplitudes)

    def _adapt(self, estimates: list[AxisEstimate]) -> None:
        """Adopt an axis's motor terms together, only when all of them are tight (a
        half-adopted axis would mix a new motor with an old one); with them, its
        damping term if that is tight in absolute terms."""
        values: dict[str, float] = {}
        for est in estimates:
            if est.status not in ADAPTABLE:
                continue
            motors, damping = {}, {}
            rejected = False
            damping_terms = self.model.axis(est.axis).damping_parameters
            for name, value, sigma in zip(est.parameters, est.values, est.sigmas, strict=True):
                if name in damping_terms:
                    if 2 * sigma < self.config.adapt_damping_bound:
                        damping[name] = float(value)
                    continue
                motors[name] = (float(value), 2 * sigma / abs(value))
                flown = self.ndi.params.value(self.model, name)
                rejected |= abs(value - flown) > 3 * sigma
            bound = (self.config.adapt_reject_bound if rejected
                     else self.config.adapt_rel_bound)
            if motors and all(rel < bound for _, rel in motors.values()):
                values.update({n: v for n, (v, _) in motors.items()})
                values.update(damping)
        if not values:
            return
        candidate = self.ndi.params.with_values(self.model, values)
        if self.ndi.adopt_model(candidate):
            self.adoptions += 1
            self.params.reflect_model(candidate)
