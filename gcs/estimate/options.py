"""What ``gcs estimate`` was asked for, checked, and completed from the log.

``EstimateOptions`` holds the command's options as given (None: the default);
``check_options`` refuses bad values before any work; ``resolve_settings`` completes
them from the log (frame, sample period) into the ``EstimateSettings`` a run uses,
with notes on what was assumed.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.estimate.recorded import SETTINGS_FILE, Recorded, excitation_restart
from gcs.estimator.actuator import NO_ACTUATOR, Actuator
from gcs.estimator.ftr import (
    BIAS_MODES,
    BOUNDS,
    DEFAULT_WINDOW_S,
    DERIVATIVES,
    FtrConfig,
    forgetting_per_sample,
    sidpac_config,
    window_of,
)
from gcs.estimator.model import AXES, FRAMES, RegressionModel, model_for
from gcs.estimator.rls import RecursiveLeastSquares
from gcs.logs import FlightLog

ESTIMATORS = ("ftr", "rls")
ACTUATOR_MODES = ("identify", "fixed")
"""``identify``: the actuator from the data, configured values a prior; ``fixed``: the
configured (or recorded) values as they are."""
DEFAULT_BINS = "0.1:0.04:1.5"
"""SIDPAC's default estimation bins, Hz (``fmin:step:fmax``)."""
DEFAULT_PUBLISH_RATE_HZ = 50.0
MAX_GAP_S = FtrConfig().max_gap_s  # the slope window restarts across longer gaps
RLS_BOUNDS = "sandwich"  # the RLS's own weighted-least-squares bounds (gcs.estimator.rls)
MAX_BINS = 2000  # beyond this a typo in the step is likelier than intent
RESTART_NOTED_S = 1.0
"""A fit that starts afresh later than this after the first sample is noted."""



def json_float(value: float) -> float | None:
    """A float for strict JSON: infinities and NaN become None (``null``)."""
    value = float(value)
    return value if math.isfinite(value) else None


class EstimateError(ValueError):
    """A user error (bad option, unusable log): one line that says what and how."""


# -- options -----------------------------------------------------------------------------
@dataclass(frozen=True)
class EstimateOptions:
    """What the user asked for, as given; None means "the default" (see ``gcs estimate
    --help``). Checked by ``check_options`` and completed by ``resolve_settings``."""

    log_path: str
    frame: str | None = None
    axes: str | None = None
    drag: bool = True
    estimator: str = "ftr"
    window_s: float | None = None
    """The forgetting's time window, s (``--window``; inf: none)."""
    forgetting: float | None = None
    """The same as a lam per sample period (``--lambda``, the paper's form)."""
    sample_period_s: float | None = None
    bins: str | None = None
    derivative: str | None = None
    bias: str | None = None
    bounds: str | None = None
    sidpac: bool = False
    motor_delay_s: float | None = None
    motor_lag_s: float | None = None
    actuator: str | None = None
    """``ACTUATOR_MODES``; None: fixed for a session of ours (repeat the live numbers),
    else identify."""
    identify: bool = True
    """Identify a log that is not our session flying our multisine from its data (its
    excitation, band, actuator, model); False: estimate with the settings as given."""
    publish_rate_hz: float = DEFAULT_PUBLISH_RATE_HZ
    session_settings: bool = True
    excited: bool = False
    json: bool = False
    csv_path: str | None = None
    threads: int | None = None
    """Threads for a long FTR run (None: one per core; ``ftr_batch``'s segments)."""


def parse_bins(text: str) -> tuple[float, ...]:
    """``"fmin:step:fmax"`` (Hz, both ends included) or ``"f1,f2,..."`` -> bins in Hz."""
    text = text.strip()
    usage = (f"--bins {text!r}: expected fmin:step:fmax or a comma list, in Hz "
             f"(e.g. {DEFAULT_BINS} or 0.2,0.4,0.6)")
    try:
        parts = [float(p) for p in text.split(":" if ":" in text else ",")]
    except ValueError:
        raise EstimateError(usage) from None
    if ":" in text:
        if len(parts) != 3:
            raise EstimateError(usage)
        fmin, step, fmax = parts
        if not all(math.isfinite(p) for p in parts) or step <= 0 or fmax < fmin:
            raise EstimateError(f"--bins {text!r}: need a positive step and fmin <= fmax")
        count = int(math.floor((fmax - fmin) / step + 1e-9)) + 1
        if count > MAX_BINS:
            raise EstimateError(f"--bins {text!r} makes {count} bins (at most {MAX_BINS})")
        # Rounded so that 0.1:0.04:1.5 gives the same bins as default_bins_hz().
        bins = np.round(fmin + step * np.arange(count), 9)
    else:
        bins = np.array(parts)
    if not np.all(np.isfinite(bins)) or np.any(bins <= 0):
        raise EstimateError(f"--bins {text!r}: bins must be positive (0 Hz is the bias term)")
    if np.unique(bins).size != bins.size:
        raise EstimateError(f"--bins {text!r}: bins must be distinct")
    return tuple(float(b) for b in bins)


def parse_axes(text: str) -> tuple[str, ...]:
    """``"roll,pitch"`` -> ("roll", "pitch"), in the order given."""
    axes = tuple(a.strip().lower() for a in text.split(",") if a.strip())
    unknown = [a for a in axes if a not in AXES]
    if not axes or unknown:
        raise EstimateError(
            f"--axes {text!r}: expected a comma list from {','.join(AXES)}"
        )
    if len(set(axes)) != len(axes):
        raise EstimateError(f"--axes {text!r}: each axis at most once")
    return axes


def _check_number(name: str, value: float | None, *, positive: bool) -> None:
    if value is None:
        return
    if not math.isfinite(value) or (value <= 0 if positive else value < 0):
        need = "a positive" if positive else "a non-negative"
        raise EstimateError(f"{name} must be {need} finite number, got {value:g}")


def check_options(options: EstimateOptions) -> None:
    """Refuse bad option values before any work (raises ``EstimateError``)."""
    if options.estimator not in ESTIMATORS:
        raise EstimateError(f"--estimator must be one of {', '.join(ESTIMATORS)}")
    if options.actuator is not None and options.actuator not in ACTUATOR_MODES:
        raise EstimateError(f"--actuator must be one of {', '.join(ACTUATOR_MODES)}")
    if options.frame is not None and options.frame not in FRAMES:
        raise EstimateError(f"--frame must be one of {', '.join(FRAMES)}")
    if options.forgetting is not None and not 0.5 < options.forgetting <= 1.0:
        raise EstimateError(
            f"--lambda must be in (0.5, 1] (forgetting per sample period; 1: none), "
            f"got {options.forgetting:g}"
        )
    if options.window_s is not None and not options.window_s > 0:
        raise EstimateError(f"--window must be a positive number of seconds (inf: no "
                            f"forgetting), got {options.window_s:g}")
    if options.window_s is not None and options.forgetting is not None:
        raise EstimateError("give the forgetting as --window (seconds) or --lambda (per "
                            "sample period), not both")
    _check_number("--sample-period", options.sample_period_s, positive=True)
    _check_number("--publish-rate", options.publish_rate_hz, positive=True)
    _check_number("--motor-delay", options.motor_delay_s, positive=False)
    _check_number("--motor-lag", options.motor_lag_s, positive=False)
    if options.threads is not None and not (isinstance(options.threads, int)
                                            and options.threads >= 1):
        raise EstimateError(f"--threads must be a whole number of at least 1, "
                            f"got {options.threads!r}")
    for name, value, allowed in (
        ("--derivative", options.derivative, DERIVATIVES),
        ("--bias", options.bias, BIAS_MODES),
        ("--bounds", options.bounds, BOUNDS),
    ):
        if value is not None and value not in allowed:
            raise EstimateError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")
    if options.estimator == "rls":
        # Silently ignoring an FTR setting would let a user believe it was applied.
        given = [f"--{n}" for n in ("bins", "bounds") if getattr(options, n) is not None]
        if options.derivative not in (None, "slope6"):
            given.append(f"--derivative {options.derivative}")
        if options.sidpac:
            given.append("--sidpac")
        if given:
            raise EstimateError(
                f"{', '.join(given)}: FTR option(s), not for --estimator rls (RLS uses "
                f"the slope6 derivative and its own bounds)"
            )
        if options.bias == "first_sample":
            raise EstimateError(
                "--bias first_sample applies to --estimator ftr only; RLS offers "
                "window_mean (an estimated bias term) or none"
            )
    if options.bins is not None:
        parse_bins(options.bins)
    if options.axes is not None:
        parse_axes(options.axes)


@dataclass(frozen=True)
class EstimateSettings:
    """Everything an estimation run uses, completed from the options and the log.

    ``frame_from`` / ``sample_period_from`` say where a value came from (``"option"``,
    ``"log"``, ``"default"``), so the report can show what was assumed.
    """

    estimator: str
    model: RegressionModel
    frame_from: str
    window_s: float
    sample_period_s: float
    sample_period_from: str
    publish_rate_hz: float
    actuator: Actuator
    sidpac: bool
    drag: bool
    bias: str
    ftr: FtrConfig | None = None
    rls_options: dict[str, Any] = field(default_factory=dict)
    start_after_t: float | None = None
    """Only samples after this time are used (a session's live estimator started then)."""
    fit_from_t: float | None = None
    """The fit takes samples from this time on (the live fit started afresh then, when
    the excitation started); the check against the excitation takes every sample."""
    excited_asserted: bool = False
    """The user says the log was flown with excitation (no check is made)."""
    threads: int = 1
    """Threads for the FTR run (the numbers do not depend on it)."""
    identify: bool = False
    """The log is not our session flying our multisine: its excitation, band, actuator
    and model are identified from its data (``gcs.estimator.identify``), and the final
    estimate is that identification's fit."""
    actuator_mode: str = "fixed"
    """``ACTUATOR_MODES``: the actuator identified (``actuator`` its prior) or fixed."""
    bins_from: str = "default"
    """Where the FTR's bins came from: ``option``, ``session``, ``default`` or, once the
    data have said, ``identified``."""

    @property
    def frame(self) -> str:
        return self.model.frame

    @property
    def axes(self) -> tuple[str, ...]:
        return tuple(a.axis for a in self.model.axes)

    @property
    def max_condition(self) -> float:
        if self.ftr is not None:
            return self.ftr.max_condition
        return float(self.rls_options.get("max_condition", 1e3))

    @property
    def forgetting(self) -> float:
        """The window as a lam per nominal sample period."""
        return forgetting_per_sample(self.window_s, self.sample_period_s)

    def to_dict(self) -> dict[str, Any]:
        ftr = self.ftr
        return {
            "estimator": self.estimator,
            "frame": self.frame,
            "frame_from": self.frame_from,
            "axes": list(self.axes),
            "drag": self.drag,
            "parameters": list(self.model.parameter_names),
            "window_s": json_float(self.window_s),
            "forgetting": self.forgetting,
            "sample_period_s": self.sample_period_s,
            "sample_period_from": self.sample_period_from,
            "publish_rate_hz": self.publish_rate_hz,
            "bins_hz": list(ftr.frequencies_hz) if ftr else None,
            "bins_from": self.bins_from if ftr else None,
            "derivative": ftr.derivative if ftr else "slope6",
            "bias": self.bias,
            "bounds": ftr.bounds if ftr else RLS_BOUNDS,
            "sidpac": self.sidpac,
            "actuator": self.actuator.to_dict(),
            "actuator_mode": self.actuator_mode,
            "identified": self.identify,
            "max_condition": self.max_condition,
            "samples_after_t": self.start_after_t,
            "fit_from_t": self.fit_from_t,
        }


def _actuator(options: EstimateOptions, live: dict, source: Recorded | None) -> Actuator:
    """The actuator to compensate: each value from its option, else the recorded one
    (a session's ``settings.json``: its ``actuator``, said to be the session's; sessions
    recorded before it had one carry ``input_delay_s`` / ``input_lag_s``; for a tlog
    alone, the station's default, said to be the default), else none."""
    recorded = NO_ACTUATOR
    from_session = source is not None and source.source == SETTINGS_FILE
    if isinstance(live.get("actuator"), dict):
        try:
            recorded = Actuator.from_dict(live["actuator"])
        except ValueError as exc:
            raise EstimateError(f"the session's settings.json: {exc}") from None
        if from_session:
            recorded = recorded.from_source("session")
    elif "input_delay_s" in live or "input_lag_s" in live:
        try:
            recorded = Actuator(float(live.get("input_delay_s", 0.0)),
                                float(live.get("input_lag_s", 0.0)), "session", "session")
        except (TypeError, ValueError) as exc:
            raise EstimateError(f"the session's settings.json: {exc}") from None
    delay, lag = options.motor_delay_s, options.motor_lag_s
    return Actuator(
        recorded.delay_s if delay is None else delay, recorded.lag_s if lag is None else lag,
        recorded.delay_from if delay is None else "configured",
        recorded.lag_from if lag is None else "configured")


def _recorded_window(live: dict) -> float | None:
    """The live estimator's forgetting window from a session's ``settings.json``: its
    ``window_s`` (None in JSON: infinite), or, in sessions recorded before it had one, its
    ``forgetting`` per its ``sample_period_s``."""
    try:
        if "window_s" in live:
            return math.inf if live["window_s"] is None else float(live["window_s"])
        if "forgetting" in live:
            return window_of(float(live["forgetting"]), float(live.get("sample_period_s", 0.01)))
    except (TypeError, ValueError) as exc:
        raise EstimateError(f"the session's settings.json: forgetting: {exc}") from None
    return None


MAX_DEFAULT_THREADS = 8
"""Threads used by default at most (each segment of a split log adds its lead's work)."""


def available_cores() -> int:
    """The cores this process may run on (its affinity where the system says), at most
    ``MAX_DEFAULT_THREADS``."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_DEFAULT_THREADS))


def median_sample_interval(log: FlightLog) -> float:
    """The log's median sample interval, s (dropped packets lengthen it slightly)."""
    if len(log) < 2:
        raise EstimateError(f"{log.source}: {len(log)} usable sample(s); need at least 2")
    return float(np.median(np.diff(log.t)))


def resolve_settings(options: EstimateOptions, log: FlightLog,
                     recorded: Recorded | None = None) -> tuple[EstimateSettings, list[str]]:
    """Complete the options from the log; returns the settings and notes on what was
    assumed. ``recorded``: how the live station estimated (``gcs.estimate.recorded``: a
    session's ``settings.json``, or what the vehicle's parameters give), which fills in
    what the options do not say, so the offline numbers are the live ones. Raises
    ``EstimateError`` for settings the estimators refuse."""
    check_options(options)
    notes: list[str] = []
    live = recorded.estimator if recorded is not None else {}
    repeats_live = (recorded is not None and options.estimator == "ftr"
                    and not options.sidpac)
    if repeats_live:
        notes.append(f"the estimator's settings come from {recorded.source} "
                     f"(options given still win)")
        notes.extend(recorded.notes)
    if options.frame is not None:
        frame, frame_from = options.frame, "option"
        if log.frame is not None and log.frame != options.frame:
            notes.append(f"the log says frame {log.frame}; estimating with --frame "
                         f"{options.frame} as asked")
    elif log.frame is not None:
        frame, frame_from = log.frame, "log"
    elif recorded is not None and recorded.frame in FRAMES:
        frame = recorded.frame
        frame_from = "session" if recorded.source == SETTINGS_FILE else "vehicle"
    else:
        frame, frame_from = "plus", "default"
        notes.append("the log does not say its frame; assuming plus (use --frame)")
    model = model_for(frame, drag=options.drag)
    if options.axes is not None:
        model = model.select(parse_axes(options.axes))

    if options.sample_period_s is not None:
        sample_period, period_from = float(options.sample_period_s), "option"
    elif "sample_period_s" in live:
        sample_period = float(live["sample_period_s"])
        period_from = "session" if recorded.source == SETTINGS_FILE else "vehicle"
    else:
        sample_period, period_from = median_sample_interval(log), "log"
    actuator = _actuator(options, live, recorded)
    if not repeats_live and recorded is not None and (
            options.motor_delay_s is None or options.motor_lag_s is None) and (
            "actuator" in live or "input_delay_s" in live or "input_lag_s" in live):
        how = (f"from {recorded.source}" if recorded.source == SETTINGS_FILE
               else "assumed the station's default (no settings.json beside the log)")
        notes.append(f"the actuator {how}; give --motor-delay and --motor-lag for another")

    # a log that is not our session flying our multisine: identified from its data
    identifying = options.identify and not options.sidpac and not repeats_live
    mode = options.actuator or ("identify" if identifying else "fixed")
    common = dict(
        identify=identifying,
        actuator_mode=mode,
        estimator=options.estimator,
        model=model,
        frame_from=frame_from,
        sample_period_s=sample_period,
        sample_period_from=period_from,
        publish_rate_hz=float(options.publish_rate_hz),
        actuator=actuator,
        sidpac=options.sidpac,
        drag=options.drag,
        excited_asserted=options.excited,
        threads=options.threads or available_cores(),
    )
    asked_window = (options.window_s if options.forgetting is None
                    else window_of(options.forgetting, sample_period))
    if options.estimator == "rls":
        window = DEFAULT_WINDOW_S if asked_window is None else asked_window
        bias = options.bias or "window_mean"
        rls_options = dict(
            window_s=window, sample_period_s=sample_period, bias=bias == "window_mean"
        )
        try:
            RecursiveLeastSquares(model, **rls_options)  # refuse bad settings now
        except ValueError as exc:
            raise EstimateError(f"RLS settings: {exc}") from None
        return EstimateSettings(window_s=window, bias=bias, rls_options=rls_options,
                                **common), notes

    overrides: dict[str, Any] = {} if options.sidpac else {
        k: live[k] for k in ("derivative", "bias", "bounds", "max_condition",
                             "min_samples") if k in live}
    if not options.sidpac:
        recorded_window = _recorded_window(live)
        if recorded_window is not None:
            overrides["window_s"] = recorded_window
    overrides.update(sample_period_s=sample_period, actuator=actuator,
                     max_gap_s=float(live.get("max_gap_s", MAX_GAP_S)))
    # Explicit options win over the SIDPAC preset, so a preset can be varied one knob
    # at a time.
    for key, value in (
        ("window_s", asked_window),
        ("derivative", options.derivative),
        ("bias", options.bias),
        ("bounds", options.bounds),
    ):
        if value is not None:
            overrides[key] = value
    if options.bins is not None:
        bins, bins_from = parse_bins(options.bins), "option"
    elif live.get("frequencies_hz") and not options.sidpac:
        bins, bins_from = tuple(float(f) for f in live["frequencies_hz"]), "session"
    else:
        bins, bins_from = parse_bins(DEFAULT_BINS), "default"
    try:
        if options.sidpac:
            config = sidpac_config(bins, **overrides)
        else:
            overrides.setdefault("window_s", DEFAULT_WINDOW_S)
            config = FtrConfig(frequencies_hz=bins, **overrides)
    except ValueError as exc:
        hint = ""
        if "Nyquist" in str(exc):
            hint = f" (sample period {sample_period:g} s from the {period_from}; see --bins)"
        raise EstimateError(f"FTR settings: {exc}{hint}") from None
    start = fit_from = None
    if repeats_live and options.bins is None:
        start = recorded.samples_after_t
        if start is not None:
            notes.append(f"samples from t = {start:.2f} s on, as the live estimator took "
                         f"them")
        fit_from = excitation_restart(log, start)
        first = float(log.t[0]) if start is None else start
        if fit_from is not None and fit_from - first > RESTART_NOTED_S:
            notes.append(f"the fit from t = {fit_from:.2f} s on, where the excitation "
                         f"started and the live fit started afresh")
    settings = EstimateSettings(window_s=config.window_s, bias=config.bias, ftr=config,
                                start_after_t=start, fit_from_t=fit_from, bins_from=bins_from,
                                **common)
    return settings, notes


