"""The vehicle's multisines, rebuilt by the station, new ones in a process of their own.

The station checks every fit against the excitation the vehicle flies
(``gcs.estimator.instrument``), so it needs the multisine itself, optimised phases
included (``gcs.contract.excitation.excitation_design``). A new design is seconds of
phase optimisation in Python: on a thread of the station's process it holds the
interpreter lock against the link's receive thread, the publisher and the REST API
(``bench/rest_load.py``: p95 latency 640 ms while a 60 s multisine was built, 25 ms
with the build in its own process). The default design, wanted by nearly every
vehicle and before any traffic, is made in the station's process at its start.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from gcs.contract.excitation import excitation_design, excitation_settings
from gcs.estimator.multisine import MultisineDesign, harmonic_indices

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


def _worker(requests: Connection) -> None:
    """The designer process: a design per request, until the station hangs up. The
    operator's Ctrl-C is for the station, which stops its worker itself; a station
    killed outright cannot, so the worker leaves when its parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def leave_with_the_station() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=leave_with_the_station, daemon=True).start()
    while True:
        try:
            settings = requests.recv()
        except (EOFError, OSError):
            return
        try:
            answer: tuple[str, Any] = ("design", excitation_design(settings))
        except ValueError as exc:
            answer = ("refused", str(exc))
        requests.send(answer)


class MultisineDesigner:
    """Designs by what makes them, each built once: here (``here=True``, for the
    default at start) or in a worker process started on the first other request and
    stopped by ``close``. If no worker can run, the design is built on the caller's
    thread: slower for everyone else, never wrong. Meant for one calling thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._designs: dict[tuple[float, tuple[int, ...]], MultisineDesign] = {}
        self._process: multiprocessing.process.BaseProcess | None = None
        self._requests: Connection | None = None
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
        requests = self._worker()
        if requests is None:
            return None
        try:
            requests.send(settings)
            waited = 0.0
            while not requests.poll(0.2):
                waited += 0.2
                if should_stop() or self._closed or waited > DESIGN_TIMEOUT_S:
                    self._stop_worker()  # abandoned: a fresh worker for the next one
                    return None
            kind, value = requests.recv()
        except (EOFError, OSError):
            self._stop_worker()
            return None
        if kind == "refused":
            raise ValueError(value)
        return _read_only(value)

    def _worker(self) -> Connection | None:
        with self._lock:
            if self._closed:
                return None
            if self._process is not None and self._process.is_alive():
                return self._requests
            try:
                context = multiprocessing.get_context("spawn")
                ours, theirs = context.Pipe()
                process = context.Process(target=_worker, args=(theirs,), daemon=True,
                                          name="gcs-multisine-designer")
                process.start()
            except (OSError, RuntimeError):  # no process here: the caller builds it
                return None
            theirs.close()
            self._process, self._requests = process, ours
            return ours

    def _stop_worker(self) -> None:
        with self._lock:
            process, requests = self._process, self._requests
            self._process = self._requests = None
        if requests is not None:
            requests.close()
        if process is not None and process.is_alive():
            process.terminate()  # a design under way is abandoned, not awaited
            process.join(1.0)

    def close(self) -> None:
        """Stop the worker; idempotent."""
        self._closed = True
        self._stop_worker()
