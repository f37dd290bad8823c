"""The station's state as its consumers see it: immutable records handed between the
session, the operator actions, the recording, the REST API and the dashboard.

Every record here is frozen: a ``Snapshot`` may be read by any thread while the
session builds the next one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from gcs.estimator.model import AxisEstimate
from gcs.estimator.verdict import Verdict
from gcs.telemetry.link import LinkHealth

SOURCES = ("station", "onboard")
"""Whose estimates: the station's own FTR, or the vehicle's onboard FTR (mirrored)."""
STALE_AFTER_S = 0.5
"""Without a telemetry sample for this long, the estimates are stale."""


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


class Refusal(StrEnum):
    """Why an action did not happen. The REST API answers 428 for ``UNCONFIRMED``
    (nothing was sent) and 409 for the others."""

    UNCONFIRMED = "unconfirmed"  # a dangerous action without its confirmation
    INVALID = "invalid"  # the request cannot be carried out as asked (nothing sent)
    REFUSED = "refused"  # the vehicle answered no
    FAILED = "failed"  # the vehicle did not answer, or a read-back disagreed


@dataclass(frozen=True)
class OperatorEvent:
    """Who asked for what, and what came of it (the operator log); ``vehicle_time_s``:
    the vehicle's clock (its latest sample) when the outcome was known, None before
    any telemetry."""

    wall_time_s: float
    who: str
    action: str
    request: dict
    ok: bool
    message: str
    refusal: Refusal | None = None
    vehicle_time_s: float | None = None


@dataclass(frozen=True)
class ActionResult:
    """The outcome of one operator action; ``refusal`` is None exactly when ``ok``."""

    ok: bool
    action: str
    message: str
    detail: dict = field(default_factory=dict)
    refusal: Refusal | None = None

    def __post_init__(self) -> None:
        if self.ok != (self.refusal is None):
            object.__setattr__(self, "refusal", None if self.ok else Refusal.FAILED)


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

    @property
    def health(self) -> str:
        """``lost``, ``degraded`` or ``ok``: the link's state and the session's."""
        if not self.link.connected:
            return "lost"
        return "degraded" if self.link.problems or self.problems else "ok"

    def verdict(self, source: str, axis: str) -> Verdict | None:
        return self.verdicts.get(source, {}).get(axis)
