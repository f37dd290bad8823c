"""How the live station estimated a recorded flight, from what the recording holds, so
``gcs estimate`` on a session repeats the live numbers (docs/architecture.md §6).

- A session folder's ``settings.json`` (``gcs.session_folder``): the station's
  estimator settings (bins, forgetting, sample period, actuator delay and lag, bias,
  bounds, ...) as it first built its estimator, and ``station.samples_after_t``, the
  vehicle time after which it took samples. Its ``events.jsonl`` says when the station
  built its estimator again because a parameter it is built from changed (``estimator``
  ``restarted``, with the new bins and forgetting and the vehicle time): the last such
  restart is the estimator whose numbers the session ended with, so its settings and
  its time are the ones repeated.
- A tlog without its folder (copied away, or recorded by another ground station) that
  holds the contract vehicle's parameters: the settings a station with its default
  settings builds from them (``gcs.contract.excitation.estimator_config``: the
  multisine's harmonics as bins, ``FTR_LAMBDA`` per control tick), with the station's
  default actuator (which the log cannot tell), each said to be assumed; the frame is
  the one whose model the vehicle's staged ``NDI_*`` terms are.
- Either way the live fit starts afresh when the excitation starts
  (``gcs.estimator.change``: its window holds excited data only), so the offline fit is
  taken from the last start of the excitation the log announces (``fit_from_t``); the
  check against the excitation runs over every sample the station took, as live.

Not repeated: a per-axis restart after a change the station detected (the fit then
restarts from the change's onset with the failed motor isolated) is the live detector's
doing; the offline run fits the whole window and says so when the session has changes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.estimator.model import FRAMES, model_for
from gcs.logs import FlightLog
from gcs.session_folder import read_events, read_settings

SETTINGS_FILE = "the session's settings.json"
VEHICLE_PARAMETERS = "the vehicle's parameters in the log"


@dataclass(frozen=True)
class Recorded:
    """How the live station estimated (or would have, with its default settings).

    estimator:       ``FtrConfig`` fields as the recording gives them (a subset is fine).
    source:          where they came from (``SETTINGS_FILE``, ``VEHICLE_PARAMETERS``).
    frame:           the frame the station estimated in, if the recording says.
    samples_after_t: vehicle time after which the station took samples (None: all).
    notes:           what was read or assumed, in words.
    """

    estimator: dict[str, Any]
    source: str
    frame: str | None = None
    samples_after_t: float | None = None
    notes: tuple[str, ...] = ()


def _number(value: object) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else None


def last_restart(events: list[dict]) -> dict | None:
    """The last ``estimator`` restart of ``events.jsonl`` that says when it happened and
    with what bins and forgetting (None if the station never rebuilt its estimator)."""
    found = None
    for event in events:
        restart = event.get("estimator")
        if not (isinstance(restart, dict) and restart.get("restarted")):
            continue
        bins = restart.get("frequencies_hz")
        if (_number(restart.get("vehicle_time_s")) is not None
                and _number(restart.get("forgetting")) is not None
                and isinstance(bins, list) and bins
                and all(_number(f) is not None for f in bins)):
            found = restart
    return found


def changes_detected(events: list[dict]) -> int:
    """How many change events the station raised (each one restarted an axis's fit)."""
    ids = {(c.get("source"), c.get("id")) for e in events
           if isinstance(c := e.get("change"), dict) and c.get("source") == "station"}
    return len(ids)


def from_session(folder: Path) -> Recorded | None:
    """A session folder's record of how its station estimated (None without a readable
    ``settings.json``)."""
    doc = read_settings(folder)
    if doc is None:
        return None
    estimator = dict(doc.get("estimator") or {})
    station = doc.get("station") or {}
    after = _number(station.get("samples_after_t")) if isinstance(station, dict) else None
    notes = []
    events = read_events(folder)
    restart = last_restart(events)
    if restart is not None:
        estimator.update(forgetting=float(restart["forgetting"]),
                         frequencies_hz=[float(f) for f in restart["frequencies_hz"]])
        estimator.pop("window_s", None)  # the window is the restart's (its lam per tick)
        if _number(restart.get("window_s")) is not None:
            estimator["window_s"] = float(restart["window_s"])
        after = float(restart["vehicle_time_s"])
        notes.append(f"the station rebuilt its estimator at t = {after:.2f} s "
                     f"({restart.get('cause', 'its parameters changed')}): its bins and "
                     f"forgetting, and the samples after it, as events.jsonl says")
    changes = changes_detected(events)
    if changes:
        notes.append(f"the station detected {changes} change{'s' if changes > 1 else ''} "
                     f"and restarted the fit of the axes concerned from the onset; this "
                     f"run fits the whole window (its numbers differ after a change)")
    frame = doc.get("frame") if isinstance(doc.get("frame"), str) else None
    return Recorded(estimator, SETTINGS_FILE, frame, after, tuple(notes))


def from_vehicle(log: FlightLog) -> Recorded | None:
    """For a log of the contract's vehicle (its parameters hold what the station's
    estimator is built from): the settings a station with its default settings builds
    from them, the actuator assumed (None for any other log)."""
    if not log.params:  # a CSV: no contract (nor pymavlink) to import
        return None
    from gcs.contract import parameters as P  # (pymavlink: loaded by the tlog's reader)

    if not all(name in log.params for name in P.ESTIMATOR_PARAMETERS):
        return None
    from gcs.contract.excitation import estimator_config

    try:
        config = estimator_config(log.params)
    except ValueError:
        return None  # settings no station can build: the plain defaults apply
    estimator = dataclasses.asdict(config)
    frame = next((f for f in FRAMES if all(P.model_param_name(name) in log.params
                                           for name in model_for(f).parameter_names)), None)
    note = (f"no settings.json beside the log: estimated as a station with its default "
            f"settings would from the vehicle's parameters ({len(config.frequencies_hz)} "
            f"multisine harmonics {config.frequencies_hz[0]:g}-{config.frequencies_hz[-1]:g} "
            f"Hz as bins, FTR_LAMBDA {config.forgetting:.6g} per {config.sample_period_s:g} s "
            f"tick); the actuator is assumed the station's default "
            f"({config.actuator.describe()}): give --motor-delay and --motor-lag if the "
            f"vehicle's differ")
    notes = [note]
    if frame is not None and log.frame is None:
        notes.append(f"frame {frame}: the model the vehicle's NDI_* parameters stage")
    return Recorded(estimator, VEHICLE_PARAMETERS, frame, notes=tuple(notes))


def recorded_for(log_path: Path, log: FlightLog) -> Recorded | None:
    """How the station estimated the log at ``log_path``: its session folder's record,
    else what the vehicle's parameters give, else None."""
    return from_session(log_path.parent) or from_vehicle(log)


def excitation_restart(log: FlightLog, after_t: float | None) -> float | None:
    """Where the live fit last started afresh because the excitation started (after
    ``after_t``, when the station started taking samples): the start of the last span of
    excitation that follows an off (a new phase zero while on is no new start); None if
    the fit never restarted after ``after_t``."""
    if not log.excitation:
        return None
    from gcs.contract.excitation import excitation_segments

    restart, previous_stop = None, None
    for start, stop in excitation_segments(log.excitation):
        if previous_stop is None or start > previous_stop:
            restart = start
        previous_stop = stop
    if restart is None or (after_t is not None and restart <= after_t):
        return None
    return restart
