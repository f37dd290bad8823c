"""The live time-to-accuracy forecast of one session: the station's published estimates
fed into ``gcs.estimator.accuracy.AccuracyPredictor``.

The tracker subscribes to the session's snapshots (the publisher thread) and to the
onboard mirror's excitation reports (the link's thread). The excitation's phase-zero
time (``ExcitationReport``) starts every axis's fit, as the station's estimator
starts its fit afresh when the excitation starts; an axis that goes ``restarting``
(a change) starts its own again; the excitation off stops the forecast. The
amplitude a larger excitation could use is bounded by the attitude limit: the
excursion grows with the amplitude, so at most ``A * limit / peak`` with the peak
roll or pitch of the last ``PEAK_WINDOW_S`` excited seconds (and the vehicle's
EXC_AMP_RP range).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from gcs.card.card import MAX_AMPLITUDE_US
from gcs.contract import parameters as P
from gcs.contract.dialect import CONTROL_RATE_HZ
from gcs.estimator.accuracy import AccuracyPredictor, TermPrediction
from gcs.telemetry.mirror import ExcitationReport

PEAK_WINDOW_S = 10.0
RESTARTED = ("restarting",)


class AccuracyTracker:
    """``AccuracyTracker(session, terms, target)``; ``predictions()``; ``close()``.

    terms: model terms (``Br`` ...), each with the same ``target`` (2σ / |value|);
    attitude_limit_deg: the roll/pitch excursion a larger amplitude may reach.
    """

    def __init__(self, session: Any, terms: tuple[str, ...] | list[str], target: float,
                 attitude_limit_deg: float = 15.0) -> None:
        axis_of = {p: a.axis for a in session.model.axes for p in a.parameters}
        unknown = [t for t in terms if t not in axis_of]
        if unknown:
            raise ValueError(f"{unknown} are not terms of the model")
        if not attitude_limit_deg > 0:
            raise ValueError("attitude_limit_deg must be positive")
        self.session = session
        self.target = float(target)
        self.terms = {t: (axis_of[t], self.target) for t in terms}
        self.attitude_limit_rad = math.radians(attitude_limit_deg)
        self._lock = threading.Lock()
        self._predictor: AccuracyPredictor | None = None
        self._pending_start: float | None = None
        self._excited: bool | None = None
        self._last_t: dict[str, float] = {}
        self._last_status: dict[str, str] = {}
        self._peaks: deque[tuple[float, float]] = deque(maxlen=int(PEAK_WINDOW_S * 30))
        self._vehicle_t: float | None = None
        self._unsubscribe = [session.subscribe(self._on_snapshot),
                             session.mirror.subscribe(self._on_mirror)]
        heard = session.mirror.excitation  # an excitation already on when made
        if heard is not None:
            self._on_mirror(heard)

    def close(self) -> None:
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = []

    # -- data in ------------------------------------------------------------------------
    def _on_mirror(self, update: Any) -> None:
        if not isinstance(update, ExcitationReport):
            return
        with self._lock:
            if update.on:
                self._pending_start = update.t
                if self._predictor is not None:
                    self._predictor.start(update.t)
                    self._last_status.clear()
            else:
                self._pending_start = None
                if self._predictor is not None:
                    self._predictor.stop()
                self._peaks.clear()
            self._excited = update.on

    def _on_snapshot(self, snap: Any) -> None:
        with self._lock:
            self._vehicle_t = snap.vehicle_time_s
            if P.FTR_LAMBDA not in snap.params:
                return  # the vehicle's forgetting factor is not known yet
            lam = P.value_or_default(snap.params, P.FTR_LAMBDA)
            if self._predictor is None or self._predictor.forgetting != lam:
                again = self._predictor is not None  # the station estimates afresh with it
                self._predictor = AccuracyPredictor(self.terms, lam, 1.0 / CONTROL_RATE_HZ)
                self._last_status.clear()
                if again and self._excited and snap.vehicle_time_s is not None:
                    self._predictor.start(snap.vehicle_time_s)
                elif self._pending_start is not None:
                    self._predictor.start(self._pending_start)
            predictor = self._predictor
            amplitude = snap.params.get(P.EXC_AMP_RP)
            predictor.amplitude_us = amplitude
            if self._excited and snap.attitude_rad is not None and snap.vehicle_time_s:
                tilt = max(abs(snap.attitude_rad[0]), abs(snap.attitude_rad[1]))
                self._peaks.append((snap.vehicle_time_s, tilt))
                while self._peaks and self._peaks[0][0] < snap.vehicle_time_s - PEAK_WINDOW_S:
                    self._peaks.popleft()
            peak = max((tilt for _t, tilt in self._peaks), default=0.0)
            limit = MAX_AMPLITUDE_US
            if amplitude and peak > 0:
                limit = min(limit, amplitude * self.attitude_limit_rad / peak)
            predictor.max_amplitude_us = limit
            for axis, est in snap.station.items():
                if est.t <= self._last_t.get(axis, -math.inf):
                    continue
                self._last_t[axis] = est.t
                previous = self._last_status.get(axis)
                self._last_status[axis] = est.status
                if est.status in RESTARTED and previous not in RESTARTED and \
                        predictor.started(axis) is not None:
                    predictor.start(est.t, (axis,))  # a change: this axis fits afresh
                verdict = snap.verdict("station", axis)
                usable = verdict is not None and verdict.usable
                predictor.update(est.t, axis, est.named(), est.named_sigmas(), est.fit_error,
                                 usable)

    # -- forecasts ------------------------------------------------------------------------
    def predictions(self) -> dict[str, TermPrediction]:
        """The forecast of every term now (``waiting`` ones before the parameters)."""
        with self._lock:
            if self._predictor is None:
                return {t: TermPrediction(t, axis, "waiting", None, target,
                                          reason="the vehicle's parameters are not read yet")
                        for t, (axis, target) in self.terms.items()}
            return self._predictor.predictions(self._vehicle_t)


def now_rel(snapshot: Any, term: str, axis: str) -> float | None:
    """The station's 2σ / |value| of ``term`` in ``snapshot`` as the readout shows it
    (None: unknown, infinite, or the axis not usable)."""
    if snapshot is None:
        return None
    est = snapshot.station.get(axis)
    verdict = snapshot.verdict("station", axis)
    if est is None or verdict is None or not verdict.usable or term not in est.parameters:
        return None
    value, sigma = est.named()[term], est.named_sigmas()[term]
    if not value or not math.isfinite(sigma):
        return None
    return 2 * sigma / abs(value)


def forecast_text(p: TermPrediction, live: Any = "unknown") -> str:
    """The countdown line, in words that agree with the readout beside it: a bound the
    readout gives as ±∞ (the axis not usable now) is not quoted as a number; a bound
    already under its target says so rather than forecast its way there; an unknown
    bound says it is not known rather than ``?``. ``live``: ``now_rel`` of the latest
    snapshot (``"unknown"``: not checked)."""
    target = f"{100 * p.target_rel:g} %"
    if live is None:
        return f"{p.term}: 2σ not known now (the estimate is not usable): no forecast " \
               f"for the {target} target yet"
    rel = p.two_sigma_rel
    if rel is None:
        why = f" ({p.reason})" if p.reason else ""
        return f"{p.term}: 2σ not known yet{why}; target {target}"
    if p.state != "reached" and rel <= p.target_rel:
        why = f"; {p.reason}" if p.reason else ""
        return f"{p.term}: 2σ {100 * rel:.1f} % ≤ {target}: under the target now{why}"
    return p.describe()


def prediction_json(p: TermPrediction, snapshot: Any = None) -> dict[str, Any]:
    """One forecast as JSON (numbers finite or None; ``text`` the countdown line, made
    to agree with ``snapshot``'s readout when given)."""
    def num(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)

    live = "unknown" if snapshot is None else now_rel(snapshot, p.term, p.axis)
    return {"term": p.term, "axis": p.axis, "state": p.state,
            "two_sigma_rel": num(p.two_sigma_rel), "target_rel": p.target_rel,
            "seconds_left": num(p.seconds_left), "best_rel": num(p.best_rel),
            "data_s": num(p.data_s), "reason": p.reason, "advice": list(p.advice),
            "text": forecast_text(p, live)}


PredictionSource = Callable[[], dict[str, TermPrediction]]
