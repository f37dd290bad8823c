"""The post-flight re-estimate of the station's own session, with real processes: ``gcs
sim --excite`` flies into ``gcs serve``, which records the session; ``gcs estimate
SESSION_DIR`` then says what the live station said: every roll and pitch axis usable,
every term within 2σ of the live station's final estimate (the last row of its
estimates.csv). The session's tlog alone, copied away from its folder, is estimated
as a station with its default settings would have, and says what it assumed."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from flying import free_udp_port, wait_for

from gcs.server.report import read_estimates

SPEED = 4.0  # the vehicle flies this many times faster than the wall clock
FLIGHT_WALL_S = 12.0  # about 45 simulated seconds: every axis converged, bounds tight
TOKEN = "reestimate-operator-token-0123456789"
TERMS = {"roll": ("Ar", "Br", "Cr"), "pitch": ("Ap", "Bp", "Cp")}


def _gcs(*argv: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "GCS_OPERATOR_TOKEN": TOKEN}
    return subprocess.Popen([sys.executable, "-m", "gcs.cli", *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            **kwargs)


def _estimate(path: Path) -> dict:
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "estimate", str(path), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A session recorded by ``gcs serve`` of ``gcs sim --excite``; its folder."""
    record = tmp_path_factory.mktemp("sessions")
    port = free_udp_port()
    serve = _gcs("serve", "--no-dashboard", "--rest-port", "0", "--connect",
                 f"udpin:127.0.0.1:{port}", "--record-dir", str(record))
    try:
        wait_for(lambda: any(record.glob("*/events.jsonl")), 30.0, "the station recording")
        sim = _gcs("sim", "--excite", "--connect", f"udpout:127.0.0.1:{port}",
                   "--speed", f"{SPEED:g}", "--duration", f"{FLIGHT_WALL_S:g}")
        out, _ = sim.communicate(timeout=FLIGHT_WALL_S + 60)
        assert sim.returncode == 0, out
        serve.send_signal(signal.SIGTERM)  # stops cleanly: the recording closed whole
        out, _ = serve.communicate(timeout=30)
        assert serve.returncode == 0, out
    finally:
        for process in (serve,):
            if process.poll() is None:
                process.kill()
    [folder] = [p for p in record.iterdir() if p.is_dir()]
    return folder


def _live_final(folder: Path) -> dict[str, tuple[float, float]]:
    """The live station's last recorded estimate of each roll and pitch term: (value, σ)."""
    columns = read_estimates(folder)
    return {name: (float(columns[f"station.{name}"][-1]),
                   float(columns[f"station.{name}.sd"][-1]))
            for terms in TERMS.values() for name in terms}


def _check_against_live(doc: dict, live: dict[str, tuple[float, float]]) -> None:
    for axis, terms in TERMS.items():
        found = doc["axes"][axis]
        assert found["trusted"] and found["status"] == "ok", (axis, found["warning"])
        for name in terms:
            value, sigma = live[name]
            offline = found["parameters"][name]["value"]
            assert abs(offline - value) <= 2.0 * sigma, (name, offline, value, sigma)


def test_the_session_folder_holds_the_vehicles_integers(session):
    before = json.loads((session / "params_before.json").read_text())
    assert before["EXC_ENABLE"] == 1.0 and before["EXC_AXES"] == 3.0  # decoded live
    settings = json.loads((session / "settings.json").read_text())
    assert settings["excitation"]["EXC_ENABLE"] == 1.0


def test_gcs_estimate_on_the_session_folder_says_what_the_live_station_said(session):
    live = _live_final(session)
    doc = _estimate(session)
    assert doc["settings"]["actuator"]["lag_s"] == 0.03 and doc["settings"]["bins_hz"][0] == 0.1
    assert doc["log"]["duration_s"] > 35.0  # a flight long enough for a clear answer
    _check_against_live(doc, live)


def test_the_tlog_alone_is_estimated_as_a_default_station_would(session, tmp_path):
    copy = tmp_path / "elsewhere" / "flight.tlog"
    copy.parent.mkdir()
    shutil.copy(session / "telemetry.tlog", copy)
    doc = _estimate(copy)
    notes = " | ".join(doc["notes"])
    assert "no settings.json beside the log" in notes
    assert "the actuator is assumed the station's default" in notes
    assert doc["settings"]["frame"] == "plus" and doc["settings"]["frame_from"] == "vehicle"
    assert len(doc["settings"]["bins_hz"]) == 15  # the multisine's harmonics
    _check_against_live(doc, _live_final(session))
