"""The vehicle's parameters as the MAVLink contract names them (DESIGN.md section 5).

Every parameter has a name (at most 16 ASCII characters, the PARAM_* ``param_id``),
a default, a range and a description; integer parameters hold whole numbers. The
vehicle refuses a set outside the range and answers with the value it keeps, then a
STATUSTEXT that starts with ``PARAM_REASON_PREFIX`` and says why.

The model parameters are one per identified term of the frame's regression model,
``model_param_name("Br") == "NDI_BR"``; they are *staged*: writing them changes what
is read back, not what the NDI flies, until ``NDI_COMMIT`` is written 1, which checks
the staged model and applies all of it at once or none of it. ``NDI_COMMIT`` then
reads back the number of commits applied so far (a station can verify that its commit
landed), or -1 if the last commit was refused.

Both ends import this table: the simulated vehicle's parameter store is built from
it, the station reads names, ranges and defaults from it. Nothing else spells a
parameter name.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs.estimator.model import DAMPING_UNIT, EFFECTIVENESS_UNIT, ModelParams, RegressionModel

PARAM_ID_MAX_CHARS = 16
"""PARAM_* messages carry the name in a char[16]."""
PARAM_REASON_PREFIX = "PARAM "
"""How the vehicle's STATUSTEXT about a refused PARAM_SET starts."""
MODEL_PREFIX = "NDI_"

# -- names -------------------------------------------------------------------------------
COMMIT = "NDI_COMMIT"
KP_RP, KD_RP, KP_Y, KD_Y = "NDI_KP_RP", "NDI_KD_RP", "NDI_KP_Y", "NDI_KD_Y"
KI_RP, KI_Y = "NDI_KI_RP", "NDI_KI_Y"
EXC_ENABLE = "EXC_ENABLE"
EXC_AMP_RP = "EXC_AMP_RP"
EXC_AMP_Y = "EXC_AMP_Y"
EXC_AXES = "EXC_AXES"
EXC_PERIOD = "EXC_PERIOD"
EXC_FMIN = "EXC_FMIN"
EXC_FMAX = "EXC_FMAX"
FTR_ADAPT = "FTR_ADAPT"
FTR_LAMBDA = "FTR_LAMBDA"
SYS_FAILURE_EN = "SYS_FAILURE_EN"
FAIL_MOT_SCALE = "FAIL_MOT_SCALE"

MODEL_PARAM_RANGE = (-10.0, 10.0)


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    minimum: float
    maximum: float
    description: str
    integer: bool = False

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_ID_MAX_CHARS and self.name.isascii()):
            raise ValueError(f"parameter name {self.name!r}: 1..{PARAM_ID_MAX_CHARS} ASCII")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"{self.name}: default {self.default} outside its range")

    def accepts(self, value: float) -> bool:
        """Whether the vehicle keeps ``value`` (finite, in range)."""
        return value == value and self.minimum <= value <= self.maximum


FIXED_SPECS = (
    # Roll/pitch s^2 + 14.4 s + 64: wn = 8 rad/s, zeta = 0.9. With the vehicle's
    # 30 ms motors, 20 Hz gyro filter and two-tick sensing-to-output pipeline the rate
    # loop's gain margin is ~1.9 (it rings below 0.52 B); a model whose B is half the
    # truth doubles the loop gain: the limit cycle the paper's learning flight starts
    # from.
    ParamSpec(KP_RP, 64.0, 1.0, 400.0, "roll/pitch attitude gain Kp, 1/s^2 (eqs. 8-9)"),
    ParamSpec(KD_RP, 14.4, 0.5, 60.0, "roll/pitch rate gain Kd, 1/s (eqs. 8-9)"),
    ParamSpec(KP_Y, 4.0, 0.1, 100.0, "yaw attitude gain Kp, 1/s^2 (eq. 10)"),
    ParamSpec(KD_Y, 3.6, 0.1, 30.0, "yaw rate gain Kd, 1/s (eq. 10)"),
    ParamSpec(KI_RP, 40.0, 0.0, 300.0, "roll/pitch attitude integral gain, 1/s^3"),
    ParamSpec(KI_Y, 2.0, 0.0, 50.0, "yaw attitude integral gain, 1/s^3"),
    ParamSpec(COMMIT, 0.0, -1.0, 1.0, "write 1: apply the staged NDI_* model atomically",
              integer=True),
    ParamSpec(EXC_ENABLE, 0.0, 0.0, 1.0, "1: add the orthogonal multisine to the motors",
              integer=True),
    ParamSpec(EXC_AMP_RP, 40.0, 0.0, 200.0, "multisine amplitude on roll/pitch motors, us"),
    ParamSpec(EXC_AMP_Y, 60.0, 0.0, 200.0, "multisine amplitude when yaw is excited, us"),
    ParamSpec(EXC_AXES, 3.0, 1.0, 7.0, "excited axes, bitmask: 1 roll, 2 pitch, 4 yaw",
              integer=True),
    ParamSpec(EXC_PERIOD, 10.0, 2.0, 60.0, "multisine period T, s (harmonics of 1/T)"),
    ParamSpec(EXC_FMIN, 0.1, 0.01, 5.0, "lowest multisine frequency, Hz"),
    ParamSpec(EXC_FMAX, 1.5, 0.1, 10.0, "highest multisine frequency, Hz"),
    ParamSpec(FTR_ADAPT, 0.0, 0.0, 1.0, "1: onboard estimates stream into the NDI",
              integer=True),
    ParamSpec(FTR_LAMBDA, 0.999, 0.9, 1.0, "onboard FTR forgetting factor per sample"),
    ParamSpec(SYS_FAILURE_EN, 0.0, 0.0, 1.0, "1: allow MAV_CMD_INJECT_FAILURE",
              integer=True),
    ParamSpec(FAIL_MOT_SCALE, 0.7, 0.0, 1.0, "motor effectiveness under FAILURE_TYPE_WRONG"),
)
"""The parameters every vehicle of the contract has, whatever its frame."""

_FIXED = {s.name: s for s in FIXED_SPECS}


def model_param_name(parameter: str) -> str:
    """``"Br"`` -> ``"NDI_BR"``, ``"By1"`` -> ``"NDI_BY1"``."""
    return MODEL_PREFIX + parameter.upper()


def model_specs(model: RegressionModel, initial_model: ModelParams) -> tuple[ParamSpec, ...]:
    """The staged NDI model parameters of ``model``, defaulting to ``initial_model``."""
    specs = []
    for axis in model.axes:
        for name in axis.parameters:
            unit = DAMPING_UNIT if name in axis.damping_parameters else EFFECTIVENESS_UNIT
            specs.append(ParamSpec(
                model_param_name(name), initial_model.value(model, name), *MODEL_PARAM_RANGE,
                f"NDI model {name} ({unit}), staged until {COMMIT}"))
    return tuple(specs)


def parameter_table(model: RegressionModel, initial_model: ModelParams) -> dict[str, ParamSpec]:
    """Every parameter of a vehicle flying ``model``, in the vehicle's index order."""
    return {s.name: s for s in model_specs(model, initial_model) + FIXED_SPECS}


def default(name: str) -> float:
    """The default of a parameter every vehicle has (KeyError for model terms)."""
    return _FIXED[name].default


def spec(name: str) -> ParamSpec:
    """The spec of a parameter every vehicle has (KeyError for model terms)."""
    return _FIXED[name]


def value_or_default(params: dict[str, float], name: str) -> float:
    """``params[name]`` if the vehicle told it, else the contract's default."""
    value = params.get(name)
    return default(name) if value is None else float(value)


ESTIMATOR_PARAMETERS = (EXC_PERIOD, EXC_FMIN, EXC_FMAX, FTR_LAMBDA)
"""What the station needs to know before it can estimate as the vehicle does."""


def check_param_name(name: object) -> str | None:
    """Why ``name`` cannot be a parameter's name (None: it can)."""
    if not isinstance(name, str) or not 0 < len(name) <= PARAM_ID_MAX_CHARS:
        return f"a parameter name is 1..{PARAM_ID_MAX_CHARS} characters"
    if not all(33 <= ord(c) <= 126 for c in name):
        return "a parameter name is printable ASCII"
    return None


def check_heard_value(name: str, value: float) -> str | None:
    """Why a parameter value heard from a vehicle cannot be taken (None: it can): a bad
    name, a value that is not finite, or, for the contract's own parameters, one out of
    its range or not whole where it must be (model terms within their range)."""
    problem = check_param_name(name)
    if problem is not None:
        return problem
    if not (isinstance(value, int | float) and value == value
            and abs(value) != float("inf")):
        return f"{name}: not a finite number"
    known = _FIXED.get(name)
    if known is not None:
        if not known.accepts(value):
            return f"{name} = {value:g} outside [{known.minimum:g}, {known.maximum:g}]"
        if known.integer and value != round(value):
            return f"{name} = {value:g} is not a whole number"
    elif name.startswith(MODEL_PREFIX):
        low, high = MODEL_PARAM_RANGE
        if not low <= value <= high:
            return f"{name} = {value:g} outside the model's range [{low:g}, {high:g}]"
    return None
