"""What ``gcs estimate`` prints and writes: the readable report, the ``--json``
document and the ``--csv`` history. Each axis carries its verdict
(``gcs.estimator.verdict``): an axis that must not be trusted says so and why, in
every format; infinite sigmas (and condition numbers) are JSON ``null``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from gcs.estimate.options import RLS_BOUNDS, json_float
from gcs.estimate.pipeline import EstimateResult
from gcs.estimator.model import RegressionModel
from gcs.estimator.verdict import POOR_RELATIVE_BOUND, Verdict, axis_verdict

NULL_MEANS = (
    "null stands for an infinite sigma, condition number or fit error: the data cannot "
    "bound it (the axis status says why)"
)


def _held_note(result: EstimateResult, axis_index: int) -> str:
    """What the values of an untrusted axis are: the identification's fit, a held
    estimate or the prior."""
    final = result.final[axis_index]
    if final.identification is not None and final.identification.fit is not None:
        return "values are the identification's fit over the excited stretches, unbounded"
    status = result.history.status[axis_index]
    good = np.nonzero(status == "ok")[0]
    if good.size:
        return f"values held from the last good estimate at t = {result.history.t[good[-1]]:.2f} s"
    return "no good estimate at any time; values are the prior (zeros)"


def verdict_of(result: EstimateResult, axis_index: int) -> Verdict:
    return axis_verdict(result.final[axis_index], result.settings.model,
                        result.settings.max_condition)


def axis_warning(result: EstimateResult, axis_index: int) -> str | None:
    verdict = verdict_of(result, axis_index)
    if verdict.usable:
        return None
    return (f"{verdict.axis}: do not trust these numbers: {verdict.word}: "
            f"{'; '.join(verdict.reasons)}; {_held_note(result, axis_index)}")


def identification_to_dict(report: Any) -> dict[str, Any]:
    """One axis's identification (``gcs.estimator.identify.AxisIdentification``) as
    JSON: its excitation (stretches, band), fit quality, what the data left undetermined
    or assumed, the damping's check, the motor combinations."""
    ex = report.excitation
    band = ex.band_range_hz
    quality = report.quality
    damping = report.damping
    return {
        "excited": ex.excited,
        "reason": ex.reason or None,
        "stretches_s": [list(s) for s in ex.stretches],
        "activity_ratio": json_float(ex.ratio),
        "band_hz": list(band) if band else None,
        "band_bins": len(ex.band_hz),
        "explained_held_out": (json_float(quality.explained) if quality is not None
                               and quality.explained is not None else None),
        "folds": quality.folds if quality is not None else 0,
        "residual_flatness": (json_float(quality.flatness) if quality is not None
                              and quality.flatness is not None else None),
        "undetermined": list(report.undetermined),
        "assumed_symmetric": list(report.assumed),
        "against_frame": list(report.sign_problems),
        "damping": None if damping is None else {
            "name": damping.name, "value": json_float(damping.value),
            "sigma": json_float(damping.sigma), "unphysical": damping.unphysical,
            "undetermined": damping.undetermined,
            "without_it": ({n: {"value": json_float(v), "sigma": json_float(sd)}
                            for n, v, sd in zip(damping.without.parameters,
                                                damping.without.values,
                                                damping.without.sigmas, strict=True)}
                           if damping.without is not None else None),
            "effect_on_motors": {k: json_float(v)
                                 for k, v in damping.effect_on_motors.items()}},
        "combinations": [{"name": c.name, "value": json_float(c.value),
                          "sigma": json_float(c.sigma)} for c in report.combinations],
    }


def actuator_to_dict(result: EstimateResult) -> dict[str, Any] | None:
    """The identified actuator's fit (None when not identified): the axes it pooled and
    the correlation of lag and delay."""
    ident = result.identification
    fit = ident.actuator_fit if ident is not None else None
    if fit is None:
        return None
    return {"axes": list(fit.axes), "lag_s": fit.actuator.lag_s,
            "lag_sd_s": fit.actuator.lag_sd_s, "delay_s": fit.actuator.delay_s,
            "delay_sd_s": fit.actuator.delay_sd_s, "correlation": json_float(fit.correlation),
            "determined": fit.determined, "used": ident.actuator == fit.actuator}


def _history_final(result: EstimateResult, axis_index: int) -> dict[str, Any] | None:
    """The history's last estimate of an axis (the FTR's or RLS's, with its window: what
    a live station would show at the log's end), where the final estimate is another's
    (an identified log's); None when they are the same."""
    if result.identification is None or result.history.t.size == 0:
        return None
    h = result.history
    est = result.final[axis_index]
    return {"t": float(h.t[-1]), "status": str(h.status[axis_index][-1]),
            "condition": json_float(h.condition[axis_index][-1]),
            "parameters": {name: {"value": float(v), "sigma": json_float(sd)}
                           for name, v, sd in zip(est.parameters, h.values[axis_index][-1],
                                                  h.sigmas[axis_index][-1], strict=True)}}


def result_to_dict(result: EstimateResult) -> dict[str, Any]:
    """The ``--json`` document: strict JSON (infinities as null, see ``null_means``)."""
    log = result.log
    axes = {}
    for i, est in enumerate(result.final):
        verdict = verdict_of(result, i)
        axes[est.axis] = {
            "status": est.status,
            "usable": verdict.usable,
            "trusted": verdict.usable,
            "verdict": verdict.word,
            "reasons": list(verdict.reasons),
            "warning": axis_warning(result, i),
            "t": est.t,
            "condition": json_float(est.condition),
            "fit_error": json_float(est.fit_error),
            "poorly_determined": {k: json_float(v)
                                  for k, v in verdict.poorly_determined.items()},
            "parameters": {
                name: {"value": float(v), "sigma": json_float(s)}
                for name, v, s in zip(est.parameters, est.values, est.sigmas, strict=True)
            },
            "identification": (identification_to_dict(est.identification)
                               if est.identification is not None else None),
            "history_final": _history_final(result, i),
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
        "actuator_identification": actuator_to_dict(result),
        "samples_used": result.samples_used,
        "samples_rejected": result.samples_rejected,
        "estimates_published": int(result.history.t.size),
        "all_ok": result.all_ok,
        "all_usable": all(verdict_of(result, i).usable for i in range(len(result.final))),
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
    window = ("no forgetting" if not math.isfinite(s.window_s)
              else f"{s.window_s:.3g} s window, lambda {s.forgetting:.6g} per sample")
    period = f"T_s {s.sample_period_s:.4g} s ({s.sample_period_from})"
    if s.ftr is not None:
        bins = s.ftr.frequencies_hz
        how = (f"FTR{' (SIDPAC preset)' if s.sidpac else ''}: {window}, {period}, "
               f"{len(bins)} bins {min(bins):g}-{max(bins):g} Hz, "
               f"{s.ftr.derivative}, bias {s.ftr.bias}, {s.ftr.bounds} bounds")
    else:
        how = (f"RLS: {window}, {period}, slope6, "
               f"bias {s.bias}, {RLS_BOUNDS} bounds")
    how += f", actuator {s.actuator.describe()}"
    lines.append(how)
    fit = result.identification.actuator_fit if result.identification is not None else None
    if fit is not None:
        lines.append(f"  actuator identified from {', '.join(fit.axes)}: "
                     f"{fit.actuator.describe()}, lag and delay correlated "
                     f"{fit.correlation:+.2f}" + ("" if result.identification.actuator
                                                   == fit.actuator else " (not used: see notes)"))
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
        report = est.identification
        if report is not None:
            ex = report.excitation
            if ex.stretches:
                spans = ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in ex.stretches)
                band = ex.band_range_hz
                lines.append(f"  excited {spans}" + (
                    f"; band {band[0]:g}-{band[1]:g} Hz ({len(ex.band_hz)} bins)" if band
                    else ""))
            lines += [f"  note: {n}" for n in report.notes()]
        warning = axis_warning(result, i)
        if warning:
            lines.append(f"  WARNING: {warning}")
            warnings.append(est.axis)
        poor = verdict_of(result, i).poorly_determined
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


