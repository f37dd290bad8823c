"""Time to accuracy: when will each term's 2-sigma bound reach its target?

The FTR bounds (Alabsi & Fields eq. 25, in the corrected form of ``gcs.estimator.ftr``)
factor into a noise level and a design part::

    Cov(gamma) = s^2 * A^-1 M A^-1,      A = Re(X^H X)  (eq. 24's normal matrix)

with s the time-domain equation-error RMS (``AxisEstimate.fit_error``) and M the
noise kernel's image of the spectra. The design information of term k,

    I_k = 1 / [A^-1 M A^-1]_kk = s^2 / sigma_k^2,

depends only on what the excitation has put into the regressors' transforms (eq. 20)
and on the forgetting factor lam, not on the turbulence of the moment.

Growth with forgetting. Under a steady periodic excitation the bins of X grow
coherently, ``|X_n(w)| ~ a (1 - lam^n) / (1 - lam)`` (eq. 20 summed), while the noise
kernel grows incoherently, ``K_n(0) = (1 - lam^2n) / (1 - lam^2)``; their ratio is the
information after n samples,

    J(n) = (1+lam)/(1-lam) * (1 - lam^n)/(1 + lam^n) = N_inf * tanh(n * kappa / 2),
    kappa = -ln(lam),   N_inf = (1 + lam) / (1 - lam)  samples,

which is n while n << 1/(1-lam) and saturates at N_inf ~ 2 / (1 - lam): with
forgetting, information arrives at a rate and leaks at a rate, so it can never exceed
rate / (1 - lam) (up to the factor 1 + lam). In time, with T_s the sample period and
tau = T_s / kappa the forgetting time constant (``FtrConfig.window_s``),
``J(t) = N_inf tanh(t / (2 tau))`` for the data since the fit started.

So ``I_k(t) = rho_k * J(t)``: rho_k, the information one sample brings to term k, is
what the excitation (its amplitude A: rho ~ A^2) and the loop deliver, and with the
noise level steady the bound follows the law

    2 sigma_k(t) / |gamma_k| = (2 sigma_k(t0) / |gamma_k|) * sqrt(J(t0) / J(t)):

the forecast takes the bound as it is now (t0) along it. The target q (2 sigma as a
fraction of |gamma_k|) needs ``J* = J(t0) (2 sigma_k(t0) / (q |gamma_k|))^2``, reached at
``t* = 2 tau atanh(J* / N_inf)``; the best this window can give is the bound at the
ceiling, ``2 sigma_k(t0) / |gamma_k| * sqrt(J(t0) / N_inf)``. (Estimating rho and the
noise level apart, rho as the mean of ``I_k / J`` over the last second and s^2 as the
mean since the start, forecast worse in simulated flight: median 0.79 of the actual
time and 22 % within ±20 % over 20 seeds, against 0.92 and 34 % from the bound now;
the bound's recent past smoothed in made it worse too: it drifts, and now is the best
guess of it.) A target below the best by more than ``OUT_OF_REACH`` cannot be reached
with this lam and this amplitude; one that needs more than ``REACHABLE`` of the
ceiling is ``marginal``; for both the predictor says what would reach it: a longer
window (lam with ``N_inf' = J* / ADVICE_FILL``) or a larger amplitude (``A' = A sqrt(J*
/ (ADVICE_FILL N_inf))``, judged against the amplitude the attitude limit allows).

The range. The bound does not follow the law exactly: the corrected bounds carry the
equation error's spectrum of the moment, so y = ln(2 sigma_k / |gamma_k|) + ln(J) / 2,
constant under the law, wanders (in simulated flight its standard deviation is 0.1-0.3
over a flight, from seed to seed). Since the time to a target grows as the square of
the bound, a 20 % wander of the bound is some 40 % in time, and the first instant the
bound holds under the target is set by the turbulence of that moment: no forecast of
the mean bound is good to 20 % in time (bench/card_prediction.py). So each forecast
comes with the range of times ``RANGE_Z`` standard deviations of y either side give,
the deviation measured on this fit's own bounds since ``min_data_s / 2`` (at least
``MIN_SCATTER``), with the open end said as such when the far side is beyond the
window's ceiling.

Honesty: a prediction (and a ``reached``) is only made from ``min_data_s`` of excited
data with a trusted fit (the first fits' bounds stand on too few samples to mean
much); before that, and for a term whose axis is not usable, it says so and predicts
nothing. A prediction is a forecast: the converge criterion is the bound itself.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from gcs.estimator.ftr import window_of

REACHABLE = 0.9
"""A target needing more than this fraction of the ceiling N_inf is called out of
reach: the last tenth of the approach to the ceiling takes ever longer
(atanh(0.9) = 1.47, i.e. 2.9 tau)."""
OUT_OF_REACH = 1.25
"""A target is called out of reach only when the best bound this window can give is
above it by more than this factor; between, the forecast is ``marginal`` (the ceiling
is near the target: whether it is reached depends on the noise to come)."""
ADVICE_FILL = 0.75
"""Advice sizes the window or the amplitude so the target needs this fraction of
the new ceiling (reached in about 2 tau)."""
NO_FORGETTING = 0.99999
"""Advice beyond this lam says: no forgetting."""
RANGE_Z = 1.28
"""The forecast's range: this many standard deviations of the bound's wander either
side (the central 80 % of a normal spread)."""
MIN_SCATTER = 0.15
"""The least standard deviation of ln(2 sigma) assumed for the range: a few seconds of
bounds that happen to lie on the law say little about the wander to come (over whole
simulated flights it was 0.1-0.3)."""
SCATTER_WINDOW_S = 20.0
"""The bound's wander is measured over at most this much of the fit's recent history."""


def saturation_samples(forgetting: float) -> float:
    """N_inf = (1 + lam) / (1 - lam): the information ceiling, in samples (inf at lam = 1)."""
    if forgetting >= 1.0:
        return math.inf
    return (1.0 + forgetting) / (1.0 - forgetting)


def information_samples(elapsed_s: np.ndarray | float, forgetting: float,
                        sample_period_s: float) -> np.ndarray:
    """J(t) = N_inf tanh(t / (2 tau)), in samples (t / T_s at lam = 1), for ``elapsed_s``
    of data since the fit started (negative: none)."""
    t = np.maximum(np.asarray(elapsed_s, dtype=float), 0.0)
    if forgetting >= 1.0:
        return t / sample_period_s
    tau = window_of(forgetting, sample_period_s)
    return saturation_samples(forgetting) * np.tanh(t / (2.0 * tau))


def elapsed_for_information(samples: float, forgetting: float,
                            sample_period_s: float) -> float:
    """The inverse of ``information_samples``: the data time that holds ``samples`` of
    information (inf when at or beyond the ceiling)."""
    if samples <= 0:
        return 0.0
    if forgetting >= 1.0:
        return samples * sample_period_s
    ceiling = saturation_samples(forgetting)
    if samples >= ceiling:
        return math.inf
    return 2.0 * window_of(forgetting, sample_period_s) * math.atanh(samples / ceiling)


def forgetting_for_ceiling(samples: float) -> float:
    """The lam whose ceiling N_inf is ``samples``: (N - 1) / (N + 1)."""
    return (samples - 1.0) / (samples + 1.0)


@dataclass(frozen=True)
class TermPrediction:
    """The forecast for one term.

    term, axis: the model's term and its axis. state: ``reached`` (2 sigma at or below
    the target now), ``predicted`` (``seconds_left`` until it is), ``marginal`` (the
    target is near the best this window gives: ``reason``), ``unreachable`` (not with
    this lam and amplitude: ``reason`` and ``advice`` say what would), or
    ``waiting`` (no forecast yet: ``reason`` says why). two_sigma_rel, target_rel:
    2 sigma / |value| now and its target. best_rel: the best this window and amplitude
    can give (the ceiling's bound), None before a forecast. data_s: seconds of
    excited data behind the fit.
    """

    term: str
    axis: str
    state: str
    two_sigma_rel: float | None
    target_rel: float
    seconds_left: float | None = None
    best_rel: float | None = None
    reason: str = ""
    advice: tuple[str, ...] = ()
    data_s: float = 0.0
    seconds_range: tuple[float, float] | None = None

    def describe(self) -> str:
        """``Cp: 2σ 4.1 % → 3 % in ~6 s`` (or why not)."""
        now = "?" if self.two_sigma_rel is None else f"{100 * self.two_sigma_rel:.1f} %"
        target = f"{100 * self.target_rel:g} %"
        head = f"{self.term}: 2σ {now} → {target}"
        if self.state == "reached":
            return f"{self.term}: 2σ {now} ≤ {target} (reached)"
        if self.state == "predicted":
            return f"{head} in ~{_seconds(self.seconds_left)}{self._range_text()}"
        if self.state == "unreachable":
            return f"{head}: cannot be reached ({self.reason})"
        if self.state == "marginal":
            return f"{head}: marginal ({self.reason})"
        return f"{head}: {self.reason}"


    def _range_text(self) -> str:
        if self.seconds_range is None:
            return ""
        low, high = self.seconds_range
        if not math.isfinite(high):
            return f" ({_seconds(low)} or more: the window may not get there)"
        first, last = _seconds(low).removesuffix(" (now)"), _seconds(high)
        unit = last.rsplit(" ", 1)[-1]
        return f" ({first.removesuffix(' ' + unit)}–{last})"


def _seconds(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "?"
    if s < 0.5:
        return "0 s (now)"
    if s >= 7200:
        return f"{s / 3600:.0f} h"
    if s >= 300:
        return f"{s / 60:.0f} min"
    return f"{s:.0f} s" if s >= 1.5 else f"{s:.1f} s"


@dataclass
class _TermState:
    wander: deque  # (t, ln(2 sigma / |value|) + ln(J) / 2) over the scatter window
    two_sigma_rel: float | None = None  # the bound now, as a fraction of the value
    info_j: float = 0.0  # J when it was published


class AccuracyPredictor:
    """Forecasts per term (module docstring), fed the estimates as they are published.

    terms: ``{term: (axis, target_rel)}``, the target as 2 sigma / |value| (0.03: 3 %).
    forgetting, sample_period_s: the estimator's lam and T_s. amplitude_us: the
    excitation amplitude now (for the advice); max_amplitude_us: the largest the
    attitude limit (and the vehicle's range) allows, None if not known.

    ``start(t, axes=None)``: the fit of those axes (None: all) starts afresh (the
    excitation started; a change restarted an axis); ``stop()``: no excitation.
    ``update(t, axis, values, sigmas, fit_error, usable)``: one axis's
    published estimate (names as in ``terms``; ``values``/``sigmas`` map term to
    number; a fit without a positive, finite ``fit_error`` has no bound to go by).
    ``predictions(t)``: the forecasts now. Memory is bounded (``SCATTER_WINDOW_S`` of
    history per term); nothing raises on bad numbers (they are skipped).
    """

    def __init__(self, terms: dict[str, tuple[str, float]], forgetting: float,
                 sample_period_s: float, *, amplitude_us: float | None = None,
                 max_amplitude_us: float | None = None, min_data_s: float = 3.0) -> None:
        if not terms:
            raise ValueError("name at least one term")
        for term, (_axis, target) in terms.items():
            if not (math.isfinite(target) and 0 < target < 1):
                raise ValueError(f"{term}: target must be a fraction in (0, 1), got {target}")
        if not 0.5 < forgetting <= 1.0:
            raise ValueError(f"forgetting factor must be in (0.5, 1], got {forgetting}")
        if not sample_period_s > 0 or not min_data_s >= 0:
            raise ValueError("sample_period_s must be positive and min_data_s >= 0")
        self.terms = dict(terms)
        self.forgetting = float(forgetting)
        self.sample_period_s = float(sample_period_s)
        self.amplitude_us = amplitude_us
        self.max_amplitude_us = max_amplitude_us
        self.min_data_s = float(min_data_s)
        self._axes = tuple(dict.fromkeys(axis for axis, _target in self.terms.values()))
        self._starts: dict[str, float] = {}
        self._usable: dict[str, bool] = {}
        self._state = {term: _TermState(deque()) for term in self.terms}
        self._last_t: float | None = None

    # -- data in --------------------------------------------------------------------
    def start(self, t: float, axes: tuple[str, ...] | None = None) -> None:
        """The fit of ``axes`` (None: every axis) starts afresh at ``t`` (the excitation
        started; a change restarted that axis): forget what was gathered before."""
        for axis in self._axes if axes is None else axes:
            self._starts[axis] = float(t)
            self._usable.pop(axis, None)
        for term, (axis, _target) in self.terms.items():
            if axes is None or axis in axes:
                self._state[term] = _TermState(deque())

    def stop(self) -> None:
        """No fit to forecast (the excitation is off)."""
        self.start(0.0)
        self._starts.clear()

    def started(self, axis: str) -> float | None:
        """When ``axis``'s fit started (None: no excitation)."""
        return self._starts.get(axis)

    def update(self, t: float, axis: str, values: dict[str, float],
               sigmas: dict[str, float], fit_error: float, usable: bool) -> None:
        self._last_t = float(t)
        self._usable[axis] = bool(usable)
        start = self._starts.get(axis)
        if start is None or not usable or not (math.isfinite(fit_error) and fit_error > 0):
            for term, (term_axis, _target) in self.terms.items():
                if term_axis == axis:
                    self._state[term].two_sigma_rel = None  # no bound to go by now
            return
        elapsed = t - start
        info_j = float(information_samples(elapsed, self.forgetting, self.sample_period_s))
        if not info_j > 0:
            return
        for term, (term_axis, _target) in self.terms.items():
            if term_axis != axis or term not in values or term not in sigmas:
                continue
            value, sigma = float(values[term]), float(sigmas[term])
            state = self._state[term]
            if not (math.isfinite(value) and value != 0 and math.isfinite(sigma)
                    and sigma > 0):
                state.two_sigma_rel = None
                continue
            state.two_sigma_rel = 2.0 * sigma / abs(value)
            state.info_j = info_j
            if elapsed >= self.min_data_s / 2:  # the first fits' bounds: see the range
                state.wander.append((float(t), math.log(state.two_sigma_rel)
                                     + 0.5 * math.log(info_j)))
                while state.wander and state.wander[0][0] < t - SCATTER_WINDOW_S:
                    state.wander.popleft()

    # -- forecasts ------------------------------------------------------------------
    def predictions(self, t: float | None = None) -> dict[str, TermPrediction]:
        t = self._last_t if t is None else float(t)
        return {term: self._predict(term, t) for term in self.terms}

    def _predict(self, term: str, t: float | None) -> TermPrediction:
        axis, target = self.terms[term]
        state = self._state[term]
        start = self._starts.get(axis)
        data_s = 0.0 if start is None or t is None else max(0.0, t - start)
        base = dict(term=term, axis=axis, two_sigma_rel=state.two_sigma_rel,
                    target_rel=target, data_s=data_s)
        if start is None:
            return TermPrediction(state="waiting", reason="no excitation: no forecast", **base)
        if not self._usable.get(axis, False):
            return TermPrediction(state="waiting",
                                  reason=f"{axis} has no usable fit yet", **base)
        if data_s < self.min_data_s or state.two_sigma_rel is None:
            return TermPrediction(state="waiting", reason=(
                f"forecast after {self.min_data_s:g} s of excited data "
                f"({data_s:.1f} s so far)"), **base)
        if state.two_sigma_rel is not None and state.two_sigma_rel <= target:
            return TermPrediction(state="reached", seconds_left=0.0, **base)
        # J* = J(t0) (2 sigma(t0) / (q |gamma|))^2: the information the target needs
        now = state.two_sigma_rel
        needed = state.info_j * (now / target) ** 2
        ceiling = saturation_samples(self.forgetting)
        best = now * math.sqrt(state.info_j / ceiling)
        # the bound's wander (module doc): J* scales as exp(2 y), the best bound as exp(y)
        wander = [y for _t, y in state.wander]
        scatter = max(float(np.std(wander)) if len(wander) > 2 else 0.0, MIN_SCATTER)
        if best * math.exp(-RANGE_Z * scatter) > OUT_OF_REACH * target:
            # out of reach even at the lucky end of the wander
            reason, advice = self._out_of_reach(needed, best, target)
            return TermPrediction(state="unreachable", best_rel=best, reason=reason,
                                  advice=advice, **base)
        if needed > REACHABLE * ceiling:
            _reason, advice = self._out_of_reach(needed, best, target)
            return TermPrediction(state="marginal", best_rel=best, advice=advice, reason=(
                f"the best 2σ this window gives is ~{100 * best:.2g} %: reached only if "
                "the noise allows"), **base)
        at = elapsed_for_information(needed, self.forgetting, self.sample_period_s)
        spread = math.exp(2.0 * RANGE_Z * scatter)
        low, high = (max(0.0, elapsed_for_information(j, self.forgetting,
                                                      self.sample_period_s) - data_s)
                     for j in (needed / spread, needed * spread))
        return TermPrediction(state="predicted", seconds_left=max(0.0, at - data_s),
                              best_rel=best, seconds_range=(low, high), **base)

    def _out_of_reach(self, needed: float, best: float,
                      target: float) -> tuple[str, tuple[str, ...]]:
        lam = self.forgetting
        tau = window_of(lam, self.sample_period_s)
        reason = (f"with λ = {lam:g} (a {tau:.1f} s window) and this excitation the "
                  f"best 2σ is ~{100 * best:.2g} %")
        advice = []
        new_ceiling = needed / ADVICE_FILL
        new_lam = forgetting_for_ceiling(new_ceiling)
        if new_lam > NO_FORGETTING:
            took = elapsed_for_information(needed, 1.0, self.sample_period_s)
            advice.append(f"no forgetting (λ = 1) reaches it in ~{_seconds(took)}")
        else:
            took = elapsed_for_information(needed, new_lam, self.sample_period_s)
            new_tau = window_of(new_lam, self.sample_period_s)
            advice.append(f"a longer window: λ ≥ {new_lam:.6g} (τ {new_tau:.0f} s) reaches "
                          f"it in ~{_seconds(took)}")
        if self.amplitude_us is not None and self.amplitude_us > 0:
            # rho ~ A^2: A' = A sqrt(J* / (fill * N_inf))
            amp = self.amplitude_us * math.sqrt(needed / (ADVICE_FILL * saturation_samples(
                lam)))
            limit = self.max_amplitude_us
            if limit is not None and amp > limit:
                advice.append(f"a larger amplitude would need ~{amp:.0f} us, beyond the "
                              f"{limit:.0f} us the attitude limit allows")
            else:
                advice.append(f"a larger amplitude: ~{amp:.0f} us (now "
                              f"{self.amplitude_us:.0f} us)")
        return reason, tuple(advice)
