"""The vehicle's multisines, rebuilt by the station in a process of its own.

The station checks every fit against the excitation the vehicle flies
(``gcs.estimator.instrument``), so it needs the multisine itself, optimised phases
included (``gcs.contract.excitation.excitation_design``). A new design is seconds of
phase optimisation in Python: on a thread of the station's process it holds the
interpreter lock against the link's receive thread, the publisher and the REST API
(measured with ``bench/rest_load.py``: p95 latency 640 ms while a 60 s multisine was
built, against 9 ms without). In its own process it costs the station nothing but the
pickled result.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping

import numpy as np

from gcs.contract.excitation import excitation_design, excitation_settings
from gcs.estimator.multisine import MultisineDesign

DESIGN_TIMEOUT_S = 300.0
"""The longest design the station waits for (a 1000 s period, the largest allowed,
takes about a minute on a slow machine)."""


def _read_only(design: MultisineDesign) -> MultisineDesign:
    """The arrays read-only again, as the design cache hands them out (a pickled copy
    arrives writable)."""
    for value in vars(design).values():
        for array in value if isinstance(value, tuple) else (value,):
            if isinstance(array, np.ndarray):
                array.flags.writeable = False
    return design


def _worker_start() -> None:
    """The operator's Ctrl-C is for the station, which stops its worker itself; a
    station killed outright cannot, so the worker leaves when its parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def leave_with_the_station() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=leave_with_the_station, daemon=True).start()


class MultisineDesigner:
    """Designs by their settings, each built once, in a worker process started on the
    first request and stopped by ``close``. If the worker cannot run (no process can
    be started here, or it died), the design is built on the caller's thread: slower
    for everyone else, never wrong."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._designs: dict[tuple[float, float, float], MultisineDesign] = {}
        self._closed = False
        self.builds = 0
        """Designs built (not found already made)."""

    def design(self, params: Mapping[str, float],
               should_stop: Callable[[], bool] = lambda: False) -> MultisineDesign | None:
        """The multisine of ``params`` (waits for it); None when ``should_stop`` turned
        true or the designer was closed meanwhile. Raises ValueError on settings that
        make no design."""
        key = excitation_settings(params)
        with self._lock:
            if key in self._designs:
                return self._designs[key]
        settings = dict(params)
        future = self._submit(settings)
        try:
            design = excitation_design(settings) if future is None else \
                self._wait(future, should_stop)
        except concurrent.futures.process.BrokenProcessPool:
            with self._lock:
                self._pool = None  # the next request starts another worker
            design = excitation_design(settings)
        if design is None:
            return None
        with self._lock:
            self.builds += 1
            return self._designs.setdefault(key, design)

    def _submit(self, settings: dict[str, float]) -> concurrent.futures.Future | None:
        with self._lock:
            if self._closed:
                return None
            try:
                if self._pool is None:
                    self._pool = concurrent.futures.ProcessPoolExecutor(
                        max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                        initializer=_worker_start)
                return self._pool.submit(excitation_design, settings)
            except (OSError, RuntimeError):  # no worker here: the caller's thread builds it
                self._pool = None
                return None

    def _wait(self, future: concurrent.futures.Future,
              should_stop: Callable[[], bool]) -> MultisineDesign | None:
        waited = 0.0
        while waited < DESIGN_TIMEOUT_S:
            if should_stop() or self._closed:
                future.cancel()
                return None
            try:
                return _read_only(future.result(timeout=0.2))
            except concurrent.futures.TimeoutError:
                waited += 0.2
        future.cancel()
        return None

    def close(self) -> None:
        """Stop the worker (a design under way is abandoned); idempotent."""
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
