"""Recording MAVLink traffic as a telemetry log (``.tlog``), as it happens.

The format is MAVProxy's and QGroundControl's (``gcs.logs.tlogformat``): each packet,
exactly as it crossed the link, after an 8-byte big-endian count of microseconds since
the Unix epoch (the station's wall clock when the packet was handled). Everything that
reads tlogs (``mavlogdump.py``, MAVProxy, pymavlink's ``mavlink_connection``, and our
own ``gcs.logs.read_tlog`` / ``gcs estimate``) reads what this writes.

``TlogRecorder`` is called from the link's receive thread (and from whoever sends),
so it takes a lock per record; it writes through a file buffer and flushes at least
every ``flush_interval_s``, so a session's memory does not grow with its length and a
crash loses at most that much. A message that cannot be serialized is counted, never
raised into the link.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from gcs.logs.tlogformat import encode_record


class _Message(Protocol):
    def get_msgbuf(self) -> bytes | bytearray: ...


@dataclass(frozen=True)
class RecorderStats:
    records: int
    bytes_written: int
    unserializable: int


class TlogRecorder:
    """Appends packets to ``path`` with their wall-clock stamps (see module doc)."""

    def __init__(self, path: str | Path, flush_interval_s: float = 0.5,
                 clock: Callable[[], float] = time.time) -> None:
        if not flush_interval_s > 0:
            raise ValueError("flush_interval_s must be positive")
        self.path = Path(path)
        if self.path.is_dir():
            raise ValueError(f"{self.path} is a directory, not a tlog file")
        self._file = open(self.path, "ab")  # noqa: SIM115  (kept open for the session)
        self._clock = clock
        self._flush_interval_s = flush_interval_s
        self._last_flush = clock()
        self._lock = threading.Lock()
        self._records = 0
        self._bytes = 0
        self._unserializable = 0
        self._unsubscribe: Callable[[], None] | None = None

    def record(self, msg: _Message, wall_time_s: float | None = None) -> None:
        """Append one packet (its bytes as sent or received)."""
        try:
            packet = bytes(msg.get_msgbuf())
        except Exception:  # a message pymavlink cannot serialize: count it, keep going
            with self._lock:
                self._unserializable += 1
            return
        stamp = self._clock() if wall_time_s is None else wall_time_s
        data = encode_record(stamp, packet)
        with self._lock:
            if self._file.closed:
                return
            self._file.write(data)
            self._records += 1
            self._bytes += len(data)
            now = self._clock()
            if now - self._last_flush >= self._flush_interval_s:
                self._file.flush()
                self._last_flush = now

    def attach(self, link) -> None:
        """Record every message ``link`` delivers (``link.subscribe(callback)``)."""
        self.detach()
        self._unsubscribe = link.subscribe(self.record)

    def detach(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    @property
    def stats(self) -> RecorderStats:
        with self._lock:
            return RecorderStats(self._records, self._bytes, self._unserializable)

    def flush(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.flush()

    def close(self) -> None:
        self.detach()
        with self._lock:
            if not self._file.closed:
                self._file.close()

    def __enter__(self) -> TlogRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
