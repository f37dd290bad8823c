"""A station recording says how it was estimated: ``gcs estimate`` on the session
folder, and ``gcs replay`` of its tlog into a new station, give the live numbers and
verdicts, also when the station rebuilt its estimator mid-flight (a parameter it is
built from changed) and its fit started afresh when the excitation started."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs import cli
from gcs.estimate import EstimateOptions, estimate_file, run
from gcs.server import recording
from gcs.server.report import read_estimates
from gcs.server.session import StationSession
from gcs.telemetry.link import Link
from gcs.telemetry.params import ParamClient
from gcs.telemetry.replay import TlogReplay

TERMS = ("Br", "Cr", "Bp", "Cp")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A 40 s excited flight recorded live; its final station estimates."""
    folder = tmp_path_factory.mktemp("live")
    with FlyingVehicle(speed=4.0, seed=6, max_wall_s=30.0) as flying:
        link = Link(flying.station_connection).start()
        session = StationSession(link, record_dir=folder).start()
        try:
            wait_for(lambda: flying.t > 40.0, 25.0, "40 simulated seconds")
        finally:
            flying._stop.set()
    time.sleep(0.5)  # the station solves once more after the last sample
    snap = session.snapshot()
    session.stop()
    link.stop()
    final = {n: v for axis in ("roll", "pitch") for n, v in snap.station[axis].named().items()}
    return folder, final


def test_the_session_folder_says_how_it_was_estimated(live):
    folder, _ = live
    settings = recording.read_settings(folder)
    assert settings["frame"] == "plus"
    est = settings["estimator"]
    assert est["actuator"] == {"delay_s": 0.005, "lag_s": 0.03, "delay_from": "default",
                               "lag_from": "default", "delay_sd_s": None, "lag_sd_s": None}
    assert est["forgetting"] == pytest.approx(0.999)  # FTR_LAMBDA, as the wire carries it
    assert est["window_s"] == pytest.approx(9.995, abs=1e-3)  # at the vehicle's 100 Hz
    assert len(est["frequencies_hz"]) == 15
    assert settings["excitation"]["EXC_ENABLE"] == 1.0
    after = settings["station"]["samples_after_t"]  # None: no sample before the parameters
    assert after is None or after >= 0


@pytest.mark.parametrize("target", ["folder", "tlog"])
def test_gcs_estimate_on_the_recording_gives_the_live_numbers(live, target):
    folder, final = live
    path = folder if target == "folder" else folder / recording.TLOG
    out, err = io.StringIO(), io.StringIO()
    assert run(EstimateOptions(log_path=str(path), json=True), out, err) == 0, err.getvalue()
    doc = json.loads(out.getvalue())
    actuator = doc["settings"]["actuator"]
    assert (actuator["delay_s"], actuator["lag_s"]) == (0.005, 0.03)
    assert actuator["delay_from"] == actuator["lag_from"] == "session"
    assert doc["settings"]["frame"] == "plus"
    for name in TERMS:
        axis = "roll" if name.endswith("r") else "pitch"
        assert doc["axes"][axis]["trusted"], doc["axes"][axis]["warning"]
        offline = doc["axes"][axis]["parameters"][name]["value"]
        assert offline == pytest.approx(final[name], rel=0.01), name
    assert doc["axes"]["roll"]["parameters"]["Ar"]["value"] < 0  # damping, not a bias


def test_without_the_session_settings_the_numbers_are_other(live):
    folder, final = live
    out = io.StringIO()
    options = EstimateOptions(log_path=str(folder), json=True, session_settings=False)
    assert run(options, out, io.StringIO()) == 0
    doc = json.loads(out.getvalue())
    assert doc["settings"]["actuator"]["delay_s"] == 0.0


def test_gcs_replay_of_the_recording_gives_the_live_numbers(live, tmp_path):
    folder, final = live
    port = free_udp_port()
    probe = TlogReplay(folder / recording.TLOG, f"udpout:127.0.0.1:{free_udp_port()}")
    recorded_s = probe.recorded_s
    probe.close()
    code = cli.main(["replay", str(folder / recording.TLOG), "--speed", "1",
                     "--duration", f"{recorded_s + 4:.0f}", "--no-dashboard",
                     "--rest-port", "0", "--connect", f"udpin:127.0.0.1:{port}",
                     "--record-dir", str(tmp_path)])
    assert code == 0
    [again] = [p for p in Path(tmp_path).iterdir() if p.is_dir()]
    assert recording.read_settings(again) is not None  # every PARAM_VALUE was heard
    columns = read_estimates(again)
    for name in TERMS:
        replayed = columns[f"station.{name}"]
        assert replayed[-1] == pytest.approx(final[name], rel=0.01), name


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory):
    """A flight whose station rebuilt its estimator (another client set FTR_LAMBDA to
    0.9998, a 50 s window, at 6 s) before the excitation was switched on (at 16 s),
    then 28 s of excited flight; the live station's final estimate per axis."""
    folder = tmp_path_factory.mktemp("rebuilt")
    with FlyingVehicle(speed=4.0, seed=6, max_wall_s=40.0,
                       params={"EXC_ENABLE": 0}) as flying:
        link = Link(flying.station_connection).start()
        session = StationSession(link, record_dir=folder).start()
        try:
            wait_for(lambda: flying.t > 6.0, 20.0, "6 simulated seconds")
            assert ParamClient(link).set("FTR_LAMBDA", 0.9998) == pytest.approx(0.9998)
            wait_for(lambda: flying.t > 16.0, 20.0, "16 simulated seconds")
            assert session.actions.set_excitation(True, "test").ok
            wait_for(lambda: flying.t > 44.0, 30.0, "44 simulated seconds")
        finally:
            flying._stop.set()
    time.sleep(0.5)  # the station solves once more after the last sample
    snap = session.snapshot()
    session.stop()
    link.stop()
    return folder, {axis: snap.station[axis] for axis in ("roll", "pitch")}


def test_a_rebuilt_estimator_and_a_late_excitation_are_repeated(rebuilt):
    """Offline, the last estimator (its forgetting and the samples after it, from
    events.jsonl) and the fit from the excitation's start with the front end running on
    before it, as live: at the live station's last estimate every roll and pitch term and
    its sigma as live, to rounding, however late the station's reference of the
    excitation was ready (with settings.json's first estimator, sigmas 17-60 % wider;
    with the fit over the hover before the excitation, terms up to 0.47 sigma off and
    sigmas 5-9 % wider; with the front end started afresh at the excitation's start,
    sigmas 1-3 % narrower)."""
    folder, live = rebuilt
    # every sample published, so that one row is at the live estimate's time
    result = estimate_file(EstimateOptions(log_path=str(folder), publish_rate_hz=1000.0))
    settings = result.settings
    assert settings.ftr.forgetting == pytest.approx(0.9998)
    assert 5.5 < settings.start_after_t < 7.0
    assert 15.5 < settings.fit_from_t < 17.0
    history = result.history
    for axis, estimate in live.items():
        index = history.axis_index(axis)
        assert estimate.ok, estimate.status
        [[row]] = np.nonzero(np.isclose(history.t, estimate.t, rtol=0, atol=1e-9))
        assert str(history.status[index][row]) == "ok"
        np.testing.assert_allclose(history.values[index][row], estimate.values,
                                   rtol=1e-9, atol=1e-12, err_msg=axis)
        np.testing.assert_allclose(history.sigmas[index][row], estimate.sigmas,
                                   rtol=1e-9, err_msg=axis)
