"""The simulated vehicle's MAVLink endpoint: what a real vehicle's companion computer
would speak to the ground station (DESIGN.md section 5).

Contract, in brief (common.xml only, MAVLink 2; sysid 1, compid 1):

- HEARTBEAT at 1 Hz of simulated time (and on the first tick): MAV_TYPE_QUADROTOR,
  MAV_AUTOPILOT_GENERIC, custom mode enabled + armed, MAV_STATE_ACTIVE.
- Per control tick (default every tick): HIGHRES_IMU (raw gyro, ``time_usec``),
  SERVO_OUTPUT_RAW (the controller's *nominal* commands, the same ``time_usec``
  modulo 2**32; an injected fault acts downstream of them) and ATTITUDE.
  MAV_CMD_SET_MESSAGE_INTERVAL (511) changes each one's interval: -1 off, 0 every
  tick, > 0 at most once per that many microseconds (never more than once a tick).
- Onboard estimates at ``estimate_rate_hz`` of simulated time, when there are new
  ones: per axis, NAMED_VALUE_FLOAT ``p`` and ``p.sd`` for each parameter, then
  ``<axis>.st`` (0 ok, 1 warming up, 2 unexcited) last, closing that axis's set.
- Change events: STATUSTEXT (WARNING) ``CHANGE <axis> t=<onset> motor=<m|?>
  change=<+pct%|?>`` when an event appears or its report changes (events are refined
  in place as motor isolation gathers evidence, so they are compared by index).
- PARAM protocol over the firmware's ``ParameterStore`` (all REAL32): a parameter that
  changed by any means (a model adopted onboard by FTR_ADAPT, say) is announced with
  a PARAM_VALUE within 0.5 s; a PARAM_SET is
  always answered with PARAM_VALUE holding the store's resulting value, plus a
  ``PARAM ...`` STATUSTEXT when refused. Writing NDI_COMMIT = 1 applies the staged
  model atomically (the store does that). Unknown names get no PARAM_VALUE (there
  is no index or value to report); a PARAM_SET of one gets the refusal STATUSTEXT.
- COMMAND_LONG, always answered with COMMAND_ACK: INJECT_FAILURE (420),
  REQUEST_MESSAGE (512) for AUTOPILOT_VERSION, SET_MESSAGE_INTERVAL (511); anything
  else UNSUPPORTED; non-finite parameters DENIED. Messages addressed to another
  system (target_system not 0 or 1) are ignored.
- Signing (off by default): with a 32-byte key everything sent is signed and only
  HEARTBEAT may arrive unsigned.

Threading: none of its own. The firmware is not thread-safe, so ``on_tick`` (send)
and ``poll`` (receive and act, never blocking) must run on the thread that steps the
vehicle; ``run`` does exactly that with a ``RealTimeRunner``. Nothing in the loop
raises: malformed input, refused messages and failed sends are counted in
``EndpointStats`` and the loop goes on.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from gcs.contract.commands import (
    MAV_CMD_INJECT_FAILURE,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
)
from gcs.contract.dialect import (
    HIGHRES_IMU_GYRO_FIELDS,
    NAMED_VALUE_CHARS,
    STATUSTEXT_CHARS,
    TELEMETRY_MESSAGE_IDS,
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    check_signing_key,
    connect,
    mavlink,
    receive,
)
from gcs.contract.estimates import EXCITATION_NAME, change_text, estimate_values
from gcs.contract.parameters import PARAM_REASON_PREFIX
from gcs.sim.clock import RealTimeRunner
from gcs.sim.vehicle import SimulatedVehicle, TickRecord

HEARTBEAT_PERIOD_S = 1.0
PARAM_ANNOUNCE_PERIOD_S = 0.5  # changed parameters are announced at most this often
MAX_MESSAGES_PER_POLL = 1000  # a flood must not starve the control loop
_UINT16_MAX = 2**16 - 1
_UINT32 = 2**32

_BASE_MODE = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
_TARGETED = ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "COMMAND_LONG")


@dataclass
class EndpointStats:
    """What the endpoint saw and did; the loop counts problems instead of raising.

    messages_in:      decoded messages received (any type, any target).
    messages_out:     messages handed to the link.
    bad_packets:      undecodable input: garbage, bad CRC, truncated, unknown ids.
    ignored:          decoded but not for us (other target) or of a type we do not act on.
    refused_unsigned: dropped by signing (unsigned or wrongly signed, not HEARTBEAT).
    errors:           exceptions while handling a message or sending (should stay 0).
    """

    messages_in: int = 0
    messages_out: int = 0
    bad_packets: int = 0
    ignored: int = 0
    refused_unsigned: int = 0
    errors: int = 0


def _u16(value: float) -> int:
    """A PWM command as SERVO_OUTPUT_RAW's uint16 (0 when it is not a number)."""
    return min(max(round(value), 0), _UINT16_MAX) if math.isfinite(value) else 0


def _ascii(text: str, length: int) -> bytes:
    return text.encode("ascii", "replace")[:length]


def _flight_sw_version() -> int:
    """``gcs.__version__`` as AUTOPILOT_VERSION packs it: major, minor, patch, type."""
    from gcs import __version__

    parts = [int(p) if p.isdigit() else 0 for p in __version__.split(".")[:3]]
    major, minor, patch = (parts + [0, 0, 0])[:3]
    return (major & 0xFF) << 24 | (minor & 0xFF) << 16 | (patch & 0xFF) << 8 | 0xFF


class VehicleEndpoint:
    """The vehicle's side of the MAVLink link, driven from the vehicle's own thread."""

    def __init__(
        self,
        vehicle: SimulatedVehicle,
        connection: str = "udpout:127.0.0.1:14550",
        signing_key: bytes | None = None,
        estimate_rate_hz: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(estimate_rate_hz) and estimate_rate_hz > 0):
            raise ValueError("estimate_rate_hz must be a positive number")
        key = check_signing_key(signing_key) if signing_key is not None else None
        self.vehicle = vehicle
        self.connection = connection
        self.estimate_period_s = 1.0 / estimate_rate_hz
        self.clock = clock  # wall time: what ``run`` paces the vehicle against
        self.stats = EndpointStats()
        self.conn = connect(connection, VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
        self.signed = key is not None
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True,
                                    allow_unsigned_callback=self._allow_unsigned)
        # message id -> interval, us: 0 every tick, -1 off, > 0 at most that often
        self.intervals_us: dict[int, int] = {m: 0 for m in TELEMETRY_MESSAGE_IDS}
        self._last_sent_us: dict[int, int] = {}
        self._next_heartbeat_s: float | None = None
        self._next_estimates_s: float | None = None
        self._next_param_check_s: float | None = None
        self._announced: dict[str, float] = vehicle.firmware.params.snapshot()
        self._estimates_key: tuple | None = None
        self._excitation_sent: float | None = None
        self._event_texts: list[str] = []
        self._half_tick_s = 0.5 * vehicle.dt

    # -- signing -------------------------------------------------------------------
    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        """Only a HEARTBEAT may arrive unsigned: it commands nothing."""
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return True
        self.stats.refused_unsigned += 1
        return False

    # -- sending -------------------------------------------------------------------
    def _send(self, send: Callable[..., None], *args) -> None:
        """Send one message; a failure is counted, never raised into the loop."""
        try:
            send(*args)
            self.stats.messages_out += 1
        except Exception:
            self.stats.errors += 1

    def _due(self, t_s: float, next_s: float | None) -> bool:
        # half a tick of slack: simulated time is a float sum of ticks
        return next_s is None or t_s >= next_s - self._half_tick_s

    def on_tick(self, record: TickRecord) -> None:
        """Send this tick's telemetry (heartbeat, per-tick messages, estimates, events)."""
        try:
            self._on_tick(record)
        except Exception:
            self.stats.errors += 1

    def _on_tick(self, record: TickRecord) -> None:
        mav = self.conn.mav
        t_s = float(record.imu.t_s)
        excitation = self.vehicle.firmware.excitation_reference_t
        changed = (excitation is None) != (self._excitation_sent is None) or (
            excitation is not None and excitation != self._excitation_sent)
        if self._due(t_s, self._next_heartbeat_s):
            self._next_heartbeat_s = t_s + HEARTBEAT_PERIOD_S
            self.send_heartbeat()
            changed = True  # the excitation's state goes with every heartbeat too
        if changed:
            self._send_excitation(excitation, t_s)
        t_us = round(t_s * 1e6)
        out = record.out
        gyro = [float(g) for g in out.gyro_rad_s]
        if self._telemetry_due(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, t_us):
            self._send(mav.highres_imu_send, t_us, 0.0, 0.0, 0.0, *gyro,
                       0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, HIGHRES_IMU_GYRO_FIELDS)
        if self._telemetry_due(mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, t_us):
            servos = [_u16(float(u)) for u in out.motor_us[:4]]
            self._send(mav.servo_output_raw_send, t_us % _UINT32, 0, *servos, 0, 0, 0, 0)
        if self._telemetry_due(mavlink.MAVLINK_MSG_ID_ATTITUDE, t_us):
            roll, pitch, yaw = (float(a) for a in out.attitude_rad)
            self._send(mav.attitude_send, round(t_s * 1000) % _UINT32,
                       roll, pitch, yaw, *gyro)
        if self._due(t_s, self._next_estimates_s):
            self._next_estimates_s = t_s + self.estimate_period_s
            self._send_estimates()
        if self._due(t_s, self._next_param_check_s):
            self._next_param_check_s = t_s + PARAM_ANNOUNCE_PERIOD_S
            self._announce_changed_parameters()
        self._send_events()

    def _announce_changed_parameters(self) -> None:
        """A PARAM_VALUE for every parameter that changed since it was last announced
        (as MAVLink autopilots do), whatever changed it: a model FTR_ADAPT adopted
        onboard, another station's PARAM_SET. At most every PARAM_ANNOUNCE_PERIOD_S,
        so a model adopted at 50 Hz costs a few messages a second, not hundreds."""
        params = self.vehicle.firmware.params
        now = params.snapshot()
        for index, name in enumerate(params.names()):
            if now[name] != self._announced.get(name):
                self._send_param(name, index)

    def _telemetry_due(self, msg_id: int, t_us: int) -> bool:
        interval = self.intervals_us.get(msg_id, 0)
        if interval < 0:
            return False
        last = self._last_sent_us.get(msg_id)
        if interval > 0 and last is not None and t_us - last < interval:
            return False
        self._last_sent_us[msg_id] = t_us
        return True

    def _send_excitation(self, reference_t: float | None, t_s: float) -> None:
        """NAMED_VALUE_FLOAT ``exc`` (``gcs.contract.estimates``): 1 with the phase-zero
        time while the multisine runs, 0 with the time now once it is off."""
        self._excitation_sent = reference_t
        when = t_s if reference_t is None else reference_t
        self._send(self.conn.mav.named_value_float_send, round(when * 1000) % _UINT32,
                   EXCITATION_NAME.encode("ascii"), 0.0 if reference_t is None else 1.0)

    def send_heartbeat(self) -> None:
        self._send(self.conn.mav.heartbeat_send, mavlink.MAV_TYPE_QUADROTOR,
                   mavlink.MAV_AUTOPILOT_GENERIC, _BASE_MODE, 0, mavlink.MAV_STATE_ACTIVE)

    def _send_estimates(self) -> None:
        """Mirror the onboard estimates, only when the firmware published new ones
        (a stopped estimator keeps its last list: resending it would look live)."""
        estimates = list(self.vehicle.firmware.estimates)
        key = tuple((e.axis, e.t) for e in estimates)
        if not estimates or key == self._estimates_key:
            return
        self._estimates_key = key
        for est in estimates:
            time_boot_ms = round(est.t * 1000) % _UINT32
            for name, value in estimate_values(est):
                self._send(self.conn.mav.named_value_float_send, time_boot_ms,
                           _ascii(name, NAMED_VALUE_CHARS), value)

    def _send_events(self) -> None:
        """A STATUSTEXT per new event, and again whenever an event's report changes
        (same rendered text twice says nothing new, so it is not repeated)."""
        for i, event in enumerate(self.vehicle.firmware.events):
            text = change_text(event.axis, event.onset_t, event.motor, event.relative_change)
            if i < len(self._event_texts) and self._event_texts[i] == text:
                continue
            if i < len(self._event_texts):
                self._event_texts[i] = text
            else:
                self._event_texts.append(text)
            self.send_statustext(text)

    def send_statustext(self, text: str,
                        severity: int = mavlink.MAV_SEVERITY_WARNING) -> None:
        self._send(self.conn.mav.statustext_send, severity, _ascii(text, STATUSTEXT_CHARS))

    # -- receiving -----------------------------------------------------------------
    def poll(self) -> int:
        """Read and act on every pending message without blocking; returns how many
        were decoded. Nothing raised by the link or a handler escapes."""
        handled = 0
        mav_state = self.conn.mav
        for _ in range(MAX_MESSAGES_PER_POLL):
            bytes_before = mav_state.total_bytes_received
            refused_before = self.stats.refused_unsigned
            try:
                msg = self._receive()
            except OSError:  # the socket itself failed: try again next tick
                self.stats.errors += 1
                break
            except Exception:  # a parser error that did not become BAD_DATA
                self.stats.bad_packets += 1
                continue
            if msg is None:
                if mav_state.total_bytes_received == bytes_before:
                    break  # nothing pending
                continue  # bytes arrived but no whole packet yet (or a truncated one)
            if msg.get_type() == "BAD_DATA":
                if self.stats.refused_unsigned == refused_before:  # else signing counted it
                    self.stats.bad_packets += 1
                continue
            handled += 1
            self.stats.messages_in += 1
            try:
                self._handle(msg)
            except Exception:
                self.stats.errors += 1
        return handled

    def _receive(self):
        """The next message (``gcs.contract.dialect.receive``: UDP datagram boundaries
        respected); a datagram that ended inside a packet counts as a bad packet."""
        msg, truncated = receive(self.conn)
        if truncated:
            self.stats.bad_packets += 1
        return msg

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind in _TARGETED and msg.target_system not in (0, VEHICLE_SYSTEM_ID):
            self.stats.ignored += 1
        elif kind == "PARAM_REQUEST_LIST":
            params = self.vehicle.firmware.params
            for index, name in enumerate(params.names()):
                self._send_param(name, index)
        elif kind == "PARAM_REQUEST_READ":
            self._param_read(msg)
        elif kind == "PARAM_SET":
            self._param_set(msg)
        elif kind == "COMMAND_LONG":
            self._command(msg)
        elif kind != "HEARTBEAT":  # a station's heartbeat needs nothing from us
            self.stats.ignored += 1

    # -- parameters ----------------------------------------------------------------
    def _send_param(self, name: str, index: int | None = None) -> None:
        params = self.vehicle.firmware.params
        names = params.names()
        if index is None:
            index = names.index(name)
        value = params.get(name)
        self._send(self.conn.mav.param_value_send, name.encode("ascii"), value,
                   mavlink.MAV_PARAM_TYPE_REAL32, len(names), index)
        self._announced[name] = value  # a reply announces the value as well

    def _param_read(self, msg) -> None:
        names = self.vehicle.firmware.params.names()
        if msg.param_index == -1:
            if msg.param_id in names:
                self._send_param(msg.param_id)
        elif 0 <= msg.param_index < len(names):
            self._send_param(names[msg.param_index], msg.param_index)
        # unknown: no reply (the PARAM protocol's way of saying "no such parameter")

    def _param_set(self, msg) -> None:
        params = self.vehicle.firmware.params
        name = msg.param_id
        result = params.set(name, msg.param_value)
        if not result.accepted:
            self.send_statustext(PARAM_REASON_PREFIX + result.message)
        if name in params.names():
            self._send_param(name)

    # -- commands ------------------------------------------------------------------
    def _command(self, msg) -> None:
        try:
            result = self._command_result(msg)
        except Exception:
            self.stats.errors += 1
            result = mavlink.MAV_RESULT_FAILED
        self._send(self.conn.mav.command_ack_send, msg.command, result, 0, 0,
                   msg.get_srcSystem(), msg.get_srcComponent())

    def _command_result(self, msg) -> int:
        command = msg.command
        if command == MAV_CMD_INJECT_FAILURE:
            args = (msg.param1, msg.param2, msg.param3)
            if not all(math.isfinite(a) for a in args):
                return mavlink.MAV_RESULT_DENIED
            return self.vehicle.firmware.inject_failure(*(int(a) for a in args))
        if command == MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(msg.param1, msg.param2)
        if command == MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(msg.param1):
                return mavlink.MAV_RESULT_DENIED
            if int(msg.param1) != mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return mavlink.MAV_RESULT_UNSUPPORTED
            self.send_autopilot_version()
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return mavlink.MAV_RESULT_DENIED
        if int(msg_id) not in self.intervals_us:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if interval_us < -1 or -1 < interval_us < 0:
            return mavlink.MAV_RESULT_DENIED
        self.intervals_us[int(msg_id)] = round(interval_us)
        self._last_sent_us.pop(int(msg_id), None)
        return mavlink.MAV_RESULT_ACCEPTED

    def send_autopilot_version(self) -> None:
        self._send(self.conn.mav.autopilot_version_send, _CAPABILITIES,
                   _flight_sw_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)

    def close(self) -> None:
        """Close the link (idempotent)."""
        try:
            self.conn.close()
        except Exception:
            self.stats.errors += 1


def run(
    vehicle: SimulatedVehicle,
    endpoint: VehicleEndpoint,
    duration_s: float,
    should_stop: Callable[[], bool] | None = None,
    speed: float = 1.0,
) -> EndpointStats:
    """Fly ``vehicle`` in real time for ``duration_s`` of wall time (``math.inf``: until
    ``should_stop()`` or Ctrl-C), sending and answering after every tick on this one
    thread; ``speed`` > 1 flies simulated time that many times faster than the wall
    clock (a station under test sees a faster vehicle, nothing else changes). Returns
    a copy of the endpoint's counters."""
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError("speed must be a positive number")

    def on_tick(record: TickRecord) -> None:
        endpoint.on_tick(record)
        endpoint.poll()

    runner = RealTimeRunner(vehicle, clock=lambda: speed * endpoint.clock(),
                            sleep=lambda s: time.sleep(s / speed))
    runner.run(duration_s * speed, on_tick=on_tick, should_stop=should_stop)
    return dataclasses.replace(endpoint.stats)
