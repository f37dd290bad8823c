"""Simulated vehicles that are not the paper's: another actuator, loop rate, effectiveness
and excitation, flown live (``gcs sim``) or headless into a log with its truth beside it.

A real vehicle's motors have a lag and a delay nobody measured (first-order 20-100 ms,
0-20 ms), its autopilot runs its fast loop, streams and logs at 50 Hz to 1 kHz, and it
is excited by a pilot's sweeps and doublets or its autopilot's own chirp through the
feedback loop (docs/architecture.md §3b). ``VehicleDescription`` says all of that for
one simulated vehicle:

- the actuator: the plant's motor time constant and pure delay (``gcs.sim.plant``).
  They are the vehicle's truth, not the estimator's to be told: the vehicle's own
  onboard software keeps its *configured* values (``onboard_motor_lag_s``, 30 ms, and
  the half tick of its zero-order hold), as a real autopilot does;
- the rate: the control loop, IMU, telemetry and log rate (``rate_hz``), 50-1000 Hz;
- the effectiveness B and damping A (eqs. 4-6) of a plus or X frame, from which the
  airframe is built (``gcs.sim.airframe``): ``scaled`` scales B per axis and per motor;
- the excitation (``EXCITATION_KINDS``): our multisine on the motor commands, a pilot's
  sweeps or doublets or the SYSTEMID chirp through the setpoints (``gcs.sim.inputs``),
  heave (the throttle, all four motors together) among their axes or not, or none (a
  hover held by feedback);
- the NDI's gains: a vehicle whose motors are slower than the paper's is tuned by its
  team for them (``tuned_gains``: a rate loop with 40 deg phase and 8 dB gain margin);
  the paper's vehicle keeps the contract's defaults.

``VehicleDescription()`` is the paper's vehicle exactly (``build`` gives the same
vehicle as ``SimulatedVehicle()``). ``draw_unknown_vehicle(rng)`` draws one over the
ranges of ``UnknownVehicleRanges`` (the bench's 20 or more vehicles); ``fly_vehicle``
flies one headless, in simulated time, and writes ``flight.csv`` (``t,p,q,r,u1..u4``),
``flight.tlog`` (what its MAVLink endpoint streams, as a station records it) and
``truth.json`` (B, A, lag, delay, rate, the excitation flown, the gains) beside them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from gcs.contract import parameters as P
from gcs.contract.excitation import VEHICLE_ACTUATOR
from gcs.controller.frames import geometry
from gcs.estimator.actuator import Actuator
from gcs.estimator.model import AXES, FRAMES, PAPER_TRUTH, ModelParams, model_for
from gcs.sim.airframe import VehicleConfig
from gcs.sim.firmware import FirmwareConfig
from gcs.sim.inputs import (
    INPUT_AXES,
    MIXER_THRUST_FULL_SCALE_US,
    Doublets,
    PilotSweep,
    SystemIdChirp,
)
from gcs.sim.vehicle import SimulatedVehicle

RATE_RANGE_HZ = (50.0, 1000.0)
"""Control, IMU, telemetry and log rates a description accepts."""
PAPER_GYRO_NOISE_STD_RAD_S = 0.01
"""The paper vehicle's gyro noise per reading at its 100 Hz; at another rate the same
noise density gives ``0.01 sqrt(rate / 100)`` per reading."""


@dataclass(frozen=True)
class Multisine:
    """Our orthogonal multisine on the motor commands (``gcs.sim.firmware``), on from
    the start with these EXC_* settings (the operator may switch it, as ever)."""

    axes_mask: int = 3
    amplitude_rp_us: float = 40.0
    amplitude_yaw_us: float = 60.0

    kind = "multisine"

    def parameters(self) -> dict[str, float]:
        return {P.EXC_ENABLE: 1.0, P.EXC_AXES: float(self.axes_mask),
                P.EXC_AMP_RP: self.amplitude_rp_us, P.EXC_AMP_Y: self.amplitude_yaw_us}


@dataclass(frozen=True)
class Hover:
    """No excitation: a hover held by feedback against turbulence and noise (the
    multisine stays available to the operator, off)."""

    kind = "none"

    def parameters(self) -> dict[str, float]:
        return {}


Excitation = Multisine | Hover | PilotSweep | Doublets | SystemIdChirp
EXCITATION_KINDS = ("multisine", "sweep", "doublet", "chirp", "none")


def default_excitation(kind: str) -> Excitation:
    """The excitation ``kind`` (``EXCITATION_KINDS``) with its default settings."""
    kinds = {"multisine": Multisine, "sweep": PilotSweep, "doublet": Doublets,
             "chirp": SystemIdChirp, "none": Hover}
    if kind not in kinds:
        raise ValueError(f"excitation must be one of {EXCITATION_KINDS}, got {kind!r}")
    return kinds[kind]()


X_FRAME_TRUTH = ModelParams(
    damping=PAPER_TRUTH.damping,
    effectiveness=np.vstack([geometry("x").torque_directions()[0] * 0.09,
                             geometry("x").torque_directions()[1] * 0.085,
                             geometry("x").torque_directions()[2] * 0.0012]),
)
"""An X frame of the paper vehicle's size (ArduCopter's numbering): every motor in
every axis, |B| 0.09 roll, 0.085 pitch (per unit lever), 0.0012 yaw."""


def base_truth(frame: str) -> ModelParams:
    """The paper's model for the plus frame, ``X_FRAME_TRUTH`` for the X."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    return PAPER_TRUTH if frame == "plus" else X_FRAME_TRUTH


# -- the rate loop's margins and a tune for them -------------------------------------


def rate_loop_margins(kp: float, kd: float, ki: float, motor_lag_s: float,
                      motor_delay_s: float, rate_hz: float, gyro_lpf_hz: float = 20.0,
                      sensor_delay_ticks: int = 1) -> tuple[float, float, float]:
    """(phase margin deg, gain margin, crossover rad/s) of the roll/pitch loop.

    Broken at the NDI's virtual input, with the model exact (eqs. 7-10: the plant is
    ``1 / s^2`` from v to the attitude), the loop is

        L(s) = (Kd s F(s) + Kp + Ki / s) exp(-s T) / ((1 + s tau) s^2)

    with F the gyro's second-order Butterworth, tau the motor lag and
    ``T = delay + (1.5 + sensor_delay_ticks) / rate`` (the one-tick output pipeline, the
    zero-order hold's half tick and the sensed state's pipeline). Continuous, so a
    little optimistic at low loop rates (the paper's 100 Hz vehicle: 20 deg and 1.7 here,
    about 1.9 for its gain margin from the sampled loop).
    """
    w = np.logspace(-1.0, math.log10(math.pi * rate_hz), 4000)
    s = 1j * w
    wc = 2.0 * math.pi * gyro_lpf_hz
    filt = wc * wc / (s * s + math.sqrt(2.0) * wc * s + wc * wc)
    delay = motor_delay_s + (1.5 + sensor_delay_ticks) / rate_hz
    loop = (kd * s * filt + kp + ki / s) * np.exp(-s * delay) / ((1.0 + s * motor_lag_s)
                                                                 * s * s)
    mag = np.abs(loop)
    down = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if down.size == 0:
        return 0.0, 0.0, float("nan")
    k = int(down[-1])
    phase_margin = 180.0 + math.degrees(float(np.angle(loop[k])))
    crossing = np.nonzero((np.sign(loop.imag[:-1]) != np.sign(loop.imag[1:]))
                          & (loop.real[:-1] < 0))[0]
    crossing = crossing[crossing > k]
    gain_margin = float(1.0 / mag[crossing[0]]) if crossing.size else math.inf
    return phase_margin, gain_margin, float(w[k])


TUNE_PHASE_MARGIN_DEG = 35.0
TUNE_GAIN_MARGIN = 2.2
TUNE_INTEGRAL_RATIO = 40.0 / 64.0
"""Ki / Kp of a tune, 1/s: the contract defaults' (NDI_KI_RP 40, NDI_KP_RP 64)."""


def _holds_margins(kp: float, kd: float, motor_lag_s: float, motor_delay_s: float,
                   rate_hz: float, gyro_lpf_hz: float, sensor_delay_ticks: int) -> bool:
    pm, gm, _ = rate_loop_margins(kp, kd, TUNE_INTEGRAL_RATIO * kp, motor_lag_s,
                                  motor_delay_s, rate_hz, gyro_lpf_hz, sensor_delay_ticks)
    return TUNE_PHASE_MARGIN_DEG <= pm < 180.0 and gm >= TUNE_GAIN_MARGIN


def tuned_gains(motor_lag_s: float, motor_delay_s: float, rate_hz: float,
                gyro_lpf_hz: float = 20.0, sensor_delay_ticks: int = 1) -> dict[str, float]:
    """NDI gain parameters a team would fly this actuator and loop rate with: the
    stiffest attitude loop (largest Kp, with Ki = ``TUNE_INTEGRAL_RATIO`` Kp: what holds
    a trim torque) whose rate loop (``rate_loop_margins``) keeps
    ``TUNE_PHASE_MARGIN_DEG`` and ``TUNE_GAIN_MARGIN``, over Kd 3-20 1/s and Kp 0.5-100
    1/s^2. Yaw keeps its defaults (its slow loop keeps 38 deg at 90 ms, 20 ms, 50 Hz).

    For the paper's actuator at 100 Hz this is Kd 10, Kp 31 (the paper's vehicle flies
    Kd 14.4, Kp 64 with 20 deg and 1.7x); for 90 ms, 20 ms at 100 Hz Kd 5, Kp 6.9: a
    soft vehicle, as slow motors make one (a trim torque of 1 rad/s^2 tilts it 8 deg
    until the integral takes it, in a few seconds).
    """
    kp, kd = _tune(float(motor_lag_s), float(motor_delay_s), float(rate_hz),
                   float(gyro_lpf_hz), int(sensor_delay_ticks))
    return {P.KP_RP: round(kp, 2), P.KD_RP: kd, P.KI_RP: round(TUNE_INTEGRAL_RATIO * kp, 2)}


@lru_cache(maxsize=256)
def _tune(motor_lag_s: float, motor_delay_s: float, rate_hz: float, gyro_lpf_hz: float,
          sensor_delay_ticks: int) -> tuple[float, float]:
    """(Kp, Kd) of ``tuned_gains``."""
    args = (motor_lag_s, motor_delay_s, rate_hz, gyro_lpf_hz, sensor_delay_ticks)
    best: tuple[float, float] | None = None
    for kd in np.arange(3.0, 20.0 + 1e-9, 0.5):
        lo, hi = 0.5, 100.0
        if not _holds_margins(lo, kd, *args):
            continue
        for _ in range(12):  # the margins shrink as Kp grows: bisect for the largest
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _holds_margins(mid, kd, *args) else (lo, mid)
        if best is None or lo > best[1]:
            best = (float(kd), lo)
    if best is None:
        raise ValueError(f"no rate loop holds {TUNE_PHASE_MARGIN_DEG:g} deg and "
                         f"{TUNE_GAIN_MARGIN:g}x margins with a {1e3 * motor_lag_s:g} ms "
                         f"lag, {1e3 * motor_delay_s:g} ms delay at {rate_hz:g} Hz")
    kd, kp = best
    return kp, kd


# -- the description -----------------------------------------------------------------


def _frozen(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite array of shape {shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class VehicleDescription:
    """One simulated vehicle (see the module docstring). Units: s, Hz, rad/s^2/us, 1/s.

    frame:               ``"plus"`` or ``"x"``.
    damping:             (3,) A per axis (1/s, <= 0).
    effectiveness:       (3, 4) B (rad/s^2 per us).
    motor_lag_s:         the motors' first-order time constant (the truth).
    motor_delay_s:       their pure delay (the truth).
    rate_hz:             control loop, IMU, telemetry and log rate.
    excitation:          ``Multisine``, ``PilotSweep``, ``Doublets``, ``SystemIdChirp``
                         or ``Hover``.
    gains:               NDI gain parameters (``NDI_KP_RP`` ...); None: the contract's
                         defaults for the paper's actuator and rate, else ``tuned_gains``.
    onboard_motor_lag_s: the motor lag the vehicle's own software is configured with
                         (its onboard estimator's actuator), not the truth.
    gyro_noise_std_rad_s: per reading; None: the paper's noise density at ``rate_hz``.
    name:                a label for logs and reports.
    """

    frame: str = "plus"
    damping: np.ndarray = field(default_factory=lambda: PAPER_TRUTH.damping.copy())
    effectiveness: np.ndarray = field(
        default_factory=lambda: PAPER_TRUTH.effectiveness.copy())
    motor_lag_s: float = VEHICLE_ACTUATOR.lag_s
    motor_delay_s: float = 0.0
    rate_hz: float = 100.0
    excitation: Excitation = field(default_factory=Hover)
    gains: Mapping[str, float] | None = None
    onboard_motor_lag_s: float = VEHICLE_ACTUATOR.lag_s
    gyro_noise_std_rad_s: float | None = None
    name: str = "paper"

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        set_ = object.__setattr__
        set_(self, "damping", _frozen(self.damping, (3,), "damping"))
        set_(self, "effectiveness", _frozen(self.effectiveness, (3, 4), "effectiveness"))
        for name, lo, hi in (("motor_lag_s", 1e-3, 0.5), ("motor_delay_s", 0.0, 0.2),
                             ("onboard_motor_lag_s", 0.0, 0.5)):
            value = float(getattr(self, name))
            if not lo <= value <= hi:
                raise ValueError(f"{name} must be in [{lo:g}, {hi:g}] s, got {value}")
            set_(self, name, value)
        rate = float(self.rate_hz)
        if not RATE_RANGE_HZ[0] <= rate <= RATE_RANGE_HZ[1]:
            raise ValueError(f"rate_hz must be in [{RATE_RANGE_HZ[0]:g}, "
                             f"{RATE_RANGE_HZ[1]:g}] Hz, got {self.rate_hz}")
        set_(self, "rate_hz", rate)
        if not isinstance(self.excitation, Excitation):
            raise ValueError(f"excitation must be one of {EXCITATION_KINDS}")
        if self.gains is not None:
            unknown = set(self.gains) - set(_GAIN_NAMES)
            if unknown:
                raise ValueError(f"gains takes {_GAIN_NAMES}, not {sorted(unknown)}")
            set_(self, "gains", {k: float(v) for k, v in self.gains.items()})
        if self.gyro_noise_std_rad_s is not None and not self.gyro_noise_std_rad_s >= 0:
            raise ValueError("gyro_noise_std_rad_s must be >= 0")
        if np.any(self.damping > 0):
            raise ValueError(f"damping A must be <= 0, got {self.damping}")
        self.truth  # noqa: B018 -- ModelParams checks the shapes and values

    # -- what it is ----------------------------------------------------------------
    @property
    def truth(self) -> ModelParams:
        """The linearized model the plant follows (eqs. 4-6)."""
        return ModelParams(damping=self.damping, effectiveness=self.effectiveness)

    @property
    def hold_delay_s(self) -> float:
        """Half a tick: a reported command is held until the next tick."""
        return 0.5 / self.rate_hz

    @property
    def effective_delay_s(self) -> float:
        """From a logged command's time stamp to the motors starting to follow it on
        average: the motors' delay plus the hold's half tick. With the lag this is the
        actuator ``exp(-s delay) / (1 + s lag)`` of ``gcs.estimator.actuator``."""
        return self.motor_delay_s + self.hold_delay_s

    @property
    def is_paper_actuator(self) -> bool:
        return (self.motor_lag_s == VEHICLE_ACTUATOR.lag_s and self.motor_delay_s == 0.0
                and self.rate_hz == 100.0)

    def ndi_gains(self) -> dict[str, float]:
        """The gain parameters it flies with (empty: the contract's defaults)."""
        if self.gains is not None:
            return dict(self.gains)
        if self.is_paper_actuator:
            return {}
        return tuned_gains(self.motor_lag_s, self.motor_delay_s, self.rate_hz)

    def gyro_noise(self) -> float:
        if self.gyro_noise_std_rad_s is not None:
            return float(self.gyro_noise_std_rad_s)
        return PAPER_GYRO_NOISE_STD_RAD_S * math.sqrt(self.rate_hz / 100.0)

    def scaled(self, axis_scale=(1.0, 1.0, 1.0), motor_scale=(1.0, 1.0, 1.0, 1.0),
               damping_scale=(1.0, 1.0, 1.0)) -> VehicleDescription:
        """The same vehicle with ``B[a, i] * axis_scale[a] * motor_scale[i]`` (an axis's
        inertia, a motor's thrust slope) and ``A * damping_scale``."""
        axis = _frozen(np.broadcast_to(axis_scale, 3), (3,), "axis_scale")
        motor = _frozen(np.broadcast_to(motor_scale, 4), (4,), "motor_scale")
        damp = _frozen(np.broadcast_to(damping_scale, 3), (3,), "damping_scale")
        if np.any(axis <= 0) or np.any(motor <= 0) or np.any(damp < 0):
            raise ValueError("B scales must be > 0, damping scales >= 0")
        return dataclasses.replace(
            self, effectiveness=self.effectiveness * axis[:, None] * motor[None, :],
            damping=self.damping * damp)

    # -- the vehicle ---------------------------------------------------------------
    def vehicle_config(self) -> VehicleConfig:
        return VehicleConfig.from_linear_model(
            self.truth, self.frame, motor_lag_s=self.motor_lag_s,
            motor_delay_s=self.motor_delay_s, gyro_noise_std_rad_s=self.gyro_noise())

    @property
    def onboard_actuator(self) -> Actuator:
        """What its onboard estimator compensates, as configured: the hold's half tick
        and ``onboard_motor_lag_s`` (never the truth)."""
        return Actuator(self.hold_delay_s, self.onboard_motor_lag_s, "configured",
                        "configured")

    def firmware_config(self, armed: bool = True, repeat: bool = True,
                        test_input_lead_s: float = 3.0) -> FirmwareConfig:
        """Its onboard software: the loop at ``rate_hz``, the onboard estimator's
        actuator as configured (the hold's half tick, ``onboard_motor_lag_s``: never the
        truth), the test input if the excitation is one."""
        test_input = self.excitation if isinstance(
            self.excitation, PilotSweep | Doublets | SystemIdChirp) else None
        return FirmwareConfig(frame=self.frame, control_rate_hz=self.rate_hz,
                              actuator=self.onboard_actuator, armed=armed,
                              test_input=test_input, test_input_repeat=repeat,
                              test_input_lead_s=test_input_lead_s)

    def parameters(self) -> dict[str, float]:
        """The vehicle parameters it powers up with: its gains and the excitation's."""
        excitation = (self.excitation.parameters()
                      if isinstance(self.excitation, Multisine | Hover) else {})
        return {**self.ndi_gains(), **excitation}

    def build(self, seed: int = 0, *, start_altitude_m: float = 0.0, armed: bool = True,
              repeat: bool = True, test_input_lead_s: float = 3.0,
              param_overrides: Mapping[str, float] | None = None,
              initial_model: ModelParams | None = None) -> SimulatedVehicle:
        """The simulated vehicle (plant, firmware) this describes, seeded; a test input
        starts ``test_input_lead_s`` after it first reaches its hover altitude.
        ``initial_model``: the model its NDI boots with (None: its truth)."""
        return SimulatedVehicle(
            truth=self.truth, vehicle_config=self.vehicle_config(),
            firmware_config=self.firmware_config(armed=armed, repeat=repeat,
                                                 test_input_lead_s=test_input_lead_s),
            param_overrides={**self.parameters(), **(param_overrides or {})},
            seed=seed, start_altitude_m=start_altitude_m, initial_model=initial_model)

    # -- as JSON -------------------------------------------------------------------
    def truth_dict(self) -> dict:
        """Everything an estimate is scored against, as JSON-able values."""
        model = model_for(self.frame)
        excitation = {"kind": self.excitation.kind}
        excitation.update({k: _jsonable(v) for k, v in dataclasses.asdict(
            self.excitation).items()})
        return {
            "name": self.name,
            "frame": self.frame,
            "rate_hz": self.rate_hz,
            "motor_lag_s": self.motor_lag_s,
            "motor_delay_s": self.motor_delay_s,
            "hold_delay_s": self.hold_delay_s,
            "effective_delay_s": self.effective_delay_s,
            "damping": self.damping.tolist(),
            "effectiveness": self.effectiveness.tolist(),
            "parameters": {k: float(v) for k, v in self.truth.named(model).items()},
            "excitation": excitation,
            "gains": self.ndi_gains() or "contract defaults",
            "onboard": {"actuator": self.onboard_actuator.to_dict()},
            "gyro_noise_std_rad_s": self.gyro_noise(),
        }


_GAIN_NAMES = (P.KP_RP, P.KD_RP, P.KI_RP, P.KP_Y, P.KD_Y, P.KI_Y)


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# -- a random vehicle ----------------------------------------------------------------


@dataclass(frozen=True)
class UnknownVehicleRanges:
    """What ``draw_unknown_vehicle`` draws from (docs/architecture.md §3b, the issue's
    bench): uniform unless said otherwise.

    motor_lag_s:      first-order motor lag.
    motor_delay_s:    pure delay on the commands.
    rate_hz:          loop = log rate, log-uniform, whole Hz.
    axis_scale:       B per axis (an inertia), log-uniform, independently per axis.
    motor_scale:      B per motor (a thrust slope).
    damping_scale:    A per axis.
    frames:           drawn with equal odds.
    excitations:      kinds drawn with equal odds (``EXCITATION_KINDS``).
    sweep_band_hz:    the pilot's band.
    sweep_rate_rad_s: the pilot's rate amplitude on roll and pitch; yaw takes
                      ``YAW_SHARE`` of it (its authority is some 40x weaker).
    heave:            the sweeps and doublets fly heave after yaw (the throttle on the
                      collective), the chirp SID_AXIS 13 (mixer thrust) after 7, 8, 9:
                      the fourth combination of the motors, which the altitude hold
                      alone drives only by feedback. False: the rotations alone, drawn
                      exactly as before heave was flown.
    heave_amplitude_us: the throttle's travel on heave, us of collective (the chirp's
                      SID_MAGNITUDE is it over ``MIXER_THRUST_FULL_SCALE_US``); drawn
                      last, so a vehicle drawn with heave is the one drawn without it
                      plus its heave.
    """

    motor_lag_s: tuple[float, float] = (0.030, 0.090)
    motor_delay_s: tuple[float, float] = (0.0, 0.020)
    rate_hz: tuple[float, float] = (100.0, 1000.0)
    axis_scale: tuple[float, float] = (0.6, 1.6)
    motor_scale: tuple[float, float] = (0.9, 1.1)
    damping_scale: tuple[float, float] = (0.5, 1.5)
    frames: tuple[str, ...] = FRAMES
    excitations: tuple[str, ...] = ("sweep",)
    sweep_band_hz: tuple[float, float] = (0.5, 8.0)
    sweep_rate_rad_s: tuple[float, float] = (0.3, 0.6)
    heave: bool = True
    heave_amplitude_us: tuple[float, float] = (20.0, 40.0)

    def __post_init__(self) -> None:
        for name in ("motor_lag_s", "motor_delay_s", "rate_hz", "axis_scale", "motor_scale",
                     "damping_scale", "sweep_band_hz", "sweep_rate_rad_s",
                     "heave_amplitude_us"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise ValueError(f"{name} must be a range 0 <= low <= high")
        if not self.frames or any(f not in FRAMES for f in self.frames):
            raise ValueError(f"frames must be among {FRAMES}")
        if not self.excitations or any(k not in EXCITATION_KINDS for k in self.excitations):
            raise ValueError(f"excitations must be among {EXCITATION_KINDS}")
        lo, hi = self.rate_hz
        if lo < RATE_RANGE_HZ[0] or hi > RATE_RANGE_HZ[1]:
            raise ValueError(f"rate_hz must lie in {RATE_RANGE_HZ}")


YAW_SHARE = 0.15


def _log_uniform(rng: np.random.Generator, lo: float, hi: float, size=None):
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size))


def draw_unknown_vehicle(rng: np.random.Generator,
                         ranges: UnknownVehicleRanges | None = None,
                         name: str | None = None) -> VehicleDescription:
    """A vehicle drawn over ``ranges`` (default ``UnknownVehicleRanges()``), the same
    for the same generator state. Its gains are tuned for its actuator and rate
    (``tuned_gains``); its excitation is drawn as a kind's defaults with the pilot's
    band and amplitude drawn too (a sweep), through a rate loop: roll, pitch, yaw and
    (``ranges.heave``) heave, one at a time with pauses; the chirp on SID_AXIS 7, 8, 9
    (rate) and 13 (mixer thrust)."""
    r = ranges or UnknownVehicleRanges()
    frame = str(r.frames[int(rng.integers(len(r.frames)))])
    lag = float(rng.uniform(*r.motor_lag_s))
    delay = float(rng.uniform(*r.motor_delay_s))
    rate = float(round(float(_log_uniform(rng, *r.rate_hz))))
    axis = _log_uniform(rng, *r.axis_scale, 3)
    motor = rng.uniform(*r.motor_scale, 4)
    damping = rng.uniform(*r.damping_scale, 3)
    kind = str(r.excitations[int(rng.integers(len(r.excitations)))])
    amplitude = float(rng.uniform(*r.sweep_rate_rad_s))
    amplitudes = (amplitude, amplitude, YAW_SHARE * amplitude)
    axes, deg = AXES, math.degrees(amplitude)
    sid_axis, magnitudes = (7, 8, 9), (deg, deg, YAW_SHARE * deg)
    if r.heave:  # drawn last: the rest of the vehicle is the one drawn without heave
        heave_us = float(rng.uniform(*r.heave_amplitude_us))
        axes, amplitudes = INPUT_AXES, (*amplitudes, heave_us)
        sid_axis = (*sid_axis, 13)
        magnitudes = (*magnitudes, heave_us / MIXER_THRUST_FULL_SCALE_US)
    if kind == "sweep":
        excitation = PilotSweep(axes=axes, band_hz=r.sweep_band_hz, amplitude=amplitudes)
    elif kind == "doublet":
        excitation = Doublets(axes=axes, amplitude=amplitudes)
    elif kind == "chirp":
        lo, hi = r.sweep_band_hz
        excitation = SystemIdChirp(sid_axis=sid_axis, sid_f_start_hz=lo, sid_f_stop_hz=hi,
                                   sid_magnitude=magnitudes)
    else:
        excitation = default_excitation(kind)
    base = VehicleDescription(
        frame=frame, damping=base_truth(frame).damping,
        effectiveness=base_truth(frame).effectiveness, motor_lag_s=lag,
        motor_delay_s=delay, rate_hz=rate, excitation=excitation,
        gains=tuned_gains(lag, delay, rate),
        name=name or f"{frame} {1e3 * lag:.0f} ms lag {1e3 * delay:.0f} ms delay {rate:g} Hz")
    return base.scaled(axis, motor, damping)


# -- a headless flight into a log ----------------------------------------------------

SETTLE_S = 8.0
"""Hover flown before a headless flight's logs begin."""
TAIL_S = 2.0
"""Hover flown after a test input's last segment, so the log ends settled."""
OPEN_FLIGHT_S = 60.0
"""A flight's length when its excitation has no end (multisine, none)."""


@dataclass(frozen=True)
class FlownVehicle:
    """What ``fly_vehicle`` wrote: the files, and what they hold.

    csv_path / tlog_path: the logs (None when not asked for).
    truth_path:           ``truth.json``: ``truth`` as written.
    truth:                the description's ``truth_dict()`` plus the flight's facts
                          (seed, duration, samples, the test input's segments in vehicle
                          time, the command power in the band per axis, saturation).
    """

    description: VehicleDescription
    out_dir: Path
    csv_path: Path | None
    tlog_path: Path | None
    truth_path: Path
    truth: dict
    samples: int
    duration_s: float


def fly_vehicle(description: VehicleDescription, out_dir: str | Path, *, seed: int = 0,
                duration_s: float | None = None, formats: tuple[str, ...] = ("csv", "tlog"),
                wall_start_s: float = 1.78e9, onboard_estimation: bool = False,
                settle_s: float = SETTLE_S, lead_s: float = 3.0) -> FlownVehicle:
    """Fly ``description`` headless from a hover at 1 m and write its logs to ``out_dir``.

    settle_s:     hover flown before the logs begin (the vehicle's integrators take up
                  its trim, as they have on a real vehicle by the time a test starts);
                  the logs' clock starts there, not at 0.
    lead_s:       logged hover before the test input starts.
    duration_s:   logged simulated seconds; None: the test input's one flight and
                  ``TAIL_S`` of hover after it, else ``OPEN_FLIGHT_S``.
    formats:      any of ``"csv"`` (``flight.csv``, ``t,p,q,r,u1..u4`` at the vehicle's
                  rate: the raw gyro and the nominal commands it reports) and ``"tlog"``
                  (``flight.tlog``: every packet its MAVLink endpoint sends).
    onboard_estimation: run the vehicle's onboard FTR too (slower; not in the logs
                  except as its NAMED_VALUE_FLOAT mirror in the tlog).
    """
    from gcs.sim.logbook import TlogRecorder
    from gcs.sim.scenarios import _Flight

    unknown = set(formats) - {"csv", "tlog"}
    if unknown or not formats:
        raise ValueError(f"formats are 'csv' and/or 'tlog', got {formats}")
    if duration_s is not None and not duration_s > 0:
        raise ValueError("duration_s must be positive")
    if not (settle_s >= 0 and lead_s >= 0):
        raise ValueError("settle_s and lead_s must be >= 0")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = description.build(seed, start_altitude_m=1.0, repeat=False,
                                test_input_lead_s=settle_s + lead_s)
    for _ in range(int(round(settle_s / vehicle.dt))):
        vehicle.step()
    if onboard_estimation:
        vehicle.firmware.start_estimation()
    limits = vehicle.firmware.ndi.gains.limits
    saturated = [0]

    recorder = TlogRecorder(vehicle, out / "flight.tlog", wall_start_s) \
        if "tlog" in formats else None

    def on_tick(record) -> None:
        if recorder is not None:
            recorder.on_tick(record)
        u = record.out.motor_us
        saturated[0] += bool(np.any(u <= limits.min_us) or np.any(u >= limits.max_us))

    try:
        flight = _Flight(seed, vehicle=vehicle, on_tick=on_tick)
        player = vehicle.firmware.test_input
        if duration_s is not None:
            flight.fly(duration_s)
        elif player is None:
            flight.fly(OPEN_FLIGHT_S)
        else:
            limit_ticks = int(round(600.0 / vehicle.dt))
            for _ in range(limit_ticks):  # one flight of the input, then the tail
                flight.tick()
                if player.finished:
                    break
            flight.fly(TAIL_S)
    finally:
        if recorder is not None:
            recorder.close()
    log = flight.record.flight_log(f"simulated vehicle {description.name!r}, seed {seed}")
    csv_path = None
    if "csv" in formats:
        from gcs.logs import write_csv_log

        csv_path = write_csv_log(log, out / "flight.csv")
    truth = description.truth_dict()
    truth["flight"] = {
        "seed": seed,
        "duration_s": log.duration_s,
        "samples": len(log),
        "segments": _segments_in_vehicle_time(vehicle),
        "command_rms_us": command_rms_us(log.t, log.signals[:, 3:], description.frame,
                                         _band_of(description.excitation)),
        "saturated_fraction": saturated[0] / max(len(log), 1),
        "files": {"csv": csv_path.name if csv_path else None,
                  "tlog": recorder.path.name if recorder else None},
    }
    truth_path = out / "truth.json"
    truth_path.write_text(json.dumps(truth, indent=2) + "\n")
    return FlownVehicle(description, out, csv_path, recorder.path if recorder else None,
                        truth_path, truth, len(log), log.duration_s)


def _segments_in_vehicle_time(vehicle: SimulatedVehicle) -> list[dict]:
    player = vehicle.firmware.test_input
    if player is None:
        return []
    out = []
    for start, program in player.programs:
        for seg in program.describe():
            seg = dict(seg, start_s=seg["start_s"] + start)
            out.append(seg)
    return out


def _band_of(excitation: Excitation) -> tuple[float, float]:
    if isinstance(excitation, PilotSweep):
        return excitation.band_hz
    if isinstance(excitation, SystemIdChirp):
        return (excitation.sid_f_start_hz, excitation.sid_f_stop_hz)
    return (0.5, 8.0)


def combinations(frame: str) -> np.ndarray:
    """(4, 4) the combinations of the motors each input axis drives (roll, pitch, yaw,
    heave: ``INPUT_AXES``): the frame's torque directions, and all four together. For
    both frames the rows are orthogonal, so a command splits into them uniquely."""
    return np.vstack([geometry(frame).torque_directions(), np.ones(4)])


def axis_commands(motors_us: np.ndarray, frame: str) -> np.ndarray:
    """(N, 4) the motor commands resolved onto each input axis's combination, us: the
    differential an axis's motors fly (``u @ d / |d|^2`` with the frame's d), and for
    heave the collective (the four motors' mean)."""
    d = combinations(frame)
    return np.asarray(motors_us, dtype=float) @ (d / np.sum(d * d, axis=1,
                                                            keepdims=True)).T


def command_rms_us(t: np.ndarray, motors_us: np.ndarray, frame: str,
                   band_hz: tuple[float, float]) -> dict[str, dict[str, float]]:
    """Per input axis (roll, pitch, yaw, heave), the RMS of its command
    (``axis_commands``, mean removed) inside and outside ``band_hz``, from the
    periodogram of the record (uniform ``t`` assumed)."""
    x = axis_commands(motors_us, frame)
    x = x - x.mean(axis=0)
    n = x.shape[0]
    if n < 4:
        return {a: {"in_band": 0.0, "out_of_band": 0.0} for a in INPUT_AXES}
    dt = float(np.median(np.diff(t)))
    f = np.fft.rfftfreq(n, dt)
    power = np.abs(np.fft.rfft(x, axis=0)) ** 2
    power[1:] *= 2.0  # one-sided
    if n % 2 == 0:
        power[-1] /= 2.0
    power /= n * n
    inside = (f >= band_hz[0]) & (f <= band_hz[1])
    return {a: {"in_band": float(math.sqrt(power[inside, k].sum())),
                "out_of_band": float(math.sqrt(power[~inside, k].sum()))}
            for k, a in enumerate(INPUT_AXES)}
