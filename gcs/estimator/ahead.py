"""The record-level kernels compiled ahead of time, so a new process need not start numba.

Why. A fresh ``gcs estimate`` spent about 0.8 s in numba before its first sample was
estimated: 0.2-0.3 s importing numba, then ~0.5 s building its target context to load
the cached code (every lowering registry imported, scipy.linalg among them for the
BLAS check), against a one-second budget for a flight-hour. The kernels a whole record
runs through (``EXPORTED``: ``ftr_batch``'s pipeline, the front end over a record, the
identification's block transforms; each with everything it inlines, unchanged) are
therefore also compiled at install into a small extension module with numba's
``pycc``: importing it takes milliseconds and needs neither numba nor LLVM at run time.
It is built for the host CPU, so its numbers equal the just-in-time kernels' bit for
bit. ``record_kernels()`` is the one place that chooses between the two.

Safety. The module's name carries a fingerprint of everything its code depends on:
the source of ``kernels.py``, this recipe, numpy's version, the interpreter and the
CPU's instruction-set flags. A module whose fingerprint does not match is never
loaded (``load`` returns None and the caller uses the just-in-time kernel), so an
edited kernel or a venv moved to another CPU cannot run stale or illegal code. The
compiled wrapper does not check its arguments (a wrong dtype crashes the process), so
``load`` wraps it in a check of every argument's dtype, rank and layout against the
exported signature.

Where. Beside numba's own cache (``CACHE_DIR``): a build artefact of the install
(``make`` runs ``gcs.estimator.ftr.compile_kernels``, which calls ``build``), never
committed. Building needs a C compiler; without one (a slim container image) the
install goes on and ``gcs estimate`` uses the just-in-time kernel, about 0.8 s slower
to start.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import platform
import sys
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np

HERE = Path(__file__).resolve().parent
KERNELS_SOURCE = HERE / "kernels.py"
CACHE_DIR = (Path(os.environ["NUMBA_CACHE_DIR"]) / "gcs-ahead" if os.environ.get("NUMBA_CACHE_DIR")
             else HERE / "__pycache__")
"""Beside numba's own cache: where it is told to write (an install it cannot write to,
as in deploy/Containerfile), else beside the source."""
EXPORTED = ("batch_run", "front_run", "block_transforms")
"""The functions exported: ``ftr_batch``'s whole pipeline, the front end over a record
(``preprocess.preprocess_record``), the identification's block transforms."""
MODULE_PREFIX = "gcs_record_kernels_"

_DTYPES = {"float64": np.dtype(np.float64), "int64": np.dtype(np.int64),
           "complex128": np.dtype(np.complex128), "bool": np.dtype(np.bool_)}
_SCALARS = {"int64": (int, np.integer), "float64": (int, float, np.integer, np.floating),
            "bool": (bool, np.bool_)}


def _cpu_flags() -> str:
    """The instruction-set flags of this CPU (Linux), part of the fingerprint: the
    module is built for the host CPU."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("flags"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def fingerprint() -> str:
    """What the compiled module depends on, hashed (16 hex digits)."""
    digest = hashlib.sha256()
    digest.update(KERNELS_SOURCE.read_bytes())
    digest.update(Path(__file__).read_bytes())
    for part in (np.__version__, sys.version, platform.machine(), _cpu_flags()):
        digest.update(b"\0" + part.encode())
    return digest.hexdigest()[:16]


def module_name() -> str:
    return f"{MODULE_PREFIX}{fingerprint()}"


def _paths(name: str) -> tuple[Path, Path]:
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return CACHE_DIR / f"{name}{suffix}", CACHE_DIR / f"{name}.json"


def _layout_constants(kernels) -> dict:
    """The kernels' slot and status constants the Python side indexes with, so the
    compiled module and its caller cannot disagree about them."""
    out = {}
    for key, value in vars(kernels).items():
        if not key.isupper():
            continue
        if isinstance(value, bool | int | float | str):
            out[key] = value
        elif isinstance(value, tuple) and all(isinstance(v, str) for v in value):
            out[key] = list(value)
    return out


def _signature(function):
    """The just-in-time kernel's signature to export: the read-only one where the first
    argument was seen read-only (the log readers' arrays; a writable array passes for a
    read-only one, not the other way round), else the one seen."""
    signatures = function.nopython_signatures
    return next((s for s in signatures if getattr(s.args[0], "mutable", True) is False),
                signatures[0])


def build(quiet: bool = True) -> Path | None:
    """Compile ``EXPORTED`` into this fingerprint's module (about 20 s), unless it is
    there already; returns its path, or None if it could not be built (no C compiler, a
    read-only install: the reason is warned)."""
    name = module_name()
    so_path, layout_path = _paths(name)
    if so_path.exists() and layout_path.exists():
        return so_path
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pycc's own pending-deprecation notice
            import numba.pycc.compiler as pycc_compiler
            from numba.pycc import CC
        from gcs.estimator import ftr, kernels

        with record_kernel("jit"):
            ftr._exercise_batch()
        signatures = {function: _signature(getattr(kernels, function))
                      for function in EXPORTED}

        class _Flags(pycc_compiler.Flags):
            """The just-in-time kernel's options (``kernels._JIT``): IEEE results instead
            of exceptions, and the GIL released, so segments of a log run on threads."""

            def __init__(self, *args, **kwargs):
                super().__init__(*args, **kwargs)
                self.error_model = "numpy"
                self.release_gil = True

        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=CACHE_DIR, prefix=".aot-") as tmp:
            original = pycc_compiler.Flags
            pycc_compiler.Flags = _Flags
            try:
                cc = CC(name)
                cc.output_dir = tmp
                cc.target_cpu = "host"
                cc.verbose = not quiet
                for function, signature in signatures.items():
                    cc.export(function, signature)(getattr(kernels, function).py_func)
                cc.compile()
            finally:
                pycc_compiler.Flags = original
            built = Path(tmp) / so_path.name
            layout = {
                "constants": _layout_constants(kernels),
                "arguments": {function: [_argument_spec(a) for a in signature.args]
                              for function, signature in signatures.items()},
            }
            (Path(tmp) / layout_path.name).write_text(json.dumps(layout))
            # layout first, module last: a module present always has its layout
            os.replace(Path(tmp) / layout_path.name, layout_path)
            os.replace(built, so_path)
    except Exception as exc:  # noqa: BLE001 - any failure leaves the just-in-time kernel
        warnings.warn(f"the record kernels were not compiled ahead of time ({exc}); "
                      f"gcs estimate uses the just-in-time ones", stacklevel=2)
        return None
    _remove_stale(name)
    return so_path


def _argument_spec(arg) -> list:
    """[dtype, rank, written] of an array argument, ["int64", 0, false] of an integer."""
    ndim = getattr(arg, "ndim", 0)
    dtype = str(arg.dtype) if ndim else str(arg)
    return [dtype, ndim, bool(getattr(arg, "mutable", False))]


def _remove_stale(keep: str) -> None:
    stale = [*CACHE_DIR.glob(f"{MODULE_PREFIX}*"), *CACHE_DIR.glob("ftr_batch_*")]
    for path in stale:  # ftr_batch_*: the earlier name, of batch_run alone
        if not path.name.startswith(keep):
            path.unlink(missing_ok=True)


_loaded: dict[str, SimpleNamespace] = {}
"""The namespaces made, by module name: an extension module is initialized once."""


def _checked(name: str, compiled, specs: list):
    """``compiled`` behind a check of every argument against its exported signature: the
    compiled wrapper trusts them (a wrong dtype would crash the process)."""

    def call(*args):
        if len(args) != len(specs):
            raise TypeError(f"{name} takes {len(specs)} arguments, got {len(args)}")
        for k, (arg, (dtype, ndim, written)) in enumerate(zip(args, specs, strict=True)):
            if ndim == 0:
                if not isinstance(arg, _SCALARS[str(dtype)]):
                    kind = {"int64": "an integer", "bool": "a bool"}.get(str(dtype), "a number")
                    raise TypeError(f"{name} argument {k}: {kind} expected")
            elif not (isinstance(arg, np.ndarray) and arg.dtype == dtype and arg.ndim == ndim
                      and arg.flags.c_contiguous and arg.flags.aligned
                      and (arg.flags.writeable or not written)):
                raise TypeError(f"{name} argument {k}: a C-contiguous{' writable' * written}"
                                f" {dtype} array of rank {ndim} expected")
        return compiled(*args)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"``kernels.{name}``, compiled ahead of time; every argument checked first."
    return call


def load() -> SimpleNamespace | None:
    """The compiled kernels and the constants they were built with, as a namespace like
    the ``kernels`` module (``EXPORTED`` and the slot constants), or None if no module
    of this fingerprint was built."""
    name = module_name()
    if name in _loaded:
        return _loaded[name]
    so_path, layout_path = _paths(name)
    if not so_path.exists():
        return None
    try:
        layout = json.loads(layout_path.read_text())
        spec = importlib.util.spec_from_file_location(name, so_path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (OSError, ImportError, ValueError):
        return None
    constants = {k: tuple(v) if isinstance(v, list) else v
                 for k, v in layout["constants"].items()}
    functions = {}
    for function, arguments in layout["arguments"].items():
        specs = [(_DTYPES[dtype], ndim, written) for dtype, ndim, written in arguments]
        functions[function] = _checked(function, getattr(module, function), specs)
    namespace = SimpleNamespace(**constants, **functions, compiled_ahead=True)
    _loaded[name] = namespace
    return namespace


_chosen: SimpleNamespace | None = None
"""The kernels ``record_kernels`` hands out, once chosen (or as ``record_kernel`` set)."""


def _just_in_time():
    from gcs.estimator import kernels  # numba, imported on first use

    return kernels


def record_kernels():
    """The kernels a whole record runs through: those compiled ahead of time at install
    if they were built from the present kernels (no numba start-up), else the
    just-in-time ones (numba imported). Both give the same numbers bit for bit."""
    global _chosen
    if _chosen is None:
        _chosen = load() or _just_in_time()
    return _chosen


@contextmanager
def record_kernel(kind: str):
    """Within, ``record_kernels()`` is the ``"jit"`` kernels or the ``"ahead"`` ones
    (raises LookupError if none were built for the present kernels): for the install,
    which compiles both, and for the tests, which hold them equal. Not thread-safe."""
    global _chosen
    if kind == "jit":
        namespace = _just_in_time()
    elif kind == "ahead":
        namespace = load()
        if namespace is None:
            raise LookupError("no ahead-of-time kernels were built for these kernels")
    else:
        raise ValueError(f"kind must be 'jit' or 'ahead', got {kind!r}")
    saved, _chosen = _chosen, namespace
    try:
        yield namespace
    finally:
        _chosen = saved
