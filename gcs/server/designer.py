"""The vehicle's multisines, rebuilt by the station, new ones in a process of their own.

The station checks every fit against the excitation the vehicle flies
(``gcs.estimator.instrument``), so it needs the multisine itself, optimised phases
included (``gcs.contract.excitation.excitation_design``). A new design is seconds of
phase optimisation in Python, so it is built in the station's worker process
(``gcs.server.worker``: on a thread it held the interpreter against everything else).
The default design, wanted by nearly every vehicle and before any traffic, is made in
the station's process at its start.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping

import numpy as np

from gcs.contract.excitation import excitation_design, excitation_settings
from gcs.estimator.multisine import MultisineDesign, harmonic_indices
from gcs.server.worker import Worker

DESIGN_TIMEOUT_S = 300.0
"""The longest design the station waits for (a 1000 s period, the largest allowed,
takes about a minute on a slow machine)."""


def _design_key(params: Mapping[str, float]) -> tuple[float, tuple[int, ...]]:
    """What a design is made of: its period and harmonics (settings that round to the
    same harmonics, such as a float32 0.1 Hz, make the same multisine)."""
    period, f_min, f_max = excitation_settings(params)
    return period, tuple(int(k) for k in harmonic_indices(period, f_min, f_max))


def _read_only(design: MultisineDesign) -> MultisineDesign:
    """The arrays read-only again, as the design cache hands them out (a pickled copy
    arrives writable)."""
    for value in vars(design).values():
        for array in value if isinstance(value, tuple) else (value,):
            if isinstance(array, np.ndarray):
                array.flags.writeable = False
    return design


class MultisineDesigner:
    """Designs by what makes them, each built once: here (``here=True``, for the
    default at start) or in a worker process started on the first other request and
    stopped by ``close``. If no worker can run, the design is built on the caller's
    thread: slower for everyone else, never wrong. Meant for one calling thread."""

    def __init__(self, worker: Worker | None = None) -> None:
        self._lock = threading.Lock()
        self._designs: dict[tuple[float, tuple[int, ...]], MultisineDesign] = {}
        self._own_worker = worker is None
        self._worker = worker or Worker("gcs-multisine-designer")
        self._closed = False
        self.builds = 0
        """Designs built (not found already made)."""

    def design(self, params: Mapping[str, float], should_stop: Callable[[], bool] = lambda: False,
               here: bool = False) -> MultisineDesign | None:
        """The multisine of ``params`` (waits for it); None when ``should_stop()`` turned
        true or the designer was closed meanwhile. Raises ValueError on settings that
        make no design."""
        key = _design_key(params)
        with self._lock:
            if key in self._designs:
                return self._designs[key]
        settings = dict(params)
        design = None if here else self._in_worker(settings, should_stop)
        if design is None:
            if should_stop() or self._closed:
                return None
            design = excitation_design(settings)
        with self._lock:
            self.builds += 1
            return self._designs.setdefault(key, design)

    def _in_worker(self, settings: dict[str, float],
                   should_stop: Callable[[], bool]) -> MultisineDesign | None:
        """The design from the worker; None when it could not be asked or it died (the
        caller builds it), or when told to stop."""
        design = self._worker.call("design", settings,
                                   lambda: should_stop() or self._closed, DESIGN_TIMEOUT_S)
        return None if design is None else _read_only(design)

    def close(self) -> None:
        """Stop the worker (if it is the designer's own); idempotent."""
        self._closed = True
        if self._own_worker:
            self._worker.close()
