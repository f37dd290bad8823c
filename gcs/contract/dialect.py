"""pymavlink, imported once, with MAVLink 2 and the common dialect: the one place the
product's MAVLink code gets it from, with the identities both ends use.

pymavlink reads ``MAVLINK20`` when ``mavutil`` is first imported, so it is set here,
before that import; every module that speaks MAVLink imports ``mavutil`` and
``mavlink`` (the generated ``common.xml`` module: message classes, ``MAV_*``
constants) from this one. Only common.xml messages are used, so other tools
(MAVProxy, QGroundControl, ``mavlogdump.py``) read everything we send.

The identities, field sizes and rates of docs/architecture.md §5 live here too, and
``receive``, which both ends use to read UDP without losing datagram boundaries.
"""

from __future__ import annotations

import errno
import ipaddress
import os
import re
import socket
import time

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402  (must follow the environment variable)
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

DIALECT = "common"

VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
STATION_SYSTEM_ID = 255
STATION_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190

# Per-tick telemetry the station's estimators need (docs/architecture.md §5).
TELEMETRY_MESSAGE_IDS = (
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
)
HIGHRES_IMU_GYRO_FIELDS = 0b111000  # fields_updated bits 3-5: xgyro, ygyro, zgyro

SIGNING_KEY_BYTES = 32

STATUSTEXT_CHARS = 50
"""STATUSTEXT carries char[50]; longer texts come in chunks (same id, chunk_seq 0, 1...)."""
STATUSTEXT_MAX_CHUNKS = 256
"""chunk_seq is a uint8: a text is at most this many chunks long."""
NAMED_VALUE_CHARS = 10
"""NAMED_VALUE_FLOAT carries its name in a char[10]."""
CONTROL_RATE_HZ = 100.0
"""The vehicle's control tick and default telemetry rate."""

VEHICLE_NAME_PREFIX = "NAME "
"""A vehicle says its name in a STATUSTEXT (INFO) ``NAME <name>``: MAVLink has no field
for it. The contract's vehicle says it at boot and whenever a ground station it had
not heard from (or not for ``NAME_REPEAT_SILENCE_S``) speaks to it, as an autopilot
sends its banner to a station that connects. The station shows what a vehicle says;
which vehicle is which is the operator's list (docs/architecture.md §5, §6)."""
VEHICLE_NAME_PATTERN = re.compile(r"[A-Za-z0-9._-]{1,32}")
"""A vehicle's name: 1-32 letters, digits, ``.``, ``_``, ``-`` (it fits a STATUSTEXT)."""
NAME_REPEAT_SILENCE_S = 5.0
"""A ground station silent this long is a new one: the vehicle says its name again."""


def check_vehicle_name(name: str) -> str:
    """``name`` if it is a vehicle's name (``VEHICLE_NAME_PATTERN``), else ValueError."""
    if not isinstance(name, str) or not VEHICLE_NAME_PATTERN.fullmatch(name):
        raise ValueError(f"a vehicle's name is 1-32 of A-Z a-z 0-9 . _ -, got {name!r}")
    return name


def said_name(text: object) -> str | None:
    """The name a STATUSTEXT ``NAME <name>`` says (None: not such a text, or not a name)."""
    text = text_field(text)
    if not text.startswith(VEHICLE_NAME_PREFIX):
        return None
    name = text[len(VEHICLE_NAME_PREFIX):].strip()
    return name if VEHICLE_NAME_PATTERN.fullmatch(name) else None


def text_field(raw: object) -> str:
    """A MAVLink char[] field as text, cut at the first NUL (pymavlink gives str; bytes
    are read as ASCII)."""
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def connect(connection: str, source_system: int, source_component: int, **kwargs):
    """``mavutil.mavlink_connection`` with MAVLink 2, the common dialect and our ids.

    ``connection`` is pymavlink's string: ``udpin:127.0.0.1:14550`` binds and replies
    to whoever spoke, ``udpout:127.0.0.1:14550`` sends to a fixed address, ``tcp:``,
    a serial device path, ...

    pymavlink leaves a ``udpout:`` socket unbound until its first send, when the system
    binds it to 0.0.0.0, so anyone on the network could send to it (commands, to a
    vehicle). Sending to a loopback address, it is bound to 127.0.0.1 here instead.
    """
    conn = mavutil.mavlink_connection(
        connection, source_system=source_system, source_component=source_component,
        dialect=DIALECT, **kwargs,
    )
    if isinstance(conn, mavutil.mavudp) and not conn.udp_server and not conn.broadcast:
        try:
            loopback = ipaddress.ip_address(
                socket.gethostbyname(conn.destination_addr[0])).is_loopback
        except (OSError, ValueError):
            loopback = False  # an unresolvable name: pymavlink reports it on sending
        if loopback:
            conn.port.bind(("127.0.0.1", 0))
    return conn


def parse_signing_key(text: str) -> bytes:
    """A signing secret written as 64 hex characters (settings, command lines)."""
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError("a MAVLink signing key is written as hexadecimal") from None
    if len(key) != SIGNING_KEY_BYTES:
        raise ValueError(f"a MAVLink signing key is {2 * SIGNING_KEY_BYTES} hex characters "
                         f"({SIGNING_KEY_BYTES} bytes)")
    return key


def check_signing_key(key: bytes) -> bytes:
    """A MAVLink 2 signing secret: exactly 32 bytes (ValueError otherwise)."""
    if not isinstance(key, bytes | bytearray) or len(key) != SIGNING_KEY_BYTES:
        raise ValueError(f"a MAVLink signing key is {SIGNING_KEY_BYTES} bytes")
    return bytes(key)


def receive(conn) -> tuple[object | None, bool]:
    """The next message from ``conn`` (``conn.recv_msg()``), respecting UDP datagram
    boundaries: ``(message or None, truncated)``.

    pymavlink parses UDP as one byte stream, so a datagram that ends inside a packet
    (a truncated send) leaves its head in the parser, where it swallows the start of
    the next, good datagram. On UDP the packets left from the last datagram are taken
    first, and a tail that is not a whole packet is dropped (``truncated`` True: count
    it as a bad packet). Other transports are streams; they pass straight through.
    """
    mav = conn.mav
    if isinstance(conn, mavutil.mavudp) and mav.buf_len() > 0:
        msg = mav.parse_char(b"")
        if msg is not None:
            conn.post_message(msg)
            return msg, False
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        return None, True
    return conn.recv_msg(), False


def packet_source(packet: bytes | bytearray) -> tuple[int, int] | None:
    """(system, component) in a MAVLink 1 or 2 packet's header (None: not a packet)."""
    if len(packet) >= 10 and packet[0] == mavlink.PROTOCOL_MARKER_V2:
        return packet[5], packet[6]
    if len(packet) >= 6 and packet[0] == mavlink.PROTOCOL_MARKER_V1:
        return packet[3], packet[4]
    return None


MODE_ATTITUDE = 0
"""Level attitude and altitude hold at the firmware's setpoint: the flight-test mode."""
MODE_LAND = 1
"""Descend at the landing speed, and disarm once on the ground."""
VEHICLE_MODES = {MODE_ATTITUDE: "ATTITUDE", MODE_LAND: "LAND"}
"""The contract's custom modes (HEARTBEAT.custom_mode with MAV_AUTOPILOT_GENERIC and
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), set with MAV_CMD_DO_SET_MODE or SET_MODE."""


def is_armed(heartbeat) -> bool:
    return bool(heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def mode_name(heartbeat) -> str:
    """The flight mode a HEARTBEAT reports, in the autopilot's own words: ArduPilot's
    and PX4's mode names (pymavlink's tables), the contract's for our vehicle."""
    if heartbeat.autopilot in (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_AUTOPILOT_PX4):
        return mavutil.mode_string_v10(heartbeat)
    if heartbeat.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return VEHICLE_MODES.get(heartbeat.custom_mode, f"custom {heartbeat.custom_mode}")
    return "no custom mode"


def track_senders(conn) -> None:
    """Make a UDP ``conn`` note who sent each datagram, as ``conn.last_sender``.

    pymavlink's UDP receive keeps the sender only in its set of clients; the station
    needs it per datagram to see two senders claiming one system id. This is
    pymavlink's own ``mavudp.recv`` with the address kept. Other transports have one
    peer and are left alone (``last_sender`` stays None).
    """
    conn.last_sender = None
    if not isinstance(conn, mavutil.mavudp):
        return
    port = conn.port

    def recv(n=None):
        try:
            data, sender = port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return ""
            raise
        if conn.udp_server:
            conn.clients.add(sender)
            conn.clients_last_alive[sender] = time.time()
        elif conn.broadcast:
            conn.last_address = sender
        conn.last_sender = sender
        return data

    conn.recv = recv


def address_sends(conn) -> None:
    """Let a UDP server ``conn`` (``udpin:``) write to one address: while
    ``conn.send_to`` is set, a write goes to that address only.

    pymavlink's UDP server writes every packet to every client that ever spoke to the
    port; with several vehicles on one port a command for one would reach them all.
    The station sets ``send_to`` to the vehicle's own address around each send (under
    its I/O lock) and leaves it None for what is for everyone (its HEARTBEAT). Other
    transports have one peer: ``send_to`` stays None and is not looked at.
    """
    conn.send_to = None
    if not (isinstance(conn, mavutil.mavudp) and conn.udp_server):
        return
    write_to_all = conn.write

    def write(buf):
        if conn.send_to is None:
            return write_to_all(buf)
        try:
            conn.port.sendto(buf, conn.send_to)
        except OSError:  # as pymavlink's own write: a datagram that cannot go is lost
            pass

    conn.write = write


def statustext_chunks(text: str, text_id: int) -> list[tuple[bytes, int, int]]:
    """``text`` as STATUSTEXT fields ``(text, id, chunk_seq)``, the MAVLink 2 way.

    A text of at most ``STATUSTEXT_CHARS`` bytes is one message with id 0. A longer one
    is split into chunks of ``STATUSTEXT_CHARS`` bytes sharing ``text_id`` (1..65535),
    ``chunk_seq`` 0, 1, ...; the last chunk is the short one, so a text whose length is
    a multiple of 50 ends with an empty chunk. Beyond ``STATUSTEXT_MAX_CHUNKS`` chunks
    the text is cut. Non-ASCII characters become ``?``.
    """
    data = text.encode("ascii", "replace")
    if len(data) <= STATUSTEXT_CHARS:
        return [(data, 0, 0)]
    if not 0 < text_id < 2**16:
        raise ValueError(f"a chunked STATUSTEXT's id is 1..65535, got {text_id!r}")
    data = data[:STATUSTEXT_CHARS * STATUSTEXT_MAX_CHUNKS - 1]
    chunks = [data[i:i + STATUSTEXT_CHARS] for i in range(0, len(data), STATUSTEXT_CHARS)]
    if len(chunks[-1]) == STATUSTEXT_CHARS:
        chunks.append(b"")
    return [(chunk, text_id, seq) for seq, chunk in enumerate(chunks)]
