"""The layers of docs/architecture.md §2, checked on the source: the core (estimator,
controller) imports only numpy, scipy, numba (its compiled inner loops) and the
standard library, no I/O; the MAVLink contract
imports only pymavlink and the core; the station (telemetry, server, ui) never
imports the simulated vehicle."""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "gcs"
STDLIB = set(sys.stdlib_module_names) | {"__future__"}
IO = {"socket", "threading", "subprocess", "asyncio", "select", "selectors", "http",
      "urllib", "multiprocessing", "logging"}
"""Standard modules the core never needs: it is numbers in, numbers out."""


def _imports(package: str) -> list[tuple[str, str]]:
    """(file, imported module) for every import in ``gcs/<package>/``."""
    found = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found += [(path.name, a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                found.append((path.name, node.module))
    return found


def _top(module: str) -> str:
    return module.split(".")[0]


@pytest.mark.parametrize("package", ["estimator", "controller"])
def test_the_core_imports_only_numpy_scipy_and_itself(package):
    allowed = (STDLIB - IO) | {"numpy", "scipy", "numba"}  # numba: compiled inner loops
    core = ("gcs.estimator", "gcs.controller")
    bad = [(f, m) for f, m in _imports(package)
           if not (_top(m) in allowed or m.startswith(core))]
    assert not bad, f"the core must not import {bad}"


def test_the_contract_imports_only_pymavlink_and_the_core():
    allowed = STDLIB | {"numpy", "pymavlink"}
    ours = ("gcs.contract", "gcs.estimator", "gcs.controller")
    bad = [(f, m) for f, m in _imports("contract")
           if not (_top(m) in allowed or m.startswith(ours))]
    assert not bad, f"the contract must not import {bad}"


@pytest.mark.parametrize("package", ["telemetry", "server", "ui", "logs", "card", "campaign"])
def test_the_station_never_imports_the_vehicle(package):
    if not (ROOT / package).is_dir():
        pytest.skip(f"gcs/{package} does not exist")
    bad = [(f, m) for f, m in _imports(package) if m.startswith("gcs.sim")]
    assert not bad, f"the station must not import the simulated vehicle: {bad}"


def test_the_checks_see_imports():
    """The scan itself works: the contract does import pymavlink through its dialect."""
    assert any(m.startswith("pymavlink") for _, m in _imports("contract"))
    assert any(m.startswith("gcs.contract") for _, m in _imports("telemetry"))


def test_the_log_readers_read_files_only():
    """``gcs.logs`` sits beside the core: it reads files, never the link, the vehicle or
    the station; pymavlink (for .tlog and .bin), pyarrow (for large CSVs) and pyulog
    (for .ulg) are imported on first use, so importing the readers stays cheap."""
    import subprocess

    allowed = (STDLIB - IO) | {"numpy", "pymavlink", "pyarrow", "pyulog"}
    ours = ("gcs.logs", "gcs.estimator", "gcs.controller", "gcs.contract")
    bad = [(f, m) for f, m in _imports("logs") if not (_top(m) in allowed or m.startswith(ours))]
    assert not bad, f"the log readers must not import {bad}"
    done = subprocess.run([sys.executable, "-c", "import sys, gcs.logs; "
                           "print('pymavlink' in sys.modules, 'pyarrow' in sys.modules, "
                           "'pyulog' in sys.modules)"],
                          capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["False", "False", "False"]
