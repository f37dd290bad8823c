"""``bench/readers.py --quick`` runs to the end and prints a figure per reader, and
``reader_figures`` gives them to another bench.

Figures only, no timing assertions: a slow or busy machine must not fail the tests.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "readers.py"


def test_quick_reader_bench_prints_every_format():
    done = subprocess.run([sys.executable, str(BENCH), "--quick"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    for name in (".tlog", ".bin", ".csv"):
        line = next((ln for ln in done.stdout.splitlines() if ln.strip().startswith(name)),
                    None)
        assert line is not None, f"no {name} figure in:\n{done.stdout}"
        assert "records/s" in line and "pymavlink" in line


def test_reader_figures_for_another_bench():
    sys.path.insert(0, str(BENCH.parent))
    try:
        import readers
    finally:
        sys.path.remove(str(BENCH.parent))
    figures = readers.reader_figures(quick=True)
    assert [f["format"] for f in figures] == ["tlog", "bin", "csv"]
    for f in figures:
        assert f["records"] > 0 and f["samples"] == 2000 and f["records_per_s"] > 0
        assert f["ratio"] == f["records_per_s"] / f["pymavlink_records_per_s"]
