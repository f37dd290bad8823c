"""A terminal progress bar for long commands, and silence everywhere else.

Long work (estimating or replaying an hour of log, Monte Carlo runs) should show how
far it has got when a person is watching, and print nothing into a pipe, a log file
or a test's captured output. ``progress_bar`` yields a ``progress(done, total)``
callback, the signature ``ftr_batch`` and ``rls_batch`` accept; it draws on stderr only
when that is a terminal::

    with progress_bar("estimating") as progress:
        history = ftr_batch(model, config, t, signals, progress=progress)

Redraws are throttled (10 per second by default) so a callback from a tight loop costs
next to nothing, and the line is erased at the end so the command's own output starts
on a clean line. No dependency beyond the standard library.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

Progress = Callable[[int, int], None]
"""``progress(done, total)``: ``done`` of ``total`` work units are finished."""


def quiet(done: int, total: int) -> None:
    """The progress callback that reports nothing."""


class ProgressBar:
    """One redrawn line: ``label [#####.....]  42%  1.2 s, 3.4 s left``.

    stream:          where to draw (a terminal).
    width:           characters of the bar itself.
    min_interval_s:  least time between redraws; the first and the final state are
                     always drawn.
    """

    def __init__(
        self,
        label: str,
        stream: TextIO,
        width: int = 30,
        min_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if width < 1:
            raise ValueError("width must be at least 1")
        self.label = label
        self.stream = stream
        self.width = int(width)
        self.min_interval_s = float(min_interval_s)
        self._clock = clock
        self._start = clock()
        self._last_draw = -float("inf")
        self._drawn_chars = 0

    def __call__(self, done: int, total: int) -> None:
        now = self._clock()
        finished = total > 0 and done >= total
        if not finished and now - self._last_draw < self.min_interval_s:
            return
        self._last_draw = now
        self._draw(done, total, now - self._start)

    def _draw(self, done: int, total: int, elapsed_s: float) -> None:
        fraction = min(max(done / total, 0.0), 1.0) if total > 0 else 0.0
        filled = int(round(fraction * self.width))
        bar = "#" * filled + "." * (self.width - filled)
        line = f"{self.label} [{bar}] {fraction * 100:3.0f}%  {elapsed_s:.1f} s"
        if 0 < fraction < 1:
            # Linear extrapolation: the batch estimators do equal work per sample.
            line += f", {elapsed_s * (1 - fraction) / fraction:.1f} s left"
        pad = max(self._drawn_chars - len(line), 0)  # erase what a longer line left
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()
        self._drawn_chars = len(line)

    def close(self) -> None:
        """Erase the bar so the next output starts on an empty line."""
        if self._drawn_chars:
            self.stream.write("\r" + " " * self._drawn_chars + "\r")
            self.stream.flush()
            self._drawn_chars = 0


def _is_terminal(stream: TextIO) -> bool:
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (ValueError, OSError):  # a closed or detached stream is no terminal
        return False


@contextmanager
def progress_bar(
    label: str, stream: TextIO | None = None, enabled: bool | None = None
) -> Iterator[Progress]:
    """Yield a ``progress(done, total)`` callback that draws on ``stream`` (default
    stderr) if it is a terminal, or ``enabled`` says so; otherwise one that does
    nothing. The bar is erased on exit, also when the work fails."""
    stream = sys.stderr if stream is None else stream
    show = _is_terminal(stream) if enabled is None else enabled
    if not show:
        yield quiet
        return
    bar = ProgressBar(label, stream)
    try:
        yield bar
    finally:
        bar.close()


__all__ = ["Progress", "ProgressBar", "progress_bar", "quiet"]
