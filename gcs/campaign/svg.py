"""The campaign's pictures as SVG, drawn here (no plotting library, no script): a term's
trend across flights, a term compared between chosen flights, a term over one flight.

Every picture states what it shows: the estimate with its ±2σ (a band through the
flights of a vehicle, bars at each flight), the model the vehicle flew (dotted steps:
before each flight, and after it when a push changed it), pushes (violet ▼) and faults
(red ✕: injected, or a change the station detected) marked above the flight they
happened in, and the fleet summary's flag (a red ring, the reason in its tooltip and the
legend). A flight whose axis is not usable (not excited, poorly determined term, ...)
is drawn hollow and grey, outside the band: a value nobody should read as a trend.
Elements carry ``class`` and ``data-*`` attributes, so a test (or a script) can read
what was drawn.

The SVG scales to its container (``viewBox``); text is 11-12 px at the drawn size.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

VEHICLE_COLORS = ("#1c7ed6", "#f08c00", "#2f9e44", "#ae3ec9", "#0c8599", "#e8590c",
                  "#5c940d", "#d6336c", "#5f3dc4", "#495057")
PUSH_COLOR = "#7048e8"
FAULT_COLOR = "#c92a2a"
FLAG_COLOR = "#e03131"
UNUSABLE_COLOR = "#adb5bd"
FLOWN_COLOR = "#212529"


def unit_of(term: str) -> str:
    """A damping term (``A...``) is 1/s; an effectiveness term rad/s²/µs."""
    return "1/s" if term.startswith("A") else "rad/s²/µs"


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _num(v: float) -> str:
    return f"{v:.1f}"


def fmt_value(v: float | None, digits: int = 4) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:.{digits}g}"


def _finite(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) \
        and math.isfinite(x) else None


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values (1, 2, 5 times a power of ten) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / max(count, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks, v = [], first
    while v <= hi + 1e-9 * step:
        ticks.append(0.0 if abs(v) < step * 1e-9 else v)
        v += step
    return ticks


class Frame:
    """A plot's drawing area: data (x, y) to pixels."""

    def __init__(self, width: int, height: int, left: int, right: int, top: int,
                 bottom: int, x: tuple[float, float], y: tuple[float, float]) -> None:
        self.width, self.height = width, height
        self.x0, self.x1 = left, width - right
        self.y0, self.y1 = top, height - bottom
        self.xr = x if x[1] > x[0] else (x[0] - 0.5, x[0] + 0.5)
        self.yr = y if y[1] > y[0] else (y[0] - (abs(y[0]) or 1.0) * 0.1,
                                         y[0] + (abs(y[0]) or 1.0) * 0.1)

    def px(self, x: float) -> float:
        return self.x0 + (x - self.xr[0]) / (self.xr[1] - self.xr[0]) * (self.x1 - self.x0)

    def py(self, y: float) -> float:
        y = min(max(y, self.yr[0]), self.yr[1])
        return self.y1 - (y - self.yr[0]) / (self.yr[1] - self.yr[0]) * (self.y1 - self.y0)

    def inside(self, y: float) -> bool:
        return self.yr[0] <= y <= self.yr[1]

    def y_axis(self, label: str) -> list[str]:
        out = []
        for v in nice_ticks(*self.yr):
            y = self.py(v)
            out.append(f"<line class='grid' x1='{self.x0}' x2='{self.x1}' y1='{_num(y)}' "
                       f"y2='{_num(y)}' stroke='#e9ecef'/>"
                       f"<text x='{self.x0 - 6}' y='{_num(y + 4)}' text-anchor='end' "
                       f"font-size='11' fill='#495057'>{_e(fmt_value(v, 3))}</text>")
        mid = (self.y0 + self.y1) / 2
        out.append(f"<text x='12' y='{_num(mid)}' font-size='11' fill='#495057' "
                   f"text-anchor='middle' transform='rotate(-90 12 {_num(mid)})'>"
                   f"{_e(label)}</text>")
        out.append(f"<rect x='{self.x0}' y='{self.y0}' width='{self.x1 - self.x0}' "
                   f"height='{self.y1 - self.y0}' fill='none' stroke='#ced4da'/>")
        return out


def _open(width: int, height: int, label: str, cls: str, data: Mapping[str, Any]) -> str:
    attrs = "".join(f" data-{k}='{_e(v)}'" for k, v in data.items())
    return (f"<svg xmlns='http://www.w3.org/2000/svg' class='{cls}' viewBox='0 0 {width} "
            f"{height}' width='100%' role='img' aria-label='{_e(label)}'{attrs} "
            "font-family='system-ui,-apple-system,Segoe UI,Roboto,Arial,sans-serif'>"
            f"<title>{_e(label)}</title>")


def _y_range(values: list[float]) -> tuple[float, float]:
    if not values:
        return (-1.0, 1.0)
    lo, hi = min(values), max(values)
    pad = (hi - lo) * 0.08 or abs(hi) * 0.1 or 1.0
    return lo - pad, hi + pad


def _marks(point: Mapping[str, Any], x: float, top: float) -> list[str]:
    out = []
    if point.get("push"):
        out.append(f"<path class='push' data-id='{_e(point.get('id'))}' d='M{_num(x - 5)},"
                   f"{_num(top - 11)} h10 l-5,8 z' fill='{PUSH_COLOR}'><title>push: "
                   f"{_e(point.get('pushes_text', 'a push in this flight'))}</title></path>")
    if point.get("fault"):
        y = top - (22 if point.get("push") else 8)
        out.append(f"<text class='fault' data-id='{_e(point.get('id'))}' x='{_num(x)}' "
                   f"y='{_num(y)}' text-anchor='middle' font-size='13' font-weight='700' "
                   f"fill='{FAULT_COLOR}'>✕<title>fault: "
                   f"{_e(point.get('faults_text', 'a fault in this flight'))}</title></text>")
    return out


def _point(frame: Frame, point: Mapping[str, Any], x: float, color: str) -> list[str]:
    """One flight's estimate: a dot with its 2σ bar (hollow grey if not usable)."""
    v, s = _finite(point.get("value")), _finite(point.get("two_sigma"))
    if v is None:
        return []
    usable = bool(point.get("usable")) and s is not None
    tip = (f"{point.get('label', '')}: {fmt_value(v)}"
           + (f" ± {fmt_value(s, 2)}" if s is not None else " (unbounded)")
           + ("" if usable else f" — not usable: {point.get('verdict', '')}"))
    attrs = (f"data-id='{_e(point.get('id'))}' data-vehicle='{_e(point.get('vehicle'))}' "
             f"data-value='{v:.6g}' data-usable='{str(usable).lower()}'")
    out = []
    y = frame.py(v)
    if usable:
        out.append(f"<line class='bar' x1='{_num(x)}' x2='{_num(x)}' "
                   f"y1='{_num(frame.py(v - s))}' y2='{_num(frame.py(v + s))}' "
                   f"stroke='{color}' stroke-width='1.5'/>")
        out.append(f"<circle class='point' {attrs} cx='{_num(x)}' cy='{_num(y)}' r='4' "
                   f"fill='{color}'><title>{_e(tip)}</title></circle>")
    elif frame.inside(v):
        out.append(f"<circle class='point' {attrs} cx='{_num(x)}' cy='{_num(y)}' r='4' "
                   f"fill='white' stroke='{UNUSABLE_COLOR}' stroke-width='1.5'>"
                   f"<title>{_e(tip)}</title></circle>")
    else:  # off the scale of the usable values: a hollow arrow at the edge it lies past
        up = v > frame.yr[1]
        edge = frame.y0 + 2 if up else frame.y1 - 2
        tip_y = edge + (-1 if up else 1)
        base_y = edge + (7 if up else -7)
        out.append(f"<path class='point offscale' {attrs} d='M{_num(x)},{_num(tip_y)} "
                   f"L{_num(x - 4)},{_num(base_y)} L{_num(x + 4)},{_num(base_y)} z' "
                   f"fill='white' stroke='{UNUSABLE_COLOR}' stroke-width='1.5'>"
                   f"<title>{_e(tip)} (off the scale)</title></path>")
    return out


def _legend(items: list[tuple[str, str]], x: float, y: float) -> list[str]:
    """``(swatch svg, label)`` pairs in one line from (x, y)."""
    out = []
    for swatch, label in items:
        out.append(f"<g transform='translate({_num(x)},{_num(y)})'>{swatch}"
                   f"<text x='16' y='4' font-size='11' fill='#343a40'>{_e(label)}</text></g>")
        x += 26 + 6.2 * len(label)
    return out


def _dot(color: str) -> str:
    return f"<circle cx='5' cy='0' r='4' fill='{color}'/>"


_FLOWN_SWATCH = (f"<line x1='0' x2='12' y1='0' y2='0' stroke='{FLOWN_COLOR}' "
                 "stroke-dasharray='2 2'/>")
_PUSH_SWATCH = f"<path d='M0,-5 h10 l-5,8 z' fill='{PUSH_COLOR}'/>"
_FAULT_SWATCH = (f"<text x='5' y='4' text-anchor='middle' font-size='13' font-weight='700' "
                 f"fill='{FAULT_COLOR}'>✕</text>")
_FLAG_SWATCH = f"<circle cx='5' cy='0' r='5' fill='none' stroke='{FLAG_COLOR}' stroke-width='2'/>"
_UNUSABLE_SWATCH = (f"<circle cx='5' cy='0' r='4' fill='white' stroke='{UNUSABLE_COLOR}' "
                    "stroke-width='1.5'/>")


def _flown_path(frame: Frame, xs: list[float], flown: list[tuple[Any, Any]]) -> str | None:
    """The flown model as steps: at each flight its value before, then after, held
    until the next flight."""
    points = []
    last_y = None
    for x, (before, after) in zip(xs, flown, strict=True):
        b, a = _finite(before), _finite(after)
        if b is None and a is None:
            continue
        b = a if b is None else b
        a = b if a is None else a
        if last_y is not None:
            points.append(f"L{_num(x)},{_num(last_y)}")
        points.append(f"{'L' if points else 'M'}{_num(x)},{_num(frame.py(b))}")
        points.append(f"L{_num(x)},{_num(frame.py(a))}")
        last_y = frame.py(a)
    return "".join(points) if len(points) > 1 else None


def _xy(frame: Frame, x: float, y: float) -> str:
    return f"{_num(frame.px(float(x)))},{_num(frame.py(y))}"


def _date_ticks(lo: float, hi: float) -> list[tuple[float, str]]:
    steps = ((3600.0, "%H:%M"), (6 * 3600.0, "%d %b %H:%M"), (86400.0, "%d %b"),
             (7 * 86400.0, "%d %b"), (30 * 86400.0, "%b %Y"))
    step, fmt = next((s for s in steps if (hi - lo) / s[0] <= 8), steps[-1])
    first = math.ceil(lo / step) * step
    ticks = []
    v = first
    while v <= hi:
        ticks.append((v, datetime.fromtimestamp(v, UTC).strftime(fmt)))
        v += step
    if not ticks:
        ticks.append((lo, datetime.fromtimestamp(lo, UTC).strftime("%d %b %H:%M")))
    return ticks


def trend_svg(term: str, points: Sequence[Mapping[str, Any]],
              flags: Mapping[str, Mapping[str, Any]] | None = None,
              width: int = 960, height: int = 340) -> str:
    """One term across flights over time, a colour per vehicle.

    ``points``: per flight ``id``, ``vehicle``, ``x`` (its start, s since the epoch),
    ``label``, ``value``, ``two_sigma``, ``usable``, ``verdict``, ``flown`` ((before,
    after) or None), ``push``, ``fault`` (and their texts). ``flags``: vehicle -> the
    summary's drop of this term (``id`` of the judged flight, ``reason``)."""
    flags = dict(flags or {})
    vehicles = sorted({str(p.get("vehicle")) for p in points})
    colors = {v: VEHICLE_COLORS[i % len(VEHICLE_COLORS)] for i, v in enumerate(vehicles)}
    label = f"{term} across flights: estimate ±2σ per vehicle, flown model dotted"
    if not points:
        return (_open(width, 80, label, "trend", {"term": term}) +
                f"<text x='10' y='40' font-size='13'>No flight has estimated {_e(term)} "
                "yet.</text></svg>")
    xs = [float(p["x"]) for p in points]
    lo_x, hi_x = min(xs), max(xs)
    pad = (hi_x - lo_x) * 0.04 or 43200.0
    ys: list[float] = []
    for p in points:
        v, s = _finite(p.get("value")), _finite(p.get("two_sigma"))
        if v is not None and s is not None and p.get("usable"):
            ys += [v - s, v + s]
        for f in p.get("flown") or ():
            if _finite(f) is not None:
                ys.append(float(f))
    if not ys:
        ys = [v for p in points if (v := _finite(p.get("value"))) is not None]
    legend_rows = 2 if flags else 1
    top = 40 + 16 * legend_rows
    frame = Frame(width, height, 74, 16, top, 34, (lo_x - pad, hi_x + pad), _y_range(ys))
    out = [_open(width, height, label, "trend", {"term": term})]
    out += frame.y_axis(f"{term} [{unit_of(term)}]")
    for v, text in _date_ticks(*frame.xr):
        x = frame.px(v)
        out.append(f"<line x1='{_num(x)}' x2='{_num(x)}' y1='{frame.y1}' y2='{frame.y1 + 4}' "
                   f"stroke='#868e96'/><text x='{_num(x)}' y='{frame.y1 + 16}' "
                   f"text-anchor='middle' font-size='11' fill='#495057'>{_e(text)}</text>")
    for vehicle in vehicles:
        mine = sorted((p for p in points if str(p.get("vehicle")) == vehicle),
                      key=lambda p: float(p["x"]))
        color = colors[vehicle]
        out.append(f"<g class='series' data-vehicle='{_e(vehicle)}'>")
        good = [p for p in mine if p.get("usable") and _finite(p.get("value")) is not None
                and _finite(p.get("two_sigma")) is not None]
        if len(good) > 1:
            upper = [_xy(frame, p["x"], p["value"] + p["two_sigma"]) for p in good]
            lower = [_xy(frame, p["x"], p["value"] - p["two_sigma"]) for p in reversed(good)]
            out.append(f"<polygon class='band' points='{' '.join(upper + lower)}' "
                       f"fill='{color}' fill-opacity='0.15' stroke='none'/>")
            line = " ".join(_xy(frame, p["x"], p["value"]) for p in good)
            out.append(f"<polyline class='line' points='{line}' fill='none' stroke='{color}' "
                       "stroke-width='1.2'/>")
        flown = _flown_path(frame, [frame.px(float(p["x"])) for p in mine],
                            [tuple(p.get("flown") or (None, None)) for p in mine])
        if flown:
            out.append(f"<path class='flown' d='{flown}' fill='none' stroke='{color}' "
                       "stroke-width='1.2' stroke-dasharray='2 3'/>")
        for p in mine:
            x = frame.px(float(p["x"]))
            out += _point(frame, p, x, color)
            out += _marks(p, x, frame.y0)
        flag = flags.get(vehicle)
        if flag is not None:
            judged = next((p for p in mine if p.get("id") == flag.get("id")), None)
            if judged is not None and _finite(judged.get("value")) is not None:
                x, y = frame.px(float(judged["x"])), frame.py(judged["value"])
                out.append(f"<g class='flag' data-vehicle='{_e(vehicle)}' "
                           f"data-id='{_e(judged.get('id'))}'><circle cx='{_num(x)}' "
                           f"cy='{_num(y)}' r='9' fill='none' stroke='{FLAG_COLOR}' "
                           f"stroke-width='2.5'/><title>{_e(flag.get('reason'))}</title></g>")
        out.append("</g>")
    legend = [(_dot(colors[v]), v) for v in vehicles[:10]]
    if len(vehicles) > 10:
        legend.append(("", f"+{len(vehicles) - 10} more"))
    out += _legend(legend, frame.x0, 14)
    out += _legend([("<rect x='0' y='-5' width='12' height='10' fill='#868e96' "
                     "fill-opacity='0.25'/>", "±2σ band"), (_FLOWN_SWATCH, "flown model"),
                    (_UNUSABLE_SWATCH, "not usable"), (_PUSH_SWATCH, "push"),
                    (_FAULT_SWATCH, "fault")], frame.x0, 30)
    if flags:
        text = "; ".join(f"{v}: {f.get('short', 'flagged')}" for v, f in sorted(flags.items()))
        out += _legend([(_FLAG_SWATCH, f"flagged — {text}")], frame.x0, 46)
    out.append("</svg>")
    return "".join(out)


def compare_svg(term: str, items: Sequence[Mapping[str, Any]], width: int = 360,
                height: int = 210) -> str:
    """One term of the chosen flights side by side, numbered as chosen: each flight's
    estimate ±2σ, the model flown (a black tick before, a hollow one after when it
    changed), pushes and faults above it. ``items`` as ``trend_svg``'s points (``x``
    not used)."""
    label = f"{term} of {len(items)} flights: estimate ±2σ, flown model black"
    ys: list[float] = []
    for p in items:
        v, s = _finite(p.get("value")), _finite(p.get("two_sigma"))
        if v is not None and s is not None and p.get("usable"):
            ys += [v - s, v + s]
        ys += [f for f in (_finite(x) for x in p.get("flown") or ()) if f is not None]
    if not ys:
        ys = [v for p in items if (v := _finite(p.get("value"))) is not None]
    frame = Frame(width, height, 64, 10, 34, 26, (0.5, len(items) + 0.5), _y_range(ys))
    out = [_open(width, height, label, "compare", {"term": term})]
    out.append(f"<text x='{frame.x0}' y='14' font-size='12' font-weight='600' "
               f"fill='#212529'>{_e(term)}</text>")
    out += frame.y_axis(unit_of(term))
    for i, p in enumerate(items, start=1):
        x = frame.px(i)
        color = VEHICLE_COLORS[(i - 1) % len(VEHICLE_COLORS)]
        out.append(f"<text x='{_num(x)}' y='{frame.y1 + 15}' text-anchor='middle' "
                   f"font-size='11' fill='#495057'>{i}</text>")
        out += _point(frame, p, x, color)
        before, after = (tuple(p.get("flown") or (None, None)) + (None, None))[:2]
        b, a = _finite(before), _finite(after)
        for value, fill, what in ((b, FLOWN_COLOR, "flown before"),
                                  (a if a is not None and a != b else None, "white",
                                   "flown after (changed in flight)")):
            if value is not None and frame.inside(value):
                y = frame.py(value)
                out.append(f"<rect class='flown' data-id='{_e(p.get('id'))}' "
                           f"x='{_num(x - 9)}' y='{_num(y - 1.5)}' width='18' height='3' "
                           f"fill='{fill}' stroke='{FLOWN_COLOR}' stroke-width='0.8'>"
                           f"<title>{_e(what)}: {_e(fmt_value(value))}</title></rect>")
        out += _marks(p, x, frame.y0)
    out.append("</svg>")
    return "".join(out)


def history_svg(term: str, t: Sequence[float], value: Sequence[float],
                two_sigma: Sequence[float], usable: Sequence[bool], width: int = 900,
                height: int = 170) -> str:
    """One term over one flight: the estimate with its ±2σ band where the axis was
    usable, grey where not."""
    label = f"{term} over the flight: estimate ±2σ (grey: not usable)"
    pts = [(float(a), _finite(v), _finite(s), bool(u))
           for a, v, s, u in zip(t, value, two_sigma, usable, strict=False)]
    good = [(a, v, s) for a, v, s, u in pts if u and v is not None and s is not None]
    ys = [y for a, v, s in good for y in (v - s, v + s)] or \
        [v for _, v, _, _ in pts if v is not None]
    if not pts:
        return (_open(width, 60, label, "history", {"term": term}) +
                "<text x='10' y='30' font-size='12'>no estimates</text></svg>")
    frame = Frame(width, height, 74, 12, 22, 28, (pts[0][0], pts[-1][0]), _y_range(ys))
    out = [_open(width, height, label, "history", {"term": term})]
    out.append(f"<text x='{frame.x0}' y='14' font-size='12' font-weight='600'>{_e(term)}</text>")
    out += frame.y_axis(unit_of(term))
    for v in nice_ticks(*frame.xr, count=8):
        x = frame.px(v)
        out.append(f"<text x='{_num(x)}' y='{frame.y1 + 16}' text-anchor='middle' "
                   f"font-size='11' fill='#495057'>{v:g} s</text>")
    grey = [f"{_num(frame.px(a))},{_num(frame.py(v))}" for a, v, _, _ in pts
            if v is not None and frame.inside(v)]
    if grey:  # every estimate, under the usable runs drawn over it
        out.append(f"<polyline class='all' points='{' '.join(grey)}' fill='none' "
                   f"stroke='{UNUSABLE_COLOR}' stroke-width='1'/>")
    run: list[tuple[float, float, float]] = []

    def flush() -> None:
        if len(run) > 1:
            upper = [f"{_num(frame.px(a))},{_num(frame.py(v + s))}" for a, v, s in run]
            lower = [f"{_num(frame.px(a))},{_num(frame.py(v - s))}" for a, v, s in reversed(run)]
            out.append(f"<polygon class='band' points='{' '.join(upper + lower)}' "
                       f"fill='{VEHICLE_COLORS[0]}' fill-opacity='0.18'/>")
            out.append("<polyline class='line' points='" + " ".join(
                f"{_num(frame.px(a))},{_num(frame.py(v))}" for a, v, _ in run) +
                f"' fill='none' stroke='{VEHICLE_COLORS[0]}' stroke-width='1.3'/>")
        run.clear()

    for a, v, s, u in pts:
        if u and v is not None and s is not None:
            run.append((a, v, s))
        else:
            flush()
    flush()
    out.append("</svg>")
    return "".join(out)
