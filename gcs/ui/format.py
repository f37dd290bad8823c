"""Text, numbers and colours for every dashboard panel (pure: no viser, no clock).

One place says how a value is written, so the status strip, the alarm list, the
plots' readouts and the controls agree: a value with its 2σ bound is ``-0.0951 ±
0.0038``; a change is ``-29 %``; a wall-clock time is the station's local
``HH:MM:SS``; a vehicle time is seconds since the vehicle started, ``123.4 s``;
angles are degrees with a sign, ``+2.1°``.

Colours: a level is ``ok`` (green), ``warn`` (amber), ``alarm`` (red), ``off``
(grey: known and off, or unknown) or ``info`` (blue); ``LEVEL_COLORS`` maps each
to a CSS colour. Plot colours are one per model parameter, distinct within an axis
(``PARAMETER_COLORS``), the station solid, the vehicle's onboard estimate dashed and
the flown model dotted.
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Sequence
from typing import Any

LEVELS = ("ok", "warn", "alarm", "off", "info")
LEVEL_COLORS = {"ok": "#2b8a3e", "warn": "#e67700", "alarm": "#c92a2a", "off": "#868e96",
                "info": "#1c7ed6"}
"""CSS colour of each level (text and chip borders)."""
LEVEL_BACKGROUNDS = {"ok": "#ebfbee", "warn": "#fff4e6", "alarm": "#fff5f5", "off": "#f1f3f5",
                     "info": "#e7f5ff"}

PARAMETER_COLORS = ((28, 126, 214), (240, 140, 0), (55, 178, 77), (174, 62, 201))
"""RGB of the 1st..4th parameter of an axis (motor terms: roll Br, Cr; yaw By1..By4)."""


def rgb(color: Sequence[int], alpha: float | None = None) -> str:
    """``rgb(28,126,214)``, or ``rgba(...)`` with ``alpha``."""
    r, g, b = (int(c) for c in color)
    return f"rgb({r},{g},{b})" if alpha is None else f"rgba({r},{g},{b},{alpha:g})"


def finite(x: float | None) -> bool:
    return x is not None and isinstance(x, int | float) and math.isfinite(x)


def value(x: float | None, digits: int = 4) -> str:
    """A number with ``digits`` significant digits, a real minus sign kept: ``-0.0951``;
    ``—`` when unknown."""
    if not finite(x):
        return "—"
    return f"{x:.{digits}g}"


def two_sigma(sigma: float | None) -> str:
    """The 2σ bound of a standard error: ``0.0038``; ``∞`` when unknown."""
    if not finite(sigma):
        return "∞"
    return f"{2 * sigma:.2g}"


def pm(x: float | None, sigma: float | None, digits: int = 4) -> str:
    """``-0.0951 ± 0.0038`` (value ± 2σ)."""
    return f"{value(x, digits)} ± {two_sigma(sigma)}"


def percent(fraction: float | None, digits: int = 0) -> str:
    """A relative change: ``-29 %`` (``+0.0 %`` with one digit); ``—`` when unknown."""
    if not finite(fraction):
        return "—"
    return f"{100 * fraction:+.{digits}f} %"


def wall_clock(wall_s: float | None) -> str:
    """The station's local time of day, ``14:03:27`` (``—`` when unknown)."""
    if not finite(wall_s):
        return "—"
    return time.strftime("%H:%M:%S", time.localtime(wall_s))


def vehicle_time(t_s: float | None, digits: int = 1) -> str:
    """Vehicle time: ``123.4 s`` (``—`` when unknown)."""
    if not finite(t_s):
        return "—"
    return f"{t_s:.{digits}f} s"


def duration(seconds: float | None) -> str:
    """A short duration: ``0.8 s``, ``42 s``, ``3 min 05 s``."""
    if not finite(seconds):
        return "—"
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    minutes, s = divmod(int(seconds), 60)
    return f"{minutes} min {s:02d} s"


def degrees(angle_rad: float | None, digits: int = 1) -> str:
    """``+2.1°`` (``—`` when unknown)."""
    if not finite(angle_rad):
        return "—"
    return f"{math.degrees(angle_rad):+.{digits}f}°"


def attitude(attitude_rad: Sequence[float] | None) -> str:
    """``roll +2.1° pitch -0.5° yaw +123.4°`` (heading kept in -180..180)."""
    if attitude_rad is None:
        return "roll — pitch — yaw —"
    roll, pitch, yaw = attitude_rad
    return f"roll {degrees(roll)} pitch {degrees(pitch)} yaw {degrees(yaw)}"


def vehicle_words(session: Any) -> str | None:
    """``vehicle 2 (bravo)``: the vehicle of ``session`` (its ``identity()``), or None
    for one that cannot say (a lone session, a test's stand-in)."""
    identity = getattr(session, "identity", None)
    if not callable(identity):
        return None
    which = identity()
    return f"vehicle {which['sysid']}" + (f" ({which['name']})" if which.get("name") else "")


def turned_refusal(action: str, shown: Any, following: Any, what: str = "",
                   outcome: str = "nothing was sent") -> str:
    """An action refused because it was asked of what the tab showed for the vehicle of
    ``shown`` after the tab turned to that of ``following``, not drawn yet (viser hands
    a click to its thread pool: it can arrive after the turn). ``what``: what of the
    vehicle the tab showed (``"the card of "``)."""
    was = vehicle_words(shown) or "another vehicle"
    now = vehicle_words(following) or "another vehicle"
    return (f"{action}: asked while this tab showed {what}{was}, but it has turned to {now}, "
            f"not drawn yet; {outcome}")


def esc(text: object) -> str:
    return html.escape(str(text))


def chip(label: str, text: str, level: str, title: str | None = None) -> str:
    """One status-strip indicator as HTML: a small caption over a coloured word."""
    color, background = LEVEL_COLORS[level], LEVEL_BACKGROUNDS[level]
    tip = f' title="{esc(title)}"' if title else ""
    return (f'<span class="gcs-chip gcs-{level}"{tip} style="display:inline-block;'
            f"margin:0 4px 4px 0;padding:1px 6px;border:1px solid {color};border-radius:4px;"
            f'background:{background};line-height:1.25">'
            f'<span style="font-size:0.68em;color:#495057;letter-spacing:0.02em">'
            f'{esc(label)}</span><br><b style="color:{color};font-size:0.86em">'
            f"{esc(text)}</b></span>")
