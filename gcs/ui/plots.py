"""The estimate plots: per axis, each motor-effectiveness term over the last
``window_s`` of vehicle time, and a readout of every term (value ± 2σ) with the
axis's verdict.

What a plot draws, per term of the axis (one colour per term, ``format.PARAMETER_COLORS``):

- the station's estimate, solid, with its ±2σ band;
- the vehicle's onboard estimate, dashed, with its (lighter) ±2σ band;
- the model the vehicle flies (its ``NDI_*`` parameters, as the station last read
  them), dotted: where an estimate leaves it, the NDI flies a model the data no
  longer supports;
- while a source's estimate is not usable (not excited, warming up, collinear...):
  what it holds all the same, in grey (``UNUSED_COLOR``, thin and dashed), with the
  reason written on the plot (``unused_reason``), so an unexcited hover of a minute
  does not leave the plots showing the flown model alone while the readout gives
  numbers. The session's history keeps only usable values (the recording's estimates
  are the trusted ones); the dashboard keeps the rest itself, for its window
  (``UnusedEstimates``).

The x axis is vehicle time in seconds before the newest sample (-60 ... 0; the
readout gives the newest vehicle time), so its extent is the same at every update;
the y axis is titled with the units and locked to a rounded range that moves only
when the data leave it or fill less than 40 % of it (``plot_range``).

Why (the plots that went blank in a tab left open): viser's uPlot component keeps the
x range as a *fraction* of the data's x extent, to keep a user's zoom across data
updates, and re-reads that fraction from the chart whenever the data's x extent
changes. With absolute vehicle time the extent changed at every update, so whatever
put the chart's x scale off the data's extent once was carried forward for good, as
if it were a zoom: an empty first window (extent +inf..-inf, so NaN: a tab opened
before telemetry never showed a trace), the chart rebuilt when the dashboard
replaced ``scales`` to move its locked y range in the same update as new data (the
fraction then read from the destroyed chart), an accidental drag-zoom. A constant
extent never re-reads the fraction; the window always has its two ends (also before
any data); drag-zoom is off (the exported report has the whole session). The y range
stays locked because uPlot's own auto range is NaN as soon as any series starts the
window with NaN (an estimate not trusted yet, a source not running).

Data: uPlot takes float64 arrays, so a missing value is NaN, which uPlot does not
draw as a gap (it joins the points either side). A term without a trusted value
holds its last one (as the estimators do: "the last good values held"); before its
first value it is not drawn; the readout's verdict says whether it may be used. A
band's half-width is at most the term's magnitude (``BAND_CLAMP``) so one poorly
determined term cannot flatten the others; the readout gives the real bound. At most
``max_points`` rows per window, picked by buckets aligned to vehicle time, so
consecutive updates pick the same rows and the traces do not shimmer.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from gcs.contract import parameters as P
from gcs.ui import format as fmt
from gcs.ui.verdicts import POORLY_DETERMINED, STYLES, poor_terms_text, style_of

SOURCES = ("station", "onboard")
SERIES_PER_TERM = 9  # station value, -2σ, +2σ; onboard value, -2σ, +2σ; flown;
# station and onboard values while not usable (grey)
UNUSED_COLOR = (134, 142, 150)
UNUSED_GAP_S = 1.5
"""A grey value is drawn at a point when an unusable estimate was seen this recently."""
BAND_CLAMP = 1.0
UNITS = "rad/s²/µs"
TIME_TITLE = "vehicle time, s before the newest sample"


# -- pure: data ------------------------------------------------------------------------
def _column(values: Sequence[float | None] | None, n: int) -> np.ndarray:
    if values is None:
        return np.full(n, np.nan)
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def hold(values: np.ndarray) -> np.ndarray:
    """Forward-fill NaN with the last finite value (leading NaN stay NaN)."""
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(values)
    if ok.all() or not ok.any():
        return values.copy()
    index = np.where(ok, np.arange(len(values)), -1)
    np.maximum.accumulate(index, out=index)
    out = np.full(len(values), np.nan)
    has = index >= 0
    out[has] = values[index[has]]
    return out


def sample_times(t: np.ndarray, t_end: float, window_s: float, max_points: int) -> np.ndarray:
    """The x values of a plot: the window's two ends, and between them at most
    ``max_points - 2`` of the rows' times, the newest of each vehicle-time bucket of
    ``window_s / (max_points - 2)``."""
    if max_points < 3:
        raise ValueError("max_points must be at least 3")
    start = t_end - window_s
    inside = t[(t > start) & (t < t_end)]
    if inside.size:
        bucket = window_s / (max_points - 2)
        cell = np.floor(inside / bucket)
        inside = inside[np.r_[cell[1:] != cell[:-1], True]]
        inside = inside[-(max_points - 2):]
    return np.concatenate(([start], inside, [t_end]))


def sampled(t: np.ndarray, values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``values`` (already held) as they stood at each ``x`` (the last row at or before
    it; NaN before the first row)."""
    if t.size == 0:
        return np.full(len(x), np.nan)
    j = np.searchsorted(t, x, side="right") - 1
    out = np.full(len(x), np.nan)
    ok = j >= 0
    out[ok] = values[j[ok]]
    return out


class FlownModel:
    """The flown model's terms (the vehicle's ``NDI_*`` parameters) over vehicle time,
    as successive snapshots reported them (a bounded window)."""

    def __init__(self, keep_s: float = 600.0) -> None:
        self.keep_s = float(keep_s)
        self._rows: deque[tuple[float, dict[str, float]]] = deque()

    def note(self, t: float | None, params: Mapping[str, float], names: Sequence[str]) -> None:
        if t is None or not math.isfinite(t):
            return
        row = {p: float(params[P.model_param_name(p)]) for p in names
               if P.model_param_name(p) in params}
        if self._rows and t < self._rows[-1][0]:
            self._rows.clear()  # the vehicle restarted
        if self._rows and self._rows[-1][1] == row:
            return
        self._rows.append((t, row))
        while len(self._rows) > 1 and self._rows[1][0] < t - self.keep_s:
            self._rows.popleft()

    def at(self, name: str, x: np.ndarray, fallback: float | None = None) -> np.ndarray:
        """The flown value of ``name`` at each ``x`` (``fallback`` before the first)."""
        rows = [(t, r[name]) for t, r in self._rows if name in r]
        if not rows:
            return np.full(len(x), np.nan if fallback is None else float(fallback))
        t = np.array([r[0] for r in rows])
        v = np.array([r[1] for r in rows])
        out = sampled(t, v, x)
        out[np.isnan(out)] = v[0]
        return out


class UnusedEstimates:
    """The values of estimates that are not usable, as successive snapshots held them
    (what the session's history leaves out), over the last ``keep_s`` of vehicle time."""

    def __init__(self, keep_s: float = 65.0) -> None:
        self.keep_s = float(keep_s)
        self._rows: deque[tuple[float, dict[str, float]]] = deque()

    def note(self, snap: Any) -> None:
        t = snap.vehicle_time_s
        if t is None or not math.isfinite(t):
            return
        if self._rows and t < self._rows[-1][0]:
            self._rows.clear()  # the vehicle restarted
        if self._rows and t == self._rows[-1][0]:
            return
        row = {}
        for source in SOURCES:
            for est in getattr(snap, source, {}).values():
                if est.ok:
                    continue
                for name, v in zip(est.parameters, est.values, strict=True):
                    if math.isfinite(v):
                        row[f"{source}.{name}"] = float(v)
        self._rows.append((float(t), row))
        while len(self._rows) > 1 and self._rows[0][0] < t - self.keep_s:
            self._rows.popleft()

    def at(self, key: str, x: np.ndarray) -> np.ndarray:
        """``key``'s unusable value at each ``x`` (NaN where none was seen within
        ``UNUSED_GAP_S`` before it)."""
        rows = list(self._rows)
        if not rows:
            return np.full(len(x), np.nan)
        t = np.array([r[0] for r in rows])
        v = np.array([r[1].get(key, np.nan) for r in rows])
        j = np.searchsorted(t, x, side="right") - 1
        out = np.full(len(x), np.nan)
        ok = (j >= 0) & (x - t[np.maximum(j, 0)] <= UNUSED_GAP_S)
        out[ok] = v[j[ok]]
        return out


def unused_reason(axis: str, verdicts: Sequence[Any]) -> str:
    """What the plot of ``axis`` says while a source's estimate is not usable (empty:
    both usable): ``station: not excited: grey, not to be used``."""
    parts = []
    for source, verdict in zip(SOURCES, verdicts, strict=True):
        if verdict is None:
            continue
        style = style_of(verdict)
        if not style.usable:
            why = f" ({verdict.reasons[0]})" if verdict.reasons else ""
            parts.append(f"{source} {style.word}{why}")
    if not parts:
        return ""
    return f"{axis}: " + "; ".join(parts) + ": drawn grey, not to be used"


def plot_data(history: Mapping[str, Sequence], parameters: Sequence[str], t_end: float,
              window_s: float, max_points: int = 120,
              flown: FlownModel | None = None,
              params: Mapping[str, float] | None = None,
              unused: UnusedEstimates | None = None) -> tuple[np.ndarray, ...]:
    """uPlot data for ``parameters`` (``plot_series``'s order): x, then per term its
    ``SERIES_PER_TERM`` series, from ``StationSession.history`` and, for the grey
    values of unusable estimates, ``unused`` (module docstring)."""
    t = np.asarray(history.get("t", []), dtype=float)
    order = np.argsort(t, kind="stable")
    t = t[order]
    x = sample_times(t, t_end, window_s, max_points)
    out: list[np.ndarray] = [x - t_end]
    for p in parameters:
        for source in SOURCES:
            raw = _column(history.get(f"{source}.{p}"), len(order))[order]
            sd = _column(history.get(f"{source}.{p}.sd"), len(order))[order]
            sd[~np.isfinite(sd) | (sd < 0)] = np.nan
            v = sampled(t, hold(raw), x)
            s = sampled(t, hold(sd), x)
            half = np.minimum(2 * s, BAND_CLAMP * np.abs(v))
            out += [v, v - half, v + half]
        current = None if params is None else params.get(P.model_param_name(p))
        if flown is not None:
            out.append(flown.at(p, x, current))
        else:
            out.append(np.full(len(x), np.nan if current is None else float(current)))
        for source in SOURCES:
            out.append(unused.at(f"{source}.{p}", x) if unused is not None
                       else np.full(len(x), np.nan))
    return tuple(out)


def plot_range(data: Sequence[np.ndarray], current: tuple[float, float] | None = None,
               margin: float = 0.1) -> tuple[float, float]:
    """The y range of a plot: the finite values of ``data[1:]`` plus ``margin``, rounded
    out to a round step; ``current`` is kept while the values fit in it and fill at
    least 40 % of it (so the axis does not jump with every update)."""
    ys = (np.concatenate([np.asarray(a, dtype=float) for a in data[1:]]) if len(data) > 1
          else np.empty(0))
    ys = ys[np.isfinite(ys)]
    if ys.size == 0:
        return current if current is not None else (-1.0, 1.0)
    lo, hi = float(ys.min()), float(ys.max())
    if current is not None:
        c_lo, c_hi = current
        if c_lo <= lo and hi <= c_hi and (hi - lo) >= 0.4 * (c_hi - c_lo):
            return current
    span = max(hi - lo, 1e-3 * max(abs(lo), abs(hi)), 1e-12)
    step = 10.0 ** math.floor(math.log10(span)) / 2
    return (math.floor((lo - margin * span) / step) * step,
            math.ceil((hi + margin * span) / step) * step)


def plot_scales(y_range: tuple[float, float]) -> dict:
    """x: seconds, not Unix time; y locked to ``y_range`` (module docstring)."""
    return {"x": {"time": False}, "y": {"auto": False, "range": (float(y_range[0]),
                                                                 float(y_range[1]))}}


# -- pure: chart options (set once) -----------------------------------------------------
def plot_series(parameters: Sequence[str]) -> tuple[tuple[dict, ...], tuple[dict, ...]]:
    """uPlot ``series`` and ``bands`` matching ``plot_data``."""
    hidden = {"stroke": "rgba(0,0,0,0)", "width": 0, "points": {"show": False}}
    series: list[dict] = [{"label": TIME_TITLE}]
    bands: list[dict] = []
    for k, p in enumerate(parameters):
        color = fmt.PARAMETER_COLORS[k % len(fmt.PARAMETER_COLORS)]
        for source in SOURCES:
            onboard = source == "onboard"
            value = {"label": f"{p} {source}", "stroke": fmt.rgb(color),
                     "width": 1.5 if onboard else 2.0, "points": {"show": False}}
            if onboard:
                value["dash"] = (6.0, 4.0)
            at = len(series)
            series += [value, {"label": f"{p} {source} -2σ", **hidden},
                       {"label": f"{p} {source} +2σ", **hidden}]
            bands.append({"series": (at + 2, at + 1),
                          "fill": fmt.rgb(color, 0.08 if onboard else 0.18)})
        series.append({"label": f"{p} flown", "stroke": fmt.rgb(color, 0.9), "width": 1.25,
                       "dash": (1.5, 3.0), "points": {"show": False}})
        for source in SOURCES:
            series.append({"label": f"{p} {source} not usable",
                           "stroke": fmt.rgb(UNUSED_COLOR, 0.9),
                           "width": 1.25 if source == "onboard" else 1.75,
                           "dash": (4.0, 3.0) if source == "onboard" else (8.0, 3.0),
                           "points": {"show": False}})
    return tuple(series), tuple(bands)


def plot_axes(axis: str, time_title: bool = True) -> tuple[dict, dict]:
    """Titled axes; the y axis wide enough for ``-0.0015`` beside its title (uPlot
    draws what does not fit over the title or off the canvas: the minus sign went
    first)."""
    x = {"size": 28, "space": 50}
    if time_title:
        x.update(label=TIME_TITLE, labelSize=14, labelGap=0)
    return (x, {"label": f"{axis} [{UNITS}]", "size": 78, "labelSize": 14, "labelGap": 0,
                "space": 22})


PLOT_CURSOR = {"drag": {"x": False, "y": False, "setScale": False}}


# -- pure: readout -------------------------------------------------------------------
def legend_html() -> str:
    return ('<div style="font-size:0.75em;color:#495057">station <b>solid</b>, onboard '
            "<b>dashed</b>, flown model <b>dotted</b>, bands ±2σ; each term's colour as in "
            'its table; <b style="color:#868e96">grey</b>: not usable (why: on the plot)'
            "</div>")


def reason_html(text: str) -> str:
    """Why some of the plot below is grey, written over the top of that plot (it takes
    no room of its own, so the three plots still fit a laptop's screen)."""
    if not text:
        return '<div class="gcs-plot-reason" style="display:none"></div>'
    return ('<div style="position:relative;height:0;overflow:visible;z-index:5">'
            '<div class="gcs-plot-reason" style="position:absolute;top:4px;left:84px;right:8px;'
            f'font-size:0.72em;line-height:1.15;color:{fmt.LEVEL_COLORS["warn"]};'
            f'background:rgba(255,255,255,0.85);padding:0 3px">{fmt.esc(text)}</div></div>')


def _verdict(source: str, verdict: Any, estimate: Any) -> str:
    """``station ok`` in the verdict's one colour (``gcs.ui.verdicts``), ``✗`` when not
    usable; its reasons on hover, and in the readout's note."""
    if verdict is None:
        word = "—" if estimate is None else estimate.status.replace("_", " ")
        return f'{source} <span style="color:#868e96">{fmt.esc(word)}</span>'
    style = style_of(verdict)
    title = f' title="{fmt.esc("; ".join(verdict.reasons))}"' if verdict.reasons else ""
    word = style.word + ("" if style.usable else " ✗")
    state = "usable" if style.usable else "unusable"
    return (f'{source} <b class="gcs-verdict gcs-verdict-{state} {style.css}"{title} '
            f'style="color:{style.color}">{fmt.esc(word)}</b>')


def _cell(est: Any, p: str, verdict: Any) -> str:
    """A term's ``value ± 2σ`` (HTML), marked in amber with its relative bound when
    the verdict names it poorly determined."""
    if est is None or p not in est.parameters:
        return "—"
    text = fmt.esc(fmt.pm(est.named()[p], est.named_sigmas()[p]))
    poor = {} if verdict is None or not verdict.usable else verdict.poorly_determined
    if p not in poor:
        return text
    rel = poor[p]
    bound = f"±{100 * rel:.0f} %" if math.isfinite(rel) else "±∞"
    color = STYLES[POORLY_DETERMINED].color
    return (f'{text} <span class="gcs-poor" style="color:{color};font-weight:700">'
            f"({bound} poor)</span>")


def identified_text(summary: Mapping[str, Any] | None) -> str:
    """One axis's live identification in a line (``gcs.server.identifier``'s summary):
    where an input from outside the loop drove it, its band, the share of the angular
    acceleration explained on held-out data; "" when there is none."""
    if not summary:
        return ""
    stretches = summary.get("stretches_s") or []
    if not stretches:
        return "identified from the data: no input from outside the loop found"
    parts = ["excited " + ", ".join(f"{a:.0f}-{b:.0f} s" for a, b in stretches[-3:])]
    band = summary.get("band_hz")
    if band:
        parts.append(f"band {band[0]:g}-{band[1]:g} Hz")
    explained = summary.get("explained_held_out")
    if explained is not None:
        parts.append(f"{100 * explained:.0f} % explained held out")
    return "identified from the data: " + " · ".join(parts)


def readout_html(axis_model: Any, station: Any, onboard: Any, verdicts: Sequence[Any],
                 params: Mapping[str, float], t_s: float | None = None,
                 identified: Mapping[str, Any] | None = None) -> str:
    """One axis's terms: station and onboard value ± 2σ and the flown value, under the
    verdict of each source (its reasons on hover, and in words when not usable);
    ``t_s``: the newest vehicle time (the plot's 0); ``identified``: the axis's live
    identification (``identified_text``), a grey line under the notes."""
    axis = axis_model.axis
    motor = axis_model.motor_parameters
    colors = {p: fmt.PARAMETER_COLORS[k % len(fmt.PARAMETER_COLORS)]
              for k, p in enumerate(motor)}
    when = "" if t_s is None else f' <span style="font-weight:400">{fmt.vehicle_time(t_s)}</span>'
    pad = 'style="text-align:left;padding-left:6px"'
    rows = [f'<tr><th style="text-align:left">{fmt.esc(axis)}{when}</th>'
            f"<th {pad}>{_verdict('station', verdicts[0], station)}</th>"
            f"<th {pad}>{_verdict('onboard', verdicts[1], onboard)}</th>"
            f"<th {pad}>flown</th></tr>"]
    others = [p for p in axis_model.parameters if p not in motor]
    for p in (*motor, *others):
        cells = [_cell(est, p, v) for est, v in zip((station, onboard), verdicts, strict=True)]
        flown = params.get(P.model_param_name(p))
        name = (f'<b style="color:{fmt.rgb(colors[p])}">{fmt.esc(p)}</b>' if p in colors
                else fmt.esc(p))
        style = "" if p in colors else ' style="color:#868e96"'
        rows.append(f"<tr{style}><td>{name}</td>" + "".join(
            f'<td style="padding-left:6px">{c}</td>'
            for c in (*cells, fmt.esc(fmt.value(flown)))) + "</tr>")
    notes = []
    for src, v in zip(SOURCES, verdicts, strict=True):
        if v is None:
            continue
        style = style_of(v)
        if not style.usable and v.reasons:
            notes.append((style, f"{src} {style.word}: {'; '.join(v.reasons)}"))
        elif poor_terms_text(v):
            notes.append((style, f"{src} {style.word}: {poor_terms_text(v)} at 2σ "
                                 "(left out of a push unless named)"))
    note = "".join(f'<div class="gcs-readout-note" style="color:{s.color};white-space:normal">'
                   f"{fmt.esc(text)}</div>" for s, text in notes)
    line = identified_text(identified)
    if line:
        note += ('<div class="gcs-readout-identified" style="color:#495057;'
                 f'white-space:normal">{fmt.esc(line)}</div>')
    return (f'<div class="gcs-readout" data-axis="{fmt.esc(axis)}" '
            'style="font-size:0.72em;line-height:1.2;font-variant-numeric:tabular-nums;'
            'margin:2px 0 6px 0">'
            '<table style="border-collapse:collapse;white-space:nowrap">' + "".join(rows)
            + "</table>" + note + "</div>")


# -- the panel (viser) ---------------------------------------------------------------
class PlotsPanel:
    """One browser tab's plots and readouts, the axes one under the other."""

    def __init__(self, gui: Any, model: Any, window_s: float, max_points: int,
                 height_px: int = 150, order: float = 10.0) -> None:
        self.handles: dict[str, Any] = {}
        self.readouts: dict[str, Any] = {}
        self.ranges: dict[str, tuple[float, float]] = {}
        self.reasons: dict[str, Any] = {}
        self._shown: dict[str, str] = {}
        gui.add_html(legend_html(), order=order)
        last = len(model.axes) - 1
        for k, axis_model in enumerate(model.axes):
            axis = axis_model.axis
            params = axis_model.motor_parameters
            series, bands = plot_series(params)
            empty = plot_data({}, params, 0.0, window_s, max_points)
            self.ranges[axis] = plot_range(())
            self.reasons[axis] = gui.add_html(reason_html(""), order=order + 0.5 + 2 * k)
            self.handles[axis] = gui.add_uplot(
                empty, series, bands=bands, scales=plot_scales(self.ranges[axis]),
                axes=plot_axes(axis, time_title=k == last), cursor=PLOT_CURSOR,
                legend={"show": False}, height=height_px + (14 if k == last else 0),
                padding=(6, 10, 0, 0), order=order + 1 + 2 * k)
            self.readouts[axis] = gui.add_html(
                readout_html(axis_model, None, None, (None, None), {}), order=order + 2 + 2 * k)

    def show(self, data: Mapping[str, tuple[np.ndarray, ...]],
             readouts: Mapping[str, str], reasons: Mapping[str, str] | None = None) -> None:
        for axis, text in (reasons or {}).items():
            html = reason_html(text)
            if self._shown.get(f"reason.{axis}") != html:
                self.reasons[axis].content = html
                self._shown[f"reason.{axis}"] = html
        for axis, d in data.items():
            y_range = plot_range(d, self.ranges[axis])
            if y_range != self.ranges[axis]:  # rebuilds the chart: rarely (hysteresis)
                self.ranges[axis] = y_range
                self.handles[axis].scales = plot_scales(y_range)
            self.handles[axis].data = d
        for axis, text in readouts.items():
            if self._shown.get(axis) != text:
                self.readouts[axis].content = text
                self._shown[axis] = text
