"""``bench/rest_load.py --quick`` runs to the end and prints every figure.

Figures only, no timing assertions: a slow or busy machine must not fail the tests.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "rest_load.py"


@pytest.mark.slow
def test_quick_rest_load_bench_runs_and_prints_its_figures():
    # three pollers at 10 Hz (the bench's ten at 20 Hz load a shared machine for figures
    # this test does not judge): every figure's code still runs
    done = subprocess.run([sys.executable, str(BENCH), "--quick", "--pollers", "3", "--rate",
                           "10"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    for line in ("== /api/state under load", "latency      p50", "served", "samples",
                 "== /api/state while the vehicle's parameters arrive",
                 "parameters   EXC_PERIOD = 60",
                 "arrival      p50", "multisines built by the station: "):
        assert line in out, f"missing {line!r} in:\n{out}"
    assert "Traceback" not in done.stderr
