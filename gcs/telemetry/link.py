"""The station's MAVLink link to one vehicle, its health, and a feed of ``Sample`` s.

``Link`` opens a pymavlink connection (``udpin:127.0.0.1:14550`` by default: bind and
reply to whoever spoke) as the station (sysid 255, compid 190), and hands every message
the vehicle sends to its subscribers. ``SampleFeed`` is one such subscriber: it turns
HIGHRES_IMU + SERVO_OUTPUT_RAW into time-ordered ``Sample`` s for the estimators.

One connection, several vehicles
--------------------------------
The connection itself is a ``Transport``: the pymavlink connection, its two threads,
what cannot be told per vehicle (bad packets, signing, a serial device) and the table of
every system heard on it (``systems``: what each says it is and is called, where it
speaks from, how much it sent). A ``Link`` made from a connection string owns its
transport, as a single vehicle's link always has. Several vehicles on one connection
(one UDP port, one radio) are several ``Link`` s on one shared ``Transport``, each
pinned to its vehicle's system id (``Link(transport, vehicle_system=2)``); a link on
several transports (a vehicle that may be on any of the station's radios) is bound to
the first on which its vehicle speaks. Each link keeps everything of its own vehicle:
subscribers, heartbeat and link events, sequence numbers and loss, rates, reboots,
senders. On a UDP port several vehicles share (``udpin``), a link sends to its
vehicle's own address only (pymavlink would write to every sender: a command for one
vehicle would reach them all); before its vehicle spoke there is nobody to send to and
nothing goes. The station's HEARTBEAT goes to every peer of a connection and is in
every link's sent messages (each vehicle's tlog records it).

Threading model
---------------
``start()`` starts two daemon threads (a shared link: its transport's, started by its
owner); ``stop()`` (or leaving the ``with`` block) sets an event, joins both (each
wakes within ~50 ms) and closes the connection.

- The receive thread reads and decodes one message at a time (non-blocking
  ``recv_msg``), and waits in ``select`` (at most ``poll_s``) when there is none. For
  each decoded message from the vehicle's system it calls every subscriber, on this
  thread, in subscription order: a callback must be quick (hand work to a queue) and
  may call ``link.send``. A callback that raises is counted (``callback_errors``) and
  the others still run; nothing a packet does stops the thread.
- The heartbeat thread sends the station's HEARTBEAT (MAV_TYPE_GCS,
  MAV_AUTOPILOT_INVALID) every ``heartbeat_period_s`` (1 s). With ``udpin`` it reaches
  the vehicle once the vehicle has spoken.
- ``send(msg)`` may be called from any thread. One lock serializes every use of the
  pymavlink connection (encoding with its sequence number and signing timestamp,
  writing, and parsing), so the receive thread never blocks a sender for longer than
  one message's decoding. ``health()`` and ``vehicle`` read a snapshot under a second
  lock and may also be called from any thread. ``subscribe_sent`` callbacks get each
  message the station sent, on the sender's thread, after it went out (the tlog
  records both directions).

What happens on the link (``LinkEvent``)
----------------------------------------
``subscribe_events`` callbacks get, on the receive thread: ``lost`` (no vehicle
heartbeat for ``heartbeat_timeout_s``), ``restored`` (a heartbeat again, with how long
there was none), and on a serial link ``device lost`` and ``device reopened``.

A serial device that was pulled (``gcs.telemetry.serial_device``: one device, a glob
pattern or a list of candidates in the connection string) is seen at once: reading
or writing it fails, or its path no longer names the device that was opened (checked
every second while nothing arrives). The receive thread closes it and looks for the
candidates every ``reopen_period_s`` (0.5 s): the first that exists is opened (the
same name or a new one), and the link goes on with its counters, its signing key and
its sequence number. While the device is gone nothing is sent: ``send`` counts the
message in ``not_sent`` instead of failing on a dead port, and the heartbeat waits.

Which messages are the vehicle's
--------------------------------
With ``vehicle_system`` given (``--vehicle SYSID``) the vehicle is that system. Else
it is chosen by what it says, never by one packet: a system whose HEARTBEAT is a
vehicle's (not a GCS, gimbal, camera, companion computer, ...; autopilot not
MAV_AUTOPILOT_INVALID) and that streams telemetry (``TELEMETRY_TO_ADOPT`` rate or
attitude messages), or the contract's system 1 at its first vehicle HEARTBEAT. Until
then the vehicle is the contract's (1, 1). A stray heartbeat from another system
therefore locks nobody out; if the chosen vehicle falls silent for
``REELECT_AFTER_S`` and another system qualifies, that one is chosen; a system another
link on the transport claims is never chosen, and ``pin()`` keeps the one chosen (a
second vehicle is served beside it). Other systems are listed (``systems``: what each
is and how much it sent), never delivered.

Subscribers get every decoded message whose source system is the vehicle's. Packets
that do not decode (bad prefix, bad CRC, bad length: pymavlink's BAD_DATA), messages
with ids the dialect does not know, and with a signing key every unsigned or wrongly
signed packet, are counted and never delivered; nothing is kept per unknown id, so
memory stays bounded whatever arrives.

Two senders with the vehicle's id (two UDP addresses speaking as the same system
within ``CONFLICT_WINDOW_S``) are flagged in ``conflict``: the station cannot tell
whose telemetry it reads, and its answers go to whichever spoke last. So is the
vehicle's id heard on another of the link's transports than the one it is bound to
(those messages are not delivered).

What health means (``LinkHealth``)
----------------------------------
- ``connected``: a vehicle HEARTBEAT arrived within ``heartbeat_timeout_s`` (3 s;
  heartbeats come at 1 Hz, so two may be lost);
- ``heartbeat_age_s`` / ``message_age_s``: seconds since the last vehicle heartbeat /
  the last vehicle message (None: never), on the link's ``clock``;
- ``messages_received``: decoded vehicle messages; ``other_messages`` from other systems;
- ``bad_packets`` / ``bad_bytes``: stretches of bytes that did not decode, and their
  length; ``signature_rejected``: packets refused by signing;
- ``lost_packets``, ``late_packets``, ``duplicate_packets``: from the vehicle's MAVLink
  sequence numbers, per component (``gcs.telemetry.sequence``): a number jumped over
  is lost until it arrives late; ``loss_percent`` = lost / (lost + received). After a
  silence the 8-bit number cannot say how many were lost: ``heartbeat_age_s`` tells;
- ``rates_hz``: per message type, the vehicle's arrival rate over the last
  ``rate_window_s`` (2 s);
- ``callback_errors``: subscriber exceptions; ``io_errors``: errors reading or writing
  the connection (the loop carries on); ``unknown_messages``: ids the dialect lacks;
- ``device``: a serial link's device (the one open, or the one lost);
  ``device_problem``: in words, why it is not open now (None while it is);
  ``reopens``: how many times it was opened again; ``not_sent``: messages not sent
  because the device was gone;
- ``signing``: ``off`` (no key, nothing signed), ``on`` (key set, the vehicle's
  signatures good), ``no key: the vehicle signs`` (it will refuse what the station
  sends), ``wrong key`` (signed with another key), ``vehicle unsigned`` (key set, the
  vehicle's packets unsigned and refused);
- ``problems``: what makes the link degraded, in words (empty when healthy);
- ``reboots``, ``last_reboot``: the vehicle's reboots seen (below), the latest one;
  ``clock_restarts``: its clock went back and carried on with no silence before it
  (a log replayed again), which is not a reboot.

``describe()`` says it in a few words: ``link up, 100 Hz IMU, 0.3 % lost`` or
``no heartbeat for 4.2 s``.

Reboots
-------
The vehicle's time since boot, in every message that carries it, goes through a
``RebootDetector`` (``gcs.telemetry.reboot``: what counts as evidence, and what does
not). A confirmed reboot is counted (``LinkHealth.reboots``, ``last_reboot``) and
handed to ``subscribe_reboots`` callbacks on the receive thread *before* the message
that confirmed it is delivered, so a subscriber has forgotten what the vehicle held
before any message of the new boot reaches the others. Another vehicle elected starts
the clock afresh.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from gcs.contract.autopilots import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    Autopilot,
    VehicleFrame,
    heartbeat_dialect,
)
from gcs.contract.dialect import (
    HIGHRES_IMU_GYRO_FIELDS,
    STATION_COMPONENT_ID,
    STATION_SYSTEM_ID,
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    address_sends,
    check_signing_key,
    connect,
    mavlink,
    receive,
    said_name,
    track_senders,
)
from gcs.telemetry.held_samples import HeldSampleAssembler
from gcs.telemetry.reboot import BOOT_CLOCKS, Reboot, RebootDetector, boot_time_s
from gcs.telemetry.samples import AssemblerStats, Sample, SampleAssembler
from gcs.telemetry.sequence import SequenceCounter
from gcs.telemetry.serial_device import device_error, raise_on_write_failure, serial_target
from gcs.telemetry.subscribers import Subscribers

DEFAULT_CONNECTION = "udpin:127.0.0.1:14550"

_NOT_VEHICLE_TYPES = frozenset(
    getattr(mavlink, f"MAV_TYPE_{name}")
    for name in ("GCS", "ANTENNA_TRACKER", "ONBOARD_CONTROLLER", "GIMBAL", "ADSB", "CAMERA",
                 "CHARGING_STATION", "FLARM", "SERVO", "ODID", "BATTERY", "PARACHUTE", "LOG",
                 "OSD", "IMU", "GPS", "WINCH", "ILLUMINATOR", "GRIPPER")
    if hasattr(mavlink, f"MAV_TYPE_{name}")
)
TELEMETRY_TO_ADOPT = 10
"""Rate or attitude messages a system must stream to be taken for the vehicle."""
TELEMETRY_TYPES = frozenset(("HIGHRES_IMU", "SERVO_OUTPUT_RAW", "ATTITUDE", "RAW_IMU",
                             "SCALED_IMU", "SCALED_IMU2", "ACTUATOR_OUTPUT_STATUS"))
IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
FOREIGN = (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4)
"""Autopilots whose telemetry is not the contract's (``gcs.contract.autopilots``)."""
REELECT_AFTER_S = 10.0
CONFLICT_WINDOW_S = 2.0
MAX_SYSTEMS = 16
"""Other systems listed at most; more are counted, not listed."""
NOMINAL_IMU_HZ = 100.0
DEGRADED_RATE = 0.8
"""An IMU stream below this fraction of nominal is a degraded link."""
DEGRADED_LOSS_PERCENT = 5.0
LINK_EVENT_KINDS = ("lost", "restored", "device lost", "device reopened")
UDP_RECEIVE_BYTES = 1 << 20
"""The receive buffer asked for on a UDP connection (the kernel caps it at
``net.core.rmem_max``): about a second of three vehicles' telemetry at 100 Hz (a
datagram takes ~1 kB of it), where the default 208 kB holds ~0.2 s, the time a busy
interpreter may leave the receive thread waiting. Not more: a station that cannot keep
up should lose packets and say so ("% lost"), not show telemetry seconds old."""
DEVICE_CHECK_S = 1.0
"""While nothing arrives, a serial link checks this often that its device is still there."""


def is_vehicle_heartbeat(msg) -> bool:
    """A HEARTBEAT from a vehicle, not from a station, gimbal, camera or companion."""
    return (msg.get_type() == "HEARTBEAT" and msg.type not in _NOT_VEHICLE_TYPES
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else str(value)


def _refuse_unsigned(_mav, _msg_id: int) -> bool:
    """Signing's allow_unsigned_callback: with a key set, nothing unsigned is accepted."""
    return False


@dataclass(frozen=True)
class LinkEvent:
    """What happened on the link (module docstring): ``kind`` (``LINK_EVENT_KINDS``),
    ``text`` in an operator's words, the serial ``device`` concerned, ``seconds`` the
    link or device was down (``restored``, ``device reopened``), ``detail`` (the
    system's words for a lost device)."""

    kind: str
    text: str
    device: str | None = None
    seconds: float | None = None
    detail: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in LINK_EVENT_KINDS:
            raise ValueError(f"a link event is one of {LINK_EVENT_KINDS}, got {self.kind!r}")


@dataclass(frozen=True)
class LinkHealth:
    """A snapshot of the link's state (see the module docstring for each field)."""

    connected: bool
    vehicle: tuple[int, int]
    heartbeat_age_s: float | None
    message_age_s: float | None
    messages_received: int
    other_messages: int
    bad_packets: int
    bad_bytes: int
    signature_rejected: int
    lost_packets: int
    loss_percent: float
    callback_errors: int
    io_errors: int
    rates_hz: dict[str, float] = field(default_factory=dict)
    late_packets: int = 0
    duplicate_packets: int = 0
    unknown_messages: int = 0
    signing: str = "off"
    systems: dict[int, dict] = field(default_factory=dict)
    conflict: str | None = None
    problems: tuple[str, ...] = ()
    device: str | None = None
    device_problem: str | None = None
    reopens: int = 0
    not_sent: int = 0
    reboots: int = 0
    last_reboot: Reboot | None = None
    clock_restarts: int = 0

    @property
    def status(self) -> str:
        """``lost`` (no heartbeat), ``degraded`` (``problems``) or ``up``."""
        if not self.connected:
            return "lost"
        return "degraded" if self.problems else "up"

    def describe(self) -> str:
        """A few words for an operator: ``link up, 100 Hz IMU, 0.3 % lost``."""
        if self.heartbeat_age_s is None:
            text = "no heartbeat yet"
            if self.messages_received:
                text += f" ({self.messages_received} messages)"
        elif not self.connected:
            text = f"no heartbeat for {self.heartbeat_age_s:.1f} s"
        elif self.problems:
            text = "link degraded: " + "; ".join(self.problems)
        else:
            imu_hz = max((self.rates_hz.get(k, 0.0) for k in IMU_TYPES), default=0.0)
            text = f"link up, {imu_hz:.0f} Hz IMU, {self.loss_percent:.1f} % lost"
        if self.device_problem and self.device_problem not in self.problems:
            text += f"; {self.device_problem}"
        extras = [(self.bad_packets, "bad packets"),
                  (self.signature_rejected, "refused by signing"),
                  (self.callback_errors, "callback errors"), (self.io_errors, "I/O errors"),
                  (self.not_sent, "not sent"), (self.reopens, "device reopened")]
        return text + "".join(f", {n} {what}" for n, what in extras if n)


def _check_periods(**values: float) -> None:
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


class Transport:
    """One MAVLink connection (a UDP port, a serial device, a TCP socket) and its two
    threads, shared by the ``Link`` of each vehicle on it (module docstring: threads,
    serial devices, sharing). A ``Link`` made from a connection string owns one."""

    def __init__(self, connection: str = DEFAULT_CONNECTION, *,
                 signing_key: bytes | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 heartbeat_period_s: float = 1.0, poll_s: float = 0.05,
                 reopen_period_s: float = 0.5) -> None:
        if not isinstance(connection, str) or not connection.strip():
            raise ValueError(f"connection must be a pymavlink connection string, "
                             f"got {connection!r}")
        _check_periods(heartbeat_period_s=heartbeat_period_s, poll_s=poll_s,
                       reopen_period_s=reopen_period_s)
        if not callable(clock):
            raise ValueError("clock must be a callable returning seconds")
        self.connection = connection
        self.serial = serial_target(connection)  # None: not a serial link
        self.reopen_period_s = float(reopen_period_s)
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.poll_s = float(poll_s)
        self._signing_key = None if signing_key is None else check_signing_key(signing_key)
        self.clock = clock

        self._conn = None
        self._io_lock = threading.Lock()  # every use of the pymavlink connection
        self._state_lock = threading.Lock()  # counters, systems, devices
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._links: tuple[Link, ...] = ()  # the vehicles' links on it (copy on write)
        self._device: str | None = None  # the serial device open (or lost)
        self._device_id: tuple[int, int] | None = None  # its (st_dev, st_ino, ...) at opening
        self._device_lost: tuple[float, str] | None = None  # (when, why): not open now
        self._device_failed: str | None = None  # a sender saw it fail: the receiver acts
        self._reopen_error: str | None = None
        self._reopens = 0
        self._next_watch = -math.inf
        self._last_device_check = -math.inf
        self._last_reopen_try = -math.inf  # time.monotonic() of the last try
        self._last_message: float | None = None  # anything decoded, from anyone
        self._systems: dict[int, dict] = {}  # what each system sent (bounded)
        self._counts = dict.fromkeys(
            ("bad_packets", "bad_bytes", "signature_rejected", "io_errors",
             "unknown_messages", "other_systems"), 0)
        self._signatures = {"good": None, "bad": None, "unsigned": None, "signed": None}
        self._signature_counts = (0, 0, 0, 0)

    # -- lifecycle ---------------------------------------------------------------------

    def start(self) -> Transport:
        """Open the connection and start the receive and heartbeat threads."""
        if self._conn is not None or self._stop.is_set():
            raise RuntimeError("a Link is started once")
        if self.serial is not None:
            device = self.serial.find()
            if device is None:
                raise OSError(f"no serial device: nothing at {self.serial.describe()}")
            self._conn = self._open(device)
            self._device = device
        else:
            self._conn = self._open(self.connection)
        self._threads = [
            threading.Thread(target=self._receive_loop, name="mavlink-rx", daemon=True),
            threading.Thread(target=self._heartbeat_loop, name="mavlink-hb", daemon=True),
        ]
        for thread in self._threads:
            thread.start()
        return self

    def _open(self, where: str):
        """A pymavlink connection to ``where`` (a connection string, or a serial
        device at the target's baud) as the station, set up as the link reads it."""
        if self.serial is not None:
            conn = connect(where, STATION_SYSTEM_ID, STATION_COMPONENT_ID,
                           baud=self.serial.baud)
            raise_on_write_failure(conn)
            st = os.stat(where)
            self._device_id = (st.st_dev, st.st_ino, st.st_rdev)
        else:
            conn = connect(where, STATION_SYSTEM_ID, STATION_COMPONENT_ID)
        conn.mav.robust_parsing = True  # bad bytes come back as BAD_DATA, never raise
        track_senders(conn)
        address_sends(conn)
        if isinstance(getattr(conn, "port", None), socket.socket) and self.serial is None:
            try:  # room for a few seconds of several vehicles while this thread waits
                conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BYTES)
            except OSError:  # the system's limit: its default then
                pass
        if self._signing_key is not None:
            conn.setup_signing(self._signing_key, sign_outgoing=True,
                               allow_unsigned_callback=_refuse_unsigned)
        return conn

    def stop(self) -> None:
        """Stop both threads and close the connection (idempotent)."""
        self._stop.set()
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        self._threads = []
        conn = self._conn
        if conn is not None:
            with self._io_lock:
                try:
                    conn.close()
                except Exception:  # closing a dead port: nothing left to do
                    pass

    @property
    def running(self) -> bool:
        return self._conn is not None and not self._stop.is_set()

    def __enter__(self) -> Transport:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def shared_by_senders(self) -> bool:
        """Whether several peers may speak on it (a UDP port bound with ``udpin``): a
        vehicle's messages must then be sent to its own address."""
        return bool(getattr(self._conn, "udp_server", False))

    # -- the links on it ---------------------------------------------------------------

    def attach(self, link: Link) -> None:
        with self._state_lock:
            if link not in self._links:
                self._links = (*self._links, link)

    def detach(self, link: Link) -> None:
        with self._state_lock:
            self._links = tuple(k for k in self._links if k is not link)

    def claimed(self, asking: Link) -> frozenset[int]:
        """The systems the other links on it are the links of (pinned, or elected)."""
        return frozenset(s for s in (k.claim for k in self._links if k is not asking)
                         if s is not None)

    def systems(self) -> dict[int, dict]:
        """What each system heard on it sent (a copy): ``component``, ``type``,
        ``autopilot``, ``vehicle`` (its HEARTBEAT is a vehicle's), ``heartbeats``,
        ``messages``, ``telemetry``, ``last_seen`` (on the clock), ``address`` (the
        latest it spoke from), ``name`` (what it says it is called: None until said)."""
        with self._state_lock:
            return {k: dict(v) for k, v in self._systems.items()}

    # -- sending -----------------------------------------------------------------------

    @property
    def mav(self):
        if self._conn is None:
            raise RuntimeError("the link is not started")
        return self._conn.mav

    def send(self, msg, address=None) -> bool:
        """Send one pymavlink message (from any thread; signed if a key is set), to
        ``address`` alone on a UDP port several peers share (None: to every peer).
        False when it could not go because the serial device is gone."""
        if not self.running:
            raise RuntimeError("the link is not running")
        with self._io_lock:
            if self._device_lost is not None or self._device_failed is not None:
                return False  # the device is gone: the station says so, not send
            if self.serial is None:
                self._conn.send_to = address
                try:
                    self._conn.mav.send(msg)
                finally:
                    self._conn.send_to = None
            else:
                try:
                    self._conn.mav.send(msg)
                except Exception as exc:  # the device went: the receive thread reopens it
                    self._device_failed = f"write failed: {device_error(exc)}"
                    return False
        return True

    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            if self._device_lost is not None:  # nothing to send it on
                self._stop.wait(self.heartbeat_period_s)
                continue
            try:
                msg = self._conn.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE)
                sent = self.send(msg)  # for every peer
                for link in self._links:
                    link._sent_heartbeat(self, msg, sent)
            except Exception:
                if self._stop.is_set():
                    break
                with self._state_lock:
                    self._counts["io_errors"] += 1
            self._stop.wait(self.heartbeat_period_s)

    # -- what the links read -----------------------------------------------------------

    def counts(self) -> dict[str, int]:
        """The connection's counters (a copy) and ``reopens``."""
        with self._state_lock:
            return {**self._counts, "reopens": self._reopens}

    @property
    def device(self) -> str | None:
        return self._device

    @property
    def device_gone(self) -> bool:
        return self._device_lost is not None or self._device_failed is not None

    def device_words(self, now: float) -> str | None:
        """Why the serial device is not open, in words (None: it is, or no serial)."""
        with self._state_lock:
            lost, error = self._device_lost, self._reopen_error
        if lost is None:
            return None
        since, why = lost
        text = (f"{self._device} gone for {now - since:.1f} s ({why}); looking for "
                f"{self.serial.describe()} every {self.reopen_period_s:g} s")
        if error:
            text += f" (last try: {error})"
        return text

    def signing_state(self, now: float) -> str:
        """The signing word of ``LinkHealth`` from what was seen in the last 5 s."""
        with self._state_lock:
            seen = dict(self._signatures)

        def recent(what: str) -> bool:
            t = seen[what]
            return t is not None and now - t <= 5.0

        if self._signing_key is None:
            return "no key: the vehicle signs" if recent("signed") else "off"
        if recent("good"):
            return "on"
        if recent("bad"):
            return "wrong key"
        if recent("unsigned"):
            return "vehicle unsigned"
        return "on"

    # -- threads -----------------------------------------------------------------------

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            if self.serial is not None and (self._device_lost is not None
                                            or self._device_failed is not None):
                self._reopen_device()
                self._watch()
                continue
            conn = self._conn
            try:
                with self._io_lock:
                    msg, truncated = receive(conn)
                if msg is None and not truncated:
                    conn.select(self.poll_s)  # wakes as soon as bytes arrive
            except Exception as exc:  # a socket error, a device gone, a pymavlink surprise
                self._transport_failed(exc)
                continue
            try:
                if truncated:  # a datagram ended inside a packet: its tail is dropped
                    with self._state_lock:
                        self._counts["bad_packets"] += 1
                elif msg is not None:
                    self._note_signatures(conn.mav.signing)
                    self._handle(msg, conn.last_sender)
                self._watch()
            except Exception:  # a pymavlink surprise: count, carry on
                with self._state_lock:
                    self._counts["io_errors"] += 1
                self._stop.wait(self.poll_s)

    def _transport_failed(self, exc: Exception) -> None:
        """Reading failed: a serial device is gone; anything else is counted."""
        if self.serial is not None:
            self._lose_device(f"read failed: {device_error(exc)}")
            return
        with self._state_lock:
            self._counts["io_errors"] += 1
        self._stop.wait(self.poll_s)

    def _watch(self) -> None:
        """Each link's heartbeat lost and restored, and, while nothing comes, whether
        a serial device is still there; at most every ``poll_s``."""
        now = self.clock()
        if now < self._next_watch:
            return
        self._next_watch = now + self.poll_s
        quiet = self._last_message is None or now - self._last_message >= DEVICE_CHECK_S
        if self.serial is not None and self._device_lost is None and quiet:
            self._check_device(now)
        for link in self._links:
            link._watch(self, now)

    def _check_device(self, now: float) -> None:
        if now - self._last_device_check < DEVICE_CHECK_S:
            return
        self._last_device_check = now
        try:
            st = os.stat(self._device)
            same = (st.st_dev, st.st_ino, st.st_rdev) == self._device_id
        except OSError:
            same = False
        if not same:
            self._lose_device(f"{self._device} no longer names the device opened")

    def _lose_device(self, why: str) -> None:
        """The serial device is gone: close it; the receive loop looks for it again."""
        now = self.clock()
        with self._state_lock:
            self._device_lost = (now, why)
            self._device_failed = None
            self._reopen_error = None
        with self._io_lock:
            try:
                self._conn.close()
            except Exception:  # a dead port may not close cleanly: it is gone either way
                pass
        self._emit(LinkEvent("device lost", f"serial device {self._device} gone ({why}); "
                                            f"looking for {self.serial.describe()} every "
                                            f"{self.reopen_period_s:g} s",
                             self._device, detail=why))

    def _reopen_device(self) -> None:
        """One try at the serial candidates, ``reopen_period_s`` after the last one (a
        device that opens and fails at once is not hammered)."""
        if self._device_lost is None:  # a sender saw it fail first
            self._lose_device(self._device_failed or "write failed")
        wait = self._last_reopen_try + self.reopen_period_s - time.monotonic()
        if wait > 0 and self._stop.wait(wait):
            return
        self._last_reopen_try = time.monotonic()
        device = self.serial.find()
        if device is not None:
            try:
                conn = self._open(device)
            except Exception as exc:  # there, not openable yet (permissions, busy)
                with self._state_lock:
                    self._reopen_error = f"{device}: {exc}"
            else:
                old = self._conn
                conn.mav.seq = old.mav.seq  # the station's packets keep their numbering
                now = self.clock()
                with self._io_lock, self._state_lock:
                    self._conn = conn
                    since = self._device_lost[0]
                    previous, self._device = self._device, device
                    self._device_lost = None
                    self._device_failed = None
                    self._reopen_error = None
                    self._reopens += 1
                moved = "" if device == previous else f" (was {previous})"
                self._emit(LinkEvent("device reopened",
                                     f"serial device {device} reopened{moved} after "
                                     f"{now - since:.1f} s", device, now - since))

    def _emit(self, event: LinkEvent) -> None:
        """A device event is every link's on it."""
        for link in self._links:
            link._emit(event)

    def _note_signatures(self, signing) -> None:
        """When signed, well signed, wrongly signed and unsigned packets were last seen."""
        counts = (signing.sig_count, signing.goodsig_count, signing.badsig_count,
                  signing.reject_count)
        if counts == self._signature_counts:
            return
        now = self.clock()
        signed, good, bad, rejected = (a - b for a, b in zip(counts, self._signature_counts,
                                                             strict=True))
        self._signature_counts = counts
        with self._state_lock:
            for what, n in (("signed", signed), ("good", good), ("bad", bad),
                            ("unsigned", rejected - bad)):
                if n > 0:
                    self._signatures[what] = now

    def _handle(self, msg, address=None) -> None:
        now = self.clock()
        kind = msg.get_type()
        with self._state_lock:
            c = self._counts
            if kind == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    c["signature_rejected"] += 1
                else:
                    c["bad_packets"] += 1
                    c["bad_bytes"] += len(msg.data)
                return
            if kind.startswith("UNKNOWN_"):
                c["unknown_messages"] += 1
                if self._conn is not None:  # pymavlink keeps the last message of each type
                    self._conn.messages.pop(kind, None)
                return
            source = (msg.get_srcSystem(), msg.get_srcComponent())
            entry = self._note_system(msg, kind, source, address, now)
            self._last_message = now
        for link in self._links:
            link._take(self, msg, kind, source, entry, address, now)

    def _note_system(self, msg, kind: str, source: tuple[int, int], address,
                     now: float) -> dict | None:
        """What each system on the link sent (bounded: ``MAX_SYSTEMS``)."""
        entry = self._systems.get(source[0])
        if entry is None:
            if len(self._systems) >= MAX_SYSTEMS:
                self._counts["other_systems"] += 1
                return None
            entry = self._systems[source[0]] = {
                "component": source[1], "type": None, "autopilot": None, "vehicle": False,
                "heartbeats": 0, "messages": 0, "telemetry": 0, "last_seen": now,
                "address": None, "name": None}
        entry["messages"] += 1
        entry["last_seen"] = now
        if address is not None:
            entry["address"] = address_text(address)
        if kind == "HEARTBEAT":
            entry["heartbeats"] += 1
            entry["type"] = _enum_name("MAV_TYPE", msg.type)
            entry["autopilot"] = _enum_name("MAV_AUTOPILOT", msg.autopilot)
            entry["vehicle"] = is_vehicle_heartbeat(msg)
            if entry["vehicle"]:
                entry["component"] = source[1]
        elif kind in TELEMETRY_TYPES:
            entry["telemetry"] += 1
        elif kind == "STATUSTEXT":
            name = said_name(msg.text)
            if name is not None:
                entry["name"] = name
        return entry


def address_text(address) -> str:
    """A UDP sender ``(host, port)`` as ``host:port``."""
    if isinstance(address, tuple) and len(address) >= 2:
        return f"{address[0]}:{address[1]}"
    return str(address)


class Link:
    """The station's MAVLink link to one vehicle (threads: module docstring).

    ``Link("udpin:127.0.0.1:14550")`` opens its own connection (``start``, ``stop``).
    ``Link(transport, vehicle_system=2)`` is vehicle 2's link on a ``Transport`` that
    other vehicles' links share (started and stopped by its owner; ``start``, ``stop``
    attach and detach the link); with several transports (a sequence) it is bound to
    the first on which its vehicle speaks. Without ``vehicle_system`` the vehicle is
    elected (module docstring) among the systems no other link on it claims.
    """

    def __init__(self, connection: str | Transport | Sequence[Transport] = DEFAULT_CONNECTION,
                 *, signing_key: bytes | None = None, heartbeat_timeout_s: float = 3.0,
                 clock: Callable[[], float] | None = None,
                 heartbeat_period_s: float = 1.0, rate_window_s: float = 2.0,
                 poll_s: float = 0.05, vehicle_system: int | None = None,
                 nominal_imu_hz: float = NOMINAL_IMU_HZ, reopen_period_s: float = 0.5) -> None:
        _check_periods(heartbeat_timeout_s=heartbeat_timeout_s,
                       rate_window_s=rate_window_s)
        if vehicle_system is not None and not (
                isinstance(vehicle_system, int) and 1 <= vehicle_system <= 255):
            raise ValueError(f"vehicle_system must be a system id 1..255, got {vehicle_system!r}")
        if isinstance(connection, Transport | list | tuple):
            transports = (connection,) if isinstance(connection, Transport) else tuple(
                connection)
            if not transports or not all(isinstance(t, Transport) for t in transports):
                raise ValueError("a shared link needs one or more Transports")
            if signing_key is not None:
                raise ValueError("a shared link signs as its transport does")
            self._own = None
            clock = transports[0].clock if clock is None else clock
        else:
            self._own = Transport(connection, signing_key=signing_key,
                                  clock=time.monotonic if clock is None else clock,
                                  heartbeat_period_s=heartbeat_period_s, poll_s=poll_s,
                                  reopen_period_s=reopen_period_s)
            transports = (self._own,)
            clock = self._own.clock
        if not callable(clock):
            raise ValueError("clock must be a callable returning seconds")
        self._transports = transports
        # the one its vehicle speaks on (one transport: that one, from the start)
        self._bound: Transport | None = transports[0] if len(transports) == 1 else None
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.rate_window_s = float(rate_window_s)
        self._clock = clock

        self._state_lock = threading.Lock()  # counters, vehicle id, subscribers
        self._started = False
        self._stopped = False
        self._subscribers: Subscribers[object] = Subscribers()
        self._sent_subscribers: Subscribers[object] = Subscribers()
        self._event_subscribers: Subscribers[LinkEvent] = Subscribers()
        self._not_sent = 0
        self._was_connected = False
        self._lost_heartbeat_at: float | None = None  # the last heartbeat before a loss
        self._reboot_subscribers: Subscribers[Reboot] = Subscribers()
        self._boot = RebootDetector()
        self._last_reboot: Reboot | None = None

        self._pinned = vehicle_system
        self._vehicle = (vehicle_system or VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
        self._vehicle_learnt = False
        self._nominal_imu_hz = float(nominal_imu_hz)
        self._addresses: dict[object, float] = {}  # the vehicle's senders, last heard
        self._last_heartbeat: float | None = None
        self._last_message: float | None = None
        self._autopilot: int | None = None  # the vehicle's HEARTBEAT.autopilot
        self._counts = dict.fromkeys(("messages_received", "other_messages"), 0)
        self._elsewhere: tuple[str, float] | None = None  # (connection, when) it was heard
        self._sequence = SequenceCounter()
        self._recent_loss: deque[tuple[float, int, int]] = deque()  # (t, received, lost)
        self._arrivals: dict[str, deque[float]] = {}

    # -- lifecycle ---------------------------------------------------------------------

    def start(self) -> Link:
        """Open the connection and start its threads (a shared one: listen on it)."""
        if self._started:
            raise RuntimeError("a Link is started once")
        if self._own is None and not all(t.running for t in self._transports):
            raise RuntimeError("a shared link's transports are started by their owner")
        for transport in self._transports:
            transport.attach(self)
        self._started = True
        if self._own is not None:
            try:
                self._own.start()
            except BaseException:
                self._own.detach(self)
                raise
        return self

    def stop(self) -> None:
        """Stop listening; a link's own connection is stopped and closed (idempotent)."""
        self._stopped = True
        for transport in self._transports:
            transport.detach(self)
        if self._own is not None:
            self._own.stop()

    @property
    def running(self) -> bool:
        return self._started and not self._stopped and all(
            t.running for t in self._transports)

    def __enter__(self) -> Link:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def connection(self) -> str:
        """The connection string its vehicle is on (before it spoke on one of several:
        all of them, separated by spaces)."""
        bound = self._bound
        if bound is not None:
            return bound.connection
        return " ".join(t.connection for t in self._transports)

    @property
    def transport(self) -> Transport | None:
        """The transport its vehicle speaks on (None: not heard yet on one of several)."""
        return self._bound

    @property
    def heartbeat_period_s(self) -> float:
        """How often the station's HEARTBEAT goes out on its connection."""
        return (self._bound or self._transports[0]).heartbeat_period_s

    @property
    def _conn(self):
        """The pymavlink connection its vehicle is on (what it keeps: tests look)."""
        return (self._bound or self._transports[0])._conn

    @property
    def claim(self) -> int | None:
        """The system this link is the link of: pinned, or elected (None: not yet)."""
        if self._pinned is not None:
            return self._pinned
        return self._vehicle[0] if self._vehicle_learnt else None

    @property
    def pinned(self) -> int | None:
        return self._pinned

    def pin(self) -> int | None:
        """Keep the vehicle elected from now on (another vehicle is served beside it:
        this link must never move to another system). Returns the system pinned (None:
        none elected yet, the link still elects, among the systems nobody claims)."""
        with self._state_lock:
            if self._pinned is None and self._vehicle_learnt:
                self._pinned = self._vehicle[0]
            return self._pinned

    # -- sending -----------------------------------------------------------------------

    @property
    def mav(self):
        """The pymavlink ``MAVLink`` object: build messages with ``link.mav.<name>_encode``.

        Encode only; send them with ``link.send`` (which holds the lock).
        """
        transport = self._bound or self._transports[0]
        if not self._started or transport._conn is None:
            raise RuntimeError("the link is not started")
        return transport.mav

    def send(self, msg) -> None:
        """Send one pymavlink message to the vehicle (from any thread; signed if a key
        is set): on a UDP port several peers share, to the vehicle's own address only
        (before it spoke there is nobody to send it to, and it is not sent)."""
        if not self.running:
            raise RuntimeError("the link is not running")
        transport = self._bound
        if transport is None:  # not heard yet on any of its connections: nobody to send to
            return
        address = None
        if transport.shared_by_senders:
            address = self.address
            if address is None:
                return  # nobody to send it to yet (pymavlink's UDP server would drop it)
        if not transport.send(msg, address):
            with self._state_lock:
                self._not_sent += 1  # the device is gone: counted, not failed
            return
        self._sent_subscribers.notify(msg)

    @property
    def address(self):
        """The address the vehicle last spoke from (UDP; None: not heard, or one peer)."""
        with self._state_lock:
            if not self._addresses:
                return None
            return max(self._addresses, key=self._addresses.get)

    def _sent_heartbeat(self, transport: Transport, msg, sent: bool) -> None:
        """The transport sent the station's HEARTBEAT to every peer: this link's too."""
        if transport is not self._bound:
            return
        if sent:
            self._sent_subscribers.notify(msg)
        else:
            with self._state_lock:
                self._not_sent += 1

    def subscribe_sent(self, callback: Callable[[object], None]) -> Callable[[], None]:
        """Call ``callback(msg)`` for each message the station sent, on the sender's
        thread, after it went out. Returns the unsubscribe function."""
        return self._sent_subscribers.subscribe(callback)

    def subscribe_events(self, callback: Callable[[LinkEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on the receive thread for each ``LinkEvent``."""
        return self._event_subscribers.subscribe(callback)

    # -- receiving ---------------------------------------------------------------------

    def subscribe(self, callback: Callable[[object], None]) -> Callable[[], None]:
        """Call ``callback(msg)`` on the receive thread for each vehicle message.

        Returns a function that unsubscribes (idempotent).
        """
        return self._subscribers.subscribe(callback)

    def subscribe_reboots(self, callback: Callable[[Reboot], None]) -> Callable[[], None]:
        """Call ``callback(reboot)`` on the receive thread when the vehicle is seen to
        have rebooted, before the message that showed it is delivered (module
        docstring); returns the unsubscribe function."""
        return self._reboot_subscribers.subscribe(callback)

    @property
    def reboots(self) -> int:
        """Reboots of the vehicle seen on this link so far."""
        with self._state_lock:
            return self._boot.reboots

    @property
    def last_reboot(self) -> Reboot | None:
        with self._state_lock:
            return self._last_reboot

    @property
    def boot_clock_age_s(self) -> float | None:
        """Seconds since the vehicle's boot clock was last read going on as before
        (``RebootDetector.clock_heard_s``); None before any reading."""
        with self._state_lock:
            heard = self._boot.clock_heard_s
        return None if heard is None else self._clock() - heard

    @property
    def vehicle(self) -> tuple[int, int]:
        """(system, component) of the vehicle: learnt from its first HEARTBEAT."""
        with self._state_lock:
            return self._vehicle

    @property
    def autopilot(self) -> int | None:
        """The vehicle's MAV_AUTOPILOT, from its HEARTBEAT (None until one arrived): how
        it encodes integer parameters (``gcs.contract.parameters.bytewise_encoding``)."""
        with self._state_lock:
            return self._autopilot

    def systems(self) -> dict[int, dict]:
        """Every system heard on its transports (``Transport.systems``), this vehicle
        included; a system heard on several: the latest heard."""
        out: dict[int, dict] = {}
        for transport in self._transports:
            for system, entry in transport.systems().items():
                entry["connection"] = transport.connection
                if system not in out or entry["last_seen"] > out[system]["last_seen"]:
                    out[system] = entry
        return out

    @property
    def said_name(self) -> str | None:
        """The name the vehicle says it has (``gcs.contract.dialect.VEHICLE_NAME_PREFIX``;
        None until it said one)."""
        transport = self._bound
        if transport is None:
            return None
        entry = transport.systems().get(self.vehicle[0])
        return None if entry is None else entry.get("name")

    def health(self) -> LinkHealth:
        """A snapshot of the link's state, now."""
        now = self._clock()
        transport = self._bound or self._transports[0]
        counts = transport.counts()
        signing = transport.signing_state(now)
        device_problem = transport.device_words(now)
        systems = self.systems()
        with self._state_lock:
            c = self._counts
            hb_age = None if self._last_heartbeat is None else now - self._last_heartbeat
            msg_age = None if self._last_message is None else now - self._last_message
            rates = {}
            for kind, arrivals in self._arrivals.items():
                self._prune(arrivals, now)
                if len(arrivals) >= 2:
                    rates[kind] = (len(arrivals) - 1) / max(now - arrivals[0], 1e-9)
                elif arrivals:
                    rates[kind] = 1.0 / self.rate_window_s
            seq = self._sequence.stats
            connected = hb_age is not None and hb_age <= self.heartbeat_timeout_s
            conflict = self._conflict(now)
            problems = self._problems(now, rates, seq, signing, conflict) if connected else ()
            if connected and device_problem:  # heard lately, but nothing more can come
                problems = (*problems, device_problem)
            vehicle = self._vehicle
            systems.pop(vehicle[0], None)
            return LinkHealth(
                connected=connected,
                vehicle=vehicle,
                heartbeat_age_s=hb_age,
                message_age_s=msg_age,
                messages_received=c["messages_received"],
                other_messages=c["other_messages"],
                bad_packets=counts["bad_packets"],
                bad_bytes=counts["bad_bytes"],
                signature_rejected=counts["signature_rejected"],
                lost_packets=seq.lost,
                loss_percent=seq.loss_percent,
                late_packets=seq.late,
                duplicate_packets=seq.duplicates,
                callback_errors=self._subscribers.errors + self._reboot_subscribers.errors,
                io_errors=counts["io_errors"],
                rates_hz=rates,
                unknown_messages=counts["unknown_messages"],
                signing=signing,
                systems=systems,
                conflict=conflict,
                problems=problems,
                device=transport.device,
                device_problem=device_problem,
                reopens=counts["reopens"],
                not_sent=self._not_sent,
                reboots=self._boot.reboots,
                last_reboot=self._last_reboot,
                clock_restarts=self._boot.clock_restarts,
            )

    def _conflict(self, now: float) -> str | None:
        active = sorted(str(a) for a, t in self._addresses.items()
                        if now - t <= CONFLICT_WINDOW_S)
        if len(active) >= 2:
            return (f"two senders claim system {self._vehicle[0]} ({', '.join(active[:4])}): "
                    "whose telemetry this is cannot be told")
        if self._elsewhere is not None and now - self._elsewhere[1] <= CONFLICT_WINDOW_S:
            return (f"system {self._vehicle[0]} is heard on {self._elsewhere[0]} as well as "
                    f"{self.connection}: whose telemetry this is cannot be told")
        return None

    def _problems(self, now, rates, seq, signing, conflict) -> tuple[str, ...]:
        """What makes a connected link degraded, in words."""
        problems = []
        imu_hz = max((rates.get(k, 0.0) for k in IMU_TYPES), default=0.0)
        # a third-party autopilot's nominal rate is what the station asks it for
        dialect = heartbeat_dialect(self._autopilot)
        nominal = (dialect.telemetry_rate_hz if dialect is not None
                   and dialect.telemetry_rate_hz else self._nominal_imu_hz)
        if imu_hz == 0.0:
            problems.append(f"no IMU (nominal {nominal:.0f} Hz)")
        elif imu_hz < DEGRADED_RATE * nominal:
            problems.append(f"IMU at {imu_hz:.0f} Hz (nominal {nominal:.0f})")
        # loss over the last few seconds, not since the start
        recent = self._recent_loss
        if not recent or now - recent[-1][0] >= 0.5:
            recent.append((now, seq.received, seq.lost))
        while len(recent) > 2 and now - recent[1][0] >= 5.0:
            recent.popleft()
        _, received0, lost0 = recent[0]
        lost, received = seq.lost - lost0, seq.received - received0
        if lost + received > 0 and 100.0 * lost / (lost + received) > DEGRADED_LOSS_PERCENT:
            problems.append(f"{100.0 * lost / (lost + received):.0f} % lost lately")
        if signing not in ("off", "on"):
            problems.append(f"signing: {signing}")
        if conflict:
            problems.append(conflict)
        return tuple(problems)

    # -- on the transport's receive thread ---------------------------------------------

    def _watch(self, transport: Transport, now: float) -> None:
        """Heartbeat lost and restored (as ``LinkEvent`` s), at most every ``poll_s``."""
        if transport is not (self._bound or self._transports[0]):
            return
        with self._state_lock:
            last = self._last_heartbeat
        connected = last is not None and now - last <= self.heartbeat_timeout_s
        if connected == self._was_connected:
            return
        self._was_connected = connected
        if not connected:
            self._lost_heartbeat_at = last
            self._emit(LinkEvent("lost", f"link lost: no vehicle heartbeat for "
                                         f"{self.heartbeat_timeout_s:g} s", transport.device))
        elif self._lost_heartbeat_at is not None:
            down = last - self._lost_heartbeat_at
            self._emit(LinkEvent("restored", f"link restored: vehicle heartbeat again after "
                                             f"{down:.1f} s", transport.device, down))

    def _emit(self, event: LinkEvent) -> None:
        self._event_subscribers.notify(event)

    def _take(self, transport: Transport, msg, kind: str, source: tuple[int, int],
              entry: dict | None, address, now: float) -> None:
        """One decoded message from ``transport``: this vehicle's is delivered."""
        with self._state_lock:
            c = self._counts
            if self._pinned is None:
                self._elect(transport, source, entry, now)
            if source[0] != self._vehicle[0] or (
                    self.claim is None and source[0] in transport.claimed(self)):
                c["other_messages"] += 1  # (the contract's system 1, before an election,
                return  # only while no other link is its link)
            if self._bound is None:
                self._bound = transport  # its vehicle speaks here: here it is answered
            elif transport is not self._bound:  # the same system on another connection
                c["other_messages"] += 1
                self._elsewhere = (transport.connection, now)
                return
            self._sequence.add(source, msg.get_seq(), now)
            if address is not None:
                self._addresses[address] = now
                if len(self._addresses) > 8:
                    oldest = min(self._addresses, key=self._addresses.get)
                    del self._addresses[oldest]
            c["messages_received"] += 1
            self._last_message = now
            if is_vehicle_heartbeat(msg):
                self._last_heartbeat = now
                self._vehicle = (self._vehicle[0], source[1])
                self._autopilot = int(msg.autopilot)
            arrivals = self._arrivals.setdefault(kind, deque())
            arrivals.append(now)
            self._prune(arrivals, now)
            reboot = None
            if kind in BOOT_CLOCKS and source[1] == self._vehicle[1]:  # the autopilot's
                t_boot = boot_time_s(msg)
                if t_boot is not None:
                    reboot = self._boot.add(kind, t_boot, now)
                    if reboot is not None:
                        self._last_reboot = reboot
        if reboot is not None:
            self._reboot_subscribers.notify(reboot)  # before the new boot's messages
        self._subscribers.notify(msg)

    def _elect(self, transport: Transport, source: tuple[int, int], entry: dict | None,
               now: float) -> None:
        """Choose the vehicle by what it says (module docstring), never a system
        another link on the transport claims."""
        system = source[0]
        if self._vehicle_learnt and (system == self._vehicle[0] or (
                self._last_heartbeat is not None
                and now - self._last_heartbeat <= REELECT_AFTER_S)):
            return
        if entry is None or not entry["vehicle"] or system in transport.claimed(self):
            return
        if system == VEHICLE_SYSTEM_ID or entry["telemetry"] >= TELEMETRY_TO_ADOPT:
            if self._vehicle_learnt and system != self._vehicle[0]:
                self._last_heartbeat = None  # another vehicle: its own heartbeat counts
                self._addresses.clear()
                self._boot.reset()  # and its own clock
            self._vehicle = (system, entry["component"])
            self._vehicle_learnt = True
            self._bound = transport

    def _prune(self, arrivals: deque[float], now: float) -> None:
        while arrivals and now - arrivals[0] > self.rate_window_s:
            arrivals.popleft()


class SampleFeed:
    """Samples from a link: HIGHRES_IMU + SERVO_OUTPUT_RAW through a ``SampleAssembler``
    (the contract's vehicle), or, once ``configure``d for a third-party autopilot, its
    rate and motor messages through a ``HeldSampleAssembler``
    (``gcs.telemetry.held_samples``).

    Subscribes on construction; ``close()`` (or the ``with`` block's end) unsubscribes.
    Subscribers get each ``Sample`` on the link's receive thread, in time order; a
    subscriber that raises is counted (``callback_errors``) and the others still run.
    Only the primary IMU (``id`` 0) with gyro fields set and servo port 0 are used; other
    HIGHRES_IMU / SERVO_OUTPUT_RAW messages are counted in ``ignored_messages``. A
    vehicle whose HEARTBEAT names ArduPilot or PX4 gives no samples until the feed is
    configured with its frame (its motor order is not ours): its telemetry until then
    is counted in ``waiting_messages``.
    """

    def __init__(self, link: Link, *, max_wait_s: float = 0.05,
                 max_reorder_s: float = 0.02) -> None:
        self._link = link
        self._assembler = SampleAssembler(max_wait_s=max_wait_s, max_reorder_s=max_reorder_s)
        self._held: HeldSampleAssembler | None = None
        self.waiting_messages = 0
        self._lock = threading.RLock()  # the assembler and in-order delivery
        self._subscribers: Subscribers[Sample] = Subscribers()
        self.ignored_messages = 0
        self._unsubscribe = link.subscribe(self._on_message)

    def subscribe(self, callback: Callable[[Sample], None]) -> Callable[[], None]:
        """Call ``callback(sample)`` for each sample; returns the unsubscribe function."""
        return self._subscribers.subscribe(callback)

    @property
    def callback_errors(self) -> int:
        return self._subscribers.errors

    @property
    def stats(self) -> AssemblerStats:
        """The assembler's counters (a snapshot)."""
        with self._lock:
            return (self._held or self._assembler).stats

    def configure(self, autopilot: Autopilot, frame: VehicleFrame) -> None:
        """Take samples from ``autopilot``'s rate and motor messages, its motors in our
        order by ``frame`` (ValueError for an unknown frame). The contract's vehicle
        needs no configuring."""
        held = HeldSampleAssembler(autopilot, frame)
        with self._lock:
            self._held = held

    def held_counts(self) -> tuple[int, AssemblerStats | None]:
        """Lock-free, as ``streams``: telemetry not used while the frame was unknown,
        and the held assembler's counters (None for the contract's vehicle)."""
        held = self._held
        return self.waiting_messages, (held.stats if held is not None else None)

    @property
    def streams(self) -> tuple[str | None, str | None]:
        """The rate and motor messages samples come from (None: not heard yet). Reads
        without the feed's lock (one reference, two strings): a caller may hold its
        own lock while the receive thread delivers a sample into it."""
        held = self._held
        if held is None:
            return ("HIGHRES_IMU", "SERVO_OUTPUT_RAW")
        return (held.rate_message, held.motor_message)

    def flush(self) -> None:
        """Deliver every completed pair now (end of a stream); drop waiting halves."""
        with self._lock:
            self._deliver((self._held or self._assembler).flush())

    def close(self) -> None:
        """Stop listening to the link (idempotent)."""
        self._unsubscribe()

    def __enter__(self) -> SampleFeed:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_message(self, msg) -> None:
        held = self._held
        if held is not None:
            with self._lock:
                self._deliver(held.add_message(msg))
            return
        kind = msg.get_type()
        if kind in TELEMETRY_TYPES and getattr(self._link, "autopilot", None) in FOREIGN:
            with self._lock:
                self.waiting_messages += 1
            return
        if kind == "HIGHRES_IMU":
            usable = (msg.fields_updated & HIGHRES_IMU_GYRO_FIELDS == HIGHRES_IMU_GYRO_FIELDS
                      and getattr(msg, "id", 0) == 0)
        elif kind == "SERVO_OUTPUT_RAW":
            usable = getattr(msg, "port", 0) == 0
        else:
            return
        with self._lock:
            if not usable:
                self.ignored_messages += 1
                return
            self._deliver(self._assembler.add_message(msg))

    def _deliver(self, samples: list[Sample]) -> None:
        for sample in samples:
            self._subscribers.notify(sample)
