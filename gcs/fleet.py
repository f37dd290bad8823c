"""A fleet's flight logs through the estimator in parallel: ``gcs fleet LOGS_OR_DIRS...``.

Every log is run exactly as ``gcs estimate LOG --json`` runs it (``gcs.estimate.
estimate_file`` and ``result_to_dict``: the same reader, settings, estimator, excitation
check and verdict), one task per log on a Dask cluster: a local one by default (worker
processes on 127.0.0.1, no dashboard), or an existing one (``scheduler``: its address;
its workers need this package installed). A log that fails (unreadable, too short) is
recorded with its error and never stops the run.

The table has one row per log and axis:

    log, vehicle, date, start_utc, date_from, duration_s, samples, frame, estimator,
    axis, status, verdict, trusted, reasons, excitation, excitation_fraction,
    excitation_share, condition, fit_error, <p>, <p>_2sigma (each parameter of the
    fleet's models; empty where the axis has no such term), error

and a failing log one row with its ``error`` and no axis. It is written as Parquet
(pyarrow) and as CSV beside it.

Where a log's vehicle and date come from:

- vehicle: the first folder under the directory given on the command line that holds
  the log (``DIR/<vehicle>/.../flight.tlog``), else the folder the log is in (a log
  directly in DIR, or a station's session folder directly in DIR: a station's record
  folder, ``sessions/<session>/``, holds one vehicle's sessions, not one vehicle each);
- date: the station's clock at the tlog's first packet (``tlog``), else a date in the
  file name (``2026-12-14`` or ``20261214``: ``name``), else the file's modification
  time (``mtime``); UTC.

The summary judges each vehicle's latest usable log (by date), motor term by motor term
(B, C: a regressor that is a motor command; terms the verdict calls poorly determined
are left out), against two references of the same term and frame: the median of the
vehicle's own earlier logs (``history``) and the median of the other vehicles' logs
(``fleet``). The term's effectiveness dropped when its magnitude is below the reference
by more than its 2 sigma and by more than ``min_drop`` of the reference (so that the
spread of a large, honest fleet does not flag vehicles by chance: at 2 sigma one term
in forty would be).
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

FIXED_COLUMNS = (
    ("log", "string"), ("vehicle", "string"), ("date", "string"), ("start_utc", "string"),
    ("date_from", "string"), ("duration_s", "float64"), ("samples", "int64"),
    ("frame", "string"), ("estimator", "string"), ("axis", "string"),
    ("status", "string"), ("verdict", "string"), ("trusted", "bool"),
    ("reasons", "string"), ("excitation", "string"), ("excitation_fraction", "float64"),
    ("excitation_share", "float64"), ("condition", "float64"), ("fit_error", "float64"),
    ("poorly_determined", "string"), ("band_hz", "string"), ("explained_held_out", "float64"),
    ("undetermined", "string"), ("actuator_lag_ms", "float64"),
    ("actuator_lag_2sigma_ms", "float64"), ("actuator_delay_ms", "float64"),
    ("actuator_delay_2sigma_ms", "float64"), ("actuator_from", "string"),
)
ERROR_COLUMN = "error"
SIGMA_SUFFIX = "_2sigma"
DEFAULT_MIN_DROP = 0.10
"""A drop must exceed this fraction of the reference too (and the term's 2 sigma)."""
DEFAULT_WORKERS = 2
CONNECT_TIMEOUT_S = 15  # to reach a scheduler given by address
_DATE_IN_NAME = re.compile(r"(?<!\d)(20\d\d)-?(0[1-9]|1[0-2])-?(0[1-9]|[12]\d|3[01])(?!\d)")
_PLAUSIBLE_STAMP_S = (946_684_800.0, 4_102_444_800.0)  # 2000-01-01 .. 2100-01-01


class FleetError(ValueError):
    """A user error (no logs, an output that cannot be written): one line."""


# -- the logs -------------------------------------------------------------------------
@dataclass(frozen=True)
class FleetLog:
    """One log of the fleet: where it is, whose it is, when it was flown."""

    path: str
    vehicle: str
    start_utc: str
    date_from: str

    @property
    def date(self) -> str:
        return self.start_utc[:10]


def find_logs(paths: Iterable[str | Path]) -> list[FleetLog]:
    """The logs named or found (recursively, by the readers' suffixes, hidden folders
    left out; a station's session folder by its telemetry.tlog alone) under ``paths``,
    each with its vehicle and date; sorted by vehicle, date and path. A path that does
    not exist is kept, so that its run records the error."""
    from gcs.logs import supported_suffixes
    from gcs.session_folder import TLOG

    suffixes = supported_suffixes()
    found: dict[str, FleetLog] = {}
    for given in paths:
        root = Path(given)
        if root.is_dir():
            # a hidden folder (.git, a campaign's .campaign cache) holds no flight
            files = sorted(p for p in root.rglob("*") if p.is_file()
                           and p.name.lower().endswith(suffixes)
                           and not any(part.startswith(".")
                                       for part in p.relative_to(root).parts[:-1]))
            # a station's session folder is one log, its telemetry (its estimates.csv is
            # the live history, not a flight log)
            sessions = {p.parent for p in files if p.name == TLOG}
            for path in (p for p in files if p.parent not in sessions or p.name == TLOG):
                relative = path.relative_to(root).parts
                # a station's own record folder (DIR/<session>/telemetry.tlog) is one
                # vehicle's, as a log directly in DIR is: not one vehicle per session
                top_level = len(relative) == 1 or (len(relative) == 2
                                                   and path.parent in sessions)
                vehicle = (root.resolve().name or "-") if top_level else relative[0]
                found.setdefault(str(path), _fleet_log(path, vehicle))
        else:
            found.setdefault(str(root), _fleet_log(root, root.resolve().parent.name or "-"))
    return sorted(found.values(), key=lambda f: (f.vehicle, f.start_utc, f.path))


def _fleet_log(path: Path, vehicle: str) -> FleetLog:
    start, source = _log_start(path)
    return FleetLog(str(path), vehicle, start.isoformat(timespec="seconds"), source)


def _log_start(path: Path) -> tuple[datetime, str]:
    """When the log started (UTC) and where that came from (module docstring)."""
    if path.suffix.lower() == ".tlog":
        from gcs.logs.tlogformat import STAMP, STAMP_BYTES

        try:
            with path.open("rb") as f:
                head = f.read(STAMP_BYTES)
            if len(head) == STAMP_BYTES:
                stamp_s = STAMP.unpack(head)[0] * 1e-6
                if _PLAUSIBLE_STAMP_S[0] <= stamp_s <= _PLAUSIBLE_STAMP_S[1]:
                    return datetime.fromtimestamp(stamp_s, UTC), "tlog"
        except OSError:
            pass
    match = _DATE_IN_NAME.search(path.name)
    if match:
        year, month, day = (int(g) for g in match.groups())
        try:
            return datetime(year, month, day, tzinfo=UTC), "name"
        except ValueError:  # 2026-02-31
            pass
    try:
        return datetime.fromtimestamp(path.stat().st_mtime, UTC), "mtime"
    except OSError:
        return datetime.fromtimestamp(0, UTC), "unknown"


# -- one log (runs on a worker) --------------------------------------------------------
def log_columns(log: FleetLog) -> dict[str, Any]:
    """The columns every row of ``log`` starts with."""
    return {"log": log.path, "vehicle": log.vehicle, "date": log.date,
            "start_utc": log.start_utc, "date_from": log.date_from}


def error_rows(log: FleetLog, exc: BaseException) -> list[dict[str, Any]]:
    """The one row of a log that failed, with its error."""
    return [{**log_columns(log), ERROR_COLUMN: f"{type(exc).__name__}: {exc}"}]


def estimate_log(log: FleetLog, options: dict[str, Any]) -> list[dict[str, Any]]:
    """One log through ``gcs estimate``'s code path: its rows (one per axis), or one row
    with the error. ``options``: ``gcs.estimate.EstimateOptions`` fields."""
    return estimate_log_result(log, options)[0]


def estimate_log_result(log: FleetLog, options: dict[str, Any]) -> tuple[list[dict[str, Any]],
                                                                        Any]:
    """``estimate_log``'s rows and the ``EstimateResult`` they came from (None when the
    log failed), for a caller that wants more of the run than its rows."""
    from gcs.estimate import EstimateOptions, estimate_file, result_to_dict

    base = log_columns(log)
    try:
        result = estimate_file(EstimateOptions(log_path=log.path, **options))
        doc = result_to_dict(result)
    except Exception as exc:  # recorded, never raised: one log must not stop the fleet
        return error_rows(log, exc), None
    rows = []
    ident = result.identification
    actuator = ident.actuator if ident is not None and ident.actuator is not None \
        else result.settings.actuator
    determined = ident is not None and ident.actuator_fit is not None \
        and ident.actuator_fit.determined and ident.actuator == ident.actuator_fit.actuator
    actuator_columns = {
        "actuator_lag_ms": 1e3 * actuator.lag_s,
        "actuator_lag_2sigma_ms": 2e3 * actuator.lag_sd_s if determined else None,
        "actuator_delay_ms": 1e3 * actuator.delay_s,
        "actuator_delay_2sigma_ms": 2e3 * actuator.delay_sd_s if determined else None,
        "actuator_from": actuator.lag_from if actuator.lag_from == actuator.delay_from
        else f"lag {actuator.lag_from}, delay {actuator.delay_from}",
    }
    for est in result.final:
        axis = doc["axes"][est.axis]
        check = est.excitation
        found = est.identification
        if result.settings.excited_asserted:
            excitation = "asserted"
        elif found is not None:  # told from the data: where inputs stood above the feedback
            excitation = "identified" if found.excitation.excited else "not found"
        elif check is None:
            excitation = "no record"
        else:
            excitation = "not found" if check.judge()[0] == "not_excited" else "found"
        band = found.excitation.band_range_hz if found is not None else None
        quality = found.quality if found is not None else None
        row = {
            **base,
            "duration_s": doc["log"]["duration_s"],
            "samples": doc["log"]["samples"],
            "frame": result.settings.frame,
            "estimator": result.settings.estimator,
            "axis": est.axis,
            "status": axis["status"],
            "verdict": axis["verdict"],
            "trusted": axis["trusted"],
            "reasons": "; ".join(axis["reasons"]),
            "excitation": excitation,
            "excitation_fraction": None if check is None else float(check.excited_fraction),
            "excitation_share": None if check is None or check.share is None
            else float(check.share),
            "condition": axis["condition"],
            "fit_error": axis["fit_error"],
            "poorly_determined": ",".join(axis["poorly_determined"]),
            "band_hz": f"{band[0]:g}-{band[1]:g}" if band else None,
            "explained_held_out": None if quality is None or quality.explained is None
            else float(quality.explained),
            "undetermined": ",".join(found.undetermined) if found is not None else None,
            **actuator_columns,
            ERROR_COLUMN: None,
        }
        for name, p in axis["parameters"].items():
            row[name] = p["value"]
            row[name + SIGMA_SUFFIX] = None if p["sigma"] is None else 2.0 * p["sigma"]
        rows.append(row)
    return rows, result


def motor_terms(frame: str) -> dict[str, int]:
    """The frame's motor terms (B, C): parameter name -> motor number (1..4)."""
    from gcs.estimator.model import MOTOR_SIGNALS, model_for

    return {name: MOTOR_SIGNALS.index(reg) + 1
            for axis in model_for(frame).axes
            for name, reg in zip(axis.parameters, axis.regressors, strict=True)
            if reg in MOTOR_SIGNALS}


# -- the summary ----------------------------------------------------------------------
@dataclass(frozen=True)
class Drop:
    """A motor term of a vehicle's latest log below a reference by more than its 2σ."""

    vehicle: str
    log: str
    date: str
    parameter: str
    motor: int
    value: float
    two_sigma: float
    reference: str  # "history" or "fleet"
    reference_value: float
    drop_fraction: float

    def describe(self) -> str:
        return (f"{self.vehicle}: motor {self.motor} ({self.parameter} = {self.value:.4g} "
                f"± {self.two_sigma:.2g}) {100 * self.drop_fraction:.0f} % below its "
                f"{'own history' if self.reference == 'history' else 'fleet'} median "
                f"{self.reference_value:.4g} ({self.date}, {self.log})")


@dataclass(frozen=True)
class FleetSummary:
    logs: int
    failed: dict[str, str]  # log -> error
    vehicles: tuple[str, ...]
    drops: tuple[Drop, ...]
    rows: int
    untrusted_rows: int
    min_drop: float
    judged: dict[str, str] = field(default_factory=dict)  # vehicle -> its latest log

    @property
    def flagged(self) -> tuple[str, ...]:
        return tuple(sorted({d.vehicle for d in self.drops}))

    def to_dict(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["flagged"] = list(self.flagged)
        return doc


def summarize(rows: Sequence[dict[str, Any]], min_drop: float = DEFAULT_MIN_DROP
              ) -> FleetSummary:
    """Judge each vehicle's latest usable log against its history and the fleet (module
    docstring); ``rows`` as ``estimate_log`` makes them (or read back from the table)."""
    good = [r for r in rows if r.get(ERROR_COLUMN) is None and r.get("trusted")]

    def judged_terms(r: dict[str, Any]) -> dict[str, int]:
        """The row's motor terms that are bounded and well determined."""
        poor = set(filter(None, (r.get("poorly_determined") or "").split(",")))
        return {name: motor for name, motor in motor_terms(r["frame"]).items()
                if r.get(name) is not None and r.get(name + SIGMA_SUFFIX) is not None
                and name not in poor}

    # (frame, parameter) -> [(vehicle, (start, log), |value|)] over every usable log
    terms: dict[tuple[str, str], list[tuple[str, tuple[str, str], float]]] = {}
    latest: dict[str, tuple[str, str]] = {}
    for r in good:
        when = (r["start_utc"], r["log"])
        latest[r["vehicle"]] = max(latest.get(r["vehicle"], when), when)
        for name in judged_terms(r):
            terms.setdefault((r["frame"], name), []).append(
                (r["vehicle"], when, abs(r[name])))
    drops = []
    for r in good:
        when = (r["start_utc"], r["log"])
        if when != latest[r["vehicle"]]:
            continue
        for name, motor in judged_terms(r).items():
            value, two_sigma = abs(r[name]), r[name + SIGMA_SUFFIX]
            others = terms[(r["frame"], name)]
            history = [m for v, w, m in others if v == r["vehicle"] and w < when]
            fleet = [m for v, _, m in others if v != r["vehicle"]]
            for kind, refs in (("history", history), ("fleet", fleet)):
                if not refs:
                    continue
                reference = statistics.median(refs)
                drop = reference - value
                if drop > two_sigma and drop > min_drop * reference:
                    drops.append(Drop(r["vehicle"], r["log"], r["date"], name, motor,
                                      float(r[name]), float(two_sigma), kind,
                                      float(reference), float(drop / reference)))
    failed = {r["log"]: r[ERROR_COLUMN] for r in rows if r.get(ERROR_COLUMN) is not None}
    logs = {r["log"] for r in rows}
    return FleetSummary(
        logs=len(logs), failed=failed,
        vehicles=tuple(sorted({r["vehicle"] for r in rows})),
        drops=tuple(drops), rows=len(rows),
        untrusted_rows=sum(1 for r in rows if r.get(ERROR_COLUMN) is None
                           and not r.get("trusted")),
        min_drop=min_drop,
        judged={v: log for v, (_, log) in sorted(latest.items())},
    )


def format_summary(summary: FleetSummary) -> str:
    lines = [f"gcs fleet: {summary.logs} logs of {len(summary.vehicles)} vehicles, "
             f"{summary.rows} rows ({summary.untrusted_rows} axes not to be trusted), "
             f"{len(summary.failed)} failed"]
    for log, error in summary.failed.items():
        lines.append(f"  failed: {log}: {error}")
    if summary.drops:
        lines.append(f"motor effectiveness dropped (beyond 2σ and {100 * summary.min_drop:.0f} "
                     f"% of the reference) on: {', '.join(summary.flagged)}")
        lines += [f"  {d.describe()}" for d in summary.drops]
    else:
        lines.append("no vehicle's motor effectiveness dropped against its history or "
                     "the fleet")
    return "\n".join(lines)


# -- the table ------------------------------------------------------------------------
def table(rows: Sequence[dict[str, Any]]):
    """The rows as a ``pyarrow.Table``: the fixed columns, each parameter of the fleet's
    models with its 2 sigma (in the order first met), the error."""
    import pyarrow as pa

    types = {"string": pa.string(), "float64": pa.float64(), "int64": pa.int64(),
             "bool": pa.bool_()}
    fields = [pa.field(name, types[kind]) for name, kind in FIXED_COLUMNS]
    parameters = dict.fromkeys(k[: -len(SIGMA_SUFFIX)] for r in rows for k in r
                               if k.endswith(SIGMA_SUFFIX))
    for name in parameters:
        fields += [pa.field(name, pa.float64()), pa.field(name + SIGMA_SUFFIX, pa.float64())]
    fields.append(pa.field(ERROR_COLUMN, pa.string()))
    schema = pa.schema(fields)
    return pa.Table.from_pylist([{f.name: r.get(f.name) for f in schema} for r in rows],
                                schema=schema)


def write_outputs(rows: Sequence[dict[str, Any]], parquet_path: Path,
                  csv_path: Path | None) -> None:
    import pyarrow.csv
    import pyarrow.parquet

    data = table(rows)
    pyarrow.parquet.write_table(data, parquet_path)
    if csv_path is not None:
        pyarrow.csv.write_csv(data, csv_path)


def check_output(path: Path, what: str) -> None:
    """Fail before the run, not after it, if ``path`` cannot be written."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise FleetError(f"{what} {path}: is a directory")
    if not parent.is_dir():
        raise FleetError(f"{what} {path}: no such directory {parent}")


# -- the run --------------------------------------------------------------------------
def local_cluster(workers: int = DEFAULT_WORKERS, processes: bool = True,
                  memory_limit: str | float = "auto", scheduler_process: bool = False):
    """A Dask cluster on this machine: ``workers`` single-threaded workers (processes, or
    threads of this process), every socket on 127.0.0.1 (TCP, so other clients can reach
    its scheduler), no dashboard (the scheduler's health and metrics endpoint listens on
    127.0.0.1 too), quiet logs. ``memory_limit``: per worker, as Dask takes it ("2 GiB";
    "auto": the machine's memory shared out); a worker past it is restarted by its
    nanny, and the task it ran fails. ``scheduler_process``: the scheduler in a process
    of its own too (Dask's ``SubprocessCluster``), so that nothing of the cluster runs in
    this process but the client: what a live station serving its sessions page needs."""
    import logging

    if scheduler_process:
        from distributed.deploy.subprocess import SubprocessCluster

        return SubprocessCluster(host="127.0.0.1", n_workers=workers, threads_per_worker=1,
                                 dashboard_address=None,
                                 scheduler_kwargs={"dashboard_address": None},
                                 worker_kwargs={"memory_limit": memory_limit},
                                 silence_logs=logging.ERROR)
    from distributed import LocalCluster

    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                        host="127.0.0.1", protocol="tcp://", dashboard_address=None,
                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                        silence_logs=logging.ERROR, memory_limit=memory_limit)


def run_fleet(logs: Sequence[FleetLog], options: dict[str, Any], client,
              progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Every log through ``estimate_log`` on ``client``'s cluster; the rows, in the
    logs' order. A task that fails on its worker (a lost worker, a crash) is recorded as
    that log's error."""
    from distributed import as_completed

    futures = client.map(estimate_log, list(logs), options=options, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[list[dict[str, Any]] | None] = [None] * len(futures)
    done = 0
    for future in as_completed(futures):
        i = index[future.key]
        try:
            results[i] = future.result()
        except Exception as exc:
            results[i] = error_rows(logs[i], exc)
        done += 1
        if progress is not None:
            progress(done, len(futures))
    return [row for rows in results for row in rows or ()]


def serial_rows(logs: Sequence[FleetLog], options: dict[str, Any]) -> list[dict[str, Any]]:
    """The same rows, one log after another in this process (the reference)."""
    return [row for log in logs for row in estimate_log(log, options)]




# -- the command ----------------------------------------------------------------------
def run(paths: Sequence[str], out: str, *, csv: str | None = None,
        scheduler: str | None = None, workers: int = DEFAULT_WORKERS,
        min_drop: float = DEFAULT_MIN_DROP, json_summary: bool = False,
        options: dict[str, Any] | None = None, stdout: TextIO | None = None,
        stderr: TextIO | None = None) -> int:
    """``gcs fleet``: 0 when the run completed (failing logs are in the table and the
    summary), 1 when no log could be estimated, 2 on a user error."""
    import json
    import sys

    from gcs.estimate import EstimateError, EstimateOptions, check_options
    from gcs.progress import progress_bar

    stdout = sys.stdout if stdout is None else stdout
    stderr = sys.stderr if stderr is None else stderr
    options = dict(options or {})
    options.setdefault("threads", 1)  # the fleet runs logs side by side, one thread each
    parquet_path = Path(out)
    csv_path = Path(csv) if csv else parquet_path.with_suffix(".csv")
    try:
        if workers < 1:
            raise FleetError("--workers must be at least 1")
        if not 0.0 <= min_drop < 1.0:
            raise FleetError("--min-drop must be in [0, 1)")
        check_options(EstimateOptions(log_path="-", **options))
        check_output(parquet_path, "--out")
        check_output(csv_path, "--csv")
        logs = find_logs(paths)
        if not logs:
            raise FleetError(f"no flight logs in {' '.join(paths)}")
    except (FleetError, EstimateError) as exc:
        print(f"gcs fleet: error: {exc}", file=stderr)
        return 2
    from distributed import Client

    cluster = None
    try:
        if not scheduler:
            cluster = local_cluster(workers)
        with Client(scheduler or cluster, timeout=CONNECT_TIMEOUT_S) as client:
            with progress_bar(f"gcs fleet ({len(logs)} logs)", stream=stderr) as progress:
                rows = run_fleet(logs, options, client, progress)
    except KeyboardInterrupt:
        print("gcs fleet: interrupted", file=stderr)
        return 130
    except OSError as exc:  # the scheduler cannot be reached
        print(f"gcs fleet: error: {scheduler or 'local cluster'}: {exc}", file=stderr)
        return 2
    finally:
        if cluster is not None:
            cluster.close()
    write_outputs(rows, parquet_path, csv_path)
    summary = summarize(rows, min_drop)
    print(json.dumps(summary.to_dict(), indent=2, allow_nan=False) if json_summary
          else format_summary(summary), file=stdout)
    stdout.flush()
    print(f"wrote {parquet_path} and {csv_path} ({len(rows)} rows)", file=stderr)
    return 0 if len(summary.failed) < summary.logs else 1
