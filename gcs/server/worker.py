"""The station's heavy work in a process of its own: a new multisine's phase
optimisation, a vehicle's identification from its recent data, a session's archive
(its report's figures are seconds of matplotlib).

Why a process. Each job is seconds of numerical Python; on a thread of the station's
process it holds the interpreter lock against the link's receive thread, the publisher
and the REST API (``bench/rest_load.py``: p95 latency 640 ms while a 60 s multisine
was built on a thread, 25 ms with the build in its own process). The worker is started
on the first job ("spawn": the station's threads are not copied), answers one job at a
time, ignores the operator's Ctrl-C (the station stops it), and leaves by itself when
the station is killed outright.

Jobs are named (``JOBS``): the worker runs only those. ``call(job, payload)`` waits
for the answer, returns None when told to stop, when the worker died or when it could
not start (the caller then does the work itself or goes without: slower, never wrong),
and raises what the job raised as a ValueError.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any


def _design(settings):
    from gcs.contract.excitation import excitation_design

    return excitation_design(settings)


def _identify(payload):
    from gcs.server.identifier import identify_buffer

    return identify_buffer(**payload)


def _archive(payload):
    from gcs.server.report import write_archive

    return str(write_archive(**payload))


JOBS: dict[str, Callable[[Any], Any]] = {"design": _design, "identify": _identify,
                                         "archive": _archive}


def _serve(requests: Connection) -> None:
    """The worker: one job per request, until the station hangs up."""
    # the jobs' modules loaded as the station loads them, before any job: numpy and
    # scipy then set up as in the station, so a design comes out bit for bit the same
    import gcs.contract.excitation  # noqa: F401

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def leave_with_the_station() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=leave_with_the_station, daemon=True).start()
    while True:
        try:
            job, payload = requests.recv()
        except (EOFError, OSError):
            return
        try:
            answer: tuple[str, Any] = ("done", JOBS[job](payload))
        except OSError as exc:
            answer = ("failed", (exc.errno, exc.strerror or str(exc)))
        except (ValueError, KeyError) as exc:
            answer = ("refused", str(exc))
        except Exception as exc:  # a job's own bug: told to the station, the worker lives
            answer = ("refused", f"{type(exc).__name__}: {exc}")
        requests.send(answer)


class Worker:
    """One worker process (module docstring); ``call`` is for one thread at a time."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._call = threading.Lock()  # one job at a time
        self._process: multiprocessing.process.BaseProcess | None = None
        self._requests: Connection | None = None
        self._closed = False

    def call(self, job: str, payload: Any, should_stop: Callable[[], bool] = lambda: False,
             timeout_s: float = 300.0) -> Any | None:
        if job not in JOBS:
            raise KeyError(f"no job {job!r}")
        with self._call:
            requests = self._connect()
            if requests is None:
                return None
            try:
                requests.send((job, payload))
                waited = 0.0
                while not requests.poll(0.2):
                    waited += 0.2
                    if should_stop() or self._closed or waited > timeout_s:
                        self._stop()  # abandoned: a fresh worker for the next job
                        return None
                kind, value = requests.recv()
            except (EOFError, OSError):
                self._stop()
                return None
        if kind == "failed":
            errno, message = value
            raise OSError(errno, message) if errno is not None else OSError(message)
        if kind == "refused":
            raise ValueError(value)
        return value

    def _connect(self) -> Connection | None:
        with self._lock:
            if self._closed:
                return None
            if self._process is not None and self._process.is_alive():
                return self._requests
            try:
                context = multiprocessing.get_context("spawn")
                ours, theirs = context.Pipe()
                process = context.Process(target=_serve, args=(theirs,), daemon=True,
                                          name=self.name)
                process.start()
            except (OSError, RuntimeError):  # no process here: the caller goes without
                return None
            theirs.close()
            self._process, self._requests = process, ours
            return ours

    def _stop(self) -> None:
        with self._lock:
            process, requests = self._process, self._requests
            self._process = self._requests = None
        if requests is not None:
            requests.close()
        if process is not None and process.is_alive():
            process.terminate()  # a job under way is abandoned, not awaited
            process.join(1.0)

    @property
    def alive(self) -> bool:
        process = self._process
        return process is not None and process.is_alive()

    def close(self) -> None:
        """Stop the worker; idempotent."""
        self._closed = True
        self._stop()
