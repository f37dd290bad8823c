"""The station's state as its consumers see it: immutable records handed between the
session, the operator actions, the recording, the REST API and the dashboard.

Every record here is frozen: a ``Snapshot`` may be read by any thread while the
session builds the next one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

from gcs.estimator.model import AxisEstimate
from gcs.estimator.verdict import Verdict
from gcs.storage import size_text, time_left_text
from gcs.telemetry.link import LinkHealth

SOURCES = ("station", "onboard")
"""Whose estimates: the station's own FTR, or the vehicle's onboard FTR (mirrored)."""
STALE_AFTER_S = 0.5
"""Without a telemetry sample for this long, the estimates are stale."""


def wall_clock(wall_s: float | None) -> str:
    """The station's local time of day, ``14:03:27`` (``?`` when unknown): how every
    message of the station names a moment."""
    if wall_s is None or not math.isfinite(wall_s):
        return "?"
    return time.strftime("%H:%M:%S", time.localtime(wall_s))


EVENT_KINDS = ("loss", "recovery", "gain", "change")
"""A motor's effectiveness fell; it came back after a loss; it rose with no loss to
come back from; the model changed with no single motor to blame."""


@dataclass(frozen=True)
class ChangeReport:
    """A change event from either estimator, in one shape for the consumers, with its
    life: ``revision`` counts the refinements (the motor named, the change sharpened),
    ``active`` turns False when a later event clears it (the motor's recovery), and
    ``acknowledged_by`` names the operator who acknowledged it."""

    source: str
    axis: str
    onset_t: float
    motor: int | None
    relative_change: float | None
    text: str
    id: int = 0
    kind: str = "change"
    active: bool = True
    acknowledged_by: str | None = None
    revision: int = 0
    detected_wall_s: float | None = None
    cleared_by: int | None = None

    @property
    def state(self) -> str:
        """``active``, ``acknowledged`` (active, seen by an operator) or ``cleared``."""
        if not self.active:
            return "cleared"
        return "acknowledged" if self.acknowledged_by else "active"


@dataclass(frozen=True)
class RebootStatus:
    """The vehicle's latest reboot, as the station saw it (``gcs.telemetry.reboot``).

    number: 1 for the first reboot this session saw; wall_time_s: when the station saw
    it; evidence: what showed it, in words; vehicle_time_before_s / after_s: its time
    since boot before and after; rereading: True until its parameters are read again
    (until then every value it holds is unknown: parameters, excitation, adaptive mode,
    the flown model, the faults); reread_wall_s: when they were; changed: per
    parameter, what the station showed before the reboot and what the vehicle holds
    now, where they differ (known once re-read); lost: what the station had set on the
    vehicle that the reboot undid (a pushed model, an injected fault, ...), in words;
    interrupted: the operator actions it interrupted, in words.
    """

    number: int
    wall_time_s: float
    evidence: str
    vehicle_time_before_s: float
    vehicle_time_after_s: float
    rereading: bool = True
    reread_wall_s: float | None = None
    changed: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)
    lost: tuple[str, ...] = ()
    interrupted: tuple[str, ...] = ()

    def describe(self) -> str:
        """``the vehicle rebooted at 14:03:27 (time since boot went back ...)``."""
        return f"the vehicle rebooted at {wall_clock(self.wall_time_s)} ({self.evidence})"


@dataclass(frozen=True)
class PushedModel:
    """The model this station last pushed, and whether the vehicle still flies it.

    plan, source, who, pushed_wall_s: the plan, whose estimates, who pushed it, when;
    values: the NDI_* values it sent (float32); commits: NDI_COMMITS after it;
    state: ``flown`` (nothing since says otherwise) or ``replaced``; replaced_by,
    replaced_wall_s: by what (another operator's plan, a commit this station did not
    make, the vehicle's adaptive mode, a reboot), in words, and when.
    """

    plan: str
    source: str
    who: str
    pushed_wall_s: float
    values: dict[str, float]
    commits: int
    state: str = "flown"
    replaced_by: str | None = None
    replaced_wall_s: float | None = None


@dataclass(frozen=True)
class VehicleStatus:
    """What the station knows of the vehicle's state (None: not heard yet).

    armed, mode: from its HEARTBEAT; excitation, adaptive, failure_injection: its
    EXC_ENABLE, FTR_ADAPT and SYS_FAILURE_EN parameters; injected_faults: motors this
    station cut (accepted by the vehicle) and has not cleared since.

    What kind of vehicle it is (``gcs.contract.autopilots``): autopilot (``contract``,
    ``ardupilot``, ``px4``, ``unknown``; None until its parameters are known) and its
    name; frame (``plus``, ``x``, None: unknown) and where that came from (or why it is
    unknown); motor_outputs: the output channel of each of our motors 1..4; version:
    its AUTOPILOT_VERSION (flight software, release type, capability bits); actions:
    per operator action, ``{"available": bool, "reason": str}`` (why not, in words);
    fault_note: what a fault injection means on this vehicle; telemetry: the messages
    the samples come from (``rates``, ``motors``) and, for a third-party autopilot,
    ``unused_before_frame`` (its rate and motor messages before its parameters said
    the frame), ``dropped`` and ``dropped_unpaired`` (rate samples with no motor command
    held, ``gcs.telemetry.held_samples``); stream_requests: per message the
    vehicle was asked to stream (and AUTOPILOT_VERSION), its answer.

    reboot: its latest reboot (None: none seen; while ``reboot.rereading`` every value
    above that comes from its parameters is None, unknown); model: the model this
    station last pushed and whether it still flies (None: no push yet); boots: reboots
    seen in this session.
    """

    armed: bool | None = None
    mode: str | None = None
    excitation: bool | None = None
    adaptive: bool | None = None
    failure_injection: bool | None = None
    injected_faults: tuple[int, ...] = ()
    autopilot: str | None = None
    autopilot_name: str | None = None
    frame: str | None = None
    frame_source: str | None = None
    motor_outputs: tuple[int, ...] | None = None
    version: dict | None = None
    actions: dict[str, dict] = field(default_factory=dict)
    fault_note: str | None = None
    telemetry: dict[str, str | int | None] = field(default_factory=dict)
    stream_requests: dict[str, str] = field(default_factory=dict)
    reboot: RebootStatus | None = None
    model: PushedModel | None = None
    boots: int = 0


class Refusal(StrEnum):
    """Why an action did not happen. The REST API answers 428 for ``UNCONFIRMED``
    (nothing was sent) and 409 for the others."""

    UNCONFIRMED = "unconfirmed"  # a dangerous action without its confirmation
    INVALID = "invalid"  # the request cannot be carried out as asked (nothing sent)
    STALE = "stale"  # the plan no longer describes the vehicle (nothing sent): review again
    BUSY = "busy"  # another action held the vehicle for too long (nothing sent)
    REFUSED = "refused"  # the vehicle answered no
    FAILED = "failed"  # the vehicle did not answer, or a read-back disagreed
    INTERRUPTED = "interrupted"  # the vehicle rebooted during it: what it holds is re-read


@dataclass(frozen=True)
class OperatorEvent:
    """Who asked for what, and what came of it (the operator log); ``vehicle_time_s``:
    the vehicle's clock (its latest sample) when the outcome was known, None before
    any telemetry. A notice (nobody asked: the vehicle rebooted, ``who`` "vehicle"; a
    pushed model was replaced, ``who`` the operator told) is neither ok nor refused:
    ``ok`` False with no ``refusal``. ``vehicle``: which vehicle it was about
    (``{"sysid", "name"}``: the session stamps it)."""

    wall_time_s: float
    who: str
    action: str
    request: dict
    ok: bool
    message: str
    refusal: Refusal | None = None
    vehicle_time_s: float | None = None
    vehicle: dict | None = None


@dataclass(frozen=True)
class ActionResult:
    """The outcome of one operator action; ``refusal`` is None exactly when ``ok``;
    ``vehicle``: the vehicle it was for (``{"sysid", "name"}``: the session stamps it)."""

    ok: bool
    action: str
    message: str
    detail: dict = field(default_factory=dict)
    refusal: Refusal | None = None
    vehicle: dict | None = None

    def __post_init__(self) -> None:
        if self.ok != (self.refusal is None):
            object.__setattr__(self, "refusal", None if self.ok else Refusal.FAILED)


NOTICE_LEVELS = ("info", "warn", "alarm")


@dataclass(frozen=True)
class Notice:
    """Something to tell that was not the answer to a request, once, as it happens:
    for everyone (``to`` None: the link lost or its device reopened, the recording
    stopped or resumed, the disk running low: said on the console, shown a while on the
    status strip, written into the recording's events) or for one operator (``to``, a
    ``who``: the model they pushed was replaced; their dashboard tab pops it up). Both
    are listed in REST ``/api/state`` and ``/api/events``. ``plan``: the push plan it is
    about."""

    wall_time_s: float
    source: str
    level: str
    text: str
    to: str | None = None
    plan: str | None = None

    def __post_init__(self) -> None:
        if self.level not in NOTICE_LEVELS:
            raise ValueError(f"a notice's level is one of {NOTICE_LEVELS}, got {self.level!r}")


def clock_text(wall_s: float | None) -> str:
    """``12:03:10`` (the station's local time)."""
    return "?" if wall_s is None else time.strftime("%H:%M:%S", time.localtime(wall_s))


@dataclass(frozen=True)
class RecordingStatus:
    """Whether the session's files are being written (``gcs.server.recording``).

    ``recording`` False: nothing is saved since ``since_wall_s``, because of ``reason``
    (``disk full``, ``I/O error``, ``read-only file system``, ``file or folder
    removed``...; ``error``: the system's words and the file). ``free_bytes``: space
    left on the recording's filesystem; ``write_rate_bytes_s``: what the recording
    writes per second lately, and ``time_left_s`` the time until the disk is full at
    that rate (None: not known yet); ``warning``: the disk is low (under the station's
    threshold or minutes from full). ``gaps``: stretches not recorded so far, and
    ``not_recorded_s`` their total; ``dropped``: records not saved, by file.
    """

    folder: str
    recording: bool = True
    reason: str | None = None
    error: str | None = None
    since_wall_s: float | None = None
    free_bytes: int | None = None
    write_rate_bytes_s: float | None = None
    time_left_s: float | None = None
    warning: str | None = None
    bytes_written: int = 0
    gaps: int = 0
    not_recorded_s: float = 0.0
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def level(self) -> str:
        """``alarm`` (not recording), ``warn`` (the disk is low) or ``ok``."""
        if not self.recording:
            return "alarm"
        return "warn" if self.warning else "ok"

    @property
    def text(self) -> str:
        """``not recording: disk full (0.0 MB free) since 12:03:10``, the warning, or
        ``recording, 12.3 MB written, 1.2 GB free (about 14 h at 23 kB/s)``."""
        if not self.recording:
            return (f"not recording: {self.reason} ({size_text(self.free_bytes)} free) "
                    f"since {clock_text(self.since_wall_s)}")
        if self.warning:
            return self.warning
        text = f"recording, {size_text(self.bytes_written)} written"
        if self.free_bytes is not None:
            text += f", {size_text(self.free_bytes)} free"
            if self.time_left_s is not None and self.write_rate_bytes_s:
                text += (f" (about {time_left_text(self.time_left_s)} at "
                         f"{size_text(self.write_rate_bytes_s)}/s)")
        return text


@dataclass(frozen=True)
class IdentificationStatus:
    """The live identification of the vehicle from its recent data
    (``gcs.server.identifier``): its latest answer as ``identification_summary`` gives it
    (None: none yet), how many it made, why the last failed (None: it did not), the
    actuator mode (``identify`` or ``fixed``), the actuator the station's estimator
    compensates now, and the seconds of samples it holds."""

    latest: dict | None = None
    runs: int = 0
    problem: str | None = None
    mode: str = "identify"
    compensated: dict | None = None
    samples_s: float = 0.0


@dataclass(frozen=True)
class Snapshot:
    """The station's state at one instant."""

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
    sample_rate_hz: float | None = None
    """Samples per second of the vehicle's time, over the last couple of seconds (None:
    fewer than two): the telemetry's own rate, whatever the link's pace."""
    verdicts: dict[str, dict[str, Verdict]] = field(default_factory=dict)
    """Per source and axis, the verdict on its estimate (``gcs.estimator.verdict``)."""
    vehicle: VehicleStatus = field(default_factory=VehicleStatus)
    stale: bool = False
    """No telemetry sample for ``STALE_AFTER_S``: every estimate is stale."""
    sample_age_s: float | None = None
    """Seconds since the last telemetry sample arrived (None: never)."""
    recording: str | None = None
    """The session's folder, when recorded."""
    problems: tuple[str, ...] = ()
    """What is wrong besides the link (``link.problems``), in words: input refused,
    the vehicle not answering, an estimator that cannot be configured, the recording
    failing to write."""
    rejected_inputs: dict[str, int] = field(default_factory=dict)
    """Values from the link the contract refused, by kind (never stored as state)."""
    recording_status: RecordingStatus | None = None
    """Whether the recording is written now, and the disk's room (None: not recorded)."""
    notices: tuple[Notice, ...] = ()
    """The latest notices, oldest first (a bounded few): the link's and the recording's
    for everyone, an operator's own (``to``: a pushed model replaced)."""
    identification: IdentificationStatus | None = None
    """What the vehicle's recent data say of its actuator, band and model."""

    @property
    def health(self) -> str:
        """``lost``, ``degraded`` or ``ok``: the link's state and the session's."""
        if not self.link.connected:
            return "lost"
        return "degraded" if self.link.problems or self.problems else "ok"

    def verdict(self, source: str, axis: str) -> Verdict | None:
        return self.verdicts.get(source, {}).get(axis)
