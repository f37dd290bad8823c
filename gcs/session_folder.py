"""A recorded session's folder: its files' names and the readers of its settings and
events, with nothing of the station behind them (``gcs estimate`` reads a folder without
the station's state, its link or pymavlink).

``gcs.server.recording`` writes the folder (docs/architecture.md §6, the recording's
contract): ``telemetry.tlog`` (every packet, both directions), ``estimates.csv``,
``events.jsonl`` (one JSON record a line: changes, operator actions, notices, reboots,
identifications), ``params_before.json`` / ``params_after.json`` and ``settings.json``
(how the station estimated: its format number ``SETTINGS_FORMAT``).
"""

from __future__ import annotations

import json
from pathlib import Path

TLOG = "telemetry.tlog"
ESTIMATES = "estimates.csv"
EVENTS = "events.jsonl"
PARAMS_BEFORE = "params_before.json"
PARAMS_AFTER = "params_after.json"
SETTINGS = "settings.json"
SETTINGS_FORMAT = 1


def read_settings(folder: str | Path) -> dict | None:
    """A session folder's ``settings.json`` (None if it has none, or it is unreadable
    or of another format)."""
    path = Path(folder) / SETTINGS
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != SETTINGS_FORMAT:
        return None
    return doc


def read_events(folder: str | Path) -> list[dict]:
    """A session folder's ``events.jsonl`` (a last line cut short by a crash is skipped)."""
    path = Path(folder) / EVENTS
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict):
            out.append(record)
    return out
