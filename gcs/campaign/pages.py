"""A plain log's page in the campaign (a session has its report, ``gcs.server.report``):
what the log is, each axis's verdict and why, every term ±2σ against the model flown,
what the estimator identified, and each term over the flight (``gcs.campaign.svg``).
One HTML page, offline (styles inline, pictures inline SVG)."""

from __future__ import annotations

import html
from collections.abc import Mapping
from typing import Any

from gcs.campaign import svg
from gcs.campaign.views import term_order
from gcs.fleet import ERROR_COLUMN

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,Arial,sans-serif;margin:20px;
color:#212529;max-width:1040px}h1{font-size:1.4em;margin:0 0 4px}h2{font-size:1.1em;
margin-top:1.4em;border-bottom:1px solid #dee2e6}table{border-collapse:collapse;
font-size:0.9em;margin:6px 0}td,th{border:1px solid #dee2e6;padding:3px 7px;text-align:left;
vertical-align:top}th{background:#f1f3f5}.note{color:#495057;font-size:0.88em}
.verdict{display:inline-block;padding:1px 7px;border-radius:9px;color:#fff;font-weight:600}
.error{color:#c92a2a;font-weight:600}a{color:#1864ab}figure{margin:6px 0}
"""


def _e(text: Any) -> str:
    return html.escape("—" if text is None or text == "" else str(text))


def _table(head: tuple[str, ...], rows: list[list[Any]], raw: bool = False) -> str:
    cell = (lambda c: str(c)) if raw else _e
    return ("<table><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{cell(c)}</td>" for c in r) + "</tr>"
                      for r in rows) + "</table>")


def flight_page(row: Mapping[str, Any], record: Mapping[str, Any] | None,
                back: str = "../") -> str:
    """The page of one flight from its listing row and its whole record."""
    title = f"{row.get('vehicle')} · {row.get('path')}"
    parts = ["<!doctype html><html lang='en'><head><meta charset='utf-8'>",
             "<meta name='viewport' content='width=device-width, initial-scale=1'>",
             f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
             f"<p class='note'><a href='{html.escape(back)}'>← all flights</a></p>",
             f"<h1>{_e(title)}</h1>"]
    facts = [["vehicle", row.get("vehicle")], ["file", row.get("path")],
             ["kind", row.get("kind")],
             ["started (UTC)", f"{row.get('start_utc')} (from the {row.get('date_from')})"],
             ["duration", None if row.get("duration_s") is None
              else f"{row['duration_s']:.1f} s ({row.get('samples')} samples)"],
             ["frame", row.get("frame")], ["estimator", row.get("estimator")],
             ["excitation", row.get("excitation_detail")], ["test card", row.get("card")],
             ["faults", row.get("faults")], ["pushes", row.get("pushes")],
             ["actuator", row.get("actuator")], ["fit", row.get("fit_detail")],
             ["model flown from", row.get("model_from") or "not in the log"]]
    parts.append(_table(("", ""), facts))
    if row.get("error"):
        parts.append(f"<p class='error'>This log could not be estimated: {_e(row['error'])}</p>")
    for reason in row.get("flags") or ():
        parts.append(f"<p class='error'>Flagged: {_e(reason)}</p>")
    if record is None:
        parts.append("<p>Not estimated yet.</p></body></html>")
        return "".join(parts)
    rows = [r for r in record.get("rows") or () if r.get(ERROR_COLUMN) is None]
    axes = row.get("axes") or {}
    parts.append("<h2>Verdicts</h2>")
    head = ("axis", "verdict", "why", "excitation", "band [Hz]", "explained held out")
    parts.append(_table(head, [
        [_e(a), f"<span class='verdict' style='background:{v.get('color')}'>"
         f"{_e(v.get('verdict'))}</span>", _e(v.get("reasons")), _e(v.get("excitation")),
         _e(v.get("band_hz")),
         _e(None if v.get("explained") is None else f"{100 * v['explained']:.0f} %")]
        for a, v in axes.items()], raw=True))
    parts.append("<h2>Estimates (±2σ) and the model flown</h2>")
    terms = row.get("terms") or {}
    flown = row.get("flown") or {}
    parts.append(_table(("term", "estimate", "±2σ", "usable", "flown before", "flown after"), [
        [t, svg.fmt_value(terms[t][0]), svg.fmt_value(terms[t][1], 2),
         "yes" if terms[t][2] else "no", svg.fmt_value((flown.get(t) or [None, None])[0]),
         svg.fmt_value((flown.get(t) or [None, None])[1])] for t in term_order(list(terms))]))
    history = record.get("history") or {}
    if history.get("t"):
        parts.append("<h2>Each term over the flight</h2><p class='note'>The estimator's "
                     "published estimates (its forgetting window), with ±2σ where the axis "
                     "was usable; grey where it was not. The table's estimate is the final "
                     "one.</p>")
        from gcs.campaign.views import axis_of

        for term in term_order(list(history.get("terms") or {})):
            curve = history["terms"][term]
            usable = (history.get("usable") or {}).get(axis_of(term) or "", [])
            parts.append("<figure>" + svg.history_svg(term, history["t"], curve["value"],
                                                      curve["two_sigma"], usable) + "</figure>")
    reasons = sorted({r.get("reasons") for r in rows if r.get("reasons")})
    if reasons:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li>{_e(x)}</li>" for x in reasons)
                     + "</ul>")
    parts.append("</body></html>")
    return "".join(parts)
