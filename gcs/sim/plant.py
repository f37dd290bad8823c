"""The simulated vehicle's nonlinear physics: a 6-DOF quadrotor rigid body.

Conventions are those of ``gcs.controller.rotations``: NED world frame, FRD body frame,
quaternions ``wxyz`` rotating body vectors into NED (``R_ned_body``), ZYX Euler angles.
Body rates ``omega = (p, q, r)`` rad/s about body x, y, z. The constants (thrust curve,
inertia, damping, drag, lag, noise) are a ``gcs.sim.airframe.VehicleConfig``.

Model (SI units; motors i = 1..4 at body position ``(x_i, y_i)`` m):

    T_i   = kT_i f(s_i)                                      thrust, N, along body -z
    Q_i   = yaw_sign_i * kQ_i * T_i                          reaction torque, N m
    tau   = (sum -y_i T_i, sum x_i T_i, sum Q_i) - b * omega + d    body torque, N m
    I omega_dot = tau - omega x (I omega)                    Euler's equations
    q_dot = 1/2 q (x) (0, omega)                             quaternion kinematics
    m v_dot = R_ned_body (f_drag - T e_z) + m g e_z           Newton, NED
    f_drag  = -c * (R_ned_body^T v)                           linear drag, body axes, N
    tau_m u_eff_dot = sat(u_cmd(t - t_d)) - u_eff              motor delay and lag on the PWM

with ``u`` the PWM pulse width in microseconds, ``s_i`` the normalized lagged command
and ``f`` the thrust curve (``gcs.sim.airframe``), ``I = diag(Ixx, Iyy, Izz)`` kg m^2,
``b`` the aerodynamic rotational damping N m s/rad per axis, ``d`` a turbulence
torque (first-order Gauss-Markov per axis: ``d_k+1 = phi d_k + sigma sqrt(1-phi^2) w_k``,
``phi = exp(-dt / T_c)``, held constant over a physics step), ``tau_m`` the motor time
constant, ``t_d`` the motors' pure delay (``motor_delay_s``, 0 by default: a command
given at ``t`` takes effect at ``t + t_d``, which may fall inside a control period: the
physics steps are split there), ``sat`` the clamp to ``[u_min, u_max]``. The lag acts
on the PWM because it stands for the rotor speed; the thrust therefore saturates at
``kT_i`` at ``u_max``. Rotor gyroscopic and inflow effects are not modelled.

Linearized about a level hover at rest, the rotational dynamics are exactly the
identified model of ``gcs.estimator.model`` (eqs. 4-6 of Alabsi & Fields): the airframe
is built that way (``gcs.sim.airframe``), and ``linearize`` checks it on this plant by
finite differences. Integration is a hand-written RK4 on plain floats (cheaper than
numpy for 17 states), sub-stepped by ``Plant.advance``.

Ground: the ground is the plane z = 0. On it the vehicle is held at rest (no sinking,
sliding or spinning) and only the motors evolve, until the vertical thrust exceeds the
weight; a descent through z = 0 lands it (velocity and rates zeroed, roll and pitch
levelled, yaw kept).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from gcs.controller.rotations import euler_from_quaternion, quaternion_from_euler
from gcs.estimator.model import ModelParams
from gcs.sim.airframe import VehicleConfig, finite_vector

_TIME_SLACK_S = 1e-9
"""Instants closer than this are the same instant (simulated time is a float sum)."""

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
        set_, vec = object.__setattr__, finite_vector
        set_(self, "position_ned_m", vec(self.position_ned_m, 3, "position_ned_m"))
        set_(self, "velocity_ned_m_s", vec(self.velocity_ned_m_s, 3, "velocity_ned_m_s"))
        set_(self, "rates_frd_rad_s", vec(self.rates_frd_rad_s, 3, "rates_frd_rad_s"))
        set_(self, "motor_us", vec(self.motor_us, 4, "motor_us"))
        q = np.array(self.quaternion_wxyz, dtype=float).reshape(-1)
        norm = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
        if not (np.isfinite(norm) and norm > 0):
            raise ValueError("quaternion_wxyz must be a finite non-zero (4,) array")
        q = q / norm
        q.setflags(write=False)
        set_(self, "quaternion_wxyz", q)

    @classmethod
    def from_vector(cls, x: np.ndarray) -> PlantState:
        """The state from the plant's (17+,) state vector (position, velocity,
        quaternion, rates, motors): the same checks as the constructor, made on the
        whole vector at once (the constructor's five separate checks were a tenth of a
        simulated tick)."""
        x = np.array(x[:17], dtype=float)
        q = x[6:10]
        norm = math.sqrt(float(q.dot(q)))
        if not (x.shape == (17,) and np.isfinite(x).all() and norm > 0):
            return cls(x[0:3], x[3:6], q, x[10:13], x[13:17])  # (which says what is wrong)
        q /= norm
        x.setflags(write=False)  # before the views are taken: they are read-only too
        parts = (x[0:3], x[3:6], x[6:10], x[10:13], x[13:17])
        state = object.__new__(cls)
        for f, part in zip(dataclasses.fields(cls), parts, strict=True):
            object.__setattr__(state, f.name, part)
        return state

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


# -- dynamics ---------------------------------------------------------------------------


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
    inv_tau = 1.0 / float(config.motor_lag_s)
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
        self._tau_m = float(config.motor_lag_s)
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
        self._delay_s = float(config.motor_delay_s)
        # Commands given but not yet in effect: (time they take effect, command). Until
        # the first takes effect the motors hold what they were doing at the start.
        self._in_flight: deque[tuple[float, tuple[float, float, float, float]]] = deque()
        self._held = tuple(min(max(float(v), self._u_min), self._u_max)
                           for v in self._x[13:17])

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
        return PlantState.from_vector(self._x)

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
        s = finite_vector(scale, 4, "scale")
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
        sub-steps for you). With a motor delay the commands take effect ``motor_delay_s``
        later, and the step is split where they do.
        """
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if self._delay_s > 0:
            self._advance_delayed(dt, self._commands(motor_commands_us), dt)
            return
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
        u = self._commands(motor_commands_us)  # validate once, not n times
        if self._delay_s > 0:
            self._advance_delayed(duration_s, u, physics_dt)
            return
        n = max(1, math.ceil(duration_s / physics_dt - 1e-9))
        dt = duration_s / n
        for _ in range(n):
            self._step(dt, u)

    def _advance_delayed(self, duration_s: float, u: tuple[float, float, float, float],
                         physics_dt: float) -> None:
        """Give ``u`` now, to take effect ``motor_delay_s`` later, and integrate
        ``duration_s`` in pieces between the instants at which given commands take
        effect (each piece in equal steps <= ``physics_dt``)."""
        start = self.t_s
        self._in_flight.append((start + self._delay_s, u))
        end = start + duration_s
        t = start
        while t < end - _TIME_SLACK_S:
            while self._in_flight and self._in_flight[0][0] <= t + _TIME_SLACK_S:
                self._held = self._in_flight.popleft()[1]
            switch = self._in_flight[0][0] if self._in_flight else math.inf
            piece_end = end if switch >= end - _TIME_SLACK_S else switch
            n = max(1, math.ceil((piece_end - t) / physics_dt - 1e-9))
            dt = (piece_end - t) / n
            for _ in range(n):
                self._step(dt, self._held)
            t = piece_end
        self.t_s = end  # the pieces' float sums, not a drift of their own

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
