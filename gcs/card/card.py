"""The flight-test card: an ordered list of steps with pass criteria, from a TOML file.

A card is checked whole when it is read (STYLE 10: refuse bad configuration before
the flight, never in the middle of it)::

    name = "Roll and pitch identification"

    [[step]]
    kind = "preflight"            # link, signing, parameters, failure gate, armed/hovering
    signing = "off"               # "off", "on" or "any"
    failure_injection = false     # the SYS_FAILURE_EN gate as intended
    timeout_s = 20

    [[step]]
    kind = "excitation"           # EXC_AMP_RP, EXC_AXES set, then EXC_ENABLE = 1
    amplitude_us = 40
    axes = ["roll", "pitch"]

    [[step]]
    kind = "converge"             # every term's 2σ <= target x |value|, held hold_s
    terms = ["Br", "Cr", "Bp", "Cp"]
    target = 0.03
    hold_s = 1.0
    timeout_s = 90

    [[step]]
    kind = "push"                 # review the plan, push it on the operator's confirm

    [[step]]
    kind = "verify"               # rate-tracking error and residual, before vs after
    window_s = 5

    [[step]]
    kind = "fault"                # optional: cut, detection, clear, recovery named
    motor = 2

    [[step]]
    kind = "excitation_off"

    [[step]]
    kind = "export"

Every step may carry ``name`` (shown to the operator) and ``timeout_s``. Step kinds and
their settings are ``STEP_KINDS``; an unknown kind or setting, a value of the wrong
type or out of range is refused with the step's number and what is wrong.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from gcs.contract import parameters as P

AXIS_BITS = {"roll": 1, "pitch": 2, "yaw": 4}
SIGNING = ("off", "on", "any")
DEFAULT_CARD = "default.toml"
DEMO_CARD = "demo.toml"
"""``gcs demo``'s card: the default card for a vehicle that allows fault injection
(the demo's), with its fault test."""

# kind -> {setting: (type, default, check or None, words)}
_POSITIVE = (lambda v: v > 0, "must be positive")
_FRACTION = (lambda v: 0 < v < 1, "must be a fraction in (0, 1)")
STEP_KINDS: dict[str, dict[str, tuple]] = {
    "preflight": {
        "signing": (str, "any", (lambda v: v in SIGNING, f"must be one of {SIGNING}"),
                    "MAVLink signing on the link"),
        "failure_injection": (bool, False, None, "SYS_FAILURE_EN as intended"),
        "max_tilt_deg": (float, 10.0, _POSITIVE, "hovering: roll and pitch within this"),
        "timeout_s": (float, 20.0, _POSITIVE, "all checks must pass within this"),
    },
    "excitation": {
        "amplitude_us": (float, 40.0, (lambda v: 0 < v <= 200, "must be in (0, 200] us"),
                         "EXC_AMP_RP"),
        "amplitude_yaw_us": (float, 60.0, (lambda v: 0 < v <= 200, "must be in (0, 200] us"),
                             "EXC_AMP_Y"),
        "axes": (list, ["roll", "pitch"],
                 (lambda v: bool(v) and all(a in AXIS_BITS for a in v),
                  f"must name axes of {tuple(AXIS_BITS)}"), "EXC_AXES"),
        "timeout_s": (float, 15.0, _POSITIVE, "the vehicle must confirm within this"),
    },
    "converge": {
        "terms": (list, ["Br", "Cr", "Bp", "Cp"],
                  (lambda v: bool(v) and all(isinstance(t, str) for t in v),
                   "must name model terms"), "the terms that must converge"),
        "target": (float, 0.03, _FRACTION, "2σ / |value| each term must reach"),
        "hold_s": (float, 1.0, (lambda v: v >= 0, "must be >= 0"),
                   "the bounds must stay under target this long"),
        "min_data_s": (float, 3.0, (lambda v: v >= 0, "must be >= 0"),
                       "the bounds count once the fit stands on this much excited data"),
        "give_up_s": (float, 2.0, _POSITIVE,
                      "fail when a term is forecast out of reach for this long"),
        "attitude_limit_deg": (float, 15.0, _POSITIVE,
                               "the excursion a larger amplitude may reach"),
        "timeout_s": (float, 120.0, _POSITIVE, "fail if not converged by then"),
    },
    "push": {
        "source": (str, "station", (lambda v: v in ("station", "onboard"),
                                    "must be station or onboard"), "whose estimates"),
        "timeout_s": (float, 120.0, _POSITIVE, "the operator must confirm within this"),
    },
    "verify": {
        "window_s": (float, 10.0, _POSITIVE, "the window before and after the push "
                                              "(rounded to whole excitation periods)"),
        "settle_s": (float, 1.0, (lambda v: v >= 0, "must be >= 0"),
                     "after the push, wait this long before measuring"),
        "tolerance": (float, 0.25, _POSITIVE,
                      "after may exceed before by this fraction (or by twice the noise "
                      "of the difference, if more) and still pass"),
        "timeout_s": (float, 60.0, _POSITIVE, "for the window after the push"),
    },
    "fault": {
        "motor": (int, 2, (lambda v: v in (1, 2, 3, 4), "must be 1..4"), "the motor cut"),
        "after_excited_s": (float, 10.0, (lambda v: v >= 0, "must be >= 0"),
                            "cut no sooner than this after the excitation went on (the "
                            "change detector learns the excited flight first)"),
        "detect_within_s": (float, 3.0, _POSITIVE, "the loss must be named within this"),
        "hold_s": (float, 10.0, _POSITIVE,
                   "fly with the fault this long, then clear (the detector re-learns the "
                   "faulted flight before it can name the recovery)"),
        "recover_within_s": (float, 8.0, _POSITIVE,
                             "the recovery must be named within this of the clear"),
        "timeout_s": (float, 120.0, _POSITIVE, "the operator must confirm within this"),
    },
    "excitation_off": {
        "timeout_s": (float, 15.0, _POSITIVE, "the vehicle must confirm within this"),
    },
    "export": {
        "path": (str, "", None, "the archive (default: beside the session folder)"),
        "timeout_s": (float, 60.0, _POSITIVE, "for writing the archive"),
    },
}
MAX_AMPLITUDE_US = P.spec(P.EXC_AMP_RP).maximum
"""The largest EXC_AMP_RP the vehicle takes."""
CONFIRMED_KINDS = ("push", "fault")
"""Steps that wait for the operator's confirmation (the dangerous actions)."""
TITLES = {
    "preflight": "Pre-flight checks", "excitation": "Excitation on",
    "converge": "Converge", "push": "Review and push the plan",
    "verify": "Verify after the push", "fault": "Fault test",
    "excitation_off": "Excitation off", "export": "Export",
}


@dataclass(frozen=True)
class Step:
    """One step: ``kind``, the name shown, its settings (every one of ``STEP_KINDS``
    [kind], defaults filled in)."""

    kind: str
    name: str
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def needs_confirmation(self) -> bool:
        return self.kind in CONFIRMED_KINDS

    @property
    def timeout_s(self) -> float:
        return float(self.settings["timeout_s"])

    def criterion(self) -> str:
        """The pass criterion, in words."""
        s = self.settings
        if self.kind == "preflight":
            gate = "allowed" if s["failure_injection"] else "refused"
            return (f"link up, signing {s['signing']}, parameters read, fault injection "
                    f"{gate}, armed and hovering (tilt < {s['max_tilt_deg']:g}°), within "
                    f"{s['timeout_s']:g} s")
        if self.kind == "excitation":
            return (f"the vehicle confirms EXC_AMP_RP = {s['amplitude_us']:g} us, EXC_AXES "
                    f"= {'+'.join(s['axes'])} and EXC_ENABLE = 1")
        if self.kind == "converge":
            return (f"2σ ≤ {100 * s['target']:g} % of |value| for {', '.join(s['terms'])}, "
                    f"held {s['hold_s']:g} s after {s['min_data_s']:g} s of excited data, axes "
                    f"usable (fails if out of reach for "
                    f"{s['give_up_s']:g} s or after {s['timeout_s']:g} s)")
        if self.kind == "push":
            return (f"the {s['source']} plan pushed on the operator's confirmation and read "
                    "back equal")
        if self.kind == "verify":
            return (f"rate-tracking error over {s['window_s']:g} s after the push no worse "
                    f"than before by more than {100 * s['tolerance']:g} % (and twice the "
                    "windows' noise); the residual before and after reported")
        if self.kind == "fault":
            return (f"motor {s['motor']} cut on confirmation; its loss named within "
                    f"{s['detect_within_s']:g} s; cleared after {s['hold_s']:g} s; its "
                    f"recovery named within {s['recover_within_s']:g} s")
        if self.kind == "excitation_off":
            return "the vehicle confirms EXC_ENABLE = 0"
        return "the session archive (with this card in its report) written"


@dataclass(frozen=True)
class Card:
    """A checked card: its name, where it came from, and its steps in order."""

    name: str
    steps: tuple[Step, ...]
    source: str = ""

    def describe(self) -> list[dict[str, Any]]:
        return [{"kind": s.kind, "name": s.name, "criterion": s.criterion(),
                 "needs_confirmation": s.needs_confirmation} for s in self.steps]


def _coerce(kind: str, key: str, value: Any, want: type, where: str) -> Any:
    if want is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value):
            raise ValueError(f"{where}: {key} must be a number, got {value!r}")
        return float(value)
    if want is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: {key} must be a whole number, got {value!r}")
        return value
    if not isinstance(value, want):
        raise ValueError(f"{where}: {key} must be a {want.__name__}, got {value!r}")
    return list(value) if want is list else value


def parse_card(data: dict[str, Any], source: str = "", model_terms: tuple[str, ...] = ()
               ) -> Card:
    """A ``Card`` from TOML data (ValueError saying what is wrong, and where)."""
    unknown = set(data) - {"name", "step"}
    if unknown:
        raise ValueError(f"{source or 'card'}: unknown keys {sorted(unknown)}")
    name = data.get("name", "test card")
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"{source or 'card'}: name must be a non-empty string")
    raw_steps = data.get("step")
    if not isinstance(raw_steps, list) or not raw_steps:
        raise ValueError(f"{source or 'card'}: a card needs at least one [[step]]")
    steps = []
    for number, raw in enumerate(raw_steps, 1):
        where = f"{source or 'card'} step {number}"
        if not isinstance(raw, dict):
            raise ValueError(f"{where}: not a table")
        kind = raw.get("kind")
        if kind not in STEP_KINDS:
            raise ValueError(f"{where}: kind must be one of {tuple(STEP_KINDS)}, got {kind!r}")
        spec = STEP_KINDS[kind]
        extra = set(raw) - set(spec) - {"kind", "name"}
        if extra:
            raise ValueError(f"{where} ({kind}): unknown settings {sorted(extra)}; "
                             f"known: {sorted(spec)}")
        settings = {}
        for key, (want, default, check, _words) in spec.items():
            value = _coerce(kind, key, raw.get(key, default), want, where)
            if check is not None and not check[0](value):
                raise ValueError(f"{where} ({kind}): {key} {check[1]}, got {value!r}")
            settings[key] = value
        if kind == "converge" and model_terms:
            bad = [t for t in settings["terms"] if t not in model_terms]
            if bad:
                raise ValueError(f"{where} (converge): {bad} are not terms of the model "
                                 f"{model_terms}")
        step_name = raw.get("name", TITLES[kind])
        if not isinstance(step_name, str) or not step_name.strip():
            raise ValueError(f"{where}: name must be a non-empty string")
        steps.append(Step(kind, step_name, settings))
    return Card(name, tuple(steps), source)


def load_card(path: str | Path | None = None, model_terms: tuple[str, ...] = (), *,
              shipped: str = DEFAULT_CARD) -> Card:
    """The card in ``path`` (None: the card ``shipped`` with the station: the default
    card, or ``DEMO_CARD``)."""
    if path is None:
        text = resources.files("gcs.card").joinpath(shipped).read_text(encoding="utf-8")
        source = f"{'default' if shipped == DEFAULT_CARD else 'shipped'} card ({shipped})"
    else:
        text = Path(path).read_text(encoding="utf-8")
        source = str(path)
    return loads_card(text, source, model_terms)


def loads_card(text: str, source: str = "card", model_terms: tuple[str, ...] = ()) -> Card:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from None
    return parse_card(data, source, model_terms)


def excitation_axes_mask(axes: list[str]) -> int:
    """EXC_AXES for the named axes (1 roll, 2 pitch, 4 yaw)."""
    return sum(AXIS_BITS[a] for a in dict.fromkeys(axes))


