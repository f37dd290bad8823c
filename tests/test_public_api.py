"""The core's public API: explicit re-exports, each documented, and a core that does
no I/O (it imports nothing from the edges nor any transport library)."""

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

CORE = ("gcs.estimator", "gcs.controller")
EDGES = ("gcs.sim", "gcs.telemetry", "gcs.server", "gcs.ui", "gcs.cli")
FORBIDDEN = ("pymavlink", "fastapi", "uvicorn", "viser", "socket", "threading", "matplotlib")


@pytest.mark.parametrize("package", CORE)
def test_every_export_is_documented(package):
    module = importlib.import_module(package)
    exported = [n for n in vars(module) if not n.startswith("_") and n[0].isalpha()]
    public = [n for n in exported if not isinstance(getattr(module, n), type(module))]
    assert public, f"{package} exports nothing"
    for name in public:
        obj = getattr(module, name)
        if callable(obj):
            assert (obj.__doc__ or "").strip(), f"{package}.{name} has no docstring"


@pytest.mark.parametrize("package", CORE)
def test_core_imports_no_edge_and_no_io(package):
    folder = Path(importlib.import_module(package).__file__).parent
    for path in folder.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert not name.startswith(EDGES), f"{path.name} imports {name}"
                assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"


def test_the_log_readers_import_no_edge_and_pymavlink_only_when_reading():
    """``gcs.logs`` sits beside the core: it reads files, never the link, the vehicle or
    the station, and pymavlink (needed for .tlog and .bin) is imported on first use."""
    module = importlib.import_module("gcs.logs")
    for name in module.__dict__:
        obj = getattr(module, name)
        if not name.startswith("_") and callable(obj) and not isinstance(obj, type(module)):
            assert (obj.__doc__ or "").strip(), f"gcs.logs.{name} has no docstring"
    for path in Path(module.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert not name.startswith(EDGES), f"{path.name} imports {name}"
                assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"
    done = subprocess.run([sys.executable, "-c", "import sys, gcs.logs; "
                           "print('pymavlink' in sys.modules)"],
                          capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
