"""The simulated vehicle's nonlinear physics: a 6-DOF quadrotor rigid body.

Conventions (as in ``gcs.controller.frames``, stated once): NED world frame, FRD
body frame, quaternions ``wxyz`` rotating body vectors into NED (``R_ned_body``),
body rates ``omega = (p, q, r)`` rad/s about body x, y, z. Euler angles are ZYX
(yaw psi, then pitch theta, then roll phi): ``R_ned_body = Rz(psi) Ry(theta) Rx(phi)``,
so ``phi = atan2(R32, R33)``, ``theta = -asin(R31)``, ``psi = atan2(R21, R11)``.

Model (SI units; motors i = 1..4 at body position ``(x_i, y_i)`` m):

    s_i   = clamp((u_i - u_min) / (u_max - u_min), 0, 1)    normalized command [-]
    T_i   = kT_i * s_i^2                                     thrust, N, along body -z
    Q_i   = yaw_sign_i * kQ_i * T_i                          reaction torque, N m
    tau   = (sum -y_i T_i, sum x_i T_i, sum Q_i) - b * omega + d    body torque, N m
    I omega_dot = tau - omega x (I omega)                    Euler's equations
    q_dot = 1/2 q (x) (0, omega)                             quaternion kinematics
    m v_dot = R_ned_body (f_drag - T e_z) + m g e_z           Newton, NED
    f_drag  = -c * (R_ned_body^T v)                           linear drag, body axes, N
    tau_m u_eff_dot = sat(u_cmd) - u_eff                       motor lag on the PWM

with ``u`` the PWM pulse width in microseconds, ``I = diag(Ixx, Iyy, Izz)`` kg m^2,
``b`` the aerodynamic rotational damping N m s/rad per axis, ``d`` a turbulence
torque (first-order Gauss-Markov per axis: ``d_k+1 = phi d_k + sigma sqrt(1-phi^2) w_k``,
``phi = exp(-dt / T_c)``, held constant over a physics step), ``tau_m`` the motor time
constant, ``sat`` the clamp to ``[u_min, u_max]``. The lag acts on the PWM because it
stands for the rotor speed (``omega_rotor ~ u``, ``T ~ omega_rotor^2``); the thrust
therefore saturates at ``kT_i`` at ``u_max``. Rotor gyroscopic and inflow effects are
not modelled.

Linearized about a level hover at rest (per-motor hover commands ``u_h,i``), the
rotational dynamics are exactly the identified model of ``gcs.estimator.model``
(eqs. 4-6 of Alabsi & Fields):

    B_roll,i  = -y_i * dT_i/du / Ixx        B_pitch,i = x_i * dT_i/du / Iyy
    B_yaw,i   = yaw_sign_i * kQ_i * dT_i/du / Izz        A = -b / I
    dT_i/du   = 2 kT_i s_i / (u_max - u_min)

``VehicleConfig.from_linear_model`` inverts these relations; ``linearize`` checks them
by finite differences. Integration is a hand-written RK4 on plain floats (cheaper than
numpy for 17 states), sub-stepped by ``Plant.advance``.

Ground: the ground is the plane z = 0. On it the vehicle is held at rest (no sinking,
sliding or spinning) and only the motors evolve, until the vertical thrust exceeds the
weight; a descent through z = 0 lands it (velocity and rates zeroed, roll and pitch
levelled, yaw kept).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from gcs.controller.frames import geometry
from gcs.estimator.model import PAPER_TRUTH, ModelParams

GRAVITY_M_S2 = 9.80665

_N_STATE = 17  # position 3, velocity 3, quaternion 4, rates 3, lagged PWM 4
_POS, _VEL, _QUAT, _RATE, _MOTOR = 0, 3, 6, 10, 13


def _vec(value: object, n: int, name: str) -> np.ndarray:
    """A read-only float array of shape (n,), a scalar broadcast to all n entries."""
    a = np.array(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    a = a.reshape(-1) if a.size == n else a
    if a.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    a.setflags(write=False)
    return a


# -- rotations -------------------------------------------------------------------------


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """``wxyz`` of ``R_ned_body = Rz(yaw) Ry(pitch) Rx(roll)`` (ZYX Euler angles)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quaternion(q_wxyz: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad, ZYX, of the rotation ``R_ned_body`` given as ``wxyz``."""
    w, x, y, z = (float(c) for c in q_wxyz)
    r31 = 2.0 * (x * z - w * y)
    roll = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    pitch = -math.asin(max(-1.0, min(1.0, r31)))  # clamp: rounding can push |R31| past 1
    yaw = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_from_quaternion(q_wxyz: np.ndarray) -> np.ndarray:
    """(3, 3) ``R_ned_body`` of a unit quaternion ``wxyz``."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# -- configuration ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class VehicleConfig:
    """Every physical constant of the simulated quadrotor (SI units, PWM in us).

    frame:                 ``"plus"`` or ``"x"``; selects the motor numbering and spin
                           directions (``gcs.controller.frames``).
    mass_kg:               total mass m (paper: 1.223 kg).
    arm_length_m:          centre to motor axis L (paper: 0.45 m diameter / 2).
    inertia_kg_m2:         (Ixx, Iyy, Izz), principal axes = body axes.
    kt_n:                  (4,) thrust of each motor at full command, N:
                           ``T = kT * ((1 - e) s + e s^2)``, s the normalized command.
    thrust_expo:           e, the curvature of the command-to-thrust map, as
                           ArduPilot's MOT_THST_EXPO: 1 is a bare propeller (thrust
                           quadratic in the command), 0 is fully linearized. Default 0:
                           a flight controller linearizes thrust before its control
                           law, so the law (and the identified model) sees a linear map,
                           and a 30 % output cut is a 30 % effectiveness cut at once.
    kq_m:                  (4,) reaction torque per thrust ``Q/T``, N m per N (>= 0; the
                           sign is the frame's ``yaw_sign``).
    damping_nm_s:          (3,) rotational damping b, N m per rad/s: torque ``-b omega``.
    motor_xy_m:            (4, 2) motor positions (x, y) in the body frame, m. ``None``:
                           the frame's nominal layout times ``arm_length_m``.
    motor_time_constant_s: first-order lag of each motor's applied PWM (30 ms).
    pwm_min_us, pwm_max_us: command range; ``T = 0`` at the minimum, ``kT`` at the max.
    gyro_noise_std_rad_s:  (3,) white noise std per reading. From a noise density n
                           (rad/s/sqrt(Hz)) read at f Hz: ``std = n sqrt(f / 2)``; the
                           default 0.01 rad/s is vibration-dominated, as in flight.
    gyro_bias_rad_s:       (3,) constant gyro bias.
    turbulence_std_nm:     (3,) stationary std of the Gauss-Markov turbulence torque
                           (default: calm indoor air, as in the paper's netted lab; it
                           is ~1.5 us of motor command, against the 40 us excitation).
    turbulence_time_s:     its correlation time T_c.
    drag_n_s_m:            (3,) linear translational drag per body axis, N per m/s.
    gravity_m_s2:          g.

    The defaults are a generic vehicle; ``VehicleConfig.paper()`` (or
    ``from_linear_model``) derives inertia, thrust, torque and damping constants
    from an identified model instead.
    """

    frame: str = "plus"
    mass_kg: float = 1.223
    arm_length_m: float = 0.225
    inertia_kg_m2: np.ndarray = field(default_factory=lambda: np.array([0.03, 0.03, 0.06]))
    kt_n: np.ndarray = field(default_factory=lambda: np.full(4, 12.0))
    thrust_expo: float = 0.0
    kq_m: np.ndarray = field(default_factory=lambda: np.full(4, 0.006))
    damping_nm_s: np.ndarray = field(default_factory=lambda: np.array([0.011, 0.011, 0.018]))
    motor_xy_m: np.ndarray | None = None
    motor_time_constant_s: float = 0.03
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    gyro_noise_std_rad_s: np.ndarray = field(default_factory=lambda: np.full(3, 0.01))
    gyro_bias_rad_s: np.ndarray = field(default_factory=lambda: np.array([0.008, -0.005, 0.003]))
    turbulence_std_nm: np.ndarray = field(default_factory=lambda: np.array([0.002, 0.002, 0.001]))
    turbulence_time_s: float = 0.5
    drag_n_s_m: np.ndarray = field(default_factory=lambda: np.array([0.25, 0.25, 0.4]))
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        geo = geometry(self.frame)  # raises on an unknown frame
        set_ = object.__setattr__
        set_(self, "inertia_kg_m2", _vec(self.inertia_kg_m2, 3, "inertia_kg_m2"))
        set_(self, "kt_n", _vec(self.kt_n, 4, "kt_n"))
        set_(self, "kq_m", _vec(self.kq_m, 4, "kq_m"))
        set_(self, "damping_nm_s", _vec(self.damping_nm_s, 3, "damping_nm_s"))
        set_(self, "gyro_noise_std_rad_s", _vec(self.gyro_noise_std_rad_s, 3, "gyro noise"))
        set_(self, "gyro_bias_rad_s", _vec(self.gyro_bias_rad_s, 3, "gyro_bias_rad_s"))
        set_(self, "turbulence_std_nm", _vec(self.turbulence_std_nm, 3, "turbulence_std_nm"))
        set_(self, "drag_n_s_m", _vec(self.drag_n_s_m, 3, "drag_n_s_m"))
        if self.motor_xy_m is None:
            xy = geo.motor_xy * float(self.arm_length_m)
        else:
            xy = np.array(self.motor_xy_m, dtype=float)
        if xy.shape != (4, 2) or not np.all(np.isfinite(xy)):
            raise ValueError(f"motor_xy_m must be a finite (4, 2) array, got {xy.shape}")
        xy.setflags(write=False)
        set_(self, "motor_xy_m", xy)

        checks = [
            (self.mass_kg > 0, "mass_kg must be > 0"),
            (self.arm_length_m > 0, "arm_length_m must be > 0"),
            (np.all(self.inertia_kg_m2 > 0), "inertia must be > 0"),
            (np.all(self.kt_n >= 0), "kt_n must be >= 0"),
            (0.0 <= self.thrust_expo <= 1.0, "thrust_expo must be in [0, 1]"),
            (np.all(self.kq_m >= 0), "kq_m must be >= 0 (the sign is the frame's yaw_sign)"),
            (np.all(self.damping_nm_s >= 0), "damping_nm_s must be >= 0"),
            (self.motor_time_constant_s > 0, "motor_time_constant_s must be > 0"),
            (self.pwm_max_us > self.pwm_min_us, "pwm_max_us must exceed pwm_min_us"),
            (np.all(self.gyro_noise_std_rad_s >= 0), "gyro noise std must be >= 0"),
            (np.all(self.turbulence_std_nm >= 0), "turbulence_std_nm must be >= 0"),
            (self.turbulence_time_s > 0, "turbulence_time_s must be > 0"),
            (np.all(self.drag_n_s_m >= 0), "drag_n_s_m must be >= 0"),
            (self.gravity_m_s2 >= 0, "gravity_m_s2 must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    # -- derived quantities ------------------------------------------------------------
    @property
    def yaw_sign(self) -> np.ndarray:
        """(4,) sign of each motor's reaction torque about body z (from the frame)."""
        return geometry(self.frame).yaw_sign

    def torque_matrix(self) -> np.ndarray:
        """(3, 4) body torque per newton of each motor's thrust: rows ``-y``, ``x``, ``+-kQ``."""
        xy = self.motor_xy_m
        return np.vstack([-xy[:, 1], xy[:, 0], self.yaw_sign * self.kq_m])

    def thrust_n(self, pwm_us: np.ndarray) -> np.ndarray:
        """(4,) static thrust of each motor at a steady PWM, saturated."""
        s = (np.asarray(pwm_us, dtype=float) - self.pwm_min_us) / (
            self.pwm_max_us - self.pwm_min_us
        )
        s = np.clip(s, 0.0, 1.0)
        return self.kt_n * thrust_shape(s, self.thrust_expo)

    def hover_thrusts_n(self) -> np.ndarray:
        """(4,) thrusts that hold the weight with zero net torque (level hover at rest).

        Solves ``[1; -y; x; yaw_sign*kQ] T = [m g; 0; 0; 0]``; when that system is
        singular (e.g. ``kQ = 0``) the minimum-norm solution, i.e. the most even split.
        """
        m_rows = np.vstack([np.ones(4), self.torque_matrix()])
        rhs = np.array([self.mass_kg * self.gravity_m_s2, 0.0, 0.0, 0.0])
        thrusts, *_ = np.linalg.lstsq(m_rows, rhs, rcond=None)
        if not np.allclose(m_rows @ thrusts, rhs, atol=1e-9 * rhs[0] + 1e-12):
            raise ValueError("no thrust split holds the weight with zero torque")
        return thrusts

    def hover_commands_us(self) -> np.ndarray:
        """(4,) steady PWM per motor for level hover at rest (inverse of the thrust curve).

        Raises ``ValueError`` if a motor would need negative thrust or more than ``kT``.
        """
        thrusts = self.hover_thrusts_n()
        with np.errstate(divide="ignore", invalid="ignore"):
            fraction = thrusts / self.kt_n
        if not np.all((fraction >= 0) & (fraction <= 1)):
            raise ValueError(f"hover needs thrusts {thrusts} outside [0, kT] = {self.kt_n}")
        s = inverse_thrust_shape(fraction, self.thrust_expo)
        return self.pwm_min_us + (self.pwm_max_us - self.pwm_min_us) * s

    def without_disturbances(self) -> VehicleConfig:
        """The same vehicle with gyro noise, gyro bias and turbulence set to zero."""
        return replace(
            self,
            gyro_noise_std_rad_s=np.zeros(3),
            gyro_bias_rad_s=np.zeros(3),
            turbulence_std_nm=np.zeros(3),
        )

    # -- derivation from an identified model -------------------------------------------
    @classmethod
    def from_linear_model(
        cls,
        params: ModelParams,
        frame: str = "plus",
        mass_kg: float = 1.223,
        arm_length_m: float = 0.225,
        hover_us: float = 1500.0,
        inertia_shape: tuple[float, float, float] | None = None,
        max_arm_angle_error_deg: float = 15.0,
        **overrides: object,
    ) -> VehicleConfig:
        """A vehicle whose linearization about level hover equals ``params`` exactly.

        Unknowns: inertia ``I``, per-motor thrust constant ``kT_i``, torque ratio
        ``kQ_i``, damping ``b``, the motors' arm directions and per-motor hover
        commands ``u_h,i``. With ``s_i = (u_h,i - u_min)/W`` (``W = u_max - u_min``),
        the thrust curve ``T = kT f(s)``, ``f(s) = (1-e) s + e s^2`` and the slope
        ``g_i = dT_i/du = kT_i f'(s_i) / W``, the hover thrust is ``T_i = g_i q_i`` with
        ``q_i = W f(s_i) / f'(s_i)`` (``s_i W / 2`` for a bare propeller, ``e = 1``; ``s_i W``
        when linearized, ``e = 0``). The derivation:

        1. Inertia shape. The model fixes ``B/I`` ratios only, and the weight fixes one
           overall scale, so the *shape* ``I = c * rho`` (``rho = inertia_shape``) is
           a choice; inertia is the free variable that absorbs the weight constraint.
           Default (``None``): ``Izz = Ixx + Iyy`` (perpendicular-axis theorem for a flat
           vehicle) and ``Iyy / Ixx`` such that the arms point as the frame's layout
           says: a motor at nominal direction (x^, y^) has ``B_pitch Iyy / (-B_roll Ixx)
           = x^ / y^``, so ``Iyy/Ixx`` is the geometric mean of ``-x^ B_roll / (y^ B_pitch)``
           over the motors that serve both axes (X frame); 1 when none does (plus frame,
           whose motors lie on the axes whatever the ratio).
        2. Arm directions. Per motor, ``-y_i g_i = B_roll,i Ixx / L`` and
           ``x_i g_i = B_pitch,i Iyy / L``. The arm length L is kept; the direction of
           ``(x_i, y_i)`` follows from the model, so ``L g_i = c h_i`` with
           ``h_i = |(B_roll,i rho_x, B_pitch,i rho_y)|``. For the plus frame this is
           the nominal cross; for an X frame whose model is not exactly 45 degrees
           symmetric (real data) it is the effective lever arm. A direction more than
           ``max_arm_angle_error_deg`` off the frame's layout is refused (wrong frame
           or numbering), as is a yaw sign that contradicts the frame's spin directions.
        3. Hover trims. The per-motor slopes differ (|Br| 0.095 vs |Cr| 0.087), so equal
           commands would not give zero torque: the hover commands differ per motor.
           Zero net torque at hover is ``sum_i B_k,i q_i = 0`` for each axis k (the
           torque of motor i at hover is ``I_k B_k,i q_i``), i.e. ``q`` lies in the
           null space of B; its scale is set so that ``mean(u_h) = hover_us``.
           (If B has rank < 3 the minimum-norm thrust split is used, as in
           ``hover_thrusts_n``.)
        4. Scale. ``sum_i T_i = m g`` gives ``c = m g L / sum_i h_i q_i``; then
           ``I = c rho``, ``g_i = c h_i / L``, ``kT_i = g_i W / f'(s_i)``,
           ``kQ_i = |B_yaw,i| Izz / g_i``, ``b = -A I``.

        ``overrides`` set any other field (noise, turbulence, drag, lag, PWM range, g);
        the derived fields themselves cannot be overridden.
        """
        derived = {"inertia_kg_m2", "kt_n", "kq_m", "damping_nm_s", "motor_xy_m", "frame"}
        if derived & set(overrides):
            raise ValueError(f"{sorted(derived & set(overrides))} are derived from the model")
        geo = geometry(frame)
        b_mat = params.effectiveness
        damping = params.damping
        rho = (
            _default_inertia_shape(b_mat, geo.motor_xy)
            if inertia_shape is None
            else np.array(inertia_shape, dtype=float)
        )
        pwm_min = float(overrides.get("pwm_min_us", 1000.0))  # type: ignore[arg-type]
        width = float(overrides.get("pwm_max_us", 2000.0)) - pwm_min  # type: ignore[arg-type]
        if rho.shape != (3,) or not np.all(rho > 0):
            raise ValueError("inertia_shape must be three positive ratios (Ixx, Iyy, Izz)")
        if np.any(damping > 0):
            raise ValueError(f"damping A must be <= 0 (b = -A I >= 0), got {damping}")
        s_mean = (hover_us - pwm_min) / width
        if not 0.0 < s_mean < 1.0:
            raise ValueError(f"hover_us {hover_us} must lie inside the PWM range")
        yaw_signs = np.sign(b_mat[2])
        wrong = (yaw_signs != 0) & (yaw_signs != geo.yaw_sign)
        if np.any(wrong):
            raise ValueError(
                f"yaw effectiveness signs {yaw_signs} contradict the {frame} frame's spin "
                f"directions {geo.yaw_sign} (motors {np.flatnonzero(wrong) + 1})"
            )

        # 2. arm directions: (x_i, y_i) / L = (B_pitch rho_y, -B_roll rho_x) / h_i
        lever = np.vstack([b_mat[1] * rho[1], -b_mat[0] * rho[0]]).T  # (4, 2), ~ c*L*g_i*(x, y)
        h = np.hypot(lever[:, 0], lever[:, 1])
        if np.any(h <= 0):
            raise ValueError("every motor must produce roll or pitch torque (B column zero)")
        direction = lever / h[:, None]
        nominal = geo.motor_xy / np.linalg.norm(geo.motor_xy, axis=1, keepdims=True)
        cos_err = np.clip(np.sum(direction * nominal, axis=1), -1.0, 1.0)
        angle_err = np.degrees(np.arccos(cos_err))
        if np.any(angle_err > max_arm_angle_error_deg):
            raise ValueError(
                f"the model puts motors at {angle_err.round(1)} deg from the {frame} "
                "layout; wrong frame or motor numbering?"
            )
        xy = direction * arm_length_m + 0.0  # + 0.0 turns -0.0 into 0.0

        # 3. hover trims: torque rows per unit thrust are B/h (up to a row scale); the
        # minimum-norm thrust split with zero torque and unit total, then s_i ~ T_i / h_i.
        rows = np.vstack([np.ones(4), b_mat / h])
        rhs = np.array([1.0, 0.0, 0.0, 0.0])
        split, *_ = np.linalg.lstsq(rows, rhs, rcond=None)
        if not np.allclose(rows @ split, rhs, atol=1e-9) or np.any(split <= 0):
            raise ValueError("the model admits no hover with positive thrusts and zero torque")
        expo = float(overrides.get("thrust_expo", 0.0))  # type: ignore[arg-type]
        q_shape = split / h  # q_i up to one scale; s_i = q_to_s(scale * q_shape)

        def trims(scale: float) -> np.ndarray:
            return _s_from_q(scale * q_shape, expo)

        lo, hi = 0.0, 1.0 / float(np.max(q_shape))  # q <= 1 (in units of W) keeps s <= 1
        for _ in range(80):  # bisection on mean(s) = s_mean (monotonic in the scale)
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if trims(mid).mean() < s_mean else (lo, mid)
        s = trims(0.5 * (lo + hi))
        if np.any(s >= 1.0):
            raise ValueError(f"hover trims {pwm_min + width * s} exceed the PWM range")
        q = width * _q_from_s(s, expo)

        # 4. scale from the weight
        gravity = float(overrides.get("gravity_m_s2", GRAVITY_M_S2))
        c = mass_kg * gravity * arm_length_m / float(np.sum(h * q))
        inertia = c * rho
        slope = c * h / arm_length_m  # dT_i/du at hover, N/us
        kt = slope * width / thrust_shape_slope(s, expo)
        kq = np.abs(b_mat[2]) * inertia[2] / slope
        b = -damping * inertia
        fields = dict(
            frame=frame,
            mass_kg=mass_kg,
            arm_length_m=arm_length_m,
            inertia_kg_m2=inertia,
            kt_n=kt,
            kq_m=kq,
            damping_nm_s=b,
            motor_xy_m=xy,
        )
        fields.update(overrides)
        return cls(**fields)  # type: ignore[arg-type]

    @classmethod
    def paper(cls, **overrides: object) -> VehicleConfig:
        """The paper's plus-frame vehicle: ``from_linear_model(PAPER_TRUTH, "plus")``."""
        return cls.from_linear_model(PAPER_TRUTH, "plus", **overrides)  # type: ignore[arg-type]


def _default_inertia_shape(b_mat: np.ndarray, nominal_xy: np.ndarray) -> np.ndarray:
    """(Ixx, Iyy, Izz) ratios: Iyy/Ixx that keeps the arms nominal, Izz = Ixx + Iyy."""
    both = (b_mat[0] != 0) & (b_mat[1] != 0) & np.all(nominal_xy != 0, axis=1)
    ratios = -nominal_xy[both, 0] * b_mat[0, both] / (nominal_xy[both, 1] * b_mat[1, both])
    ratios = ratios[ratios > 0]  # a wrong-signed motor is refused later, by its angle
    ratio = float(np.exp(np.mean(np.log(ratios)))) if ratios.size else 1.0
    return np.array([1.0, ratio, 1.0 + ratio])


# -- state and readings ----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlantState:
    """A snapshot of the vehicle.

    position_ned_m:   (3,) NED position, m (z = 0 is the ground, up is -z).
    velocity_ned_m_s: (3,) NED velocity, m/s.
    quaternion_wxyz:  (4,) ``R_ned_body``, normalized on creation.
    rates_frd_rad_s:  (3,) body rates p, q, r, rad/s.
    motor_us:         (4,) lagged (applied) PWM of each motor, us.
    """

    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    rates_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    motor_us: np.ndarray = field(default_factory=lambda: np.full(4, 1000.0))

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "position_ned_m", _vec(self.position_ned_m, 3, "position_ned_m"))
        set_(self, "velocity_ned_m_s", _vec(self.velocity_ned_m_s, 3, "velocity_ned_m_s"))
        set_(self, "rates_frd_rad_s", _vec(self.rates_frd_rad_s, 3, "rates_frd_rad_s"))
        set_(self, "motor_us", _vec(self.motor_us, 4, "motor_us"))
        q = np.array(self.quaternion_wxyz, dtype=float).reshape(-1)
        norm = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
        if not (np.isfinite(norm) and norm > 0):
            raise ValueError("quaternion_wxyz must be a finite non-zero (4,) array")
        q = q / norm
        q.setflags(write=False)
        set_(self, "quaternion_wxyz", q)

    @classmethod
    def hover(
        cls, config: VehicleConfig, altitude_m: float = 10.0, yaw_rad: float = 0.0
    ) -> PlantState:
        """Level, at rest, ``altitude_m`` above the ground, motors at the hover commands."""
        return cls(
            position_ned_m=[0.0, 0.0, -altitude_m],
            quaternion_wxyz=quaternion_from_euler(0.0, 0.0, yaw_rad),
            motor_us=config.hover_commands_us(),
        )

    @property
    def euler_rad(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw), ZYX."""
        return euler_from_quaternion(self.quaternion_wxyz)


@dataclass(frozen=True, eq=False)
class ImuReading:
    """What the onboard firmware reads at one instant.

    t_s:                plant time, s.
    gyro_rad_s:         (3,) body rates p, q, r plus bias and white noise, rad/s.
    roll_rad, pitch_rad, yaw_rad: ZYX Euler angles of the true attitude (the firmware
                        uses them as its attitude estimate).
    altitude_m:         height above the ground (``-z``), m.
    vertical_speed_m_s: climb rate (``-v_z``, positive up), m/s.
    """

    t_s: float
    gyro_rad_s: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    altitude_m: float
    vertical_speed_m_s: float


# -- dynamics --------------------------------------------------------------------------


def thrust_shape(s, expo: float):
    """f(s) = (1 - e) s + e s^2: thrust over kT at normalized command s in [0, 1]."""
    return (1.0 - expo) * s + expo * s * s


def thrust_shape_slope(s, expo: float):
    """f'(s) = (1 - e) + 2 e s."""
    return (1.0 - expo) + 2.0 * expo * s


def inverse_thrust_shape(fraction, expo: float):
    """s with f(s) = fraction (the positive root)."""
    fraction = np.asarray(fraction, dtype=float)
    if expo == 0.0:
        return fraction
    a, b = expo, 1.0 - expo
    return (-b + np.sqrt(b * b + 4.0 * a * fraction)) / (2.0 * a)


def _q_from_s(s, expo: float):
    """q / W = f(s) / f'(s): hover thrust over thrust slope, in units of W."""
    return thrust_shape(s, expo) / thrust_shape_slope(s, expo)


def _s_from_q(q, expo: float):
    """Inverse of ``_q_from_s``: e s^2 + (1-e) s = q ((1-e) + 2 e s), for s."""
    q = np.asarray(q, dtype=float)
    a, b = expo, (1.0 - expo) - 2.0 * expo * q
    c = -(1.0 - expo) * q
    if expo == 0.0:
        return q
    return (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def _make_rhs(config: VehicleConfig):
    """The state derivative as a closure over plain-float constants (fast to call).

    ``rhs(x, u_cmd, d, scale)``: x the 17 state floats, u_cmd the 4 saturated commands,
    d the 3 turbulence torques (N m), scale the 4 per-motor thrust factors (faults).
    """
    u_min = float(config.pwm_min_us)
    inv_width = 1.0 / (float(config.pwm_max_us) - u_min)
    kt1, kt2, kt3, kt4 = (float(v) for v in config.kt_n)
    e = float(config.thrust_expo)
    lin = 1.0 - e
    (rx1, rx2, rx3, rx4), (ry1, ry2, ry3, ry4), (rz1, rz2, rz3, rz4) = (
        [float(v) for v in row] for row in config.torque_matrix()
    )
    ixx, iyy, izz = (float(v) for v in config.inertia_kg_m2)
    bx, by, bz = (float(v) for v in config.damping_nm_s)
    cx, cy, cz = (float(v) for v in config.drag_n_s_m)
    inv_m = 1.0 / float(config.mass_kg)
    grav = float(config.gravity_m_s2)
    inv_tau = 1.0 / float(config.motor_time_constant_s)
    inv_ixx, inv_iyy, inv_izz = 1.0 / ixx, 1.0 / iyy, 1.0 / izz

    def rhs(x, u_cmd, d, scale):
        (_, _, _, vn, ve, vd, qw, qx, qy, qz, p, q, r, m1, m2, m3, m4) = x
        c1, c2, c3, c4 = u_cmd
        f1, f2, f3, f4 = scale
        # Thrust T = kT ((1-e) s + e s^2) on the lagged PWM; the clamp saturates at u_max.
        s1 = min(max((m1 - u_min) * inv_width, 0.0), 1.0)
        s2 = min(max((m2 - u_min) * inv_width, 0.0), 1.0)
        s3 = min(max((m3 - u_min) * inv_width, 0.0), 1.0)
        s4 = min(max((m4 - u_min) * inv_width, 0.0), 1.0)
        t1 = f1 * kt1 * s1 * (lin + e * s1)
        t2 = f2 * kt2 * s2 * (lin + e * s2)
        t3 = f3 * kt3 * s3 * (lin + e * s3)
        t4 = f4 * kt4 * s4 * (lin + e * s4)
        thrust = t1 + t2 + t3 + t4
        # Body torque: motor levers and reaction, - b omega, turbulence.
        tx = rx1 * t1 + rx2 * t2 + rx3 * t3 + rx4 * t4 - bx * p + d[0]
        ty = ry1 * t1 + ry2 * t2 + ry3 * t3 + ry4 * t4 - by * q + d[1]
        tz = rz1 * t1 + rz2 * t2 + rz3 * t3 + rz4 * t4 - bz * r + d[2]
        # Euler: I omega_dot = tau - omega x (I omega)
        pd = (tx - (izz - iyy) * q * r) * inv_ixx
        qd = (ty - (ixx - izz) * r * p) * inv_iyy
        rd = (tz - (iyy - ixx) * p * q) * inv_izz
        # R_ned_body from the quaternion
        r11 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r12 = 2.0 * (qx * qy - qw * qz)
        r13 = 2.0 * (qx * qz + qw * qy)
        r21 = 2.0 * (qx * qy + qw * qz)
        r22 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r23 = 2.0 * (qy * qz - qw * qx)
        r31 = 2.0 * (qx * qz - qw * qy)
        r32 = 2.0 * (qy * qz + qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        # Body force: linear drag on the body-axis velocity v_b = R^T v, thrust along -z.
        fx = -cx * (r11 * vn + r21 * ve + r31 * vd)
        fy = -cy * (r12 * vn + r22 * ve + r32 * vd)
        fz = -cz * (r13 * vn + r23 * ve + r33 * vd) - thrust
        # m v_dot = R f_b + m g e_z
        an = (r11 * fx + r12 * fy + r13 * fz) * inv_m
        ae = (r21 * fx + r22 * fy + r23 * fz) * inv_m
        ad = (r31 * fx + r32 * fy + r33 * fz) * inv_m + grav
        return (
            vn,
            ve,
            vd,
            an,
            ae,
            ad,
            # q_dot = 1/2 q (x) (0, omega)
            0.5 * (-qx * p - qy * q - qz * r),
            0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q - qx * r + qz * p),
            0.5 * (qw * r + qx * q - qy * p),
            pd,
            qd,
            rd,
            (c1 - m1) * inv_tau,
            (c2 - m2) * inv_tau,
            (c3 - m3) * inv_tau,
            (c4 - m4) * inv_tau,
        )

    return rhs


class Plant:
    """The simulated quadrotor: integrate with ``step``/``advance``, read with ``sense``.

    Deterministic given ``rng``: two independent streams are spawned from it, one for
    turbulence (drawn once per ``step``) and one for gyro noise (once per ``sense``),
    so how often the firmware reads the IMU does not change the turbulence.
    """

    def __init__(
        self,
        config: VehicleConfig,
        rng: np.random.Generator,
        initial_state: PlantState | None = None,
    ) -> None:
        self.config = config
        self._rhs = _make_rhs(config)
        self._turb_rng, self._gyro_rng = rng.spawn(2)
        self._u_min = float(config.pwm_min_us)
        self._u_max = float(config.pwm_max_us)
        self._tau_m = float(config.motor_time_constant_s)
        self._weight = float(config.mass_kg * config.gravity_m_s2)
        self._kt = [float(v) for v in config.kt_n]
        self._turb_std = config.turbulence_std_nm.copy()
        self._turb_on = bool(np.any(self._turb_std > 0))
        self._turb_time = float(config.turbulence_time_s)
        # Start the Gauss-Markov process in its stationary distribution.
        self._turb = (
            self._turb_std * self._turb_rng.standard_normal(3) if self._turb_on else np.zeros(3)
        )
        self._turb_t = tuple(float(v) for v in self._turb)
        self._scale = (1.0, 1.0, 1.0, 1.0)
        self._cmd = (self._u_min,) * 4
        self.t_s = 0.0
        self.bad_commands = 0
        """Count of non-finite motor commands received (each treated as motor off)."""
        self.set_state(initial_state if initial_state is not None else PlantState())

    # -- state access ------------------------------------------------------------------
    def set_state(self, state: PlantState) -> None:
        """Replace the vehicle's state; at or below z = 0 it is put on the ground."""
        self._x = [
            *map(float, state.position_ned_m),
            *map(float, state.velocity_ned_m_s),
            *map(float, state.quaternion_wxyz),
            *map(float, state.rates_frd_rad_s),
            *map(float, state.motor_us),
        ]
        self.on_ground = self._x[2] >= 0.0
        if self.on_ground:
            self._ground_hold(level=False)

    @property
    def state(self) -> PlantState:
        x = self._x
        return PlantState(x[0:3], x[3:6], x[6:10], x[10:13], x[13:17])

    def thrusts_n(self) -> np.ndarray:
        """(4,) current thrust of each motor, N (including any thrust scale)."""
        return self.config.thrust_n(np.array(self._x[13:17])) * np.array(self._scale)

    def angular_acceleration(self) -> np.ndarray:
        """(3,) true body angular acceleration now, rad/s^2 (zero on the ground)."""
        if self.on_ground:
            return np.zeros(3)
        return np.array(self._rhs(self._x, self._cmd, self._turb_t, self._scale)[10:13])

    @property
    def turbulence_torque_nm(self) -> np.ndarray:
        """(3,) turbulence torque applied over the current step, N m."""
        return np.array(self._turb_t)

    def set_thrust_scale(self, scale: np.ndarray) -> None:
        """Per-motor thrust factor (1 = healthy; 0.7 = a 30 % effectiveness loss)."""
        s = _vec(scale, 4, "scale")
        if np.any(s < 0):
            raise ValueError("thrust scale must be >= 0")
        self._scale = tuple(float(v) for v in s)

    # -- integration -------------------------------------------------------------------
    def _commands(self, motor_commands_us) -> tuple[float, float, float, float]:
        out = []
        for c in motor_commands_us:
            c = float(c)
            if not math.isfinite(c):
                # Fail safe like an ESC given a garbage pulse: motor off; count it.
                self.bad_commands += 1
                c = self._u_min
            out.append(min(max(c, self._u_min), self._u_max))
        if len(out) != 4:
            raise ValueError(f"need 4 motor commands, got {len(out)}")
        return tuple(out)  # type: ignore[return-value]

    def _update_turbulence(self, dt: float) -> None:
        if not self._turb_on:
            return
        # Exact discretization of d_dot = -d / T_c + white noise (stationary std sigma).
        phi = math.exp(-dt / self._turb_time)
        w = self._turb_rng.standard_normal(3)
        self._turb = phi * self._turb + self._turb_std * math.sqrt(1.0 - phi * phi) * w
        self._turb_t = tuple(float(v) for v in self._turb)

    def _ground_hold(self, level: bool) -> None:
        x = self._x
        x[2] = 0.0
        x[3] = x[4] = x[5] = 0.0
        x[10] = x[11] = x[12] = 0.0
        if level:
            # Landing on the legs levels the vehicle; its heading is kept.
            _, _, yaw = euler_from_quaternion(x[6:10])
            x[6], x[7], x[8], x[9] = (float(v) for v in quaternion_from_euler(0.0, 0.0, yaw))

    def _vertical_thrust(self) -> float:
        """Upward component of the total thrust, N (``T * R33``)."""
        x = self._x
        r33 = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
        thrusts = self.config.thrust_n(np.array(x[13:17])) * np.array(self._scale)
        return float(thrusts.sum()) * r33

    def step(self, dt: float, motor_commands_us) -> None:
        """Advance the physics by one RK4 step of ``dt`` seconds with the given commands.

        Commands (4,) us are saturated to ``[pwm_min_us, pwm_max_us]`` and held over the
        step, as is the turbulence torque. Use ``dt`` of a few milliseconds (``advance``
        sub-steps for you).
        """
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self._step(dt, self._commands(motor_commands_us))

    def _step(self, dt: float, u: tuple[float, float, float, float]) -> None:
        self._cmd = u
        self._update_turbulence(dt)
        x = self._x
        if self.on_ground:
            # Only the motors move; their lag is linear, so integrate it exactly.
            decay = 1.0 - math.exp(-dt / self._tau_m)
            for i in range(4):
                x[13 + i] += (u[i] - x[13 + i]) * decay
            self.t_s += dt
            if self._vertical_thrust() > self._weight:
                self.on_ground = False
            return

        rhs, d, scale = self._rhs, self._turb_t, self._scale
        h2 = 0.5 * dt
        k1 = rhs(x, u, d, scale)
        k2 = rhs([a + h2 * b for a, b in zip(x, k1, strict=True)], u, d, scale)
        k3 = rhs([a + h2 * b for a, b in zip(x, k2, strict=True)], u, d, scale)
        k4 = rhs([a + dt * b for a, b in zip(x, k3, strict=True)], u, d, scale)
        h6 = dt / 6.0
        x = [
            a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
            for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
        ]
        # RK4 does not preserve |q| = 1; renormalize every step.
        n = 1.0 / math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        x[6] *= n
        x[7] *= n
        x[8] *= n
        x[9] *= n
        self._x = x
        self.t_s += dt
        if x[2] > 0.0:
            # Touched down: no falling through the ground.
            self.on_ground = True
            self._ground_hold(level=True)
            if self._vertical_thrust() > self._weight:
                self.on_ground = False

    def advance(self, duration_s: float, motor_commands_us, physics_dt: float = 0.002) -> None:
        """Hold ``motor_commands_us`` for ``duration_s``, in equal steps <= ``physics_dt``."""
        if not duration_s > 0 or not physics_dt > 0:
            raise ValueError("duration_s and physics_dt must be > 0")
        n = max(1, math.ceil(duration_s / physics_dt - 1e-9))
        dt = duration_s / n
        u = self._commands(motor_commands_us)  # validate once, not n times
        for _ in range(n):
            self._step(dt, u)

    # -- sensing -----------------------------------------------------------------------
    def sense(self) -> ImuReading:
        """The IMU reading now: ``gyro = omega + bias + std * N(0, 1)``, true attitude."""
        x = self._x
        cfg = self.config
        gyro = (
            np.array(x[10:13])
            + cfg.gyro_bias_rad_s
            + cfg.gyro_noise_std_rad_s * self._gyro_rng.standard_normal(3)
        )
        roll, pitch, yaw = euler_from_quaternion(x[6:10])
        return ImuReading(
            t_s=self.t_s,
            gyro_rad_s=gyro,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            altitude_m=0.0 - x[2],  # 0.0 - z, not -z: no "-0.0" on the ground
            vertical_speed_m_s=0.0 - x[5],
        )


# -- linearization ---------------------------------------------------------------------


def linearize(config: VehicleConfig, du_us: float = 1.0, domega_rad_s: float = 1e-3) -> ModelParams:
    """The rotational model (eqs. 4-6) of ``config`` about level hover, numerically.

    Central finite differences of the body angular acceleration (noise and turbulence
    off, motors in steady state ``u_eff = u_cmd``) with respect to each motor's PWM
    (``B``, rad/s^2 per us) and each body rate (``A``, the diagonal, 1/s) at the hover
    commands, level, at rest, in the air. The quadratic thrust curve makes the PWM
    difference exact; the gyroscopic term is bilinear in the rates, so its derivative
    at rest is zero and the rate difference is exact too. Off-diagonal rate terms
    (zero here) are not part of ``ModelParams`` and are dropped.
    """
    rhs = _make_rhs(config)
    u_h = [float(v) for v in config.hover_commands_us()]
    x0 = [0.0, 0.0, -10.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *u_h]
    no_d, unit = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0)

    def alpha(x: list[float]) -> np.ndarray:
        return np.array(rhs(x, x[13:17], no_d, unit)[10:13])

    effectiveness = np.zeros((3, 4))
    for i in range(4):
        plus, minus = list(x0), list(x0)
        plus[13 + i] += du_us
        minus[13 + i] -= du_us
        effectiveness[:, i] = (alpha(plus) - alpha(minus)) / (2.0 * du_us)
    damping = np.zeros(3)
    for k in range(3):
        plus, minus = list(x0), list(x0)
        plus[10 + k] += domega_rad_s
        minus[10 + k] -= domega_rad_s
        damping[k] = (alpha(plus) - alpha(minus))[k] / (2.0 * domega_rad_s)
    return ModelParams(damping=damping, effectiveness=effectiveness)
