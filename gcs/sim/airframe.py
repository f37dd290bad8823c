"""The simulated vehicle's airframe: its physical constants, chosen so that the plant's
linearization equals an identified model.

The simulated vehicle's truth is a linear model (``gcs.estimator.model.ModelParams``, by
default the paper's ``PAPER_TRUTH``), so that estimates can be scored against it; the
plant (``gcs.sim.plant``) is a nonlinear rigid body and needs masses, inertias and thrust
constants instead. ``VehicleConfig.from_linear_model`` derives them from the model.
``VehicleConfig`` also holds the disturbances the plant applies (gyro noise and bias,
turbulence torque).

Thrust and reaction torque of motor i (at body position ``(x_i, y_i)`` m, FRD), PWM ``u``
in microseconds, ``W = u_max - u_min``:

    s_i = clamp((u_i - u_min) / W, 0, 1)            normalized command [-]
    T_i = kT_i f(s_i),  f(s) = (1 - e) s + e s^2     thrust, N, along body -z
    Q_i = yaw_sign_i * kQ_i * T_i                    reaction torque, N m

``e`` (``thrust_expo``) is 0 for a thrust map linearized by the flight controller, 1 for
a bare propeller. Linearized about a level hover at rest (per-motor hover commands
``u_h,i``), the rotational dynamics are the identified model (eqs. 4-6 of Alabsi &
Fields), with ``I = diag(Ixx, Iyy, Izz)`` kg m^2 and ``b`` the rotational damping:

    B_roll,i  = -y_i * dT_i/du / Ixx        B_pitch,i = x_i * dT_i/du / Iyy
    B_yaw,i   = yaw_sign_i * kQ_i * dT_i/du / Izz        A = -b / I
    dT_i/du   = kT_i f'(s_i) / W

``VehicleConfig.from_linear_model`` inverts these relations; ``gcs.sim.plant.linearize``
checks them by finite differences on the plant itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from gcs.controller.frames import geometry
from gcs.estimator.model import PAPER_TRUTH, ModelParams

GRAVITY_M_S2 = 9.80665


def finite_vector(value: object, n: int, name: str) -> np.ndarray:
    """A read-only float array of shape (n,), a scalar broadcast to all n entries.

    Raises ``ValueError`` naming ``name`` if the shape is wrong or an entry not finite.
    """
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


# -- thrust curve -----------------------------------------------------------------------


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
    motor_lag_s:           first-order lag of each motor's applied PWM (30 ms).
    motor_delay_s:         pure delay between a command reaching the motors' ESCs and the
                           motors starting to follow it (0: none; a real ESC's protocol,
                           filtering and the rotor's spin-up make 0-20 ms). The plant
                           applies each command ``motor_delay_s`` after it is given.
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
    motor_lag_s: float = 0.03
    motor_delay_s: float = 0.0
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
        set_, vec = object.__setattr__, finite_vector
        set_(self, "inertia_kg_m2", vec(self.inertia_kg_m2, 3, "inertia_kg_m2"))
        set_(self, "kt_n", vec(self.kt_n, 4, "kt_n"))
        set_(self, "kq_m", vec(self.kq_m, 4, "kq_m"))
        set_(self, "damping_nm_s", vec(self.damping_nm_s, 3, "damping_nm_s"))
        set_(self, "gyro_noise_std_rad_s", vec(self.gyro_noise_std_rad_s, 3, "gyro noise"))
        set_(self, "gyro_bias_rad_s", vec(self.gyro_bias_rad_s, 3, "gyro_bias_rad_s"))
        set_(self, "turbulence_std_nm", vec(self.turbulence_std_nm, 3, "turbulence_std_nm"))
        set_(self, "drag_n_s_m", vec(self.drag_n_s_m, 3, "drag_n_s_m"))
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
            (self.motor_lag_s > 0, "motor_lag_s must be > 0"),
            (0.0 <= self.motor_delay_s <= 1.0, "motor_delay_s must be in [0, 1] s"),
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
