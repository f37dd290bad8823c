"""The campaign folder's own files: the cache of estimates and reports, keyed by content.

Everything the campaign writes lives in ``DIR/.campaign/`` (the logs themselves are
never touched; an upload is the one file written outside it, by ``gcs.campaign.upload``):

- ``results/<key>.json``: one flight's record (``gcs.campaign.flights``), strict JSON;
- ``reports/<key>.html``: a session's report (``gcs.server.report``);
- ``digests.json``: each file's content digest by (size, modification time), so a
  re-visit reads no log whose size and time are unchanged (as ``make`` and ``git``
  trust them);
- ``uploads.jsonl``: one line per upload (its stored name, the name it came with,
  size, digest, who, when);
- ``incoming/``: uploads being received (removed when refused or stored).

A flight's key digests what its estimate depends on: the content of its files (a
session folder's telemetry, events, parameters and settings), the estimation options,
this package's version and the record's format. A file moved or renamed keeps its key
(its path, vehicle and date are set from where it is now); a file changed gets a new
one; a new option or version estimates everything again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import gcs
from gcs.server.strict_json import strict_json
from gcs.storage import replace_file

STATE_DIR = ".campaign"
CACHE_FORMAT = 1
_CHUNK_BYTES = 1 << 20


def file_digest(path: Path) -> str:
    """The BLAKE2b digest of a file's content (hex; read in 1 MB chunks, without the
    interpreter's lock: hashing a large log does not hold up the other threads)."""
    with path.open("rb") as f:
        return hashlib.file_digest(f, lambda: hashlib.blake2b(digest_size=20)).hexdigest()


NOT_IN_THE_NUMBERS = ("log_path", "json", "csv_path", "threads")
"""Estimation options that change no number of the estimate (``threads``: a long log's
segments give the same sums), left out of the key."""


def options_key(options: Mapping[str, Any]) -> dict[str, Any]:
    """The options as ``gcs estimate`` completes them (every default filled in), so that
    the same estimate asked for in other words has one key."""
    from gcs.estimate import EstimateOptions

    full = dataclasses.asdict(EstimateOptions(log_path="-", **dict(options)))
    return {k: v for k, v in full.items() if k not in NOT_IN_THE_NUMBERS}


def flight_key(digests: Iterable[tuple[str, str]], options: Mapping[str, Any],
               record_format: int) -> str:
    """The cache key of a flight: its files' (name, digest) pairs, the options, the
    package's version and the formats (module docstring)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(json.dumps({"cache": CACHE_FORMAT, "record": record_format,
                         "version": gcs.__version__, "options": options_key(options)},
                        sort_keys=True, default=str).encode())
    for name, digest in sorted(digests):
        h.update(f"\0{name}\0{digest}".encode())
    return h.hexdigest()


class CampaignFolder:
    """``DIR`` and its ``.campaign/`` cache (module docstring). Thread-safe."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).resolve()
        self.state = self.root / STATE_DIR
        self.results = self.state / "results"
        self.reports = self.state / "reports"
        self.incoming = self.state / "incoming"
        self.uploads_log = self.state / "uploads.jsonl"
        self._digests_path = self.state / "digests.json"
        self._lock = threading.Lock()
        self._digests: dict[str, list] = {}
        self._digests_dirty = False

    def create(self) -> CampaignFolder:
        """Make the cache's folders (OSError when the folder cannot be written)."""
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such folder")
        for folder in (self.results, self.reports, self.incoming):
            folder.mkdir(parents=True, exist_ok=True)
        try:
            known = json.loads(self._digests_path.read_text(encoding="utf-8"))
            if isinstance(known, dict):
                self._digests = {k: v for k, v in known.items()
                                 if isinstance(v, list) and len(v) == 3}
        except (OSError, ValueError):
            self._digests = {}
        return self

    # -- digests ------------------------------------------------------------------------
    def digest(self, path: Path) -> tuple[str, int]:
        """(content digest, size) of ``path``, from the record of its size and
        modification time when they are unchanged, else read (OSError if it cannot be)."""
        st = path.stat()
        name = str(path)
        with self._lock:
            known = self._digests.get(name)
        if known is not None and known[0] == st.st_size and known[1] == st.st_mtime_ns:
            return known[2], st.st_size
        digest = file_digest(path)
        with self._lock:
            self._digests[name] = [st.st_size, st.st_mtime_ns, digest]
            self._digests_dirty = True
        return digest, st.st_size

    def remember(self, path: Path, digest: str) -> None:
        """A file whose content digest is known already (an upload just stored)."""
        st = path.stat()
        with self._lock:
            self._digests[str(path)] = [st.st_size, st.st_mtime_ns, digest]
            self._digests_dirty = True

    def holding(self, digest: str) -> Path | None:
        """A file of the folder known to have this content (None: none known)."""
        with self._lock:
            name = next((n for n, v in self._digests.items() if v[2] == digest), None)
        return None if name is None or not Path(name).is_file() else Path(name)

    def forget_missing(self, present: set[str]) -> None:
        with self._lock:
            gone = [name for name in self._digests if name not in present]
            for name in gone:
                del self._digests[name]
            self._digests_dirty |= bool(gone)

    def save_digests(self) -> None:
        """Write the digests' record if it changed (a failure only costs a re-read)."""
        with self._lock:
            if not self._digests_dirty:
                return
            data = json.dumps(self._digests).encode()
            self._digests_dirty = False
        try:
            replace_file(self._digests_path, data)
        except OSError:
            with self._lock:
                self._digests_dirty = True

    # -- results and reports ------------------------------------------------------------
    def read_result(self, key: str) -> dict[str, Any] | None:
        try:
            doc = json.loads((self.results / f"{key}.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return doc if isinstance(doc, dict) else None

    def write_result(self, key: str, doc: Mapping[str, Any]) -> None:
        """Store a flight's record (strict JSON, replaced whole); OSError when the disk
        refuses (the record stays in memory, and is made again next time)."""
        replace_file(self.results / f"{key}.json",
                     json.dumps(strict_json(dict(doc)), allow_nan=False).encode())

    def report_path(self, key: str) -> Path:
        return self.reports / f"{key}.html"

    def write_report(self, key: str, html: str) -> Path:
        path = self.report_path(key)
        replace_file(path, html.encode("utf-8"))
        return path

    def note_upload(self, record: Mapping[str, Any]) -> None:
        line = json.dumps(strict_json(dict(record)), allow_nan=False) + "\n"
        with self._lock:
            fd = os.open(self.uploads_log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            try:
                os.write(fd, line.encode())
            finally:
                os.close(fd)
