"""A recording survives the way stations really end: SIGTERM stops cleanly (the
parameters after, a closing event, a stopped line) within 2 s; SIGKILL loses at most
about a second of each file; ``gcs export`` makes the archive of a killed session."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import zipfile
from pathlib import Path

import numpy as np
import pytest
from flying import free_udp_port, wait_for

from gcs.logs import read_tlog
from gcs.server.report import read_estimates

TOKEN = "crash-test-operator-token-0123456789"


def _free_tcp_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _demo(record_dir: Path, rest_port: int = 0) -> subprocess.Popen:
    port = free_udp_port()
    token_file = record_dir / "token"
    token_file.write_text(TOKEN)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "demo", "--no-dashboard", "--rest-port",
         str(rest_port), "--operator-token-file", str(token_file),
         "--connect", f"udpin:127.0.0.1:{port}", "--record-dir", str(record_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _excitation_on(rest_port: int) -> bool:
    """The operator switches the excitation on (the demo flies without it, and an
    unexcited flight gives nothing to trust)."""
    request = urllib.request.Request(
        f"http://127.0.0.1:{rest_port}/api/excitation", data=b'{"on": true}', method="POST",
        headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=10.0) as answer:
            return answer.status == 200
    except OSError:
        return False  # not serving yet, or the vehicle did not confirm: ask again


def _session_folder(record_dir: Path) -> Path:
    wait_for(lambda: any(record_dir.glob("*/estimates.csv")), 30.0, "a recording")
    return next(record_dir.glob("*/estimates.csv")).parent


def _last_tlog_stamp(folder: Path) -> float:
    from gcs.logs import tlog_packets

    packets, _ = tlog_packets(folder / "telemetry.tlog")
    return packets[-1][0]


def _a_trusted_term(folder: Path) -> bool:
    """estimates.csv holds a term the station trusted (what the archive's
    figure draws; until then the figure is honestly left out)."""
    columns = read_estimates(folder)
    return any(name.startswith("station.") and not name.endswith(".sd")
               and np.isfinite(values).any() for name, values in columns.items())


def test_sigterm_stops_cleanly_within_2_s(tmp_path):
    demo = _demo(tmp_path)
    try:
        folder = _session_folder(tmp_path)
        wait_for(lambda: (folder / "params_before.json").is_file(), 20.0, "parameters")
        time.sleep(2.0)
        start = time.monotonic()
        demo.send_signal(signal.SIGTERM)
        out, _ = demo.communicate(timeout=10.0)
        stopped_s = time.monotonic() - start
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 0, out
    assert stopped_s < 2.0, f"stopped in {stopped_s:.2f} s"
    assert "stopped (terminated (SIGTERM))" in out
    assert json.loads((folder / "params_after.json").read_text())["EXC_PERIOD"] == 10.0
    last = json.loads((folder / "events.jsonl").read_text().splitlines()[-1])
    assert last["session"]["state"] == "stopped"
    assert last["session"]["reason"] == "terminated (SIGTERM)"


def test_sigkill_loses_at_most_a_second_and_the_session_exports(tmp_path):
    rest_port = _free_tcp_port()
    demo = _demo(tmp_path, rest_port)
    try:
        folder = _session_folder(tmp_path)
        wait_for(lambda: (folder / "params_before.json").is_file(), 20.0, "parameters")
        wait_for(lambda: _excitation_on(rest_port), 30.0, "the excitation on")
        wait_for(lambda: _a_trusted_term(folder), 60.0, "a trusted estimate")
        time.sleep(2.0)
        killed_at = time.time()
        demo.send_signal(signal.SIGKILL)
        demo.communicate(timeout=10.0)
    finally:
        if demo.poll() is None:
            demo.kill()
    tlog_lost_s = killed_at - _last_tlog_stamp(folder)
    assert tlog_lost_s <= 1.0, f"the tlog lost {tlog_lost_s:.2f} s"
    log = read_tlog(folder / "telemetry.tlog")
    estimates = read_estimates(folder)
    estimates_lost_s = log.t[-1] - estimates["t"][-1]
    assert estimates_lost_s <= 1.0, f"estimates.csv lost {estimates_lost_s:.2f} s"
    events = (folder / "events.jsonl").read_text().splitlines()
    assert json.loads(events[0])["session"]["state"] == "started"
    assert not (folder / "params_after.json").exists()  # it died: nobody wrote them
    out = tmp_path / "killed.zip"
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "export", str(folder), "--out",
                           str(out)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    with zipfile.ZipFile(out) as archive:
        names = set(archive.namelist())
        report = archive.read("report.md").decode()
    assert {"telemetry.tlog", "estimates.csv", "events.jsonl", "params_before.json",
            "settings.json", "report.md", "estimates.png"} <= names
    assert "## Final estimates" in report


@pytest.mark.parametrize("where", ["missing", "empty"])
def test_export_refuses_what_is_not_a_session(tmp_path, where, capsys):
    from gcs import cli

    folder = tmp_path / "x"
    if where == "empty":
        folder.mkdir()
    assert cli.main(["export", str(folder)]) == 2
    assert capsys.readouterr().err.startswith("gcs export: error:")
