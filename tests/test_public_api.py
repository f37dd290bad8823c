"""The core's public API: explicit re-exports, each documented (what the core may
import is checked in tests/test_layering.py)."""

import importlib

import pytest

CORE = ("gcs.estimator", "gcs.controller")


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
