"""A flight of the campaign as the sessions page lists it: one row, in words.

Made from the flight's record (``gcs.campaign.flights``: the fleet's rows per axis and
what was flown). Every column says what the log holds and no more: what a log does not
record (a CSV's faults, a plain tlog's test card) is ``not recorded``, never ``none``;
an axis's verdict is the estimator's word with its one colour (``gcs.ui.verdicts``),
``poorly determined`` for a usable axis with wide terms, as on every other surface.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from gcs.fleet import ERROR_COLUMN, SIGMA_SUFFIX
from gcs.ui.verdicts import POORLY_DETERMINED, STYLES, VerdictStyle

NOT_RECORDED = "not recorded"
AXES = ("roll", "pitch", "yaw")


def verdict_style(row: Mapping[str, Any]) -> VerdictStyle:
    """The shown verdict of a fleet row (``gcs.ui.verdicts.style_of``'s rule)."""
    if row.get("trusted") and row.get("poorly_determined"):
        return STYLES[POORLY_DETERMINED]
    word = row.get("verdict") or "no verdict"
    style = STYLES.get(word)
    return style if style is not None else VerdictStyle(word, "warn", bool(row.get("trusted")),
                                                        "")


def _finite(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) \
        and math.isfinite(x) else None


def _seconds(t: Any) -> str:
    t = _finite(t)
    return "" if t is None else f" at {t:.0f} s"


def excitation_text(rows: Sequence[Mapping[str, Any]], flown: Mapping[str, Any]
                    ) -> tuple[str, str]:
    """(in short, in full): ``identified: roll, pitch; not found: yaw`` and the same with
    each band (``roll 0.1-3.2 Hz``), then the operator's switching where the session
    recorded it."""
    short: dict[str, list[str]] = {}
    full: dict[str, list[str]] = {}
    for r in rows:
        kind = r.get("excitation") or "no record"
        band = f" {r['band_hz']} Hz" if kind == "identified" and r.get("band_hz") else ""
        short.setdefault(kind, []).append(str(r["axis"]))
        full.setdefault(kind, []).append(f"{r['axis']}{band}")
    switched = flown.get("excitation") or []
    operator = ""
    if switched:
        operator = " (operator: " + ", ".join(
            f"{'on' if s.get('on') else 'off'}{_seconds(s.get('t'))}" for s in switched) + ")"

    def text(groups: dict[str, list[str]]) -> str:
        return "; ".join(f"{kind}: {', '.join(axes)}" for kind, axes in groups.items())

    return text(short) + operator, text(full) + operator


def card_text(flown: Mapping[str, Any]) -> tuple[str, str | None]:
    """(the test cards run and their outcome, the last one's state) ."""
    if not flown.get("recorded"):
        return NOT_RECORDED, None
    cards = flown.get("cards") or []
    if not cards:
        return "none run", None
    parts = []
    for c in cards:
        state = str(c.get("state") or "?")
        failed = f" at {', '.join(c['failed'])}" if c.get("failed") else ""
        parts.append(f"{c.get('name')}: {state.upper()}{failed}")
    return "; ".join(parts), str(cards[-1].get("state"))


def faults_text(flown: Mapping[str, Any]) -> str:
    """The faults injected and cleared, and the changes the station detected."""
    if not flown.get("recorded"):
        return NOT_RECORDED
    parts = []
    for f in flown.get("faults") or []:
        if f.get("kind") == "cleared":
            parts.append(f"cleared{_seconds(f.get('t'))}")
        else:
            parts.append(f"motor {f.get('motor')} cut{_seconds(f.get('t'))}")
    for c in flown.get("changes") or []:
        rel = _finite(c.get("relative_change"))
        how = "" if rel is None else f" {100 * rel:+.0f} %"
        motor = f" motor {c['motor']}" if c.get("motor") else ""
        parts.append(f"detected {c.get('kind', 'change')}: {c.get('axis')}{motor}{how}")
    return "; ".join(parts) or "none"


def pushes_text(flown: Mapping[str, Any], kind: str) -> str:
    pushes = flown.get("pushes") or []
    if flown.get("recorded"):
        if not pushes:
            return "none"
        who = sorted({str(p.get("who")) for p in pushes if p.get("who")})
        return f"{len(pushes)} push{'es' if len(pushes) > 1 else ''}" + (
            f" ({', '.join(who)})" if who else "")
    if kind == "tlog" and flown.get("model_from"):
        return "model changed in flight" if pushes else "none seen in the log"
    return NOT_RECORDED


def actuator_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """``lag 32 ±4, delay 5 ±2 ms (identified)``: the actuator the estimate used."""
    r = next((r for r in rows if _finite(r.get("actuator_lag_ms")) is not None), None)
    if r is None:
        return ""

    def part(name: str) -> str:
        value = _finite(r.get(f"actuator_{name}_ms"))
        bound = _finite(r.get(f"actuator_{name}_2sigma_ms"))
        return f"{name} {value:.0f}" + (f" ±{bound:.0f}" if bound is not None else "")

    return f"{part('lag')}, {part('delay')} ms ({r.get('actuator_from') or '?'})"


def fit_text(rows: Sequence[Mapping[str, Any]]) -> tuple[str, str]:
    """(in short, per axis): the share of the angular acceleration explained on held-out
    data, where the estimator reports it (``99-100 % held out``)."""
    shares = [(r["axis"], x) for r in rows
              if (x := _finite(r.get("explained_held_out"))) is not None]
    if not shares:
        return "", ""
    lo, hi = (round(100 * f(x for _, x in shares)) for f in (min, max))
    short = f"{lo} % held out" if lo == hi else f"{lo}-{hi} % held out"
    return short, ", ".join(f"{a} {100 * x:.0f} %" for a, x in shares) + \
        " of the angular acceleration explained on held-out data"


def terms_of(rows: Iterable[Mapping[str, Any]]) -> dict[str, list]:
    """Every model term of the flight: name -> [value, 2σ, usable] (usable: its axis is
    trusted and the term not poorly determined)."""
    out: dict[str, list] = {}
    for r in rows:
        poor = set(filter(None, (r.get("poorly_determined") or "").split(",")))
        for key, value in r.items():
            if key.endswith(SIGMA_SUFFIX):
                name = key[: -len(SIGMA_SUFFIX)]
                out[name] = [_finite(r.get(name)), _finite(value),
                             bool(r.get("trusted")) and name not in poor]
    return out


def listing_row(base: Mapping[str, Any], record: Mapping[str, Any] | None,
                flags: Sequence[str] = ()) -> dict[str, Any]:
    """The page's row of one flight. ``base``: id, vehicle, path, kind, date, start_utc,
    date_from, state, error (the index's); ``record``: the cached record (None: not
    estimated yet); ``flags``: the fleet summary's reasons that name this flight."""
    row: dict[str, Any] = {**base, "flags": list(flags), "axes": {}, "terms": {}, "flown": {},
                           "marks": {"push": False, "fault": False}}
    if record is None:
        return row
    rows = [r for r in record.get("rows") or [] if r.get(ERROR_COLUMN) is None]
    failed = [r for r in record.get("rows") or [] if r.get(ERROR_COLUMN) is not None]
    flown = record.get("flown") or {}
    if failed:
        row["error"] = failed[0][ERROR_COLUMN]
        row["state"] = "failed"
    if rows:
        first = rows[0]
        row.update(duration_s=_finite(first.get("duration_s")), samples=first.get("samples"),
                   frame=first.get("frame"), estimator=first.get("estimator"))
    for r in rows:
        style = verdict_style(r)
        row["axes"][r["axis"]] = {
            "verdict": style.word, "level": style.level, "color": style.color,
            "usable": style.usable, "reasons": r.get("reasons") or "",
            "poorly_determined": r.get("poorly_determined") or "",
            "excitation": r.get("excitation"), "band_hz": r.get("band_hz"),
            "explained": _finite(r.get("explained_held_out"))}
    card, card_state = card_text(flown)
    before, after = flown.get("model_before") or {}, flown.get("model_after") or {}
    excitation, excitation_detail = excitation_text(rows, flown)
    fit, fit_detail = fit_text(rows)
    row.update(
        recorded=bool(flown.get("recorded")), excitation=excitation,
        excitation_detail=excitation_detail, card=card, card_state=card_state,
        faults=faults_text(flown), pushes=pushes_text(flown, str(base.get("kind"))),
        actuator=actuator_text(rows), fit=fit, fit_detail=fit_detail, terms=terms_of(rows),
        flown={name: [before.get(name), after.get(name)]
               for name in sorted(set(before) | set(after))},
        marks={"push": bool(flown.get("pushes")),
               "fault": any(f.get("kind") != "cleared" for f in flown.get("faults") or [])
               or bool(flown.get("changes"))},
        model_from=flown.get("model_from"))
    return row
