"""Writing the station's files so that a disk's failure never reaches the station and
never leaves a cut record behind.

A flight goes on whatever the disk does: full (ENOSPC, a quota: EDQUOT), failing
(EIO), remounted read-only (EROFS), the folder removed under a running session. What
the station writes comes in two kinds, each written here once:

- ``RecordFile``: an append-only file of whole records (a tlog's packets, a CSV's
  rows, a JSON line each). An append is the record's bytes in ``os.write`` calls
  (no buffer of Python's in between, whose failed flush would leave an unknown part
  on disk); when one fails, the file is cut back to the end of its last whole record
  (``ftruncate`` needs no free space) and the error is raised for the caller to
  decide. Should the cut itself fail (EIO), ``check`` cuts it before anything else
  is appended, so a reader never meets a cut record followed by good ones.
  ``check`` also says when the path no longer names the open file (removed or
  replaced: writes would go to a file nobody can read).
- ``replace_file``: a small whole document (parameters, settings), written beside its
  place under a temporary name, synced and renamed over it: the old one stays whole
  when anything fails, and no temporary file is left.

``failure_reason`` names an OSError in an operator's words (``disk full``), and
``free_bytes`` is the space left to an unprivileged writer on the filesystem that
holds a path. ``size_text`` and ``time_left_text`` say sizes and spans the same way
everywhere (``1.2 GB``, ``2 h 10 min``).
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path

_REASONS = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EIO: "I/O error",
    errno.ENOENT: "file or folder removed",
    errno.ESTALE: "file or folder removed",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.ENOTDIR: "folder replaced by a file",
}
SPACE_ERRNOS = frozenset((errno.ENOSPC, errno.EDQUOT))
"""Errors that more free space cures (and nothing else does)."""


def failure_reason(exc: BaseException) -> str:
    """An OSError in a few words: ``disk full``, ``I/O error``, ``read-only file system``,
    ``file or folder removed``, ``permission denied``, else the system's own words."""
    if isinstance(exc, OSError):
        if exc.errno in _REASONS:
            return _REASONS[exc.errno]
        if exc.strerror:
            return exc.strerror[0].lower() + exc.strerror[1:]
    return f"{type(exc).__name__}: {exc}"


def free_bytes(path: str | Path) -> int | None:
    """Bytes an unprivileged writer may still write on the filesystem holding ``path``
    (its nearest existing folder when it is gone); None when that cannot be told."""
    path = Path(path).absolute()
    for candidate in (path, *path.parents):
        try:
            st = os.statvfs(candidate)
        except FileNotFoundError:
            continue
        except OSError:
            return None
        return st.f_bavail * st.f_frsize
    return None


def size_text(n: float | None) -> str:
    """``640 kB``, ``12.3 MB``, ``1.2 GB`` (decimal units, as ``df -H`` says them)."""
    if n is None:
        return "?"
    if n < 1e6:
        return f"{n / 1e3:.0f} kB"
    if n < 1e9:
        return f"{n / 1e6:.1f} MB"
    return f"{n / 1e9:.1f} GB"


def time_left_text(seconds: float | None) -> str:
    """``40 s``, ``12 min``, ``2 h 10 min``, ``3 days``."""
    if seconds is None or seconds != seconds:
        return "?"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        hours, minutes = divmod(round(seconds / 60), 60)
        return f"{hours} h {minutes:02d} min"
    return f"{seconds / 86400:.0f} days"


class RecordFile:
    """An append-only file of whole records (module docstring). Not thread-safe: one
    writer at a time."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fd: int | None = None
        self._good = 0  # bytes of whole records
        self._identity: tuple[int, int] | None = None
        self._cut_pending = False
        self.open()

    @property
    def size(self) -> int:
        """Bytes of whole records in the file."""
        return self._good

    def open(self) -> bool:
        """(Re)open the path for appending (created if missing); True when the file is
        new (empty). OSError when it cannot be opened."""
        self.close()
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o644)
        st = os.fstat(fd)
        self._fd, self._good, self._cut_pending = fd, st.st_size, False
        self._identity = (st.st_dev, st.st_ino)
        return st.st_size == 0

    def append(self, data: bytes | bytearray | memoryview) -> None:
        """Append one or more whole records; OSError (the file cut back to its last
        whole record) when the disk refuses."""
        if self._fd is None:
            raise OSError(errno.EBADF, "not open", str(self.path))
        view = memoryview(data)
        done = 0
        try:
            while done < len(view):
                n = os.write(self._fd, view[done:])
                if n <= 0:  # a regular file never does this, but an endless loop is worse
                    raise OSError(errno.EIO, "nothing written", str(self.path))
                done += n
        except OSError:
            if done:
                self._cut_back()
            raise
        self._good += done

    def _cut_back(self) -> None:
        try:
            os.ftruncate(self._fd, self._good)
        except OSError:
            self._cut_pending = True  # ``check`` tries again before the next append

    def check(self) -> None:
        """OSError (ENOENT) when the path no longer names the open file (removed, or
        its folder; replaced); else cut away a tail an earlier failure left."""
        if self._fd is None:
            raise OSError(errno.EBADF, "not open", str(self.path))
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            raise OSError(errno.ENOENT, "removed while recording", str(self.path)) from None
        if (st.st_dev, st.st_ino) != self._identity:
            raise OSError(errno.ENOENT, "replaced while recording", str(self.path))
        if self._cut_pending:
            os.ftruncate(self._fd, self._good)
            self._cut_pending = False

    def sync(self) -> None:
        """Make what is written durable (a power cut keeps it); OSError on an I/O error."""
        if self._fd is not None:
            os.fdatasync(self._fd)

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)


def replace_file(path: str | Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically (module docstring); OSError when the
    disk refuses, the old file then unchanged."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                if n <= 0:
                    raise OSError(errno.EIO, "nothing written", str(tmp))
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
