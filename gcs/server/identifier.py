"""The live identification of a vehicle from its recent telemetry.

The station keeps the last ``BUFFER_S`` of samples (a ring of arrays, so keeping them
costs the receive thread one row copy a sample) and every ``PERIOD_S`` of the vehicle's
time (so that a replay at any pace is identified as the flight was; polled every
``POLL_S``), once it has ``MIN_S`` of them, runs the identification of
``gcs.estimator.identify`` on them in the station's worker process
(``gcs.server.worker``): the excitation found in the data, each axis's band, the
actuator with its uncertainty, each axis's fit, what it leaves undetermined and how
well it explains data it did not see. The session takes the
answer (``on_result``) to compensate the identified actuator in its live estimator,
to place its bins, and to judge a vehicle that flies no multisine of ours by what its
data hold.

``identify_buffer`` is what the worker runs: the same front end and identification as
``gcs estimate`` (``gcs.estimate``), so the live station and the post-flight estimate
find the same actuator on the same data.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.estimator.actuator import NO_ACTUATOR, Actuator
from gcs.estimator.identify import Identification, band_bins, identify

BUFFER_S = 120.0
"""Seconds of samples the identification sees (a pilot's sweeps of every axis)."""
PERIOD_S = 5.0
"""Seconds of the vehicle's time between identifications."""
POLL_S = 0.5
"""Wall seconds between looks at how far the vehicle's time has come."""
MIN_S = 15.0
"""Samples needed before the first identification."""
MAX_RATE_HZ = 1000.0
MAX_GAP_S = 0.1


def identify_buffer(t: np.ndarray, signals: np.ndarray, frame: str,
                    prior: dict | None = None, fixed: dict | None = None) -> Identification:
    """The identification of raw samples (t, signals (N, 7)) of a ``frame`` vehicle;
    ``prior`` / ``fixed``: an actuator record (``Actuator.to_dict``) to take as a prior
    or to use as it is. Raises ValueError for a record it cannot use."""
    from gcs.controller.frames import geometry
    from gcs.estimator.model import model_for
    from gcs.estimator.preprocess import preprocess_record

    if t.size < 2:
        raise ValueError("too few samples to identify")
    tau, xs, accel, _, _, _ = preprocess_record(t, signals, NO_ACTUATOR, MAX_GAP_S)
    if tau.size < 2:
        raise ValueError("too few usable samples to identify")
    period = float(np.median(np.diff(tau)))
    return identify(tau, xs, accel, period, model_for(frame),
                    geometry(frame).torque_directions(),
                    prior=Actuator.from_dict(prior) if prior else None,
                    fixed=Actuator.from_dict(fixed) if fixed else None)


class SampleRing:
    """The last ``seconds`` of samples at up to ``MAX_RATE_HZ`` (thread-safe)."""

    def __init__(self, seconds: float = BUFFER_S, max_rate_hz: float = MAX_RATE_HZ) -> None:
        self.seconds = float(seconds)
        capacity = int(seconds * max_rate_hz * 1.1) + 16
        self._t = np.zeros(capacity)
        self._signals = np.zeros((capacity, 7))
        self._next = 0
        self._count = 0
        self._lock = threading.Lock()

    def add(self, t: float, signals) -> None:
        with self._lock:
            i = self._next
            self._t[i] = t
            self._signals[i] = signals
            self._next = (i + 1) % self._t.size
            self._count = min(self._count + 1, self._t.size)

    def clear(self) -> None:
        with self._lock:
            self._next = self._count = 0

    def latest(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the samples of the last ``seconds``, oldest first."""
        with self._lock:
            n, cap, end = self._count, self._t.size, self._next
            order = (np.arange(end - n, end) % cap) if n else np.zeros(0, dtype=int)
            t, signals = self._t[order], self._signals[order]
        if t.size:
            keep = t >= t[-1] - self.seconds
            t, signals = t[keep], signals[keep]
        return t, signals

    @property
    def newest_t(self) -> float | None:
        """The newest sample's time (None: none)."""
        with self._lock:
            return float(self._t[(self._next - 1) % self._t.size]) if self._count else None

    @property
    def span_s(self) -> float:
        with self._lock:
            if self._count < 2:
                return 0.0
            last = self._t[(self._next - 1) % self._t.size]
            first = self._t[(self._next - self._count) % self._t.size]
            return float(last - first)


class LiveIdentifier:
    """The periodic identification (module docstring). ``add`` per sample (the
    receive thread); ``start`` / ``stop`` the thread that runs the jobs; ``latest``
    the last answer (None yet); ``on_result(identification)`` on every answer, on the
    identifier's thread."""

    def __init__(self, frame: str, worker: Any, on_result: Callable[[Identification], None],
                 prior: Actuator | None = None, fixed: Actuator | None = None,
                 period_s: float = PERIOD_S, min_s: float = MIN_S) -> None:
        self.frame = frame
        self.ring = SampleRing()
        self._worker = worker
        self._on_result = on_result
        self._prior, self._fixed = prior, fixed
        self.period_s, self.min_s = float(period_s), float(min_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.latest: Identification | None = None
        self._last_run_t: float | None = None
        """The newest sample's time at the last identification (None: none since a
        restart)."""
        self.runs = 0
        self.failures = 0
        self.last_problem: str | None = None

    def add(self, t: float, signals) -> None:
        self.ring.add(t, signals)

    def set_actuator(self, prior: Actuator | None, fixed: Actuator | None = None) -> None:
        """What the identification takes as its prior (the vehicle's configured or default
        actuator, once the vehicle is known) or uses as it is."""
        self._prior, self._fixed = prior, fixed

    def restart(self, frame: str | None = None) -> None:
        """Forget the samples and the answer (a new vehicle, a reboot, another frame)."""
        if frame is not None:
            self.frame = frame
        self.ring.clear()
        self.latest = None
        self._last_run_t = None

    def start(self) -> LiveIdentifier:
        self._thread = threading.Thread(target=self._loop, daemon=True,
                                        name="session-identifier")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def run_once(self) -> Identification | None:
        """One identification of what the ring holds now (None: too little, or the
        worker could not answer)."""
        if self.ring.span_s < self.min_s:
            return None
        t, signals = self.ring.latest()
        payload = {"t": t, "signals": signals, "frame": self.frame,
                   "prior": self._prior.to_dict() if self._prior else None,
                   "fixed": self._fixed.to_dict() if self._fixed else None}
        try:
            result = self._worker.call("identify", payload, self._stop.is_set, 60.0)
        except ValueError as exc:
            self.failures += 1
            self.last_problem = str(exc)
            return None
        if result is None:
            return None
        self.runs += 1
        self.latest = result
        self.last_problem = None
        self._on_result(result)
        return result

    def due(self) -> bool:
        """``period_s`` of the vehicle's time have come since the last identification
        (or its time went back: a new boot's samples)."""
        newest = self.ring.newest_t
        if newest is None:
            return False
        last = self._last_run_t
        return last is None or newest < last or newest - last >= self.period_s

    def _loop(self) -> None:
        while not self._stop.wait(POLL_S):
            if not self.due():
                continue
            self._last_run_t = self.ring.newest_t
            try:
                self.run_once()
            except Exception as exc:  # noqa: BLE001 - the station carries on, and says so
                self.failures += 1
                self.last_problem = f"identification failed: {exc}"


# -- what the session does with an identification -----------------------------------------
ACTUATOR_CHANGE_S = 0.003
"""A newly identified lag or delay this far (and beyond 2 sigma) from the one the live
estimator compensates rebuilds it."""
BAND_CHANGE = 0.25
"""A band whose ends moved by this fraction of its width rebuilds the live estimator."""


def _moved(old: float, new: float, sd: float | None) -> bool:
    return abs(new - old) > max(ACTUATOR_CHANGE_S, 2.0 * (sd or 0.0))


def rebuilt_config(config: Any, ident: Identification, own_bins: bool) -> tuple[Any, str]:
    """The live estimator's settings the identification asks for, and why (None, "" when
    they stand): its identified actuator (when the data determined it) and, for a vehicle
    that flies no multisine of ours (``own_bins``: the bins are its harmonics otherwise),
    the identified band as equally spaced bins (``gcs.estimator.identify.band_bins``)."""
    import dataclasses

    changes, why = {}, []
    fit = ident.actuator_fit
    actuator = ident.actuator
    if fit is not None and fit.determined and actuator == fit.actuator:
        old = config.actuator
        if (_moved(old.lag_s, actuator.lag_s, actuator.lag_sd_s)
                or _moved(old.delay_s, actuator.delay_s, actuator.delay_sd_s)
                or old.lag_from != "identified"):
            changes["actuator"] = actuator
            why.append(f"actuator identified: {actuator.describe()}")
    if not own_bins and ident.bins_hz:
        bins = band_bins(ident.bins_hz)
        lo, hi = min(config.frequencies_hz), max(config.frequencies_hz)
        width = max(hi - lo, 1e-9)
        if (abs(bins[0] - lo) > BAND_CHANGE * width or abs(bins[-1] - hi) > BAND_CHANGE * width
                ) and max(bins) < 0.5 / config.sample_period_s:
            changes["frequencies_hz"] = bins
            why.append(f"band identified: {bins[0]:g}-{bins[-1]:g} Hz ({len(bins)} bins)")
    if not changes:
        return None, ""
    return dataclasses.replace(config, **changes), "; ".join(why)


def actuator_known(actuator: Actuator | None) -> bool:
    """The live estimator's actuator is one somebody gave or the data determined (not a
    default assumed for every vehicle)."""
    return actuator is not None and actuator.lag_from != "default" \
        and actuator.delay_from != "default"


def _with_actuator_uncertainty(est: Any, report: Any, compensated: Actuator) -> Any:
    """The live estimate with the identified actuator's uncertainty added to its bounds
    (the identification's fit's carried part, term by term): the live fit compensates
    that actuator as if it were exact. A given actuator adds nothing (its uncertainty is
    whoever gave it's)."""
    import dataclasses

    fit = report.fit
    if (compensated.lag_from != "identified" or fit is None or fit.carried is None):
        return est
    carried = dict(zip(fit.parameters, np.diag(fit.carried), strict=True))
    sigmas = np.array([math.sqrt(s * s + max(carried.get(n, 0.0), 0.0))
                       for n, s in zip(est.parameters, est.sigmas, strict=True)])
    return dataclasses.replace(est, sigmas=sigmas)


def judged(estimates: list, ident: Identification | None, now_t: float | None,
           window_s: float, compensated: Actuator | None = None) -> list:
    """The live estimates of a vehicle that flies no multisine of ours, judged by what its
    data hold (the identification) instead of by a multisine it does not fly: a fit the
    live estimator trusts is usable when the identification found the axis excited and
    explained, its window still holds that input (its last stretch ended within the
    window) and the actuator it compensates (``compensated``) is known: given, or
    determined by the data; otherwise the identification's reason, the input's end or
    the unknown actuator says why not."""
    import dataclasses

    if ident is None or now_t is None:
        return estimates
    known = actuator_known(compensated)
    out = []
    for est in estimates:
        report = ident.axes.get(est.axis)
        check = est.excitation
        fit_ok = est.status == "not_excited" and check is not None and \
            check.excited_fraction == 0.0  # the fit was ok; only the multisine is missing
        if report is None or not (fit_ok or est.ok):
            out.append(est)
            continue
        status, _ = report.judge()
        stretches = report.excitation.stretches
        ended = now_t - stretches[-1][1] if stretches else None
        if status == "ok" and ended is not None and ended <= window_s:
            if known:
                out.append(dataclasses.replace(_with_actuator_uncertainty(
                    est, report, compensated), status="ok", identification=report))
            else:
                out.append(dataclasses.replace(est, status="actuator_unknown",
                                               identification=report))
        elif status == "ok":
            out.append(dataclasses.replace(est, status="not_excited"))  # "no excitation now"
        else:
            out.append(dataclasses.replace(est, status=status, identification=report))
    return out


def identification_summary(ident: Identification) -> dict:
    """The identification in a few JSON-able facts (the recording's event, REST's
    ``identification``): the actuator and, per axis, its verdict, stretches, band, the
    held-out share explained, what it left undetermined or assumed, and its terms."""
    axes = {}
    for axis, report in ident.axes.items():
        status, reason = report.judge()
        ex = report.excitation
        fit = report.fit
        quality = report.quality
        axes[axis] = {
            "status": status, "reason": reason or None,
            "stretches_s": [[round(a, 2), round(b, 2)] for a, b in ex.stretches],
            "band_hz": list(ex.band_range_hz) if ex.band_range_hz else None,
            "explained_held_out": (round(quality.explained, 4) if quality is not None
                                   and quality.explained is not None else None),
            "notes": list(report.notes()),
            "parameters": ({n: [float(v), float(sd) if np.isfinite(sd) else None]
                            for n, v, sd in zip(fit.parameters, fit.values, fit.sigmas,
                                                strict=True)} if fit is not None else {}),
        }
    actuator = ident.actuator
    return {"actuator": actuator.to_dict() if actuator is not None else None,
            "actuator_identified": ident.actuator_fit is not None
            and ident.actuator_fit.determined and actuator == ident.actuator_fit.actuator,
            "t": round(ident.t, 3), "axes": axes, "notes": list(ident.notes)}
