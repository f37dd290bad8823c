"""The campaign's compare and trend views, from the page's rows (``gcs.campaign.listing``)
to the points the pictures draw (``gcs.campaign.svg``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import datetime
from typing import Any

from gcs.campaign import svg
from gcs.estimator.model import FRAMES, model_for

_AXIS_OF = {name: axis.axis for frame in FRAMES for axis in model_for(frame).axes
            for name in axis.parameters}
_ORDER = {name: i for i, name in enumerate(
    dict.fromkeys(n for frame in FRAMES for n in model_for(frame).parameter_names))}


def axis_of(term: str) -> str | None:
    return _AXIS_OF.get(term)


def term_order(terms: Sequence[str]) -> list[str]:
    """Terms in the models' order (roll, pitch, yaw; damping first)."""
    return sorted(set(terms), key=lambda t: (_ORDER.get(t, len(_ORDER)), t))


def _start_s(row: Mapping[str, Any]) -> float:
    try:
        return datetime.fromisoformat(str(row.get("start_utc"))).timestamp()
    except ValueError:
        return 0.0


def point(row: Mapping[str, Any], term: str) -> dict[str, Any] | None:
    """The row's ``term`` as a picture's point (None: the flight has no such term)."""
    entry = (row.get("terms") or {}).get(term)
    if entry is None:
        return None
    value, two_sigma, usable = entry
    axis = (row.get("axes") or {}).get(axis_of(term) or "", {})
    return {"id": row.get("id"), "vehicle": row.get("vehicle"), "x": _start_s(row),
            "label": f"{row.get('vehicle')} {str(row.get('start_utc', ''))[:16]}",
            "value": value, "two_sigma": two_sigma, "usable": usable,
            "verdict": axis.get("verdict", ""),
            "flown": tuple((row.get("flown") or {}).get(term) or (None, None)),
            "push": bool((row.get("marks") or {}).get("push")),
            "fault": bool((row.get("marks") or {}).get("fault")),
            "pushes_text": row.get("pushes", ""), "faults_text": row.get("faults", "")}


COMPARE_WIDTH = 360
COMPARE_PER_FLIGHT = 30
"""A compare figure is this wide, or wider by this much a flight for more than ten."""


def compare(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Every term of the chosen flights, one picture each, the flights numbered in the
    order given (a vehicle's twenty flights get a figure wide enough to read)."""
    width = max(COMPARE_WIDTH, min(1400, 70 + COMPARE_PER_FLIGHT * len(rows)))
    terms = term_order([t for r in rows for t in (r.get("terms") or {})])
    key = [{"n": i, "id": r.get("id"), "vehicle": r.get("vehicle"),
            "start_utc": r.get("start_utc"), "path": r.get("path"), "kind": r.get("kind"),
            "pushes": r.get("pushes"), "faults": r.get("faults"), "card": r.get("card")}
           for i, r in enumerate(rows, start=1)]
    pictures = []
    for term in terms:
        items = [point(r, term) or {"id": r.get("id"), "value": None} for r in rows]
        pictures.append({"term": term, "axis": axis_of(term),
                         "svg": svg.compare_svg(term, items, width=width)})
    return {"flights": key, "terms": pictures, "width": width}


def trend(rows: Sequence[Mapping[str, Any]], term: str,
          flags: Sequence[Mapping[str, Any]] = (), width: int = 960) -> dict[str, Any]:
    """``term`` across ``rows`` over time, with the fleet summary's flags of that term."""
    points = [p for r in rows if (p := point(r, term)) is not None]
    present = {p["vehicle"] for p in points}
    mine: dict[str, dict[str, Any]] = {}
    for f in flags:  # one flag a vehicle, naming each reference it dropped against
        if f.get("parameter") != term or f.get("vehicle") not in present:
            continue
        flag = mine.setdefault(f["vehicle"], {"id": f.get("id"), "reasons": [], "against": []})
        flag["reasons"].append(f.get("reason"))
        against = "its own history" if f.get("reference") == "history" else "the fleet"
        flag["against"].append(f"{100 * f.get('drop_fraction', 0):.0f} % below {against}")
        flag["reason"] = "; ".join(flag["reasons"])
        flag["short"] = f"motor {f.get('motor')} " + ", ".join(flag["against"])
    return {"term": term, "points": len(points), "flags": list(mine.values()),
            "svg": svg.trend_svg(term, points, mine, width=width)}
