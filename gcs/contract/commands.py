"""The commands of the MAVLink contract and their results (docs/architecture.md §5).

COMMAND_LONG(command, confirmation, param1..7) is always answered with
COMMAND_ACK(command, result), and so is COMMAND_INT (param1..4, x, y, z: the same
commands, x and y standing for param5 and param6). The commands the vehicle knows:

    MAV_CMD_INJECT_FAILURE (420)        param1 unit (101 = motor), param2 failure type,
                                        param3 motor 1..4 (0 = all); DENIED while
                                        SYS_FAILURE_EN = 0, UNSUPPORTED for other units
    MAV_CMD_SET_MESSAGE_INTERVAL (511)  param1 message id, param2 interval, us
                                        (-1 stops the message, 0 restores the default)
    MAV_CMD_REQUEST_MESSAGE (512)       param1 message id (e.g. AUTOPILOT_VERSION)
    MAV_CMD_COMPONENT_ARM_DISARM (400)  param1 1 arm, 0 disarm; a disarm is DENIED in
                                        the air unless param2 = ARM_DISARM_FORCE (21196)
    MAV_CMD_DO_SET_MODE (176)           param1 base mode (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                        set), param2 custom mode (``VEHICLE_MODES``)
    MAV_CMD_NAV_LAND (21)               land where it is (the LAND mode); DENIED disarmed

The failure types: FAILURE_TYPE_WRONG (4) scales the motor's output by
FAIL_MOT_SCALE, FAILURE_TYPE_OFF (1) cuts it, FAILURE_TYPE_OK (0) clears the failure.
A command addressed to another component of the vehicle's system (a camera, say) is
that component's to answer: the autopilot stays silent.
"""

from __future__ import annotations

from enum import IntEnum

from gcs.contract.dialect import mavlink

MAV_CMD_INJECT_FAILURE = mavlink.MAV_CMD_INJECT_FAILURE  # 420
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
MAV_CMD_REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE  # 512
MAV_CMD_COMPONENT_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM  # 400
MAV_CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE  # 176
MAV_CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
ARM_DISARM_FORCE = 21196
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air (motors stop)."""

FAILURE_UNIT_SYSTEM_MOTOR = mavlink.FAILURE_UNIT_SYSTEM_MOTOR  # 101
FAILURE_TYPE_OK = mavlink.FAILURE_TYPE_OK  # 0: clears the failure
FAILURE_TYPE_OFF = mavlink.FAILURE_TYPE_OFF  # 1: motor output cut
FAILURE_TYPE_WRONG = mavlink.FAILURE_TYPE_WRONG  # 4: output scaled by FAIL_MOT_SCALE
FAILURE_TYPES = tuple(range(mavlink.FAILURE_TYPE_ENUM_END))
FAILURE_MOTORS = (0, 1, 2, 3, 4)
"""Motor numbers for MAV_CMD_INJECT_FAILURE: 1..4, or 0 for all of them."""

MAX_MESSAGE_ID = 2**24 - 1  # MAVLink 2 message ids are 24-bit
COMMAND_PARAMS = 7


class MavResult(IntEnum):
    """MAV_RESULT (common.xml), so a result prints as its name."""

    ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink.MAV_RESULT_FAILED
    IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
    CANCELLED = 6  # in newer common.xml than the bundled dialect
    COMMAND_LONG_ONLY = mavlink.MAV_RESULT_COMMAND_LONG_ONLY
    COMMAND_INT_ONLY = mavlink.MAV_RESULT_COMMAND_INT_ONLY


_EXPLANATIONS = {
    (MAV_CMD_INJECT_FAILURE, MavResult.DENIED): "fault injection is disabled (SYS_FAILURE_EN = 0)",
    (MAV_CMD_INJECT_FAILURE, MavResult.UNSUPPORTED):
        "the vehicle injects motor failures only (FAILURE_UNIT_SYSTEM_MOTOR)",
    (MAV_CMD_REQUEST_MESSAGE, MavResult.UNSUPPORTED): "the vehicle cannot send that message",
    (MAV_CMD_SET_MESSAGE_INTERVAL, MavResult.UNSUPPORTED):
        "the vehicle does not stream that message",
    (MAV_CMD_COMPONENT_ARM_DISARM, MavResult.DENIED):
        "the vehicle disarms on the ground only (force: param2 = 21196)",
    (MAV_CMD_DO_SET_MODE, MavResult.DENIED): "the vehicle has no such mode",
    (MAV_CMD_NAV_LAND, MavResult.DENIED): "the vehicle is not flying (disarmed)",
}


def result_name(result: int) -> str:
    """``2`` -> ``"DENIED"``; an unknown code -> ``"RESULT_9"``."""
    try:
        return MavResult(result).name
    except ValueError:
        return f"RESULT_{int(result)}"


def command_name(command: int) -> str:
    """``420`` -> ``"MAV_CMD_INJECT_FAILURE"``; an unknown id -> ``"MAV_CMD_<id>"``."""
    entry = mavlink.enums.get("MAV_CMD", {}).get(int(command))
    return entry.name if entry is not None else f"MAV_CMD_{int(command)}"


def describe_result(command: int, result: int) -> str:
    """A one-line text for an operator: the result's name and, where we know it, why.

    ``describe_result(420, 2)`` -> ``"DENIED: fault injection is disabled
    (SYS_FAILURE_EN = 0)"``.
    """
    name = result_name(result)
    why = _EXPLANATIONS.get((int(command), int(result)))
    return f"{name}: {why}" if why else name


def as_result(result: int) -> int:
    """A ``MavResult`` when the code is known, else the plain int."""
    try:
        return MavResult(result)
    except ValueError:
        return int(result)
