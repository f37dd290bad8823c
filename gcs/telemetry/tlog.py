"""Recording MAVLink traffic as a telemetry log (``.tlog``), as it happens.

The format is MAVProxy's and QGroundControl's (``gcs.logs.tlogformat``): each packet,
exactly as it crossed the link, after an 8-byte big-endian count of microseconds since
the Unix epoch (the station's wall clock when the packet was handled). Everything that
reads tlogs (``mavlogdump.py``, MAVProxy, pymavlink's ``mavlink_connection``, and our
own ``gcs.logs.read_tlog`` / ``gcs estimate``) reads what this writes.

Both directions are recorded, as MAVProxy does: ``attach(link)`` takes every packet
the vehicle sends (``link.subscribe``) and every packet the station sends
(``link.subscribe_sent``: its heartbeats, PARAM_SET, COMMAND_LONG, ...; they carry the
station's system id, 255, which is how a reader tells them from the vehicle's).

``record`` is called on the link's receive thread and on whichever thread sends, so it
does no file work: it encodes the record and appends it to a bounded buffer in
memory, under a lock held for microseconds. The buffer goes to the disk in
``write_pending``: on the caller's thread every ``flush_interval_s`` (or megabyte) when
``autoflush`` (a recorder on its own), or on a session recorder's writer thread
(``gcs.server.recording``, ``autoflush=False``), so a slow or failing disk never stops
the link. Writes go through ``gcs.storage.RecordFile``: a failed write leaves the file
cut back to its last whole packet, its buffered packets are dropped and counted
(``RecorderStats.dropped``), and nothing is raised into the link (a message that
cannot be serialized is counted too). ``pause`` drops (and counts) what arrives until
``resume``: how a session keeps a gap whole while its disk is full.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from gcs.logs.tlogformat import encode_record
from gcs.storage import RecordFile

AUTOFLUSH_BYTES = 1024 * 1024
"""On its own (``autoflush``), a recorder writes at least this often, whatever the
interval (a long log written at once stays a megabyte in memory)."""
MAX_PENDING_BYTES = 16 * 1024 * 1024
"""Packets held in memory for the disk at most (minutes of a 100 Hz stream): beyond it
they are dropped and counted, so a stalled disk cannot grow the station's memory."""


class _Message(Protocol):
    def get_msgbuf(self) -> bytes | bytearray: ...


@dataclass(frozen=True)
class RecorderStats:
    """``records``: packets written or waiting to be; ``bytes_written``: on disk;
    ``unserializable``: messages that had no bytes; ``dropped``: packets not recorded
    (the disk refused them, or they came while paused); ``write_errors``: failed
    writes."""

    records: int
    bytes_written: int
    unserializable: int
    dropped: int = 0
    write_errors: int = 0


class TlogRecorder:
    """Appends packets to ``path`` with their wall-clock stamps (see module doc).
    OSError at construction when the file cannot be opened."""

    def __init__(self, path: str | Path, flush_interval_s: float = 0.5,
                 clock: Callable[[], float] = time.time, *, autoflush: bool = True,
                 max_pending_bytes: int = MAX_PENDING_BYTES) -> None:
        if not flush_interval_s > 0:
            raise ValueError("flush_interval_s must be positive")
        self.path = Path(path)
        if self.path.is_dir():
            raise ValueError(f"{self.path} is a directory, not a tlog file")
        self.file = RecordFile(self.path)
        self._clock = clock
        self._flush_interval_s = flush_interval_s
        self._autoflush = autoflush
        self._max_pending = int(max_pending_bytes)
        self._last_flush = clock()
        self._lock = threading.Lock()  # the buffer and the counters
        self._write_lock = threading.Lock()  # one writer at a time, in order
        self._pending = bytearray()
        self._pending_records = 0
        self._paused = False
        self._closed = False
        self._records = 0
        self._bytes = 0
        self._unserializable = 0
        self._dropped = 0
        self._write_errors = 0
        self._unsubscribe: list[Callable[[], None]] = []

    def record(self, msg: _Message, wall_time_s: float | None = None) -> None:
        """Take one packet (its bytes as sent or received); never raises."""
        try:
            packet = bytes(msg.get_msgbuf())
        except Exception:  # a message pymavlink cannot serialize: count it, keep going
            with self._lock:
                self._unserializable += 1
            return
        stamp = self._clock() if wall_time_s is None else wall_time_s
        data = encode_record(stamp, packet)
        with self._lock:
            if self._closed:
                return
            if self._paused or len(self._pending) + len(data) > self._max_pending:
                self._dropped += 1
                return
            self._pending += data
            self._pending_records += 1
            self._records += 1
            due = self._autoflush and (
                len(self._pending) >= AUTOFLUSH_BYTES
                or self._clock() - self._last_flush >= self._flush_interval_s)
        if due:
            self.flush()

    def write_pending(self) -> None:
        """Write the buffered packets. OSError when the disk refuses: the file is cut
        back to its last whole packet and those packets are dropped (counted)."""
        with self._write_lock:
            with self._lock:
                data, n = self._pending, self._pending_records
                self._pending, self._pending_records = bytearray(), 0
                self._last_flush = self._clock()
            if not data:
                return
            try:
                self.file.append(data)
            except OSError:
                with self._lock:
                    self._records -= n
                    self._dropped += n
                    self._write_errors += 1
                raise
            with self._lock:
                self._bytes += len(data)

    def flush(self) -> bool:
        """``write_pending``, its failure counted rather than raised: False if it failed."""
        try:
            self.write_pending()
        except OSError:
            return False
        return True

    def pause(self) -> None:
        """Drop (and count) what is buffered and what comes, until ``resume``."""
        with self._lock:
            self._paused = True
            self._records -= self._pending_records
            self._dropped += self._pending_records
            self._pending, self._pending_records = bytearray(), 0

    def resume(self) -> None:
        with self._lock:
            self._paused = False

    def attach(self, link) -> None:
        """Record what ``link`` delivers (``link.subscribe``) and, when it says,
        what it sends (``link.subscribe_sent``)."""
        self.detach()
        self._unsubscribe.append(link.subscribe(self.record))
        sent = getattr(link, "subscribe_sent", None)
        if sent is not None:
            self._unsubscribe.append(sent(self.record))

    def detach(self) -> None:
        while self._unsubscribe:
            self._unsubscribe.pop()()

    @property
    def stats(self) -> RecorderStats:
        with self._lock:
            return RecorderStats(self._records, self._bytes, self._unserializable,
                                 self._dropped, self._write_errors)

    def close(self) -> None:
        """Detach, write what is buffered (a failure counted) and close (idempotent)."""
        self.detach()
        with self._lock:
            if self._closed:
                return
        self.flush()
        with self._lock:
            self._closed = True
            self._records -= self._pending_records
            self._dropped += self._pending_records
            self._pending, self._pending_records = bytearray(), 0
        with self._write_lock:
            self.file.close()

    def __enter__(self) -> TlogRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
