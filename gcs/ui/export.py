"""Export from the dashboard: the session archive, downloaded by the browser.

"Download session archive" asks the session for its archive (``session.export``: the
recording with the HTML report and its figures, ``gcs.server.report``), written to a
temporary folder, and sends the file to this tab only (viser's
``ClientHandle.send_file_download``, saved at once by the browser). Like the REST
API's ``POST /api/export``, it needs this tab unlocked.
"""

from __future__ import annotations

import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs.storage import size_text
from gcs.ui import format as fmt


def archive_name(wall_s: float | None = None, session: Any = None) -> str:
    """The archive's name after its session: ``gcs-session-20261213-231906.zip`` from
    the session's recording folder (named by its start, UTC), so every export of one
    session has one name whenever it is made; a session without a folder: the time
    ``wall_s`` (now), local."""
    folder = getattr(session, "record_dir", None)
    if folder:
        return f"gcs-session-{Path(folder).name}.zip"
    return time.strftime("gcs-session-%Y%m%d-%H%M%S.zip",
                         time.localtime(time.time() if wall_s is None else wall_s))


class ExportPanel:
    """One browser tab's export button. ``send(name, content)`` delivers the file to
    the tab; ``who()`` is the operator (None while locked)."""

    def __init__(self, gui: Any, session: Any, send: Callable[[str, bytes], None],
                 who: Callable[[], str | None], report: Callable[[bool, str], None],
                 order: float = 6.0) -> None:
        self.session = session
        self._send = send
        self._who = who
        self._report = report
        self._busy = threading.Lock()
        with gui.add_folder("Export", order=order):
            self.button = gui.add_button("Download session archive (.zip)", color="teal",
                                         hint="recording, HTML report with figures, events, "
                                              "parameters before/after, settings")
            self.status = gui.add_html("")
        self.button.on_click(lambda _e: self.download())

    def download(self) -> bool:
        if self._who() is None:
            self._say(False, "locked: enter the operator token to export the session")
            return False
        if not self._busy.acquire(blocking=False):
            self._say(False, "an export is already being prepared")
            return False
        folder = Path(tempfile.mkdtemp(prefix="gcs-dashboard-export-"))
        try:
            self._say(None, "preparing the archive (report and figures of the whole "
                            "session)…")
            started = time.monotonic()
            session = self.session  # read once: the tab may turn to another vehicle
            path = Path(session.export(folder / archive_name(session=session)))
            content = path.read_bytes()
            self._send(path.name, content)
            # whose archive it is, in words: a click handled after the tab's turn to
            # another vehicle exports that vehicle's session (reading is harmless)
            whose = fmt.vehicle_words(session)
            self._say(True, f"{path.name}{f' ({whose})' if whose else ''}: "
                            f"{size_text(len(content))}, made in "
                            f"{time.monotonic() - started:.1f} s")
            return True
        except Exception as exc:  # not recorded, disk full: say so, keep the panel
            self._say(False, f"export failed: {exc}")
            return False
        finally:
            shutil.rmtree(folder, ignore_errors=True)
            self._busy.release()

    def _say(self, ok: bool | None, text: str) -> None:
        level = "info" if ok is None else ("ok" if ok else "alarm")
        self.status.content = (f'<div class="gcs-export gcs-{level}" style="font-size:0.8em;'
                               f'color:{fmt.LEVEL_COLORS[level]}">{fmt.esc(text)}</div>')
        if ok is not None:
            self._report(ok, text)
