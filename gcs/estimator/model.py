"""The identified model: per-axis linear regressors (eqs. 4-6) and their parameters.

The rotational dynamics about each body axis (FRD, rad/s) are modelled as

    p_dot = Ar*p + sum_i Br_i * u_i + Dr        (roll,  eq. 4)
    q_dot = Ap*q + sum_i Bp_i * u_i + Dp        (pitch, eq. 5)
    r_dot = Ay*r + sum_i By_i * u_i + Dy        (yaw,   eq. 6)

with u_i the motor commands in PWM microseconds, A in 1/s and B in rad/s^2/us.
The bias D (trim, model error) is a zero-frequency term that FTR cannot estimate;
the estimators remove it instead (see ``gcs.estimator.ftr``).

Which terms appear in which axis is data, not code: a ``RegressionModel`` is a list
of regressor names per axis. The paper's plus frame uses two motors per roll/pitch
axis (``Br`` = motor 2, ``Cr`` = motor 4, ``Bp`` = motor 1, ``Cp`` = motor 3); an X
frame uses all four motors in every axis. The drag term (``Ar``...) can be dropped,
as the paper does in its later tests.

``ModelParams`` is the one parameter-set type shared by the estimators, the NDI law
(``gcs.controller.ndi``) and the vehicle's parameter store.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

AXES = ("roll", "pitch", "yaw")
RATE_SIGNALS = ("p", "q", "r")
MOTOR_SIGNALS = ("u1", "u2", "u3", "u4")
SIGNALS = RATE_SIGNALS + MOTOR_SIGNALS
"""Every signal a sample carries, in the column order used throughout the core."""

SIGNAL_INDEX = {name: i for i, name in enumerate(SIGNALS)}

MAX_RATE_RAD_S = 35.0
"""Beyond any gyro's range: a sample with a larger rate is a decoding error, not flight."""
PWM_RANGE_US = (800.0, 2200.0)
"""Motor commands outside this range are not PWM: such a sample is refused."""
FRAMES = ("plus", "x")
DAMPING_UNIT = "1/s"
EFFECTIVENESS_UNIT = "rad/s^2 per us"


@dataclass(frozen=True)
class AxisModel:
    """One axis's regression: ``d(output)/dt = sum(param_k * regressor_k)``.

    ``parameters[k]`` names the coefficient of ``regressors[k]``.
    """

    axis: str
    output: str
    regressors: tuple[str, ...]
    parameters: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.axis not in AXES:
            raise ValueError(f"unknown axis {self.axis!r}; expected one of {AXES}")
        if self.output not in RATE_SIGNALS:
            raise ValueError(f"output must be a body rate {RATE_SIGNALS}, got {self.output!r}")
        if len(self.regressors) != len(self.parameters) or not self.regressors:
            raise ValueError("an axis needs one parameter name per regressor, at least one")
        unknown = [r for r in self.regressors if r not in SIGNAL_INDEX]
        if unknown:
            raise ValueError(f"unknown regressor signal(s) {unknown}; expected from {SIGNALS}")
        if len(set(self.regressors)) != len(self.regressors):
            raise ValueError(f"repeated regressor in {self.regressors}")

    @property
    def output_index(self) -> int:
        return SIGNAL_INDEX[self.output]

    @property
    def motor_parameters(self) -> tuple[str, ...]:
        """The effectiveness terms: coefficients of motor commands (rad/s^2 per us)."""
        return tuple(p for r, p in zip(self.regressors, self.parameters, strict=True)
                     if r in MOTOR_SIGNALS)

    @property
    def damping_parameters(self) -> tuple[str, ...]:
        """The damping terms: coefficients of body rates (1/s)."""
        return tuple(p for r, p in zip(self.regressors, self.parameters, strict=True)
                     if r in RATE_SIGNALS)

    def is_motor_parameter(self, name: str) -> bool:
        return name in self.motor_parameters

    @property
    def regressor_indices(self) -> tuple[int, ...]:
        return tuple(SIGNAL_INDEX[r] for r in self.regressors)


@dataclass(frozen=True)
class RegressionModel:
    """The regressors of every identified axis, for one frame type."""

    frame: str
    axes: tuple[AxisModel, ...]

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ValueError(f"unknown frame {self.frame!r}; expected one of {FRAMES}")
        names = [a.axis for a in self.axes]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"each axis at most once, at least one: {names}")

    def axis(self, name: str) -> AxisModel:
        for a in self.axes:
            if a.axis == name:
                return a
        raise KeyError(name)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p for a in self.axes for p in a.parameters)

    @property
    def motor_parameters(self) -> tuple[str, ...]:
        """Every axis's effectiveness terms, in axis order."""
        return tuple(p for a in self.axes for p in a.motor_parameters)

    def axis_of(self, parameter: str) -> AxisModel:
        """The axis whose regression has ``parameter`` (KeyError if none)."""
        for a in self.axes:
            if parameter in a.parameters:
                return a
        raise KeyError(parameter)

    def select(self, axes: tuple[str, ...]) -> RegressionModel:
        """The same model restricted to ``axes`` (e.g. the paper's roll/pitch-only tests)."""
        return RegressionModel(self.frame, tuple(self.axis(a) for a in axes))


_DAMPING_NAME = {"roll": "Ar", "pitch": "Ap", "yaw": "Ay"}
_PLUS_MOTOR_NAMES = {
    # Paper's naming (eqs. 4-6): roll is served by P2 (Br) and P4 (Cr), pitch by P1 (Bp)
    # and P3 (Cp), yaw by all four (By1..By4).
    "roll": {"u2": "Br", "u4": "Cr"},
    "pitch": {"u1": "Bp", "u3": "Cp"},
    "yaw": {"u1": "By1", "u2": "By2", "u3": "By3", "u4": "By4"},
}
_X_PREFIX = {"roll": "Br", "pitch": "Bp", "yaw": "By"}


def _axis(axis: str, motor_names: dict[str, str], drag: bool) -> AxisModel:
    rate = RATE_SIGNALS[AXES.index(axis)]
    regressors = ((rate,) if drag else ()) + tuple(motor_names)
    parameters = ((_DAMPING_NAME[axis],) if drag else ()) + tuple(motor_names.values())
    return AxisModel(axis, rate, regressors, parameters)


def plus_model(drag: bool = True) -> RegressionModel:
    """The paper's plus-frame model, eqs. (4)-(6)."""
    return RegressionModel("plus", tuple(_axis(a, _PLUS_MOTOR_NAMES[a], drag) for a in AXES))


def x_model(drag: bool = True) -> RegressionModel:
    """X frame: every motor enters every axis (parameters ``Br1..Br4``, ``Bp1..``, ``By1..``)."""
    axes = tuple(
        _axis(a, {m: f"{_X_PREFIX[a]}{i + 1}" for i, m in enumerate(MOTOR_SIGNALS)}, drag)
        for a in AXES
    )
    return RegressionModel("x", axes)


def model_for(frame: str, drag: bool = True) -> RegressionModel:
    """The regression model of a frame type (``"plus"`` or ``"x"``)."""
    if frame == "plus":
        return plus_model(drag)
    if frame == "x":
        return x_model(drag)
    raise ValueError(f"unknown frame {frame!r}; expected one of {FRAMES}")


@dataclass(frozen=True)
class ModelParams:
    """Damping and motor effectiveness of the three rotational axes.

    damping:        (3,) ``[Ar, Ap, Ay]`` in 1/s.
    effectiveness:  (3, 4) ``B[axis, motor]`` in rad/s^2 per PWM microsecond; rows are
                    roll, pitch, yaw; columns motors 1..4. A plus frame has zeros where
                    a motor does not serve an axis (e.g. ``B[roll, motor1]``).
    """

    damping: np.ndarray = field(default_factory=lambda: np.zeros(3))
    effectiveness: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))

    def __post_init__(self) -> None:
        damping = np.array(self.damping, dtype=float).reshape(-1)
        effectiveness = np.array(self.effectiveness, dtype=float)
        if damping.shape != (3,) or effectiveness.shape != (3, 4):
            raise ValueError(
                f"damping must be (3,), effectiveness (3, 4); got {damping.shape}, "
                f"{effectiveness.shape}"
            )
        if not (np.all(np.isfinite(damping)) and np.all(np.isfinite(effectiveness))):
            raise ValueError("model parameters must be finite")
        damping.setflags(write=False)
        effectiveness.setflags(write=False)
        object.__setattr__(self, "damping", damping)
        object.__setattr__(self, "effectiveness", effectiveness)

    # -- named access ------------------------------------------------------------------
    def value(self, model: RegressionModel, name: str) -> float:
        axis_index, column = _locate(model, name)
        if column is None:
            return float(self.damping[axis_index])
        return float(self.effectiveness[axis_index, column])

    def named(self, model: RegressionModel) -> dict[str, float]:
        """``{"Ar": ..., "Br": ...}`` for every parameter of ``model``."""
        return {name: self.value(model, name) for name in model.parameter_names}

    def with_values(self, model: RegressionModel, values: dict[str, float]) -> ModelParams:
        """A copy with the named parameters of ``model`` replaced."""
        damping = self.damping.copy()
        effectiveness = self.effectiveness.copy()
        for name, v in values.items():
            axis_index, column = _locate(model, name)
            if column is None:
                damping[axis_index] = v
            else:
                effectiveness[axis_index, column] = v
        return ModelParams(damping, effectiveness)

    @classmethod
    def from_named(cls, model: RegressionModel, values: dict[str, float]) -> ModelParams:
        return cls().with_values(model, values)

    def scaled_effectiveness(self, factor: float) -> ModelParams:
        """All B terms times ``factor`` (the learning flight starts at 0.5)."""
        return ModelParams(self.damping, self.effectiveness * factor)


def _locate(model: RegressionModel, name: str) -> tuple[int, int | None]:
    """(axis row, motor column or None for damping) of a parameter name."""
    for a in model.axes:
        if name in a.parameters:
            regressor = a.regressors[a.parameters.index(name)]
            row = AXES.index(a.axis)
            if regressor in RATE_SIGNALS:
                return row, None
            return row, MOTOR_SIGNALS.index(regressor)
    raise KeyError(f"parameter {name!r} is not in the {model.frame} model {model.parameter_names}")


PAPER_TRUTH = ModelParams(
    damping=[-0.36, -0.36, -0.30],
    effectiveness=[
        [0.0, -0.095, 0.0, 0.087],
        [-0.075, 0.0, 0.079, 0.0],
        # Eq. (1): motors 1, 3 (CW) share one sign, 2, 4 (CCW) the other. Magnitudes as
        # printed in the paper; signs from eq. (1) with the FRD yaw axis.
        [-0.0014, 0.0010, -0.0010, 0.0014],
    ],
)
"""The paper's identified plus-frame model: the simulated vehicle's default truth."""


ESTIMATE_STATUSES = ("ok", "warming_up", "unexcited", "not_excited", "feedback_dominated",
                     "restarting", "unexplained", "actuator_unknown")
"""Status names. Estimators carry them as integer codes into this tuple, and the
onboard-estimate wire format sends the same codes (``gcs.contract.estimates``).
``not_excited`` and ``feedback_dominated`` come from the closed-loop check against the
known excitation (``gcs.estimator.instrument``) or from what the data show
(``gcs.estimator.identify``), ``restarting`` from a restart after a change
(``gcs.estimator.change``), ``unexplained`` from a fit that does not explain held-out
data (``gcs.estimator.identify``), ``actuator_unknown`` from a live fit of a vehicle
being identified whose motors' lag and delay nobody gave and its data do not determine
yet (``gcs.server.identifier.judged``)."""
(OK, WARMING_UP, UNEXCITED, NOT_EXCITED, FEEDBACK_DOMINATED, RESTARTING, UNEXPLAINED,
 ACTUATOR_UNKNOWN) = range(8)
STATION_ONLY_STATUSES = ("actuator_unknown",)
"""Statuses only the station gives (its judgement of a live fit), never an onboard
estimator: not codes of the onboard-estimate wire format."""


@dataclass(frozen=True)
class AxisEstimate:
    """One axis's parameter estimates at one instant, with honest uncertainty.

    t:          time (s) of the data the estimate refers to.
    parameters: parameter names, as in the axis's ``AxisModel``.
    values:     (s,) estimates; always finite. While ``status`` is not ``"ok"`` they
                are the last good estimate (or the prior) and must not be trusted.
    sigmas:     (s,) one-sigma standard errors; ``inf`` where the data cannot tell.
    status:     ``"warming_up"`` (too little data), ``"unexcited"`` (regressors not
                independent enough: the condition number is over the limit),
                ``"not_excited"`` / ``"feedback_dominated"`` (the check against the known
                excitation, when one is made), ``"restarting"`` (re-identifying after a
                change) or ``"ok"``.
    condition:  condition number of the column-normalized information matrix.
    fit_error:  RMS equation error of the fit, rad/s^2 (time-domain equivalent).
    """

    axis: str
    t: float
    parameters: tuple[str, ...]
    values: np.ndarray
    sigmas: np.ndarray
    status: str
    condition: float
    fit_error: float
    excitation: object | None = None
    """The check against the known excitation (``gcs.estimator.instrument``), if made."""
    identification: object | None = None
    """What the identification of a vehicle that is not ours found of this axis
    (``gcs.estimator.identify.AxisIdentification``), when the estimate is its fit."""

    def __post_init__(self) -> None:
        values = np.array(self.values, dtype=float).reshape(-1)
        sigmas = np.array(self.sigmas, dtype=float).reshape(-1)
        if values.shape != (len(self.parameters),) or sigmas.shape != values.shape:
            raise ValueError("values and sigmas need one entry per parameter")
        # on Python floats: a handful of numbers, checked 150 times a second live
        if not all(map(math.isfinite, values.tolist())) or any(map(math.isnan,
                                                                   sigmas.tolist())):
            raise ValueError("an estimate is never NaN")
        if self.status not in ESTIMATE_STATUSES:
            raise ValueError(f"status must be one of {ESTIMATE_STATUSES}")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "sigmas", sigmas)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def named(self) -> dict[str, float]:
        return dict(zip(self.parameters, self.values.tolist(), strict=True))

    def named_sigmas(self) -> dict[str, float]:
        return dict(zip(self.parameters, self.sigmas.tolist(), strict=True))


def params_from_estimates(
    model: RegressionModel, estimates: list[AxisEstimate], base: ModelParams
) -> ModelParams:
    """``base`` with every trusted (``status == "ok"``) estimate written in."""
    values: dict[str, float] = {}
    for est in estimates:
        if est.ok:
            values.update(est.named())
    return base.with_values(model, values)


def latest_estimates(
    model: RegressionModel, t: float, solution, held: list[np.ndarray]
) -> list[AxisEstimate]:
    """``AxisEstimate``s from the last row of an estimator's per-axis solution.

    ``solution`` has per-axis lists ``values``, ``sigmas``, ``status`` (codes into
    ``ESTIMATE_STATUSES``), ``condition`` and ``fit_error`` with the instants as rows.
    ``held`` (one array per axis) is updated in place with each trusted fit and is
    what an untrusted axis reports.
    """
    out = []
    for i, axis in enumerate(model.axes):
        status = int(solution.status[i][-1])
        if status == OK:
            held[i] = np.array(solution.values[i][-1], dtype=float)
        out.append(
            AxisEstimate(
                axis=axis.axis,
                t=float(t),
                parameters=axis.parameters,
                values=held[i],
                sigmas=solution.sigmas[i][-1],
                status=ESTIMATE_STATUSES[status],
                condition=float(solution.condition[i][-1]),
                fit_error=float(solution.fit_error[i][-1]),
            )
        )
    return out


@dataclass(frozen=True)
class EstimateHistory:
    """Every axis's estimates at each publish instant of a batch run (FTR or RLS).

    t:              (K,) time the estimates refer to (s).
    raw_index:      (K,) index of the input sample after which each was taken.
    values, sigmas: per axis (K, s); status per axis (K,) strings; condition and
                    fit_error per axis (K,). ``model.axes`` and their ``parameters``
                    name them.
    """

    model: RegressionModel
    t: np.ndarray
    raw_index: np.ndarray
    values: list[np.ndarray]
    sigmas: list[np.ndarray]
    status: list[np.ndarray]
    condition: list[np.ndarray]
    fit_error: list[np.ndarray]
    accepted_samples: int
    rejected_samples: int

    def axis_index(self, axis: str) -> int:
        return [a.axis for a in self.model.axes].index(axis)

    def final(self) -> list[AxisEstimate]:
        """The last published estimate of every axis."""
        if self.t.size == 0:
            raise ValueError("no estimates were published (too few usable samples)")
        return [
            AxisEstimate(
                axis=a.axis,
                t=float(self.t[-1]),
                parameters=a.parameters,
                values=self.values[i][-1],
                sigmas=self.sigmas[i][-1],
                status=str(self.status[i][-1]),
                condition=float(self.condition[i][-1]),
                fit_error=float(self.fit_error[i][-1]),
            )
            for i, a in enumerate(self.model.axes)
        ]
