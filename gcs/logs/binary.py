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

from gcs.contract.autopilots import ARDUPILOT, PX4, VehicleFrame, ardupilot_frame, px4_frame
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


def frame_from_params(params: dict[str, float], where: str,
                      autopilot: str = ARDUPILOT) -> VehicleFrame | None:
    """The frame the log's parameters say (``gcs.contract.autopilots``): ArduPilot's
    FRAME_CLASS / FRAME_TYPE (FRAME in older firmware) with SERVOn_FUNCTION, or PX4's
    rotor geometry / SYS_AUTOSTART with PWM_MAIN_FUNCn. None when they say nothing of
    it; a ``VehicleFrame`` whose ``frame`` is None (and ``problem`` says why) for a
    layout that is not ours (hexa, H, BetaFlight X...): those number or spin their
    motors differently. ``channels`` puts the outputs in our motor order (an
    ArduCopter plus frame's motors 4, 1, 3, 2 are the paper's P1..P4)."""
    if autopilot == PX4:
        if not any(k in params for k in ("CA_AIRFRAME", "SYS_AUTOSTART")):
            return None
        return px4_frame(params, where)
    if not any(k in params for k in ("FRAME_CLASS", "FRAME_TYPE", "FRAME")):
        return None
    return ardupilot_frame(params, where)


def frame_note(found: VehicleFrame | None) -> str | None:
    """What a reader notes of the frame its parameters gave."""
    if found is None:
        return None
    return found.source if found.frame is not None else found.problem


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
