"""A serial link's device: which one to open, and opening it so that its failure is
seen (``Link`` reopens it: ``gcs.telemetry.link``).

A USB radio or adapter that is pulled and plugged back comes back under the same name
(``/dev/ttyUSB0``, or a udev name such as ``/dev/serial/by-id/usb-FTDI_...``, which
stays the adapter's whatever order things were plugged in) or under a new one
(``/dev/ttyUSB1`` while the old node is still held). The connection setting names
the candidates:

- ``/dev/ttyUSB0`` or ``/dev/ttyUSB0,57600``: one device (pymavlink's own form; the
  baud after the comma, else ``DEFAULT_BAUD``);
- ``/dev/ttyUSB*,57600``: a glob pattern: the first matching device, in name order;
- ``/dev/serial/by-id/usb-X,/dev/ttyUSB*,/dev/ttyACM*,57600``: several paths or
  patterns, tried in that order.

A connection string is a serial one when pymavlink would take it for one: no
``scheme:`` (``udpin:``, ``tcp:``, ...), no ``host:port``, and not a log file.

pymavlink's own ``autoreconnect`` reopens only the same name, and only when a write
fails, and says so by printing; its ``write`` swallows the error. The connection made
here raises instead (``SerialException`` / OSError from reading or writing), so the
link knows the moment the device is gone and says it its own way.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass

DEFAULT_BAUD = 115200
"""pymavlink's default, and the common telemetry radios' (SiK radios often run 57600)."""
_LOG_SUFFIXES = (".tlog", ".bin", ".log", ".raw", ".mavlink", ".px4log", ".ulg", ".csv")
_GLOB = frozenset("*?[")


@dataclass(frozen=True)
class SerialTarget:
    """The devices a serial connection may open, in order, and the baud rate."""

    candidates: tuple[str, ...]
    baud: int = DEFAULT_BAUD

    def find(self) -> str | None:
        """The first candidate that exists now (a pattern's matches in name order)."""
        for candidate in self.candidates:
            if _GLOB & set(candidate):
                matches = sorted(glob.glob(candidate))
                if matches:
                    return matches[0]
            elif os.path.exists(candidate):
                return candidate
        return None

    def describe(self) -> str:
        """``/dev/ttyUSB* at 57600 baud``."""
        return f"{' or '.join(self.candidates)} at {self.baud} baud"


def serial_target(connection: str) -> SerialTarget | None:
    """The serial target a connection string names (None: not a serial connection).
    ValueError for a serial string that names no device or a bad baud rate."""
    text = connection.strip()
    if ":" in text or text.lower().endswith(_LOG_SUFFIXES) or os.path.isfile(text):
        return None  # udpin:, tcp:, host:port (pymavlink's rule), a log file
    parts = [p.strip() for p in text.split(",")]
    baud = DEFAULT_BAUD
    if len(parts) > 1 and parts[-1].isdigit():
        baud = int(parts.pop())
        if not 50 <= baud <= 20_000_000:
            raise ValueError(f"{connection!r}: {baud} is not a serial baud rate")
    candidates = tuple(p for p in parts if p)
    if not candidates:
        raise ValueError(f"{connection!r} names no serial device")
    return SerialTarget(candidates, baud)


def device_error(exc: BaseException) -> str:
    """pyserial's words for a failed device, shorter: ``device disconnected``,
    ``[Errno 5] Input/output error``."""
    text = str(exc)
    if "returned no data" in text:  # pyserial: readable, but nothing: the device went
        return "device disconnected"
    return text.removeprefix("read failed: ").removeprefix("write failed: ")


def raise_on_write_failure(conn) -> None:
    """Make a pymavlink serial connection's ``write`` raise when the device is gone
    (pymavlink's prints "Device ... is dead" and returns -1)."""
    port = conn

    def write(buf) -> int:
        return port.port.write(bytes(buf))

    conn.write = write
