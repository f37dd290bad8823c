"""Offline estimation over a recorded flight log: ``gcs estimate LOG``.

A log (any format ``gcs.logs.read_log`` knows) is run through one of the
two estimators of the paper's comparison on the log's real sample times: FTR
(``ftr``, eqs. 19-25, vectorized ``ftr_batch``; ``sidpac`` for SIDPAC-compatible
settings) or the time-domain RLS baseline (``rls``). The parts:

- ``options``: the options, checked and completed from the log into the settings;
- ``recorded``: how the live station estimated a recorded session (its settings file,
  its estimator's restarts, the excitation's start), so the offline run repeats it;
- ``pipeline``: the run itself;
- ``output``: the report, ``--json`` and ``--csv``, each axis with its verdict.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import TextIO

from gcs.estimate.options import ESTIMATORS as ESTIMATORS
from gcs.estimate.options import EstimateError as EstimateError
from gcs.estimate.options import EstimateOptions as EstimateOptions
from gcs.estimate.options import EstimateSettings as EstimateSettings
from gcs.estimate.options import check_options as check_options
from gcs.estimate.options import parse_axes as parse_axes
from gcs.estimate.options import parse_bins as parse_bins
from gcs.estimate.options import resolve_settings as resolve_settings
from gcs.estimate.output import format_report as format_report
from gcs.estimate.output import result_to_dict as result_to_dict
from gcs.estimate.output import write_history_csv as write_history_csv
from gcs.estimate.pipeline import EstimateResult as EstimateResult
from gcs.estimate.pipeline import estimate as estimate
from gcs.estimate.recorded import recorded_for
from gcs.estimator.ftr import load_batch_kernels
from gcs.logs import LogFormatError, read_log
from gcs.progress import Progress, progress_bar, quiet
from gcs.session_folder import TLOG


def _check_output_path(path: str) -> None:
    """Fail before a long run, not after it, if the history cannot be written."""
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise EstimateError(f"--csv {path}: is a directory")
    if not parent.is_dir():
        raise EstimateError(f"--csv {path}: no such directory {parent}")
    if not os.access(parent, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
        raise EstimateError(f"--csv {path}: not writable")


def load_kernels_meanwhile() -> threading.Thread:
    """Load the batch kernels (numba's start-up, half a second) on a thread while the
    log is read: both mostly wait on other things than the interpreter (the CSV reader
    and the file system release it). A failure there is the estimate's to report."""

    def load() -> None:
        with contextlib.suppress(Exception):
            load_batch_kernels()

    thread = threading.Thread(target=load, name="gcs-load-kernels", daemon=True)
    thread.start()
    return thread


def estimate_file(options: EstimateOptions, progress: Progress = quiet) -> EstimateResult:
    """One log through the estimator as ``gcs estimate`` runs it: the options checked,
    the log read, the settings completed (a session folder's recorded ones too), the
    run, its notes. Raises ``EstimateError``, ``LogFormatError`` or ``OSError``."""
    check_options(options)
    if options.estimator == "ftr":
        load_kernels_meanwhile()
    log_path = Path(options.log_path)
    if log_path.is_dir():  # a station's session folder: its telemetry
        log_path = log_path / TLOG
    log = read_log(log_path)
    recorded = recorded_for(log_path, log) if options.session_settings else None
    settings, notes = resolve_settings(options, log, recorded)
    result = estimate(log, settings, progress)
    return replace(result, notes=(*notes, *result.notes))


def run(options: EstimateOptions, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """``gcs estimate``: 0 when the run completed (whatever the axes' status; the output
    says which to trust), 2 on a user error (one line on ``err``), 130 if interrupted."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        check_options(options)
        if options.csv_path:
            _check_output_path(options.csv_path)
        with progress_bar("gcs estimate", stream=err) as progress:
            result = estimate_file(options, progress)
        if options.csv_path:
            write_history_csv(result, options.csv_path)
    except (EstimateError, LogFormatError, FileNotFoundError) as exc:
        print(f"gcs estimate: error: {exc}", file=err)
        return 2
    except OSError as exc:
        print(f"gcs estimate: error: {exc.filename or options.log_path}: "
              f"{exc.strerror or exc}", file=err)
        return 2
    except KeyboardInterrupt:
        print("gcs estimate: interrupted", file=err)
        return 130
    text = (json.dumps(result_to_dict(result), indent=2, allow_nan=False) if options.json
            else format_report(result))
    print(text, file=out)  # a reader gone away (``| head``) is the command line's matter
    out.flush()
    if options.csv_path:
        print(f"wrote {options.csv_path} ({result.history.t.size} rows)", file=err)
    return 0


