"""A fake station session for the dashboard's tests, screenshots and bench: canned
snapshots and history, recorded calls, real change events (``EventLog``) and a real
archive made from a small recorded folder (``gcs.server.report``).

It implements the part of ``gcs.server.session.StationSession`` the dashboard uses.
"""

from __future__ import annotations

import csv
import json
import math
import threading
import time
from dataclasses import replace
from pathlib import Path

from gcs.contract import parameters as P
from gcs.estimator.model import AxisEstimate, model_for
from gcs.estimator.verdict import axis_verdict
from gcs.server import report
from gcs.server.actions import PlanRow, PushPlan
from gcs.server.events import EventLog
from gcs.server.state import ActionResult, Snapshot, VehicleStatus
from gcs.telemetry.link import LinkHealth

MODEL = model_for("plus")
TRUTH = {"Ar": -0.36, "Br": -0.095, "Cr": 0.087, "Ap": -0.36, "Bp": -0.075, "Cp": 0.079,
         "Ay": -0.1, "By1": 0.0012, "By2": -0.0011, "By3": 0.0013, "By4": -0.0010}


def link(connected: bool = True, imu_hz: float = 100.0, lost: int = 0, received: int = 5000,
         heartbeat_age_s: float | None = 0.2, message_age_s: float | None = 0.01,
         **extra) -> LinkHealth:
    loss = 100.0 * lost / (lost + received) if lost + received else 0.0
    return LinkHealth(connected=connected, vehicle=(1, 1), heartbeat_age_s=heartbeat_age_s,
                      message_age_s=message_age_s, messages_received=received,
                      other_messages=0, bad_packets=0, bad_bytes=0, signature_rejected=0,
                      lost_packets=lost, loss_percent=loss, callback_errors=0, io_errors=0,
                      rates_hz={"HIGHRES_IMU": imu_hz}, **extra)


def estimates(scale: float = 1.0, status: str = "ok", t: float = 30.0,
              motor2: float = 1.0, statuses: dict[str, str] | None = None,
              relative_sd: dict[str, float] | None = None) -> dict[str, AxisEstimate]:
    """Estimates near the truth, each sigma 2 % of its value (``relative_sd``: others,
    by term); ``statuses``: an axis's status other than ``status``."""
    out = {}
    for axis in MODEL.axes:
        values = []
        for p in axis.parameters:
            v = TRUTH[p] * (scale if p in axis.motor_parameters else 1.0)
            if p in ("Br", "By2"):
                v *= motor2
            values.append(v)
        rel = relative_sd or {}
        out[axis.axis] = AxisEstimate(
            axis.axis, t, axis.parameters, values,
            [abs(v) * rel.get(p, 0.02) for p, v in zip(axis.parameters, values, strict=True)],
            (statuses or {}).get(axis.axis, status), 5.0, 0.1)
    return out


def flown_params(**overrides: float) -> dict[str, float]:
    params = {P.model_param_name(p): v for p, v in TRUTH.items()}
    params.update({"FAIL_MOT_SCALE": 0.7, "EXC_ENABLE": 1.0, "FTR_ADAPT": 0.0,
                   "SYS_FAILURE_EN": 1.0})
    params.update(overrides)
    return params


def make_snapshot(t: float = 30.0, events: tuple = (), *, link_health: LinkHealth | None = None,
                  vehicle: VehicleStatus | None = None, stale: bool = False,
                  sample_age_s: float | None = 0.01, station=None, onboard=None,
                  params: dict | None = None, wall_time_s: float | None = None,
                  recording: str | None = "sessions/20261214-101500") -> Snapshot:
    station = estimates(t=t) if station is None else station
    onboard = estimates(0.71, "warming_up", t=t) if onboard is None else onboard
    stale_s = sample_age_s if stale else None
    verdicts = {src: {a: axis_verdict(e, MODEL, stale_s=stale_s) for a, e in ests.items()}
                for src, ests in (("station", station), ("onboard", onboard))}
    return Snapshot(
        wall_time_s=time.time() if wall_time_s is None else wall_time_s, vehicle_time_s=t,
        link=link_health or link(), attitude_rad=(0.1, -0.05, 1.2),
        rates_rad_s=(0.0, 0.0, 0.0), motors_us=(1400.0, 1500.0, 1600.0, 1450.0),
        station=station, onboard=onboard, events=events,
        params=flown_params() if params is None else params, samples=3000,
        verdicts=verdicts,
        vehicle=vehicle or VehicleStatus(armed=True, mode="STABILIZE", excitation=True,
                                         adaptive=False, failure_injection=True),
        stale=stale, sample_age_s=sample_age_s, recording=recording)


def make_history(n: int, t0: float = 0.0, rate_hz: float = 10.0) -> dict[str, list]:
    t = [t0 + i / rate_hz for i in range(n)]
    out: dict[str, list] = {"t": t}
    for src in ("station", "onboard"):
        for p in MODEL.parameter_names:
            base = TRUTH[p]
            out[f"{src}.{p}"] = [base * (1 + 0.05 * math.sin(0.2 * x))
                                 if src == "station" or i > n // 2 else None
                                 for i, x in enumerate(t)]
            out[f"{src}.{p}.sd"] = [abs(base) * 0.02 if i % 7 else None for i in range(n)]
    return out


def write_session_folder(folder: Path, seconds: float = 40.0) -> Path:
    """A small recorded session: estimates.csv, events.jsonl, parameters, settings."""
    folder.mkdir(parents=True, exist_ok=True)
    history = make_history(int(seconds * 10))
    keys = [f"{s}.{p}{x}" for s in ("station", "onboard") for p in MODEL.parameter_names
            for x in ("", ".sd")]
    with (folder / "estimates.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", *keys])
        for i, t in enumerate(history["t"]):
            w.writerow([f"{t:.3f}", *("" if history[k][i] is None else f"{history[k][i]:.6g}"
                                      for k in keys)])
    now = time.time()
    lines = [
        {"wall_time_s": now - 30, "operator": {"wall_time_s": now - 30, "who": "dashboard:1",
                                               "action": "excitation", "request": {"on": True},
                                               "ok": True, "message": "EXC_ENABLE = 1"}},
        {"wall_time_s": now - 20, "operator": {"wall_time_s": now - 20, "who": "dashboard:1",
                                               "action": "fault", "request": {"motor": 2},
                                               "ok": True, "message": "accepted"}},
        {"wall_time_s": now - 19, "change": {"source": "station", "axis": "roll",
                                             "onset_t": 21.0, "motor": 2,
                                             "relative_change": -0.29, "id": 1, "kind": "loss",
                                             "text": "roll: motor 2 effectiveness -29 %",
                                             "active": True, "revision": 0}},
    ]
    (folder / "events.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (folder / "params_before.json").write_text(json.dumps(flown_params()))
    (folder / "params_after.json").write_text(json.dumps(flown_params(NDI_BR=-0.067)))
    (folder / "settings.json").write_text(json.dumps({
        "format": 1, "frame": "plus", "estimator": {"forgetting_time_s": 5.0},
        "excitation": {"EXC_AMP_RP": 40.0}, "station": {"publish_rate_hz": 25.0}}))
    (folder / "telemetry.tlog").write_bytes(b"")
    return folder


class FakeSession:
    """The part of ``StationSession`` the dashboard uses: canned data, recorded calls."""

    model = MODEL

    def __init__(self, record_dir: Path | None = None) -> None:
        self.calls: list[tuple] = []
        self.subscribers: list = []
        self.events = EventLog(lambda _e: None, time.time)
        self.events.report("onboard", "cut", "roll", 25.0, 2, -0.29)
        self.snap = make_snapshot(events=self.events.events())
        self.history_fn = lambda seconds: make_history(int(seconds * 10),
                                                       t0=max(0.0, 30.0 - seconds))
        self.record_dir = record_dir
        self._lock = threading.Lock()

    # -- what the dashboard reads -------------------------------------------------------
    def subscribe(self, callback):
        self.subscribers.append(callback)
        return lambda: self.subscribers.remove(callback)

    def publish(self, snap: Snapshot | None = None, **changes) -> Snapshot:
        snap = snap or self.snap
        snap = replace(snap, events=self.events.events(), wall_time_s=time.time(), **changes)
        self.snap = snap
        for cb in list(self.subscribers):
            cb(snap)
        return snap

    def snapshot(self) -> Snapshot:
        return self.snap

    def history(self, seconds: float = 60.0) -> dict[str, list]:
        return self.history_fn(seconds)

    def operator_log(self) -> list:
        return []

    def note_operator(self, who, action, message, request=None, refusal=None):
        self._record("note_operator", who, action, message)

    # -- actions ------------------------------------------------------------------------
    def _record(self, *call) -> None:
        with self._lock:
            self.calls.append(call)

    def of(self, name: str) -> list[tuple]:
        with self._lock:
            return [c for c in self.calls if c[0] == name]

    def set_excitation(self, on, who):
        self._record("set_excitation", on, who)
        return ActionResult(True, "excitation", f"EXC_ENABLE = {int(on)} (confirmed)")

    def inject_fault(self, motor, who, confirm=False):
        self._record("inject_fault", motor, who, confirm)
        return ActionResult(confirm, "fault", "accepted" if confirm else "confirmation required")

    def clear_fault(self, who):
        self._record("clear_fault", who)
        return ActionResult(True, "clear fault", "accepted")

    def plan_push(self, source="station"):
        self._record("plan_push", source)
        if source == "onboard":
            raise ValueError("no trusted onboard estimate to push yet")
        rows = [PlanRow("NDI_BR", "Br", "roll", -0.095, -0.067, 0.001, -0.2947, (), True),
                PlanRow("NDI_CR", "Cr", "roll", 0.087, 0.087, 0.03, 0.0,
                        ("poorly determined",), False)]
        for axis in MODEL.axes:  # a whole model's plan, as the station makes it
            for p in axis.parameters:
                if p not in ("Br", "Cr"):
                    rows.append(PlanRow(P.model_param_name(p), p, axis.axis, TRUTH[p],
                                        TRUTH[p], abs(TRUTH[p]) * 0.01, 0.0, (), True))
        return PushPlan("plan1", source, 0.0, tuple(rows))

    def push_plan(self, plan_id, who, confirm=False, include=()):
        self._record("push_plan", plan_id, who, confirm)
        return ActionResult(True, "push", "1 parameter pushed and read back", {
            "readback": [{"name": "NDI_BR", "expected": -0.067, "read": -0.067,
                          "match": True}]})

    def set_adaptive(self, on, who, confirm=False):
        self._record("set_adaptive", on, who, confirm)
        return ActionResult(True, "adaptive", f"FTR_ADAPT = {int(on)} (confirmed)")

    def acknowledge_event(self, event_id, who):
        self._record("acknowledge_event", event_id, who)
        try:
            event = self.events.acknowledge(event_id, who)
        except KeyError:
            return ActionResult(False, "acknowledge", f"no change event {event_id}")
        return ActionResult(True, "acknowledge", f"event {event_id} acknowledged: {event.text}")

    def export(self, path):
        self._record("export", str(path))
        if self.record_dir is None:
            raise ValueError("this session is not recorded (no record_dir)")
        return report.write_archive(self.record_dir, path, MODEL, {"link": "link up"})


class Feeder:
    """Publishes the fake session's snapshot at ``rate_hz`` with the vehicle time
    running from ``t0_s`` (history included), until ``stop()``. ``options`` (keywords of
    ``make_snapshot``) alter what is published, e.g. a lost link."""

    def __init__(self, session: FakeSession, t0_s: float = 40.0, rate_hz: float = 25.0) -> None:
        self.session = session
        self.options: dict = {}
        self.frozen_t: float | None = None
        self.station_statuses: dict[str, str] = {}  # axis -> status other than ok
        self.station_sd: dict[str, float] = {}  # term -> sigma relative to its value
        self._start = time.monotonic() - t0_s
        self._period = 1.0 / rate_hz
        self._stop = threading.Event()
        session.history_fn = self.history
        self._thread = threading.Thread(target=self._run, daemon=True)

    def t(self) -> float:
        return self.frozen_t if self.frozen_t is not None else time.monotonic() - self._start

    def history(self, seconds: float) -> dict[str, list]:
        """As the session keeps it: no value where a station axis is not ok."""
        t = self.t()
        n = int(min(seconds, t) * 10)
        out = make_history(n, t0=t - n / 10)
        for axis in MODEL.axes:
            if self.station_statuses.get(axis.axis, "ok") != "ok":
                for p in axis.parameters:
                    out[f"station.{p}"] = [None] * n
                    out[f"station.{p}.sd"] = [None] * n
        return out

    def start(self) -> Feeder:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            t = self.t()
            options = {"station": estimates(t=t, statuses=self.station_statuses,
                                            relative_sd=self.station_sd),
                       "onboard": estimates(0.71, "ok", t=t), **self.options}
            self.session.publish(make_snapshot(t=t, **options))

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
