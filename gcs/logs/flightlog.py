"""The flight log every reader returns, the cleaning they all end in, and the registry
that picks a reader by the file's suffix.

A ``FlightLog`` holds what the estimators consume (``gcs.estimator.model.SIGNALS``):
time t in seconds and, per sample, the body rates p, q, r (rad/s, FRD) and the motor
commands u1..u4 (PWM microseconds), with a record of what was cleaned on the way.

``read_log(path)`` picks a reader by the file's suffix from a small registry
(``register_reader``; each format module registers its own). Every reader ends in
``build_log``, which applies the same cleaning to any source:

- rows with a non-finite value, or out of physical range (|rate| > 35 rad/s, beyond
  any gyro's range; PWM outside 800-2200 us), are dropped and counted;
- rows out of time order are sorted (stably); rows repeating an earlier timestamp are
  dropped (the first in file order is kept) and counted; each is noted.

Bytes or rows a reader cannot decode are never fatal: they are skipped and counted
in ``rejected_rows`` / ``notes``. Only a file with nothing usable in it is refused,
with a ``LogFormatError`` that says why.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.estimator.model import FRAMES, MAX_RATE_RAD_S, PWM_RANGE_US, RATE_SIGNALS, SIGNALS

TIME_COLUMN = "t"

_N_RATES = len(RATE_SIGNALS)


class LogFormatError(ValueError):
    """The file cannot be read as a flight log (the message says why)."""


@dataclass(frozen=True)
class FlightLog:
    """A cleaned flight record.

    t:             (N,) seconds, float64, strictly increasing.
    signals:       (N, 7) float64 in ``SIGNALS`` order: p, q, r (rad/s), u1..u4 (us).
    frame:         ``"plus"``, ``"x"`` or None if unknown.
    source:        where it was read from.
    rejected_rows: input rows not in the log, for any reason (see ``notes``).
    notes:         what was cleaned, in words.
    params:        the vehicle's parameters the log holds (last value of each), if any.
    excitation:    the vehicle's excitation announcements, ``(t, on)`` in vehicle time
                   (``gcs.contract.estimates``: the phase zero when on, the stop when
                   off), if the log has them; empty when it does not say.
    """

    t: np.ndarray
    signals: np.ndarray
    frame: str | None
    source: str
    rejected_rows: int = 0
    notes: tuple[str, ...] = ()
    params: dict[str, float] = field(default_factory=dict)
    excitation: tuple[tuple[float, bool], ...] = ()

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        signals = np.array(self.signals, dtype=np.float64)
        if signals.shape != (t.size, len(SIGNALS)):
            raise ValueError(
                f"signals must be (N, {len(SIGNALS)}) matching t (N={t.size}); "
                f"got {signals.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(signals))):
            raise ValueError("a flight log holds finite values only")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError("t must be strictly increasing")
        if self.frame is not None and self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES} or None, got {self.frame!r}")
        if self.rejected_rows < 0:
            raise ValueError("rejected_rows cannot be negative")
        t.setflags(write=False)
        signals.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "signals", signals)
        object.__setattr__(self, "notes", tuple(self.notes))
        object.__setattr__(self, "params", dict(self.params))
        object.__setattr__(self, "excitation", tuple(
            (float(t), bool(on)) for t, on in self.excitation))

    @classmethod
    def _adopt(cls, t: np.ndarray, signals: np.ndarray, frame: str | None, source: str,
               rejected_rows: int, notes: tuple[str, ...]) -> FlightLog:
        """From ``build_log`` only: arrays it screened (finite, in range, strictly
        increasing t), float64 and handed over by their reader, frozen in place instead
        of copied and checked again (a flight-hour's are 23 MB)."""
        if frame is not None and frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES} or None, got {frame!r}")
        log = object.__new__(cls)
        t.setflags(write=False)
        signals.setflags(write=False)
        for name, value in (("t", t), ("signals", signals), ("frame", frame),
                            ("source", source), ("rejected_rows", rejected_rows),
                            ("notes", notes), ("params", {}), ("excitation", ())):
            object.__setattr__(log, name, value)
        return log

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def column(self, name: str) -> np.ndarray:
        """One signal by name (``"p"``, ``"u2"``...) or ``"t"``."""
        if name == TIME_COLUMN:
            return self.t
        return self.signals[:, SIGNALS.index(name)]


def build_log(
    t: np.ndarray,
    signals: np.ndarray,
    *,
    source: str,
    frame: str | None = None,
    rejected_rows: int = 0,
    notes: Iterable[str] = (),
    handed_over: bool = False,
) -> FlightLog:
    """Clean raw samples into a ``FlightLog`` (the shared last step of every reader).

    ``rejected_rows`` and ``notes`` carry what the reader itself already dropped
    (e.g. unparseable rows); this adds the range, order and duplicate screening.
    ``handed_over``: the arrays are the reader's own, fresh, and nobody else will
    write them: the log keeps them rather than a copy.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    signals = np.asarray(signals, dtype=np.float64).reshape(t.size, len(SIGNALS))
    notes = list(notes)
    rejected = int(rejected_rows)
    if not _all_clean(t, signals):
        t, signals, rejected = _screen_rows(t, signals, rejected, notes)

    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")  # stable: equal times keep file order
        t, signals = t[order], signals[order]
        notes.append("rows were out of time order; sorted by t")
    if t.size > 1:
        repeated = np.concatenate(([False], np.diff(t) == 0))
        if repeated.any():
            count = int(repeated.sum())
            notes.append(f"dropped {rows_text(count)} repeating an earlier timestamp "
                         f"(kept the first)")
            rejected += count
            t, signals = t[~repeated], signals[~repeated]
    if handed_over:  # float64, (N,) and (N, 7) since the asarray above
        return FlightLog._adopt(t, signals, frame, source, rejected, tuple(notes))
    return FlightLog(t, signals, frame, source, rejected, tuple(notes))


def _all_clean(t: np.ndarray, signals: np.ndarray) -> bool:
    """Every value finite and in range (whole-array checks: the usual case, cheaply)."""
    if not t.size:
        return True
    with np.errstate(invalid="ignore"):
        motors = signals[:, _N_RATES:]
        return bool(np.isfinite(t).all() and np.isfinite(signals).all()
                    and np.abs(signals[:, :_N_RATES]).max() <= MAX_RATE_RAD_S
                    and motors.min() >= PWM_RANGE_US[0] and motors.max() <= PWM_RANGE_US[1])


def _screen_rows(
    t: np.ndarray, signals: np.ndarray, rejected: int, notes: list[str]
) -> tuple[np.ndarray, np.ndarray, int]:
    """Drop the rows with a non-finite or out-of-range value, counted and noted."""
    finite = np.isfinite(t) & np.all(np.isfinite(signals), axis=1)
    if not finite.all():
        count = int((~finite).sum())
        notes.append(f"dropped {rows_text(count)} with NaN or infinite values")
        rejected += count
    with np.errstate(invalid="ignore"):
        rates_ok = np.all(np.abs(signals[:, :_N_RATES]) <= MAX_RATE_RAD_S, axis=1)
        motors = signals[:, _N_RATES:]
        pwm_ok = np.all((motors >= PWM_RANGE_US[0]) & (motors <= PWM_RANGE_US[1]), axis=1)
    in_range = finite & rates_ok & pwm_ok
    out_of_range = finite & ~in_range
    if out_of_range.any():
        count = int(out_of_range.sum())
        notes.append(
            f"dropped {rows_text(count)} out of range (|rate| > {MAX_RATE_RAD_S:g} rad/s or "
            f"PWM outside {PWM_RANGE_US[0]:g}-{PWM_RANGE_US[1]:g} us)"
        )
        rejected += count
    return t[in_range], signals[in_range], rejected


def rows_text(count: int) -> str:
    """``"1 row"``, ``"3 rows"``: the notes' way of counting."""
    return f"{count} row" if count == 1 else f"{count} rows"


# -- the registry ------------------------------------------------------------------------
Reader = Callable[[Path, str | None], FlightLog]
"""``reader(path, frame) -> FlightLog``; raises ``LogFormatError`` on a bad file."""

_READERS: dict[str, Reader] = {}


def _normalized_suffix(suffix: str) -> str:
    suffix = suffix.strip().lower()
    if not suffix or suffix == ".":
        raise ValueError("a reader needs a non-empty suffix such as '.csv'")
    return suffix if suffix.startswith(".") else "." + suffix


def register_reader(
    suffixes: str | Iterable[str], reader: Reader, *, replace: bool = False
) -> None:
    """Make ``read_log`` use ``reader`` for files ending in any of ``suffixes``
    (case-insensitive; multi-part suffixes such as ``.csv.gz`` work, the longest match
    wins). Registering a suffix twice is refused unless ``replace``."""
    if isinstance(suffixes, str):
        suffixes = (suffixes,)
    normalized = [_normalized_suffix(s) for s in suffixes]
    if not normalized:
        raise ValueError("register at least one suffix")
    taken = [s for s in normalized if s in _READERS and not replace]
    if taken:
        raise ValueError(f"a reader is already registered for {taken}; pass replace=True")
    for s in normalized:
        _READERS[s] = reader


def supported_suffixes() -> tuple[str, ...]:
    """Every suffix ``read_log`` has a reader for, sorted."""
    return tuple(sorted(_READERS))


def read_log(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read any supported flight log; ``frame`` (``"plus"``/``"x"``) if the file does
    not say. Raises ``LogFormatError`` for an unsupported or malformed file and
    ``FileNotFoundError`` if there is none."""
    path = Path(path)
    if frame is not None and frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES} or None, got {frame!r}")
    name = path.name.lower()
    matches = [s for s in _READERS if name.endswith(s)]
    if not matches:
        supported = ", ".join(supported_suffixes()) or "none"
        raise LogFormatError(
            f"{path}: no reader for this file type ({path.suffix or 'no suffix'}); "
            f"supported: {supported}"
        )
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    return _READERS[max(matches, key=len)](path, frame)
