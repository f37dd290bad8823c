"""A session's report and archive, made from its recorded folder.

Everything comes from the files the recording wrote (``gcs.server.recording``), so
the same archive can be made while the session runs, after it stopped, or after it
was killed: the report lists the final estimates (the last row of ``estimates.csv``),
the change events and the operator's actions (``events.jsonl``); the figure draws
every motor-effectiveness estimate over the whole session. A live session adds what
only it knows (the link, the sample count) as ``live``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gcs.estimator.model import FRAMES, RegressionModel, model_for
from gcs.server.recording import ESTIMATES, EVENTS, TLOG, read_settings
from gcs.server.state import SOURCES

REPORT = "report.md"
FIGURE = "estimates.png"


def read_estimates(folder: Path) -> dict[str, np.ndarray]:
    """``estimates.csv`` as columns (NaN where a source had no trusted value)."""
    path = folder / ESTIMATES
    if not path.is_file():
        return {}
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        return {}
    header, body = rows[0], rows[1:]
    columns: dict[str, list[float]] = {name: [] for name in header}
    for row in body:
        if len(row) != len(header):
            continue  # a line cut short by a crash
        for name, cell in zip(header, row, strict=True):
            try:
                columns[name].append(float(cell) if cell else math.nan)
            except ValueError:
                columns[name].append(math.nan)
    return {name: np.array(values) for name, values in columns.items()}


def read_events(folder: Path) -> list[dict]:
    """``events.jsonl`` (a last line cut short by a crash is skipped)."""
    path = folder / EVENTS
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def _final_estimates(columns: Mapping[str, np.ndarray], model: RegressionModel) -> list[str]:
    lines = []
    for source in SOURCES:
        for axis in model.axes:
            terms = []
            for name in axis.parameters:
                values = columns.get(f"{source}.{name}")
                sigmas = columns.get(f"{source}.{name}.sd")
                if values is None or not np.isfinite(values).any():
                    continue
                last = int(np.nonzero(np.isfinite(values))[0][-1])
                sd = float(sigmas[last]) if sigmas is not None else math.nan
                bound = f"{2 * sd:.2g}" if math.isfinite(sd) else "?"
                terms.append(f"{name} {values[last]:.4g} ± {bound}")
            if terms:
                lines.append(f"- {source} {axis.axis}: {', '.join(terms)}")
    return lines


def report_markdown(folder: Path, model: RegressionModel,
                    live: Mapping[str, Any] | None = None) -> str:
    """The session's report (markdown) from its folder."""
    columns = read_estimates(folder)
    events = read_events(folder)
    t = columns.get("t")
    lines = ["# Session report", ""]
    if live:
        lines += [f"- {k}: {v}" for k, v in live.items()]
    if t is not None and t.size:
        lines.append(f"- estimates recorded: {t.size} rows, vehicle time "
                     f"{t[0]:.1f}-{t[-1]:.1f} s")
    lines += ["", "## Final estimates (±2σ)", ""]
    lines += _final_estimates(columns, model) or ["- none trusted"]
    lines += ["", "## Change events", ""]
    changes = [e["change"] for e in events if "change" in e]
    lines += [f"- {c.get('source')}: {c.get('text')}" for c in changes] or ["- none"]
    lines += ["", "## Operator actions", ""]
    actions = [(e.get("wall_time_s"), e["operator"]) for e in events if "operator" in e]
    lines += [f"- {time.strftime('%H:%M:%S', time.gmtime(w or 0))} {a.get('who')} "
              f"{a.get('action')} {a.get('request')}: "
              f"{'ok' if a.get('ok') else 'refused'}, {a.get('message')}"
              for w, a in actions] or ["- none"]
    return "\n".join(lines) + "\n"


def figure_png(folder: Path, model: RegressionModel) -> bytes | None:
    """Every motor-effectiveness estimate over the session (None: nothing trusted)."""
    columns = read_estimates(folder)
    t = columns.get("t")
    if t is None or not t.size:
        return None
    curves = []
    for p in model.motor_parameters:
        for source, style in (("station", "-"), ("onboard", "--")):
            y = columns.get(f"{source}.{p}")
            if y is not None and np.isfinite(y).any():
                curves.append((y, style, f"{source} {p}"))
    if not curves:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    for y, style, label in curves:
        ax.plot(t, y, style, label=label)
    ax.set_xlabel("vehicle time [s]")
    ax.set_ylabel("effectiveness [rad/s² per µs]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=4)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def write_archive(folder: str | Path, path: str | Path, model: RegressionModel,
                  live: Mapping[str, Any] | None = None) -> Path:
    """Zip the session folder with its report and figure; returns the archive's path."""
    folder, path = Path(folder), Path(path)
    report = report_markdown(folder, model, live)
    figure = figure_png(folder, model)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for item in sorted(folder.iterdir()):
            if item.is_file() and item.resolve() != path.resolve():
                archive.write(item, item.name)
        archive.writestr(REPORT, report)
        if figure is not None:
            archive.writestr(FIGURE, figure)
    return path


def export_session(folder: str | Path, out: str | Path | None = None) -> Path:
    """The archive of a recorded session folder (``gcs export``), whatever state the
    session ended in; ``out`` defaults to ``<folder>.zip`` beside it. ValueError when
    ``folder`` is not a session folder."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder")
    if not any((folder / name).is_file() for name in (TLOG, ESTIMATES, EVENTS)):
        raise ValueError(f"{folder}: no recorded session here (no {TLOG}, {ESTIMATES} "
                         f"or {EVENTS})")
    settings = read_settings(folder) or {}
    frame = settings.get("frame") if settings.get("frame") in FRAMES else "plus"
    out = Path(out) if out is not None else folder.parent / f"{folder.name}.zip"
    return write_archive(folder, out, model_for(frame))
