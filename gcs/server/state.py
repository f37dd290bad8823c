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
    """Who asked for what, and what came of it (the operator log)."""

    wall_time_s: float
    who: str
    action: str
    request: dict
    ok: bool
    message: str


class Refusal(StrEnum):
    """Why an action did not happen. The REST API answers 428 for ``UNCONFIRMED``
    (nothing was sent) and 409 for the others."""

    UNCONFIRMED = "unconfirmed"  # a dangerous action without its confirmation
    INVALID = "invalid"  # the request cannot be carried out as asked (nothing sent)
    REFUSED = "refused"  # the vehicle answered no
    FAILED = "failed"  # the vehicle did not answer, or a read-back disagreed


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
    verdicts: dict[str, dict[str, Verdict]] = field(default_factory=dict)
    """Per source and axis, the verdict on its estimate (``gcs.estimator.verdict``)."""

    def verdict(self, source: str, axis: str) -> Verdict | None:
        return self.verdicts.get(source, {}).get(axis)
