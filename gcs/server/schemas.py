"""The REST API's answers as schemas, for its OpenAPI document (``/docs``,
``/openapi.json``): what a client integrating with the station can rely on.

Each model is the shape ``gcs.server.app`` writes (``snapshot_json``, ``estimate_json``,
``event_json`` ...). They document; they do not filter: extra keys are allowed, so a
field added to a record reaches clients before its schema is written, and a number the
station cannot know (NaN, an infinite sigma) is ``null``, so every float is nullable.
``tests/test_rest_fuzz.py`` checks every answer against these schemas.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Num = float | None


class _Doc(BaseModel):
    model_config = ConfigDict(extra="allow")


class VerdictDoc(_Doc):
    """May the axis's estimates be used, in a word, and why; ``state``, ``level`` and
    ``color``: how the dashboard shows it (one colour per state)."""

    usable: bool
    word: str = Field(description="the estimator's word: ok, not excited, warming up, ...")
    reasons: list[str]
    poorly_determined: dict[str, Num] = Field(
        description="terms of a usable axis whose 2σ exceeds 25 % of their value: 2σ/|value|")
    state: str = Field(description="the state shown: the word, or 'poorly determined'")
    level: Literal["ok", "warn", "alarm", "off", "info"]
    color: str


class ParameterDoc(_Doc):
    value: Num
    sigma: Num = Field(description="one standard error (null: unknown)")
    two_sigma: Num = Field(description="half-width of the ±2σ band (null: unknown)")


class EstimateDoc(_Doc):
    """One axis's estimate (rad/s² per µs for the motor terms)."""

    verdict: VerdictDoc | None
    axis: str
    status: str
    ok: bool
    t: Num
    condition: Num
    fit_error: Num
    parameters: dict[str, ParameterDoc]


class EventDoc(_Doc):
    """A change event with its life."""

    id: int
    source: str
    axis: str
    onset_t: Num
    motor: int | None
    relative_change: Num
    text: str
    kind: Literal["loss", "recovery", "gain", "change"]
    state: Literal["active", "acknowledged", "cleared"]
    alarm: bool = Field(description="false for a recovery: information, not an alarm")
    level: Literal["ok", "warn", "alarm", "off", "info"]
    acknowledged_by: str | None
    cleared_by: int | None
    revision: int
    detected_wall_s: Num


class NoticeDoc(_Doc):
    wall_time_s: Num
    source: str
    level: Literal["info", "warn", "alarm"]
    text: str


class OperatorEventDoc(_Doc):
    """One entry of the operator log: who asked for what, and what came of it."""

    wall_time_s: Num
    who: str
    action: str
    request: dict[str, Any]
    ok: bool
    message: str
    refusal: str | None
    vehicle_time_s: Num


class HealthDoc(_Doc):
    status: Literal["ok", "degraded", "lost"]
    link: dict[str, Any] = Field(description="the link's health, with 'describe' in words")
    recording: dict[str, Any] | None
    problems: list[str]


class IdentificationDoc(_Doc):
    """The live identification of the vehicle from its recent data: its latest answer
    (the actuator with its standard errors and whether the data determine it, and per
    axis its verdict, excited stretches, band, held-out share explained, notes and terms;
    null: none yet), how many it made, why the last failed, the actuator mode, the
    actuator the station's estimator compensates now, and the seconds of samples held."""

    latest: dict[str, Any] | None
    runs: int
    problem: str | None
    mode: Literal["identify", "fixed"]
    compensated: dict[str, Any] | None = Field(
        description="lag_s, delay_s, their standard errors and where each came from "
                    "(default, configured, session, identified)")
    samples_s: Num


class StateDoc(_Doc):
    """The live snapshot."""

    wall_time_s: Num
    vehicle_time_s: Num
    link: dict[str, Any]
    attitude_rad: dict[str, Num] | None
    attitude_deg: dict[str, Num] | None
    rates_rad_s: dict[str, Num] | None
    rates_deg_s: dict[str, Num] | None
    motors_us: dict[str, Num] | None
    estimates: dict[str, dict[str, EstimateDoc]] = Field(
        description="per source (station, onboard) and axis")
    events: list[EventDoc]
    params: dict[str, Num]
    samples: int
    sample_rate_hz: Num
    vehicle: dict[str, Any]
    stale: bool
    sample_age_s: Num
    recording: str | None
    health: Literal["ok", "degraded", "lost"]
    problems: list[str]
    rejected_inputs: dict[str, int]
    recording_status: dict[str, Any] | None
    notices: list[NoticeDoc]
    identification: IdentificationDoc | None


class EventsDoc(_Doc):
    changes: list[EventDoc]
    operator: list[OperatorEventDoc]
    notices: list[NoticeDoc]


class PlanRowDoc(_Doc):
    name: str
    parameter: str
    axis: str
    before: Num
    after: Num
    sigma: Num
    two_sigma: Num
    relative_change: Num
    flags: list[str] = Field(description="why the row is left out (empty: it is sent)")
    included: bool


class PlanDoc(_Doc):
    """A push plan to review, then send by its id."""

    id: str
    source: Literal["station", "onboard"]
    created_wall_s: Num
    rows: list[PlanRowDoc]
    problems: list[str]


class VehicleIdDoc(_Doc):
    """Which vehicle: its MAVLink system id and name (the operator's, else what it says)."""

    sysid: int
    name: str | None


class ActionResultDoc(_Doc):
    """What came of an operator action, and which vehicle it was for."""

    ok: bool
    action: str
    message: str
    detail: dict[str, Any]
    refusal: Literal["unconfirmed", "invalid", "refused", "failed"] | None
    vehicle: VehicleIdDoc | None = None


class VehicleDoc(_Doc):
    """One served vehicle at a glance."""

    sysid: int
    name: str | None
    said_name: str | None = Field(description="the name the vehicle says it has")
    primary: bool = Field(description="the one the routes without a vehicle mean, and "
                                      "the dashboard shows")
    served: str = Field(description="elected, listed, or accepted by whom and when")
    connection: str
    address: str | None
    link: Literal["up", "degraded", "lost"]
    link_text: str
    health: str
    armed: bool | None
    mode: str | None
    vehicle_time_s: Num
    samples: int
    verdicts: dict[str, dict[str, str | None]] = Field(
        description="per source (station, onboard), per axis: the verdict's word")
    usable_axes: str
    problems: list[str]
    recording: str | None
    recording_text: str | None


class WaitingDoc(_Doc):
    """A system heard and not served: what it says it is, where it is, what it sent."""

    sysid: int
    component: int
    says: dict[str, str | None] = Field(description="type, autopilot, name")
    address: str | None
    connection: str
    messages: int
    heartbeats: int
    telemetry: int
    last_heard_s: Num


class VehiclesDoc(_Doc):
    """Every vehicle served, those waiting for an operator to accept them, and the
    other systems heard (not vehicles)."""

    vehicles: list[VehicleDoc]
    waiting: list[WaitingDoc]
    other_systems: list[WaitingDoc]
    connections: list[str]
    listed: bool = Field(description="whether the settings list the vehicles served")
    max_vehicles: int


HistoryDoc = dict[str, list[Num]]
"""``t`` and ``<source>.<parameter>`` / ``<source>.<parameter>.sd`` lists."""


def ok(model: Any, description: str) -> dict[int | str, dict[str, Any]]:
    """An OpenAPI ``responses`` entry for a 200 of ``model``."""
    return {200: {"model": model, "description": description}}


class CardStatusDoc(_Doc):
    """The test card: its run (null: none yet) with each step's state, figures and
    outcome, the live time-to-accuracy forecast, and the default card's steps."""

    run: dict[str, Any] | None
    prediction: list[dict[str, Any]]
    default_card: dict[str, Any]


class CardPredictionDoc(_Doc):
    terms: list[dict[str, Any]] = Field(description="per term: state, 2σ now, time left, text")


class CardActionDoc(_Doc):
    ok: bool
    message: str
    run: dict[str, Any] | None
