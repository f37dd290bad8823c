"""A campaign folder of 30 simulated flights for the campaign's tests, made in seconds.

Six vehicles flew on the days from 2026-05-28: most flights are the paper's linear
model flown closed loop as CSV logs (``gcs.sim.logbook.fly_linear_csv``, 20 s each);
two are tlogs of the simulated vehicle (``fly_tlog``); two are station session folders
(the vehicle's tlog with what a station records around it: the operator's actions, a
change event, a test card, the parameters before and after a push, the settings),
written with the station's own record types. ``v04`` flies its last flight with motor 2
cut by 30 % (its own history and the fleet say so); ``v02`` has a file that is not a
log (``broken.tlog``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from gcs.contract import parameters as P
from gcs.estimator.model import PAPER_TRUTH, plus_model
from gcs.server.state import ChangeReport, OperatorEvent
from gcs.sim.logbook import fly_linear_csv, fly_tlog

DAY_S = 86_400.0
START_S = 1.78e9  # 2026-05-28 20:26:40 UTC
FLIGHT_S = 20.0
TLOG_S = 10.0
CSV_FLIGHTS = {"v01": 5, "v02": 5, "v03": 5, "v04": 5, "v05": 3, "v06": 2}
DEGRADED = ("v04", 2)  # the vehicle and the motor cut on its last flight
SESSION_VEHICLE = "v05"
CARD = "Quick card"
BROKEN = "v02/broken.tlog"
MODEL = plus_model()


def flown_model(**changed: float) -> dict[str, float]:
    """The vehicle's NDI_* parameters (the paper's model), some ``changed``."""
    values = {P.model_param_name(n): PAPER_TRUTH.value(MODEL, n) for n in MODEL.parameter_names}
    return {**values, **{P.model_param_name(k): v for k, v in changed.items()}}


def write_session(folder: Path, seed: int, wall_start_s: float, *, pushed: bool,
                  fault_motor: int | None) -> Path:
    """A station session folder around a simulated tlog: excitation switched on, a card
    run to its end, optionally a fault injected (and the change the station saw) and a
    model pushed (the parameters after differ)."""
    folder.mkdir(parents=True)
    fly_tlog(folder / "telemetry.tlog", seed=seed, duration_s=TLOG_S, wall_start_s=wall_start_s)
    at = lambda t: wall_start_s + t  # noqa: E731 - the tlog's wall clock at vehicle time t
    events = [{"wall_time_s": at(0.1), "session": {"state": "started", "link": "udpin:test"}}]

    def operator(t: float, action: str, request: dict, message: str) -> None:
        event = OperatorEvent(at(t), "dashboard:1", action, request, True, message, None, t)
        events.append({"wall_time_s": at(t), "operator": asdict(event)})

    operator(1.0, "excitation", {"on": True}, "EXC_ENABLE = 1")
    if fault_motor is not None:
        operator(4.0, "fault", {"motor": fault_motor}, "accepted")
        change = ChangeReport("station", "roll", 4.1, fault_motor, -0.3,
                              f"roll: motor {fault_motor} effectiveness -30 %", id=1,
                              kind="loss", detected_wall_s=at(4.2))
        events.append({"wall_time_s": at(4.2), "change": asdict(change)})
    if pushed:
        operator(7.0, "push", {"plan": "p1"}, "pushed NDI_BR; read back")
    steps = [{"index": i, "kind": k, "name": k, "criterion": "", "state": "passed",
              "started_wall_s": at(1.0 + i), "duration_s": 1.0, "figures": {}, "message": "ok"}
             for i, k in enumerate(("preflight", "excitation", "converge", "push"))]
    events.append({"wall_time_s": at(9.0), "card": {
        "id": 1, "card": CARD, "source": "test", "operator": "dashboard:1", "state": "passed",
        "current": None, "started_wall_s": at(1.0), "ended_wall_s": at(9.0), "steps": steps,
        "passed": True}})
    events.append({"wall_time_s": at(9.9), "session": {"state": "stopped", "reason": "stopped"}})
    (folder / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    _write_estimates(folder)
    (folder / "params_before.json").write_text(json.dumps(flown_model()))
    after = flown_model(Br=-0.091) if pushed else flown_model()
    (folder / "params_after.json").write_text(json.dumps(after))
    return folder


def _write_estimates(folder: Path, rate_hz: float = 10.0) -> None:
    """``estimates.csv`` as the recording writes it (``t``, ``station.<p>``,
    ``station.<p>.sd``), from the offline estimate of the session's tlog at 10 Hz."""
    from gcs.estimate import EstimateOptions, estimate_file

    result = estimate_file(EstimateOptions(log_path=str(folder / "telemetry.tlog")))
    h, model = result.history, result.settings.model
    keep = [0]
    for k in range(1, h.t.size):
        if h.t[k] - h.t[keep[-1]] >= 1.0 / rate_hz:
            keep.append(k)
    names = [n for axis in model.axes for n in axis.parameters]
    lines = [",".join(["t", *(f"station.{n}{x}" for n in names for x in ("", ".sd"))])]
    for k in keep:
        cells = [f"{h.t[k]:.3f}"]
        for i, axis in enumerate(model.axes):
            ok = str(h.status[i][k]) == "ok"
            for j in range(len(axis.parameters)):
                v, sd = h.values[i][k, j], h.sigmas[i][k, j]
                cells += [f"{v:.6g}", f"{sd:.6g}"] if ok else ["", ""]
        lines.append(",".join(cells))
    (folder / "estimates.csv").write_text("\n".join(lines) + "\n")


def make_campaign(root: Path) -> dict[str, dict]:
    """The 30 flights under ``root``; per flight (its path relative to ``root``) what
    the test knows of it."""
    known: dict[str, dict] = {}
    seed = 0
    for vehicle, flights in CSV_FLIGHTS.items():
        for k in range(flights):
            seed += 1
            day = f"2026-05-{28 + k:02d}" if k < 4 else "2026-06-01"
            motor = DEGRADED[1] if (vehicle, k) == (DEGRADED[0], flights - 1) else None
            path = root / vehicle / f"{day}-flight{k}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            fly_linear_csv(path, seed=seed, duration_s=FLIGHT_S, degraded_motor=motor)
            known[str(path.relative_to(root))] = {"vehicle": vehicle, "kind": "csv",
                                                  "motor": motor}
    for k, vehicle in enumerate(("v06", "v06")):
        seed += 1
        path = root / vehicle / f"sim-{k}.tlog"
        fly_tlog(path, seed=seed, duration_s=TLOG_S, wall_start_s=START_S + (5 + k) * DAY_S)
        known[str(path.relative_to(root))] = {"vehicle": vehicle, "kind": "tlog"}
    for k, (pushed, fault) in enumerate(((True, 3), (False, None))):
        seed += 1
        folder = root / SESSION_VEHICLE / f"2026060{4 + k}-101500"
        write_session(folder, seed, START_S + (7 + k) * DAY_S, pushed=pushed, fault_motor=fault)
        known[str(folder.relative_to(root))] = {"vehicle": SESSION_VEHICLE, "kind": "session",
                                                "pushed": pushed, "fault": fault}
    (root / BROKEN).write_bytes(b"these are the notes of the day, not a telemetry log\n" * 40)
    known[BROKEN] = {"vehicle": "v02", "kind": "tlog", "broken": True}
    assert len(known) == 30
    return known
