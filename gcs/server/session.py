"""The station's session: link -> samples -> estimators -> state, and operator actions
back to the vehicle, everything recorded.

Data flows one way (DESIGN.md section 2). The link's receive thread decodes the
vehicle's telemetry; ``SampleFeed`` turns HIGHRES_IMU + SERVO_OUTPUT_RAW into
time-ordered samples, which feed the station's own estimator (FTR with change
detection, ``gcs.estimator.change.AdaptiveEstimator``, configured from the vehicle's
excitation parameters so its bins are the multisine's harmonics); ``OnboardMirror``
collects the estimates the vehicle computes itself. A publisher thread builds one
immutable ``Snapshot`` at ``publish_rate_hz`` (25 Hz) and hands it to subscribers
(dashboard, REST): they see the latest state at a fixed rate, never one message per
packet; it solves the station's estimator at ``estimate_rate_hz`` (10 Hz).

Operator actions go the other way only through the session, which turns them into
PARAM_SET / COMMAND_LONG exchanges that the vehicle must confirm (``ParamClient``,
``CommandClient``), and records who asked for what and what came of it. Dangerous
actions (a fault, a model push, the adaptive mode) need ``confirm=True``; the caller
(REST, dashboard) checks the operator token, the session records ``who``.

Recording (``record_dir``): ``telemetry.tlog`` (every packet, as received),
``estimates.csv`` (both sources at the publish rate), ``events.jsonl`` (operator actions
and change events), ``params_before.json`` / ``params_after.json``; ``export`` zips them
with a short report and plots. Memory stays flat: the plot history is a bounded window,
the rest goes to disk.
"""

from __future__ import annotations

import csv
import json
import math
import threading
import time
import zipfile
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.estimator.actuator import check_actuator
from gcs.estimator.change import AdaptiveEstimator, ChangeEvent
from gcs.estimator.ftr import FtrConfig, load_live_kernels
from gcs.estimator.model import AxisEstimate, RegressionModel, model_for
from gcs.estimator.multisine import design_multisine
from gcs.server.strict_json import finite_or_none, strict_json
from gcs.telemetry.commands import (
    MAV_CMD_INJECT_FAILURE,
    CommandClient,
    CommandError,
    MavResult,
    describe_result,
)
from gcs.telemetry.link import Link, LinkHealth, SampleFeed
from gcs.telemetry.mirror import OnboardMirror, RemoteChangeEvent
from gcs.telemetry.params import (
    DiffRow,
    ParamClient,
    ParamError,
    plan_push,
    push_values,
)
from gcs.telemetry.samples import Sample
from gcs.telemetry.subscribers import Subscribers
from gcs.telemetry.tlog import TlogRecorder

SOURCES = ("station", "onboard")
CONTROL_RATE_HZ = 100.0  # the vehicle's tick (DESIGN.md section 5)


@dataclass(frozen=True)
class ChangeReport:
    """A change event from either estimator, in one shape for the consumers."""

    source: str
    axis: str
    onset_t: float
    motor: int | None
    relative_change: float | None
    text: str


@dataclass(frozen=True)
class OperatorEvent:
    wall_time_s: float
    who: str
    action: str
    request: dict
    ok: bool
    message: str


@dataclass(frozen=True)
class ActionResult:
    ok: bool
    action: str
    message: str
    detail: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Snapshot:
    """The station's state at one instant (immutable: safe to hand to any thread)."""

    wall_time_s: float
    vehicle_time_s: float | None
    link: LinkHealth
    attitude_rad: tuple[float, float, float] | None
    rates_rad_s: tuple[float, float, float] | None
    motors_us: tuple[float, float, float, float] | None
    station: dict[str, AxisEstimate]
    onboard: dict[str, AxisEstimate]
    events: tuple[ChangeReport, ...]
    params: dict[str, float]
    samples: int


def estimator_config(params: dict[str, float], input_delay_s: float = 0.005,
                     motor_lag_s: float = 0.03) -> FtrConfig:
    """The station's FTR settings from the vehicle's parameters: the multisine's
    harmonics as bins (as the onboard estimator), FTR_LAMBDA, and the known actuator
    (``input_delay_s``: half a tick of zero-order hold plus any latency; ``motor_lag_s``:
    the motors' time constant, the simulated vehicle's by default; measure a real one)."""
    design = design_multisine(
        4, period_s=params.get("EXC_PERIOD", 10.0), f_min_hz=params.get("EXC_FMIN", 0.1),
        f_max_hz=params.get("EXC_FMAX", 1.5), sample_period_s=1.0 / CONTROL_RATE_HZ)
    return FtrConfig(
        frequencies_hz=tuple(design.frequencies_hz().tolist()),
        forgetting=params.get("FTR_LAMBDA", 0.999),
        sample_period_s=1.0 / CONTROL_RATE_HZ,
        input_delay_s=input_delay_s,
        input_lag_s=motor_lag_s,
    )


def _station_report(event: ChangeEvent) -> ChangeReport:
    return ChangeReport("station", event.axis, event.onset_t, event.motor,
                        event.relative_change, event.describe())


def _onboard_report(event: RemoteChangeEvent) -> ChangeReport:
    return ChangeReport("onboard", event.axis, event.onset_t, event.motor,
                        event.relative_change, event.text)


class StationSession:
    """One vehicle's session (see the module docstring)."""

    def __init__(
        self,
        link: Link,
        *,
        frame: str = "plus",
        record_dir: str | Path | None = None,
        publish_rate_hz: float = 25.0,
        estimate_rate_hz: float = 10.0,
        history_s: float = 120.0,
        action_timeout_s: float = 1.0,
        input_delay_s: float = 0.005,
        motor_lag_s: float = 0.03,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not (0 < publish_rate_hz <= 100):
            raise ValueError("publish_rate_hz must be in (0, 100]")
        if not (0 < estimate_rate_hz <= publish_rate_hz):
            raise ValueError("estimate_rate_hz must be in (0, publish_rate_hz]")
        if not history_s > 0:
            raise ValueError("history_s must be positive")
        self.link = link
        self.model: RegressionModel = model_for(frame)
        check_actuator(input_delay_s, motor_lag_s)
        self._actuator = (float(input_delay_s), float(motor_lag_s))
        self.publish_rate_hz = float(publish_rate_hz)
        self.estimate_rate_hz = float(estimate_rate_hz)
        self._clock = clock
        self._params_client = ParamClient(link, timeout_s=action_timeout_s)
        self._commands = CommandClient(link, timeout_s=action_timeout_s)
        self._lock = threading.RLock()  # estimator, latest telemetry, history, logs
        self._estimator: AdaptiveEstimator | None = None
        self._params: dict[str, float] = {}
        self._params_before: dict[str, float] | None = None
        self._heard: dict[int, tuple[str, float]] = {}  # PARAM_VALUEs by index, unasked
        self._heard_count = 0
        self._station: dict[str, AxisEstimate] = {}
        self._station_events: list[ChangeEvent] = []
        self._attitude: tuple[float, float, float] | None = None
        self._last_sample: Sample | None = None
        self._samples = 0
        self._samples_before_params = 0
        self._history: deque[tuple[float, dict[str, float | None]]] = deque(
            maxlen=max(1, round(history_s * estimate_rate_hz)))
        self._operator_log: list[OperatorEvent] = []
        self._subscribers: Subscribers[Snapshot] = Subscribers()
        self._snapshot: Snapshot | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

        self.mirror = OnboardMirror(self.model)
        self.feed = SampleFeed(link)
        self.feed.subscribe(self._on_sample)
        self._unsubscribe_link = link.subscribe(self._on_message)
        self.record_dir = Path(record_dir) if record_dir is not None else None
        self._recorder: TlogRecorder | None = None
        self._estimates_csv = None
        self._events_file = None
        if self.record_dir is not None:
            self.record_dir.mkdir(parents=True, exist_ok=True)
            self._recorder = TlogRecorder(self.record_dir / "telemetry.tlog")
            self._recorder.attach(link)
            self._events_file = open(self.record_dir / "events.jsonl", "a")  # noqa: SIM115
        self.mirror.attach(link)
        self.mirror.subscribe(self._on_mirror)

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> StationSession:
        """Start the publisher and the parameter fetch (retried until the vehicle
        answers); returns immediately."""
        load_live_kernels()  # now, not under the lock when the parameters arrive
        for target in (self._fetch_parameters, self._publish_loop):
            thread = threading.Thread(target=target, daemon=True, name=f"session-{target.__name__}")
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=3.0)
        self.feed.close()
        self.mirror.detach()
        self._unsubscribe_link()
        with self._lock:
            if self.record_dir is not None:
                self._write_json("params_after.json", self._params)
            if self._recorder is not None:
                self._recorder.close()
            for f in (self._estimates_csv, self._events_file):
                if f is not None:
                    f.close()
            self._estimates_csv = self._events_file = None

    def __enter__(self) -> StationSession:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- reading ----------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        with self._lock:
            return self._make_snapshot()

    def subscribe(self, callback: Callable[[Snapshot], None]) -> Callable[[], None]:
        """``callback(snapshot)`` at the publish rate, on the publisher thread."""
        return self._subscribers.subscribe(callback)

    @property
    def subscriber_errors(self) -> int:
        return self._subscribers.errors

    def history(self, seconds: float = 60.0) -> dict[str, list]:
        """The published estimates of the last ``seconds`` of vehicle time, as lists:
        ``t`` and ``<source>.<parameter>`` / ``<source>.<parameter>.sd`` (None where
        that source had no trusted value)."""
        with self._lock:
            rows = list(self._history)
        if rows:
            newest = rows[-1][0]
            rows = [r for r in rows if r[0] >= newest - seconds]
        keys = self._history_keys()
        out: dict[str, list] = {"t": [r[0] for r in rows]}
        for k in keys:
            out[k] = [r[1].get(k) for r in rows]
        return out

    def operator_log(self) -> list[OperatorEvent]:
        with self._lock:
            return list(self._operator_log)

    # -- operator actions -------------------------------------------------------------
    def set_excitation(self, on: bool, who: str) -> ActionResult:
        return self._param_action("excitation", who, {"on": bool(on)},
                                  "EXC_ENABLE", 1.0 if on else 0.0)

    def set_adaptive(self, on: bool, who: str, confirm: bool = False) -> ActionResult:
        request = {"on": bool(on), "confirm": bool(confirm)}
        if on and not confirm:
            return self._refuse_unconfirmed("adaptive", who, request,
                                            "onboard estimates will drive the NDI")
        return self._param_action("adaptive", who, request, "FTR_ADAPT", 1.0 if on else 0.0)

    def inject_fault(self, motor: int, who: str, confirm: bool = False) -> ActionResult:
        request = {"motor": motor, "confirm": bool(confirm)}
        if motor not in (1, 2, 3, 4):
            return self._record(who, "fault", request, ActionResult(
                False, "fault", f"motor must be 1..4, got {motor!r}"))
        if not confirm:
            return self._refuse_unconfirmed("fault", who, request,
                                            f"motor {motor} output cut to FAIL_MOT_SCALE")
        return self._command_action("fault", who, request,
                                    lambda: self._commands.inject_failure(motor))

    def clear_fault(self, who: str) -> ActionResult:
        return self._command_action("clear fault", who, {},
                                    lambda: self._commands.clear_failure(0))

    def plan_push(self, source: str = "station") -> list[DiffRow]:
        """What a push of ``source``'s trusted estimates would change on the vehicle
        (ValueError when that source has no trusted axis or the parameters are not
        known yet)."""
        proposed = self._proposed(source)
        with self._lock:
            current = dict(self._params)
        return plan_push(current, proposed, self.model)

    def push_model(self, source: str, who: str, confirm: bool = False) -> ActionResult:
        request = {"source": source, "confirm": bool(confirm)}
        try:
            proposed = self._proposed(source)
        except ValueError as exc:
            return self._record(who, "push", request, ActionResult(False, "push", str(exc)))
        if not confirm:
            return self._refuse_unconfirmed("push", who, request,
                                            f"{len(proposed)} NDI parameters change together")
        try:
            pushed = self._params_client.push_model(proposed, model=self.model)
        except (ParamError, ValueError) as exc:
            return self._record(who, "push", request, ActionResult(False, "push", str(exc)))
        with self._lock:
            self._params.update(pushed.after)
        detail = {"after": dict(pushed.after), "before": dict(pushed.before),
                  "commits": pushed.commits_after}
        return self._record(who, "push", request, ActionResult(
            True, "push", f"{len(pushed.after)} parameters pushed and read back", detail))

    def export(self, path: str | Path) -> Path:
        """Zip the recording with a report and plots; returns the archive's path."""
        if self.record_dir is None:
            raise ValueError("this session is not recorded (no record_dir)")
        path = Path(path)
        with self._lock:
            if self._recorder is not None:
                self._recorder.flush()
            for f in (self._estimates_csv, self._events_file):
                if f is not None:
                    f.flush()
            self._write_json("params_after.json", self._params)
            report = self._report()
        plot = self._plot()
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for item in sorted(self.record_dir.iterdir()):
                if item.is_file() and item.resolve() != path.resolve():
                    archive.write(item, item.name)
            archive.writestr("report.md", report)
            if plot is not None:
                archive.writestr("estimates.png", plot)
        return path

    # -- internals: data in -----------------------------------------------------------
    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            with self._lock:
                self._attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
        elif kind == "PARAM_VALUE":
            self._heard_parameter(msg)

    def _heard_parameter(self, msg: Any) -> None:
        """Every PARAM_VALUE the vehicle sends keeps the known values current (a value
        another station set, a replayed session's parameters): once a whole list has
        been heard, the parameters are known even if nobody asked."""
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        value = float(msg.param_value)
        if not math.isfinite(value):
            return
        with self._lock:
            if self._estimator is not None:
                self._params[name] = value
                return
            if msg.param_count != self._heard_count:
                self._heard, self._heard_count = {}, int(msg.param_count)
            if 0 <= msg.param_index < msg.param_count:
                self._heard[int(msg.param_index)] = (name, value)
            if self._heard_count and len(self._heard) == self._heard_count:
                self._adopt_parameters(dict(self._heard[i] for i in sorted(self._heard)))

    def _on_sample(self, sample: Sample) -> None:
        with self._lock:
            self._samples += 1
            self._last_sample = sample
            if self._estimator is None:
                self._samples_before_params += 1
                return
            event = self._estimator.update(sample.t_s, sample.signals)
            if event is not None:
                self._log_event({"change": asdict(_station_report(event))})

    def _on_mirror(self, update: Any) -> None:
        if isinstance(update, RemoteChangeEvent):
            self._log_event({"change": asdict(_onboard_report(update))})

    def _fetch_parameters(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                if self._estimator is not None:  # heard them all already
                    return
            try:
                params = self._params_client.fetch_all()
            except ParamError:
                self._stop.wait(1.0)
                continue
            with self._lock:
                if self._estimator is None:
                    self._adopt_parameters(params)
            return

    def _adopt_parameters(self, params: dict[str, float]) -> None:
        """The vehicle's parameters are known: start the station's estimator with the
        excitation they describe (caller holds the lock)."""
        self._params = dict(params)
        if self._params_before is None:
            self._params_before = dict(params)
            if self.record_dir is not None:
                self._write_json("params_before.json", params)
        self._estimator = AdaptiveEstimator(self.model, estimator_config(params, *self._actuator))

    def _publish_loop(self) -> None:
        # Snapshots (the live view: attitude, rates, motors, link) at publish_rate_hz;
        # the station's estimator is solved, and the history and the estimates file
        # written, at the slower estimate_rate_hz (the estimates move slowly; the
        # attitude the operator watches should lag as little as possible).
        period = 1.0 / self.publish_rate_hz
        estimate_period = 1.0 / self.estimate_rate_hz
        next_t = next_estimate = time.monotonic()
        while not self._stop.is_set():
            next_t += period
            with self._lock:
                solve = time.monotonic() >= next_estimate
                if solve:
                    next_estimate += estimate_period
                    if self._estimator is not None and self._last_sample is not None:
                        self._station = {e.axis: e for e in self._estimator.estimates()}
                        self._station_events = list(self._estimator.events)
                snapshot = self._make_snapshot()
                if solve:
                    self._append_history(snapshot)
            self._subscribers.notify(snapshot)  # a consumer's bug never stops the station
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _make_snapshot(self) -> Snapshot:
        sample = self._last_sample
        events = tuple(_station_report(e) for e in self._station_events) + tuple(
            _onboard_report(e) for e in self.mirror.events)
        self._snapshot = Snapshot(
            wall_time_s=self._clock(),
            vehicle_time_s=sample.t_s if sample is not None else None,
            link=self.link.health(),
            attitude_rad=self._attitude,
            rates_rad_s=tuple(float(v) for v in sample.signals[:3]) if sample else None,
            motors_us=tuple(float(v) for v in sample.signals[3:]) if sample else None,
            station=dict(self._station),
            onboard=dict(self.mirror.latest()),
            events=events,
            params=dict(self._params),
            samples=self._samples,
        )
        return self._snapshot

    # -- internals: history and recording ---------------------------------------------
    def _history_keys(self) -> list[str]:
        return [f"{src}.{p}{sfx}" for src in SOURCES for p in self.model.parameter_names
                for sfx in ("", ".sd")]

    def _append_history(self, snap: Snapshot) -> None:
        if snap.vehicle_time_s is None:
            return
        row: dict[str, float | None] = {}
        for src, estimates in (("station", snap.station), ("onboard", snap.onboard)):
            for est in estimates.values():
                if not est.ok:
                    continue
                for name, v, s in zip(est.parameters, est.values, est.sigmas, strict=True):
                    row[f"{src}.{name}"] = float(v)
                    row[f"{src}.{name}.sd"] = finite_or_none(s)
        if self._history and self._history[-1][0] >= snap.vehicle_time_s:
            return  # no new telemetry since the last publish
        self._history.append((snap.vehicle_time_s, row))
        if self.record_dir is not None:
            if self._estimates_csv is None:
                new = not (self.record_dir / "estimates.csv").exists()
                self._estimates_csv = open(self.record_dir / "estimates.csv", "a",  # noqa: SIM115
                                           newline="")
                self._csv = csv.writer(self._estimates_csv)
                if new:
                    self._csv.writerow(["t", *self._history_keys()])
            self._csv.writerow([f"{snap.vehicle_time_s:.3f}", *(
                "" if row.get(k) is None else f"{row[k]:.6g}" for k in self._history_keys())])

    def _log_event(self, record: dict) -> None:
        with self._lock:
            if self._events_file is not None:
                self._events_file.write(json.dumps(
                    strict_json({"wall_time_s": self._clock(), **record})) + "\n")
                self._events_file.flush()

    def _write_json(self, name: str, data: dict) -> None:
        assert self.record_dir is not None
        (self.record_dir / name).write_text(json.dumps(data, indent=1, sort_keys=True))

    def _record(self, who: str, action: str, request: dict, result: ActionResult) -> ActionResult:
        event = OperatorEvent(self._clock(), who, action, request, result.ok, result.message)
        with self._lock:
            self._operator_log.append(event)
        self._log_event({"operator": asdict(event)})
        return result

    def _refuse_unconfirmed(self, action: str, who: str, request: dict,
                            consequence: str) -> ActionResult:
        return self._record(who, action, request, ActionResult(
            False, action, f"confirmation required: {consequence}; repeat with confirm"))

    def _param_action(self, action: str, who: str, request: dict, name: str,
                      value: float) -> ActionResult:
        try:
            confirmed = self._params_client.set(name, value)
        except (ParamError, ValueError) as exc:
            return self._record(who, action, request, ActionResult(False, action, str(exc)))
        with self._lock:
            self._params[name] = confirmed
        return self._record(who, action, request, ActionResult(
            True, action, f"{name} = {confirmed:g} (confirmed by the vehicle)",
            {name: confirmed}))

    def _command_action(self, action: str, who: str, request: dict,
                        send: Callable[[], int]) -> ActionResult:
        try:
            result = send()
        except (CommandError, ValueError) as exc:
            return self._record(who, action, request, ActionResult(False, action, str(exc)))
        ok = result == MavResult.ACCEPTED
        return self._record(who, action, request, ActionResult(
            ok, action, describe_result(MAV_CMD_INJECT_FAILURE, result),
            {"result": int(result)}))

    def _proposed(self, source: str) -> dict[str, float]:
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        with self._lock:
            estimates = self._station if source == "station" else self.mirror.latest()
            known = bool(self._params)
        if not known:
            raise ValueError("the vehicle's parameters are not known yet")
        trusted = [e for e in estimates.values() if e.ok]
        if not trusted:
            raise ValueError(f"no trusted {source} estimate to push yet")
        values: dict[str, float] = {}
        for est in trusted:
            values.update(est.named())
        return push_values(self.model, values)

    def _report(self) -> str:
        snap = self._snapshot or self._make_snapshot()
        lines = ["# Session report", "",
                 f"- vehicle time: {snap.vehicle_time_s}", f"- samples: {snap.samples}",
                 f"- link: {snap.link.describe()}", "", "## Estimates (±2σ)", ""]
        for src, estimates in (("station", snap.station), ("onboard", snap.onboard)):
            for est in estimates.values():
                terms = ", ".join(f"{n} {v:.4g} ± {2 * s:.2g}" for n, v, s in zip(
                    est.parameters, est.values, est.sigmas, strict=True))
                lines.append(f"- {src} {est.axis} ({est.status}): {terms}")
        lines += ["", "## Change events", ""]
        lines += [f"- {e.source}: {e.text}" for e in snap.events] or ["- none"]
        lines += ["", "## Operator actions", ""]
        lines += [f"- {time.strftime('%H:%M:%S', time.gmtime(e.wall_time_s))} {e.who} "
                  f"{e.action} {e.request}: {'ok' if e.ok else 'refused'}, {e.message}"
                  for e in self._operator_log] or ["- none"]
        return "\n".join(lines) + "\n"

    def _plot(self) -> bytes | None:
        history = self.history(seconds=math.inf)
        if not history["t"]:
            return None
        import io

        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        motor_terms = [p for a in self.model.axes for p in a.parameters
                       if not p.startswith("A")]
        t = np.array(history["t"], dtype=float)
        curves = []
        for p in motor_terms:
            for src, style in (("station", "-"), ("onboard", "--")):
                y = np.array([np.nan if v is None else v for v in history[f"{src}.{p}"]])
                if np.isfinite(y).any():
                    curves.append((y, style, f"{src} {p}"))
        if not curves:
            return None  # no trusted estimate yet: nothing to draw
        fig, ax = plt.subplots(figsize=(9, 4))
        for y, style, label in curves:
            ax.plot(t, y, style, label=label)
        ax.set_xlabel("vehicle time [s]")
        ax.set_ylabel("effectiveness [rad/s² per µs]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=4)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
        plt.close(fig)
        return buf.getvalue()
