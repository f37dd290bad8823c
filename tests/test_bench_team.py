"""``bench/team.py --quick --tls`` runs to the end and prints every heading and row (over
the station's TLS front: the field network's path, which the plain one is a part of).

Figures only, no timing assertions: a slow or busy machine must not fail the tests.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)

BENCH = Path(__file__).resolve().parents[1] / "bench" / "team.py"


@pytest.mark.slow
def test_quick_team_bench_runs_and_prints_its_figures():
    done = subprocess.run([sys.executable, str(BENCH), "--quick", "--tls"], capture_output=True,
                          text=True, timeout=400)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    for line in ("== the team against today", "https/wss through the station's TLS front",
                 "A: today", "D: the team",
                 "vehicles at 100 Hz (per UDP port)", "websocket viewers + browsers",
                 "browser (alpha's status strip, tick to paint, ms)", "p95 (goal <= 150)",
                 "REST GET /api/state (ms)", "p95 (goal <= 50)",
                 "operator: alpha's excitation off, then on", "excitation off",
                 "samples taken by the station / ticks sent", "1 alpha", "2 bravo",
                 "alpha's ticks per second", "station (gcs serve)",
                 "lost, every vehicle (goal 0)", "browser",
                 "viewers stayed, each: messages, kB/s", " 3/3, "):
        assert line in out, f"missing {line!r} in:\n{out}"
    assert "Traceback" not in done.stderr
