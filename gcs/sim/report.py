"""Scenario output: paper-style figures (Figs. 2-9) and the metrics file.

Each parameter figure shows, like the paper's, the real-time estimate, its +/-2 sigma
error band, the truth (the simulated vehicle's model, cut after a fault) and the
90 % convergence band (truth +/- 10 %). Rate figures show the body rate about the
scenario's axis around the event, as Figs. 7 and 9.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from gcs.estimator.model import AXES
from gcs.sim.scenarios import CONVERGENCE_BAND, ScenarioResult

_REFERENCE_MARK = {"normal": "estimation start", "failure": "failure",
                   "learning": "estimation start"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, no screen
    import matplotlib.pyplot as plt

    return plt


def write_report(result: ScenarioResult, out_dir: Path, figures: bool = True) -> list[Path]:
    """Write ``metrics.json`` and (optionally) the figures; return the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "metrics.json"]
    written[0].write_text(json.dumps(
        {"scenario": result.name, "seed": result.seed, "events": list(result.events),
         "metrics": jsonable(result.metrics)}, indent=2) + "\n")
    if figures:
        written += _parameter_figures(result, out_dir)
        if result.name in ("failure", "learning"):
            written.append(_rate_figure(result, out_dir))
    return written


def jsonable(value):
    """Metrics as JSON: numpy scalars to floats, inf/NaN to None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _axes_to_plot(result: ScenarioResult) -> tuple[str, ...]:
    if result.name == "failure":
        return (result.metrics["axis"],)
    if result.name == "learning":
        return ("roll", "pitch")
    return AXES


def _parameter_figures(result: ScenarioResult, out_dir: Path) -> list[Path]:
    plt = _pyplot()
    rec = result.record
    a = rec.arrays()
    t_ref = rec.marks.get(_REFERENCE_MARK[result.name], 0.0)
    t = a["est_t"] - t_ref
    written = []
    names = rec.model.parameter_names
    for axis in _axes_to_plot(result):
        params = rec.model.axis(axis).parameters
        fig, axs = plt.subplots(len(params), 1, sharex=True, figsize=(7.5, 2.0 * len(params)))
        for ax, p in zip(np.atleast_1d(axs), params, strict=True):
            j = names.index(p)
            est, sd, truth = a["est_values"][:, j], a["est_sigmas"][:, j], a["truth"][:, j]
            finite = np.isfinite(sd)
            lo = np.where(finite, est - 2 * sd, np.nan)
            hi = np.where(finite, est + 2 * sd, np.nan)
            ax.fill_between(t, lo, hi, color="tab:blue", alpha=0.2, lw=0, label="±2σ bound")
            ax.plot(t, est, color="tab:blue", lw=1.2, label="real-time est.")
            ax.plot(t, truth, "k--", lw=1.0, label="truth")
            band = CONVERGENCE_BAND * np.abs(truth)
            ax.plot(t, truth - band, ":", color="tab:green", lw=0.8, label="90 % convergence")
            ax.plot(t, truth + band, ":", color="tab:green", lw=0.8)
            if result.name == "learning":
                ax.plot(t, a["ndi_values"][:, j], color="tab:orange", lw=1.0, label="NDI model")
            unit = "1/s" if p.startswith("A") else "rad/s²/µs"
            ax.set_ylabel(f"{p} [{unit}]")
            span = np.nanmax(np.abs(truth)) if np.any(truth) else 1.0
            ax.set_ylim(np.nanmin(truth) - 1.5 * span, np.nanmax(truth) + 1.5 * span)
            for when in rec.marks.values():
                ax.axvline(when - t_ref, color="gray", lw=0.6)
            ax.grid(alpha=0.3)
        axs_list = np.atleast_1d(axs)
        axs_list[0].legend(loc="upper right", fontsize=7, ncol=2)
        axs_list[0].set_title(f"{result.name} flight, {axis} parameters (seed {result.seed})")
        axs_list[-1].set_xlabel(f"time from {_REFERENCE_MARK[result.name]} [s]")
        fig.tight_layout()
        path = out_dir / f"{result.name}_{axis}_parameters.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _rate_figure(result: ScenarioResult, out_dir: Path) -> Path:
    plt = _pyplot()
    rec = result.record
    a = rec.arrays()
    t_ref = rec.marks.get(_REFERENCE_MARK[result.name], 0.0)
    axis = result.metrics["axis"] if result.name == "failure" else "pitch"
    t = a["t"] - t_ref
    sel = (t >= -2.0) & (t <= 8.0)
    fig, ax = plt.subplots(figsize=(7.5, 2.8))
    ax.plot(t[sel], a["rates"][sel, AXES.index(axis)], lw=0.9)
    for when in rec.marks.values():
        ax.axvline(when - t_ref, color="gray", lw=0.6)
    ax.set_xlabel(f"time from {_REFERENCE_MARK[result.name]} [s]")
    ax.set_ylabel(f"{axis} rate [rad/s]")
    ax.set_title(f"{result.name} flight, {axis} rate (seed {result.seed})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out_dir / f"{result.name}_{axis}_rate.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
