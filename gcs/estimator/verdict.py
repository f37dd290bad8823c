"""An axis's verdict: may its estimates be used, and if not, why, in words.

One rule for every surface (REST, dashboard, recording, ``gcs estimate``, the onboard
mirror): the estimator's status says whether a fit exists; the verdict says whether
the operator may act on it.

- ``warming up``: too little data for a fit (effective samples under the minimum);
- ``unexcited/collinear``: the condition number of the normalized information matrix
  is over the limit: no excitation, or regressors that move together;
- ``stale``: no telemetry for a while (the caller knows): the estimate describes
  the past, whatever its fit;
- ``ok``: usable. A usable axis may still have *poorly determined* terms: motor terms
  whose 2-sigma bound exceeds ``POOR_RELATIVE_BOUND`` of their magnitude (a log with
  little excitation); they are named, and a push leaves them out unless asked.

An unusable axis's values are the last good estimate (or the prior) and must not be
used; its sigmas say how little is known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs.estimator.model import (
    ESTIMATE_STATUSES,
    OK,
    UNEXCITED,
    WARMING_UP,
    AxisEstimate,
    RegressionModel,
)

POOR_RELATIVE_BOUND = 0.25
"""A motor term whose 2 sigma exceeds this fraction of its magnitude is poorly determined."""
DEFAULT_MAX_CONDITION = 1e3

WORDS = {
    ESTIMATE_STATUSES[OK]: "ok",
    ESTIMATE_STATUSES[WARMING_UP]: "warming up",
    ESTIMATE_STATUSES[UNEXCITED]: "unexcited/collinear",
}
"""The word each estimator status is shown as."""


@dataclass(frozen=True)
class Verdict:
    """usable: the estimates may be acted on. word: the verdict in a word or two.
    reasons: sentences saying why (empty when usable and nothing to note).
    poorly_determined: motor terms of a usable axis with wide bounds, as
    ``{name: 2 sigma / |value|}``."""

    axis: str
    usable: bool
    word: str
    reasons: tuple[str, ...] = ()
    poorly_determined: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        """One line: ``roll: unexcited/collinear (condition number 4.1e+03 ...)``."""
        why = f" ({'; '.join(self.reasons)})" if self.reasons else ""
        return f"{self.axis}: {self.word}{why}"


def poorly_determined(est: AxisEstimate, model: RegressionModel) -> dict[str, float]:
    """Motor terms of a usable axis whose 2-sigma bound exceeds ``POOR_RELATIVE_BOUND``
    of their magnitude, as {name: 2 sigma / |value|}."""
    if not est.ok:
        return {}
    motors = model.axis(est.axis).motor_parameters
    out = {}
    for name, v, sd in zip(est.parameters, est.values, est.sigmas, strict=True):
        if name in motors:
            rel = 2 * sd / abs(v) if v != 0 else math.inf
            if not rel <= POOR_RELATIVE_BOUND:
                out[name] = float(rel)
    return out


def axis_verdict(est: AxisEstimate, model: RegressionModel,
                 max_condition: float = DEFAULT_MAX_CONDITION, *,
                 stale_s: float | None = None) -> Verdict:
    """The verdict on one axis's estimate (see the module docstring). ``stale_s``: the
    telemetry stopped that many seconds ago (None: it is flowing)."""
    if stale_s is not None:
        return Verdict(est.axis, False, "stale", (
            f"no telemetry for {stale_s:.1f} s: the estimate describes the past",))
    word = WORDS[est.status]
    if est.status == ESTIMATE_STATUSES[WARMING_UP]:
        return Verdict(est.axis, False, word, ("too little data for a fit",))
    if est.status == ESTIMATE_STATUSES[UNEXCITED]:
        cond = "infinite" if not math.isfinite(est.condition) else f"{est.condition:.3g}"
        return Verdict(est.axis, False, word, (
            f"condition number {cond} over the limit {max_condition:g}: no excitation, "
            "or the regressors move together",))
    poor = poorly_determined(est, model)
    reasons = ()
    if poor:
        terms = ", ".join(f"{k} ±{100 * v:.0f} %" for k, v in poor.items())
        reasons = (f"poorly determined: {terms} at 2σ, over "
                   f"{100 * POOR_RELATIVE_BOUND:.0f} %",)
    return Verdict(est.axis, True, word, reasons, poor)
