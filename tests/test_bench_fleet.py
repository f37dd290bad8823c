"""``bench/fleet.py --quick`` runs to the end: 12 simulated flights through ``gcs fleet``
on a local cluster, the serial loop, the command; the degraded vehicles flagged.

Figures only, no timing assertions: a slow or busy machine must not fail the tests.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import gcs

BENCH = Path(__file__).resolve().parents[1] / "bench" / "fleet.py"


@pytest.mark.slow
def test_quick_fleet_bench_flags_the_degraded_vehicles_only():
    done = subprocess.run([sys.executable, str(BENCH), "--quick"], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    for heading in ("== gcs fleet:", "serial loop", "Dask, 2 workers (warm)",
                    "gcs fleet, whole command", "== summary ==", "== degraded motors"):
        assert heading in out, f"missing {heading!r} in:\n{out}"
    assert "flagged v01, v03; degraded v01, v03: all flagged and no other" in out
    assert "the command's summary the same: True" in out
    # No traceback through our code. Dask's own may appear: a worker's heartbeat that
    # meets the scheduler already closed, on a loaded machine, is logged with its stack.
    ours = [str(Path(gcs.__file__).parent), str(BENCH.parent)]
    frames = re.findall(r'File "([^"]+)"', done.stderr)
    assert not [f for f in frames if any(f.startswith(root) for root in ours)], done.stderr
