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
                   "learning": "estimation start", "recovery": "failure"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, no screen
    import matplotlib.pyplot as plt

    return plt


def write_report(result: ScenarioResult, out_dir: Path, figures: bool = True) -> list[Path]:
    """Write ``metrics.json``, the flight's telemetry as ``telemetry.csv`` (gyro and
    motor commands as the vehicle reports them, readable by ``gcs estimate``) and
    (optionally) the figures; return the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "metrics.json"]
    written[0].write_text(json.dumps(
        {"scenario": result.name, "seed": result.seed, "events": list(result.events),
         "metrics": jsonable(result.metrics)}, indent=2) + "\n")
    written.append(write_telemetry_csv(result, out_dir / "telemetry.csv"))
    if figures:
        written += _parameter_figures(result, out_dir)
        if result.name in ("failure", "learning", "recovery"):
            written.append(_rate_figure(result, out_dir))
    return written


def write_telemetry_csv(result: ScenarioResult, path: Path) -> Path:
    """The flight as a ``t,p,q,r,u1..u4`` log (``gcs.logs``)."""
    from gcs.logs import write_csv_log

    log = result.record.flight_log(f"scenario {result.name}, seed {result.seed}")
    return write_csv_log(log, path)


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
    axis = result.metrics["axis"] if result.name in ("failure", "recovery") else "pitch"
    t = a["t"] - t_ref
    sel = (t >= -2.0) & (t <= 8.0)
    fig, ax = plt.subplots(figsize=(7.5, 2.8))
    ax.plot(t[sel], a["rates"][sel, AXES.index(axis)], lw=0.9)
    for when in rec.marks.values():
        ax.axvline(when - t_ref, color="gray", lw=0.6)
    ax.set_xlim(-2.0, 8.0)
    ax.set_xlabel(f"time from {_REFERENCE_MARK[result.name]} [s]")
    ax.set_ylabel(f"{axis} rate [rad/s]")
    ax.set_title(f"{result.name} flight, {axis} rate (seed {result.seed})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out_dir / f"{result.name}_{axis}_rate.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- the command ---------------------------------------------------------------------
def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:+.2f} %"


def _secs(x: float | None) -> str:
    return "never" if x is None else f"{x:.2f} s"


def summary_lines(result: ScenarioResult) -> list[str]:
    """The headline figures of one run, beside the paper's."""
    m = result.metrics
    lines = [f"scenario {result.name}, seed {result.seed}"]
    if result.name == "normal":
        lines.append("  error at 20 s:  " + "  ".join(
            f"{p} {_pct(v)}" for p, v in m["error_at_20s"].items()))
        lines.append("  90 % convergence: " + "  ".join(
            f"{p} {_secs(v)}" for p, v in m["convergence_90_s"].items()))
        cov = m["coverage_2sigma_after_10s"]
        lines.append("  2-sigma band holds the truth (after 10 s): " + "  ".join(
            f"{p} {100 * v:.0f} %" for p, v in cov.items() if not p.startswith("By")))
        att = m["attitude_std_deg"]
        lines.append(
            "  attitude std, deg (roll/pitch/yaw): excited "
            + "/".join(f"{v:.2f}" for v in att["excited"].values())
            + ", unexcited " + "/".join(f"{v:.2f}" for v in att["unexcited"].values())
            + f"   (paper roll: {att['paper_roll_excited']} at A = 40 vs "
              f"{att['paper_roll_unexcited']} without)")
        lines.append(f"  change alarms (false): {m['false_alarms']}")
    elif result.name == "failure":
        lines.append(f"  cut: motor {m['motor']} ({m['failed_parameter']}, {m['axis']}), "
                     f"new value {m['new_value']:.4f}")
        lines.append(f"  detected after {_secs(m['detection_delay_s'])}: {m['reported']}")
        lines.append(f"  0.5 s after the cut: motor {m['motor']} effectiveness "
                     f"{_pct(m['relative_change_at_0.5s'])} (cut: -30 %)")
        lines.append(f"  {m['failed_parameter']} within 10 % of its new value after "
                     f"{_secs(m['convergence_10pct_s'])} (paper: {m['paper_convergence_s']} s "
                     "incl. a 1 s delay); error 0.5 s after the cut "
                     f"{_pct(m['error_at_0.5s'])}")
        lines.append("  nominal motor undershoot: " + "  ".join(
            f"{p} {100 * v:.1f} %" for p, v in m["nominal_undershoot"].items())
            + "   (paper: 10 %)")
        r = m["rate_std_rad_s"]
        lines.append(f"  {m['axis']} rate std, rad/s: before {r['before_cut']:.3f}, first 2 s "
                     f"{r['first_2s_after']:.3f}, 4-8 s after {r['4_to_8s_after']:.3f}; "
                     f"largest excursion {m['max_attitude_excursion_deg']:.1f} deg")
        lines.append(f"  false alarms before the cut: {m['false_alarms_before_cut']}")
    elif result.name == "recovery":
        lines.append(f"  cut then cleared: motor {m['motor']} ({m['axis']})")
        lines += [f"  event: {e}" for e in m["events"]] or ["  no event"]
        lines.append(f"  recovery named as motor {m['motor']}'s: "
                     f"{'yes' if m['recovery_named'] else 'NO'}"
                     + (f", known {_secs(m['recovery_alarm_delay_s'])} after the clear"
                        if m["recovery_named"] else ""))
        others = m["other_motor_named"]
        lines.append(f"  another motor named: {', '.join(map(str, others)) if others else 'none'}")
        lines.append("  unchanged terms outside their 2-sigma band after the cut: " + "  ".join(
            f"{p} {100 * v:.1f} % of the time" for p, v in m["unchanged_outside_2sigma"].items()
            if v is not None))
        lines.append("  their worst error after the cut: " + "  ".join(
            f"{p} {100 * v:.1f} %" for p, v in m["unchanged_worst_error"].items()
            if v is not None))
    else:
        lines.append(f"  NDI started at {m['initial_scale']:g} x B")
        lines.append("  90 % convergence after estimation start: " + "  ".join(
            f"{p} {_secs(v)}" for p, v in m["convergence_90_s"].items())
            + f"   (paper: {m['paper_convergence_s']} s)")
        lines.append("  settled for good within 10 %: " + "  ".join(
            f"{p} {_secs(v)}" for p, v in m["settled_10pct_s"].items()))
        lines.append("  ... of the model the NDI flies: " + "  ".join(
            f"{p} {_secs(v)}" for p, v in m["ndi_convergence_90_s"].items()))
        for axis, kinds in m["rate_oscillation_rad_s"].items():
            total, ringing = kinds["total"], kinds["above_excitation"]
            lines.append(
                f"  {axis} rate std, rad/s: before {total['before']:.3f}, after "
                f"{total['after']:.3f} ({total['reduction']:.2f}x; paper 3x); "
                f"above the excitation band: {ringing['before']:.3f} -> "
                f"{ringing['after']:.3f} ({ringing['reduction']:.1f}x)")
    return lines


def spread_table(summary: dict, keys: list[str] | None = None) -> list[str]:
    """Rows of a Monte Carlo summary (``scenarios.summarize``): median, 10th and 90th
    percentile, the worst run (largest magnitude) and how many runs had no value."""
    rows = [f"  {'metric':<44} {'median':>9} {'p10':>9} {'p90':>9} {'worst':>9} {'never':>6}"]
    for key in keys if keys is not None else list(summary):
        entry = summary.get(key)
        if entry is None:
            continue
        if "median" not in entry:
            rows.append(f"  {key:<44} {'':>9} {'':>9} {'':>9} {'':>9} {entry['missing']:>6}")
            continue
        worst = entry["max"] if abs(entry["max"]) >= abs(entry["min"]) else entry["min"]
        rows.append(f"  {key:<44} {entry['median']:>9.4g} {entry['p10']:>9.4g} "
                    f"{entry['p90']:>9.4g} {worst:>9.4g} {entry['missing']:>6}")
    return rows


def unknown_vehicle_lines(truth: dict, out_dir: Path) -> list[str]:
    """What ``gcs scenario unknown`` says of one drawn vehicle: its truth (what an
    estimate of it is scored against) and its flight."""
    exc = truth["excitation"]
    if exc["kind"] == "sweep":
        band = exc["band_hz"]
        excitation = f"pilot sweeps {band[0]:g}-{band[1]:g} Hz on the {exc['injection']} setpoint"
    elif exc["kind"] == "chirp":
        excitation = (f"SYSTEMID chirp {exc['sid_f_start_hz']:g}-{exc['sid_f_stop_hz']:g} Hz, "
                      f"SID_AXIS {exc['sid_axis']}")
    else:
        excitation = exc["kind"]
    gains = truth["gains"]
    tune = gains if isinstance(gains, str) else (
        f"Kp {gains['NDI_KP_RP']:g}, Kd {gains['NDI_KD_RP']:g}, Ki {gains['NDI_KI_RP']:g}")
    flight = truth["flight"]
    rms = flight["command_rms_us"]
    lines = [
        f"vehicle {truth['name']} (seed {flight['seed']})",
        f"  {truth['frame']} frame, loop/IMU/log {truth['rate_hz']:g} Hz; motors "
        f"{1e3 * truth['motor_lag_s']:.1f} ms lag, {1e3 * truth['motor_delay_s']:.1f} ms "
        f"delay ({1e3 * truth['effective_delay_s']:.1f} ms from a logged command, with the "
        "hold's half tick)",
        "  truth: " + "  ".join(f"{p} {v:.5g}" for p, v in truth["parameters"].items()),
        f"  excitation: {excitation}; rate loop {tune}",
        f"  flight: {flight['duration_s']:.1f} s, {flight['samples']} samples; command RMS "
        "in band " + ", ".join(f"{a} {v['in_band']:.1f} us" for a, v in rms.items())
        + f"; motors at a limit {100 * flight['saturated_fraction']:.1f} % of the time",
        f"  logs in {out_dir}/: " + ", ".join(
            f for f in (flight["files"]["csv"], flight["files"]["tlog"], "truth.json") if f),
    ]
    return lines


def run_unknown_command(seed: int, runs: int, out: Path | None, as_json: bool,
                        duration_s: float | None = None) -> int:
    """``gcs scenario unknown``: vehicles drawn at random (``draw_unknown_vehicle``,
    seeds ``seed`` ..), each flown headless into its logs, its truth printed."""
    import numpy as np

    from gcs.progress import progress_bar
    from gcs.sim.vehicles import draw_unknown_vehicle, fly_vehicle

    out = out or Path("runs") / (f"unknown-seed{seed}" if runs == 1
                                 else f"unknown-{runs}x-seed{seed}")
    truths, lines = [], []
    with progress_bar(f"unknown x{runs}") as progress:
        for k, s in enumerate(range(seed, seed + runs)):
            description = draw_unknown_vehicle(np.random.default_rng(s),
                                               name=f"unknown-{s}")
            where = out if runs == 1 else out / f"vehicle-{s}"
            flight = fly_vehicle(description, where, seed=s, duration_s=duration_s)
            truths.append(flight.truth)
            lines += unknown_vehicle_lines(flight.truth, where)
            if progress:
                progress(k + 1, runs)
    if as_json:
        print(json.dumps(truths[0] if runs == 1 else truths, indent=2))
    else:
        print("\n".join(lines))
    return 0


def run_command(name: str, seed: int, runs: int, out: Path | None, figures: bool,
                as_json: bool, options: dict) -> int:
    """``gcs scenario``: one run (figures + metrics) or a Monte Carlo over seeds."""
    import sys

    from gcs.progress import progress_bar
    from gcs.sim.scenarios import monte_carlo, run

    if name == "unknown":
        return run_unknown_command(seed, runs, out, as_json, options.get("duration_s"))
    if runs > 1:
        out = out or Path("runs") / f"montecarlo-{name}-{runs}x-seed{seed}"
        with progress_bar(f"{name} x{runs}") as progress:
            summary = monte_carlo(name, list(range(seed, seed + runs)), progress=progress,
                                  **options)
        out.mkdir(parents=True, exist_ok=True)
        path = out / "summary.json"
        path.write_text(json.dumps(jsonable(summary), indent=2) + "\n")
        if as_json:
            print(json.dumps(jsonable(summary["summary"]), indent=2))
        else:
            print(f"scenario {name}: {runs} runs, seeds {seed}..{seed + runs - 1}")
            print("\n".join(spread_table(summary["summary"])))
        print(f"summary written to {path}", file=sys.stderr)
        return 0
    result = run(name, seed, **options)
    out = out or Path("runs") / f"scenario-{name}-seed{seed}"
    written = write_report(result, out, figures=figures)
    if as_json:
        print(json.dumps({"scenario": name, "seed": seed, "events": list(result.events),
                          "metrics": jsonable(result.metrics)}, indent=2))
    else:
        print("\n".join(summary_lines(result)))
    print(f"metrics and figures in {out}/: " + ", ".join(p.name for p in written),
          file=sys.stderr if as_json else sys.stdout)
    return 0
