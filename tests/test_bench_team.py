"""``bench/team.py --quick`` runs to the end and prints every heading and row.

Figures only, no timing assertions: a slow or busy machine must not fail the tests.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "team.py"


@pytest.mark.slow
def test_quick_team_bench_runs_and_prints_its_figures():
    # two REST pollers at 10 Hz (the bench's ten at 20 Hz load a shared machine for
    # figures this test does not judge): every figure's code still runs
    done = subprocess.run([sys.executable, str(BENCH), "--quick", "--pollers", "2", "--rate",
                           "10"], capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    for line in ("== the team against today", "A: today", "B: the team",
                 "vehicles at 100 Hz (per UDP port)", "websocket viewers + browsers",
                 "browser (alpha's status strip, tick to paint, ms)", "p95 (goal <= 150)",
                 "REST GET /api/state (ms)", "p95 (goal <= 50)",
                 "operator: alpha's excitation off, then on", "excitation off",
                 "samples taken by the station / ticks sent", "1 alpha", "2 bravo",
                 "alpha's ticks per second", "CPU of one core (gcs serve)", "3/3 stayed"):
        assert line in out, f"missing {line!r} in:\n{out}"
    assert "Traceback" not in done.stderr
