"""Offline estimation over a recorded flight log: the logic of ``gcs estimate LOG``.

A log (any format ``gcs.logs.read_log`` knows) is run through one of the
two estimators of the paper's comparison, on the log's real sample times:

- ``ftr``: recursive Fourier Transform Regression (eqs. 19-25, ``gcs.estimator.ftr``,
  vectorized ``ftr_batch``), with the bins, derivative, bias and bounds options of
  ``FtrConfig``; ``sidpac`` selects SIDPAC-compatible settings (``sidpac_config``).
- ``rls``: time-domain recursive least squares with the same forgetting
  (``gcs.estimator.rls``), on the aligned samples of the eq. 19 slope
  (``slope6_batch``).

Both publish estimates at ``publish_rate_hz`` (the paper's 50 Hz), so the history is
what the live station would have shown, and the final estimate what it would show
at the end of the flight.

Actuator compensation: ``input_delay_s`` and ``input_lag_s`` describe the known
response ``exp(-s*delay) / (1 + s*lag)`` from a reported motor command to the torque
(telemetry reports the command computed at a sample; a zero-order hold applies it
until the next one, i.e. half a period late on average, and motors lag ~30 ms). Both
estimators pass the motor columns through it before the slope stage
(``gcs.estimator.actuator``).

Trust: an axis whose final status is not ``ok`` (``warming_up``: too little data;
``unexcited``: condition number over the limit) holds its last good estimate, or the
prior (zeros) if it never had one; its numbers must not be used, and every output
says so. Infinite sigmas (and condition numbers) are written as JSON ``null``.

This module is the command's logic, kept out of ``gcs.cli`` so the parser stays a
thin argument layer; ``estimate`` and ``resolve_settings`` are usable on their own.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gcs.estimator.actuator import actuator_batch, settled_mask
from gcs.estimator.derivative import slope6_batch
from gcs.estimator.ftr import (
    BIAS_MODES,
    BOUNDS,
    DERIVATIVES,
    FtrConfig,
    FtrHistory,
    ftr_batch,
    sidpac_config,
)
from gcs.estimator.model import (
    AXES,
    FRAMES,
    MOTOR_SIGNALS,
    AxisEstimate,
    RegressionModel,
    model_for,
)
from gcs.estimator.rls import RecursiveLeastSquares, RlsHistory
from gcs.logs import FlightLog, LogFormatError, read_log
from gcs.progress import Progress, progress_bar, quiet

ESTIMATORS = ("ftr", "rls")
DEFAULT_BINS = "0.1:0.04:1.5"
"""SIDPAC's default estimation bins, Hz (``fmin:step:fmax``)."""
DEFAULT_FORGETTING = 0.999
DEFAULT_PUBLISH_RATE_HZ = 50.0
MAX_GAP_S = FtrConfig().max_gap_s  # the slope window restarts across longer gaps
RLS_BOUNDS = "sandwich"  # the RLS's own weighted-least-squares bounds (gcs.estimator.rls)
MAX_BINS = 2000  # beyond this a typo in the step is likelier than intent

NULL_MEANS = (
    "null stands for an infinite sigma, condition number or fit error: the data cannot "
    "bound it (the axis status says why)"
)


class EstimateError(ValueError):
    """A user error (bad option, unusable log): one line that says what and how."""


# -- options -----------------------------------------------------------------------------
@dataclass(frozen=True)
class EstimateOptions:
    """What the user asked for, as given; None means "the default" (see ``gcs estimate
    --help``). Checked by ``check_options`` and completed by ``resolve_settings``."""

    log_path: str
    frame: str | None = None
    axes: str | None = None
    drag: bool = True
    estimator: str = "ftr"
    forgetting: float | None = None
    sample_period_s: float | None = None
    bins: str | None = None
    derivative: str | None = None
    bias: str | None = None
    bounds: str | None = None
    sidpac: bool = False
    input_delay_s: float = 0.0
    input_lag_s: float = 0.0
    publish_rate_hz: float = DEFAULT_PUBLISH_RATE_HZ
    json: bool = False
    csv_path: str | None = None


def parse_bins(text: str) -> tuple[float, ...]:
    """``"fmin:step:fmax"`` (Hz, both ends included) or ``"f1,f2,..."`` -> bins in Hz."""
    text = text.strip()
    usage = (f"--bins {text!r}: expected fmin:step:fmax or a comma list, in Hz "
             f"(e.g. {DEFAULT_BINS} or 0.2,0.4,0.6)")
    try:
        parts = [float(p) for p in text.split(":" if ":" in text else ",")]
    except ValueError:
        raise EstimateError(usage) from None
    if ":" in text:
        if len(parts) != 3:
            raise EstimateError(usage)
        fmin, step, fmax = parts
        if not all(math.isfinite(p) for p in parts) or step <= 0 or fmax < fmin:
            raise EstimateError(f"--bins {text!r}: need a positive step and fmin <= fmax")
        count = int(math.floor((fmax - fmin) / step + 1e-9)) + 1
        if count > MAX_BINS:
            raise EstimateError(f"--bins {text!r} makes {count} bins (at most {MAX_BINS})")
        # Rounded so that 0.1:0.04:1.5 gives the same bins as default_bins_hz().
        bins = np.round(fmin + step * np.arange(count), 9)
    else:
        bins = np.array(parts)
    if not np.all(np.isfinite(bins)) or np.any(bins <= 0):
        raise EstimateError(f"--bins {text!r}: bins must be positive (0 Hz is the bias term)")
    if np.unique(bins).size != bins.size:
        raise EstimateError(f"--bins {text!r}: bins must be distinct")
    return tuple(float(b) for b in bins)


def parse_axes(text: str) -> tuple[str, ...]:
    """``"roll,pitch"`` -> ("roll", "pitch"), in the order given."""
    axes = tuple(a.strip().lower() for a in text.split(",") if a.strip())
    unknown = [a for a in axes if a not in AXES]
    if not axes or unknown:
        raise EstimateError(
            f"--axes {text!r}: expected a comma list from {','.join(AXES)}"
        )
    if len(set(axes)) != len(axes):
        raise EstimateError(f"--axes {text!r}: each axis at most once")
    return axes


def _check_number(name: str, value: float | None, *, positive: bool) -> None:
    if value is None:
        return
    if not math.isfinite(value) or (value <= 0 if positive else value < 0):
        need = "a positive" if positive else "a non-negative"
        raise EstimateError(f"{name} must be {need} finite number, got {value:g}")


def check_options(options: EstimateOptions) -> None:
    """Refuse bad option values before any work (raises ``EstimateError``)."""
    if options.estimator not in ESTIMATORS:
        raise EstimateError(f"--estimator must be one of {', '.join(ESTIMATORS)}")
    if options.frame is not None and options.frame not in FRAMES:
        raise EstimateError(f"--frame must be one of {', '.join(FRAMES)}")
    if options.forgetting is not None and not 0.5 < options.forgetting <= 1.0:
        raise EstimateError(
            f"--lambda must be in (0.5, 1] (forgetting per sample period; 1: none), "
            f"got {options.forgetting:g}"
        )
    _check_number("--sample-period", options.sample_period_s, positive=True)
    _check_number("--publish-rate", options.publish_rate_hz, positive=True)
    _check_number("--input-delay", options.input_delay_s, positive=False)
    _check_number("--input-lag", options.input_lag_s, positive=False)
    for name, value, allowed in (
        ("--derivative", options.derivative, DERIVATIVES),
        ("--bias", options.bias, BIAS_MODES),
        ("--bounds", options.bounds, BOUNDS),
    ):
        if value is not None and value not in allowed:
            raise EstimateError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
    if options.estimator == "rls":
        # Silently ignoring an FTR setting would let a user believe it was applied.
        given = [f"--{n}" for n in ("bins", "bounds") if getattr(options, n) is not None]
        if options.derivative not in (None, "slope6"):
            given.append(f"--derivative {options.derivative}")
        if options.sidpac:
            given.append("--sidpac")
        if given:
            raise EstimateError(
                f"{', '.join(given)}: FTR option(s), not for --estimator rls (RLS uses "
                f"the slope6 derivative and its own bounds)"
            )
        if options.bias == "first_sample":
            raise EstimateError(
                "--bias first_sample applies to --estimator ftr only; RLS offers "
                "window_mean (an estimated bias term) or none"
            )
    if options.bins is not None:
        parse_bins(options.bins)
    if options.axes is not None:
        parse_axes(options.axes)


# -- settings ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Settings:
    """Everything an estimation run uses, completed from the options and the log.

    ``frame_from`` / ``sample_period_from`` say where a value came from (``"option"``,
    ``"log"``, ``"default"``), so the report can show what was assumed.
    """

    estimator: str
    model: RegressionModel
    frame_from: str
    forgetting: float
    sample_period_s: float
    sample_period_from: str
    publish_rate_hz: float
    input_delay_s: float
    input_lag_s: float
    sidpac: bool
    drag: bool
    bias: str
    ftr: FtrConfig | None = None
    rls_options: dict[str, Any] = field(default_factory=dict)

    @property
    def frame(self) -> str:
        return self.model.frame

    @property
    def axes(self) -> tuple[str, ...]:
        return tuple(a.axis for a in self.model.axes)

    @property
    def max_condition(self) -> float:
        if self.ftr is not None:
            return self.ftr.max_condition
        return float(self.rls_options.get("max_condition", 1e3))

    @property
    def forgetting_time_s(self) -> float:
        if self.forgetting >= 1.0:
            return math.inf
        return -self.sample_period_s / math.log(self.forgetting)

    def to_dict(self) -> dict[str, Any]:
        ftr = self.ftr
        return {
            "estimator": self.estimator,
            "frame": self.frame,
            "frame_from": self.frame_from,
            "axes": list(self.axes),
            "drag": self.drag,
            "parameters": list(self.model.parameter_names),
            "forgetting": self.forgetting,
            "forgetting_time_s": _json_float(self.forgetting_time_s),
            "sample_period_s": self.sample_period_s,
            "sample_period_from": self.sample_period_from,
            "publish_rate_hz": self.publish_rate_hz,
            "bins_hz": list(ftr.frequencies_hz) if ftr else None,
            "derivative": ftr.derivative if ftr else "slope6",
            "bias": self.bias,
            "bounds": ftr.bounds if ftr else RLS_BOUNDS,
            "sidpac": self.sidpac,
            "input_delay_s": self.input_delay_s,
            "input_lag_s": self.input_lag_s,
            "max_condition": self.max_condition,
        }


def median_sample_interval(log: FlightLog) -> float:
    """The log's median sample interval, s (dropped packets lengthen it slightly)."""
    if len(log) < 2:
        raise EstimateError(f"{log.source}: {len(log)} usable sample(s); need at least 2")
    return float(np.median(np.diff(log.t)))


def resolve_settings(options: EstimateOptions, log: FlightLog) -> tuple[Settings, list[str]]:
    """Complete the options from the log; returns the settings and notes on what was
    assumed. Raises ``EstimateError`` for settings the estimators refuse."""
    check_options(options)
    notes: list[str] = []
    if options.frame is not None:
        frame, frame_from = options.frame, "option"
        if log.frame is not None and log.frame != options.frame:
            notes.append(f"the log says frame {log.frame}; estimating with --frame "
                         f"{options.frame} as asked")
    elif log.frame is not None:
        frame, frame_from = log.frame, "log"
    else:
        frame, frame_from = "plus", "default"
        notes.append("the log does not say its frame; assuming plus (use --frame)")
    model = model_for(frame, drag=options.drag)
    if options.axes is not None:
        model = model.select(parse_axes(options.axes))

    if options.sample_period_s is not None:
        sample_period, period_from = float(options.sample_period_s), "option"
    else:
        sample_period, period_from = median_sample_interval(log), "log"

    common = dict(
        estimator=options.estimator,
        model=model,
        frame_from=frame_from,
        sample_period_s=sample_period,
        sample_period_from=period_from,
        publish_rate_hz=float(options.publish_rate_hz),
        input_delay_s=float(options.input_delay_s),
        input_lag_s=float(options.input_lag_s),
        sidpac=options.sidpac,
        drag=options.drag,
    )
    if options.estimator == "rls":
        forgetting = DEFAULT_FORGETTING if options.forgetting is None else options.forgetting
        bias = options.bias or "window_mean"
        rls_options = dict(
            forgetting=forgetting, sample_period_s=sample_period, bias=bias == "window_mean"
        )
        try:
            RecursiveLeastSquares(model, **rls_options)  # refuse bad settings now
        except ValueError as exc:
            raise EstimateError(f"RLS settings: {exc}") from None
        return Settings(forgetting=forgetting, bias=bias, rls_options=rls_options,
                        **common), notes

    overrides: dict[str, Any] = dict(
        sample_period_s=sample_period,
        input_delay_s=float(options.input_delay_s),
        input_lag_s=float(options.input_lag_s),
        max_gap_s=MAX_GAP_S,
    )
    # Explicit options win over the SIDPAC preset, so a preset can be varied one knob
    # at a time.
    for key, value in (
        ("forgetting", options.forgetting),
        ("derivative", options.derivative),
        ("bias", options.bias),
        ("bounds", options.bounds),
    ):
        if value is not None:
            overrides[key] = value
    bins = parse_bins(options.bins if options.bins is not None else DEFAULT_BINS)
    try:
        if options.sidpac:
            config = sidpac_config(bins, **overrides)
        else:
            overrides.setdefault("forgetting", DEFAULT_FORGETTING)
            config = FtrConfig(frequencies_hz=bins, **overrides)
    except ValueError as exc:
        hint = ""
        if "Nyquist" in str(exc):
            hint = f" (sample period {sample_period:g} s from the {period_from}; see --bins)"
        raise EstimateError(f"FTR settings: {exc}{hint}") from None
    return Settings(forgetting=config.forgetting, bias=config.bias, ftr=config, **common), notes


# -- estimation --------------------------------------------------------------------------
@dataclass(frozen=True)
class EstimateResult:
    """One estimation run over a log.

    history:          every published estimate (``FtrHistory`` or ``RlsHistory``).
    final:            the last published estimate of each axis.
    samples_used:     samples the estimator accepted (raw log samples for FTR, aligned
                      slope6 samples for RLS).
    samples_rejected: samples the estimator's own screening refused.
    notes:            what was assumed or cleaned, in words.
    """

    log: FlightLog
    settings: Settings
    history: FtrHistory | RlsHistory
    final: list[AxisEstimate]
    samples_used: int
    samples_rejected: int
    notes: tuple[str, ...] = ()

    @property
    def all_ok(self) -> bool:
        return all(e.ok for e in self.final)


def estimate(log: FlightLog, settings: Settings, progress: Progress = quiet) -> EstimateResult:
    """Run the chosen estimator over the whole log (raises ``EstimateError`` if the log
    is too short to publish a single estimate)."""
    publish_period = 1.0 / settings.publish_rate_hz
    if settings.ftr is not None:
        history: FtrHistory | RlsHistory = ftr_batch(
            settings.model, settings.ftr, log.t, log.signals,
            publish_period_s=publish_period, progress=progress,
        )
    else:
        actuator = (settings.input_delay_s, settings.input_lag_s, MAX_GAP_S)
        settled = settled_mask(log.t, *actuator)
        signals = actuator_batch(log.t, log.signals, *actuator)[settled]
        tau, aligned, accel, _ = slope6_batch(log.t[settled], signals, MAX_GAP_S)
        estimator = RecursiveLeastSquares(settings.model, **settings.rls_options)
        history = estimator.update_batch(tau, aligned, accel, publish_period, progress)
    if history.t.size == 0:
        raise EstimateError(
            f"{log.source}: too short to estimate ({len(log)} samples over "
            f"{log.duration_s:.3g} s; the slope needs 6 samples without a gap "
            f"over {MAX_GAP_S:g} s)"
        )
    notes = []
    # FTR publishes on its grid only, so a slow publish rate can end well before the log.
    unseen_s = log.t[-1] - history.t[-1]
    if unseen_s > 0.1:  # more than the slope lag and a 50 Hz publish step
        notes.append(f"the final estimate is at t = {history.t[-1]:.2f} s, {unseen_s:.2f} s "
                     f"before the end of the log (raise --publish-rate)")
    return EstimateResult(
        log=log,
        settings=settings,
        history=history,
        final=history.final(),
        samples_used=int(history.accepted_samples),
        samples_rejected=int(history.rejected_samples),
        notes=tuple(notes),
    )


# -- reporting ---------------------------------------------------------------------------
def _json_float(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def untrusted_reason(est: AxisEstimate, settings: Settings) -> str | None:
    """Why an axis's numbers must not be used, or None if its status is ok."""
    if est.status == "ok":
        return None
    if est.status == "warming_up":
        return "warming up: too little data for a fit"
    cond = "infinite" if not math.isfinite(est.condition) else f"{est.condition:.3g}"
    return (
        f"unexcited: condition number {cond} over the limit {settings.max_condition:g} "
        f"(no excitation, or the regressors move together)"
    )


POOR_RELATIVE_BOUND = 0.25  # a motor term whose 2 sigma exceeds this x |value|


def poorly_determined(est: AxisEstimate, model: RegressionModel) -> dict[str, float]:
    """Motor terms of a trusted axis whose 2-sigma bound exceeds ``POOR_RELATIVE_BOUND``
    of their magnitude, as {name: 2 sigma / |value|}. The fit is solvable (status ok)
    but says little: typical of a log flown without excitation."""
    if not est.ok:
        return {}
    out = {}
    regressors = model.axis(est.axis).regressors
    for name, regressor, v, sd in zip(est.parameters, regressors, est.values,
                                      est.sigmas, strict=True):
        if regressor in MOTOR_SIGNALS:
            rel = 2 * sd / abs(v) if v != 0 else math.inf
            if not rel <= POOR_RELATIVE_BOUND:
                out[name] = float(rel)
    return out


def _held_note(result: EstimateResult, axis_index: int) -> str:
    """What the values of an untrusted axis are: a held estimate or the prior."""
    status = result.history.status[axis_index]
    good = np.nonzero(status == "ok")[0]
    if good.size:
        return f"values held from the last good estimate at t = {result.history.t[good[-1]]:.2f} s"
    return "no good estimate at any time; values are the prior (zeros)"


def axis_warning(result: EstimateResult, axis_index: int) -> str | None:
    est = result.final[axis_index]
    reason = untrusted_reason(est, result.settings)
    if reason is None:
        return None
    return (f"{est.axis}: do not trust these numbers: {reason}; "
            f"{_held_note(result, axis_index)}")


def result_to_dict(result: EstimateResult) -> dict[str, Any]:
    """The ``--json`` document: strict JSON (infinities as null, see ``null_means``)."""
    log = result.log
    axes = {}
    for i, est in enumerate(result.final):
        axes[est.axis] = {
            "status": est.status,
            "trusted": est.ok,
            "warning": axis_warning(result, i),
            "t": est.t,
            "condition": _json_float(est.condition),
            "fit_error": _json_float(est.fit_error),
            "poorly_determined": {k: _json_float(v)
                                  for k, v in poorly_determined(
                                      est, result.settings.model).items()},
            "parameters": {
                name: {"value": float(v), "sigma": _json_float(s)}
                for name, v, s in zip(est.parameters, est.values, est.sigmas, strict=True)
            },
        }
    return {
        "log": {
            "source": log.source,
            "samples": len(log),
            "rejected_rows": log.rejected_rows,
            "duration_s": log.duration_s,
            "frame": log.frame,
            "median_sample_interval_s": float(np.median(np.diff(log.t)))
            if len(log) > 1 else None,
            "notes": list(log.notes),
        },
        "settings": result.settings.to_dict(),
        "samples_used": result.samples_used,
        "samples_rejected": result.samples_rejected,
        "estimates_published": int(result.history.t.size),
        "all_ok": result.all_ok,
        "axes": axes,
        "notes": list(result.notes),
        "null_means": NULL_MEANS,
    }


def history_columns(model: RegressionModel) -> list[str]:
    cols = ["t"]
    for a in model.axes:
        for p in a.parameters:
            cols += [p, f"{p}_sigma"]
    for a in model.axes:
        cols += [f"{a.axis}_status", f"{a.axis}_condition"]
    return cols


def write_history_csv(result: EstimateResult, path: str | Path) -> Path:
    """Write every published estimate: ``t``, each parameter and ``<name>_sigma``, each
    axis's ``<axis>_status`` and ``<axis>_condition``; ``inf`` where unbounded. Numbers
    are written exactly (repr), so the last row equals the ``--json`` final values."""
    path = Path(path)
    h = result.history
    model = result.settings.model
    n_axes = len(model.axes)
    columns: list[list[Any]] = [h.t.tolist()]
    for i in range(n_axes):
        for j in range(h.values[i].shape[1]):
            columns += [h.values[i][:, j].tolist(), h.sigmas[i][:, j].tolist()]
    for i in range(n_axes):
        columns += [h.status[i].tolist(), h.condition[i].tolist()]
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(history_columns(model))
        for row in zip(*columns, strict=True):
            writer.writerow([repr(v) if isinstance(v, float) else v for v in row])
    return path


def _fmt(value: float) -> str:
    return f"{value:.5g}" if math.isfinite(value) else "unbounded"


def format_report(result: EstimateResult) -> str:
    """The readable text: what was read and how, one table per axis, warnings, summary."""
    log, s = result.log, result.settings
    lines = [
        f"{log.source}: {len(log)} samples over {log.duration_s:.2f} s "
        f"({log.rejected_rows} rows rejected), frame {s.frame} ({s.frame_from})"
    ]
    lines += [f"  note: {n}" for n in (*log.notes, *result.notes)]
    window = ("no forgetting" if not math.isfinite(s.forgetting_time_s)
              else f"{s.forgetting_time_s:.3g} s window")
    period = f"T_s {s.sample_period_s:.4g} s ({s.sample_period_from})"
    if s.ftr is not None:
        bins = s.ftr.frequencies_hz
        how = (f"FTR{' (SIDPAC preset)' if s.sidpac else ''}: lambda {s.forgetting:g} "
               f"({window}), {period}, {len(bins)} bins {min(bins):g}-{max(bins):g} Hz, "
               f"{s.ftr.derivative}, bias {s.ftr.bias}, {s.ftr.bounds} bounds")
    else:
        how = (f"RLS: lambda {s.forgetting:g} ({window}), {period}, slope6, "
               f"bias {s.bias}, {RLS_BOUNDS} bounds")
    if s.input_delay_s or s.input_lag_s:
        how += f", actuator delay {s.input_delay_s:g} s lag {s.input_lag_s:g} s"
    lines.append(how)
    warnings, vague = [], []
    for i, est in enumerate(result.final):
        cond = "inf" if not math.isfinite(est.condition) else f"{est.condition:.3g}"
        fit = _fmt(est.fit_error)
        lines += [
            "",
            f"{est.axis}: {est.status}  (t = {est.t:.2f} s, condition {cond}, "
            f"fit error {fit} rad/s^2)",
            f"  {'parameter':<10} {'estimate':>12} {'±2σ':>12}",
        ]
        for name, v, sd in zip(est.parameters, est.values, est.sigmas, strict=True):
            lines.append(f"  {name:<10} {v:>12.5g} {_fmt(2 * sd):>12}")
        warning = axis_warning(result, i)
        if warning:
            lines.append(f"  WARNING: {warning}")
            warnings.append(est.axis)
        poor = poorly_determined(est, s.model)
        if poor:
            terms = ", ".join(f"{k} ±{100 * v:.0f} %" for k, v in poor.items())
            lines.append(f"  note: poorly determined ({terms} at 2σ, over "
                         f"{100 * POOR_RELATIVE_BOUND:.0f} %): the log has little "
                         f"excitation for this axis")
            vague.append(est.axis)
    ok = [e.axis for e in result.final if e.ok]
    summary = (f"summary: {len(ok)} of {len(result.final)} axes ok "
               f"({result.samples_used} samples used, {result.samples_rejected} rejected, "
               f"{result.history.t.size} estimates published)")
    if warnings:
        summary += f"; NOT trustworthy: {', '.join(warnings)}"
    if vague:
        summary += f"; poorly determined: {', '.join(vague)}"
    lines += ["", summary]
    return "\n".join(lines)


# -- the command -------------------------------------------------------------------------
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


def run(options: EstimateOptions, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """``gcs estimate``: 0 when the run completed (whatever the axes' status; the output
    says which to trust), 2 on a user error (one line on ``err``), 130 if interrupted."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        check_options(options)
        if options.csv_path:
            _check_output_path(options.csv_path)
        log = read_log(options.log_path)
        settings, notes = resolve_settings(options, log)
        with progress_bar("gcs estimate", stream=err) as progress:
            result = estimate(log, settings, progress)
        result = replace(result, notes=(*notes, *result.notes))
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
    try:
        print(text, file=out)
        out.flush()
    except BrokenPipeError:
        # The reader went away (``| head``); the run itself succeeded. Point stdout at
        # devnull so the interpreter's final flush does not raise again.
        if out is sys.stdout:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if options.csv_path:
        print(f"wrote {options.csv_path} ({result.history.t.size} rows)", file=err)
    return 0


__all__ = [
    "ESTIMATORS",
    "EstimateError",
    "EstimateOptions",
    "EstimateResult",
    "Settings",
    "check_options",
    "estimate",
    "format_report",
    "parse_axes",
    "parse_bins",
    "resolve_settings",
    "result_to_dict",
    "run",
    "write_history_csv",
]
