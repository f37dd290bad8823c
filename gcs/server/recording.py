"""A session's recording: its files, written by one writer thread from a queue.

The folder holds:

- ``telemetry.tlog``: every packet as it crossed the link, both directions
  (``TlogRecorder``, in MAVProxy's format; buffered on the link's threads, written
  here);
- ``estimates.csv``: ``t`` (vehicle time) then ``<source>.<parameter>`` and
  ``<source>.<parameter>.sd`` at the estimate rate, empty where a source had no
  trusted value;
- ``events.jsonl``: one JSON object a line, ``{"wall_time_s": ..., "change": {...}}``,
  ``{"wall_time_s": ..., "operator": {...}}``, ``"link"`` (lost, restored, its device
  reopened), ``"recording"`` (below), ...;
- ``params_before.json`` / ``params_after.json``: the vehicle's parameters when first
  known and at the end;
- ``settings.json``: how the station estimated (the frame, the estimator's settings:
  bins, forgetting, actuator compensation, ...; the vehicle's excitation parameters;
  ``station.samples_after_t``, the vehicle time after which the live estimator took
  its samples), so ``gcs estimate`` on the folder or its tlog repeats the live numbers.

The threads that produce records (the link's receive thread, the publisher, the
operator's requests) only put them on a queue or in the tlog's buffer; the writer
thread does the file work, writes the tlog at least every ``flush_period_s`` and syncs
every file to the disk every ``SYNC_PERIOD_S``, so a crash loses at most the one and a
power cut the other, and nobody that the REST API or the dashboard waits on ever
waits for a disk.

When the disk fails
-------------------
Every write goes through ``gcs.storage``: an appended record is whole or absent, a
document is replaced whole or not at all. The first write that fails, whatever the
error (disk full, EIO, a read-only remount; the folder removed, which the writer
notices within ``CHECK_PERIOD_S`` because writes into removed files succeed
silently), stops the recording as a whole, at a record boundary in every file:

- the session goes on; the status (``RecordingStatus``: the snapshot, REST, the strip)
  says ``not recording: disk full (0.0 MB free) since 12:03:10``, and a notice says it
  on the console;
- telemetry packets and estimate rows are dropped and counted (with the vehicle times
  of the first and last rows dropped); events are held in memory (at most
  ``MAX_HELD_EVENTS``: they are few and say what the operator did) and the latest
  parameter and settings documents too;
- every ``RETRY_PERIOD_S`` the writer tries again (with the disk full, once the space
  is back above ``RESUME_FREE_BYTES`` or ``RESUME_FREE_S`` at the recent rate, so a
  freed megabyte does not fill again at once); a folder that was removed is made
  again, with new files.

It resumes at a record boundary: the held events go first, then a ``recording``
event with the gap (``{"state": "recording again", "gap": {"from_wall_s",
"to_wall_s", "seconds", "reason", "error", "dropped", "vehicle_time_s"}}``), then
the documents, then the telemetry and estimates from where they are. The stop
itself is an event too (``{"state": "not recording", ...}``, written with the held
ones). The report marks every gap (``gcs.server.report``).

Before it happens: the free space is checked every ``CHECK_PERIOD_S``; under
``min_free_bytes`` (the ``record_min_free_mb`` setting), or within ``WARN_TIME_LEFT_S``
of full at the rate of the last ``RATE_WINDOW_S``, the status carries a warning
(``disk low: 180 MB free, about 2 h 10 min of recording left at 23 kB/s``), a notice
says it once, and an event records it.
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import io
import json
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from gcs.server.state import Notice, RecordingStatus, clock_text
from gcs.server.strict_json import strict_json
from gcs.session_folder import (  # noqa: F401 - the folder's names, read where it is written
    ESTIMATES,
    EVENTS,
    PARAMS_AFTER,
    PARAMS_BEFORE,
    SETTINGS,
    SETTINGS_FORMAT,
    TLOG,
    read_events,
    read_settings,
)
from gcs.storage import (
    SPACE_ERRNOS,
    RecordFile,
    failure_reason,
    free_bytes,
    replace_file,
    size_text,
    time_left_text,
)
from gcs.telemetry.tlog import TlogRecorder

CHECK_PERIOD_S = 1.0
"""The free space, the write rate and the files' presence are checked this often."""
SYNC_PERIOD_S = 5.0
"""Every file is synced to the disk this often (what a power cut can lose)."""
RETRY_PERIOD_S = 1.0
"""While not recording, the disk is tried again this often."""
RESUME_FREE_BYTES = 1_000_000
RESUME_FREE_S = 30.0
"""A full disk is written again once it has this much room, or this long of the recent
write rate if that is more."""
RATE_WINDOW_S = 30.0
WARN_TIME_LEFT_S = 600.0
"""Within this much recording of a full disk (at the recent rate), the disk is low."""
DEFAULT_MIN_FREE_BYTES = 500_000_000
MAX_HELD_EVENTS = 10_000
DROPPED_KEYS = ("telemetry packets", "estimate rows", "events")

_STOP = object()


def _line(record: dict) -> bytes:
    """One line of ``events.jsonl`` (strict JSON: NaN and infinities become null)."""
    return (json.dumps(strict_json(record)) + "\n").encode("utf-8")


def _csv_line(cells: Sequence[str]) -> bytes:
    out = io.StringIO()
    csv.writer(out).writerow(cells)
    return out.getvalue().encode("utf-8")


class SessionRecorder:
    """Writes one session's folder (see the module docstring). ``notify(Notice)`` is
    called on the writer thread when the recording stops, resumes or the disk runs
    low. OSError at construction when the folder or its files cannot be made."""

    def __init__(self, folder: str | Path, link: Any, estimate_columns: Sequence[str],
                 flush_period_s: float = 0.5, *,
                 min_free_bytes: float = DEFAULT_MIN_FREE_BYTES,
                 notify: Callable[[Notice], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        if not min_free_bytes >= 0:
            raise ValueError(f"min_free_bytes must be >= 0, got {min_free_bytes!r}")
        self.folder = Path(folder)
        self._columns = list(estimate_columns)
        self._flush_period_s = float(flush_period_s)
        self._min_free = float(min_free_bytes)
        self._notify = notify or (lambda _notice: None)
        self._clock = clock
        self._queue: queue.Queue = queue.Queue()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.tlog = TlogRecorder(self.folder / TLOG, autoflush=False)
            try:
                self._events = RecordFile(self.folder / EVENTS)
            except OSError:
                self.tlog.close()
                raise
        except OSError as exc:
            raise OSError(exc.errno, f"cannot record in {self.folder}: {failure_reason(exc)}"
                          f" ({size_text(free_bytes(self.folder))} free)") from exc
        self._estimates: RecordFile | None = None  # opened at the first row
        self._estimates_started = False  # columns fixed (set_columns refuses after)
        self.write_errors = 0
        # the writer thread's own state
        self._written = 0  # bytes of events, estimates and documents (the tlog counts its own)
        self._rates: deque[tuple[float, int]] = deque()
        self._free: int | None = free_bytes(self.folder)
        self._warning: str | None = None
        self._stopped: dict[str, Any] | None = None  # the current gap, while not recording
        self._gaps: list[dict] = []
        self._held: deque[bytes] = deque()
        self._documents: dict[str, bytes] = {}
        self._tlog_dropped = 0
        self._status = RecordingStatus(str(self.folder), free_bytes=self._free)
        self.tlog.attach(link)
        self._thread = threading.Thread(target=self._write_loop, name="session-recorder",
                                        daemon=True)
        self._thread.start()

    def set_columns(self, estimate_columns: Sequence[str]) -> None:
        """Other estimate columns (the vehicle's frame became known); only before the
        first row, so one file holds one model's columns."""
        if self._estimates_started:
            raise RuntimeError("estimates.csv is already written with its columns")
        self._columns = list(estimate_columns)

    # -- producers (any thread) --------------------------------------------------------
    def event(self, record: dict) -> None:
        """One line of ``events.jsonl`` (strict JSON: NaN and infinities become null)."""
        self._queue.put(("event", record))

    def estimates(self, t: float, row: dict[str, float | None]) -> None:
        """One row of ``estimates.csv`` at vehicle time ``t``."""
        self._estimates_started = True
        self._queue.put(("estimates", (t, row)))

    def params(self, name: str, values: dict[str, float]) -> None:
        """``params_before.json`` or ``params_after.json`` (replaced whole)."""
        self._queue.put(("document", (name, dict(values))))

    def settings(self, frame: str, estimator: Any, excitation: dict[str, float],
                 station: dict[str, Any]) -> None:
        """``settings.json``: ``estimator`` is the station's ``FtrConfig``."""
        self._queue.put(("document", (SETTINGS, {
            "format": SETTINGS_FORMAT, "frame": frame,
            # the window in seconds as the estimator takes it, and as the lam per
            # sample period the vehicle's FTR_LAMBDA gives
            "estimator": {**dataclasses.asdict(estimator), "forgetting": estimator.forgetting},
            "excitation": dict(excitation), "station": dict(station)})))

    def flush(self, timeout_s: float = 5.0) -> None:
        """Wait until everything queued so far is written (or held, while the disk
        refuses)."""
        done = threading.Event()
        self._queue.put(("flush", done))
        done.wait(timeout_s)

    def close(self) -> None:
        """Write what is queued, then close every file (idempotent)."""
        if self._thread.is_alive():
            self._queue.put((_STOP, None))
            self._thread.join(timeout=5.0)
        self.tlog.close()
        self._events.close()
        if self._estimates is not None:
            self._estimates.close()

    @property
    def status(self) -> RecordingStatus:
        """The recording now (rebuilt by the writer thread at least every 0.25 s)."""
        return self._status

    # -- the writer thread -------------------------------------------------------------
    def _write_loop(self) -> None:
        now = time.monotonic()
        # the first look at the disk a moment after the start, once the session's
        # listeners (the console) are there to hear a warning
        next_write, next_check, next_sync = now, now + CHECK_PERIOD_S, now + SYNC_PERIOD_S
        next_retry = now
        while True:
            timeout = max(0.0, min(next_write, next_check) - time.monotonic())
            try:
                kind, payload = self._queue.get(timeout=min(timeout, 0.25))
            except queue.Empty:
                kind, payload = None, None
            if kind is _STOP:
                break
            if kind is not None and kind != "flush":
                self._take(kind, payload)
            now = time.monotonic()
            if kind == "flush" or now >= next_write:
                self._write_tlog()
                next_write = now + self._flush_period_s
            if now >= next_check:
                self._check_files()
                self._check_space(now)
                next_check = now + CHECK_PERIOD_S
            if self._stopped is not None and now >= next_retry:
                self._try_resume(self._stopped["reason"] not in _SPACE_REASONS
                                 or self._room_to_resume())
                next_retry = now + RETRY_PERIOD_S
            if now >= next_sync and self._stopped is None:
                self._sync()
                next_sync = now + SYNC_PERIOD_S
            self._status = self._make_status()
            if kind == "flush":
                payload.set()
        # the last words: once more if the disk has room again, then every file synced
        if self._stopped is not None:
            self._try_resume(True)
        self._write_tlog()
        if self._stopped is None:
            self._sync()
        self._status = self._make_status()

    def _take(self, kind: str, payload: Any) -> None:
        if kind == "event":
            line = _line(payload)
            if self._stopped is not None:
                self._hold(line)
                return
            try:
                self._events.append(line)
            except OSError as exc:
                self._stop(exc, EVENTS)
                self._hold(line)
                return
            self._written += len(line)
        elif kind == "estimates":
            t, row = payload
            if self._stopped is not None:
                self._drop_row(t)
                return
            line = _csv_line([f"{t:.3f}", *(
                "" if row.get(k) is None else f"{row[k]:.6g}" for k in self._columns)])
            try:
                self._append_estimates(line)
            except OSError as exc:
                self._stop(exc, ESTIMATES)
                self._drop_row(t)
        elif kind == "document":
            name, values = payload
            data = json.dumps(strict_json(values), indent=1, sort_keys=True).encode("utf-8")
            if self._stopped is not None:
                self._documents[name] = data
                return
            try:
                replace_file(self.folder / name, data)
            except OSError as exc:
                self._stop(exc, name)
                self._documents[name] = data
                return
            self._written += len(data)

    def _append_estimates(self, line: bytes) -> None:
        """One row, after the header when the file is new."""
        if self._estimates is None:
            self._estimates = RecordFile(self.folder / ESTIMATES)
            if self._estimates.size == 0:
                self._estimates.append(_csv_line(["t", *self._columns]))
        self._estimates.append(line)
        self._written += len(line)

    def _write_tlog(self) -> None:
        if self._stopped is not None:
            return
        try:
            self.tlog.write_pending()
        except OSError as exc:
            self._stop(exc, TLOG)
            return
        self._tlog_dropped = self.tlog.stats.dropped  # a gap's packets are counted from here

    def _files(self) -> list[tuple[str, RecordFile]]:
        files = [(TLOG, self.tlog.file), (EVENTS, self._events)]
        if self._estimates is not None:
            files.append((ESTIMATES, self._estimates))
        return files

    def _check_files(self) -> None:
        """A removed folder or file: writes into it succeed and are lost, so look."""
        if self._stopped is not None:
            return
        for name, f in self._files():
            try:
                f.check()
            except OSError as exc:
                self._stop(exc, name)
                return

    def _sync(self) -> None:
        for name, f in self._files():
            try:
                f.sync()
            except OSError as exc:
                self._stop(exc, name)
                return

    # -- stopping and resuming ---------------------------------------------------------
    def _stop(self, exc: OSError, what: str) -> None:
        """A write failed: the recording stops as a whole (module docstring)."""
        self.write_errors += 1
        if self._stopped is not None:
            return
        now = self._clock()
        self._free = free_bytes(self.folder)
        reason = failure_reason(exc)
        error = f"{what}: {exc.strerror or exc}"
        self.tlog.pause()
        self._stopped = {"from_wall_s": now, "reason": reason, "error": error,
                         "errno": exc.errno, "dropped": dict.fromkeys(DROPPED_KEYS, 0),
                         "tlog_dropped": self._tlog_dropped, "rows": [None, None]}
        self._hold(_line({"wall_time_s": now, "recording": {
            "state": "not recording", "reason": reason, "error": error,
            "free_bytes": self._free}}))
        self._tell("alarm", f"{self._make_status().text}: {error}; the session goes on, "
                            "telemetry and estimates are not saved until the disk takes "
                            "them again")

    def _hold(self, line: bytes) -> None:
        if len(self._held) < MAX_HELD_EVENTS:
            self._held.append(line)
        elif self._stopped is not None:
            self._stopped["dropped"]["events"] += 1

    def _drop_row(self, t: float) -> None:
        gap = self._stopped
        gap["dropped"]["estimate rows"] += 1
        rows = gap["rows"]
        rows[0] = t if rows[0] is None else rows[0]
        rows[1] = t

    def _room_to_resume(self) -> bool:
        self._free = free_bytes(self.folder)
        rate = self._rate() or 0.0
        return self._free is None or self._free >= max(RESUME_FREE_BYTES, RESUME_FREE_S * rate)

    def _try_resume(self, worth_trying: bool) -> None:
        """Write again if the disk takes it: the held events, the gap, the documents."""
        gap = self._stopped
        if gap is None or not worth_trying:
            return
        restarted = []
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            for name, f in self._files():
                try:
                    f.check()
                except OSError as exc:
                    if exc.errno not in _GONE:
                        raise
                    f.open()  # removed: a new file where it was
                    restarted.append(name)
                    if f is self._estimates and f.size == 0:
                        f.append(_csv_line(["t", *self._columns]))
            while self._held:
                self._events.append(self._held[0])
                self._written += len(self._held.popleft())
            now = self._clock()
            record = self._gap_record(gap, now, restarted)
            self._events.append(_line({"wall_time_s": now, "recording": record}))
            for name in list(self._documents):
                replace_file(self.folder / name, self._documents[name])
                self._written += len(self._documents.pop(name))
        except OSError as exc:
            self.write_errors += 1
            gap["error"] = f"{exc.filename or self.folder}: {exc.strerror or exc}"
            return
        self._stopped = None
        self._gaps.append(record["gap"])
        self.tlog.resume()
        g = record["gap"]
        self._tell("info", f"recording again after {g['seconds']:.0f} s not recorded "
                           f"({g['reason']}, {clock_text(g['from_wall_s'])}-"
                           f"{clock_text(g['to_wall_s'])})"
                           + (f"; new files for the removed {', '.join(restarted)}"
                              if restarted else ""))

    def _gap_record(self, gap: dict, now: float, restarted: list[str]) -> dict:
        dropped = dict(gap["dropped"])
        dropped["telemetry packets"] = self.tlog.stats.dropped - gap["tlog_dropped"]
        out = {"from_wall_s": gap["from_wall_s"], "to_wall_s": now,
               "seconds": now - gap["from_wall_s"], "reason": gap["reason"],
               "error": gap["error"], "dropped": dropped,
               "vehicle_time_s": gap["rows"] if gap["rows"][0] is not None else None}
        if restarted:
            out["files_restarted"] = restarted
        return {"state": "recording again", "gap": out}

    # -- the disk's room ---------------------------------------------------------------
    def _rate(self) -> float | None:
        """Bytes written per second over the last ``RATE_WINDOW_S`` (None: too short)."""
        if len(self._rates) < 2:
            return None
        (t0, b0), (t1, b1) = self._rates[0], self._rates[-1]
        return (b1 - b0) / (t1 - t0) if t1 - t0 >= 2.0 else None

    def _check_space(self, now: float) -> None:
        total = self._written + self.tlog.stats.bytes_written
        self._rates.append((now, total))
        while len(self._rates) > 2 and now - self._rates[1][0] >= RATE_WINDOW_S:
            self._rates.popleft()
        self._free = free_bytes(self.folder)
        if self._stopped is not None or self._free is None:
            return
        rate = self._rate()
        left = self._free / rate if rate else None
        low = self._free < self._min_free or (left is not None and left < WARN_TIME_LEFT_S)
        if low and self._warning is None:
            self._warning = self._low_text(self._free, rate, left)
            self._tell("warn", self._warning)
            self._take("event", {"wall_time_s": self._clock(), "recording": {
                "state": "disk low", "free_bytes": self._free, "write_rate_bytes_s": rate,
                "time_left_s": left}})
        elif low:
            self._warning = self._low_text(self._free, rate, left)
        elif self._warning is not None and self._free > 1.05 * self._min_free and (
                left is None or left > 1.2 * WARN_TIME_LEFT_S):
            self._warning = None
            self._tell("info", f"disk space ok again: {size_text(self._free)} free")

    def _low_text(self, free: int, rate: float | None, left: float | None) -> str:
        text = f"disk low: {size_text(free)} free"
        if left is not None:
            text += (f", about {time_left_text(left)} of recording left at "
                     f"{size_text(rate)}/s")
        else:
            text += " (the write rate is not known yet)"
        return text

    def _make_status(self) -> RecordingStatus:
        stats = self.tlog.stats
        rate = self._rate()
        gap = self._stopped
        dropped = {k: sum(g["dropped"].get(k, 0) for g in self._gaps) for k in DROPPED_KEYS}
        if gap is not None:
            for k in DROPPED_KEYS:
                dropped[k] += gap["dropped"][k]
            dropped["telemetry packets"] += stats.dropped - gap["tlog_dropped"]
        return RecordingStatus(
            folder=str(self.folder), recording=gap is None,
            reason=gap["reason"] if gap else None, error=gap["error"] if gap else None,
            since_wall_s=gap["from_wall_s"] if gap else None, free_bytes=self._free,
            write_rate_bytes_s=rate,
            time_left_s=self._free / rate if rate and self._free is not None else None,
            warning=self._warning if gap is None else None,
            bytes_written=self._written + stats.bytes_written, gaps=len(self._gaps),
            not_recorded_s=sum(g["seconds"] for g in self._gaps), dropped=dropped)

    def _tell(self, level: str, text: str) -> None:
        try:
            self._notify(Notice(self._clock(), "recording", level, text))
        except Exception:  # a listener's bug must not stop the writer
            pass


_SPACE_REASONS = frozenset(failure_reason(OSError(e, "")) for e in SPACE_ERRNOS)
_GONE = frozenset((errno.ENOENT, errno.ESTALE))
"""The file is no longer where it was (removed, or its folder)."""


