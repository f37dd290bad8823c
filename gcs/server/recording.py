"""A session's recording: its files, written by one writer thread from a queue.

The folder holds:

- ``telemetry.tlog``: every packet as it crossed the link (``TlogRecorder``, written on
  the link's receive thread, in MAVProxy's format);
- ``estimates.csv``: ``t`` (vehicle time) then ``<source>.<parameter>`` and
  ``<source>.<parameter>.sd`` at the estimate rate, empty where a source had no
  trusted value;
- ``events.jsonl``: one JSON object a line, ``{"wall_time_s": ..., "change": {...}}``
  or ``{"wall_time_s": ..., "operator": {...}}``;
- ``params_before.json`` / ``params_after.json``: the vehicle's parameters when first
  known and at the end;
- ``settings.json``: how the station estimated (the frame, the estimator's settings:
  bins, forgetting, actuator compensation, ...; the vehicle's excitation parameters;
  ``station.samples_after_t``, the vehicle time after which the live estimator took
  its samples), so ``gcs estimate`` on the folder or its tlog repeats the live numbers.

The threads that produce records (the link's receive thread, the publisher, the
operator's requests) only put them on a queue; the writer thread does the file work
and flushes at least every ``flush_period_s``, so a crash loses at most that much,
and nobody that the REST API or the dashboard waits on ever waits for a disk.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import queue
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs.server.strict_json import strict_json
from gcs.telemetry.tlog import TlogRecorder

TLOG = "telemetry.tlog"
ESTIMATES = "estimates.csv"
EVENTS = "events.jsonl"
PARAMS_BEFORE = "params_before.json"
PARAMS_AFTER = "params_after.json"
SETTINGS = "settings.json"
SETTINGS_FORMAT = 1

_STOP = object()


class SessionRecorder:
    """Writes one session's folder (see the module docstring)."""

    def __init__(self, folder: str | Path, link: Any, estimate_columns: Sequence[str],
                 flush_period_s: float = 0.5) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._columns = list(estimate_columns)
        self._flush_period_s = float(flush_period_s)
        self._queue: queue.Queue = queue.Queue()
        self.tlog = TlogRecorder(self.folder / TLOG)
        self.tlog.attach(link)
        self._events = open(self.folder / EVENTS, "a", encoding="utf-8")  # noqa: SIM115
        self._estimates_file = None
        self._estimates_writer = None
        self.write_errors = 0
        self._thread = threading.Thread(target=self._write_loop, name="session-recorder",
                                        daemon=True)
        self._thread.start()

    def set_columns(self, estimate_columns: Sequence[str]) -> None:
        """Other estimate columns (the vehicle's frame became known); only before the
        first row, so one file holds one model's columns."""
        if self._estimates_writer is not None:
            raise RuntimeError("estimates.csv is already written with its columns")
        self._columns = list(estimate_columns)

    # -- producers (any thread) --------------------------------------------------------
    def event(self, record: dict) -> None:
        """One line of ``events.jsonl`` (strict JSON: NaN and infinities become null)."""
        self._queue.put(("event", record))

    def estimates(self, t: float, row: dict[str, float | None]) -> None:
        """One row of ``estimates.csv`` at vehicle time ``t``."""
        self._queue.put(("estimates", (t, row)))

    def params(self, name: str, values: dict[str, float]) -> None:
        """``params_before.json`` or ``params_after.json`` (replaced whole)."""
        self._queue.put(("params", (name, dict(values))))

    def settings(self, frame: str, estimator: Any, excitation: dict[str, float],
                 station: dict[str, Any]) -> None:
        """``settings.json``: ``estimator`` is the station's ``FtrConfig``."""
        self._queue.put(("params", (SETTINGS, {
            "format": SETTINGS_FORMAT, "frame": frame,
            "estimator": dataclasses.asdict(estimator),
            "excitation": dict(excitation), "station": dict(station)})))

    def flush(self, timeout_s: float = 5.0) -> None:
        """Wait until everything queued so far is on disk."""
        done = threading.Event()
        self._queue.put(("flush", done))
        done.wait(timeout_s)

    def close(self) -> None:
        """Write what is queued, then close every file (idempotent)."""
        if self._thread.is_alive():
            self._queue.put((_STOP, None))
            self._thread.join(timeout=5.0)
        self.tlog.close()

    # -- the writer thread -------------------------------------------------------------
    def _write_loop(self) -> None:
        while True:
            try:
                kind, payload = self._queue.get(timeout=self._flush_period_s)
            except queue.Empty:
                self._flush_files()
                continue
            if kind is _STOP:
                break
            try:
                self._write(kind, payload)
            except Exception:  # a full disk must not stop the session
                self.write_errors += 1
            if kind == "flush" or self._queue.empty():
                self._flush_files()
            if kind == "flush":
                payload.set()
        self._flush_files()
        for f in (self._events, self._estimates_file):
            if f is not None:
                f.close()

    def _write(self, kind: str, payload: Any) -> None:
        if kind == "event":
            self._events.write(json.dumps(strict_json(payload)) + "\n")
        elif kind == "estimates":
            t, row = payload
            writer = self._estimates_csv()
            writer.writerow([f"{t:.3f}", *(
                "" if row.get(k) is None else f"{row[k]:.6g}" for k in self._columns)])
        elif kind == "params":
            name, values = payload
            (self.folder / name).write_text(json.dumps(strict_json(values), indent=1,
                                                       sort_keys=True))

    def _estimates_csv(self):
        if self._estimates_writer is None:
            path = self.folder / ESTIMATES
            new = not path.exists()
            self._estimates_file = open(path, "a", newline="", encoding="utf-8")  # noqa: SIM115
            self._estimates_writer = csv.writer(self._estimates_file)
            if new:
                self._estimates_writer.writerow(["t", *self._columns])
        return self._estimates_writer

    def _flush_files(self) -> None:
        try:
            self.tlog.flush()
            for f in (self._events, self._estimates_file):
                if f is not None:
                    f.flush()
        except Exception:
            self.write_errors += 1


def read_settings(folder: str | Path) -> dict | None:
    """A session folder's ``settings.json`` (None if it has none, or it is unreadable
    or of another format)."""
    path = Path(folder) / SETTINGS
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != SETTINGS_FORMAT:
        return None
    return doc


def read_events(folder: str | Path) -> list[dict]:
    """A session folder's ``events.jsonl`` (a last line cut short by a crash is skipped)."""
    path = Path(folder) / EVENTS
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict):
            out.append(record)
    return out
