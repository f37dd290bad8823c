"""The flight-test card: cards are checked when read; ``gcs card run`` flies the
default card against ``gcs sim`` end to end (real processes, real UDP on loopback,
the real station); a card whose target cannot be met says so, with the reason,
instead of waiting forever."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from flying import FlyingVehicle, free_udp_port

from gcs.card.card import STEP_KINDS, load_card, loads_card
from gcs.estimator.model import plus_model

TOKEN = "card-operator-token-0123456789"
TERMS = tuple(plus_model().parameter_names)


def test_the_default_card_ships_and_reads():
    card = load_card(model_terms=TERMS)
    kinds = [s.kind for s in card.steps]
    assert kinds == ["preflight", "excitation", "converge", "push", "verify",
                     "excitation_off", "export"]
    converge = card.steps[2]
    assert converge.settings["terms"] == ["Br", "Cr", "Bp", "Cp"]
    assert "2σ ≤ 5 % of |value|" in converge.criterion()
    assert [s["needs_confirmation"] for s in card.describe()].count(True) == 1  # the push
    assert set(STEP_KINDS) >= set(kinds) | {"fault"}


@pytest.mark.parametrize("text, words", [
    ('[[step]]\nkind = "land"', "kind must be one of"),
    ('[[step]]\nkind = "converge"\ntarget = 3', "target must be a fraction"),
    ('[[step]]\nkind = "converge"\nterms = ["Xx"]', "not terms of the model"),
    ('[[step]]\nkind = "excitation"\naxes = ["up"]', "must name axes"),
    ('[[step]]\nkind = "excitation"\namplitude_us = "40"', "must be a number"),
    ('[[step]]\nkind = "fault"\nmotor = 7', "motor must be 1..4"),
    ('[[step]]\nkind = "push"\nconfirm = false', "unknown settings ['confirm']"),
    ('name = "x"', "at least one [[step]]"),
    ("[[step", "not valid TOML"),
])
def test_a_bad_card_is_refused_before_the_flight(text, words):
    with pytest.raises(ValueError, match=None) as refused:
        loads_card(text, "my.toml", TERMS)
    assert words in str(refused.value) and "my.toml" in str(refused.value)


def _card_run(port: int, folder: Path, *args: str, timeout_s: float = 240.0):
    env = {**os.environ, "GCS_OPERATOR_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    command = [sys.executable, "-m", "gcs.cli", "card", "run", *args, "--json",
               "--connect", f"udpin:127.0.0.1:{port}", "--rest-port", "0",
               "--record-dir", str(folder)]
    done = subprocess.run(command, capture_output=True, text=True, env=env,
                          timeout=timeout_s)
    assert TOKEN not in " ".join(command)  # the token is not in the process list
    return done


def test_the_forecast_follows_a_new_forgetting_factor():
    """The forecast's law takes the vehicle's FTR_LAMBDA; when it changes mid-flight the
    station estimates afresh, and so does the forecast, with the new window."""
    from types import SimpleNamespace

    from gcs.card.tracker import AccuracyTracker
    from gcs.telemetry.mirror import ExcitationReport

    listeners = []
    mirror = SimpleNamespace(excitation=None, subscribe=lambda f: listeners.append(f)
                             or (lambda: None))
    session = SimpleNamespace(model=plus_model(), mirror=mirror,
                              subscribe=lambda f: listeners.append(f) or (lambda: None))
    tracker = AccuracyTracker(session, ("Br",), 0.03)
    snapshot, excitation = listeners

    def snap(t, lam):
        return SimpleNamespace(vehicle_time_s=t, params={"FTR_LAMBDA": lam},
                               attitude_rad=None, station={})
    snapshot(snap(1.0, 0.999))
    excitation(ExcitationReport(on=True, t=2.0))
    assert tracker._predictor.forgetting == 0.999
    assert tracker._predictor.started("roll") == 2.0
    snapshot(snap(9.0, 0.995))
    assert tracker._predictor.forgetting == 0.995
    assert tracker._predictor.started("roll") == 9.0  # the new fit's start, not the old
    tracker.close()


def test_without_the_operator_token_the_card_does_not_fly(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("GCS_")}
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "card", "run", "--connect",
                           f"udpin:127.0.0.1:{free_udp_port()}", "--rest-port", "0",
                           "--record-dir", str(tmp_path)], capture_output=True, text=True,
                          env=env, timeout=60)
    assert done.returncode == 2
    assert "the card acts as the operator" in done.stderr


@pytest.mark.slow
def test_the_default_card_against_gcs_sim_end_to_end(tmp_path):
    port = free_udp_port()
    # twice real time: the card's converge and verify steps wait on the vehicle's data
    sim = subprocess.Popen([sys.executable, "-m", "gcs.cli", "sim", "--connect",
                            f"udpout:127.0.0.1:{port}", "--seed", "3", "--duration", "200",
                            "--speed", "2"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        done = _card_run(port, tmp_path / "sessions", "--yes")
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads(done.stdout)
    assert result["state"] == "passed" and result["passed"] is True
    steps = {s["kind"]: s for s in result["steps"]}
    assert all(s["state"] == "passed" for s in result["steps"]), [
        (s["name"], s["state"], s["message"]) for s in result["steps"]]
    # the converge step: every term's bound under the target, with the forecast shown
    converge = steps["converge"]["figures"]
    assert all(b is not None and b <= 0.05 for b in converge["two_sigma_rel"].values())
    assert set(converge["forecast"]) == {"Br", "Cr", "Bp", "Cp"}
    # the push is verified: read back equal, row by row
    readback = steps["push"]["figures"]["readback"]
    assert {r["name"] for r in readback} >= {"NDI_BR", "NDI_CR", "NDI_BP", "NDI_CP"}
    assert all(r["match"] for r in readback)
    # the post-push tracking error and residual, before and after over the same window
    verify = steps["verify"]["figures"]
    for window in ("before", "after"):
        assert verify[window]["samples"] >= 50
        assert set(verify[window]["rate_rms_deg_s"]) == {"roll", "pitch"}
        assert set(verify[window]["residual_rad_s2"]) == {"roll", "pitch"}
    assert "tracking error roll" in steps["verify"]["message"]
    # the report in the archive shows the card, each step with its outcome
    archive = Path(steps["export"]["figures"]["archive"])
    with zipfile.ZipFile(archive) as z:
        report = z.read("report.html").decode()
        markdown = z.read("report.md").decode()
        events = z.read("events.jsonl").decode()
    assert "<h2>Test card</h2>" in report
    assert "Roll and pitch identification (default card): PASSED" in report
    for step in result["steps"]:
        assert step["name"] in report
    assert "5. Verify after the push: PASSED" in markdown
    assert '"card"' in events and '"who": "card (cli)"' in events  # actions on record


@pytest.mark.slow
def test_a_target_that_cannot_be_met_says_so_within_ten_seconds(tmp_path):
    card = tmp_path / "tight.toml"
    card.write_text("""
name = "Too tight for this window"
[[step]]
kind = "preflight"
failure_injection = false
[[step]]
kind = "excitation"
amplitude_us = 40
axes = ["roll", "pitch"]
[[step]]
kind = "converge"
terms = ["Br", "Cr", "Bp", "Cp"]
target = 0.001
timeout_s = 120
[[step]]
kind = "excitation_off"
""")
    params = {"EXC_ENABLE": 0, "FTR_LAMBDA": 0.995, "SYS_FAILURE_EN": 0}
    with FlyingVehicle(speed=1.0, seed=2, max_wall_s=120, params=params) as fv:
        done = _card_run(fv.port, tmp_path / "sessions", str(card), "--yes")
    assert done.returncode == 1, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads(done.stdout)
    assert result["state"] == "failed"
    converge = next(s for s in result["steps"] if s["kind"] == "converge")
    assert converge["state"] == "failed"
    message = converge["message"]
    assert "cannot be reached" in message and "λ = 0.995" in message, message
    assert "best 2σ is ~" in message and "would reach it" in message, message
    # said within 10 s of the converge step's start (the step's own clock), not after
    # its 120 s timeout
    assert converge["figures"]["gave_up_after_s"] <= 10.0, converge
    assert converge["duration_s"] <= 10.5
    assert set(converge["figures"]["unreachable"]) == {"Br", "Cr", "Bp", "Cp"}
    off = next(s for s in result["steps"] if s["kind"] == "excitation_off")
    assert off["state"] == "not run"


def _rest(base: str, path: str, token: str | None = None, body: dict | None = None):
    import urllib.error
    import urllib.request

    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    request = urllib.request.Request(base + path, headers=headers, method="POST" if
                                     body is not None else "GET",
                                     data=None if body is None else json.dumps(body).encode())
    try:
        with urllib.request.urlopen(request, timeout=10) as reply:
            return reply.status, json.loads(reply.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


@pytest.mark.slow
def test_the_countdown_and_the_card_over_rest(tmp_path):
    """The live forecast per term on ``/api/card/prediction``; the card's routes need
    the operator token; start, confirm with nothing pending (409), abort."""
    from flying import wait_for

    from gcs.server.station import Station
    from gcs.settings import Settings

    params = {"EXC_ENABLE": 0, "SYS_FAILURE_EN": 0}
    # twice real time: the forecast waits on the vehicle's data
    with FlyingVehicle(speed=2.0, seed=5, max_wall_s=90, params=params) as fv:
        settings = Settings(connect=fv.station_connection, rest_port=0,
                            record_dir=str(tmp_path), operator_token=TOKEN)
        with Station(settings, dashboard=False) as station:
            base = station.urls()["rest"].removesuffix("/api/state")
            status, body = _rest(base, "/api/card/prediction")
            assert status == 200 and {t["term"] for t in body["terms"]} == {
                "Br", "Cr", "Bp", "Cp"}
            assert _rest(base, "/api/card/start", body={})[0] == 401  # no token
            assert _rest(base, "/api/card/start", "not-the-token-at-all", {})[0] == 403
            status, body = _rest(base, "/api/card/start", TOKEN, {})
            assert status == 200 and body["run"]["state"] == "running", body

            def counting_down() -> bool:
                terms = _rest(base, "/api/card/prediction")[1]["terms"]
                return any(t["state"] in ("predicted", "reached", "marginal")
                           for t in terms)
            wait_for(counting_down, 45.0, "a forecast per term")
            terms = _rest(base, "/api/card/prediction")[1]["terms"]
            for t in terms:
                assert t["text"].startswith(f"{t['term']}: 2σ")
                if t["state"] == "predicted":
                    assert re.search(r"→ 5 % in ~[\d.]+ s", t["text"]), t["text"]
                    assert t["seconds_left"] >= 0 and t["data_s"] >= 3.0
            card = _rest(base, "/api/card")[1]
            assert card["run"]["current_step"]["kind"] in ("converge", "push")
            assert _rest(base, "/api/card/abort", TOKEN, {})[0] == 200
            wait_for(lambda: _rest(base, "/api/card")[1]["run"]["state"] == "aborted", 20.0,
                     "the aborted card")
            assert _rest(base, "/api/card/confirm", TOKEN, {})[0] == 409


@pytest.mark.slow
def test_the_fault_step_cuts_detects_clears_and_names_the_recovery(tmp_path):
    card = tmp_path / "fault.toml"
    card.write_text("""
name = "Fault test"
[[step]]
kind = "preflight"
failure_injection = true
[[step]]
kind = "excitation"
[[step]]
kind = "converge"
terms = ["Br", "Cr"]
target = 0.08
[[step]]
kind = "fault"
motor = 2
[[step]]
kind = "excitation_off"
""")
    params = {"EXC_ENABLE": 0, "SYS_FAILURE_EN": 1}
    with FlyingVehicle(speed=1.0, seed=1, max_wall_s=150, params=params) as fv:
        done = _card_run(fv.port, tmp_path / "sessions", str(card), "--yes")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads(done.stdout)
    fault = next(s for s in result["steps"] if s["kind"] == "fault")
    assert fault["state"] == "passed", fault
    figures = fault["figures"]
    assert figures["motor"] == 2 and figures["cleared"] is True
    assert 0 < figures["detection_s"] <= 3.0
    assert figures["losses"] and all(e["motor"] == 2 for e in figures["losses"])
    assert figures["recoveries"] and all(e["motor"] == 2 for e in figures["recoveries"])


def test_forecast_words_agree_with_the_readout():
    """Issue 20, finding 7: "2σ 1.1 % → 5 %: forecast after 3 s" when 1.1 % was already
    under 5 %; "2σ 9.8 %" beside a readout of ±∞; "2σ ? → 5 %"."""
    from gcs.card.tracker import forecast_text
    from gcs.estimator.accuracy import TermPrediction

    under = TermPrediction("Br", "roll", "waiting", 0.011, 0.05, reason="forecast after 3 s")
    assert forecast_text(under) == ("Br: 2σ 1.1 % ≤ 5 %: under the target now; forecast "
                                    "after 3 s")
    unknown = TermPrediction("Br", "roll", "waiting", None, 0.05, reason="warming up")
    assert forecast_text(unknown) == "Br: 2σ not known yet (warming up); target 5 %"
    stale = TermPrediction("Br", "roll", "predicted", 0.098, 0.05, seconds_left=12.0)
    assert "9.8 %" not in forecast_text(stale, None)  # the readout says ±∞ now
    assert forecast_text(stale, None).startswith("Br: 2σ not known now")
    assert forecast_text(stale, 0.098) == stale.describe() == "Br: 2σ 9.8 % → 5 % in ~12 s"
