"""The station's side of the MAVLink command protocol (COMMAND_LONG -> COMMAND_ACK).

The commands, their parameters and results are the contract's
(``gcs.contract.commands``). A command whose ACK did not come within ``timeout_s``
is sent again with ``confirmation`` counted up (0, 1, 2, ...), so the vehicle can tell
a retry from a new command. ``MAV_RESULT_IN_PROGRESS`` is not an answer yet: the
wait restarts and the command is not re-sent (re-sending would restart the work).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from numbers import Real
from typing import Any

from gcs.contract.commands import (
    COMMAND_PARAMS,
    FAILURE_MOTORS,
    FAILURE_TYPE_OK,
    FAILURE_TYPE_WRONG,
    FAILURE_TYPES,
    FAILURE_UNIT_SYSTEM_MOTOR,
    MAV_CMD_INJECT_FAILURE,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAX_MESSAGE_ID,
    MavResult,
    as_result,
    command_name,
)
from gcs.telemetry.params import Inbox


class CommandError(RuntimeError):
    """A command did not complete as asked."""


class CommandTimeout(CommandError):
    """No final COMMAND_ACK came, after every retry."""


class CommandInterrupted(CommandError):
    """Not sent (again): the client's ``gate()`` said why not (the vehicle rebooted)."""


def _check_int(name: str, value: Any, allowed: range | tuple[int, ...]) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value not in allowed:
        shown = f"{allowed.start}..{allowed.stop - 1}" if isinstance(allowed, range) else allowed
        raise ValueError(f"{name} must be an integer in {shown}, got {value!r}")
    return value


class CommandClient:
    """Sends COMMAND_LONGs over ``link`` and returns the vehicle's MAV_RESULT.

    ``link`` needs ``mav`` (a pymavlink ``MAVLink`` used to encode), ``send(msg)``,
    ``subscribe(callback) -> unsubscribe`` and ``vehicle`` (target system, component).
    ``timeout_s`` is the wait for each ACK; ``retries`` is how many times a command is
    sent (confirmation 0 .. retries - 1) before CommandTimeout. ``gate()`` is asked
    before each send: None to send, or why not (CommandInterrupted; it may hold the
    send while the vehicle's boot is in doubt, as ``gcs.telemetry.params`` says).
    """

    def __init__(self, link: Any, timeout_s: float = 1.0, retries: int = 3,
                 gate: Callable[[], str | None] | None = None) -> None:
        if not (isinstance(timeout_s, Real) and 0.0 < timeout_s < math.inf):
            raise ValueError(f"timeout_s must be positive and finite, got {timeout_s!r}")
        if isinstance(retries, bool) or not isinstance(retries, int) or not 1 <= retries <= 256:
            raise ValueError(f"retries is the number of sends, 1..256; got {retries!r}")
        self.link = link
        self.timeout_s = float(timeout_s)
        self.retries = retries
        self.gate = gate
        self._lock = threading.Lock()  # one command at a time: ACKs name only the command

    def _for_us(self, ack: Any) -> bool:
        """An ACK for this station: addressed to our system and component (or to all).
        Another ground station on the link often shares our system id (255), so the
        component tells its ACKs from ours."""
        mav = self.link.mav
        pairs = ((getattr(mav, "srcSystem", 0), getattr(ack, "target_system", 0)),
                 (getattr(mav, "srcComponent", 0), getattr(ack, "target_component", 0)))
        return all(not (mine and target and int(mine) != int(target)) for mine, target in pairs)

    def command_long(self, command: int, *params: float) -> int:
        """Send ``command`` with up to seven params (the rest 0); return its MAV_RESULT
        (a ``MavResult`` when the code is known). Raises CommandTimeout if no final
        ACK came, ValueError for a command id or param list MAVLink cannot carry."""
        command = _check_int("command", command, range(65536))
        if len(params) > COMMAND_PARAMS:
            raise ValueError(f"COMMAND_LONG has {COMMAND_PARAMS} params, got {len(params)}")
        values = []
        for i, p in enumerate(params):
            if isinstance(p, bool) or not isinstance(p, Real):
                raise ValueError(f"param{i + 1} must be a number, got {p!r}")
            values.append(float(p))  # NaN allowed: MAVLink's "no value" for some commands
        values += [0.0] * (COMMAND_PARAMS - len(values))
        ts, tc = self.link.vehicle if getattr(self.link, "vehicle", None) else (1, 1)
        with self._lock, Inbox(self.link, {"COMMAND_ACK"}, component=True) as inbox:
            progress: int | None = None
            for confirmation in range(self.retries):
                why = self.gate() if self.gate is not None else None
                if why:
                    raise CommandInterrupted(f"{why}: {command_name(command)} not sent"
                                             + (" again" if confirmation else ""))
                self.link.send(self.link.mav.command_long_encode(
                    ts, tc, command, confirmation, *values))
                deadline = time.monotonic() + self.timeout_s
                while (ack := inbox.get(deadline)) is not None:
                    if int(ack.command) != command or not self._for_us(ack):
                        continue
                    if int(ack.result) == MavResult.IN_PROGRESS:
                        progress = int(getattr(ack, "progress", 0) or 0)
                        deadline = time.monotonic() + self.timeout_s
                        continue
                    return as_result(int(ack.result))
                if progress is not None:
                    raise CommandTimeout(
                        f"{command_name(command)} was in progress ({progress}%) but no final "
                        f"COMMAND_ACK came within {self.timeout_s:g} s"
                    )
            raise CommandTimeout(
                f"no COMMAND_ACK for {command_name(command)} after {self.retries} sends "
                f"({self.timeout_s:g} s each)"
            )

    # -- the vehicle's commands ------------------------------------------------------------
    def inject_failure(self, motor: int, failure_type: int = FAILURE_TYPE_WRONG) -> int:
        """MAV_CMD_INJECT_FAILURE on ``motor`` (1..4, 0 = all). The vehicle answers
        DENIED unless SYS_FAILURE_EN = 1 (see ``describe_result``)."""
        motor = _check_int("motor", motor, FAILURE_MOTORS)
        failure_type = _check_int("failure_type", failure_type, FAILURE_TYPES)
        return self.command_long(
            MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SYSTEM_MOTOR, failure_type, motor)

    def clear_failure(self, motor: int = 0) -> int:
        """Clear an injected motor failure (FAILURE_TYPE_OK) on ``motor`` (0 = all)."""
        return self.inject_failure(motor, FAILURE_TYPE_OK)

    def request_message(self, msg_id: int) -> int:
        """MAV_CMD_REQUEST_MESSAGE: ask the vehicle to send message ``msg_id`` once."""
        msg_id = _check_int("msg_id", msg_id, range(MAX_MESSAGE_ID + 1))
        return self.command_long(MAV_CMD_REQUEST_MESSAGE, msg_id)

    def set_message_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``msg_id`` every ``interval_us``
        (-1 stops it, 0 restores the vehicle's default)."""
        msg_id = _check_int("msg_id", msg_id, range(MAX_MESSAGE_ID + 1))
        if isinstance(interval_us, bool) or not isinstance(interval_us, Real) or not (
            math.isfinite(interval_us) and interval_us >= -1
        ):
            raise ValueError(f"interval_us must be -1, 0 or a positive period, got "
                             f"{interval_us!r}")
        return self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, float(interval_us))
