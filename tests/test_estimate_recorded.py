"""What a recording says of how the live station estimated (gcs.estimate.recorded): the
session folder's settings, its estimator's restarts, the excitation's start."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs.estimate.recorded import (
    SETTINGS_FILE,
    excitation_restart,
    from_session,
    from_vehicle,
    last_restart,
)
from gcs.logs import FlightLog

BINS = [0.1, 0.2, 0.3]


def _log(excitation=(), params=None) -> FlightLog:
    t = np.arange(0.0, 30.0, 0.01)
    signals = np.column_stack([np.zeros((t.size, 3)), np.full((t.size, 4), 1500.0)])
    return FlightLog(t, signals, None, "test", params=params or {}, excitation=excitation)


@pytest.mark.parametrize("announcements, after_t, restart", [
    ((), None, None),
    (((0.0, True), (5.0, True)), None, 0.0),  # on from the start (repeated)
    (((0.0, True), (10.0, False), (20.0, True)), None, 20.0),  # off, then on again
    (((0.0, True), (12.0, True)), None, 0.0),  # a new phase zero while on: no new start
    (((4.0, True),), 6.0, None),  # on before the station took samples: no restart after
    (((8.0, True),), 6.0, 8.0),
])
def test_the_live_fit_restarts_where_the_excitation_starts(announcements, after_t, restart):
    assert excitation_restart(_log(announcements), after_t) == restart


def test_the_last_estimator_restart_is_the_one_repeated(tmp_path):
    settings = {"format": 1, "frame": "plus", "estimator": {
        "frequencies_hz": BINS, "forgetting": 0.999, "input_lag_s": 0.03},
        "station": {"samples_after_t": 0.5}}
    (tmp_path / "settings.json").write_text(json.dumps(settings))
    events = [
        {"estimator": {"restarted": True, "cause": "FTR_LAMBDA", "vehicle_time_s": 5.0,
                       "forgetting": 0.998, "frequencies_hz": BINS}},
        {"estimator": {"restarted": True, "cause": "EXC_PERIOD", "vehicle_time_s": 9.0,
                       "forgetting": 0.998, "frequencies_hz": [0.2, 0.4]}},
        {"estimator": {"restarted": True, "vehicle_time_s": None}},  # says nothing: skipped
        {"change": {"source": "station", "id": 1, "revision": 1}},
        {"change": {"source": "station", "id": 1, "revision": 2}},
        {"change": {"source": "onboard", "id": 1}},
    ]
    (tmp_path / "events.jsonl").write_text(
        "".join(json.dumps(e) + "\n" for e in events) + '{"cut short')
    recorded = from_session(tmp_path)
    assert recorded.source == SETTINGS_FILE and recorded.frame == "plus"
    assert recorded.estimator["frequencies_hz"] == [0.2, 0.4]
    assert recorded.estimator["forgetting"] == 0.998
    assert recorded.estimator["input_lag_s"] == 0.03  # the rest as first recorded
    assert recorded.samples_after_t == 9.0
    notes = " | ".join(recorded.notes)
    assert "rebuilt its estimator at t = 9.00 s (EXC_PERIOD)" in notes
    assert "detected 1 change and restarted the fit" in notes
    assert last_restart([]) is None and from_session(tmp_path / "nowhere") is None


def test_a_log_of_another_vehicle_gives_no_settings():
    assert from_vehicle(_log(params={"FRAME_CLASS": 1.0})) is None
