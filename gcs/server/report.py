"""A session's report and archive, made from its recorded folder only.

Everything comes from the files the recording wrote (``gcs.server.recording``), so the
same archive is made while the session runs, after it stopped, or after it was killed
(``gcs export SESSION_DIR``):

- ``estimates.csv``: every estimate with its sigma over the whole session;
- ``events.jsonl``: change events (every revision; the last one of each id is its
  final state), the operator's actions (and the notices the station gave: a reboot, a
  pushed model replaced), the vehicle's reboots (``reboot``: when and why the station
  saw one, what it undid, then what the re-read found), the test cards run (``card``:
  each run's record as each step ended; the last one of each run id is its outcome),
  the link lost and restored, and the recording's gaps (``recording``: where the disk
  refused it, ``gcs.server.recording``);
- ``params_before.json`` / ``params_after.json``: the vehicle's parameters when first
  known and at the end;
- ``settings.json`` (when present): how the station estimated;
- ``telemetry.tlog``: read for two things only: the wall-clock time of the vehicle's
  HIGHRES_IMU samples (to place the operator's actions, stamped in wall time, on the
  vehicle-time axis) and the vehicle's ``NDI_*`` model-term PARAM_VALUE answers (the
  flown model over time: what a push or the adaptive mode changed, and when), read as
  every PARAM_VALUE is read back (``gcs.logs.tlog_parameters``: by its declared type).

The archive holds the folder's files and:

- ``report.html``: the report a flight-test engineer sends a colleague, one
  self-contained file (figures embedded): the session in numbers, final estimates
  ±2σ against the model flown before and after, per axis a figure of every term over
  the whole session (station and onboard with their ±2σ bands, the flown model as
  reference, change events and operator actions marked), the vehicle's reboots, the
  change events with their final state, the operator log, the parameters changed,
  the settings used;
- ``roll.png``, ``pitch.png``, ``yaw.png``: those figures; ``estimates.png``: an
  overview of the motor terms of every axis;
- ``report.md``: the same in short, as text.

A gap in the recording (the disk full, an I/O error) is shown for what it is, never
bridged: the numbers say ``not recorded 12:03:10-12:03:46, 36 s, disk full`` with
what was lost, every figure shades it and no curve is drawn across it. A recording
without the session's closing record (killed, or stopped while the disk refused it)
is said to be so.

A live session adds what only it knows (the link, the sample count, that it is not
recording now) as ``live``. The archive is written under a temporary name and renamed
when whole: a full disk leaves no half archive, and says so (``OSError``).
"""

from __future__ import annotations

import base64
import contextlib
import csv
import html
import io
import json
import math
import os
import re
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.contract import parameters as P
from gcs.estimator.model import FRAMES, RegressionModel, model_for
from gcs.estimator.verdict import WORDS
from gcs.logs import LogFormatError, tlog_parameters
from gcs.server.recording import (
    ESTIMATES,
    EVENTS,
    PARAMS_AFTER,
    PARAMS_BEFORE,
    SETTINGS,
    TLOG,
    read_events,
    read_settings,
)
from gcs.server.state import SOURCES
from gcs.storage import failure_reason, free_bytes, size_text

REPORT = "report.md"
REPORT_HTML = "report.html"
FIGURE = "estimates.png"
MSG_HIGHRES_IMU = 105
VEHICLE_SYSTEM = 1
TERM_COLORS = ("#1c7ed6", "#f08c00", "#37b24d", "#ae3ec9")
"""One colour per term of an axis (the dashboard's), distinct within a figure."""
ACTION_COLORS = {"fault": "#c92a2a", "clear fault": "#2b8a3e", "push": "#5f3dc4",
                 "adaptive": "#e8590c", "excitation": "#1098ad"}


# -- reading the folder ------------------------------------------------------------------
def read_estimates(folder: Path) -> dict[str, np.ndarray]:
    """``estimates.csv`` as columns (NaN where a source had no trusted value)."""
    path = Path(folder) / ESTIMATES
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


def read_json(folder: Path, name: str) -> dict | None:
    try:
        doc = json.loads((Path(folder) / name).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


@dataclass
class TlogFacts:
    """What the report takes from the tlog: (wall s, vehicle s) pairs, one a second
    at most, and the vehicle's NDI_* PARAM_VALUE answers as (wall s, name, value)."""

    clock: list[tuple[float, float]] = field(default_factory=list)
    params: list[tuple[float, str, float]] = field(default_factory=list)

    def vehicle_time(self, wall_s: float | None) -> float | None:
        """The vehicle time at a wall-clock instant (None outside the recording)."""
        if wall_s is None or len(self.clock) < 2:
            return None
        walls = np.array([w for w, _ in self.clock])
        if not walls[0] - 1.0 <= wall_s <= walls[-1] + 1.0:
            return None
        return float(np.interp(wall_s, walls, np.array([t for _, t in self.clock])))


_DAY_US = 86_400 * 10**6


def _frames(data: bytes, msgid: int):
    """(wall s, payload) of the vehicle's frames of ``msgid``: MAVLink 2 headers
    (0xFD len flags compat seq sys comp id24) and 1 (0xFE len seq sys comp id8) found by
    pattern, each kept only if the 8 bytes before it are a plausible tlog stamp (within
    a day of the first record's), so a pattern inside a payload is not taken."""
    if len(data) < 8:
        return
    first = int.from_bytes(data[:8], "big")
    system = bytes([VEHICLE_SYSTEM])
    v2 = re.compile(b"\xfd(.)(.).." + re.escape(system) + b"." + re.escape(
        msgid.to_bytes(3, "little")), re.S)
    v1 = re.compile(b"\xfe(.)." + re.escape(system) + b"." + re.escape(bytes([msgid])),
                    re.S) if msgid < 256 else None
    for pattern, header in ((v2, 10), (v1, 6)):
        if pattern is None:
            continue
        for m in pattern.finditer(data):
            at = m.start()
            if at < 8:
                continue
            stamp = int.from_bytes(data[at - 8:at], "big")
            if abs(stamp - first) > _DAY_US:
                continue
            length = m.group(1)[0]
            yield stamp / 1e6, data[at + header:at + header + length]


def scan_tlog(path: Path) -> TlogFacts:
    """The tlog's clock (HIGHRES_IMU time against the record's wall stamp, one pair a
    second at most) and the vehicle's NDI_* model-term answers, in wall-time order."""
    facts = TlogFacts()
    try:
        data = Path(path).read_bytes()
    except OSError:
        return facts
    last = -math.inf
    for wall, payload in sorted(_frames(data, MSG_HIGHRES_IMU), key=lambda x: x[0]):
        if wall - last >= 1.0 and len(payload) >= 8:
            facts.clock.append((wall, int.from_bytes(payload[:8], "little") / 1e6))
            last = wall
    try:
        heard = tlog_parameters(path, data)
    except LogFormatError:  # nothing of MAVLink in it: no answers
        heard = []
    facts.params = sorted(
        ((p.stamp_s, p.name, p.value) for p in heard if p.system == VEHICLE_SYSTEM
         and p.name.startswith(P.MODEL_PREFIX) and not P.is_fixed(p.name)),
        key=lambda x: x[0])
    return facts


@dataclass
class SessionRecord:
    """A session folder, read once for the report."""

    folder: Path
    columns: dict[str, np.ndarray]
    events: list[dict]
    changes: list[dict]
    """The final revision of each change event, in order of id."""
    operator: list[dict]
    """The operator log: each action with its wall time (and vehicle time if known)."""
    before: dict[str, float]
    after: dict[str, float]
    settings: dict | None
    tlog: TlogFacts
    cards: list[dict] = field(default_factory=list)
    """The test cards run: the last record of each run, in order."""
    gaps: list[dict] = field(default_factory=list)
    """Stretches the disk refused (``gcs.server.recording``'s gap records; one not
    closed has ``to_wall_s`` None: the recording ends in it)."""
    closed: bool = True
    """Whether the session's closing record is there (False: killed, or stopped while
    it could not write)."""
    reboots: list[dict] = field(default_factory=list)
    """The vehicle's reboots: per reboot its record, with ``reread`` merged in once its
    parameters were read again."""
    identifications: list[dict] = field(default_factory=list)
    """The live identification each time what it said changed (its actuator, a verdict:
    ``gcs.server.identifier.identification_summary``), with its wall time."""

    @property
    def t(self) -> np.ndarray:
        return self.columns.get("t", np.empty(0))


def read_gaps(events: Sequence[dict]) -> list[dict]:
    """The recording's gaps from its events: each ``recording again`` record's gap,
    and a last ``not recording`` without one (still open when the files end)."""
    gaps: list[dict] = []
    open_gap = None
    for e in events:
        rec = e.get("recording")
        if not isinstance(rec, dict):
            continue
        if rec.get("state") == "not recording":
            open_gap = {"from_wall_s": e.get("wall_time_s"), "to_wall_s": None,
                        "reason": rec.get("reason"), "error": rec.get("error")}
        elif rec.get("state") == "recording again" and isinstance(rec.get("gap"), dict):
            gaps.append(rec["gap"])
            open_gap = None
    if open_gap is not None:
        gaps.append(open_gap)
    return gaps


def gap_text(gap: Mapping[str, Any]) -> str:
    """``not recorded 12:03:10-12:03:46, 36 s, disk full`` (and what was lost)."""
    start = _clock(gap.get("from_wall_s"))
    reason = gap.get("reason") or "?"
    if gap.get("to_wall_s") is None:
        return f"not recorded from {start} to the end of the recording, {reason}"
    seconds = gap.get("seconds")
    took = (f"{seconds:.0f} s" if seconds >= 10 else f"{seconds:.1f} s") \
        if isinstance(seconds, int | float) else "? s"
    text = f"not recorded {start}-{_clock(gap.get('to_wall_s'))}, {took}, {reason}"
    dropped = {k: n for k, n in (gap.get("dropped") or {}).items() if n}
    if dropped:
        text += " (lost: " + ", ".join(f"{n} {k}" for k, n in dropped.items()) + ")"
    if gap.get("files_restarted"):
        text += (f"; {', '.join(gap['files_restarted'])} were removed and begin again "
                 "after it")
    return text


def gap_spans(record: SessionRecord) -> list[tuple[float, float]]:
    """Each gap on the vehicle-time axis: from the last estimate row before it to the
    first after it (the rows dropped say where it was; else the tlog's clock)."""
    t = record.t
    spans = []
    for gap in record.gaps:
        rows = gap.get("vehicle_time_s")
        if isinstance(rows, list | tuple) and len(rows) == 2 and None not in rows:
            lo, hi = float(rows[0]), float(rows[1])
        else:
            lo = record.tlog.vehicle_time(gap.get("from_wall_s"))
            hi = record.tlog.vehicle_time(gap.get("to_wall_s"))
            if lo is None:
                continue
            if hi is None:
                hi = float(t[-1]) if t.size and gap.get("to_wall_s") is None else lo
        before, after = t[t < lo], t[t > hi]
        spans.append((float(before.max()) if before.size else lo,
                      float(after.min()) if after.size else hi))
    return spans


def read_session(folder: str | Path) -> SessionRecord:
    folder = Path(folder)
    events = read_events(folder)
    tlog = scan_tlog(folder / TLOG)
    last: dict[Any, dict] = {}
    for e in events:
        change = e.get("change")
        if isinstance(change, dict):
            key = change.get("id") or (change.get("source"), change.get("axis"),
                                       change.get("onset_t"))
            last[key] = change
    changes = sorted(last.values(), key=lambda c: (c.get("id") or 0, c.get("onset_t") or 0))
    operator = []
    for e in events:
        action = e.get("operator")
        if isinstance(action, dict):
            wall = action.get("wall_time_s", e.get("wall_time_s"))
            operator.append({**action, "wall_time_s": wall,
                             "vehicle_t": tlog.vehicle_time(wall)})
    cards: dict[Any, dict] = {}
    for e in events:
        card = e.get("card")
        if isinstance(card, dict) and isinstance(card.get("steps"), list):
            cards[card.get("id")] = card  # the latest record of each run
    started = any(isinstance(e.get("session"), dict) for e in events)
    closed = not started or any(isinstance(e.get("session"), dict)
                                and e["session"].get("state") == "stopped" for e in events)
    reboots: dict[Any, dict] = {}
    for e in events:
        reboot = e.get("reboot")
        if isinstance(reboot, dict):
            number = reboot.get("number")
            if reboot.get("reread"):
                reboots.setdefault(number, {"number": number})["reread"] = reboot
            else:
                reboots[number] = {**reboot, "wall_time_s": e.get("wall_time_s"),
                                   **({"reread": reboots[number]["reread"]}
                                      if "reread" in reboots.get(number, {}) else {})}
    identifications = [{**e["identification"], "wall_time_s": e.get("wall_time_s")}
                       for e in events if isinstance(e.get("identification"), dict)]
    return SessionRecord(folder, read_estimates(folder), events, changes, operator,
                         read_json(folder, PARAMS_BEFORE) or {},
                         read_json(folder, PARAMS_AFTER) or {}, read_json(folder, SETTINGS),
                         tlog, list(cards.values()), read_gaps(events), closed,
                         list(reboots.values()), identifications)


def _same_f32(a: float, b: float) -> bool:
    """Equal as the wire carries them (parameters are float32)."""
    return bool(np.float32(a) == np.float32(b))


def flown_steps(record: SessionRecord, term: str) -> tuple[np.ndarray, np.ndarray]:
    """The flown value of a model term over vehicle time, as steps: the value before,
    then each NDI_* answer the vehicle gave (placed by the tlog's clock); the value
    after closes the line."""
    name = P.model_param_name(term)
    t = record.t
    if not t.size:
        return np.empty(0), np.empty(0)
    xs, ys = [], []
    if name in record.before:
        xs.append(float(t[0]))
        ys.append(float(record.before[name]))
    for wall, param, value in record.tlog.params:
        if param == name:
            vt = record.tlog.vehicle_time(wall)
            if vt is not None and (not ys or not _same_f32(value, ys[-1])):
                xs.append(max(vt, float(t[0])))
                ys.append(value)
    if name in record.after and (not ys or not _same_f32(record.after[name], ys[-1])):
        xs.append(float(t[-1]))
        ys.append(float(record.after[name]))
    if ys:
        xs.append(float(t[-1]))
        ys.append(ys[-1])
    return np.array(xs), np.array(ys)


# -- figures -------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


MAX_DRAWN = 3000
"""Rows drawn per curve at most: a long session's rows are strided for the figures
(the estimates move slowly; a step survives a stride of a second)."""


def _drawn(record: SessionRecord) -> np.ndarray:
    n = record.t.size
    return np.arange(n)[::max(1, math.ceil(n / MAX_DRAWN))]


def plotted_rows(record: SessionRecord) -> tuple[np.ndarray, np.ndarray, Callable]:
    """The rows drawn (``_drawn``), their times with a break at each gap, and how to
    put the same breaks into a column: a curve never bridges what was not recorded."""
    k = _drawn(record)
    t = record.t[k]
    cuts = np.zeros(max(t.size - 1, 0), dtype=bool)
    for lo, hi in gap_spans(record):
        cuts |= (t[:-1] <= lo) & (t[1:] >= hi)
    at = np.flatnonzero(cuts) + 1
    if not at.size:
        return k, t, lambda column: column[k]
    times = np.insert(t, at, (t[at - 1] + t[at]) / 2)
    return k, times, lambda column: np.insert(column[k].astype(float), at, np.nan)


def _mark_gaps(ax: Any, record: SessionRecord, label: bool) -> None:
    for n, (lo, hi) in enumerate(gap_spans(record)):
        ax.axvspan(lo, max(hi, lo), color="#868e96", alpha=0.3, lw=0,
                   label="not recorded" if label and n == 0 else None)


def _series(record: SessionRecord, source: str, term: str) -> tuple[np.ndarray, np.ndarray]:
    n = record.t.size
    v = record.columns.get(f"{source}.{term}", np.full(n, np.nan))
    sd = record.columns.get(f"{source}.{term}.sd", np.full(n, np.nan))
    sd = np.where(np.isfinite(sd) & (sd >= 0), sd, np.nan)
    # A value without its sigma (not written that row) keeps the last sigma known.
    ok = np.isfinite(sd)
    if ok.any() and not ok.all():
        index = np.where(ok, np.arange(n), -1)
        np.maximum.accumulate(index, out=index)
        held = np.where(index >= 0, sd[np.maximum(index, 0)], np.nan)
        sd = np.where(np.isfinite(v), held, np.nan)
    return v, sd


def _draw_term(ax: Any, record: SessionRecord, term: str, color: str, label: bool) -> bool:
    _, t, drawn_rows = plotted_rows(record)
    drawn = False
    for source, style, alpha in (("station", "-", 0.22), ("onboard", "--", 0.12)):
        v, sd = (drawn_rows(a) for a in _series(record, source, term))
        if not np.isfinite(v).any():
            continue
        drawn = True
        ax.plot(t, v, style, color=color, lw=1.3 if source == "station" else 1.0,
                label=f"{term} {source}" if label else None)
        ok = np.isfinite(v) & np.isfinite(sd)
        ax.fill_between(t, v - 2 * sd, v + 2 * sd, where=ok, color=color, alpha=alpha, lw=0)
    fx, fy = flown_steps(record, term)
    if fy.size:
        ax.step(fx, fy, where="post", color="black", lw=1.0, ls=":",
                label="flown model" if label else None)
        drawn = True
    return drawn


def _mark_events(ax: Any, record: SessionRecord, axis: str | None, labels: bool) -> None:
    seen = set()
    for c in record.changes:
        if axis is not None and c.get("axis") != axis:
            continue
        onset = c.get("onset_t")
        if onset is None:
            continue
        kind = c.get("kind", "change")
        color = "#2b8a3e" if kind == "recovery" else "#c92a2a"
        lab = f"change ({kind})" if labels and kind not in seen else None
        seen.add(kind)
        ax.axvline(onset, color=color, lw=0.9, alpha=0.8, label=lab)
    for a in record.operator:
        vt = a.get("vehicle_t")
        if vt is None or not a.get("ok"):
            continue
        action = str(a.get("action"))
        color = ACTION_COLORS.get(action, "#495057")
        lab = f"operator: {action}" if labels and action not in seen else None
        seen.add(action)
        ax.axvline(vt, color=color, lw=0.9, ls="-.", alpha=0.7, label=lab)


def axis_figure(record: SessionRecord, model: RegressionModel, axis: str) -> bytes | None:
    """One axis: a panel per motor term over the whole session (None: nothing recorded)."""
    axis_model = model.axis(axis)
    terms = axis_model.motor_parameters  # the damping is in the table
    if not record.t.size:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(terms), 1, figsize=(9, 1.9 * len(terms) + 0.6), sharex=True,
                             squeeze=False)
    any_drawn = False
    for k, (ax, term) in enumerate(zip(axes[:, 0], terms, strict=True)):
        any_drawn |= _draw_term(ax, record, term, TERM_COLORS[k % len(TERM_COLORS)],
                                label=True)
        _mark_events(ax, record, axis, labels=k == 0)
        _mark_gaps(ax, record, label=k == 0)
        ax.set_ylabel(f"{term}\n[rad/s²/µs]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        _legend_outside(ax, 6)
    axes[-1, 0].set_xlabel("vehicle time [s]")
    fig.suptitle(f"{axis}: estimates ±2σ (station solid, onboard dashed), flown model dotted",
                 fontsize=9)
    _margins(fig, len(terms))
    out = _png(fig) if any_drawn else None
    plt.close(fig)
    return out


def overview_figure(record: SessionRecord, model: RegressionModel) -> bytes | None:
    """The motor terms of every axis, one row per axis (``estimates.png``)."""
    if not record.t.size:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(model.axes), 1, figsize=(9, 2.3 * len(model.axes) + 0.5),
                             sharex=True, squeeze=False)
    any_drawn = False
    _, t, drawn_rows = plotted_rows(record)
    for ax, axis_model in zip(axes[:, 0], model.axes, strict=True):
        for k, term in enumerate(axis_model.motor_parameters):
            color = TERM_COLORS[k % len(TERM_COLORS)]
            v, sd = (drawn_rows(a) for a in _series(record, "station", term))
            if np.isfinite(v).any():
                any_drawn = True
                ax.plot(t, v, color=color, lw=1.2, label=term)
                ok = np.isfinite(v) & np.isfinite(sd)
                ax.fill_between(t, v - 2 * sd, v + 2 * sd, where=ok, color=color, alpha=0.2,
                                lw=0)
            ov = drawn_rows(_series(record, "onboard", term)[0])
            if np.isfinite(ov).any():
                any_drawn = True
                ax.plot(t, ov, "--", color=color, lw=0.9)
            fx, fy = flown_steps(record, term)
            if fy.size:
                ax.step(fx, fy, where="post", color=color, lw=0.9, ls=":")
        _mark_events(ax, record, axis_model.axis, labels=False)
        _mark_gaps(ax, record, label=ax is axes[0, 0])
        ax.set_ylabel(f"{axis_model.axis}\n[rad/s²/µs]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        _legend_outside(ax, 7)
    axes[-1, 0].set_xlabel("vehicle time [s]")
    fig.suptitle("motor effectiveness over the session: station solid ±2σ, onboard dashed, "
                 "flown dotted\nlines: change events (red loss, green recovery), operator "
                 "actions (dash-dot); grey: not recorded", fontsize=8)
    _margins(fig, len(model.axes))
    out = _png(fig) if any_drawn else None
    plt.close(fig)
    return out


LEGEND_RIGHT = 0.79
"""The axes end here; the legends sit in the margin to their right, off the data."""


def _legend_outside(ax: Any, fontsize: int) -> None:
    """The panel's legend in the right margin, beside the data rather than over it (a
    legend inside hid the fault step of a roll figure)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=fontsize, ncol=1, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0, frameon=False)


def _margins(fig: Any, rows: int) -> None:
    # Fixed margins: matplotlib's tight layout measured every label and cost more than
    # the drawing (an export is made while the operator waits for it).
    top = 1.0 - 0.55 / fig.get_figheight()
    fig.subplots_adjust(left=0.1, right=LEGEND_RIGHT, bottom=0.45 / fig.get_figheight(),
                        top=top, hspace=0.12 if rows > 1 else 0.0)


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    return buf.getvalue()


# -- the report ----------------------------------------------------------------------------
def _fmt(v: Any, digits: int = 4) -> str:
    if isinstance(v, bool) or v is None:
        return "—" if v is None else str(v)
    if isinstance(v, int | float):
        return f"{v:.{digits}g}" if math.isfinite(v) else "—"
    return str(v)


def _wall(wall_s: Any) -> str:
    if not isinstance(wall_s, int | float):
        return "—"
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(wall_s))


def _clock(wall_s: Any) -> str:
    if not isinstance(wall_s, int | float):
        return "?"
    return time.strftime("%H:%M:%S", time.localtime(wall_s))


def _last_finite(values: np.ndarray | None) -> int | None:
    if values is None or not np.isfinite(values).any():
        return None
    return int(np.nonzero(np.isfinite(values))[0][-1])


def final_estimates(record: SessionRecord, model: RegressionModel) -> list[dict]:
    """Per term: the last trusted value ± 2σ of each source, and the flown value
    before and after."""
    rows = []
    for axis in model.axes:
        for term in axis.parameters:
            row = {"axis": axis.axis, "term": term}
            for source in SOURCES:
                v, sd = _series(record, source, term)
                last = _last_finite(v)
                row[source] = None if last is None else (float(v[last]), float(sd[last]))
            name = P.model_param_name(term)
            row["before"] = record.before.get(name)
            row["after"] = record.after.get(name)
            rows.append(row)
    return rows


def _pm(pair: tuple[float, float] | None) -> str:
    if pair is None:
        return "—"
    v, sd = pair
    bound = f"{2 * sd:.2g}" if math.isfinite(sd) else "?"
    return f"{v:.4g} ± {bound}"


def _summary(record: SessionRecord, live: Mapping[str, Any] | None) -> list[tuple[str, str]]:
    t = record.t
    items = [("session", record.folder.name)]
    if t.size:
        items.append(("vehicle time", f"{t[0]:.1f} to {t[-1]:.1f} s ({t[-1] - t[0]:.0f} s, "
                                      f"{t.size} estimate rows)"))
    walls = [e.get("wall_time_s") for e in record.events if e.get("wall_time_s")]
    if record.tlog.clock:
        walls += [record.tlog.clock[0][0], record.tlog.clock[-1][0]]
    if walls:
        items.append(("wall clock", f"{_wall(min(walls))} to {_wall(max(walls))}"))
    if record.settings:
        items.append(("frame", str(record.settings.get("frame", "—"))))
    items.append(("change events", str(len(record.changes))))
    if record.reboots:
        items.append(("vehicle reboots", str(len(record.reboots))))
    actions = [a for a in record.operator if not _is_notice(a)]
    items.append(("operator actions", f"{len(actions)} "
                                      f"({sum(1 for a in actions if a.get('ok'))} done)"))
    for gap in record.gaps:
        items.append(("recording gap", gap_text(gap)))
    if record.gaps:
        closed = [g for g in record.gaps if g.get("to_wall_s") is not None]
        items.append(("not recorded in all", f"{sum(g.get('seconds') or 0 for g in closed):.0f} "
                                             f"s in {len(record.gaps)} gap(s)"))
    if not record.closed:
        last = max(walls) if walls else None
        items.append(("end", f"the recording ends at {_clock(last)} without the session's "
                             "closing record (killed, or stopped while it could not write)"))
    for k, v in (live or {}).items():
        items.append((f"at export: {k}", _fmt(v)))
    return items


def _table(head: Sequence[str] | None, rows: Sequence[Sequence[Any]]) -> str:
    e = html.escape
    top = "" if head is None else ("<tr>" + "".join(f"<th>{e(str(h))}</th>" for h in head)
                                   + "</tr>")
    return ("<table>" + top
            + "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>"
                      for r in rows) + "</table>")


def _change_rows(record: SessionRecord) -> list[list[str]]:
    rows = []
    for c in record.changes:
        if not c.get("active", True):
            state = "cleared" + (f" by #{c['cleared_by']}" if c.get("cleared_by") else "")
        elif c.get("acknowledged_by"):
            state = f"acknowledged by {c['acknowledged_by']}"
        else:
            state = "active"
        rel = c.get("relative_change")
        rows.append([f"#{c.get('id', '?')}", _wall(c.get("detected_wall_s")),
                     _fmt(c.get("onset_t")), c.get("source", "?"), c.get("axis", "?"),
                     c.get("motor") or "—",
                     "—" if rel is None else f"{100 * rel:+.1f} %", c.get("kind", "change"),
                     state, c.get("revision", 0), c.get("text", "")])
    return rows


OUTCOMES = {"unconfirmed": "not confirmed", "invalid": "not sent", "refused": "refused",
            "failed": "failed"}
"""The operator log's outcome of an entry that did not happen, by its refusal: a push
plan left to expire or a wrong token is not a refusal by the vehicle."""


def _is_notice(action: Mapping[str, Any]) -> bool:
    """An operator-log line that was no request: a reboot, a pushed model replaced
    (neither done nor refused)."""
    return not action.get("ok") and not action.get("refusal")


def _result_word(action: Mapping[str, Any]) -> str:
    if action.get("ok"):
        return "ok"
    if _is_notice(action):
        return "notice"
    return OUTCOMES.get(action.get("refusal"), "refused")


def _operator_rows(record: SessionRecord) -> list[list[str]]:
    return [[_wall(a.get("wall_time_s")), _fmt(a.get("vehicle_t"), 5), a.get("who", "?"),
             a.get("action", "?"), json.dumps(a.get("request", {}), sort_keys=True),
             _result_word(a), a.get("message", "")]
            for a in record.operator]


def _reboot_rows(record: SessionRecord) -> list[list[str]]:
    rows = []
    for r in record.reboots:
        reread = r.get("reread") or {}
        took = reread.get("reread_after_s")
        changed = reread.get("changed") or {}
        rows.append([f"#{r.get('number', '?')}", _wall(r.get("wall_time_s")),
                     r.get("evidence", "—"), "; ".join(r.get("lost") or []) or "—",
                     "; ".join(r.get("interrupted") or []) or "—",
                     "not re-read" if not reread else f"{took:.1f} s" if isinstance(
                         took, int | float) else "re-read",
                     ", ".join(f"{n} {_fmt(v[0], 6)} → {_fmt(v[1], 6)}"
                               for n, v in changed.items()) or "—"])
    return rows


def actuator_text(actuator: Mapping[str, Any] | None, identified: bool) -> str:
    """``lag 62 ±5 ms, delay 14 ±3 ms (identified)``, or the values with "not
    determined" (an identification's record: ``Actuator.to_dict``)."""
    if not actuator:
        return "none"
    lag, delay = 1e3 * (actuator.get("lag_s") or 0.0), 1e3 * (actuator.get("delay_s") or 0.0)
    lag_sd, delay_sd = actuator.get("lag_sd_s"), actuator.get("delay_sd_s")
    if identified:
        return (f"lag {lag:.0f} ±{2e3 * (lag_sd or 0):.0f} ms, delay {delay:.0f} "
                f"±{2e3 * (delay_sd or 0):.0f} ms (identified)")
    return f"lag {lag:.0f} ms, delay {delay:.0f} ms ({actuator.get('lag_from', 'default')})"


def _identification_rows(record: SessionRecord) -> list[list[str]]:
    """Each change of what the live identification said: when, the actuator, and per
    axis its verdict with its stretches, band and held-out share explained."""
    rows = []
    for ident in record.identifications:
        for axis, a in (ident.get("axes") or {}).items():
            stretches = ", ".join(f"{x:.0f}-{y:.0f}" for x, y in a.get("stretches_s") or [])
            band = a.get("band_hz")
            explained = a.get("explained_held_out")
            rows.append([_clock(ident.get("wall_time_s")), _fmt(ident.get("t"), 5),
                         actuator_text(ident.get("actuator"),
                                       bool(ident.get("actuator_identified"))),
                         axis, WORDS.get(a.get("status"), a.get("status") or "?"),
                         stretches or "—", f"{band[0]:g}-{band[1]:g}" if band else "—",
                         "—" if explained is None else f"{100 * explained:.0f} %",
                         "; ".join(filter(None, [a.get("reason"), *(a.get("notes") or [])]))])
    return rows


def _param_changes(record: SessionRecord) -> list[list[str]]:
    names = sorted(set(record.before) | set(record.after))
    return [[n, _fmt(record.before.get(n), 6), _fmt(record.after.get(n), 6)] for n in names
            if record.before.get(n) != record.after.get(n)]


def _figures_text(figures: Any, limit: int = 600) -> str:
    """A step's figures in one line (JSON, shortened)."""
    text = json.dumps(figures, default=str, ensure_ascii=False)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _card_rows(card: Mapping[str, Any]) -> list[list[str]]:
    rows = []
    for step in card.get("steps", []):
        if not isinstance(step, dict):
            continue
        took = step.get("duration_s")
        rows.append([str(int(step.get("index", 0)) + 1), str(step.get("name")),
                     str(step.get("state")).upper(), _wall(step.get("started_wall_s")),
                     "" if took is None else f"{took:.1f} s", str(step.get("criterion", "")),
                     str(step.get("message", "")), _figures_text(step.get("figures", {}))])
    return rows


def card_sections_html(record: SessionRecord) -> list[str]:
    """The report's "Test card" section: each run, each step with its time, its
    figures and its outcome."""
    e = html.escape
    if not record.cards:
        return ["<h2>Test card</h2>", "<p>No test card was run.</p>"]
    parts = ["<h2>Test card</h2>"]
    for card in record.cards:
        state = str(card.get("state", "?"))
        parts.append(f"<h3 class='card-run'>{e(str(card.get('card')))}: {e(state.upper())}</h3>"
                     f"<p class='note'>run by {e(str(card.get('operator')))}, started "
                     f"{e(_wall(card.get('started_wall_s')))}</p>")
        parts.append(_table(("#", "step", "result", "started", "took", "criterion",
                             "outcome", "figures"), _card_rows(card)))
    return parts


def _settings_rows(settings: Mapping[str, Any], prefix: str = "") -> list[list[str]]:
    rows = []
    for k, v in settings.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            rows += _settings_rows(v, name + ".")
        else:
            rows.append([name, _fmt(v, 6) if isinstance(v, int | float) else json.dumps(v)])
    return rows


_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,Arial,sans-serif;margin:24px;
color:#212529;max-width:1000px}
h1{font-size:1.5em;margin-bottom:0}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid
#dee2e6}table{border-collapse:collapse;font-size:0.85em;margin:6px 0}
td,th{border:1px solid #dee2e6;padding:2px 6px;text-align:left;vertical-align:top}
th{background:#f1f3f5}.note{color:#495057;font-size:0.85em}img{max-width:100%}
"""


def report_html(record: SessionRecord, model: RegressionModel,
                live: Mapping[str, Any] | None = None,
                figures: Mapping[str, bytes] | None = None) -> str:
    """The report as one self-contained HTML page (figures embedded)."""
    e = html.escape
    figures = figures or {}
    parts = ["<!doctype html><html lang='en'><head><meta charset='utf-8'>",
             f"<title>Session report {e(record.folder.name)}</title><style>{_CSS}</style>",
             "</head><body>", f"<h1>Flight-test session report: {e(record.folder.name)}</h1>",
             f"<p class='note'>made {e(_wall(time.time()))} from the session's recorded files "
             "by the gcs ground station</p>", "<h2>Session</h2>",
             _table(None, _summary(record, live))]
    parts += ["<h2>Final estimates (±2σ) and the model flown</h2>",
              "<p class='note'>The last trusted value of each source; 'before' and 'after' "
              "are the vehicle's NDI_* parameters when the session began and ended.</p>"]
    rows = []
    for r in final_estimates(record, model):
        change = ""
        if r["before"] not in (None, 0) and r["after"] is not None:
            change = f"{100 * (r['after'] / r['before'] - 1):+.1f} %"
        rows.append([r["axis"], r["term"], _pm(r["station"]), _pm(r["onboard"]),
                     _fmt(r["before"]), _fmt(r["after"]), change])
    parts.append(_table(("axis", "term", "station", "onboard", "flown before", "flown after",
                         "change"), rows))
    parts.append("<h2>Estimates over the session</h2>")
    parts.append("<p class='note'>Station solid, onboard dashed, each with its ±2σ band; the "
                 "flown model dotted (black); vertical lines: change events (red: loss, green: "
                 "recovery) and operator actions (dash-dot); grey bands: not recorded.</p>")
    if record.gaps:
        parts.append("<p class='gaps'><b>" + "<br>".join(
            e(gap_text(g)) for g in record.gaps) + "</b></p>")
    for name in (*(a.axis for a in model.axes), "overview"):
        png = figures.get(name)
        if png is not None:
            data = base64.b64encode(png).decode("ascii")
            parts.append(f"<h3>{e(name)}</h3><img alt='{e(name)} estimates' "
                         f"src='data:image/png;base64,{data}'>")
    if not figures:
        parts.append("<p>No estimates were recorded.</p>")
    if record.reboots:
        parts += ["<h2>Vehicle reboots</h2>",
                  "<p class='note'>What the vehicle held in memory was unknown from each "
                  "reboot until its parameters were re-read; its time since boot starts "
                  "again at each, so the figures' vehicle time does too.</p>",
                  _table(("#", "seen", "evidence", "undone by it", "interrupted",
                          "re-read after", "differs after (before → after)"),
                         _reboot_rows(record))]
    if record.identifications:
        parts += ["<h2>Vehicle identification</h2>",
                  "<p class='note'>What the station identified from the vehicle's recent "
                  "data (its last 120 s), each time its actuator or a verdict changed: "
                  "the motors' lag and delay (±2σ when the data determine them), and per "
                  "axis where an input from outside the loop drove it, its band and the "
                  "share of the angular acceleration explained on held-out data.</p>",
                  _table(("time", "vehicle t [s]", "actuator", "axis", "verdict",
                          "excited [s]", "band [Hz]", "explained held out", "notes"),
                         _identification_rows(record))]
    parts += ["<h2>Change events</h2>", _table(
        ("#", "detected", "onset t [s]", "source", "axis", "motor", "change", "kind",
         "final state", "revisions", "in words"), _change_rows(record)) if record.changes else
        "<p>none</p>"]
    parts += ["<h2>Operator log</h2>", _table(
        ("time", "vehicle t [s]", "who", "action", "request", "result", "message"),
        _operator_rows(record)) if record.operator else "<p>none</p>"]
    parts += card_sections_html(record)
    changed = _param_changes(record)
    parts += ["<h2>Parameters changed (before → after)</h2>",
              _table(("parameter", "before", "after"), changed) if changed else "<p>none</p>"]
    parts.append("<h2>Settings used</h2>")
    if record.settings:
        parts.append(_table(("setting", "value"), _settings_rows(record.settings)))
    else:
        parts.append("<p>The recording has no settings.json.</p>")
    parts.append("<h2>Files</h2><p class='note'>" + e(", ".join(
        sorted(p.name for p in record.folder.iterdir() if p.is_file()))) + "</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def report_markdown(folder: Path, model: RegressionModel,
                    live: Mapping[str, Any] | None = None,
                    record: SessionRecord | None = None) -> str:
    """The session's report in short, as markdown."""
    record = record or read_session(folder)
    lines = ["# Session report", ""]
    lines += [f"- {k}: {v}" for k, v in _summary(record, live)]
    lines += ["", "## Final estimates (±2σ)", ""]
    finals = [r for r in final_estimates(record, model) if r["station"] or r["onboard"]]
    lines += [f"- {r['axis']} {r['term']}: station {_pm(r['station'])}, onboard "
              f"{_pm(r['onboard'])}, flown {_fmt(r['before'])} -> {_fmt(r['after'])}"
              for r in finals] or ["- none trusted"]
    lines += ["", "## Recording gaps", ""]
    lines += [f"- {gap_text(g)}" for g in record.gaps] or ["- none"]
    if record.reboots:
        lines += ["", "## Vehicle reboots", ""]
        lines += [f"- {row[0]} {row[1]}: {row[2]}; undone: {row[3]}; interrupted: "
                  f"{row[4]}; re-read after {row[5]}; differs: {row[6]}"
                  for row in _reboot_rows(record)]
    if record.identifications:
        last = record.identifications[-1]
        actuator = actuator_text(last.get("actuator"), bool(last.get("actuator_identified")))
        lines += ["", "## Vehicle identification", "", f"- actuator: {actuator}"]
        lines += [f"- {row[3]}: {row[4]}, excited {row[5]} s, band {row[6]} Hz, "
                  f"{row[7]} explained held out" for row in _identification_rows(record)
                  if row[0] == _clock(last.get("wall_time_s"))]
    lines += ["", "## Change events", ""]
    lines += [f"- #{c.get('id', '?')} {c.get('source')}: {c.get('text')}" for c in
              record.changes] or ["- none"]
    lines += ["", "## Test card", ""]
    for card in record.cards:
        lines.append(f"- {card.get('card')}: {str(card.get('state')).upper()}")
        lines += [f"  - {row[0]}. {row[1]}: {row[2]} ({row[4]}): {row[6]}"
                  for row in _card_rows(card)]
    if not record.cards:
        lines.append("- none run")
    lines += ["", "## Operator actions", ""]
    lines += [f"- {time.strftime('%H:%M:%S', time.gmtime(a.get('wall_time_s') or 0))} "
              f"{a.get('who')} {a.get('action')} {a.get('request')}: "
              f"{_result_word(a)}, {a.get('message')}"
              for a in record.operator] or ["- none"]
    return "\n".join(lines) + "\n"


def figure_png(folder: Path, model: RegressionModel) -> bytes | None:
    """The overview figure of a session folder (None: nothing trusted)."""
    return overview_figure(read_session(folder), model)


def report_figures(record: SessionRecord, model: RegressionModel) -> dict[str, bytes]:
    """The report's figures as PNG: one per axis with something drawn, and the
    ``overview``."""
    figures: dict[str, bytes] = {}
    for axis in model.axes:
        png = axis_figure(record, model, axis.axis)
        if png is not None:
            figures[axis.axis] = png
    overview = overview_figure(record, model)
    if overview is not None:
        figures["overview"] = overview
    return figures


def write_archive(folder: str | Path, path: str | Path, model: RegressionModel,
                  live: Mapping[str, Any] | None = None) -> Path:
    """Zip the session folder with its report and figures; returns the archive's path."""
    folder, path = Path(folder), Path(path)
    record = read_session(folder)
    figures = report_figures(record, model)
    part = path.with_name(f".{path.name}.part")
    try:
        with zipfile.ZipFile(part, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for item in sorted(folder.iterdir()):
                if item.is_file() and item.resolve() not in (path.resolve(), part.resolve()):
                    archive.write(item, item.name)
            archive.writestr(REPORT, report_markdown(folder, model, live, record))
            archive.writestr(REPORT_HTML, report_html(record, model, live, figures))
            for name, png in figures.items():
                archive.writestr(FIGURE if name == "overview" else f"{name}.png", png)
        os.replace(part, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            part.unlink(missing_ok=True)
        raise OSError(exc.errno, f"cannot write the archive {path}: {failure_reason(exc)} "
                                 f"({size_text(free_bytes(path.parent))} free)") from exc
    return path


def export_session(folder: str | Path, out: str | Path | None = None) -> Path:
    """The archive of a recorded session folder (``gcs export``), whatever state the
    session ended in; ``out`` defaults to ``<folder>.zip`` beside it. ValueError when
    ``folder`` is not a session folder."""
    folder = Path(folder)
    model = session_model(folder)
    out = Path(out) if out is not None else folder.parent / f"{folder.name}.zip"
    return write_archive(folder, out, model)


def session_model(folder: Path) -> RegressionModel:
    """The model a recorded session folder was estimated in (its settings' frame, else
    plus). ValueError when ``folder`` is not a session folder."""
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder")
    if not any((folder / name).is_file() for name in (TLOG, ESTIMATES, EVENTS)):
        raise ValueError(f"{folder}: no recorded session here (no {TLOG}, {ESTIMATES} "
                         f"or {EVENTS})")
    settings = read_settings(folder) or {}
    return model_for(settings.get("frame") if settings.get("frame") in FRAMES else "plus")


def session_report_html(folder: str | Path) -> str:
    """The report of a recorded session folder as one self-contained HTML page (the
    archive's ``report.html``), made from its files alone. ValueError when ``folder``
    is not a session folder."""
    folder = Path(folder)
    model = session_model(folder)
    record = read_session(folder)
    return report_html(record, model, None, report_figures(record, model))
