"""A log uploaded from the browser into the campaign folder: received, checked, stored.

An upload is data, never a program: it is written without execute permission, read
only by the log readers, and stored under a name the station makes. In order:

1. the vehicle and the name it came with are checked before a byte is read: the
   vehicle is a plain folder name (letters, digits, ``_ . -``, 1-40 characters, not
   starting with a dot); the name a plain file name (no folder, no ``..``, no control
   characters): anything else is refused (400), never cleaned into something else;
2. the body is received into ``DIR/.campaign/incoming/`` (a file only this process
   creates, ``O_EXCL``), at most ``max_bytes``: a larger ``Content-Length`` is refused
   before reading (413), a body that passes the limit while streaming is cut off there
   and its part removed;
3. its type is told from its content, never its name (``sniff``): a tlog (a plausible
   stamp, then a MAVLink frame), an ArduPilot DataFlash log (its record header), a PX4
   ULog (its magic), or a CSV log (text whose header has ``gcs estimate``'s columns);
   anything else is refused (415) with what was found;
4. the log is read by the same reader ``gcs estimate`` uses, on the campaign's cluster
   (``Campaign.check_upload``): a log it cannot read is refused (422) with the reader's
   own words, as ``gcs estimate`` prints them;
5. a content the campaign holds already is refused (409, naming where it is);
6. it is moved to ``DIR/<vehicle>/<stem>-<digest><suffix>``: the stem made from the
   name it came with (letters, digits, ``_`` and ``-``: a date in it still dates the
   log), the digest its first 10 hex characters, the suffix its type's. The folder
   must resolve inside DIR (a link out of it is refused). ``uploads.jsonl`` records it.

Nothing is written outside the campaign folder, and nothing stays behind a refusal.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import secrets
import struct
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.campaign.folder import STATE_DIR, CampaignFolder
from gcs.storage import failure_reason

DEFAULT_MAX_BYTES = 512 * 1024 * 1024
VEHICLE_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,39}$")
_STEM_CHARS = re.compile(r"[^A-Za-z0-9_-]+")
MAX_STEM_CHARS = 48
SNIFF_BYTES = 64 * 1024
_PLAUSIBLE_STAMP_US = (946_684_800 * 10**6, 4_102_444_800 * 10**6)  # 2000 .. 2100
ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_HEAD = b"\xa3\x95"
MAVLINK_MAGICS = (0xFD, 0xFE)


class UploadError(ValueError):
    """An upload refused: ``status`` is the HTTP status, the message says why."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Stored:
    """An upload kept: where (relative to the campaign folder), its type and size."""

    path: str
    kind: str
    size_bytes: int
    digest: str


def check_names(vehicle: str | None, name: str | None) -> tuple[str, str]:
    """The vehicle and the file name as given, or ``UploadError`` (400) saying why."""
    if not vehicle:
        raise UploadError(400, "name the vehicle the log is of (a folder name such as v03)")
    if not VEHICLE_NAME.fullmatch(vehicle) or vehicle.startswith(".") or vehicle == STATE_DIR:
        raise UploadError(400, f"the vehicle {vehicle[:60]!r} is not a plain folder name "
                               "(letters, digits, _ . -; 1-40 characters; not starting with "
                               "a dot)")
    name = name or "upload"
    bad = [c for c in name if ord(c) < 32 or c in "/\\\x7f"]
    if bad or name in (".", "..") or ".." in name.split(".") or len(name) > 255 or \
            name != os.path.basename(name):
        raise UploadError(400, f"the file name {name[:60]!r} is not a plain file name (a "
                               "path, '..' or a control character): nothing was written")
    return vehicle, name


def check_destination(folder: CampaignFolder, vehicle: str) -> Path:
    """The vehicle's folder in the campaign folder, or ``UploadError`` (400) when it is
    a link (out of the folder, maybe) or a file."""
    target = folder.root / vehicle
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise UploadError(400, f"{vehicle} in the campaign folder is not a folder of its own "
                               "(a link or a file): nothing was written")
    return target


def sniff(head: bytes) -> tuple[str | None, str]:
    """The log type of a file from its first bytes: (suffix, what it is) or (None, what
    was found instead)."""
    if not head:
        return None, "the file is empty"
    if head.startswith(ULOG_MAGIC):
        return ".ulg", "a PX4 ULog"
    if head.startswith(DATAFLASH_HEAD) and len(head) > 3:
        return ".bin", "an ArduPilot DataFlash log"
    if len(head) >= 9:
        (stamp,) = struct.unpack(">Q", head[:8])
        if _PLAUSIBLE_STAMP_US[0] <= stamp <= _PLAUSIBLE_STAMP_US[1] and \
                head[8] in MAVLINK_MAGICS:
            return ".tlog", "a MAVLink telemetry log"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not a character cut off by the sniff's end
            return None, "binary data that is none of the log formats (tlog, .bin, .ulg)"
        text = head[:exc.start].decode("utf-8")
    first = text.lstrip("\ufeff").splitlines()[0] if text.strip() else ""
    columns = [c.strip().lower() for c in first.split(",")]
    from gcs.logs import CSV_COLUMNS

    if set(CSV_COLUMNS) <= set(columns):
        return ".csv", "a CSV log"
    if "\0" in text:
        return None, "binary data that is none of the log formats (tlog, .bin, .ulg)"
    return None, ("text that is not a CSV log (its first line does not name the columns "
                  f"{','.join(CSV_COLUMNS)})")


def stored_name(name: str, digest: str, suffix: str) -> str:
    stem = _STEM_CHARS.sub("-", Path(name).stem).strip("-")[:MAX_STEM_CHARS] or "upload"
    return f"{stem}-{digest[:10]}{suffix}"


class Receiver:
    """One upload's part file in ``incoming/``: ``await receive(chunks)``, then
    ``store(...)`` or ``discard()`` (always called: a context manager)."""

    def __init__(self, folder: CampaignFolder, max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        self.folder = folder
        self.max_bytes = max_bytes
        self.part = folder.incoming / f"{secrets.token_hex(8)}.part"
        self.size = 0
        self.head = b""
        self._hash = hashlib.blake2b(digest_size=20)
        self._fd: int | None = None

    def __enter__(self) -> Receiver:
        try:
            self.folder.incoming.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.part, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
                               | getattr(os, "O_NOFOLLOW", 0), 0o600)
        except OSError as exc:
            raise UploadError(507, f"the campaign folder cannot take a file: "
                                   f"{failure_reason(exc)}") from None
        return self

    def __exit__(self, *exc: Any) -> None:
        self.discard()

    async def receive(self, chunks: AsyncIterator[bytes]) -> None:
        """Write the body; ``UploadError`` (413) as soon as it passes ``max_bytes``, 507
        when the disk refuses. The disk is written on a thread: the event loop (the
        station's REST API's too) never waits for it."""
        import asyncio

        async for chunk in chunks:
            if not chunk:
                continue
            self.size += len(chunk)
            if self.size > self.max_bytes:
                raise UploadError(413, f"the file is over the upload limit of "
                                       f"{_mb(self.max_bytes)}: nothing was kept")
            if len(self.head) < SNIFF_BYTES:
                self.head += chunk[:SNIFF_BYTES - len(self.head)]
            await asyncio.to_thread(self._write, chunk)
        await asyncio.to_thread(self._close)

    def _write(self, chunk: bytes) -> None:
        self._hash.update(chunk)
        view = memoryview(chunk)
        try:
            while view:
                view = view[os.write(self._fd, view):]
        except OSError as exc:
            raise UploadError(507, f"the campaign folder cannot take the file: "
                                   f"{failure_reason(exc)}") from None

    def _close(self) -> None:
        try:
            os.fsync(self._fd)
        except OSError as exc:
            raise UploadError(507, f"the campaign folder cannot take the file: "
                                   f"{failure_reason(exc)}") from None
        os.close(self._fd)
        self._fd = None

    @property
    def digest(self) -> str:
        return self._hash.hexdigest()

    def named(self, suffix: str) -> Path:
        """The part under its type's suffix (the readers choose by it), still in
        ``incoming/``; returns its path."""
        named = self.part.with_suffix(suffix)
        os.replace(self.part, named)
        self.part = named
        return named

    def kind(self) -> str:
        """The log type's suffix, or ``UploadError`` (415) saying what the file is."""
        suffix, what = sniff(self.head)
        if suffix is None:
            raise UploadError(415, f"not a flight log: {what}; a log is a tlog, an "
                                   "ArduPilot .bin, a PX4 .ulg or a CSV log")
        from gcs.logs import supported_suffixes

        if suffix not in supported_suffixes():
            raise UploadError(415, f"{what}: gcs estimate has no reader for it (it reads "
                                   f"{', '.join(supported_suffixes())})")
        return suffix

    def store(self, vehicle: str, name: str, suffix: str, who: str) -> Stored:
        """Move the checked part to its place (module docstring, step 6)."""
        root = self.folder.root
        folder = check_destination(self.folder, vehicle)
        folder.mkdir(exist_ok=True)
        if folder.resolve().parent != root:
            raise UploadError(400, f"{vehicle} does not resolve inside the campaign folder")
        target = folder / stored_name(name, self.digest, suffix)
        if target.exists():
            raise UploadError(409, f"this log is in the campaign already: "
                                   f"{target.relative_to(root)}")
        os.chmod(self.part, 0o644)
        os.replace(self.part, target)
        self.folder.remember(target, self.digest)
        stored = Stored(str(target.relative_to(root)), suffix.lstrip("."), self.size,
                        self.digest)
        with contextlib.suppress(OSError):  # the record is extra: the log is stored
            self.folder.note_upload({"stored": stored.path, "name": name, "vehicle": vehicle,
                                     "size_bytes": self.size, "digest": self.digest,
                                     "who": who, "wall_time_s": time.time()})
        return stored

    def discard(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
        with contextlib.suppress(OSError):
            self.part.unlink(missing_ok=True)


def _mb(n: int) -> str:
    return f"{n / 1e6:.0f} MB" if n >= 1e6 else f"{n / 1e3:.0f} kB"
