"""The simulated vehicle's MAVLink endpoint: what a real vehicle's companion computer
would speak to the ground station (docs/architecture.md §5).

Contract, in brief (common.xml only, MAVLink 2; sysid 1 unless given another, compid 1):

- HEARTBEAT at 1 Hz of simulated time (and on the first tick, and at once when the
  vehicle arms, disarms or changes mode): MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC,
  base mode custom-mode-enabled (+ armed when armed), custom mode the firmware's
  (``VEHICLE_MODES``), MAV_STATE_ACTIVE armed, MAV_STATE_STANDBY disarmed.
- SYS_STATUS with every heartbeat: gyro and accelerometer (and the pre-arm check:
  it may always arm) present, enabled and healthy, the rate, attitude and altitude
  control and motor outputs present and enabled while armed (no geofence, hence none
  breached: its health bit set);
  ``load`` the share of the real-time loop's time spent working (0 when nothing
  paces it); battery unknown (voltage UINT16_MAX, current and remaining -1);
  ``errors_comm`` the bad packets received.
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
  A STATUSTEXT longer than 50 characters goes out in MAVLink 2 chunks (one id,
  ``chunk_seq`` 0, 1, ...; ``gcs.contract.dialect.statustext_chunks``).
- PARAM protocol over the firmware's ``ParameterStore``, each value with the type the
  contract gives it (INT32 bytewise for integer parameters, REAL32 otherwise;
  ``gcs.contract.parameters``): a parameter that changed by any means (a model
  adopted onboard by FTR_ADAPT, say) is announced with a PARAM_VALUE within 0.5 s; a
  PARAM_SET (read by the type it declares) is always answered with PARAM_VALUE
  holding the store's resulting value, after a ``PARAM <name>=<value> <why>``
  STATUSTEXT when refused (out of range, not whole for an integer, read-only).
  Writing NDI_COMMIT = 1 applies the staged model atomically (the store does that).
  Unknown names get no PARAM_VALUE (there is no index or value to report); a
  PARAM_SET of one gets the refusal STATUSTEXT.
- COMMAND_LONG and COMMAND_INT (param5, param6 = x, y), always answered with
  COMMAND_ACK to the sender: INJECT_FAILURE (420), REQUEST_MESSAGE (512) for
  AUTOPILOT_VERSION, SET_MESSAGE_INTERVAL (511), COMPONENT_ARM_DISARM (400),
  DO_SET_MODE (176), NAV_LAND (21: the LAND mode); anything else UNSUPPORTED;
  non-finite parameters DENIED. SET_MODE (the message) sets a mode too, answered by
  the heartbeat.
- Missions: the vehicle flies none, and says so as the mission protocol expects:
  MISSION_REQUEST_LIST is answered MISSION_COUNT 0 for the mission, fence and rally
  types; an upload of MISSION_COUNT 0 and MISSION_CLEAR_ALL are acked
  MAV_MISSION_ACCEPTED, a longer upload MAV_MISSION_NO_SPACE; a request for an item,
  MAV_MISSION_INVALID_SEQUENCE.
- TIMESYNC requests (tc1 = 0) are answered with tc1 = the vehicle's clock in ns and
  ts1 echoed; PING requests with the same time and seq, targeted at the sender.
- No MAVLink FTP: every FILE_TRANSFER_PROTOCOL request is answered at once with a NAK
  (ERR_UnknownCommand), so a client that tries FTP first (MAVProxy's parameter
  download) falls back to the PARAM protocol without waiting for a timeout.
- Addressing: messages for another system (target_system not 0 or this vehicle's
  system id), or for another component of this one (target_component not 0 or 1: a
  camera, a gimbal), are ignored: that component answers them, not the autopilot.
  Those for another system are counted apart (``EndpointStats.for_others``): on a
  port several vehicles share, nothing meant for another vehicle should arrive.
- Its name, when it has one: STATUSTEXT (INFO) ``NAME <name>``
  (``gcs.contract.dialect.VEHICLE_NAME_PREFIX``) with its first heartbeat, and
  whenever a ground station it had not heard from (or not for
  ``NAME_REPEAT_SILENCE_S``) sends its HEARTBEAT, as an autopilot's banner.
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
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

from gcs.contract.commands import (
    COMMAND_PARAMS,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_INJECT_FAILURE,
    MAV_CMD_NAV_LAND,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
)
from gcs.contract.dialect import (
    HIGHRES_IMU_GYRO_FIELDS,
    MODE_LAND,
    NAME_REPEAT_SILENCE_S,
    STATUSTEXT_CHARS,
    TELEMETRY_MESSAGE_IDS,
    VEHICLE_COMPONENT_ID,
    VEHICLE_NAME_PREFIX,
    VEHICLE_SYSTEM_ID,
    check_signing_key,
    check_vehicle_name,
    connect,
    mavlink,
    receive,
    statustext_chunks,
)
from gcs.contract.estimates import EstimatePublisher, excitation_message
from gcs.contract.parameters import (
    ENCODING_CAPABILITY,
    PARAM_REASON_PREFIX,
    decode_value,
    encode_value,
    is_integer_type,
)
from gcs.sim.clock import RealTimeRunner
from gcs.sim.vehicle import SimulatedVehicle, TickRecord

HEARTBEAT_PERIOD_S = 1.0
PARAM_ANNOUNCE_PERIOD_S = 0.5  # changed parameters are announced at most this often
MAX_MESSAGES_PER_POLL = 1000  # a flood must not starve the control loop
_UINT16_MAX = 2**16 - 1
_UINT32 = 2**32

# The mission protocol with the INT messages, for missions, fences and rally points
# (all empty here: the vehicle answers the protocol, it flies no plan).
_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | ENCODING_CAPABILITY
                 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
_MISSION_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                  mavlink.MAV_MISSION_TYPE_RALLY)
# What SYS_STATUS reports: the sensors (and the pre-arm check, which always passes:
# it may arm whenever asked) always, the control loops while armed.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
_CONTROL = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
# MAVLink FTP (FILE_TRANSFER_PROTOCOL payload): header fields and the NAK we answer with.
_FTP_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, ...
_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_PAYLOAD_BYTES = 251


@dataclass
class EndpointStats:
    """What the endpoint saw and did; the loop counts problems instead of raising.

    messages_in:      decoded messages received (any type, any target).
    messages_out:     messages handed to the link.
    bad_packets:      undecodable input: garbage, bad CRC, truncated, unknown ids.
    ignored:          decoded but not for us (other target) or of a type we do not act on.
    for_others:       of those, addressed to another system (another vehicle's).
    refused_unsigned: dropped by signing (unsigned or wrongly signed, not HEARTBEAT).
    errors:           exceptions while handling a message or sending (should stay 0).
    """

    messages_in: int = 0
    messages_out: int = 0
    bad_packets: int = 0
    ignored: int = 0
    for_others: int = 0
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
        system_id: int = VEHICLE_SYSTEM_ID,
        name: str | None = None,
    ) -> None:
        if not (math.isfinite(estimate_rate_hz) and estimate_rate_hz > 0):
            raise ValueError("estimate_rate_hz must be a positive number")
        if not (isinstance(system_id, int) and 1 <= system_id <= 254):
            raise ValueError(f"a vehicle's system id is 1..254 (255 is the station's), "
                             f"got {system_id!r}")
        key = check_signing_key(signing_key) if signing_key is not None else None
        self.vehicle = vehicle
        self.connection = connection
        self.system_id = system_id
        self.name = None if name is None else check_vehicle_name(name)
        self.estimate_period_s = 1.0 / estimate_rate_hz
        self.clock = clock  # wall time: what ``run`` paces the vehicle against
        self.stats = EndpointStats()
        self._stations: dict[tuple[int, int], float] = {}  # a station's heartbeat, heard
        self.conn = connect(connection, system_id, VEHICLE_COMPONENT_ID)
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
        self._publisher = EstimatePublisher()
        self._excitation_sent: float | None = None
        self._half_tick_s = 0.5 * vehicle.dt
        self._text_id = 0  # the last chunked STATUSTEXT's id (1..65535, then round)
        self._state_sent: tuple[bool, int] | None = None  # (armed, mode) in a heartbeat
        self._idle_s = 0.0  # time ``run`` slept since the last SYS_STATUS
        self._paced = False
        self._load_since: float | None = None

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
            if self._next_heartbeat_s is None:
                self.send_name()  # at boot, with the first heartbeat
            self._next_heartbeat_s = t_s + HEARTBEAT_PERIOD_S
            self.send_heartbeat()
            self.send_sys_status()
            changed = True  # the excitation's state goes with every heartbeat too
        elif self._state() != self._state_sent:
            self.send_heartbeat()  # armed, disarmed (a landing, say) or a new mode: now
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
        self._send(self.conn.mav.named_value_float_send, *excitation_message(reference_t, t_s))

    def _state(self) -> tuple[bool, int]:
        fw = self.vehicle.firmware
        return fw.armed, fw.mode

    def send_heartbeat(self) -> None:
        armed, mode = self._state_sent = self._state()
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        self._send(self.conn.mav.heartbeat_send, mavlink.MAV_TYPE_QUADROTOR,
                   mavlink.MAV_AUTOPILOT_GENERIC, base_mode, mode, status)

    def send_name(self) -> None:
        """STATUSTEXT (INFO) ``NAME <name>``, when the vehicle has a name."""
        if self.name is not None:
            self.send_statustext(VEHICLE_NAME_PREFIX + self.name, mavlink.MAV_SEVERITY_INFO)

    def _station_heard(self, msg) -> None:
        """A ground station's HEARTBEAT: one not heard lately hears the vehicle's name."""
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        now = self.clock()
        last = self._stations.get(source)
        self._stations[source] = now
        if len(self._stations) > 16:  # bounded, whoever speaks
            del self._stations[min(self._stations, key=self._stations.get)]
        if last is None or now - last > NAME_REPEAT_SILENCE_S:
            self.send_name()

    def note_idle(self, seconds: float) -> None:
        """``run`` slept this long waiting for the next tick (SYS_STATUS ``load``)."""
        self._idle_s += seconds
        self._paced = True

    def _load_permille(self) -> int:
        """The share of wall time the real-time loop spent working since the last
        SYS_STATUS, 0..1000 (0 when nothing paces the endpoint: stepped by hand)."""
        now = self.clock()
        since, self._load_since = self._load_since, now
        idle, self._idle_s = self._idle_s, 0.0
        if not self._paced or since is None or now <= since:
            return 0
        return min(max(round(1000.0 * (1.0 - idle / (now - since))), 0), 1000)

    def send_sys_status(self) -> None:
        control = _CONTROL if self.vehicle.firmware.armed else 0
        present = _SENSORS | _CONTROL
        # healthy: what is present, and the geofence (there is none, so no breach:
        # a cleared bit reads as "fence breached" to MAVProxy)
        healthy = present | mavlink.MAV_SYS_STATUS_GEOFENCE
        self._send(self.conn.mav.sys_status_send, present, _SENSORS | control, healthy,
                   self._load_permille(), _UINT16_MAX, -1, -1, 0,
                   min(self.stats.bad_packets, _UINT16_MAX), 0, 0, 0, 0)

    def _send_estimates(self) -> None:
        """Mirror the onboard estimates, only when the firmware published new ones
        (``gcs.contract.estimates.EstimatePublisher``)."""
        for fields in self._publisher.estimate_messages(self.vehicle.firmware.estimates):
            self._send(self.conn.mav.named_value_float_send, *fields)

    def _send_events(self) -> None:
        """A STATUSTEXT per new event, and again whenever an event's report changes."""
        for text in self._publisher.event_texts(self.vehicle.firmware.events):
            self.send_statustext(text)

    def send_statustext(self, text: str,
                        severity: int = mavlink.MAV_SEVERITY_WARNING) -> None:
        """``text`` whole: one STATUSTEXT, or MAVLink 2 chunks when it is longer."""
        if len(text.encode("ascii", "replace")) > STATUSTEXT_CHARS:
            self._text_id = self._text_id % _UINT16_MAX + 1
        for chunk, text_id, seq in statustext_chunks(text, self._text_id or 1):
            self._send(self.conn.mav.statustext_send, severity, chunk, text_id, seq)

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
        if kind == "HEARTBEAT":  # a station's heartbeat needs nothing but perhaps our name
            self._station_heard(msg)
            return
        handler = self._handlers.get(kind)
        system = getattr(msg, "target_system", 0)
        if system not in (0, self.system_id):
            self.stats.for_others += 1
        if handler is None or not _for_us(msg, self.system_id):
            self.stats.ignored += 1
            return
        handler(self, msg)

    def _param_list(self, msg) -> None:
        self.send_parameter_list()

    def send_parameter_list(self) -> None:
        """Every parameter, in index order, as a PARAM_REQUEST_LIST is answered."""
        params = self.vehicle.firmware.params
        for index, name in enumerate(params.names()):
            self._send_param(name, index)

    # -- parameters ----------------------------------------------------------------
    def _send_param(self, name: str, index: int | None = None) -> None:
        params = self.vehicle.firmware.params
        names = params.names()
        if index is None:
            index = names.index(name)
        value = params.get(name)
        param_type = params.specs[name].param_type
        self._send(self.conn.mav.param_value_send, name.encode("ascii"),
                   encode_value(value, param_type), param_type, len(names), index)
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
        """Apply a PARAM_SET, its value read by the type it declares (an integer type
        bytewise, REAL32 or an unknown type as the float it is), and answer it."""
        params = self.vehicle.firmware.params
        name = msg.param_id
        value = (decode_value(msg.param_value, msg.param_type)
                 if is_integer_type(msg.param_type) else float(msg.param_value))
        result = params.set(name, value)
        if not result.accepted:
            self.send_statustext(PARAM_REASON_PREFIX + result.message)
        if name in params.names():
            self._send_param(name)

    # -- commands ------------------------------------------------------------------
    def _command(self, msg) -> None:
        """COMMAND_LONG, or COMMAND_INT with x and y as param5 and param6: acted on and
        acked to the sender."""
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4,
                      float(msg.x), float(msg.y), msg.z)
        else:
            params = tuple(getattr(msg, f"param{i}") for i in range(1, COMMAND_PARAMS + 1))
        try:
            result = self._command_result(msg.command, params)
        except Exception:
            self.stats.errors += 1
            result = mavlink.MAV_RESULT_FAILED
        self._send(self.conn.mav.command_ack_send, msg.command, result, 0, 0,
                   msg.get_srcSystem(), msg.get_srcComponent())

    def _command_result(self, command: int, params: tuple[float, ...]) -> int:
        fw = self.vehicle.firmware
        if command == MAV_CMD_INJECT_FAILURE:
            args = params[:3]
            if not all(math.isfinite(a) for a in args):
                return mavlink.MAV_RESULT_DENIED
            return fw.inject_failure(*(int(a) for a in args))
        if command == MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(params[0], params[1])
        if command == MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(params[0]):
                return mavlink.MAV_RESULT_DENIED
            if int(params[0]) != mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return mavlink.MAV_RESULT_UNSUPPORTED
            self.send_autopilot_version()
            return mavlink.MAV_RESULT_ACCEPTED
        if command == MAV_CMD_COMPONENT_ARM_DISARM:
            if params[0] not in (0.0, 1.0):
                return mavlink.MAV_RESULT_DENIED
            # param2 unset is NaN for some clients (MAVSDK): not forced
            return fw.arm(params[0] == 1.0, params[1] if math.isfinite(params[1]) else 0.0)
        if command == MAV_CMD_DO_SET_MODE:
            return self._set_mode(params[0], params[1])
        if command == MAV_CMD_NAV_LAND:  # "land here": the LAND mode, if flying
            return fw.set_mode(MODE_LAND) if fw.armed else mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _set_mode(self, base_mode: float, custom_mode: float) -> int:
        """A custom mode of the contract (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED set in the
        base mode; its other flags, armed included, are not changed by a mode)."""
        if not (math.isfinite(base_mode) and math.isfinite(custom_mode)
                and custom_mode == round(custom_mode)):
            return mavlink.MAV_RESULT_DENIED
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED  # the standard MAV_MODEs: none flown here
        return self.vehicle.firmware.set_mode(int(custom_mode))

    def _set_mode_message(self, msg) -> None:
        """SET_MODE (the message, deprecated in favour of DO_SET_MODE): no ack; the
        heartbeat that follows says whether it took."""
        self._set_mode(float(msg.base_mode), float(msg.custom_mode))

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

    # -- missions, time, ping, FTP ---------------------------------------------------
    def _mission_ack(self, msg, result: int, mission_type: int | None = None) -> None:
        kind = msg.mission_type if mission_type is None else mission_type
        self._send(self.conn.mav.mission_ack_send, msg.get_srcSystem(),
                   msg.get_srcComponent(), result, kind)

    def _mission_request_list(self, msg) -> None:
        """No mission, no fence, no rally points: a count of 0 for each."""
        if msg.mission_type not in _MISSION_TYPES:
            self._mission_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        self._send(self.conn.mav.mission_count_send, msg.get_srcSystem(),
                   msg.get_srcComponent(), 0, msg.mission_type)

    def _mission_count(self, msg) -> None:
        """An upload: of nothing, accepted (a client clearing the plan); of anything,
        no room (the vehicle flies no missions)."""
        if msg.mission_type not in _MISSION_TYPES:
            self._mission_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED)
        elif msg.count == 0:
            self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)
        else:
            self._mission_ack(msg, mavlink.MAV_MISSION_NO_SPACE)

    def _mission_clear_all(self, msg) -> None:
        ok = msg.mission_type in _MISSION_TYPES + (mavlink.MAV_MISSION_TYPE_ALL,)
        self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED if ok
                          else mavlink.MAV_MISSION_UNSUPPORTED)

    def _mission_request(self, msg) -> None:
        self._mission_ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE)  # there is no item

    def _timesync(self, msg) -> None:
        """A request (tc1 = 0): tc1 = the vehicle's clock (time since boot, ns; never 0,
        which would read as another request), ts1 = the request's."""
        if msg.tc1 != 0:
            return  # an answer to someone's request, not a request
        tc1 = max(1, round(self.vehicle.t * 1e9))
        self._send(self.conn.mav.timesync_send, tc1, msg.ts1)

    def _ping(self, msg) -> None:
        self._send(self.conn.mav.ping_send, msg.time_usec, msg.seq, msg.get_srcSystem(),
                   msg.get_srcComponent())

    def _ftp(self, msg) -> None:
        """No MAVLink FTP here: each request gets a NAK (ERR_UnknownCommand) at once."""
        payload = bytes(msg.payload)
        if len(payload) < _FTP_HEADER.size:
            return
        seq, session, opcode = _FTP_HEADER.unpack_from(payload)[:3]
        if opcode >= _FTP_NAK - 1:  # an ACK (128) or NAK (129): a reply, not a request
            return
        nak = _FTP_HEADER.pack((seq + 1) % 2**16, session, _FTP_NAK, 1, opcode, 0, 0, 0)
        data = (nak + bytes([_FTP_ERR_UNKNOWN_COMMAND])).ljust(_FTP_PAYLOAD_BYTES, b"\0")
        self._send(self.conn.mav.file_transfer_protocol_send, 0, msg.get_srcSystem(),
                   msg.get_srcComponent(), list(data))

    _handlers = {
        "PARAM_REQUEST_LIST": _param_list,
        "PARAM_REQUEST_READ": _param_read,
        "PARAM_SET": _param_set,
        "COMMAND_LONG": _command,
        "COMMAND_INT": _command,
        "SET_MODE": _set_mode_message,
        "MISSION_REQUEST_LIST": _mission_request_list,
        "MISSION_COUNT": _mission_count,
        "MISSION_CLEAR_ALL": _mission_clear_all,
        "MISSION_REQUEST_INT": _mission_request,
        "MISSION_REQUEST": _mission_request,
        "TIMESYNC": _timesync,
        "PING": _ping,
        "FILE_TRANSFER_PROTOCOL": _ftp,
    }

    def send_autopilot_version(self) -> None:
        self._send(self.conn.mav.autopilot_version_send, _CAPABILITIES,
                   _flight_sw_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)

    def close(self) -> None:
        """Close the link (idempotent)."""
        try:
            self.conn.close()
        except Exception:
            self.stats.errors += 1


def _for_us(msg, system_id: int = VEHICLE_SYSTEM_ID) -> bool:
    """Whether ``msg`` is addressed to this vehicle's autopilot: its system (or every
    system, 0) and, where the message names one, its component (or every one, 0)."""
    system = getattr(msg, "target_system", 0)
    component = getattr(msg, "target_component", 0)
    return system in (0, system_id) and component in (0, VEHICLE_COMPONENT_ID)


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

    def sleep(simulated_s: float) -> None:
        start = endpoint.clock()
        time.sleep(simulated_s / speed)
        endpoint.note_idle(endpoint.clock() - start)

    runner = RealTimeRunner(vehicle, clock=lambda: speed * endpoint.clock(), sleep=sleep)
    runner.run(duration_s * speed, on_tick=on_tick, should_stop=should_stop)
    return dataclasses.replace(endpoint.stats)
