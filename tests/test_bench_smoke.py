"""``bench/estimator.py --quick``, ``bench/dashboard.py --quick`` and the others' quick
runs run to the end and print every section.

Figures only, no timing assertions: a slow or busy machine must not fail the tests.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)

BENCH = Path(__file__).resolve().parents[1] / "bench" / "estimator.py"
HEADINGS = (
    "== machine ==",
    "== data ==",
    "== FTR batch",
    "== FTR per sample",
    "== RLS",
    "== accuracy",
    "== state size",
)


def test_quick_bench_runs_and_prints_its_headings():
    done = subprocess.run(
        [sys.executable, str(BENCH), "--quick"],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    for heading in HEADINGS:
        assert heading in done.stdout, f"missing {heading!r} in:\n{done.stdout}"
    assert "samples/s" in done.stdout and "numpy" in done.stdout
    assert "Traceback" not in done.stderr


def test_quick_dashboard_bench_measures_in_the_browser():
    """``bench/dashboard.py --quick``: 5 s in Chromium with software WebGL, figures only."""
    bench = BENCH.parent / "dashboard.py"
    done = subprocess.run([sys.executable, str(bench), "--quick"], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    for words in ("browser-visible updates:", "vehicle tick -> browser-visible update",
                  "SwiftShader", "dashboard errors 0"):
        assert words in done.stdout, f"missing {words!r} in:\n{done.stdout}"
    assert "Traceback" not in done.stderr


def test_the_fuzz_bench_runs_and_the_station_survives():
    done = subprocess.run(
        [sys.executable, str(BENCH.parent / "fuzz.py"), "--quick"],
        capture_output=True, text=True, timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "station survived      yes" in done.stdout, done.stdout
    assert "estimates usable" in done.stdout


def test_the_sample_path_bench_times_every_piece():
    done = subprocess.run(
        [sys.executable, str(BENCH.parent / "sample_path.py"), "--quick"],
        capture_output=True, text=True, timeout=120,
    )
    assert done.returncode == 0, done.stderr
    for piece in ("ExcitationReference.at", "ExcitationMonitor.add",
                  "ChangeDetectingEstimator.update", "StationSession._on_sample"):
        assert f"{piece}" in done.stdout, f"missing {piece!r} in:\n{done.stdout}"
    assert done.stdout.count("us a sample") == 4
    assert "Traceback" not in done.stderr
