"""An axis's verdict: may its estimates be used, and if not, why, in words.

One rule for every surface (REST, dashboard, recording, ``gcs estimate``, the onboard
mirror): the estimator's status says what it knows of the fit; the verdict says
whether the operator may act on it, and why not.

- ``warming up``: too little data for a fit (effective samples under the minimum);
- ``unexcited/collinear``: the condition number of the normalized information matrix
  is over the limit: the regressors move together; for a vehicle identified from its
  data, the data do not determine the axis's own torque combination;
- ``not excited``: the known excitation is off, ran for too little of the window, or
  the data hold no record of one (a log of another vehicle's flight): closed-loop
  data without excitation bias the fit whatever its bounds say
  (``gcs.estimator.instrument``);
- ``feedback-dominated``: excited, but too weakly against the feedback's answer to
  the turbulence at the excitation's frequencies: the loop biases the fit;
- ``restarting``: re-identifying after a change, not yet a fit of its own;
- ``stale``: no telemetry for a while (the caller knows): the estimate describes
  the past, whatever its fit;
- ``actuator unknown``: a live fit of a vehicle identified from its data while its
  motors' lag and delay are neither given nor determined by the data yet: the fit's
  bounds assume an actuator nobody knows, so they would not hold;
- ``model does not explain``: the fit of a vehicle identified from its data
  (``gcs.estimator.identify``) explains too little of the angular acceleration it did not
  see, or its torque comes out against the frame's;
- ``ok``: usable. A usable axis may still have *poorly determined* terms: terms
  (damping or motor) whose 2-sigma bound exceeds ``POOR_RELATIVE_BOUND`` of their
  magnitude; they are named, and a push leaves them out unless asked. (The damping is
  judged as the motors are: a damping whose bound spans zero would be pushed with an
  unknown sign.)

An unusable axis's values are the last fit (or the prior) and must not be used; its
sigmas say how little is known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs.estimator.model import AxisEstimate, RegressionModel

POOR_RELATIVE_BOUND = 0.25
"""A term whose 2 sigma exceeds this fraction of its magnitude is poorly determined."""
DEFAULT_MAX_CONDITION = 1e3

WORDS = {
    "ok": "ok",
    "warming_up": "warming up",
    "unexcited": "unexcited/collinear",
    "not_excited": "not excited",
    "feedback_dominated": "feedback-dominated",
    "restarting": "restarting",
    "unexplained": "model does not explain",
    "actuator_unknown": "actuator unknown",
}
"""The word each estimator status is shown as (and ``stale``, which the caller knows)."""
NO_RECORD = "no record of an excitation (the check against it could not be made)"
ACTUATOR_UNKNOWN = (
    "the motors' lag and delay are not identified yet (the data do not determine them): "
    "the fit's bounds would not hold; sweep on to higher frequencies, or give "
    "motor_lag_s and motor_delay_s")


@dataclass(frozen=True)
class Verdict:
    """usable: the estimates may be acted on. word: the verdict in a word or two.
    reasons: sentences saying why (empty when usable and nothing to note).
    poorly_determined: terms of a usable axis with wide bounds, as
    ``{name: 2 sigma / |value|}``."""

    axis: str
    usable: bool
    word: str
    reasons: tuple[str, ...] = ()
    poorly_determined: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        """One line: ``roll: not excited (no excitation now)``."""
        why = f" ({'; '.join(self.reasons)})" if self.reasons else ""
        return f"{self.axis}: {self.word}{why}"


def poorly_determined(est: AxisEstimate, model: RegressionModel) -> dict[str, float]:
    """Terms of a usable axis whose 2-sigma bound exceeds ``POOR_RELATIVE_BOUND`` of
    their magnitude, as {name: 2 sigma / |value|}, in the axis's order."""
    if not est.ok:
        return {}
    out = {}
    for name, v, sd in zip(est.parameters, est.values, est.sigmas, strict=True):
        rel = 2 * sd / abs(v) if v != 0 else math.inf
        if not rel <= POOR_RELATIVE_BOUND:
            out[name] = float(rel)
    return out


def _why(est: AxisEstimate, max_condition: float) -> str:
    status = est.status
    identification = est.identification
    if status == "actuator_unknown":
        return ACTUATOR_UNKNOWN
    if identification is not None:  # the data's own account (gcs.estimator.identify)
        return identification.judge()[1]
    if status == "warming_up":
        return "too little data for a fit"
    if status == "unexcited":
        cond = "infinite" if not math.isfinite(est.condition) else f"{est.condition:.3g}"
        return (f"condition number {cond} over the limit {max_condition:g}: the regressors "
                "move together")
    if status in ("not_excited", "feedback_dominated"):
        check = est.excitation
        reason = check.judge()[1] if check is not None else ""
        return reason or (NO_RECORD if status == "not_excited" else "")
    if status == "restarting":
        return "re-identifying after a change; the values lean on the change's isolation fit"
    return ""


def axis_verdict(est: AxisEstimate, model: RegressionModel,
                 max_condition: float = DEFAULT_MAX_CONDITION, *,
                 stale_s: float | None = None) -> Verdict:
    """The verdict on one axis's estimate (see the module docstring). ``stale_s``: the
    telemetry stopped that many seconds ago (None: it is flowing)."""
    if stale_s is not None:
        return Verdict(est.axis, False, "stale", (
            f"no telemetry for {stale_s:.1f} s: the estimate describes the past",))
    word = WORDS[est.status]
    if not est.ok:
        why = _why(est, max_condition)
        return Verdict(est.axis, False, word, (why,) if why else ())
    poor = poorly_determined(est, model)
    reasons: tuple[str, ...] = ()
    if poor:
        terms = ", ".join(f"{k} ±{100 * v:.0f} %" for k, v in poor.items())
        reasons = (f"poorly determined: {terms} at 2σ, over "
                   f"{100 * POOR_RELATIVE_BOUND:.0f} %",)
    if est.identification is not None:  # undetermined combinations, damping, fit quality
        reasons += est.identification.notes()
    return Verdict(est.axis, True, word, reasons, poor)
