"""The campaign's index and its work: every log of a folder, estimated once per content.

``Campaign(DIR).start()`` finds the folder's logs with ``gcs fleet``'s finder
(``gcs.fleet.find_logs``: a station's session folder is one log, ``DIR/<vehicle>/...``
names the vehicle), lists them at once, then, on its own thread:

1. digests each log's content (``gcs.campaign.folder``: a file whose size and time are
   unchanged is not read again), and takes the record of that content from the cache
   when it is there;
2. sends every other log to the cluster (``gcs.campaign.flights.flight_record``: the
   fleet's estimate of it, what was flown, a short history), newest first, and stores
   each record in the cache as it comes back;
3. looks at the folder again every ``rescan_s`` (and when asked: a page reload, an
   upload), so a new flight is estimated alone and a changed one again.

A log written to within the last ``settle_s`` (a session being recorded, a copy under
way) waits until it is quiet, and so does any path ``busy()`` names (the station's
live session).

The work runs in other processes, never in this one (this thread, which digests the
files and writes the cache, runs at the workers' lowered priority): a local Dask cluster
(``gcs.fleet.local_cluster``: ``workers`` single-threaded worker processes on
127.0.0.1, each under ``memory_limit``, their priority lowered by ``nice`` so that a
live station on the same machine keeps its cores; ``scheduler_process``: its scheduler
in a process of its own too, for a station serving the page), started when there is
work, or an
existing cluster (``scheduler``: its address; its workers must reach the same paths,
as ``gcs fleet --scheduler``'s do). A worker that dies on a log (its memory limit) is
that log's error. The session reports (``gcs.server.report``, matplotlib) and the
check of an upload are made there too.

``snapshot()`` is what the page shows: one row per log (``gcs.campaign.listing``), the
progress, and the fleet summary's flags (``gcs.fleet.summarize``) over every estimated
row.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import logging
import math
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import Any

from gcs import fleet
from gcs.campaign.flights import RECORD_FORMAT, flight_record
from gcs.campaign.folder import CampaignFolder, flight_key
from gcs.campaign.listing import listing_row
from gcs.session_folder import ESTIMATES, EVENTS, PARAMS_AFTER, PARAMS_BEFORE, SETTINGS, TLOG

log = logging.getLogger(__name__)

SESSION_FILES = (TLOG, EVENTS, SETTINGS, PARAMS_BEFORE, PARAMS_AFTER, ESTIMATES)
"""What a session folder's record depends on (its estimate, what was flown, its report)."""
DEFAULT_WORKERS = 2
DEFAULT_MEMORY_LIMIT = "2 GiB"
DEFAULT_NICE = 10
DEFAULT_RESCAN_S = 30.0
DEFAULT_SETTLE_S = 5.0
REPORT_TIMEOUT_S = 180.0

STATES = ("waiting", "being written", "estimating", "done", "failed")
"""A flight's state: found, not yet digested (waiting); written to in the last
``settle_s`` or the station's live session (being written); on the cluster
(estimating); its record known (done, or failed: the log could not be estimated)."""


class CampaignError(RuntimeError):
    """The campaign cannot do what was asked (one line, for the page)."""


@dataclass
class Flight:
    """One log of the campaign."""

    id: str
    log: fleet.FleetLog
    path: str  # relative to the campaign folder; a session: its folder
    kind: str  # session, tlog, bin, csv, ...
    files: tuple[Path, ...]
    state: str = "waiting"
    key: str | None = None
    record: dict[str, Any] | None = None  # rows and what was flown (the history on disk)
    error: str | None = None
    size_bytes: int = 0
    digests: tuple[tuple[str, str], ...] = ()

    @property
    def session(self) -> bool:
        return self.kind == "session"

    def base(self) -> dict[str, Any]:
        return {"id": self.id, "vehicle": self.log.vehicle, "path": self.path,
                "kind": self.kind, "date": self.log.date, "start_utc": self.log.start_utc,
                "date_from": self.log.date_from, "state": self.state, "error": self.error,
                "size_bytes": self.size_bytes}


@dataclass
class Progress:
    """How far the work is: counts by state, this batch's pace, the cluster."""

    total: int = 0
    by_state: dict[str, int] = field(default_factory=dict)
    from_cache: int = 0
    estimated: int = 0
    batch_done: int = 0
    batch_total: int = 0
    batch_started_s: float | None = None
    eta_s: float | None = None
    cluster: str = "not started"
    problem: str | None = None
    scanned_wall_s: float | None = None
    version: int = 0

    def to_dict(self) -> dict[str, Any]:
        busy = self.by_state.get("waiting", 0) + self.by_state.get("estimating", 0)
        return {"total": self.total, "by_state": dict(self.by_state),
                "from_cache": self.from_cache, "estimated": self.estimated,
                "batch_done": self.batch_done, "batch_total": self.batch_total,
                "eta_s": self.eta_s, "cluster": self.cluster, "problem": self.problem,
                "scanned_wall_s": self.scanned_wall_s, "version": self.version,
                "working": busy > 0}


def _kind(log: fleet.FleetLog) -> str:
    path = Path(log.path)
    return "session" if path.name == TLOG else path.suffix.lower().lstrip(".") or "?"


def _flight_id(relative: str) -> str:
    return hashlib.blake2b(relative.encode(), digest_size=6).hexdigest()


def _start_s(flight: Flight) -> float:
    try:
        return datetime.fromisoformat(flight.log.start_utc).timestamp()
    except ValueError:
        return 0.0


def _lower_thread_priority(nice: int) -> None:
    """This thread's scheduling priority lowered by ``nice`` (Linux schedules threads
    one by one): the index's digests and writes yield the cores to a live station's
    threads in the same process."""
    if not nice or not sys.platform.startswith("linux"):
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
    except OSError:  # not permitted here: the work still runs
        pass


def check_log(path: str) -> str | None:
    """None when ``path`` reads as a flight log, else ``gcs estimate``'s error for it
    (the worker's side of an upload's check)."""
    from gcs.logs import LogFormatError, read_log

    try:
        read_log(path)
    except (LogFormatError, ValueError, OSError) as exc:
        return str(exc)
    return None


class Campaign:
    """The index and the work of one campaign folder (module docstring)."""

    def __init__(self, root: str | Path, *, options: Mapping[str, Any] | None = None,
                 scheduler: str | None = None, workers: int = DEFAULT_WORKERS,
                 memory_limit: str | float = DEFAULT_MEMORY_LIMIT, nice: int = DEFAULT_NICE,
                 rescan_s: float = DEFAULT_RESCAN_S, settle_s: float = DEFAULT_SETTLE_S,
                 busy: Callable[[], Collection[Path | None]] | None = None,
                 scheduler_process: bool = False,
                 clock: Callable[[], float] = time.time) -> None:
        if workers < 1:
            raise ValueError("workers must be at least 1")
        self.folder = CampaignFolder(root)
        self.root = self.folder.root
        self.options = {"threads": 1, **dict(options or {})}  # logs side by side
        self.scheduler = scheduler
        self.workers = workers
        self.memory_limit = memory_limit
        self.nice = nice
        self.rescan_s = rescan_s
        self.settle_s = settle_s
        self._busy = busy or (lambda: ())
        self.scheduler_process = scheduler_process
        self._clock = clock
        self._lock = threading.RLock()
        self._flights: dict[str, Flight] = {}
        self._progress = Progress()
        self._futures: dict[str, Any] = {}  # flight id -> its Dask future
        self._done: queue.Queue = queue.Queue()
        self._wake = threading.Event()
        self._scan_asked = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cluster = None
        self._client = None
        self._client_lock = threading.Lock()
        self._summary: tuple[int, fleet.FleetSummary] | None = None
        self._reports: dict[str, concurrent.futures.Future] = {}

    # -- life -------------------------------------------------------------------------------
    def start(self) -> Campaign:
        """Create the cache, find the logs (listed at once), start the work's thread. A
        folder that cannot be written (an archive mounted read-only) is still listed and
        estimated, with nothing cached, and the progress says so."""
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such folder")
        try:
            self.folder.create()
        except OSError as exc:  # read-only, or not ours
            self._set_cluster(self._progress.cluster, f"nothing is cached: {exc}")
        self._find()
        self._thread = threading.Thread(target=self._run, name="gcs-campaign", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the work (what is queued is dropped; what is cached stays), end the
        local cluster (idempotent)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        with self._client_lock:
            client, cluster = self._client, self._cluster
            self._client = self._cluster = None
        for future in list(self._reports.values()):
            future.cancel()
        if client is not None:
            try:
                client.close(timeout=timeout_s)
            except Exception:  # closing a cluster that is going away anyway
                log.debug("closing the campaign's client", exc_info=True)
        if cluster is not None:
            try:
                cluster.close(timeout=timeout_s)
            except Exception:
                log.debug("closing the campaign's cluster", exc_info=True)
        self.folder.save_digests()

    def __enter__(self) -> Campaign:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def request_scan(self) -> None:
        """Look at the folder again soon (a page reload, an upload)."""
        self._scan_asked.set()
        self._wake.set()

    # -- what the page reads --------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Rows (newest first), progress, flags and the vehicles and terms known."""
        summary = self.summary()
        # each drop in the fleet's words, its log named as it is in the campaign folder
        drops = [(d, replace(d, log=self.relative(d.log)).describe()) for d in summary.drops]
        reasons: dict[str, list[str]] = {}
        for drop, reason in drops:
            reasons.setdefault(drop.log, []).append(reason)
        with self._lock:
            flights = sorted(self._flights.values(), key=lambda f: (_start_s(f), f.path),
                             reverse=True)
            rows = [listing_row(f.base(), f.record, reasons.get(f.log.path, ()))
                    for f in flights]
            progress = self._progress_now()
        terms: dict[str, None] = {}
        for r in rows:
            terms.update(dict.fromkeys(r["terms"]))
        return {"root": str(self.root), "flights": rows, "progress": progress.to_dict(),
                "flags": [{"vehicle": d.vehicle, "log": self.relative(d.log),
                           "id": self._id_of(d.log), "parameter": d.parameter,
                           "motor": d.motor, "reference": d.reference,
                           "drop_fraction": d.drop_fraction, "reason": reason}
                          for d, reason in drops],
                "judged": {v: self.relative(p) for v, p in summary.judged.items()},
                "vehicles": sorted({r["vehicle"] for r in rows}), "terms": list(terms)}

    def progress(self) -> dict[str, Any]:
        with self._lock:
            return self._progress_now().to_dict()

    def flight(self, flight_id: str) -> Flight | None:
        with self._lock:
            found = self._flights.get(flight_id)
            return None if found is None else replace(found)

    def rows(self, ids: Collection[str] | None = None) -> list[dict[str, Any]]:
        """The fleet's rows of the estimated flights (``ids``: only those), as ``gcs
        fleet`` writes them."""
        with self._lock:
            flights = [f for f in self._flights.values() if f.record is not None
                       and (ids is None or f.id in ids)]
            flights.sort(key=lambda f: (f.log.vehicle, f.log.start_utc, f.log.path))
            return [dict(r) for f in flights for r in f.record.get("rows") or ()]

    def summary(self) -> fleet.FleetSummary:
        """The fleet summary over every estimated row (made again when they change)."""
        with self._lock:
            version = self._progress.version
            if self._summary is not None and self._summary[0] == version:
                return self._summary[1]
        summary = fleet.summarize(self.rows())
        with self._lock:
            self._summary = (version, summary)
        return summary

    def record(self, flight_id: str) -> dict[str, Any] | None:
        """A flight's whole cached record (with its history), None if not estimated."""
        flight = self.flight(flight_id)
        if flight is None or flight.key is None or flight.record is None:
            return None
        doc = self.folder.read_result(flight.key)
        if doc is None:
            return {**flight.record, "history": None}
        return self._placed(doc, flight)

    def holding(self, digest: str) -> str | None:
        """Where in the folder a file with this content is, if any is known."""
        path = self.folder.holding(digest)
        return None if path is None else self.relative(str(path))

    def relative(self, path: str) -> str:
        try:
            return str(Path(path).resolve().relative_to(self.root))
        except ValueError:
            return path

    def _id_of(self, log_path: str) -> str | None:
        with self._lock:
            return next((f.id for f in self._flights.values() if f.log.path == log_path),
                        None)

    # -- reports and checks on the cluster ---------------------------------------------------
    def report(self, flight_id: str) -> concurrent.futures.Future:
        """A session's report (HTML), from the cache or made on the cluster."""
        from gcs.server.report import session_report_html

        flight = self.flight(flight_id)
        if flight is None or not flight.session:
            raise CampaignError("no session of that id in the campaign")
        if flight.key is None:
            raise CampaignError("the session is not indexed yet: try again in a moment")
        path = self.folder.report_path(flight.key)
        done: concurrent.futures.Future = concurrent.futures.Future()
        if path.is_file():
            done.set_result(path)
            return done
        key = flight.key
        with self._lock:
            running = self._reports.get(key)
            if running is not None and not running.done():
                return running
            self._reports[key] = done

        def store(html: str) -> Path:
            return self.folder.write_report(key, html)

        self._on_cluster(done, store, session_report_html, str(Path(flight.log.path).parent))
        return done

    def check_upload(self, path: Path) -> concurrent.futures.Future:
        """``check_log`` of an upload on the cluster: its future's result is None (a
        log) or the reader's error."""
        done: concurrent.futures.Future = concurrent.futures.Future()
        self._on_cluster(done, lambda error: error, check_log, str(path))
        return done

    def _on_cluster(self, done: concurrent.futures.Future, then: Callable[[Any], Any],
                    fn: Callable, *args: Any) -> None:
        try:
            client = self._ensure_client()
            future = client.submit(fn, *args, pure=False, priority=100)
        except Exception as exc:
            done.set_exception(CampaignError(f"the cluster is not available: {exc}"))
            return

        def finished(f: Any) -> None:
            try:
                done.set_result(then(f.result()))
            except BaseException as exc:  # the worker's error, a cancel, a full disk
                if not done.done():
                    done.set_exception(exc)

        future.add_done_callback(finished)

    def _ensure_client(self):
        with self._client_lock:
            if self._stop.is_set():
                raise CampaignError("the campaign is closing")
            if self._client is not None:
                return self._client
            from distributed import Client

            if self.scheduler:
                self._set_cluster(f"connecting to {self.scheduler}")
                client = Client(self.scheduler, timeout=fleet.CONNECT_TIMEOUT_S,
                                set_as_default=False)
                self._set_cluster(f"cluster at {self.scheduler}")
            else:
                self._set_cluster("starting a local cluster")
                self._cluster = fleet.local_cluster(
                    self.workers, memory_limit=self.memory_limit,
                    scheduler_process=self.scheduler_process)
                client = Client(self._cluster, set_as_default=False)
                if self.nice:
                    from gcs.campaign.worker import LowerPriority

                    client.register_plugin(LowerPriority(self.nice))
                self._set_cluster(f"local cluster, {self.workers} worker"
                                  f"{'s' if self.workers > 1 else ''}")
            self._client = client
            return client

    def _set_cluster(self, text: str, problem: str | None = None) -> None:
        with self._lock:
            self._progress.cluster = text
            self._progress.problem = problem

    # -- the thread -------------------------------------------------------------------------
    def _run(self) -> None:
        _lower_thread_priority(self.nice)
        next_scan = 0.0
        while not self._stop.is_set():
            self._drain()
            now = time.monotonic()
            if self._scan_asked.is_set() or now >= next_scan:
                self._scan_asked.clear()
                try:
                    self._scan()
                except Exception as exc:  # the folder went away, a disk error: say so
                    log.warning("campaign scan failed: %s", exc)
                    self._set_cluster(self._progress.cluster, f"scan failed: {exc}")
                next_scan = time.monotonic() + self._next_scan_s()
            self._wake.wait(timeout=max(0.05, min(1.0, next_scan - time.monotonic())))
            self._wake.clear()

    def _next_scan_s(self) -> float:
        with self._lock:
            settling = any(f.state == "being written" for f in self._flights.values())
        return min(self.rescan_s, self.settle_s + 0.5) if settling else self.rescan_s

    def _find(self) -> list[Flight]:
        """The folder's logs as flights (known ones kept); gone ones dropped."""
        logs = fleet.find_logs([self.root])  # hidden folders (the cache's) left out
        found: dict[str, Flight] = {}
        with self._lock:
            for entry in logs:
                path = Path(entry.path)
                kind = _kind(entry)
                target = path.parent if kind == "session" else path
                relative = str(target.relative_to(self.root))
                flight_id = _flight_id(relative)
                files = tuple(path.parent / n for n in SESSION_FILES
                              if (path.parent / n).is_file()) if kind == "session" else (path,)
                known = self._flights.get(flight_id)
                if known is not None:
                    known.log, known.files = entry, files
                    found[flight_id] = known
                else:
                    found[flight_id] = Flight(flight_id, entry, relative, kind, files)
            gone = set(self._flights) - set(found)
            for flight_id in gone:
                future = self._futures.pop(flight_id, None)
                if future is not None:
                    future.cancel()
            changed = bool(gone) or set(found) != set(self._flights)
            self._flights = found
            if changed:
                self._progress.version += 1
            return list(found.values())

    def _scan(self) -> None:
        flights = self._find()
        busy = {Path(p).resolve() for p in self._busy() if p is not None}
        now = self._clock()
        to_submit: list[Flight] = []
        present: set[str] = set()
        # newest first: the flights a team looks at first are estimated first
        for flight in sorted(flights, key=_start_s, reverse=True):
            self._drain()
            if self._stop.is_set():
                return
            present.update(str(p) for p in flight.files)
            try:
                stats = [p.stat() for p in flight.files]
            except OSError:
                continue  # gone since it was found: the next scan drops it
            target = Path(flight.log.path).parent if flight.session else Path(flight.log.path)
            if any(now - st.st_mtime < self.settle_s for st in stats) or \
                    target.resolve() in busy:
                self._set_state(flight, "being written")
                continue
            try:
                digests = tuple((p.name, self.folder.digest(p)[0]) for p in flight.files)
            except OSError as exc:
                self._finish(flight, None, f"cannot read: {exc}")
                continue
            key = flight_key(digests, self.options, RECORD_FORMAT)
            with self._lock:
                flight.size_bytes = sum(st.st_size for st in stats)
                if key == flight.key and flight.state in ("done", "failed", "estimating"):
                    continue
                flight.key, flight.digests = key, digests
            doc = self.folder.read_result(key)
            if doc is not None and doc.get("format") == RECORD_FORMAT:
                self._finish(flight, doc, None, cached=True)
                continue
            to_submit.append(flight)
        self.folder.forget_missing(present)
        self.folder.save_digests()
        with self._lock:
            self._progress.scanned_wall_s = self._clock()
        if to_submit:
            self._submit(to_submit)

    def _submit(self, flights: list[Flight]) -> None:
        try:
            client = self._ensure_client()
        except Exception as exc:
            self._set_cluster("no cluster", f"cannot start the work: {exc}")
            for flight in flights:
                self._set_state(flight, "waiting")
            return
        with self._lock:
            if self._progress.batch_done >= self._progress.batch_total:
                self._progress.batch_done = self._progress.batch_total = 0
                self._progress.batch_started_s = time.monotonic()
            self._progress.batch_total += len(flights)
        for rank, flight in enumerate(flights):
            old = self._futures.pop(flight.id, None)
            if old is not None:
                old.cancel()
            future = client.submit(flight_record, flight.log, self.options, flight.session,
                                   pure=False, priority=-rank,
                                   key=f"campaign-{flight.id}-{flight.key[:12]}")
            key = flight.key
            with self._lock:
                self._futures[flight.id] = future
                flight.state = "estimating"
                self._progress.version += 1
            future.add_done_callback(
                lambda f, fid=flight.id, k=key: (self._done.put((fid, k, f)), self._wake.set()))

    def _drain(self) -> None:
        """Store what came back from the cluster."""
        while True:
            try:
                flight_id, key, future = self._done.get_nowait()
            except queue.Empty:
                return
            with self._lock:
                flight = self._flights.get(flight_id)
                if self._futures.get(flight_id) is future:
                    del self._futures[flight_id]
            if flight is None or flight.key != key or future.cancelled():
                continue
            cache = True
            try:
                doc = future.result()
            except Exception as exc:  # the worker died on it (its memory limit) or so:
                # the log's error for this run, not cached (another run tries again)
                doc = {"format": RECORD_FORMAT, "history": None,
                       "rows": fleet.error_rows(flight.log, exc),
                       "flown": {"recorded": False}}
                cache = False
            try:
                if cache:
                    self.folder.write_result(key, doc)
            except OSError as exc:
                log.warning("campaign: cannot cache %s: %s", flight.path, exc)
            self._finish(flight, doc, None)
            with self._lock:
                self._progress.estimated += 1
                self._progress.batch_done += 1

    def _placed(self, doc: dict[str, Any], flight: Flight) -> dict[str, Any]:
        """A cached record with its rows naming where the log is now (its content may
        have been cached under another path, vehicle or date)."""
        base = fleet.log_columns(flight.log)
        return {**doc, "rows": [{**r, **base} for r in doc.get("rows") or ()]}

    def _finish(self, flight: Flight, doc: dict[str, Any] | None, error: str | None,
                cached: bool = False) -> None:
        record = None
        if doc is not None:
            record = {k: v for k, v in self._placed(doc, flight).items() if k != "history"}
        with self._lock:
            flight.record = record
            flight.error = error
            failed = error is not None or (record is not None and any(
                r.get(fleet.ERROR_COLUMN) for r in record.get("rows") or ()))
            flight.state = "failed" if failed else "done"
            if cached:
                self._progress.from_cache += 1
            self._progress.version += 1

    def _set_state(self, flight: Flight, state: str) -> None:
        with self._lock:
            if flight.state != state:
                flight.state = state
                self._progress.version += 1

    def _progress_now(self) -> Progress:
        p = self._progress
        counts = {s: 0 for s in STATES}
        for f in self._flights.values():
            counts[f.state] = counts.get(f.state, 0) + 1
        eta = None
        if p.batch_started_s is not None and 0 < p.batch_done < p.batch_total:
            rate = p.batch_done / max(time.monotonic() - p.batch_started_s, 1e-6)
            eta = (p.batch_total - p.batch_done) / rate if rate > 0 else None
        return replace(p, total=len(self._flights), by_state=counts,
                       eta_s=None if eta is None or not math.isfinite(eta) else eta)
