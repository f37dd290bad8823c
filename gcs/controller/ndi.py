"""Nonlinear Dynamic Inversion attitude and thrust controller (eqs. 2-3, 7-18).

Plant, per axis about trim (eqs. 4-6), FRD body frame::

    omega_dot = A * omega + B @ (u - u_trim) + D

``omega = [p, q, r]`` rad/s, ``A`` (3,) 1/s, ``B`` (3, 4) rad/s^2/us, ``u`` motor
commands in us (``gcs.estimator.model.ModelParams``). NDI (eq. 3,
``u = g^-1 (v - f(x))``) makes the closed loop ``omega_dot = v`` by commanding

    a  = v - A*omega - (B @ 1) * (collective - u_trim)     (rad/s^2)
    du = M^-1 [a; 0],   M = [B; 1 1 1 1]                   (eq. 7, ``mixer``)
    u  = collective + du                                   (then ``mixer.saturate``)

The last term of ``a`` is the torque the model predicts from the collective moving
away from trim (non-zero when ``Br != -Cr``, as in the paper's model); it is zero in
level hover. The bias ``D`` is not known (FTR cannot estimate it) and is left to the
feedback. See ``gcs.controller.mixer`` for how the split relates to eqs. 11-18 (the
printed equations give each motor the whole axis demand; we share it).

Virtual inputs, PD on attitude (eqs. 8-10)::

    v_phi   = phi_ddot_des   + Kd_rp * (p_des - p) + Kp_rp * (phi_des - phi)
    v_theta = theta_ddot_des + Kd_rp * (q_des - q) + Kp_rp * (theta_des - theta)
    v_psi   = psi_ddot_des   + Kd_y  * (r_des - r) + Kp_y  * wrap(psi_des - psi)

plus an optional integral ``+ Ki * integral(error)`` per axis (``ki_rp``, ``ki_yaw``;
0 by default, the paper's law; the vehicle flies with it, parameters ``NDI_KI_RP``,
``NDI_KI_Y``) that absorbs the bias D the model cannot hold -- trim, or the torque
imbalance of a motor that lost effectiveness -- so the attitude returns to the
setpoint instead of settling ``D/Kp`` away; it is frozen while the mixer saturates.
With ``ki_rp = 30`` the roll/pitch loop ``s^3 + 9.6 s^2 + 36 s + 30`` has poles
``-1.1`` and ``-4.25 +/- 2.8j``. ``wrap`` maps into [-pi, pi] so a yaw step never goes
the long way round. The body
rates p, q, r stand in for the Euler-angle rates: the small-angle assumption of the
paper's decoupled model (``phi_dot = p + (q sin(phi) + r cos(phi)) tan(theta)`` and
so on reduce to ``p, q, r`` for small roll and pitch). With an exact model and no
saturation each axis is then ``s^2 + Kd s + Kp`` (natural frequency ``sqrt(Kp)``,
damping ``Kd / (2 sqrt(Kp))``) from the attitude setpoint.

Thrust. A vertical acceleration demand (up positive, m/s^2; NED ``z`` is down, so
altitude ``h = -z`` and climb rate ``h_dot = -vz``)::

    a_up = Kp_z (h_des - h) + Kd_z (h_dot_des - h_dot) + I,    I_dot = Ki_z (h_des - h)

is turned into a collective assuming thrust linear in the command above the
zero-thrust command ``u0``, with ``hover_us`` holding the weight in level flight::

    collective = u0 + (hover_us - u0) * (1 + a_up / g) / max(cos(phi) cos(theta), c_min)

(dividing by the tilt cosine keeps the vertical thrust component; the clamp at
``c_min`` stops the demand growing without bound at large tilt). The integral ``I``
learns the hover trim: the trim estimate is ``u0 + (hover_us - u0) (1 + I / g)``.
Without an altitude setpoint the loop holds thrust: ``a_up = I`` (frozen). A pilot's
throttle (``Setpoint.collective_us``, us) is added to this collective as it is; the loop
answers the altitude it moves.

Failures never raise in ``update``: non-finite attitude, rates or attitude setpoint
give the safe output (hover trim on every motor, no increments) and a flag; a
non-finite altitude input drops to thrust hold with attitude control kept, and a flag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.controller.frames import geometry
from gcs.controller.mixer import (
    DEFAULT_LIMITS,
    NOT_SATURATED,
    Allocation,
    MotorLimits,
    SaturationReport,
    check_model,
    saturate,
)
from gcs.estimator.model import ModelParams

GRAVITY_M_S2 = 9.80665
MAX_DT_S = 0.1
"""Longer gaps between updates (a stalled loop) do not integrate or differentiate."""


def _second_order_gains(
    natural_frequency_rad_s: float, damping_ratio: float
) -> tuple[float, float]:
    """(Kp, Kd) that place ``s^2 + Kd s + Kp`` at the given frequency and damping."""
    return natural_frequency_rad_s**2, 2.0 * damping_ratio * natural_frequency_rad_s


@dataclass(frozen=True)
class NdiGains:
    """Virtual-input gains (eqs. 8-10), thrust loop and motor limits.

    Attitude (vehicle parameters ``NDI_KP_RP``, ``NDI_KD_RP``, ``NDI_KP_Y``,
    ``NDI_KD_Y``): ``kp_*`` in 1/s^2 (rad/s^2 per rad), ``kd_*`` in 1/s. Defaults, for
    the 1.2 kg, 0.45 m quad (B ~0.09 rad/s^2/us roll/pitch) with 30 ms motor lag at a
    100 Hz loop:

    - roll/pitch: ``kp_rp = 36``, ``kd_rp = 9.6``: ``s^2 + 9.6 s + 36``, poles
      ``-4.8 +/- 3.6j`` (wn = 6 rad/s, zeta = 0.8; overshoot 1.5 %, 2 % settling
      0.63 s). Broken at the plant input, with the 30 ms motor lag and the 100 Hz
      sample-and-hold (5 ms), the loop crosses over at 9.9 rad/s with 50 deg phase
      margin and 25 dB gain margin (a model at half B doubles the loop gain: 17 rad/s,
      45 deg, 19 dB). Simulated at 100 Hz with the lag: overshoot 0.8 %, settling 0.58 s.
    - yaw: ``kp_yaw = 4``, ``kd_yaw = 3.6``: poles ``-1.8 +/- 0.87j`` (wn = 2 rad/s,
      zeta = 0.9); yaw authority is ~40x weaker than roll (4 x 0.0012 against
      2 x 0.09 rad/s^2/us), so a gentle loop, and yaw is the first to saturate.

    Thrust, in acceleration units so the poles do not depend on ``hover_us``:
    ``kp_z = 5.6`` 1/s^2, ``kd_z = 3.7`` 1/s, ``ki_z = 2.0`` 1/s^3, i.e.
    ``s^3 + 3.7 s^2 + 5.6 s + 2 = (s^2 + 3.2 s + 4)(s + 0.5)``: wn = 2 rad/s,
    zeta = 0.8 and a 0.5 rad/s (2 s) trim-learning pole. ``hover_integral_limit_m_s2``
    bounds the trim the integral may learn (3 m/s^2 is ~150 us at the defaults).

    hover_us: collective that holds the weight in level flight (trim estimate).
    zero_thrust_us: command at which thrust is zero (thrust assumed linear above it).
    min_tilt_cos: clamp of ``cos(phi) cos(theta)`` in the tilt compensation.
    limits: motor command range.
    """

    kp_rp: float = 36.0
    kd_rp: float = 9.6
    kp_yaw: float = 4.0
    kd_yaw: float = 3.6
    ki_rp: float = 0.0
    ki_yaw: float = 0.0
    attitude_integral_limit_rad_s2: float = 15.0
    kp_z: float = 5.6
    kd_z: float = 3.7
    ki_z: float = 2.0
    hover_us: float = 1500.0
    zero_thrust_us: float = 1000.0
    hover_integral_limit_m_s2: float = 3.0
    min_tilt_cos: float = 0.5
    limits: MotorLimits = DEFAULT_LIMITS

    def __post_init__(self) -> None:
        positive = ("kp_rp", "kd_rp", "kp_yaw", "kd_yaw")
        non_negative = ("kp_z", "kd_z", "ki_z", "hover_integral_limit_m_s2", "ki_rp", "ki_yaw",
                        "attitude_integral_limit_rad_s2")
        for name in positive + non_negative + ("hover_us", "zero_thrust_us", "min_tilt_cos"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise ValueError(f"NdiGains.{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"NdiGains.{name} must be positive")
        for name in non_negative:
            if getattr(self, name) < 0.0:
                raise ValueError(f"NdiGains.{name} must be >= 0")
        if not self.limits.min_us < self.hover_us < self.limits.max_us:
            raise ValueError(f"hover_us {self.hover_us} must lie inside the motor limits")
        if not self.zero_thrust_us < self.hover_us:
            raise ValueError("zero_thrust_us must be below hover_us")
        if not 0.0 < self.min_tilt_cos <= 1.0:
            raise ValueError("min_tilt_cos must be in (0, 1]")

    @classmethod
    def from_poles(
        cls,
        rp_natural_frequency_rad_s: float = 6.0,
        rp_damping_ratio: float = 0.8,
        yaw_natural_frequency_rad_s: float = 2.0,
        yaw_damping_ratio: float = 0.9,
        **others: object,
    ) -> NdiGains:
        """Attitude gains from the closed-loop natural frequency and damping ratio."""
        kp_rp, kd_rp = _second_order_gains(rp_natural_frequency_rad_s, rp_damping_ratio)
        kp_yaw, kd_yaw = _second_order_gains(yaw_natural_frequency_rad_s, yaw_damping_ratio)
        return cls(kp_rp=kp_rp, kd_rp=kd_rp, kp_yaw=kp_yaw, kd_yaw=kd_yaw, **others)

    @property
    def kp(self) -> np.ndarray:
        """(3,) proportional gains, roll/pitch/yaw."""
        return np.array([self.kp_rp, self.kp_rp, self.kp_yaw])

    @property
    def kd(self) -> np.ndarray:
        """(3,) rate gains, roll/pitch/yaw."""
        return np.array([self.kd_rp, self.kd_rp, self.kd_yaw])

    @property
    def ki(self) -> np.ndarray:
        """(3,) attitude integral gains, roll/pitch/yaw."""
        return np.array([self.ki_rp, self.ki_rp, self.ki_yaw])

    def attitude_poles(self) -> dict[str, np.ndarray]:
        """Closed-loop poles of ``s^2 + Kd s + Kp`` per axis (exact model, no lag)."""
        return {
            "roll_pitch": np.roots([1.0, self.kd_rp, self.kp_rp]),
            "yaw": np.roots([1.0, self.kd_yaw, self.kp_yaw]),
        }

    def altitude_poles(self) -> np.ndarray:
        """Closed-loop poles of ``s^3 + Kd_z s^2 + Kp_z s + Ki_z`` (level, linear thrust)."""
        return np.roots([1.0, self.kd_z, self.kp_z, self.ki_z])


def _vec3(name: str, value: object) -> np.ndarray:
    """A (3,) float array; raises ValueError on a wrong shape (construction time)."""
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have 3 elements (roll, pitch, yaw), got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Setpoint:
    """What the NDI should track (eqs. 8-10) and, optionally, an altitude.

    attitude_rad:     (3,) roll, pitch, yaw.
    rates_rad_s:      (3,) desired rates (feed-forward of the rate term).
    accel_ff_rad_s2:  (3,) desired angular acceleration (``theta_ddot_des``).
    altitude_m:       altitude above the NED origin (``-z``); ``None`` holds thrust.
    climb_rate_m_s:   desired climb rate (up positive), feed-forward of the D term.
    collective_us:    added to the collective the thrust loop computes, us: a pilot's
                      throttle on top of the altitude hold, which still answers what it
                      does to the altitude (the torque it makes is cancelled with the
                      rest of the collective's, eq. 7's ``row_sums`` term).

    Shapes are checked on creation; NaN is allowed here and handled by
    ``NdiController.update`` (which flags it rather than raising in the loop).
    """

    attitude_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_ff_rad_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    altitude_m: float | None = None
    climb_rate_m_s: float = 0.0
    collective_us: float = 0.0

    def __post_init__(self) -> None:
        for name in ("attitude_rad", "rates_rad_s", "accel_ff_rad_s2"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        if self.altitude_m is not None:
            object.__setattr__(self, "altitude_m", float(self.altitude_m))
        object.__setattr__(self, "climb_rate_m_s", float(self.climb_rate_m_s))
        object.__setattr__(self, "collective_us", float(self.collective_us))


@dataclass(frozen=True)
class NdiOutput:
    """One control tick.

    motor_us:        (4,) commands sent to the motors, always finite, within limits.
    virtual_input:   (3,) ``v`` of eqs. 8-10, rad/s^2.
    accel_demand:    (3,) ``a`` given to the allocation (``v - A*omega - ...``), rad/s^2.
    collective_us:   collective the thrust loop asked for with the setpoint's
                     ``collective_us`` added, before saturation (the applied one is this
                     plus ``saturation.collective_shift_us``).
    hover_trim_us:   current hover trim estimate (``hover_us`` plus the integral).
    saturation:      what the mixer gave up (``mixer.SaturationReport``).
    altitude_hold:   the altitude loop ran this tick (else thrust hold).
    invalid_inputs:  names of the inputs that were not finite (empty when all good).
    """

    t: float
    motor_us: np.ndarray
    virtual_input: np.ndarray
    accel_demand: np.ndarray
    collective_us: float
    hover_trim_us: float
    saturation: SaturationReport
    altitude_hold: bool
    invalid_inputs: tuple[str, ...] = ()

    @property
    def invalid_input(self) -> bool:
        return bool(self.invalid_inputs)

    @property
    def increments_us(self) -> np.ndarray:
        """Motor commands minus the applied collective (what the attitude loop added)."""
        return self.motor_us - (self.collective_us + self.saturation.collective_shift_us)


class ModelRejected(ValueError):
    """``NdiController.set_model`` refused a model; ``problems`` says why."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("model rejected: " + "; ".join(problems))
        self.problems = list(problems)


@dataclass(frozen=True)
class _ActiveModel:
    """Everything the loop needs from one model, swapped in as a single reference."""

    params: ModelParams
    allocation: Allocation
    row_sums: np.ndarray  # B @ 1: torque per us of collective away from trim


def _wrap_pi(angle: float) -> float:
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


def _finite(*values: object) -> bool:
    """All values are finite numbers (never raises: ``None`` or junk is not finite)."""
    try:
        for v in values:
            if type(v) is float:  # (most of them, every tick: the quick way)
                if not math.isfinite(v):
                    return False
            elif not np.isfinite(np.asarray(v, dtype=float)).all():
                return False
        return True
    except (TypeError, ValueError):
        return False


class NdiController:
    """The onboard NDI law: model in, gains in, one ``update`` per control tick.

    ``set_model`` is all-or-nothing: the new model is checked (``mixer.check_model``)
    and its allocation built before one reference swap, so ``update`` never sees half
    an old model and half a new one. ``update`` never raises.
    """

    def __init__(self, params: ModelParams, frame: str, gains: NdiGains | None = None) -> None:
        geometry(frame)  # refuse an unknown frame here, not in the loop
        self._frame = frame
        self._gains = gains if gains is not None else NdiGains()
        self._model = self._build(params)
        self.invalid_count = 0
        """Ticks whose inputs were not finite (counted, never raised)."""
        self.reset()

    # -- configuration (not in the loop) ---------------------------------------------
    @property
    def frame(self) -> str:
        return self._frame

    @property
    def gains(self) -> NdiGains:
        return self._gains

    @property
    def params(self) -> ModelParams:
        return self._model.params

    @property
    def allocation(self) -> Allocation:
        return self._model.allocation

    def _build(self, params: ModelParams) -> _ActiveModel:
        problems = check_model(params, self._frame)
        if problems:
            raise ModelRejected(problems)
        allocation = Allocation.from_effectiveness(params.effectiveness)
        return _ActiveModel(params, allocation, params.effectiveness.sum(axis=1))

    def set_model(self, params: ModelParams) -> None:
        """Adopt ``params``, or raise ``ModelRejected`` and keep the current model."""
        self._model = self._build(params)

    def adopt_model(self, params: ModelParams) -> bool:
        """``set_model`` without raising: True if ``params`` are now flown; False if
        they were refused and the model flown before is kept (``set_model`` says why)."""
        try:
            self.set_model(params)
        except ModelRejected:
            return False
        return True

    def set_gains(self, gains: NdiGains) -> None:
        """New gains (already validated by ``NdiGains``); the hover integral is kept."""
        self._gains = gains

    def reset(self) -> None:
        """Forget the loop's memory: integrals, last time and altitude."""
        self._accel_integral = 0.0
        self._attitude_integral = np.zeros(3)
        self._t_prev: float | None = None
        self._altitude_prev: float | None = None
        self._last_saturation = NOT_SATURATED

    # -- the loop ----------------------------------------------------------------------
    def hover_trim_us(self) -> float:
        g = self._gains
        return g.zero_thrust_us + (g.hover_us - g.zero_thrust_us) * (
            1.0 + self._accel_integral / GRAVITY_M_S2
        )

    def update(
        self,
        t: float,
        attitude_rad: np.ndarray,
        rates_rad_s: np.ndarray,
        setpoint: Setpoint,
        z_ned_m: float | None = None,
        vz_ned_m_s: float | None = None,
    ) -> NdiOutput:
        """One tick: attitude (roll, pitch, yaw) and body rates (p, q, r) in, motors out.

        ``z_ned_m`` / ``vz_ned_m_s`` (NED, down positive) feed the altitude loop when
        ``setpoint.altitude_m`` is set; without ``vz_ned_m_s`` the climb rate is the
        difference of successive altitudes.
        """
        model = self._model  # read once: a concurrent set_model swaps the whole model
        gains = self._gains
        att = _as_vec3(attitude_rad)
        rates = _as_vec3(rates_rad_s)
        invalid = []
        if att is None or not _finite(att):
            invalid.append("attitude")
        if rates is None or not _finite(rates):
            invalid.append("rates")
        if not isinstance(setpoint, Setpoint) or not _finite(
            setpoint.attitude_rad, setpoint.rates_rad_s, setpoint.accel_ff_rad_s2,
            setpoint.collective_us,
        ):
            invalid.append("setpoint")
        t = float(t) if _finite(t) else float("nan")
        dt = self._step_dt(t)
        if invalid:
            return self._safe_output(t, tuple(invalid))
        assert att is not None and rates is not None

        # Eqs. 8-10: PD virtual inputs; yaw error the short way round.
        error = setpoint.attitude_rad - att
        error[2] = _wrap_pi(error[2])
        # The integral absorbs the bias D the model cannot know (trim, a motor that lost
        # effectiveness); frozen while the mixer gives up authority (anti-windup).
        if dt > 0.0 and not self._last_saturation.saturated:
            limit = gains.attitude_integral_limit_rad_s2
            self._attitude_integral = np.clip(
                self._attitude_integral + gains.ki * error * dt, -limit, limit
            )
        v = (
            setpoint.accel_ff_rad_s2
            + gains.kd * (setpoint.rates_rad_s - rates)
            + gains.kp * error
            + self._attitude_integral
        )

        collective, trim, altitude_hold, altitude_ok = self._collective(
            att, setpoint, z_ned_m, vz_ned_m_s, dt
        )
        if not altitude_ok:
            invalid.append("altitude")

        # Eq. 3 / 7: cancel the modelled dynamics, including the torque the collective
        # adds away from trim, then invert B with the thrust-neutral allocation.
        a = v - model.params.damping * rates - model.row_sums * (collective - trim)
        rp, yaw = model.allocation.split(a)
        motors, report = saturate(collective, rp, yaw, gains.limits)
        self._last_saturation = report
        if invalid:
            self.invalid_count += 1
        return NdiOutput(
            t=t,
            motor_us=_frozen(motors),
            virtual_input=_frozen(v),
            accel_demand=_frozen(a),
            collective_us=collective,
            hover_trim_us=trim,
            saturation=report,
            altitude_hold=altitude_hold,
            invalid_inputs=tuple(invalid),
        )

    def _step_dt(self, t: float) -> float:
        """Time since the last tick, 0 when unknown, backwards or a stall."""
        if not np.isfinite(t):
            return 0.0
        previous, self._t_prev = self._t_prev, t
        if previous is None:
            return 0.0
        dt = t - previous
        return dt if 0.0 < dt <= MAX_DT_S else 0.0

    def _collective(
        self,
        att: np.ndarray,
        setpoint: Setpoint,
        z_ned_m: float | None,
        vz_ned_m_s: float | None,
        dt: float,
    ) -> tuple[float, float, bool, bool]:
        """(collective, trim, altitude loop ran, altitude inputs fine) for this tick."""
        gains = self._gains
        a_up = self._accel_integral
        altitude_hold = False
        altitude_ok = True
        if setpoint.altitude_m is not None:
            altitude = -float(z_ned_m) if z_ned_m is not None and _finite(z_ned_m) else None
            if vz_ned_m_s is not None:
                climb = -float(vz_ned_m_s) if _finite(vz_ned_m_s) else None
            elif altitude is not None and self._altitude_prev is not None and dt > 0.0:
                climb = (altitude - self._altitude_prev) / dt
            else:
                climb = 0.0
            self._altitude_prev = altitude
            if (
                altitude is None
                or climb is None
                or not _finite(setpoint.altitude_m, setpoint.climb_rate_m_s)
            ):
                altitude_ok = False  # thrust hold on the learned trim, attitude still flown
            else:
                altitude_hold = True
                error = setpoint.altitude_m - altitude
                last = self._last_saturation
                # Anti-windup: do not learn trim while the mixer overrides the collective.
                if dt > 0.0 and not (last.collective_limited or last.rp_limited):
                    self._accel_integral = float(
                        np.clip(
                            self._accel_integral + gains.ki_z * error * dt,
                            -gains.hover_integral_limit_m_s2,
                            gains.hover_integral_limit_m_s2,
                        )
                    )
                a_up = (
                    gains.kp_z * error
                    + gains.kd_z * (setpoint.climb_rate_m_s - climb)
                    + self._accel_integral
                )
        else:
            self._altitude_prev = None
        trim = self.hover_trim_us()
        # Thrust linear above zero_thrust_us; divide by the tilt cosine so the vertical
        # component still balances weight plus a_up.
        tilt_cos = max(float(np.cos(att[0]) * np.cos(att[1])), gains.min_tilt_cos)
        collective = (
            gains.zero_thrust_us
            + (gains.hover_us - gains.zero_thrust_us) * (1.0 + a_up / GRAVITY_M_S2) / tilt_cos
        ) + setpoint.collective_us
        return float(collective), trim, altitude_hold, altitude_ok

    def _safe_output(self, t: float, invalid: tuple[str, ...]) -> NdiOutput:
        """Hover trim on every motor, no increments: what to fly on garbage inputs."""
        self.invalid_count += 1
        limits = self._gains.limits
        trim = float(np.clip(self.hover_trim_us(), limits.min_us, limits.max_us))
        self._last_saturation = NOT_SATURATED
        return NdiOutput(
            t=t,
            motor_us=_frozen(np.full(4, trim)),
            virtual_input=_frozen(np.zeros(3)),
            accel_demand=_frozen(np.zeros(3)),
            collective_us=trim,
            hover_trim_us=trim,
            saturation=NOT_SATURATED,
            altitude_hold=False,
            invalid_inputs=invalid,
        )


def _as_vec3(value: object) -> np.ndarray | None:
    """(3,) float copy, or None if it cannot be one (never raises)."""
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == (3,) else None


def _frozen(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=float)
    out.setflags(write=False)
    return out
