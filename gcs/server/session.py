"""The station's session: link -> samples -> estimators -> published state.

Data flows one way (docs/architecture.md §2). The link's receive thread decodes the
vehicle's telemetry; ``SampleFeed`` turns HIGHRES_IMU + SERVO_OUTPUT_RAW into
time-ordered samples, which feed the station's own estimator (FTR with change
detection, ``gcs.estimator.change.ChangeDetectingEstimator``), configured from the vehicle's
excitation parameters so its bins are the multisine's harmonics
(``gcs.contract.excitation``); ``OnboardMirror`` collects the estimates the vehicle
computes itself.

A publisher thread solves the station's estimator at ``estimate_rate_hz`` and builds
one immutable ``Snapshot`` at ``publish_rate_hz``; the snapshot is swapped in whole, so
the REST API and the dashboard read the latest one without waiting on anything, and
subscribers get it at a fixed rate, never one message per packet.

Threads and locks: ``_lock`` guards the estimator and the latest telemetry, and is
held only for short, bounded work (a sample's update, a solve, copying the state).
Building a new estimator (when the vehicle's parameters arrive) happens outside it;
files are written by the recorder's own thread (``gcs.server.recording``).

Operator actions go the other way only through the session (``gcs.server.actions``),
which records who asked for what and what came of it.

Notices (``Notice``): what the operator must hear about as it happens, from the link
(lost, restored, its serial device gone or reopened: ``LinkEvent``) and from the
recording (stopped, resumed, the disk low: ``gcs.server.recording``). Each is written
into ``events.jsonl`` (a link event as ``{"link": {...}}``; the recording writes its
own), kept among the latest few in the snapshot (REST, the strip), and handed to
``subscribe_notices`` callbacks (the console: ``gcs.server.station``).

A reboot of the vehicle (the link sees it: ``gcs.telemetry.reboot``) makes everything
the vehicle held in memory unknown: the session forgets its parameters (so the
excitation, adaptive and failure-injection flags, the flown model read None, not the
old values), the faults this station injected, the onboard mirror's estimates and
events, the excitation reference and the station's estimator (the vehicle's
excitation and estimator settings may be other ones now), and asks for the whole
parameter list again at once. Until the list is in, ``Snapshot.vehicle.reboot``
says ``rereading`` and the problems say why nothing is shown; then the estimator is
built afresh from the new list, and what differs from before is recorded. The reboot
is an event (``events.jsonl``: ``{"reboot": ...}``, and again when re-read), an
operator log line, and names itself in any action it interrupted. A parameter list
of another length than the one known is re-read the same way (the vehicle's list
changed), without calling it a reboot.

Third-party autopilots (``gcs.contract.autopilots``): when the vehicle's HEARTBEAT
names ArduPilot or PX4 and its parameter list is not the contract's, the session
reads the frame from that list (FRAME_CLASS / FRAME_TYPE, PX4's rotor geometry) and
estimates in that frame's model, configures the feed for the autopilot's rate and
motor messages in our motor order, asks it to stream them
(MAV_CMD_SET_MESSAGE_INTERVAL) and for its AUTOPILOT_VERSION, and estimates on the
default bins (0.1-1.5 Hz in 0.04 Hz steps): such a vehicle flies no multisine of ours,
so every fit is checked against no excitation and says "not excited" unless the data
prove otherwise. What the vehicle lets the operator do (``Capabilities``) is in
``Snapshot.vehicle.actions``, each with the reason when it is not offered; the
actions refuse what the vehicle lacks before sending anything.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from gcs.contract import parameters as P
from gcs.contract.autopilots import (
    CONTRACT,
    Autopilot,
    Capabilities,
    VehicleFrame,
    autopilot_of,
    capabilities,
    heartbeat_dialect,
    vehicle_frame,
)
from gcs.contract.commands import result_name
from gcs.contract.dialect import VEHICLE_SYSTEM_ID, is_armed, mavlink, mode_name
from gcs.contract.excitation import (
    VEHICLE_ACTUATOR,
    ExcitationReference,
    estimator_config,
    excitation_amplitudes_us,
    excitation_frequencies_hz,
)
from gcs.controller.frames import geometry
from gcs.estimator.actuator import NO_ACTUATOR, Actuator
from gcs.estimator.change import ChangeDetectingEstimator
from gcs.estimator.ftr import FtrConfig, load_live_kernels
from gcs.estimator.identify import Identification
from gcs.estimator.instrument import load_filters
from gcs.estimator.model import AxisEstimate, RegressionModel, model_for
from gcs.estimator.verdict import Verdict, axis_verdict
from gcs.server import report
from gcs.server.actions import OperatorActions, PushPlan, VehicleEpoch
from gcs.server.designer import MultisineDesigner
from gcs.server.events import EventLog
from gcs.server.identifier import (
    LiveIdentifier,
    identification_summary,
    judged,
    rebuilt_config,
)
from gcs.server.recording import (
    DEFAULT_MIN_FREE_BYTES,
    PARAMS_AFTER,
    PARAMS_BEFORE,
    SessionRecorder,
)
from gcs.server.state import (
    SOURCES,
    STALE_AFTER_S,
    ActionResult,
    ChangeReport,
    IdentificationStatus,
    Notice,
    OperatorEvent,
    RebootStatus,
    Refusal,
    Snapshot,
    VehicleStatus,
    wall_clock,
)
from gcs.server.strict_json import finite_or_none
from gcs.server.worker import Worker
from gcs.telemetry.commands import CommandClient, CommandError
from gcs.telemetry.link import Link, LinkEvent, SampleFeed
from gcs.telemetry.mirror import ExcitationReport, OnboardMirror, RemoteChangeEvent
from gcs.telemetry.params import ParamClient
from gcs.telemetry.reboot import Reboot
from gcs.telemetry.samples import Sample
from gcs.telemetry.subscribers import Subscribers

EXCITATION_PREFIXES = ("EXC_", "FTR_")
"""The vehicle parameters that say how it was excited and estimated onboard."""
ANGLE_LIMIT_RAD = 2 * math.pi
"""An attitude angle beyond this is not an angle."""
FOREIGN_LIST_MIN = 50
"""A parameter list this long without the contract's names is a real autopilot's."""
UNANSWERED_WINDOW_S = 60.0
"""Requests the vehicle did not confirm within this window make the health degraded."""
SAMPLE_RATE_WINDOW_S = 2.0
"""The sample rate is measured over this much of the vehicle's time."""
EVENT_LEAD_S = 5.0
"""A change's onset may lead the newest sample by this much (the vehicle's clock
runs ahead of the telemetry that reached us); later is not plausible."""
NOTICES_KEPT = 20
"""The latest notices the snapshot carries."""
_LINK_EVENT_LEVELS = {"lost": "alarm", "device lost": "alarm"}
REBOOT_PROBLEM_S = 60.0
"""A reboot stays among the problems this long after its parameters were re-read."""
NEW_CLOCK_S = 1.0
"""Vehicle time this far behind the history's newest row is a new clock (a reboot, a
log replayed again): the live history starts again."""


def _text(value: float | None) -> str:
    return "?" if value is None else f"{value:g}"


def _third_party_config(params: Mapping[str, float], dialect: Autopilot,
                        actuator: Actuator) -> FtrConfig:
    """The FTR settings for a vehicle that is not the contract's: the default bins (it
    flies no multisine of ours), the default forgetting per the sample period the
    station asks it for, and ``actuator`` (the operator's, or none: its motors' delay
    and lag are not the contract vehicle's)."""
    rate_hz = dialect.telemetry_rate_hz or 50.0
    return FtrConfig(sample_period_s=1.0 / rate_hz, actuator=actuator)


def _a_whole_parameter_list(params: Mapping[str, float]) -> bool:
    """Whether ``params`` can be a vehicle's whole list: one that speaks the contract
    (it has what the estimator needs), or a real autopilot's long list (its own names;
    the estimator then takes the contract's defaults). A list of one or two spoofed
    values is neither."""
    return (all(n in params for n in P.ESTIMATOR_PARAMETERS)
            or len(params) >= FOREIGN_LIST_MIN)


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
        actuator: Actuator | None = None,
        actuator_mode: str = "identify",
        record_min_free_mb: float = DEFAULT_MIN_FREE_BYTES / 1e6,
        clock: Callable[[], float] = time.time,
        vehicle_name: str | None = None,
    ) -> None:
        if not (0 < publish_rate_hz <= 100):
            raise ValueError("publish_rate_hz must be in (0, 100]")
        if not (0 < estimate_rate_hz <= publish_rate_hz):
            raise ValueError("estimate_rate_hz must be in (0, publish_rate_hz]")
        if not history_s > 0:
            raise ValueError("history_s must be positive")
        self.link = link
        self.vehicle_name = vehicle_name  # the operator's name for it (None: unnamed)
        self.model: RegressionModel = model_for(frame)
        if actuator is not None and not isinstance(actuator, Actuator):
            raise TypeError(f"actuator must be an Actuator, got {actuator!r}")
        if actuator_mode not in ("identify", "fixed"):
            raise ValueError(f"actuator_mode must be identify or fixed, got {actuator_mode!r}")
        self._configured_actuator = actuator  # None: each vehicle's own default
        self._worker = Worker("gcs-station-worker")  # designs and identifications
        # archives apart: an export does not wait behind a minute's identification
        self._archiver = Worker("gcs-station-archiver")
        self.actuator_mode = actuator_mode
        self._identification: Identification | None = None
        self._identification_logged: tuple | None = None
        self._identification_summary: dict | None = None
        self._identifier = LiveIdentifier(
            frame, self._worker, self._identified,
            prior=actuator if actuator_mode == "identify" else None,
            fixed=actuator if actuator_mode == "fixed" and actuator is not None else None)
        self.publish_rate_hz = float(publish_rate_hz)
        self.estimate_rate_hz = float(estimate_rate_hz)
        self._clock = clock
        self._lock = threading.Lock()  # estimator and latest telemetry: short work only
        self._estimator: ChangeDetectingEstimator | None = None
        self._estimator_config = None
        self._epoch = 0  # counts the vehicle's clock restarts (a reboot, a jump)
        self._boots = 0  # the vehicle's reboots seen
        self._reboot: RebootStatus | None = None
        self._held_before_reboot: dict[str, float] = {}
        self._refetch = threading.Event()  # the parameters are to be read again
        self._param_count: int | None = None  # the vehicle's list's length, once known
        self._params: dict[str, float] = {}
        self._params_before: dict[str, float] | None = None
        self._heard = P.HeardList()  # PARAM_VALUEs by index, asked for or not
        self._rejected = dict.fromkeys(("parameter", "attitude", "event"), 0)
        self._config_problem: str | None = None
        self._excitation_report: ExcitationReport | None = None
        self._reference: ExcitationReference | None = None
        self._designs: queue.Queue = queue.Queue()
        self._designer = MultisineDesigner(self._worker)
        self._torque_directions = geometry(frame).torque_directions()
        self._dialect: Autopilot | None = None  # known with the parameters
        self._vehicle_frame: VehicleFrame | None = None
        self._capabilities: Capabilities | None = None
        self._version: dict[str, Any] | None = None  # AUTOPILOT_VERSION, when heard
        self._stream_requests: dict[str, str] = {}  # message -> the vehicle's answer
        self._sample_times: deque[float] = deque(maxlen=8192)
        self._adopting = threading.Lock()  # one estimator build at a time
        self._station: dict[str, AxisEstimate] = {}
        self._attitude: tuple[float, float, float] | None = None
        self._heartbeat: tuple[bool, str] | None = None  # armed, mode
        self._last_sample: Sample | None = None
        self._last_sample_wall: float | None = None  # time.monotonic() of its arrival
        self._samples = 0
        self._history: deque[tuple[float, dict[str, float | None]]] = deque(
            maxlen=max(1, round(history_s * estimate_rate_hz)))
        self._operator_log: deque[OperatorEvent] = deque(maxlen=10_000)
        self._notices: deque[Notice] = deque(maxlen=NOTICES_KEPT)
        self._notice_subscribers: Subscribers[Notice] = Subscribers()
        self._subscribers: Subscribers[Snapshot] = Subscribers()
        self._snapshot: Snapshot | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._params_client = ParamClient(link, timeout_s=action_timeout_s)
        self.actions = OperatorActions(
            link, self.model, timeout_s=action_timeout_s, params=self._known_params,
            params_changed=self._params_confirmed, estimates=self._estimates_of,
            verdicts=self._verdicts_of, record=self._record_operator, clock=clock,
            vehicle_clock=self._vehicle_time, capabilities=self.capabilities,
            epoch=self._vehicle_epoch)

        self.events = EventLog(self._record_change, clock)
        self.mirror = OnboardMirror(self.model)
        self.feed = SampleFeed(link)
        self.feed.subscribe(self._on_sample)
        self._unsubscribe_link = link.subscribe(self._on_message)
        link_events = getattr(link, "subscribe_events", None)
        self._unsubscribe_link_events = (link_events(self._on_link_event)
                                         if link_events is not None else lambda: None)
        self.record_dir = Path(record_dir) if record_dir is not None else None
        self.recorder: SessionRecorder | None = None
        if self.record_dir is not None:
            self.recorder = SessionRecorder(self.record_dir, link, self._history_keys(),
                                            min_free_bytes=record_min_free_mb * 1e6,
                                            notify=self._tell, clock=clock)
        self.mirror.attach(link)
        self.mirror.subscribe(self._on_mirror)
        subscribe_reboots = getattr(link, "subscribe_reboots", None)
        self._unsubscribe_reboots = (subscribe_reboots(self._on_reboot)
                                     if subscribe_reboots is not None else lambda: None)

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> StationSession:
        """Start the publisher and the parameter fetch (retried until the vehicle
        answers); returns immediately."""
        load_live_kernels()  # now, not under the lock when the parameters arrive
        load_filters()  # the excitation check's, as well
        for target in (self._fetch_parameters, self._publish_loop, self._design_loop):
            thread = threading.Thread(target=target, daemon=True, name=f"session-{target.__name__}")
            thread.start()
            self._threads.append(thread)
        self._identifier.start()
        self._log_event({"session": {"state": "started", "link": self.link.connection}})
        return self

    def stop(self, reason: str = "stopped") -> None:
        """Stop the threads and close the recording: the parameters after, a closing
        event saying why, every file flushed (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._identifier.stop()
        self._designer.close()
        self._worker.close()
        self._archiver.close()
        for thread in self._threads:
            thread.join(timeout=3.0)
        self.feed.close()
        self.mirror.detach()
        self._unsubscribe_link()
        self._unsubscribe_link_events()
        self._unsubscribe_reboots()
        if self.recorder is not None:
            self.recorder.params(PARAMS_AFTER, self._known_params())
            snap = self._snapshot
            self._log_event({"session": {
                "state": "stopped", "reason": reason,
                "samples": snap.samples if snap is not None else self._samples,
                "vehicle_time_s": snap.vehicle_time_s if snap is not None else None}})
            self.recorder.close()

    def __enter__(self) -> StationSession:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- reading ----------------------------------------------------------------------
    @property
    def multisines_built(self) -> int:
        """The multisines the station has built (the default at its start, others in its
        designer process)."""
        return self._designer.builds

    def snapshot(self) -> Snapshot:
        """The latest published state (never waits on the estimator)."""
        snap = self._snapshot
        if snap is None:
            with self._lock:
                snap = self._make_snapshot()
        return snap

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
        rows = list(self._history)
        if rows:
            newest = rows[-1][0]
            rows = [r for r in rows if r[0] >= newest - seconds]
        out: dict[str, list] = {"t": [r[0] for r in rows]}
        for k in self._history_keys():
            out[k] = [r[1].get(k) for r in rows]
        return out

    def operator_log(self) -> list[OperatorEvent]:
        return list(self._operator_log)

    def notices(self) -> list[Notice]:
        """The latest notices, oldest first (``NOTICES_KEPT``)."""
        return list(self._notices)

    def subscribe_notices(self, callback: Callable[[Notice], None]) -> Callable[[], None]:
        """``callback(notice)`` as each notice comes (on the link's receive thread or
        the recorder's writer thread: be quick); returns the unsubscribe function."""
        return self._notice_subscribers.subscribe(callback)

    # -- which vehicle ----------------------------------------------------------------
    @property
    def sysid(self) -> int:
        """The vehicle's MAVLink system id (the link's: elected, or the one it is for)."""
        return (getattr(self.link, "vehicle", None) or (VEHICLE_SYSTEM_ID, 1))[0]

    def identity(self) -> dict[str, Any]:
        """Which vehicle this session is: ``{"sysid", "name"}`` (the operator's name for
        it, else the name it says it has, else None), named in every action's answer
        and operator log entry."""
        return {"sysid": self.sysid,
                "name": self.vehicle_name or getattr(self.link, "said_name", None)}

    def _named(self, result: ActionResult) -> ActionResult:
        return result if result.vehicle is not None else replace(
            result, vehicle=self.identity())

    # -- operator actions (gcs.server.actions) ----------------------------------------
    def set_excitation(self, on: bool, who: str) -> ActionResult:
        return self._named(self.actions.set_excitation(on, who))

    def set_adaptive(self, on: bool, who: str, confirm: bool = False) -> ActionResult:
        return self._named(self.actions.set_adaptive(on, who, confirm))

    def inject_fault(self, motor: int, who: str, confirm: bool = False) -> ActionResult:
        return self._named(self.actions.inject_fault(motor, who, confirm))

    def clear_fault(self, who: str) -> ActionResult:
        return self._named(self.actions.clear_fault(who))

    def plan_push(self, source: str = "station") -> PushPlan:
        return self.actions.plan_push(source)

    def push_plan(self, plan_id: str, who: str, confirm: bool = False,
                  include: tuple[str, ...] = ()) -> ActionResult:
        return self._named(self.actions.push_plan(plan_id, who, confirm, include))

    def acknowledge_event(self, event_id: int, who: str) -> ActionResult:
        return self._named(self.actions.acknowledge(event_id, who, self.events.acknowledge))

    def note_operator(self, who: str, action: str, message: str, request: dict | None = None,
                      refusal: Refusal | None = Refusal.INVALID,
                      vehicle: dict | None = None) -> None:
        """Put an attempt that sent nothing on the operator log (and the recording):
        a wrong operator token, a push plan left to expire unconfirmed; with no
        ``refusal``, what an operator did at the station that sent nothing (accepted
        this vehicle). ``vehicle``: another vehicle it was about (default this one)."""
        snap = self._snapshot
        self._record_operator(OperatorEvent(
            self._clock(), who, action, dict(request or {}), refusal is None, message,
            refusal, None if snap is None else snap.vehicle_time_s, vehicle))

    def export(self, path: str | Path) -> Path:
        """Zip the recording with a report and its figures; returns the archive's path.

        Made in a process of its own (``gcs.server.worker``): the figures are seconds of
        matplotlib, which on a thread here held the interpreter against the live link
        and estimators, and took three times as long for it (3 s against 1 s for a short
        session). Where no process can start, it is made here."""
        if self.recorder is None or self.record_dir is None:
            raise ValueError("this session is not recorded (no record_dir)")
        self.recorder.params(PARAMS_AFTER, self._known_params())
        self.recorder.flush()
        snap = self.snapshot()
        live = {"vehicle time": snap.vehicle_time_s, "samples": snap.samples,
                "link": snap.link.describe(), "recording": self.recorder.status.text}
        job = {"folder": str(self.record_dir), "path": str(path), "model": self.model,
               "live": live}
        written = self._archiver.call("archive", job, self._stop.is_set, timeout_s=600.0)
        if written is None:
            written = report.write_archive(**job)
        return Path(written)

    # -- what the actions see ---------------------------------------------------------
    def capabilities(self) -> Capabilities:
        """What the vehicle lets the operator do now. Until its parameters are known: a
        vehicle whose HEARTBEAT names ArduPilot or PX4 offers nothing yet (they say
        what it has); any other is taken for the contract's vehicle."""
        with self._lock:
            known = self._capabilities
        if known is not None:
            return known
        dialect = heartbeat_dialect(getattr(self.link, "autopilot", None))
        if dialect is None:
            return capabilities(autopilot_of(None), {}, True)
        return capabilities(dialect, {}, False)

    def _known_params(self) -> dict[str, float]:
        with self._lock:
            return dict(self._params)

    def _params_confirmed(self, values: Mapping[str, float]) -> None:
        with self._lock:
            changed = [n for n, v in values.items() if self._params.get(n) != v]
            self._params.update(values)
        relevant = [n for n in changed if n in P.ESTIMATOR_PARAMETERS]
        if relevant:
            self._reconfigure(", ".join(relevant))

    def _estimates_of(self, source: str) -> Mapping[str, AxisEstimate]:
        return getattr(self.snapshot(), source)

    def _verdicts_of(self, source: str) -> Mapping[str, Verdict]:
        return self.snapshot().verdicts.get(source, {})

    def _record_operator(self, event: OperatorEvent) -> None:
        if event.vehicle is None:
            event = replace(event, vehicle=self.identity())
        self._operator_log.append(event)
        self._log_event({"operator": asdict(event)})

    def _record_change(self, report: ChangeReport) -> None:
        self._log_event({"change": asdict(report)})

    def _on_link_event(self, event: LinkEvent) -> None:
        """The link lost, restored, its device gone or reopened: recorded and told."""
        self._log_event({"link": {"event": event.kind, "text": event.text,
                                  "device": event.device, "seconds": event.seconds,
                                  "detail": event.detail}})
        self._tell(Notice(self._clock(), "link", _LINK_EVENT_LEVELS.get(event.kind, "info"),
                          event.text))

    def _tell(self, notice: Notice) -> None:
        """A notice for the snapshot and the listeners (the recording writes its own
        into events.jsonl; the link's are written by ``_on_link_event``)."""
        self._notices.append(notice)
        self._notice_subscribers.notify(notice)

    def _report_station_events(self, events: list, epoch: int) -> None:
        for index, e in enumerate(events):
            self.events.report("station", (epoch, index), e.axis, e.onset_t, e.motor,
                               e.relative_change)

    # -- data in (the link's receive thread) ------------------------------------------
    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
            if not all(abs(a) <= ANGLE_LIMIT_RAD for a in attitude):  # NaN fails too
                self._reject("attitude")
                return
            with self._lock:
                self._attitude = attitude
        elif kind == "HEARTBEAT":
            self._heartbeat = (is_armed(msg), mode_name(msg))
        elif kind == "PARAM_VALUE":
            self._heard_parameter(msg)
        elif kind == "AUTOPILOT_VERSION":
            self._heard_version(msg)

    def _heard_version(self, msg: Any) -> None:
        """AUTOPILOT_VERSION: the firmware's version (major.minor.patch, its release
        type) and its MAV_PROTOCOL_CAPABILITY bits, for the operator."""
        sw = int(msg.flight_sw_version)
        kinds = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}
        version = {"flight_sw": f"{sw >> 24 & 0xFF}.{sw >> 16 & 0xFF}.{sw >> 8 & 0xFF}",
                   "release": kinds.get(sw & 0xFF, str(sw & 0xFF)),
                   "capabilities": int(msg.capabilities)}
        with self._lock:
            self._version = version

    def _heard_parameter(self, msg: Any) -> None:
        """Every PARAM_VALUE the vehicle sends keeps the known values current (a value
        another station set, a replayed session's parameters): once a whole list that
        holds what the estimator needs has been heard, the parameters are known even if
        nobody asked. A value the contract refuses (a bad name, not finite, out of its
        range) is counted in ``rejected_inputs`` and never stored."""
        heard = P.heard_value(msg, getattr(self.link, "autopilot", None))
        if heard is None:
            self._reject("parameter")
            return
        name, value = heard
        complete = None
        changed = False
        count = int(msg.param_count)
        relist = None
        with self._lock:
            known = self._estimator is not None
            if known:
                if self._param_count is not None and count > 0 and count != self._param_count:
                    relist, self._param_count = self._param_count, count
                if name in self._params or len(self._params) < P.MAX_PARAMETERS:
                    changed = self._params.get(name) != value
                    self._params[name] = value
                    report = self._excitation_report
                    if changed and name.startswith("EXC_") and report is not None:
                        self._designs.put(report)  # another excitation: another reference
        if known:
            if relist is not None:
                self._relist(relist, count)
                return
            if changed:
                self.actions.vehicle_value(name, value)
            if changed and name in P.ESTIMATOR_PARAMETERS:
                self._reconfigure(name)
            return
        with self._lock:
            try:
                heard_list = self._heard.add(name, value, int(msg.param_count),
                                             int(msg.param_index))
            except ValueError:
                self._rejected["parameter"] += 1
                return
            if heard_list is not None and _a_whole_parameter_list(heard_list):
                complete = heard_list
            boot = self._boots
        if complete is not None:
            if heartbeat_dialect(getattr(self.link, "autopilot", None)) is None:
                self._adopt_heard(complete, boot, count)  # the samples that follow are estimated
            else:
                # a third-party autopilot's feed waits for its frame anyway, and its
                # receive thread must not stop while an estimator is built (at 1000
                # messages a second its socket would overflow)
                threading.Thread(target=self._adopt_heard, args=(complete, boot, count),
                                 daemon=True, name="session-adopt").start()

    def _relist(self, before: int, count: int) -> None:
        """The vehicle's parameter list is another length than it was: what it holds is
        read again whole (not called a reboot: the boot clock says whether it was)."""
        self._log_event({"parameters": {"relisted": True, "count_before": before,
                                        "count": count}})
        self._refetch.set()

    def _reconfigure(self, cause: str) -> None:
        """A parameter the station's estimator is built from changed (``FTR_LAMBDA``, the
        multisine's period and band: ``ESTIMATOR_PARAMETERS``): estimate afresh with the
        settings they now give, as the vehicle does, rather than go on with a window or
        bins the vehicle no longer flies. Built off the lock; the change goes into the
        recording's events."""
        with self._adopting:
            with self._lock:
                if self._estimator is None or self._dialect is None \
                        or self._dialect.key != CONTRACT:
                    return
                params, old = dict(self._params), self._estimator_config
            try:
                config = estimator_config(params, self._actuator_for(CONTRACT))
            except ValueError as exc:
                with self._lock:
                    self._config_problem = f"cannot estimate with the new {cause}: {exc}"
                return
            if config != old:
                self._rebuild(config, cause, replay=False)

    def _rebuild(self, config: FtrConfig, cause: str, replay: bool = True) -> None:
        """The station's estimator made afresh with ``config`` (caller holds
        ``_adopting``), a motor known to be down still known; with ``replay``, fed the
        samples the identifier keeps (the last three windows' worth) first, so the new
        settings (an identified actuator or band) start with the data the old had. Built
        off the lock; the change goes into the recording's events."""
        with self._lock:
            current = self._estimator
            if current is None:
                return
            losses = current.motor_losses()  # a motor down stays known to be
            detect = current.detect_unexcited
        estimator = ChangeDetectingEstimator(self.model, config, check_excitation=True,
                                             detect_unexcited=detect, losses=losses)
        replayed = 0.0
        if replay and math.isfinite(config.window_s):
            t, signals = self._identifier.ring.latest()
            keep = t >= (t[-1] - 3 * config.window_s) if t.size else t.astype(bool)
            for ti, si in zip(t[keep], signals[keep], strict=True):
                estimator.update(float(ti), si)  # no reference: only where none is flown
            replayed = float(t[keep][-1] - t[keep][0]) if keep.any() else 0.0
        with self._lock:
            self._estimator, self._estimator_config = estimator, config
            self._station = {}
            self._epoch += 1  # the new estimator's events are new events
            self._config_problem = None
            at_t = self._last_sample.t_s if self._last_sample is not None else None
        self._log_event({"estimator": {
            "restarted": True, "cause": cause, "vehicle_time_s": at_t,
            "forgetting": config.forgetting, "window_s": config.window_s,
            "bins": len(config.frequencies_hz),
            "frequencies_hz": list(config.frequencies_hz),
            "actuator": config.actuator.to_dict(), "replayed_s": replayed}})

    @staticmethod
    def _bins_are_harmonics(config: FtrConfig, params: Mapping[str, float]) -> bool:
        try:
            return tuple(config.frequencies_hz) == excitation_frequencies_hz(params)
        except ValueError:
            return True  # no multisine the station can rebuild: nothing to go back to

    # -- the identification (the identifier's thread) -----------------------------------
    def _identified(self, ident: Identification) -> None:
        """A new identification of the recent data (``gcs.server.identifier``): kept for
        the verdicts and the snapshot; the station's estimator rebuilt with the actuator
        it determined and, for a vehicle that flies no multisine of ours now, its band;
        the recording told when the actuator or a verdict changed."""
        with self._lock:
            self._identification = ident
            config, flying_ours = self._estimator_config, self._reference is not None
        if config is not None and not self._stop.is_set():
            new, why = rebuilt_config(config, ident, own_bins=flying_ours)
            if new is not None and self.actuator_mode == "fixed" and "actuator" in why:
                new = replace(new, actuator=config.actuator)
                why = "; ".join(w for w in why.split("; ") if not w.startswith("actuator"))
                if new == config:
                    new = None
            if new is not None:
                with self._adopting:
                    self._rebuild(new, why)
        summary = identification_summary(ident)
        with self._lock:
            self._identification_summary = summary
        # recorded when what it says changes (the actuator, a verdict), not every run
        said = (summary["actuator"], summary["actuator_identified"],
                tuple((a, v["status"]) for a, v in summary["axes"].items()))
        if said != self._identification_logged:
            self._identification_logged = said
            self._log_event({"identification": summary})

    def _judged(self, estimates: list[AxisEstimate]) -> list[AxisEstimate]:
        """The station's estimates judged by the identification where the vehicle flies
        no multisine of ours (caller holds the lock: ``gcs.server.identifier.judged``)."""
        if self._reference is not None or self._estimator_config is None:
            return estimates
        now = self._last_sample.t_s if self._last_sample is not None else None
        config = self._estimator_config
        return judged(estimates, self._identification, now, config.window_s, config.actuator)

    def _adopt_heard(self, params: dict[str, float], boot: int | None = None,
                     count: int | None = None) -> None:
        try:
            self._adopt_parameters(params, boot, count)
        except ValueError:
            pass  # said in the snapshot's problems; the fetch thread asks again

    def _reject(self, what: str) -> None:
        with self._lock:
            self._rejected[what] += 1

    def _on_sample(self, sample: Sample) -> None:
        self._identifier.add(sample.t_s, sample.signals)
        with self._lock:
            self._samples += 1
            previous, self._last_sample = self._last_sample, sample
            self._last_sample_wall = time.monotonic()
            times = self._sample_times
            if times and sample.t_s <= times[-1]:
                times.clear()
            times.append(sample.t_s)
            while sample.t_s - times[0] > SAMPLE_RATE_WINDOW_S:
                times.popleft()
            if self._estimator is None:
                return
            if previous is not None and sample.t_s <= previous.t_s:
                # The vehicle's clock started again (a reboot, a confirmed jump): its old
                # window describes another flight; estimate afresh from here.
                self._estimator = ChangeDetectingEstimator(
                    self.model, self._estimator_config, check_excitation=True,
                    detect_unexcited=self._estimator.detect_unexcited)
                self._station = {}
                self._epoch += 1
            reference = self._reference
            excited = reference is not None and sample.t_s >= reference.reference_t
            excitation = reference.at(sample.t_s) if excited else None
            # (started_t: the fit starts where the excitation did, not where its design
            # was ready)
            event = self._estimator.update(sample.t_s, sample.signals, excitation,
                                           reference.reference_t if excited else None)
            events = list(self._estimator.events) if event is not None else None
            epoch = self._epoch
        if events is not None:
            self._report_station_events(events, epoch)

    def _on_mirror(self, update: Any) -> None:
        if isinstance(update, ExcitationReport):
            self._excitation_heard(update)
            return
        if not isinstance(update, RemoteChangeEvent):
            return
        sample = self._last_sample
        now_t = sample.t_s if sample is not None else 0.0
        if not 0.0 <= update.onset_t <= now_t + EVENT_LEAD_S or (
                update.relative_change is not None and abs(update.relative_change) > 10.0):
            self._reject("event")  # an onset before boot or in the future: not a change
            return
        # keyed by boot too: a rebooted vehicle's events may repeat an axis and onset
        self.events.report("onboard", (self._boots, update.key), update.axis,
                           update.onset_t, update.motor, update.relative_change)

    # -- the excitation in the commands (the check against it) ------------------------
    def _excitation_heard(self, report: ExcitationReport) -> None:
        """The vehicle said its excitation is on (with its phase zero) or off: rebuild
        the reference (the design, on the designer's thread: seconds for a new one)."""
        with self._lock:
            self._excitation_report = report
            if not report.on:
                self._reference = None
                return
        self._designs.put(report)

    def _design_loop(self) -> None:
        """Builds the multisine designs the reference needs, off every hot path (the
        link's receive thread, the publisher, the REST API never wait for one)."""
        self._designer.design({}, self._stop.is_set, here=True)  # the default, before any ask
        # the first estimator built in a process takes about a second (its compiled
        # kernels): built once here, the vehicle's is built in milliseconds
        ChangeDetectingEstimator(self.model, FtrConfig(), check_excitation=True)
        while not self._stop.is_set():
            try:
                report = self._designs.get(timeout=0.2)
            except queue.Empty:
                continue
            with self._lock:
                params = dict(self._params)
            if not params or not report.on:
                continue
            try:
                design = self._designer.design(params, self._stop.is_set)
            except ValueError:
                continue  # an excitation the station cannot rebuild: not checked, not excited
            if design is None:
                continue
            amplitudes = excitation_amplitudes_us(params, self._torque_directions)
            with self._lock:
                if self._excitation_report == report:
                    self._reference = ExcitationReference(design, amplitudes, report.t)
                config = self._estimator_config
            if config is not None and not self._bins_are_harmonics(config, params):
                self._reconfigure("our multisine started: its harmonics as bins")

    def _fetch_parameters(self) -> None:
        """Reads the vehicle's parameters until they are known; then waits until they
        are to be read again (a reboot, a list of another length) and reads again."""
        while not self._stop.is_set():
            self._fetch_until_known()
            while not self._stop.is_set() and not self._refetch.wait(0.2):
                pass
            if self._stop.is_set():
                return  # stopping: nothing to read again (a vehicle gone would cost the
                # whole fetch's retries, and stop() would wait for them)
            self._refetch.clear()
            with self._lock:
                relisted = self._estimator is not None
            if relisted:
                self._read_list_again()

    def _read_list_again(self) -> None:
        """A PARAM_VALUE gave another length for the vehicle's list: read it whole and
        take it (names gone are gone; its length is the one the fetch found), the
        estimator reconfigured if its parameters changed. A fetch that fails changes
        nothing."""
        with self._lock:
            boot = self._boots
        try:
            fetched = self._params_client.fetch_all()
        except Exception:
            return
        params = {n: v for n, v in fetched.items() if P.check_heard_value(n, v) is None}
        if not _a_whole_parameter_list(params):
            return
        with self._lock:
            if boot != self._boots or self._estimator is None:
                return
            changed = [n for n in P.ESTIMATOR_PARAMETERS
                       if self._params.get(n) != params.get(n)]
            self._params = params
            self._param_count = len(fetched)
        self._log_event({"parameters": {"reread": True, "count": len(fetched)}})
        if changed:
            self._reconfigure(", ".join(changed))

    def _fetch_until_known(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                if self._estimator is not None:  # heard them all already
                    return
                frame = self._vehicle_frame
                if frame is not None and frame.frame is None:
                    return  # a frame not ours: asking again would only load its link
                boot = self._boots
            try:
                fetched = self._params_client.fetch_all()
            except Exception:  # no answer, a bad answer: ask again; this thread never dies
                self._stop.wait(1.0)
                continue
            params = {n: v for n, v in fetched.items() if P.check_heard_value(n, v) is None}
            if len(params) < len(fetched):
                with self._lock:
                    self._rejected["parameter"] += len(fetched) - len(params)
            if not _a_whole_parameter_list(params):
                with self._lock:
                    self._config_problem = (
                        f"the vehicle's parameter list ({len(params)} usable of "
                        f"{len(fetched)}) lacks {', '.join(P.ESTIMATOR_PARAMETERS)}: asking again")
                self._stop.wait(1.0)
                continue
            try:
                self._adopt_parameters(params, boot, len(fetched))
            except ValueError:  # an estimator the parameters cannot configure
                self._stop.wait(1.0)
                continue
            return

    def _adopt_parameters(self, params: dict[str, float], boot: int | None = None,
                          count: int | None = None) -> None:
        """The vehicle's parameters are known: build the station's estimator for the
        excitation they describe (outside the lock) and start it. ``boot``: the reboots
        seen when they were asked for (a list read across a reboot is not adopted:
        part of it may be the old boot's); ``count``: the list's length."""
        with self._adopting:
            with self._lock:
                if self._estimator is not None or (boot is not None and boot != self._boots):
                    return
                if count is not None:
                    self._param_count = count
            dialect = autopilot_of(getattr(self.link, "autopilot", None), params)
            frame = vehicle_frame(dialect, params, self.model.frame)
            caps = capabilities(dialect, params, True)
            with self._lock:
                self._dialect, self._vehicle_frame, self._capabilities = dialect, frame, caps
            if frame.frame is None:  # known, but not estimated: no samples are made
                with self._lock:
                    self._params = dict(params)
                    self._config_problem = f"cannot estimate: {frame.problem}"
                    reread = self._reread(params)
                if reread is not None:
                    self._log_reread(reread, params, None, None)
                return
            try:
                actuator = self._actuator_for(dialect.key)
                # the vehicle's own (configured or default) actuator is the
                # identification's prior, or, fixed, its actuator
                default = self._configured_actuator or (
                    VEHICLE_ACTUATOR if dialect.key == CONTRACT else None)
                self._identifier.set_actuator(
                    default if self.actuator_mode == "identify" else None,
                    (default or NO_ACTUATOR) if self.actuator_mode == "fixed" else None)
                if dialect.key == CONTRACT:
                    config = estimator_config(params, actuator)
                else:
                    config = _third_party_config(params, dialect, actuator)
                    self._use_frame(frame.frame)
                    self.feed.configure(dialect, frame)
            except ValueError as exc:
                with self._lock:
                    self._config_problem = f"cannot estimate: {exc}"
                raise
            estimator = ChangeDetectingEstimator(self.model, config, check_excitation=True,
                                                 detect_unexcited=dialect.key == CONTRACT)
            if dialect.key != CONTRACT and dialect.telemetry_rate_hz is not None:
                threading.Thread(target=self._ask_streams, args=(dialect,), daemon=True,
                                 name="session-streams").start()
            with self._lock:
                if boot is not None and boot != self._boots:
                    return  # rebooted while the estimator was built: read again
                self._params = dict(params)
                self._estimator = estimator
                self._estimator_config = config
                self._config_problem = None
                after_t = self._last_sample.t_s if self._last_sample is not None else None
                first = self._params_before is None
                if first:
                    self._params_before = dict(params)
                reread = self._reread(params)
        if reread is not None:
            self._log_reread(reread, params, config, after_t)
        report = self._excitation_report
        if report is not None and report.on:
            self._designs.put(report)  # heard before the parameters: build it now
        if first and self.recorder is not None:
            self.recorder.params(PARAMS_BEFORE, params)
            self.recorder.settings(
                self.model.frame, config,
                {k: v for k, v in params.items() if k.startswith(EXCITATION_PREFIXES)},
                {"publish_rate_hz": self.publish_rate_hz,
                 "estimate_rate_hz": self.estimate_rate_hz,
                 "samples_after_t": after_t})

    def _actuator_for(self, dialect_key: str) -> Actuator:
        """The actuator the station's estimator compensates: the one the data determined
        (unless the operator fixed theirs), else the operator's, else the contract
        vehicle's for a vehicle that speaks the contract, else none."""
        ident = self._identification
        if (self.actuator_mode == "identify" and ident is not None
                and ident.actuator_fit is not None and ident.actuator_fit.determined
                and ident.actuator == ident.actuator_fit.actuator):
            return ident.actuator
        if self._configured_actuator is not None:
            return self._configured_actuator
        return VEHICLE_ACTUATOR if dialect_key == CONTRACT else NO_ACTUATOR

    def _reread(self, params: Mapping[str, float]) -> RebootStatus | None:
        """The parameters re-read after a reboot (caller holds the lock): the reboot's
        record completed with what differs from before (None: no re-read pending)."""
        reboot = self._reboot
        if reboot is None or not reboot.rereading:
            return None
        held = self._held_before_reboot
        changed = {n: (held.get(n), params.get(n)) for n in sorted(set(held) | set(params))
                   if held.get(n) != params.get(n)}
        self._reboot = replace(reboot, rereading=False, reread_wall_s=self._clock(),
                               changed=changed)
        return self._reboot

    def _log_reread(self, reboot: RebootStatus, params: Mapping[str, float],
                    config: Any, after_t: float | None) -> None:
        """The re-read in the recording (an event, the list as a file), the operator log
        and, with a new estimator, how it estimates now."""
        took = (reboot.reread_wall_s or reboot.wall_time_s) - reboot.wall_time_s
        shown = [f"{n} {_text(a)} -> {_text(b)}" for n, (a, b) in reboot.changed.items()]
        words = (f"the vehicle's {len(params)} parameters re-read {took:.1f} s after its "
                 f"reboot at {wall_clock(reboot.wall_time_s)}: "
                 + ("; ".join(shown[:8]) + (f" (and {len(shown) - 8} more)"
                                            if len(shown) > 8 else "")
                    if shown else "the same values as before"))
        self._log_event({"reboot": {"number": reboot.number, "reread": True,
                                    "reread_after_s": took, "parameters": len(params),
                                    "changed": {n: list(v) for n, v in reboot.changed.items()},
                                    "text": words}})
        if self.recorder is not None:
            self.recorder.params(f"params_after_reboot_{reboot.number}.json", dict(params))
        self._record_operator(OperatorEvent(self._clock(), "vehicle", "reboot re-read",
                                            {"reboot": reboot.number}, False, words, None,
                                            self._vehicle_time()))
        if config is not None:
            self._log_event({"estimator": {
                "restarted": True, "cause": f"reboot {reboot.number}",
                "vehicle_time_s": after_t, "forgetting": config.forgetting,
                "window_s": config.window_s,
                "bins": len(config.frequencies_hz),
                "frequencies_hz": list(config.frequencies_hz)}})

    # -- a reboot (the link's receive thread) -------------------------------------------
    def _on_reboot(self, reboot: Reboot) -> None:
        """The vehicle rebooted: forget what it held, read it again (module docstring).
        Runs before any message of the new boot reaches the session."""
        wall = self._clock()
        with self._lock:
            self._boots += 1
            held = dict(self._params) or self._held_before_reboot
            self._held_before_reboot = held
            self._params = {}
            self._param_count = None
            self._heard = P.HeardList()
            self._estimator = None
            self._estimator_config = None
            self._station = {}
            self._epoch += 1  # the next estimator's events are new events
            self._reference = None
            self._excitation_report = None
            self._dialect = self._vehicle_frame = self._capabilities = None
            self._version = None
            self._stream_requests = {}
            self._heartbeat = None
            self._last_sample = None
            self._sample_times.clear()
            self._config_problem = None
            interrupted = self.actions.busy
            status = RebootStatus(
                self._boots, wall, reboot.describe(), reboot.before_s, reboot.after_s,
                interrupted=(interrupted,) if interrupted else ())
            self._reboot = status
            # inside the lock: no snapshot may pair the old boot's onboard estimates
            # with the new boot's (still unknown) clock
            self.mirror.reset()
        self._identifier.restart()  # another boot: its samples and its answer are the past
        with self._lock:
            self._identification = self._identification_summary = None
        lost = self.actions.vehicle_rebooted(status.describe())
        flags = [f"{name} was {held[name]:g}" for name in (P.EXC_ENABLE, P.FTR_ADAPT)
                 if held.get(name) == 1.0]
        lost = [*lost, *(f"{f} (the excitation)" if f.startswith(P.EXC_ENABLE)
                         else f"{f} (adaptive mode)" for f in flags)]
        with self._lock:
            status = replace(status, lost=tuple(lost))
            now = self._reboot  # (re-read meanwhile, perhaps: keep what it found)
            if now is not None and now.number == status.number:
                self._reboot = replace(now, lost=status.lost)
        self._refetch.set()
        self._log_event({"reboot": {
            "number": status.number, "evidence": status.evidence,
            "vehicle_time_before_s": reboot.before_s, "vehicle_time_after_s": reboot.after_s,
            "silence_s": reboot.silence_s, "lost": list(status.lost),
            "interrupted": list(status.interrupted), "params_before": held}})
        words = status.describe() + ": every value it held is unknown until re-read"
        if status.lost:
            words += "; lost with it: " + "; ".join(status.lost)
        if status.interrupted:
            words += "; it interrupted " + "; ".join(status.interrupted)
        self._record_operator(OperatorEvent(wall, "vehicle", "reboot",
                                            {"reboot": status.number}, False, words, None,
                                            reboot.after_s))

    def _vehicle_epoch(self) -> VehicleEpoch:
        """What the actions know of the vehicle's reboots (``VehicleEpoch``)."""
        with self._lock:
            boots, reboot = self._boots, self._reboot
        health = self.link.health()
        rereading = None
        if reboot is not None and reboot.rereading:
            rereading = (f"the vehicle's parameters are being re-read after its reboot at "
                         f"{wall_clock(reboot.wall_time_s)}")
        return VehicleEpoch(boots, reboot.describe() if reboot is not None else None,
                            rereading, health.message_age_s,
                            getattr(self.link, "boot_clock_age_s", None))

    def _use_frame(self, frame: str) -> None:
        """Estimate in ``frame``'s model (a third-party vehicle's parameters said it);
        before any estimate exists, so nothing recorded is in the other model."""
        if frame == self.model.frame:
            return
        self.model = model_for(frame)
        self.actions.model = self.model
        self._torque_directions = geometry(frame).torque_directions()
        self._identifier.restart(frame)
        if self.recorder is not None:
            self.recorder.set_columns(self._history_keys())

    def _ask_streams(self, dialect: Autopilot) -> None:
        """Ask a third-party autopilot to stream its rate, motor and attitude messages
        at the dialect's rate (MAV_CMD_SET_MESSAGE_INTERVAL), and for its
        AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE); each answer kept for the state."""
        client = CommandClient(self.link, timeout_s=self._params_client.timeout_s)
        interval_us = 1e6 / dialect.telemetry_rate_hz
        wanted = (dialect.rate_messages[0], dialect.motor_messages[0], "ATTITUDE")
        asks = [(name, lambda n=name: client.set_message_interval(
            getattr(mavlink, f"MAVLINK_MSG_ID_{n}"), interval_us)) for name in wanted]
        asks.append(("AUTOPILOT_VERSION", lambda: client.request_message(
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)))
        for name, ask in asks:
            if self._stop.is_set():
                return
            try:
                answer = result_name(ask())
            except (CommandError, RuntimeError, ValueError) as exc:
                answer = f"no answer ({exc})"
            with self._lock:
                self._stream_requests[name] = answer

    # -- the publisher ----------------------------------------------------------------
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
            solve = time.monotonic() >= next_estimate
            station_events = None
            with self._lock:
                if solve:
                    next_estimate += estimate_period
                    if self._estimator is not None and self._last_sample is not None:
                        self._station = {e.axis: e for e in self._judged(
                            self._estimator.estimates())}
                        station_events, epoch = list(self._estimator.events), self._epoch
            if station_events:
                self._report_station_events(station_events, epoch)  # revisions since
            with self._lock:
                snapshot = self._make_snapshot()
            self._snapshot = snapshot
            if solve:
                self._append_history(snapshot)
            self._subscribers.notify(snapshot)  # a consumer's bug never stops the station
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _vehicle_time(self) -> float | None:
        sample = self._last_sample  # (one reference read: no lock needed)
        return sample.t_s if sample is not None else None

    def _identification_status(self) -> IdentificationStatus:
        """What the live identification says now (caller holds the lock)."""
        identifier = self._identifier
        config = self._estimator_config
        return IdentificationStatus(
            latest=self._identification_summary, runs=identifier.runs,
            problem=identifier.last_problem, mode=self.actuator_mode,
            compensated=config.actuator.to_dict() if config is not None else None,
            samples_s=identifier.ring.span_s)

    def _make_snapshot(self) -> Snapshot:
        """The state now (caller holds the lock)."""
        sample = self._last_sample
        onboard = self.mirror.latest()
        age = (None if self._last_sample_wall is None
               else time.monotonic() - self._last_sample_wall)
        stale_s = age if age is not None and age > STALE_AFTER_S else None
        verdicts = {source: {axis: axis_verdict(est, self.model, stale_s=stale_s)
                             for axis, est in ests.items()}
                    for source, ests in (("station", self._station), ("onboard", onboard))}
        armed, mode = self._heartbeat or (None, None)
        flag = {name: (None if name not in self._params else self._params[name] == 1.0)
                for name in (P.EXC_ENABLE, P.FTR_ADAPT, P.SYS_FAILURE_EN)}
        dialect = self._dialect
        frame = self._vehicle_frame
        caps = self._capabilities
        if caps is None:
            beat = heartbeat_dialect(getattr(self.link, "autopilot", None))
            caps = capabilities(beat or autopilot_of(None), {}, beat is None)
        rate_message, motor_message = self.feed.streams
        waiting, held = self.feed.held_counts()
        telemetry = {"rates": rate_message, "motors": motor_message}
        if held is not None:
            telemetry.update(unused_before_frame=waiting, dropped=held.dropped,
                             dropped_unpaired=held.dropped_unpaired)
        vehicle = VehicleStatus(
            armed=armed, mode=mode, excitation=flag[P.EXC_ENABLE],
            adaptive=flag[P.FTR_ADAPT], failure_injection=flag[P.SYS_FAILURE_EN],
            injected_faults=self.actions.injected_faults,
            autopilot=dialect.key if dialect is not None else None,
            autopilot_name=dialect.name if dialect is not None else None,
            frame=frame.frame if frame is not None else None,
            frame_source=(frame.source or frame.problem) if frame is not None else None,
            motor_outputs=frame.channels if frame is not None and frame.frame else None,
            version=dict(self._version) if self._version is not None else None,
            actions={name: {"available": state.available, "reason": state.reason}
                     for name, state in caps.actions.items()},
            fault_note=caps.fault_note or None,
            telemetry=telemetry,
            stream_requests=dict(self._stream_requests),
            reboot=self._reboot, model=self.actions.pushes.flown, boots=self._boots)
        times = self._sample_times
        sample_rate = ((len(times) - 1) / (times[-1] - times[0])
                       if len(times) >= 2 and times[-1] > times[0] else None)
        return Snapshot(
            wall_time_s=self._clock(),
            vehicle_time_s=sample.t_s if sample is not None else None,
            link=self.link.health(),
            attitude_rad=self._attitude,
            rates_rad_s=tuple(float(v) for v in sample.signals[:3]) if sample else None,
            motors_us=tuple(float(v) for v in sample.signals[3:]) if sample else None,
            station=dict(self._station),
            onboard=dict(onboard),
            events=self.events.events(),
            params=dict(self._params),
            samples=self._samples,
            sample_rate_hz=sample_rate,
            verdicts=verdicts,
            vehicle=vehicle,
            identification=self._identification_status(),
            stale=stale_s is not None,
            sample_age_s=age,
            recording=str(self.record_dir) if self.record_dir is not None else None,
            problems=self._problems(),
            rejected_inputs=dict(self._rejected),
            recording_status=self.recorder.status if self.recorder is not None else None,
            notices=tuple(sorted((*self._notices, *self.actions.pushes.notices()),
                                 key=lambda n: n.wall_time_s))[-NOTICES_KEPT:],
        )

    def _problems(self) -> tuple[str, ...]:
        """The session's problems now (caller holds the lock): see ``Snapshot.problems``."""
        problems = []
        reboot = self._reboot
        if reboot is not None and reboot.rereading:
            problems.append(f"{reboot.describe()}: what it holds is unknown until re-read "
                            f"(being read for {self._clock() - reboot.wall_time_s:.1f} s)")
        elif reboot is not None and reboot.reread_wall_s is not None \
                and self._clock() - reboot.reread_wall_s <= REBOOT_PROBLEM_S:
            changed = ", ".join(reboot.changed)
            problems.append(f"{reboot.describe()}: re-read at "
                            f"{wall_clock(reboot.reread_wall_s)}, it flies what it booted "
                            "with" + (f" ({changed} differ from before)" if changed else ""))
        if self._config_problem:
            problems.append(self._config_problem)
        refused = {k: n for k, n in self._rejected.items() if n}
        if refused:
            problems.append("refused from the link: " + ", ".join(
                f"{n} {k} value{'s' if n > 1 else ''}" for k, n in refused.items()))
        cutoff = self._clock() - UNANSWERED_WINDOW_S
        unanswered = [e for e in self._operator_log if e.wall_time_s >= cutoff
                      and not e.ok and e.refusal == Refusal.FAILED]
        if unanswered:
            problems.append(f"the vehicle did not confirm {len(unanswered)} request(s) in "
                            f"the last {UNANSWERED_WINDOW_S:.0f} s (last: "
                            f"{unanswered[-1].action}: {unanswered[-1].message})")
        recording = self.recorder.status if self.recorder is not None else None
        if recording is not None and recording.level != "ok":
            problems.append(recording.text)  # not recording, or the disk is low
        return tuple(problems)

    # -- history and recording --------------------------------------------------------
    def _history_keys(self) -> list[str]:
        return [f"{src}.{p}{sfx}" for src in SOURCES for p in self.model.parameter_names
                for sfx in ("", ".sd")]

    def _append_history(self, snap: Snapshot) -> None:
        if snap.vehicle_time_s is None:
            return
        if self._history and self._history[-1][0] > snap.vehicle_time_s + NEW_CLOCK_S:
            self._history.clear()  # a new clock (a reboot): the old one's rows are on disk
        if self._history and self._history[-1][0] >= snap.vehicle_time_s:
            return  # no new telemetry since the last publish
        row: dict[str, float | None] = {}
        for src, estimates in (("station", snap.station), ("onboard", snap.onboard)):
            for est in estimates.values():
                if not est.ok:
                    continue
                for name, v, s in zip(est.parameters, est.values, est.sigmas, strict=True):
                    row[f"{src}.{name}"] = float(v)
                    row[f"{src}.{name}.sd"] = finite_or_none(s)
        self._history.append((snap.vehicle_time_s, row))
        if self.recorder is not None:
            self.recorder.estimates(snap.vehicle_time_s, row)

    def _log_event(self, record: dict) -> None:
        if self.recorder is not None:
            self.recorder.event({"wall_time_s": self._clock(), **record})
