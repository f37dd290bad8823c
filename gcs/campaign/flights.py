"""One flight of the campaign, as a worker makes it: its estimate rows, what was flown,
and a short history of its estimates (runs on a Dask worker, or any process).

The rows are ``gcs fleet``'s (``gcs.fleet.estimate_log_result``: the log through ``gcs
estimate``'s own code, one row per axis, or one row with the error), so the campaign's
table, its Parquet and CSV, and its flags are the fleet's. What was flown is read from
what the log holds:

- a station's session folder (``gcs.session_folder``) records what its operators did
  (``gcs.server.report.read_session``, the reader of the session's report): the
  excitation switched, the test cards run and their outcome, the faults injected and
  cleared, the changes the station detected, the models pushed, and the vehicle's
  ``NDI_*`` model before and after (``params_before.json``, ``params_after.json``);
- a tlog without its folder records the vehicle's ``NDI_*`` answers: the model flown
  at the first and the last, and a push seen as a change of it in flight; it does not
  record who did what (``recorded`` False: the table says "not recorded", not "none");
- a DataFlash, ULog or CSV log records none of this.

The history is the estimator's published estimates decimated to at most
``HISTORY_POINTS`` per term (for the flight's summary page), with each axis's status
at those instants.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from gcs.fleet import FleetLog, estimate_log_result

RECORD_FORMAT = 1
"""The worker's document's format: a cached record of another format is made again."""
HISTORY_POINTS = 240


def flight_record(log: FleetLog, options: dict[str, Any], session: bool) -> dict[str, Any]:
    """Everything the campaign keeps of one log (JSON-ready; floats may be NaN or
    infinite: the caller writes strict JSON). ``session``: the log is a station's session
    folder's ``telemetry.tlog`` (estimated, as ``gcs estimate`` does, with the settings
    its folder recorded)."""
    rows, result = estimate_log_result(log, options)
    doc: dict[str, Any] = {"format": RECORD_FORMAT, "rows": rows,
                           "history": None if result is None else history_of(result)}
    try:
        doc["flown"] = flown_of(Path(log.path), session)
    except Exception as exc:  # what was flown is extra: the estimate stands without it
        doc["flown"] = {"recorded": False, "error": f"{type(exc).__name__}: {exc}"}
    return doc


def history_of(result: Any) -> dict[str, Any]:
    """The published estimates at most ``HISTORY_POINTS`` instants: ``t`` (s), per term
    ``value`` and ``two_sigma``, per axis ``usable`` (its status ok at that instant)."""
    h = result.history
    model = result.settings.model
    n = int(h.t.size)
    if n == 0:
        return {"t": [], "terms": {}, "usable": {}}
    stride = max(1, math.ceil(n / HISTORY_POINTS))
    keep = list(range(0, n, stride))
    if keep[-1] != n - 1:
        keep.append(n - 1)
    terms: dict[str, dict[str, list[float]]] = {}
    usable: dict[str, list[bool]] = {}
    for i, axis in enumerate(model.axes):
        values, sigmas = h.values[i][keep], h.sigmas[i][keep]
        for j, name in enumerate(axis.parameters):
            terms[name] = {"value": values[:, j].tolist(),
                           "two_sigma": (2.0 * sigmas[:, j]).tolist()}
        usable[axis.axis] = [str(s) == "ok" for s in h.status[i][keep].tolist()]
    return {"t": h.t[keep].tolist(), "terms": terms, "usable": usable}


# -- what was flown -------------------------------------------------------------------------
def flown_of(path: Path, session: bool) -> dict[str, Any]:
    """What was flown, from what the log holds (module docstring)."""
    if session:
        return _session_flown(path.parent)
    if path.suffix.lower() == ".tlog":
        return _tlog_flown(path)
    return {"recorded": False, "model_from": None}


def _session_flown(folder: Path) -> dict[str, Any]:
    from gcs.contract import parameters as P
    from gcs.server.report import read_session

    record = read_session(folder)
    done = [a for a in record.operator if a.get("ok")]

    def at(action: dict) -> float | None:
        t = action.get("vehicle_t")
        return t if t is not None else action.get("vehicle_time_s")

    excitation = [{"t": at(a), "on": bool((a.get("request") or {}).get("on")),
                   "who": a.get("who")} for a in done if a.get("action") == "excitation"]
    faults = [{"t": at(a), "motor": (a.get("request") or {}).get("motor"), "who": a.get("who"),
               "kind": "injected"} for a in done if a.get("action") == "fault"]
    faults += [{"t": at(a), "motor": None, "who": a.get("who"), "kind": "cleared"}
               for a in done if a.get("action") == "clear fault"]
    pushes = [{"t": at(a), "who": a.get("who"), "message": a.get("message")}
              for a in done if a.get("action") == "push"]
    changes = [{"t": c.get("onset_t"), "axis": c.get("axis"), "motor": c.get("motor"),
                "relative_change": c.get("relative_change"), "kind": c.get("kind", "change"),
                "source": c.get("source"), "text": c.get("text")} for c in record.changes]
    cards = [{"name": c.get("card"), "state": c.get("state"),
              "failed": [s.get("name") for s in c.get("steps") or ()
                         if isinstance(s, dict) and s.get("state") == "failed"]}
             for c in record.cards]

    return {"recorded": True, "model_from": "the session's parameters",
            "model_before": _model_terms(record.before, P.MODEL_PREFIX),
            "model_after": _model_terms(record.after, P.MODEL_PREFIX),
            "excitation": excitation, "faults": faults, "pushes": pushes, "changes": changes,
            "cards": cards, "reboots": len(record.reboots), "closed": record.closed,
            "gaps": len(record.gaps)}


def _tlog_flown(path: Path) -> dict[str, Any]:
    from gcs.contract import parameters as P
    from gcs.server.report import scan_tlog

    answers = scan_tlog(path).params  # (wall s, NDI_* name, value), in time order
    before: dict[str, float] = {}
    after: dict[str, float] = {}
    changed_at: dict[float, list[str]] = {}
    for wall, name, value in answers:
        if name not in before:
            before[name] = value
        elif abs(value - after[name]) > 1e-9 * max(1.0, abs(after[name])):
            changed_at.setdefault(round(wall, 1), []).append(name)
        after[name] = value
    first = answers[0][0] if answers else None
    pushes = [{"t": None if first is None else wall - first, "who": None,
               "message": "NDI_* changed in flight: " + ", ".join(names)}
              for wall, names in sorted(changed_at.items())]
    return {"recorded": False, "model_from": "the vehicle's parameters in the log" if answers
            else None, "model_before": _model_terms(before, P.MODEL_PREFIX),
            "model_after": _model_terms(after, P.MODEL_PREFIX), "pushes": pushes}


def _model_terms(params: dict[str, float], prefix: str) -> dict[str, float]:
    """``NDI_BR`` -> ``Br``: the vehicle's staged model terms by the estimator's names."""
    from gcs.estimator.model import model_for

    names = {n.upper(): n for f in ("plus", "x") for n in model_for(f).parameter_names}
    out = {}
    for key, value in params.items():
        if key.startswith(prefix) and key[len(prefix):] in names and isinstance(
                value, int | float) and math.isfinite(value):
            out[names[key[len(prefix):]]] = float(value)
    return out
