"""One word, one colour per verdict state, for every surface (pure: no viser).

The estimator says whether an axis's estimates may be used and why not
(``gcs.estimator.verdict``); this table says how each verdict is *shown*: its word,
its level (``format.LEVEL_COLORS``: ok green, warn amber, alarm red, off grey, info
blue) and whether it is usable. The dashboard's readouts, plots and alarm notes and the
REST API's verdicts (``state``, ``level``, ``color``) read it, so a word means one
colour everywhere and a new verdict word needs one entry here (``tests/test_dashboard.py``
checks every word of ``gcs.estimator.verdict.WORDS`` has one).

One state is derived rather than worded by the estimator: a usable axis with poorly
determined terms (2σ over ``POOR_RELATIVE_BOUND`` of their magnitude) is shown as
``poorly determined``, amber, never as an amber ``ok``: green ``ok`` means usable with
every term determined. Which terms, and how poorly, is written in the readout itself
(``poor_terms_text``), not only on hover.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gcs.ui import format as fmt

POORLY_DETERMINED = "poorly determined"
"""The word of a usable axis with poorly determined terms."""


@dataclass(frozen=True)
class VerdictStyle:
    """How one verdict state is shown: ``word``, ``level`` (a ``format.LEVELS`` name),
    ``usable`` (may the estimates be acted on) and what it means, for a tooltip or a
    legend."""

    word: str
    level: str
    usable: bool
    meaning: str

    @property
    def color(self) -> str:
        return fmt.LEVEL_COLORS[self.level]

    @property
    def css(self) -> str:
        """A class-name form of the word: ``gcs-verdict-not-excited``."""
        slug = "".join(c if c.isalnum() else "-" for c in self.word).strip("-")
        return f"gcs-verdict-{slug}"


STYLES: Mapping[str, VerdictStyle] = {s.word: s for s in (
    VerdictStyle("ok", "ok", True, "usable: every term determined within its bound"),
    VerdictStyle(POORLY_DETERMINED, "warn", True,
                 "usable, but some terms' 2σ bounds are wide: a push leaves them out"),
    VerdictStyle("warming up", "info", False, "too little data for a fit yet"),
    VerdictStyle("restarting", "info", False, "re-identifying after a change"),
    VerdictStyle("actuator unknown", "info", False,
                 "the motors' lag and delay are not identified yet: the bounds would not hold"),
    VerdictStyle("not excited", "warn", False,
                 "no excitation: closed-loop data bias the fit; values are not to be used"),
    VerdictStyle("unexcited/collinear", "warn", False,
                 "the regressors move together: the data cannot separate the terms"),
    VerdictStyle("feedback-dominated", "warn", False,
                 "the excitation is weak against the feedback: the loop biases the fit"),
    VerdictStyle("model does not explain", "alarm", False,
                 "the model does not explain the data: its values are not to be used"),
    VerdictStyle("stale", "off", False, "no telemetry: the estimate describes the past"),
)}
"""Every verdict state by its word."""

UNKNOWN = VerdictStyle("no verdict", "off", False, "nothing to judge yet")


def style_of(verdict: Any) -> VerdictStyle:
    """The style of a ``Verdict`` (None: ``UNKNOWN``); a usable verdict with poorly
    determined terms is ``POORLY_DETERMINED``. A word missing from ``STYLES`` is shown
    amber and unusable unless the verdict says usable (never green by accident)."""
    if verdict is None:
        return UNKNOWN
    if verdict.usable and verdict.poorly_determined:
        return STYLES[POORLY_DETERMINED]
    style = STYLES.get(verdict.word)
    if style is None:
        return VerdictStyle(verdict.word, "warn", bool(verdict.usable), "")
    return style


def poor_terms_text(verdict: Any) -> str:
    """``By3 ±116 %, By4 ±40 %`` (2σ relative to the value) of a usable verdict's poorly
    determined terms; empty when none."""
    if verdict is None or not verdict.usable or not verdict.poorly_determined:
        return ""
    return ", ".join(f"{name} ±{100 * rel:.0f} %" if rel == rel and rel != float("inf")
                     else f"{name} ±∞" for name, rel in verdict.poorly_determined.items())


def verdict_style_json(verdict: Any) -> dict[str, Any]:
    """The shown state of ``verdict`` for REST: ``state`` (the word shown), ``level``
    and ``color``."""
    style = style_of(verdict)
    return {"state": style.word, "level": style.level, "color": style.color}
