"""``gcs demo``, ``gcs serve`` and ``gcs settings`` end to end: the real station (link,
session, uvicorn REST API) on loopback, driven over HTTP while it runs."""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.cli import main

TOKEN = "demo-operator-token-0123456789"


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=3) as response:
        return json.loads(response.read())


def _post(url: str, body: dict, token: str | None) -> tuple[int, dict]:
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers,
                                     method="POST")
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


def _run_in_thread(argv: list[str]) -> tuple[threading.Thread, list[int]]:
    code: list[int] = []
    thread = threading.Thread(target=lambda: code.append(main(argv)), daemon=True)
    thread.start()
    return thread, code


def _state_up(base: str) -> bool:
    try:
        state = _get(base + "/api/state")
    except (urllib.error.URLError, ConnectionError, TimeoutError):
        return False
    return state["link"]["connected"] and state["samples"] > 0


def test_demo_flies_the_vehicle_and_serves_the_station(tmp_path, capsys):
    rest = _free_tcp_port()
    argv = ["demo", "--no-dashboard", "--duration", "6", "--rest-port", str(rest),
            "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--record-dir",
            str(tmp_path), "--operator-token", TOKEN]
    thread, code = _run_in_thread(argv)
    base = f"http://127.0.0.1:{rest}"
    wait_for(lambda: _state_up(base), 8.0, "the station's state with the link up")
    assert _post(base + "/api/excitation", {"on": True}, None)[0] == 401
    status, body = _post(base + "/api/excitation", {"on": True}, TOKEN)
    assert status == 200 and body["ok"], body
    status, body = _post(base + "/api/fault", {"motor": 2, "confirm": False}, TOKEN)
    assert status == 428, body
    # The demo's own card: its pre-flight expects the fault injection the demo allows
    # (issue 20: the default card's demanded it refused, so a first card could not pass).
    card = _get(base + "/api/card")["default_card"]
    assert card["name"].startswith("Demo") and any(s["kind"] == "fault" for s in card["steps"])
    thread.join(timeout=15.0)
    assert not thread.is_alive() and code == [0]
    captured = capsys.readouterr()
    out = captured.out
    assert "REST API   http://127.0.0.1:" in out
    assert "operator token: given on the command line" in out  # not "from the settings"
    assert TOKEN not in out
    assert "gcs demo: warning: --operator-token on the command line is visible" in captured.err
    assert TOKEN not in captured.err
    (session_dir,) = [p for p in Path(tmp_path).iterdir() if p.is_dir()]
    names = {p.name for p in session_dir.iterdir()}
    assert {"telemetry.tlog", "events.jsonl", "params_before.json",
            "params_after.json"} <= names
    events = [json.loads(line) for line in (session_dir / "events.jsonl").read_text().splitlines()]
    assert any(e.get("operator", {}).get("action") == "excitation" for e in events)


def test_the_station_leaves_its_start_up_heap_out_of_the_collectors_scans():
    """``gcs serve`` and ``gcs demo`` freeze what start-up made (``gc.freeze``) once the
    station runs: the objects a full collection still scans fall from the whole start-up
    heap (about 245,000) to what the run adds. In a thread (a station inside a test),
    the collector is left alone."""
    import subprocess
    import sys

    probe = """
import gc, threading
from gcs.cli import _freeze_startup_heap
import gcs.server.station, gcs.ui.dashboard  # what gcs serve imports to start
before = len(gc.get_objects())
t = threading.Thread(target=_freeze_startup_heap); t.start(); t.join()
in_thread = gc.get_freeze_count()
_freeze_startup_heap()
print(before, in_thread, gc.get_freeze_count(), len(gc.get_objects()))
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    before, in_thread, frozen, scanned = map(int, out)
    assert in_thread == 0  # not from a thread
    assert before > 50_000 and frozen > 0.9 * before and scanned < 0.02 * before, out


def test_serve_attaches_to_a_vehicle_and_prints_a_fresh_token(tmp_path, capsys):
    rest = _free_tcp_port()
    with FlyingVehicle(speed=1.0) as flying:
        argv = ["serve", "--no-dashboard", "--duration", "3", "--rest-port", str(rest),
                "--connect", flying.station_connection, "--record-dir", str(tmp_path)]
        thread, code = _run_in_thread(argv)
        wait_for(lambda: _state_up(f"http://127.0.0.1:{rest}"), 6.0, "the station's state")
        thread.join(timeout=10.0)
    assert code == [0]
    out = capsys.readouterr().out
    assert "operator token (this run only): " in out


def test_serve_takes_the_token_from_a_file(tmp_path, capsys):
    """``--operator-token-file``: the file's token unlocks the actions; a file only its
    owner can read draws no warning, and the token is printed nowhere."""
    token_file = tmp_path / "operator.token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)
    rest = _free_tcp_port()
    argv = ["serve", "--no-dashboard", "--duration", "3", "--rest-port", str(rest),
            "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--record-dir",
            str(tmp_path / "sessions"), "--operator-token-file", str(token_file)]
    thread, code = _run_in_thread(argv)
    base = f"http://127.0.0.1:{rest}"

    def up() -> bool:
        try:
            return "status" in _get(base + "/api/health")  # up, with no vehicle yet
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            return False

    wait_for(up, 8.0, "the station's REST API")
    acknowledge = base + "/api/events/0/acknowledge"
    assert _post(acknowledge, {}, None)[0] == 401
    assert _post(acknowledge, {}, TOKEN)[0] == 409  # past the token: no such event
    thread.join(timeout=10.0)
    assert code == [0]
    captured = capsys.readouterr()
    assert "operator token: read from the file given on the command line" in captured.out
    assert "warning" not in captured.err and TOKEN not in captured.out + captured.err


@pytest.mark.parametrize("argv, message", [
    (["demo", "--connect", "udpout:10.0.0.1:14550"], "must be udpin:127.0.0.1:PORT"),
    (["serve", "--rest-port", "99999"], "port number"),
    (["serve", "--operator-token", "short"], "at least 16"),
    (["serve", "--operator-token-file", "/nonexistent/token"], "cannot read it"),
    (["serve", "--duration", "-1", "--no-dashboard"], "--duration must be positive"),
])
def test_bad_station_arguments_exit_2_with_one_line(capsys, argv, message, tmp_path):
    assert main([*argv, "--record-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_settings_command_shows_values_and_a_file(capsys):
    assert main(["settings", "--rest-port", "8123"]) == 0
    out = capsys.readouterr().out
    assert "rest_port" in out and "8123" in out and "[command line]" in out
    assert main(["settings", "--toml"]) == 0
    assert 'connect = "udpin:127.0.0.1:14550"' in capsys.readouterr().out
