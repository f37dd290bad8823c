"""How the vehicle tells the station its onboard estimates and change events.

Estimates (NAMED_VALUE_FLOAT, docs/architecture.md §5). Each publish, for each axis:

    NAMED_VALUE_FLOAT(time_boot_ms, "Br",      value)   one per parameter of the axis
    NAMED_VALUE_FLOAT(time_boot_ms, "Br.sd",   sigma)   its one-sigma standard error
    NAMED_VALUE_FLOAT(time_boot_ms, "roll.st", code)    last: the status code

all with the estimate's time in ``time_boot_ms`` (ms, modulo 2**32). The ``.st``
closes the set: the values and sigmas with the same time form one estimate. The code
is the estimators' own numbering (``gcs.estimator.model.ESTIMATE_STATUSES``: 0 ok,
1 warming up, 2 unexcited). A sigma may be ``inf`` (the data cannot bound it).

Change events (STATUSTEXT, WARNING):

    CHANGE <axis> t=<onset, s, 0.01> motor=<1..4|?> change=<+-NN%|?>

sent when an event appears and again whenever its report changes (the motor named
once isolation is done); a later text with the same axis and onset refines the event.

The excitation (NAMED_VALUE_FLOAT ``exc``): value 1 while the multisine runs, with
``time_boot_ms`` the vehicle time (ms) at which its phase zero is in the reported
motor commands; value 0 once it stopped, with the time it stopped. Sent at 1 Hz and at
once on a change, so the station knows, to the millisecond, which signal was added to
the commands it reads (the multisine itself follows from the EXC_* parameters).

This module holds both halves, encoding (``estimate_values``, ``change_text``, and
``EstimatePublisher``, which decides what is new to send) and decoding
(``parse_estimate_name``, ``parse_change``), so the vehicle and the station cannot
drift apart.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from gcs.contract.dialect import NAMED_VALUE_CHARS, STATUSTEXT_CHARS
from gcs.estimator.model import AXES, ESTIMATE_STATUSES, STATION_ONLY_STATUSES, AxisEstimate

SIGMA_SUFFIX = ".sd"
STATUS_SUFFIX = ".st"
CHANGE_PREFIX = "CHANGE"
EXCITATION_NAME = "exc"
STATUS_NAMES = {code: name for code, name in enumerate(ESTIMATE_STATUSES)
                if name not in STATION_ONLY_STATUSES}
"""Wire code -> status name: every status an onboard estimator can have (the station's
own judgements, such as an actuator it has not identified, never come over the link)."""
STATUS_CODES = {name: code for code, name in STATUS_NAMES.items()}
"""Status name -> wire code."""
_UINT32 = 2**32

_CHANGE = re.compile(
    r"^CHANGE (?P<axis>[a-z]+) t=(?P<t>[-+]?\d+(?:\.\d*)?) motor=(?P<motor>\d+|\?)"
    r" change=(?P<change>[-+]?\d+(?:\.\d*)?%|\?)$"
)


def estimate_values(est: AxisEstimate) -> list[tuple[str, float]]:
    """One axis's NAMED_VALUE_FLOAT (name, value) pairs, in sending order: each
    parameter and its ``.sd``, then ``<axis>.st`` last (it closes the set). Names
    longer than the field (``NAMED_VALUE_CHARS``) cannot be sent and are left out."""
    pairs: list[tuple[str, float]] = []
    for name, value, sigma in zip(est.parameters, est.values, est.sigmas, strict=True):
        pairs += [(name, float(value)), (name + SIGMA_SUFFIX, float(sigma))]
    pairs.append((est.axis + STATUS_SUFFIX, float(STATUS_CODES[est.status])))
    return [(n, v) for n, v in pairs if len(n) <= NAMED_VALUE_CHARS]


def parse_estimate_name(name: str) -> tuple[str, str]:
    """``"Br"`` -> ("value", "Br"); ``"Br.sd"`` -> ("sigma", "Br"); ``"roll.st"`` ->
    ("status", "roll")."""
    if name.endswith(STATUS_SUFFIX):
        return "status", name[: -len(STATUS_SUFFIX)]
    if name.endswith(SIGMA_SUFFIX):
        return "sigma", name[: -len(SIGMA_SUFFIX)]
    return "value", name


def status_name(code: float) -> str | None:
    """The status a ``.st`` value stands for, or None if it is not a code."""
    if not (isinstance(code, int | float) and math.isfinite(code) and code == int(code)):
        return None
    return STATUS_NAMES.get(int(code))


@dataclass(frozen=True)
class ChangeText:
    """The fields of a CHANGE STATUSTEXT."""

    axis: str
    onset_t: float
    motor: int | None
    relative_change: float | None


def change_text(axis: str, onset_t: float, motor: int | None,
                relative_change: float | None) -> str:
    """The STATUSTEXT of a change event (at most one STATUSTEXT's characters)."""
    pct = "?" if relative_change is None else f"{100 * relative_change:+.0f}%"
    text = f"{CHANGE_PREFIX} {axis} t={onset_t:.2f} motor={motor or '?'} change={pct}"
    return text[:STATUSTEXT_CHARS]


def parse_change(text: str) -> ChangeText | None:
    """The fields of a CHANGE STATUSTEXT, or None if it does not parse."""
    match = _CHANGE.match(text.strip())
    if match is None or match["axis"] not in AXES:
        return None
    motor = None if match["motor"] == "?" else int(match["motor"])
    if motor is not None and motor not in (1, 2, 3, 4):
        return None
    change = None if match["change"] == "?" else float(match["change"][:-1]) / 100.0
    onset = float(match["t"])
    if not math.isfinite(onset):
        return None
    return ChangeText(match["axis"], onset, motor, change)


class EstimatePublisher:
    """What a vehicle-side estimator sends, publish after publish: the one encoder of
    this wire format (the simulated vehicle's endpoint and ``gcs onboard`` both use it).

    ``estimate_messages(estimates)`` gives the NAMED_VALUE_FLOAT fields
    ``(time_boot_ms, name, value)`` of every axis in ``estimates``, or nothing when
    they are the ones already sent (a stopped estimator keeps its last list: resending
    it would look live). ``event_texts(events)`` gives the CHANGE texts of the events
    that are new or whose report changed (events are refined in place as isolation
    gathers evidence, so they are compared by index), each ``repeats`` times: on a
    lossy link a second copy makes a lost alarm unlikely, and the station takes an
    unchanged repeat for what it is. ``excitation_message`` is the ``exc`` value.

    Events need ``axis``, ``onset_t``, ``motor`` and ``relative_change``
    (``gcs.estimator.change.ChangeEvent``). Pure: numbers in, fields out.
    """

    def __init__(self, repeats: int = 1) -> None:
        if isinstance(repeats, bool) or not isinstance(repeats, int) or not 1 <= repeats <= 5:
            raise ValueError(f"repeats must be a whole number 1..5, got {repeats!r}")
        self.repeats = repeats
        self._estimates_key: tuple | None = None
        self._event_texts: list[str] = []

    def estimate_messages(self, estimates) -> list[tuple[int, bytes, float]]:
        estimates = list(estimates)
        key = tuple((e.axis, e.t) for e in estimates)
        if not estimates or key == self._estimates_key:
            return []
        self._estimates_key = key
        out = []
        for est in estimates:
            time_boot_ms = round(est.t * 1000) % _UINT32
            out += [(time_boot_ms, name.encode("ascii", "replace")[:NAMED_VALUE_CHARS], value)
                    for name, value in estimate_values(est)]
        return out

    def event_texts(self, events) -> list[str]:
        out = []
        for i, event in enumerate(events):
            text = change_text(event.axis, event.onset_t, event.motor, event.relative_change)
            if i < len(self._event_texts):
                if self._event_texts[i] == text:
                    continue
                self._event_texts[i] = text
            else:
                self._event_texts.append(text)
            out += [text] * self.repeats
        return out

    def forget_events(self) -> None:
        """The events list started afresh (a new estimator): compare from its start."""
        self._event_texts = []


def excitation_message(reference_t: float | None, t_s: float) -> tuple[int, bytes, float]:
    """The ``exc`` NAMED_VALUE_FLOAT fields: 1 with the phase-zero time while the
    multisine runs (``reference_t``), 0 with the time now (``t_s``) once it is off."""
    when = t_s if reference_t is None else reference_t
    return (round(when * 1000) % _UINT32, EXCITATION_NAME.encode("ascii"),
            0.0 if reference_t is None else 1.0)
