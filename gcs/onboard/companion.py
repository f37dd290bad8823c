"""``gcs onboard``: the estimator on a companion computer, between the autopilot and a
slow ground link.

    autopilot --(serial / UDP, full rate)--> companion --(slow link)--> ground station
                <-------- ground commands ---          <-- commands ---

The companion sits next to the autopilot, where the paper ran its estimator because
the ground link was slow: it estimates on the autopilot's full-rate stream
(``gcs.onboard.estimator``) and sends its estimates and change events to the ground in
the contract's format (``gcs.contract.estimates``), so the station mirrors them beside
its own, which it computes from what reaches it through the slow link.

Routing, packet for packet (the bytes as received: sequence numbers and signatures
are the sender's):

- autopilot -> ground: everything, except the autopilot's own onboard estimates
  (estimate NAMED_VALUE_FLOATs, CHANGE texts; its ``exc`` report goes through): the
  companion is the vehicle's estimator, and two estimators' values would mix in the
  station's mirror. With ``telemetry_rate_hz`` the per-tick telemetry (HIGHRES_IMU,
  SERVO_OUTPUT_RAW, ATTITUDE, RAW_IMU, SCALED_IMU) is thinned to that rate by its
  own timestamps, so an IMU and a servo message of one tick are kept or dropped
  together;
- ground -> autopilot: everything, except what is addressed to the companion itself
  (its component id): a COMMAND_LONG / COMMAND_INT for it is answered UNSUPPORTED, a
  PING answered.

The companion speaks as the autopilot's system (learnt from its HEARTBEAT; the
contract's 1 until then) with component MAV_COMP_ID_ONBOARD_COMPUTER (191): a
HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) at 1 Hz to both
sides, and a PARAM_REQUEST_LIST to the autopilot every few seconds until it has the
parameters (the answers go to the ground too: a station takes a list it hears). With
``stream_rate_hz`` it asks the autopilot for HIGHRES_IMU and SERVO_OUTPUT_RAW at that
rate (MAV_CMD_SET_MESSAGE_INTERVAL, one at a time, again until answered); answers
addressed to the companion are its own, not forwarded.

Signing (a 32-byte key): everything the companion sends itself is signed, and only a
HEARTBEAT may arrive unsigned, from either side; what it forwards keeps its sender's
signature (the station and the autopilot check it with the same key).

One thread runs the loop (``run``): it reads both links without blocking, waits in
``select`` when both are quiet, and stops after ``duration_s`` or when
``should_stop()`` says so. A worker thread builds the excitation references, their
multisines (seconds of phase optimisation for a new one) in a process of its own.
Nothing in the loop raises: bad packets and failed sends are counted
(``CompanionStats``).
"""

from __future__ import annotations

import dataclasses
import math
import queue
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gcs.contract.commands import MAV_CMD_SET_MESSAGE_INTERVAL
from gcs.contract.dialect import (
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    check_signing_key,
    connect,
    mavlink,
    receive,
    statustext_chunks,
)
from gcs.contract.estimates import CHANGE_PREFIX, parse_estimate_name
from gcs.contract.excitation import VEHICLE_ACTUATOR
from gcs.estimator.actuator import Actuator
from gcs.estimator.model import RegressionModel
from gcs.onboard.estimator import OnboardEstimator
from gcs.server.designer import MultisineDesigner

ONBOARD_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
HEARTBEAT_PERIOD_S = 1.0
PARAM_REQUEST_PERIOD_S = 3.0
MAX_MESSAGES_PER_ROUND = 500
"""Messages read from one side before the other gets its turn."""
WAIT_S = 0.005
"""Longest wait in ``select`` when both links are quiet."""
TIMED_TELEMETRY = {
    "HIGHRES_IMU": ("time_usec", 1e-6),
    "SERVO_OUTPUT_RAW": ("time_usec", 1e-6),
    "RAW_IMU": ("time_usec", 1e-6),
    "SCALED_IMU": ("time_boot_ms", 1e-3),
    "ATTITUDE": ("time_boot_ms", 1e-3),
}
"""The per-tick telemetry ``telemetry_rate_hz`` thins, with its time field and unit."""
STREAMED = (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)
"""What ``stream_rate_hz`` asks the autopilot for (MAV_CMD_SET_MESSAGE_INTERVAL)."""
STREAM_REQUEST_PERIOD_S = 2.0
_UINT32 = 2**32


@dataclass
class CompanionStats:
    """What the companion saw and did.

    from_autopilot / from_ground: messages decoded from each side;
    to_ground / to_autopilot:     messages forwarded;
    thinned:                      telemetry left out by ``telemetry_rate_hz``;
    withheld:                     the autopilot's own estimates, not forwarded;
    own_sent:                     the companion's own messages (estimates, events,
                                  heartbeats, requests);
    for_companion:                ground messages addressed to the companion;
    bad_packets:                  undecodable input, either side;
    errors:                       failed sends or reads (the loop carries on).
    """

    from_autopilot: int = 0
    from_ground: int = 0
    to_ground: int = 0
    to_autopilot: int = 0
    thinned: int = 0
    withheld: int = 0
    own_sent: int = 0
    for_companion: int = 0
    bad_packets: int = 0
    errors: int = 0


class TelemetryThinner:
    """Keeps per-tick telemetry at most ``rate_hz``, by each message's own time: a
    message is kept when its time is in a later period slot than the last one kept of
    its type (the IMU and the servo message of one tick carry the same time, so they
    are kept together). ``rate_hz`` None keeps everything."""

    def __init__(self, rate_hz: float | None) -> None:
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError("telemetry_rate_hz must be a positive number")
        self.period_s = None if rate_hz is None else 1.0 / rate_hz
        self._slot: dict[str, int] = {}

    def keep(self, msg: Any) -> bool:
        timed = TIMED_TELEMETRY.get(msg.get_type())
        if self.period_s is None or timed is None:
            return True
        field, unit = timed
        # (microseconds modulo 2**32, as SERVO_OUTPUT_RAW carries them, so an IMU and
        # a servo message of one tick fall in the same slot after the wrap too)
        value = getattr(msg, field) % _UINT32 if unit == 1e-6 else getattr(msg, field)
        slot = math.floor(value * unit / self.period_s + 1e-6)
        kind = msg.get_type()
        if self._slot.get(kind) == slot:
            return False
        self._slot[kind] = slot
        return True


def is_autopilot_estimate(msg: Any, model: RegressionModel) -> bool:
    """An onboard-estimate message of the contract for ``model`` (a parameter, its
    ``.sd``, an axis's ``.st``; a CHANGE text), not the ``exc`` report."""
    kind = msg.get_type()
    if kind == "NAMED_VALUE_FLOAT":
        what, base = parse_estimate_name(_text(msg.name))
        if what == "status":
            return base in {a.axis for a in model.axes}
        return base in model.parameter_names
    if kind == "STATUSTEXT":
        return _text(msg.text).startswith(CHANGE_PREFIX)
    return False


def _text(value: Any) -> str:
    if isinstance(value, bytes | bytearray):
        value = bytes(value).decode("ascii", "replace")
    return str(value).split("\x00", 1)[0]


class Companion:
    """The companion computer's program (see the module docstring)."""

    def __init__(
        self,
        autopilot: str,
        ground: str,
        *,
        baud: int = 921600,
        ground_baud: int = 57600,
        frame: str = "plus",
        estimate_rate_hz: float = 10.0,
        telemetry_rate_hz: float | None = None,
        alarm_repeats: int = 2,
        parameter_wait_s: float = 10.0,
        stream_rate_hz: float | None = None,
        signing_key: bytes | None = None,
        actuator: Actuator = VEHICLE_ACTUATOR,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(parameter_wait_s) and parameter_wait_s > 0):
            raise ValueError("parameter_wait_s must be a positive number")
        if stream_rate_hz is not None and not (math.isfinite(stream_rate_hz)
                                               and 0 < stream_rate_hz <= 1000):
            raise ValueError("stream_rate_hz must be in (0, 1000]")
        key = check_signing_key(signing_key) if signing_key is not None else None
        self.estimator = OnboardEstimator(frame, estimate_rate_hz=estimate_rate_hz,
                                          alarm_repeats=alarm_repeats, actuator=actuator)
        self.thinner = TelemetryThinner(telemetry_rate_hz)
        self.parameter_wait_s = float(parameter_wait_s)
        self.clock = clock
        self.stats = CompanionStats()
        self.system_id = VEHICLE_SYSTEM_ID
        self.autopilot = connect(autopilot, self.system_id, ONBOARD_COMPONENT_ID, baud=baud)
        try:
            self.ground = connect(ground, self.system_id, ONBOARD_COMPONENT_ID,
                                  baud=ground_baud)
        except Exception:
            self.autopilot.close()
            raise
        if key is not None:
            for conn in (self.autopilot, self.ground):
                conn.setup_signing(key, sign_outgoing=True,
                                   allow_unsigned_callback=_heartbeat_only)
        self.signed = key is not None
        self.autopilot_heard = False
        # (message id, interval, us) still to ask of the autopilot, one at a time
        self._stream_wanted: list[tuple[int, int]] = [] if stream_rate_hz is None else [
            (m, round(1e6 / stream_rate_hz)) for m in STREAMED]
        self.stream_results: dict[int, int] = {}
        """message id -> the autopilot's MAV_RESULT for its interval."""
        self._next_stream_request_s: float | None = None
        self._designs: queue.Queue = queue.Queue()
        self._designer = MultisineDesigner()
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._design_loop, daemon=True,
                                        name="onboard-designs")
        self._next_heartbeat_s: float | None = None
        self._next_param_request_s: float | None = None
        self._started_s: float | None = None

    # -- the loop -----------------------------------------------------------------------
    def run(self, duration_s: float = math.inf,
            should_stop: Callable[[], bool] | None = None) -> CompanionStats:
        """Route and estimate for ``duration_s`` of wall time (``math.inf``: until
        ``should_stop()``); returns a copy of the counters."""
        if not (duration_s > 0):
            raise ValueError("duration_s must be positive")
        if not self._worker.is_alive():
            self._worker.start()
        start = self._started_s = self.clock()
        while not (should_stop is not None and should_stop()):
            now = self.clock()
            if now - start >= duration_s:
                break
            busy = self._drain(self.autopilot, self._from_autopilot)
            busy += self._drain(self.ground, self._from_ground)
            self._periodic(now)
            self._send_estimates()
            if not busy:
                self._wait(min(WAIT_S, max(0.0, start + duration_s - self.clock())))
        return dataclasses.replace(self.stats)

    def _drain(self, conn: Any, handle: Callable[[Any], None]) -> int:
        handled = 0
        for _ in range(MAX_MESSAGES_PER_ROUND):
            try:
                msg, truncated = receive(conn)
            except OSError:
                self.stats.errors += 1
                break
            except Exception:  # a parser error that did not become BAD_DATA
                self.stats.bad_packets += 1
                continue
            if truncated:
                self.stats.bad_packets += 1
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_packets += 1
                continue
            handled += 1
            try:
                handle(msg)
            except Exception:
                self.stats.errors += 1
        return handled

    def _wait(self, seconds: float) -> None:
        fds = [fd for fd in (_fileno(self.autopilot), _fileno(self.ground)) if fd is not None]
        try:
            if fds:
                select.select(fds, [], [], seconds)
            else:
                time.sleep(seconds)
        except (OSError, ValueError):
            time.sleep(seconds)

    # -- autopilot -> ground ------------------------------------------------------------
    def _from_autopilot(self, msg: Any) -> None:
        self.stats.from_autopilot += 1
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self.autopilot_heard = True
            if msg.get_srcSystem() != self.system_id:
                self.system_id = msg.get_srcSystem()
                self.autopilot.mav.srcSystem = self.ground.mav.srcSystem = self.system_id
        self.estimator.add(msg)
        if getattr(msg, "target_component", None) == ONBOARD_COMPONENT_ID:
            self._answer_for_us(msg)
            return
        if is_autopilot_estimate(msg, self.estimator.model):
            self.stats.withheld += 1
        elif not self.thinner.keep(msg):
            self.stats.thinned += 1
        elif self._write(self.ground, msg.get_msgbuf()):
            self.stats.to_ground += 1

    def _answer_for_us(self, msg: Any) -> None:
        """An autopilot message for the companion: the answers to its requests."""
        self.stats.for_companion += 1
        if (msg.get_type() == "COMMAND_ACK" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL
                and msg.result != mavlink.MAV_RESULT_IN_PROGRESS and self._stream_wanted):
            msg_id, _ = self._stream_wanted.pop(0)  # asked one at a time: this one's
            self.stream_results[msg_id] = int(msg.result)
            self._next_stream_request_s = None  # the next one at once

    # -- ground -> autopilot ------------------------------------------------------------
    def _from_ground(self, msg: Any) -> None:
        self.stats.from_ground += 1
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        if component == ONBOARD_COMPONENT_ID and system in (0, self.system_id):
            self.stats.for_companion += 1
            self._answer(msg)
            return
        if self._write(self.autopilot, msg.get_msgbuf()):
            self.stats.to_autopilot += 1

    def _answer(self, msg: Any) -> None:
        """A message for the companion: commands it has none of, and PING."""
        kind = msg.get_type()
        mav = self.ground.mav
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._own(mav.command_ack_send, msg.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                      msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "PING" and msg.target_system != 0:
            self._own(mav.ping_send, msg.time_usec, msg.seq, msg.get_srcSystem(),
                      msg.get_srcComponent())

    # -- the companion's own messages ---------------------------------------------------
    def _periodic(self, now: float) -> None:
        if self._next_heartbeat_s is None or now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + HEARTBEAT_PERIOD_S
            for conn in (self.ground, self.autopilot):
                self._own(conn.mav.heartbeat_send, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                          mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        if self.autopilot_heard and self._stream_wanted and (
                self._next_stream_request_s is None or now >= self._next_stream_request_s):
            self._next_stream_request_s = now + STREAM_REQUEST_PERIOD_S
            msg_id, interval_us = self._stream_wanted[0]
            self._own(self.autopilot.mav.command_long_send, self.system_id,
                      VEHICLE_COMPONENT_ID, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                      interval_us, 0, 0, 0, 0, 0)
        if self.estimator.configured:
            return
        if self._started_s is not None and now - self._started_s >= self.parameter_wait_s:
            self.estimator.use_defaults()
            return
        if self.autopilot_heard and (self._next_param_request_s is None
                                     or now >= self._next_param_request_s):
            self._next_param_request_s = now + PARAM_REQUEST_PERIOD_S
            self._own(self.autopilot.mav.param_request_list_send, self.system_id,
                      VEHICLE_COMPONENT_ID)

    def _send_estimates(self) -> None:
        wanted = self.estimator.wanted_design()
        if wanted is not None:
            self._designs.put(wanted)
        mav = self.ground.mav
        for kind, item in self.estimator.take():
            if kind == "value":
                self._own(mav.named_value_float_send, *item)
            else:
                for chunk, text_id, seq in statustext_chunks(item, 1):
                    self._own(mav.statustext_send, mavlink.MAV_SEVERITY_WARNING, chunk,
                              text_id, seq)

    def _own(self, send: Callable[..., None], *args: Any) -> None:
        try:
            send(*args)
            self.stats.own_sent += 1
        except Exception:
            self.stats.errors += 1

    def _write(self, conn: Any, data: bytes) -> bool:
        try:
            conn.write(data)
            return True
        except Exception:
            self.stats.errors += 1
            return False

    # -- designs (the worker) -------------------------------------------------------------
    def _design_loop(self) -> None:
        """Builds the excitation references the estimator asks for; the multisine
        itself in the designer's process, so the phase optimisation never holds the
        interpreter against the routing loop (seconds, for a new design)."""
        def design(params):
            return self._designer.design(params, self._stop.is_set)

        try:
            design({})  # the default, ready before the autopilot asks
        except Exception:
            self.stats.errors += 1
        while not self._stop.is_set():
            try:
                params, reference_t = self._designs.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self.estimator.build_reference(params, reference_t, design)
            except Exception:
                self.stats.errors += 1

    def close(self) -> None:
        """Stop the worker and close both links (idempotent)."""
        self._stop.set()
        if self._worker.is_alive():
            self._worker.join(timeout=2.0)
        self._designer.close()
        for conn in (self.autopilot, self.ground):
            try:
                conn.close()
            except Exception:
                self.stats.errors += 1


def _heartbeat_only(_mav: Any, msg_id: int) -> bool:
    """With signing: only a HEARTBEAT may arrive unsigned (it commands nothing)."""
    return msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT


def _fileno(conn: Any) -> int | None:
    port = getattr(conn, "port", None)
    for obj in (port, conn):
        fileno = getattr(obj, "fileno", None)
        if callable(fileno):
            try:
                return int(fileno())
            except (OSError, ValueError, TypeError):
                continue
    fd = getattr(conn, "fd", None)
    return fd if isinstance(fd, int) and fd >= 0 else None
