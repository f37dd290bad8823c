"""How each autopilot speaks the same MAVLink (docs/architecture.md §5, last paragraph):
which messages carry its body rates and motor commands, in which units; how its
parameters say the frame and number the motors; and what it lets a ground station do.

The station monitors three kinds of vehicle:

- ``contract``: this project's vehicle (``gcs sim``, a vehicle running its firmware):
  HIGHRES_IMU and SERVO_OUTPUT_RAW of one control tick share ``time_usec``; it has
  the contract's parameters (NDI_*, EXC_*, FTR_*), so every operator action.
- ``ardupilot`` (HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA): body rates in
  RAW_IMU (primary gyro, mrad/s, ``time_usec``), else SCALED_IMU / SCALED_IMU2 /
  SCALED_IMU3 (mrad/s, ``time_boot_ms``), else ATTITUDE's rollspeed... (rad/s, ms);
  motors in SERVO_OUTPUT_RAW (us, ``time_usec`` modulo 2**32, the same clock). Frame
  from FRAME_CLASS / FRAME_TYPE (FRAME before 3.5), output channels from
  SERVOn_FUNCTION (33..36: motors 1..4). No NDI to push into, no multisine, and no
  MAV_CMD_INJECT_FAILURE.
- ``px4`` (MAV_AUTOPILOT_PX4): body rates in HIGHRES_IMU (rad/s), else ATTITUDE;
  motors in ACTUATOR_OUTPUT_STATUS (us for PWM outputs, uint64 ``time_usec``), else
  SERVO_OUTPUT_RAW. Frame from the control allocation's rotor geometry (CA_AIRFRAME
  = 0, CA_ROTOR_COUNT = 4, CA_ROTORn_PX / _PY / _KM, PX4 1.13+) or the airframe
  number SYS_AUTOSTART (4xxx quad X, 5xxx quad plus); output channels from
  PWM_MAIN_FUNCn (101..104: motors 1..4). Its own MAV_CMD_INJECT_FAILURE when
  SYS_FAILURE_EN = 1 (PX4 documents it for simulation).

A third-party vehicle's rates and motors are sampled at their own times, not in one
tick: the station pairs each rate sample with the latest motor command at or before
it (``pairing = "hold"``), as the offline readers do (``gcs.logs.binary``).

Motor numbering: ArduPilot and PX4 number a quad alike (X: 1 front-right CCW, 2
rear-left CCW, 3 front-left CW, 4 rear-right CW; plus: 1 right CCW, 2 left CCW, 3
front CW, 4 rear CW). Our X frame is numbered so; our plus frame is the paper's (P1
rear, P2 right, P3 front, P4 left), so an autopilot's plus motors 4, 1, 3, 2 are our
1..4. The mapping is not a table of names: each layout is matched by geometry and
spin (``gcs.controller.frames.match_rotors``), so a PX4 airframe's own rotor
positions decide.

Pure data and functions (no I/O, no pymavlink): the log readers use the same knowledge.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from gcs.controller.frames import match_rotors

MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

CONTRACT, ARDUPILOT, PX4, UNKNOWN = "contract", "ardupilot", "px4", "unknown"
ACTIONS = ("excitation", "adaptive", "fault", "push")
"""The operator's actions, as ``OperatorActions`` names them."""
N_MOTORS = 4
FAILURE_TYPE_OFF = 1
FAILURE_TYPE_WRONG = 4
"""MAVLink's FAILURE_TYPE (MAV_CMD_INJECT_FAILURE param2) as numbers: the log readers
import this module, and they do not load pymavlink (``gcs.contract.commands`` has the
same values from the dialect)."""


# -- messages ----------------------------------------------------------------------------
@dataclass(frozen=True)
class RateMessage:
    """A message that carries the body rates: its time field and its scale to us, the
    rate fields and their scale to rad/s, and the field naming its IMU (None: one)."""

    name: str
    time_field: str
    time_scale_us: int
    fields: tuple[str, str, str]
    scale_rad_s: float
    instance_field: str | None = None


@dataclass(frozen=True)
class MotorMessage:
    """A message that carries motor commands (PWM us): its time field (modulo 2**32
    when 32-bit), how channel n (1-based) is read, and the port field (None: one)."""

    name: str
    time_field: str
    time_bits: int
    channel_field: str  # "servo{n}_raw" or "actuator" (an array, 0-based)
    port_field: str | None = None

    def channel(self, msg, n: int) -> float:
        """Channel ``n`` (1-based) of a pymavlink message of this kind."""
        if self.channel_field == "actuator":
            values = msg.actuator
            return float(values[n - 1]) if n <= len(values) else math.nan
        return float(getattr(msg, self.channel_field.format(n=n), math.nan))

    @property
    def channels(self) -> int:
        return 32 if self.channel_field == "actuator" else 16


_GYRO = ("xgyro", "ygyro", "zgyro")
RATE_MESSAGES = {m.name: m for m in (
    RateMessage("HIGHRES_IMU", "time_usec", 1, _GYRO, 1.0, "id"),
    RateMessage("RAW_IMU", "time_usec", 1, _GYRO, 1e-3, "id"),
    RateMessage("SCALED_IMU", "time_boot_ms", 1000, _GYRO, 1e-3),
    RateMessage("SCALED_IMU2", "time_boot_ms", 1000, _GYRO, 1e-3),
    RateMessage("SCALED_IMU3", "time_boot_ms", 1000, _GYRO, 1e-3),
    RateMessage("ATTITUDE", "time_boot_ms", 1000, ("rollspeed", "pitchspeed", "yawspeed"),
                1.0),
)}
"""Every message a rate sample can come from (gyro fields of RAW_IMU and SCALED_IMU*
are mrad/s; HIGHRES_IMU and ATTITUDE rad/s)."""
MOTOR_MESSAGES = {m.name: m for m in (
    MotorMessage("SERVO_OUTPUT_RAW", "time_usec", 32, "servo{n}_raw", "port"),
    MotorMessage("ACTUATOR_OUTPUT_STATUS", "time_usec", 64, "actuator"),
)}


@dataclass(frozen=True)
class Autopilot:
    """One autopilot's dialect (module docstring).

    rate_messages / motor_messages: in order of preference; pairing: ``same_tick``
    (the contract) or ``hold``; telemetry_rate_hz: what the station asks it to stream
    its rate and motor messages at (MAV_CMD_SET_MESSAGE_INTERVAL; None: it streams
    every control tick already and is not asked).
    """

    key: str
    name: str
    rate_messages: tuple[str, ...]
    motor_messages: tuple[str, ...]
    pairing: str
    telemetry_rate_hz: float | None


AUTOPILOTS = {a.key: a for a in (
    Autopilot(CONTRACT, "this project's vehicle", ("HIGHRES_IMU",), ("SERVO_OUTPUT_RAW",),
              "same_tick", None),
    Autopilot(ARDUPILOT, "ArduPilot",
              ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "ATTITUDE"),
              ("SERVO_OUTPUT_RAW",), "hold", 50.0),
    Autopilot(PX4, "PX4", ("HIGHRES_IMU", "ATTITUDE"),
              ("ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW"), "hold", 100.0),
    Autopilot(UNKNOWN, "an unknown autopilot",
              ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU", "ATTITUDE"),
              ("ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW"), "hold", None),
)}

CONTRACT_MARKERS = ("EXC_ENABLE", "NDI_COMMIT", "FTR_LAMBDA")
"""Parameters only this project's vehicle has: a list holding them speaks the contract."""


def autopilot_of(mav_autopilot: int | None, params: Mapping[str, float] = ()) -> Autopilot:
    """The dialect of a vehicle whose HEARTBEAT names ``mav_autopilot`` (None: not
    heard yet) and whose parameters are ``params``: the contract's wherever its
    parameters are there (a companion computer may run our firmware beside any
    autopilot), else ArduPilot's or PX4's by the HEARTBEAT, else unknown."""
    if all(name in params for name in CONTRACT_MARKERS):
        return AUTOPILOTS[CONTRACT]
    if mav_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return AUTOPILOTS[ARDUPILOT]
    if mav_autopilot == MAV_AUTOPILOT_PX4:
        return AUTOPILOTS[PX4]
    if mav_autopilot in (None, MAV_AUTOPILOT_GENERIC) and not params:
        return AUTOPILOTS[CONTRACT]  # the contract's vehicle until it says otherwise
    return AUTOPILOTS[UNKNOWN]


def heartbeat_dialect(mav_autopilot: int | None) -> Autopilot | None:
    """ArduPilot's or PX4's dialect by the HEARTBEAT's autopilot field alone (None for
    any other: the parameters decide, ``autopilot_of``)."""
    return {MAV_AUTOPILOT_ARDUPILOTMEGA: AUTOPILOTS[ARDUPILOT],
            MAV_AUTOPILOT_PX4: AUTOPILOTS[PX4]}.get(mav_autopilot)


# -- the frame -----------------------------------------------------------------------------
def _layout(angles_deg: tuple[float, ...], ccw: tuple[bool, ...]) -> tuple[np.ndarray, ...]:
    a = np.radians(angles_deg)
    return np.column_stack([np.cos(a), np.sin(a)]), np.array(ccw)


# Motor directions (deg from the nose, positive to the right) and spins, in the
# autopilot's motor order: ArduPilot's AP_MotorsMatrix and PX4's quad_x / quad_plus
# geometries agree.
QUAD_PLUS = _layout((90.0, -90.0, 0.0, 180.0), (True, True, False, False))
QUAD_X = _layout((45.0, -135.0, -45.0, 135.0), (True, True, False, False))

ARDUPILOT_FRAME_TYPES = {0: QUAD_PLUS, 1: QUAD_X}
"""ArduCopter FRAME (<= 3.4) and FRAME_TYPE (3.5+) values of a quad laid out as ours."""
ARDUPILOT_OTHER_TYPES = {
    2: "V", 3: "H", 4: "V-tail", 5: "A-tail", 10: "Y6B", 11: "Y6F", 12: "BetaFlight X",
    13: "DJI X", 14: "clockwise X", 15: "I", 18: "BetaFlight X reversed", 19: "Y4",
}
ARDUPILOT_FRAME_CLASSES = {
    0: "undefined", 1: "quad", 2: "hexa", 3: "octa", 4: "octaquad", 5: "Y6", 6: "heli",
    7: "tri", 8: "single copter", 9: "coax copter", 10: "bicopter", 11: "dual heli",
    12: "dodecahexa", 13: "heli quad", 14: "deca",
}
ARDUPILOT_MOTOR_FUNCTION = 33
"""SERVOn_FUNCTION of motor 1 (motor k: 32 + k)."""
PX4_MOTOR_FUNCTION = 101
"""PWM_MAIN_FUNCn of motor 1 (motor k: 100 + k)."""
PX4_AIRFRAME_RANGES = ((4000, 4999, QUAD_X, "quad X"), (5000, 5999, QUAD_PLUS, "quad plus"))
"""SYS_AUTOSTART ranges of PX4's quadrotor airframes (before control allocation)."""


@dataclass(frozen=True)
class VehicleFrame:
    """What a vehicle's parameters say of its frame.

    frame: ``"plus"``, ``"x"`` or None (unknown). channels: for each of our motors 1..4
    (``gcs.controller.frames`` numbering), the output channel (1-based) that drives it.
    source: where that came from, in words; problem: why the frame is unknown, or None.
    """

    frame: str | None
    channels: tuple[int, int, int, int] = (1, 2, 3, 4)
    source: str = ""
    problem: str | None = None

    def motors(self, outputs: np.ndarray) -> np.ndarray:
        """Our motors u1..u4 from the outputs, (..., n channels) -> (..., 4)."""
        return np.asarray(outputs)[..., [c - 1 for c in self.channels]]


def _unknown(problem: str) -> VehicleFrame:
    return VehicleFrame(None, problem=problem)


def ardupilot_frame(params: Mapping[str, float], where: str = "parameter") -> VehicleFrame:
    """ArduPilot's FRAME_CLASS (1 = quad) / FRAME_TYPE, or FRAME before 3.5; motor
    outputs from SERVOn_FUNCTION. ``where`` names the parameters' origin in the texts."""
    if "FRAME_CLASS" in params:
        frame_class = int(params["FRAME_CLASS"])
        if frame_class != 1:
            name = ARDUPILOT_FRAME_CLASSES.get(frame_class, "unknown")
            return _unknown(f"{where} FRAME_CLASS = {frame_class} ({name}) is not a "
                            f"quadrotor; frame unknown")
        if "FRAME_TYPE" not in params:
            return _unknown(f"{where} FRAME_CLASS = 1 (quad) but no FRAME_TYPE; "
                            f"frame unknown")
        key = "FRAME_TYPE"
    elif "FRAME" in params:
        key = "FRAME"
    else:
        return _unknown("no FRAME_CLASS / FRAME_TYPE or FRAME parameter")
    value = int(params[key])
    layout = ARDUPILOT_FRAME_TYPES.get(value)
    if layout is None:
        name = ARDUPILOT_OTHER_TYPES.get(value, "unknown")
        return _unknown(f"{where} {key} = {value} ({name}) is neither plus nor X as "
                        f"numbered here; frame unknown (give it with --frame)")
    return _with_outputs(layout, f"{where} {key} = {value}", params, "SERVO{}_FUNCTION",
                         ARDUPILOT_MOTOR_FUNCTION, where)


def px4_frame(params: Mapping[str, float], where: str = "parameter") -> VehicleFrame:
    """PX4's rotor geometry (CA_ROTORn_PX / _PY / _KM, KM > 0 counter-clockwise), else
    its airframe number SYS_AUTOSTART; motor outputs from PWM_MAIN_FUNCn."""
    if "CA_AIRFRAME" in params and "CA_ROTOR_COUNT" in params:
        if int(params["CA_AIRFRAME"]) != 0:
            return _unknown(f"{where} CA_AIRFRAME = {int(params['CA_AIRFRAME'])} is not a "
                            f"multicopter; frame unknown")
        count = int(params["CA_ROTOR_COUNT"])
        names = [(f"CA_ROTOR{i}_PX", f"CA_ROTOR{i}_PY", f"CA_ROTOR{i}_KM") for i in range(4)]
        if count != N_MOTORS or not all(n in params for row in names for n in row):
            return _unknown(f"{where} CA_ROTOR_COUNT = {count}: not a quadrotor's "
                            f"geometry; frame unknown")
        xy = np.array([[params[px], params[py]] for px, py, _ in names], dtype=float)
        ccw = np.array([params[km] > 0 for _, _, km in names])
        return _with_outputs((xy, ccw), f"{where} CA_ROTOR0..3 geometry", params,
                             "PWM_MAIN_FUNC{}", PX4_MOTOR_FUNCTION, where)
    if "SYS_AUTOSTART" in params:
        number = int(params["SYS_AUTOSTART"])
        for low, high, layout, name in PX4_AIRFRAME_RANGES:
            if low <= number <= high:
                return _with_outputs(layout, f"{where} SYS_AUTOSTART = {number} ({name})",
                                     params, "PWM_MAIN_FUNC{}", PX4_MOTOR_FUNCTION, where)
        return _unknown(f"{where} SYS_AUTOSTART = {number} is not a quadrotor airframe "
                        f"known here (no CA_ROTOR geometry); frame unknown")
    return _unknown("no CA_ROTOR geometry or SYS_AUTOSTART parameter")


def _with_outputs(layout: tuple[np.ndarray, np.ndarray], source: str,
                  params: Mapping[str, float], function_name: str, motor1: int,
                  where: str) -> VehicleFrame:
    """The layout matched to our frames, with each motor's output channel."""
    match = match_rotors(*layout)
    if match is None:
        return _unknown(f"{source}: the rotors are laid out or spin unlike our plus and X "
                        f"frames; frame unknown")
    functions = {n: int(params[function_name.format(n)]) for n in range(1, 17)
                 if function_name.format(n) in params}
    if functions:
        output_of = {f - motor1 + 1: n for n, f in sorted(functions.items(), reverse=True)
                     if motor1 <= f < motor1 + N_MOTORS}
        missing = [m for m in range(1, N_MOTORS + 1) if m not in output_of]
        if missing:
            return _unknown(f"{where} {function_name.format('n')}: no output drives motor"
                            f"{'s' if len(missing) > 1 else ''} "
                            f"{', '.join(map(str, missing))}; motor outputs unknown")
        outputs = f"; motors on outputs {', '.join(str(output_of[m]) for m in range(1, 5))}"
    else:
        output_of = {m: m for m in range(1, N_MOTORS + 1)}
        outputs = ""
    channels = tuple(output_of[m] for m in match.order)
    return VehicleFrame(match.frame, channels, f"frame {match.frame} from {source}{outputs}")


def vehicle_frame(autopilot: Autopilot, params: Mapping[str, float],
                  configured: str) -> VehicleFrame:
    """The frame of a vehicle of ``autopilot``: the contract's vehicle flies the frame
    the station is configured for (its parameters do not say), the others say it."""
    if autopilot.key == CONTRACT:
        return VehicleFrame(configured, source=f"frame {configured} (the station's setting)")
    if autopilot.key == ARDUPILOT:
        return ardupilot_frame(params)
    if autopilot.key == PX4:
        return px4_frame(params)
    return _unknown("an unknown autopilot does not say its frame")


# -- what the vehicle lets the operator do ---------------------------------------------------
@dataclass(frozen=True)
class ActionState:
    """Whether an operator action is offered on this vehicle, and why not."""

    available: bool
    reason: str = ""


@dataclass(frozen=True)
class Capabilities:
    """What the vehicle can do: each action of ``ACTIONS`` offered or not (with why),
    and how it injects a fault (``fault_note``: shown with the confirmation)."""

    actions: dict[str, ActionState] = field(default_factory=dict)
    fault_note: str = ""
    fault_type: int = FAILURE_TYPE_WRONG
    """The MAV_CMD_INJECT_FAILURE failure type a fault sends (param2)."""

    def action(self, name: str) -> ActionState:
        return self.actions.get(name, ActionState(False, f"unknown action {name!r}"))


def capabilities(autopilot: Autopilot, params: Mapping[str, float],
                 params_known: bool) -> Capabilities:
    """The actions a vehicle of ``autopilot`` with ``params`` offers (module docstring).
    Until its parameters are known, nothing is offered: they say what it has."""
    if not params_known:
        waiting = ActionState(False, "waiting for the vehicle's parameters")
        return Capabilities(dict.fromkeys(ACTIONS, waiting))
    name = autopilot.name
    if autopilot.key == CONTRACT:
        return Capabilities(dict.fromkeys(ACTIONS, ActionState(True)),
                            "the vehicle scales the motor's output by FAIL_MOT_SCALE")
    no_excitation = ActionState(False, f"{name} flies no multisine of ours (no EXC_* "
                                       f"parameters): the excitation is this project's "
                                       f"vehicle's")
    no_adaptive = ActionState(False, f"{name} has no FTR_ADAPT: its controller does not "
                                     f"take our estimates")
    no_push = ActionState(False, f"no NDI to push into: {name} flies its own controller "
                                 f"(no NDI_* parameters)")
    actions = {"excitation": no_excitation, "adaptive": no_adaptive, "push": no_push}
    note, fault_type = "", FAILURE_TYPE_WRONG
    if autopilot.key == PX4:
        if "SYS_FAILURE_EN" not in params:
            actions["fault"] = ActionState(False, "this PX4 has no SYS_FAILURE_EN: no "
                                                  "failure injection")
        elif params["SYS_FAILURE_EN"] != 1:
            actions["fault"] = ActionState(
                False, f"PX4 refuses MAV_CMD_INJECT_FAILURE while SYS_FAILURE_EN = "
                       f"{params['SYS_FAILURE_EN']:g} (PX4 documents it for simulation)")
        else:
            actions["fault"] = ActionState(True)
            fault_type = FAILURE_TYPE_OFF
            note = ("PX4's own failure injection (MAV_CMD_INJECT_FAILURE, SYS_FAILURE_EN "
                    "= 1): the motor is switched off (FAILURE_TYPE_OFF), not scaled")
    elif autopilot.key == ARDUPILOT:
        actions["fault"] = ActionState(False, "ArduPilot does not implement "
                                              "MAV_CMD_INJECT_FAILURE")
    else:
        actions["fault"] = ActionState(False, f"{name}: no known failure injection")
    return Capabilities(actions, note, fault_type)


def capabilities_of_contract() -> Capabilities:
    """The contract's vehicle: every action."""
    return capabilities(AUTOPILOTS[CONTRACT], {}, True)
