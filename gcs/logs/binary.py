"""What the two binary readers (MAVLink ``.tlog``, ArduPilot DataFlash ``.bin``) share.

Both logs are sampled by the gyro: one sample per rate message, paired with the latest
motor command at or before it (zero-order hold, as the motors hold it); rate samples
before the first motor command have none and are dropped (counted). Both take the
frame from ArduPilot's frame parameters when the log has them (FRAME_CLASS /
FRAME_TYPE, FRAME in older firmware), and both read pymavlink's definitions of their
format, imported on first use with MAVLink 2 selected first.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np

from gcs.logs.flightlog import FlightLog, LogFormatError, build_log, rows_text


def zero_order_hold(
    rate_t: np.ndarray, motor_t: np.ndarray, motors: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair each rate sample with the latest motor command at or before it.

    Returns ``(held, values, age_s)``: ``held[i]`` is False for rate samples before the
    first motor command (they have none), ``values`` the (held.sum(), 4) commands of the
    others and ``age_s`` how old each held command is. Equal times pair (a command
    logged in the same tick as the rate counts); of commands sharing one time, the last
    in file order holds.
    """
    if not _nondecreasing(motor_t):
        order = np.argsort(motor_t, kind="stable")
        motor_t, motors = motor_t[order], motors[order]
    index = np.searchsorted(motor_t, rate_t, side="right") - 1
    held = index >= 0
    index = index[held]
    return held, motors[index], rate_t[held] - motor_t[index]


def hold_notes(
    held: np.ndarray, age_s: np.ndarray, motor_t: np.ndarray, rate_name: str, motor_name: str
) -> list[str]:
    """The notes of a ``zero_order_hold``: samples with no command, stale commands."""
    notes = []
    before = int((~held).sum())
    if before:
        notes.append(f"dropped {rows_text(before)} of {rate_name} before the first "
                     f"{motor_name} (no motor command to pair with)")
    in_order = motor_t if _nondecreasing(motor_t) else np.sort(motor_t)
    interval = float(np.median(np.diff(in_order))) if motor_t.size > 1 else 0.0
    limit = max(0.1, 5.0 * interval)
    stale = age_s > limit
    if stale.any():
        notes.append(
            f"{rows_text(int(stale.sum()))} hold a {motor_name} command older than "
            f"{limit:.3g} s (longest {float(age_s.max()):.3g} s): gaps in the motor commands"
        )
    return notes


def _nondecreasing(values: np.ndarray) -> bool:
    return bool(values.size < 2 or np.all(values[1:] >= values[:-1]))


_FRAME_TYPES = {0: "plus", 1: "x"}
"""ArduCopter FRAME (<= 3.4) and FRAME_TYPE (3.5+) values that are this project's frames
(X numbered as ArduCopter: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right)."""
_OTHER_FRAME_TYPES = {
    2: "V", 3: "H", 4: "V-tail", 5: "A-tail", 10: "Y6B", 11: "Y6F", 12: "BetaFlight X",
    13: "DJI X", 14: "clockwise X", 15: "I", 18: "BetaFlight X reversed", 19: "Y4",
}
_FRAME_CLASSES = {
    0: "undefined", 1: "quad", 2: "hexa", 3: "octa", 4: "octaquad", 5: "Y6", 6: "heli",
    7: "tri", 8: "single copter", 9: "coax copter", 10: "bicopter", 11: "dual heli",
    12: "dodecahexa", 13: "heli quad", 14: "deca",
}


def frame_from_params(params: dict[str, float], where: str) -> tuple[str | None, str | None]:
    """ArduPilot's frame parameters -> (``"plus"``, ``"x"`` or None, a note or None).

    FRAME_CLASS (1 = quad) with FRAME_TYPE in newer firmware, FRAME in older; both use
    0 = plus, 1 = X. Other layouts (H, V, BetaFlight X...) number or spin their motors
    differently from this project's frames, so they give None and say why.
    """
    if "FRAME_CLASS" in params:
        frame_class = int(params["FRAME_CLASS"])
        if frame_class != 1:
            name = _FRAME_CLASSES.get(frame_class, "unknown")
            return None, (f"{where} FRAME_CLASS = {frame_class} ({name}) is not a quadrotor; "
                          f"frame unknown")
        if "FRAME_TYPE" not in params:
            return None, f"{where} FRAME_CLASS = 1 (quad) but no FRAME_TYPE; frame unknown"
        key = "FRAME_TYPE"
    elif "FRAME" in params:
        key = "FRAME"
    else:
        return None, None
    value = int(params[key])
    frame = _FRAME_TYPES.get(value)
    if frame is None:
        name = _OTHER_FRAME_TYPES.get(value, "unknown")
        return None, (f"{where} {key} = {value} ({name}) is neither plus nor X as numbered "
                      f"here; frame unknown (give it with --frame)")
    return frame, f"frame {frame} from {where} {key} = {value}"


def finish(
    path: Path,
    t: np.ndarray,
    signals: np.ndarray,
    *,
    file_frame: str | None,
    frame: str | None,
    rejected_rows: int,
    notes: list[str],
) -> FlightLog:
    """The common end of the binary readers: the frame, then ``build_log``'s cleaning."""
    if file_frame is not None and frame is not None and frame != file_frame:
        notes.append(f"the log says frame {file_frame}; the frame given ({frame}) is not used")
    log = build_log(t, signals, source=str(path), frame=file_frame or frame,
                    rejected_rows=rejected_rows, notes=notes)
    if len(log) == 0:
        raise LogFormatError(
            f"{path}: no usable samples; all {t.size} were rejected ({'; '.join(log.notes)})"
        )
    return log


def rows_at(raw: np.ndarray, offsets: np.ndarray, width: int) -> np.ndarray:
    """The ``width`` bytes at each offset, as an (n, width) uint8 matrix; zeros past the
    end of ``raw``. (Gathered as one ``width``-byte item per offset: a view of the file
    with an item starting at every byte.)"""
    inside = offsets + width <= raw.size
    if not (width and offsets.size):
        return np.zeros((offsets.size, width), dtype=np.uint8)
    if inside.all():
        items = np.ndarray((raw.size - width + 1,), dtype=f"V{width}", buffer=raw,
                           strides=(1,))
        return items[offsets].view(np.uint8).reshape(offsets.size, width)
    out = np.zeros((offsets.size, width), dtype=np.uint8)
    out[inside] = rows_at(raw, offsets[inside], width)
    for i in np.flatnonzero(~inside).tolist():
        tail = raw[offsets[i]:offsets[i] + width]
        out[i, :tail.size] = tail
    return out


def import_pymavlink(path: Path, module: str):
    """Import a pymavlink module on first use (MAVLink 2 selected before the import, as
    pymavlink reads MAVLINK20 when ``mavutil`` is first imported)."""
    os.environ.setdefault("MAVLINK20", "1")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise LogFormatError(
            f"{path}: reading this log needs pymavlink ({exc}); pip install pymavlink"
        ) from None


def read_bytes(path: Path, expected: str) -> bytes:
    """The whole file; an empty one is a ``LogFormatError`` naming what was expected."""
    data = path.read_bytes()
    if not data:
        raise LogFormatError(f"{path}: the file is empty (expected {expected})")
    return data
