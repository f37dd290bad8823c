"""The vehicle's parameters as the MAVLink contract names them (docs/architecture.md §5).

Every parameter has a name (at most 16 ASCII characters, the PARAM_* ``param_id``),
a default, a range and a description. Integer parameters hold whole numbers and
cross the wire as ``MAV_PARAM_TYPE_INT32``, the others as ``MAV_PARAM_TYPE_REAL32``
(``ParamSpec.param_type``). The vehicle refuses a set that is out of range, not a
number, not whole for an integer parameter, or of a read-only parameter; it answers
with the value it keeps, then a STATUSTEXT ``PARAM <name>=<value> <why>``
(``refusal_text``), so a station can tell a refusal of *its* request from another
client's.

Wire encoding. PARAM_VALUE and PARAM_SET carry every value in one float field. An
integer is put there *bytewise* (its int32 bytes reinterpreted as the float: 1
travels as the float whose bits are 0x00000001), the MAVLink default, which
QGroundControl and MAVSDK apply to every autopilot but ArduPilot, and which the
vehicle declares in AUTOPILOT_VERSION (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``).
ArduPilot casts instead (1 travels as 1.0): ``bytewise_encoding(autopilot)`` says
which a vehicle uses, ``encode_value`` / ``decode_value`` convert. A PARAM_SET is
read by the type it declares, so a client that sends an integer parameter as REAL32
1.0 (MAVProxy with any autopilot but PX4) still sets 1.

The model parameters are one per identified term of the frame's regression model,
``model_param_name("Br") == "NDI_BR"``; they are *staged*: writing them changes what
is read back, not what the NDI flies, until ``NDI_COMMIT`` is written 1.

``NDI_COMMIT`` is an idempotent trigger whose read-back says whether the staged
model is the one flown: it reads 1 while the staged ``NDI_*`` values are the model
the NDI flies, 0 while some differ (staged and not committed yet, or refused).
Writing 1 checks the staged model and applies all of it at once (it then reads 1),
or none of it (it keeps reading 0, and the STATUSTEXT says why); writing 1 while it
reads 1 applies nothing, so a client that sets and verifies (retrying while the echo
is not what it wrote) sees 1 echoed and never commits twice. Writing 0 changes
nothing: accepted while it reads 0, refused (with a reason) while it reads 1.
"Equal" is at float32, the precision the wire carries. ``NDI_COMMITS`` (read-only)
counts the commits applied since boot. A station's push therefore verifies its model
landed by reading the staged values back and ``NDI_COMMIT`` = 1
(``gcs.telemetry.params``).

Both ends import this table: the simulated vehicle's parameter store is built from
it, the station reads names, ranges, types and defaults from it. Nothing else spells
a parameter name.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from gcs.contract.dialect import mavlink, text_field
from gcs.estimator.model import DAMPING_UNIT, EFFECTIVENESS_UNIT, ModelParams, RegressionModel

PARAM_ID_MAX_CHARS = 16
"""PARAM_* messages carry the name in a char[16]."""
PARAM_REASON_PREFIX = "PARAM "
"""How the vehicle's STATUSTEXT about a refused PARAM_SET starts."""
MODEL_PREFIX = "NDI_"

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
_INTEGER_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "B", mavlink.MAV_PARAM_TYPE_INT8: "b",
    mavlink.MAV_PARAM_TYPE_UINT16: "H", mavlink.MAV_PARAM_TYPE_INT16: "h",
    mavlink.MAV_PARAM_TYPE_UINT32: "I", mavlink.MAV_PARAM_TYPE_INT32: "i",
}
"""The MAV_PARAM_TYPEs that fit the 4-byte field bytewise, with their struct formats."""
ENCODING_CAPABILITY = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
"""What the contract's vehicle declares in AUTOPILOT_VERSION.capabilities."""
COUNTER_MAX = float(2**31 - 1)

# -- names -------------------------------------------------------------------------------
COMMIT = "NDI_COMMIT"
COMMITS = "NDI_COMMITS"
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


def value_text(value: float, integer: bool = False) -> str:
    """A parameter value as the vehicle's refusal texts write it: the shortest text that
    reads back as the same float32 (``2.6``, ``900.0``), an integer without a point."""
    if integer and math.isfinite(value) and value == round(value):
        return str(int(value))
    with np.errstate(over="ignore"):
        return str(np.float32(value))


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    minimum: float
    maximum: float
    description: str
    integer: bool = False
    read_only: bool = False

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_ID_MAX_CHARS and self.name.isascii()):
            raise ValueError(f"parameter name {self.name!r}: 1..{PARAM_ID_MAX_CHARS} ASCII")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"{self.name}: default {self.default} outside its range")
        if self.integer and not all(float(v).is_integer() and abs(v) <= COUNTER_MAX
                                    for v in (self.default, self.minimum, self.maximum)):
            raise ValueError(f"{self.name}: an integer parameter has int32 default and range")

    @property
    def param_type(self) -> int:
        """Its MAV_PARAM_TYPE on the wire: INT32 for an integer (what MAVSDK reads as an
        int, PX4's one integer type), REAL32 otherwise."""
        return INT32 if self.integer else REAL32

    def accepts(self, value: float) -> bool:
        """Whether ``value`` is one this parameter can hold (finite, in range, whole
        for an integer); read-only or not."""
        return self.problem(value) is None

    def problem(self, value: float) -> str | None:
        """Why this parameter cannot hold ``value`` (None: it can), in the words of the
        vehicle's refusal (after ``<name>=<value> ``)."""
        if not (value == value and self.minimum <= value <= self.maximum):
            if value != value or abs(value) == math.inf:
                return "is not a finite number"
            return f"outside [{self.minimum}, {self.maximum}]"
        if self.integer and value != round(value):
            return "is not a whole number (an integer parameter)"
        return None

    def refusal(self, value: float) -> str | None:
        """Why the vehicle refuses to set this parameter to ``value`` (None: it keeps it)."""
        if self.read_only:
            return "is read-only"
        return self.problem(value)

    def text(self, value: float) -> str:
        return value_text(value, self.integer)


def refusal_text(name: str, value_shown: str, why: str) -> str:
    """The vehicle's STATUSTEXT for a refused PARAM_SET (after it, the old value comes
    back in PARAM_VALUE): ``PARAM EXC_AXES=2.6 is not a whole number ...``."""
    return f"{PARAM_REASON_PREFIX}{name}={value_shown} {why}"


def refusal_head(name: str, value_shown: str) -> str:
    """How the refusal of setting ``name`` to the value shown starts (a station matches
    it to its own request: another client's refusal names another value)."""
    return f"{PARAM_REASON_PREFIX}{name}={value_shown} "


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
    ParamSpec(COMMIT, 1.0, 0.0, 1.0, "write 1: apply the staged NDI_* model atomically; "
              "reads 1 while the staged model is the one flown", integer=True),
    ParamSpec(COMMITS, 0.0, 0.0, COUNTER_MAX, "NDI_* model commits applied since boot",
              integer=True, read_only=True),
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


def is_fixed(name: str) -> bool:
    """Whether ``name`` is one of the parameters every vehicle has (not a model term)."""
    return name in _FIXED


def param_type(name: str) -> int | None:
    """The MAV_PARAM_TYPE the contract gives ``name``: its spec's, REAL32 for a model
    term (``NDI_`` and not a fixed name), None for a name the contract does not know."""
    known = _FIXED.get(name)
    if known is not None:
        return known.param_type
    return REAL32 if name.startswith(MODEL_PREFIX) else None


def value_or_default(params: dict[str, float], name: str) -> float:
    """``params[name]`` if the vehicle told it, else the contract's default."""
    value = params.get(name)
    return default(name) if value is None else float(value)


EXCITATION_SHAPE = (EXC_PERIOD, EXC_FMIN, EXC_FMAX)
"""What makes the multisine's shape: its harmonics, the estimators' bins."""
ESTIMATOR_PARAMETERS = (*EXCITATION_SHAPE, FTR_LAMBDA)
"""What the station needs to know before it can estimate as the vehicle does."""


# -- the wire's float field ------------------------------------------------------------------
def is_integer_type(param_type: int) -> bool:
    return int(param_type) in _INTEGER_FORMATS


def bytewise_encoding(autopilot: int | None) -> bool:
    """Whether a vehicle whose HEARTBEAT names ``autopilot`` packs integers bytewise:
    every autopilot but ArduPilot (which casts), as QGroundControl and MAVSDK assume;
    None (not heard yet): the contract's vehicle, bytewise."""
    return autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def encode_value(value: float, param_type: int, bytewise: bool = True) -> float:
    """The float that carries ``value`` of ``param_type`` in PARAM_VALUE / PARAM_SET.

    Bytewise, an integer type puts the integer's bytes (little-endian, as MAVLink
    packs) in the float's; ``value`` must then be whole and fit the type (ValueError).
    Otherwise (REAL32, a cast, an unknown type) the value itself. (A few negative
    integers and ones near 2**31 pack to signalling-NaN patterns, which a float may
    not carry unchanged; the contract's integers are small and non-negative.)
    """
    fmt = _INTEGER_FORMATS.get(int(param_type))
    if fmt is None or not bytewise:
        return float(value)
    if not (math.isfinite(value) and value == round(value)):
        raise ValueError(f"{value!r} is not a whole number: it cannot travel as an integer")
    try:
        raw = struct.pack("<" + fmt, int(value))
    except struct.error:
        raise ValueError(f"{value:g} does not fit MAV_PARAM_TYPE {param_type}") from None
    return struct.unpack("<f", raw.ljust(4, b"\0"))[0]


def decode_value(raw: float, param_type: int, bytewise: bool = True) -> float:
    """The value a PARAM_VALUE / PARAM_SET float field carries (``encode_value``'s
    inverse). Cast integers are read as the float they are (a PARAM_SET of 2.6 for an
    integer parameter must be refused, not truncated)."""
    fmt = _INTEGER_FORMATS.get(int(param_type))
    if fmt is None or not bytewise:
        return float(raw)
    data = struct.pack("<f", raw)
    return float(struct.unpack("<" + fmt, data[:struct.calcsize(fmt)])[0])


def check_param_name(name: object) -> str | None:
    """Why ``name`` cannot be a parameter's name (None: it can)."""
    if not isinstance(name, str) or not 0 < len(name) <= PARAM_ID_MAX_CHARS:
        return f"a parameter name is 1..{PARAM_ID_MAX_CHARS} characters"
    if not all(33 <= ord(c) <= 126 for c in name):
        return "a parameter name is printable ASCII"
    return None


MAX_PARAMETERS = 1024
"""A list longer than this is no vehicle's: refused (and a bound on what is kept)."""


def read_param_value(param_id: object, param_value: object, param_type: object,
                     autopilot: int | None) -> tuple[str, float] | None:
    """A PARAM_VALUE's fields as the contract reads them, heard live or read back from a
    recording: the name (a char[16], str or bytes), the value decoded by the type it
    declares as ``autopilot`` packs integers (``bytewise_encoding``: the MAV_AUTOPILOT
    of the sender's HEARTBEAT, None if none was heard); None when the contract refuses
    it (a bad name, not finite, out of its range: ``check_heard_value``). The one
    reader of a PARAM_VALUE: ``heard_value`` on the link, ``gcs.logs.tlog`` on a tlog."""
    name = text_field(param_id)
    try:
        value = decode_value(float(param_value), int(param_type),
                             bytewise_encoding(autopilot))
    except (TypeError, ValueError, OverflowError):
        return None
    return None if check_heard_value(name, value) is not None else (name, value)


def heard_value(msg: object, autopilot: int | None) -> tuple[str, float] | None:
    """A PARAM_VALUE message's name and value (``read_param_value``); None for one the
    contract refuses."""
    try:
        fields = (msg.param_value, msg.param_type)
    except AttributeError:
        return None
    return read_param_value(getattr(msg, "param_id", ""), *fields, autopilot)


class HeardList:
    """PARAM_VALUEs heard by index (asked for or not) until a whole list is in: a new
    ``count`` starts another list."""

    def __init__(self) -> None:
        self._values: dict[int, tuple[str, float]] = {}
        self._count = 0

    def add(self, name: str, value: float, count: int, index: int) -> dict[str, float] | None:
        """The whole list, in index order, once its last value is in (else None).
        ValueError for a count or an index that no list has."""
        if not 0 < count <= MAX_PARAMETERS or not 0 <= index < count:
            raise ValueError(f"parameter {index} of {count}: no such list")
        if count != self._count:
            self._values, self._count = {}, count
        self._values[index] = (name, value)
        if len(self._values) < count:
            return None
        return dict(self._values[i] for i in sorted(self._values))

    def partial(self) -> dict[str, float]:
        """What has been heard of the current list."""
        return dict(self._values.values())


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
        why = known.problem(value)
        if why is not None:
            return f"{name} = {value:g} {why}"
    elif name.startswith(MODEL_PREFIX):
        low, high = MODEL_PARAM_RANGE
        if not low <= value <= high:
            return f"{name} = {value:g} outside the model's range [{low:g}, {high:g}]"
    return None
