"""The paper's three flights (section III-IV), headless, in simulated time.

- ``normal``: estimation from take-off with the benchmark model programmed; the
  estimates are not used by the NDI (paper Figs. 2-4).
- ``failure``: estimation running 10 s before a 30 % output cut on one motor (a roll
  motor by default, a pitch motor with ``motor=1``); estimates stream into the NDI
  from the failure on (Figs. 5-7).
- ``learning``: the NDI starts with every B term at half; estimation starts after a
  stabilized hover and drives the NDI one second later (Figs. 8-9).

Each run returns its metrics (against the simulated vehicle's truth, which after a
fault is the cut model) and the record needed for the paper-style figures.
``monte_carlo`` repeats a scenario over seeds and reports the spread.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import butter, sosfiltfilt

from gcs.contract import parameters as P
from gcs.contract.commands import FAILURE_TYPE_OK, FAILURE_TYPE_WRONG, FAILURE_UNIT_SYSTEM_MOTOR
from gcs.estimator.model import AXES, PAPER_TRUTH, ModelParams, RegressionModel
from gcs.sim.firmware import FirmwareConfig, SerialLinkConfig
from gcs.sim.vehicle import SimulatedVehicle, TickRecord

SCENARIOS = ("normal", "failure", "learning", "recovery")
PAPER = {
    "roll_std_deg_excited": 7.08,
    "roll_std_deg_unexcited": 3.25,
    "yaw_std_deg_excited": 2.3,
    "yaw_std_deg_unexcited": 3.90,
    "failure_convergence_s": 1.5,  # includes a 1 s serial-buffer delay
    "nominal_undershoot": 0.10,
    "learning_convergence_s": 3.0,
    "learning_oscillation_reduction": 3.0,
}
LIFTOFF_ALTITUDE_M = 0.05
OSCILLATION_BAND_HZ = (2.0, 10.0)  # above the excitation's 0.1-1.5 Hz
CONVERGENCE_BAND = 0.10  # "90 % convergence": within 10 % of the truth (for 1 s)


@dataclass
class FlightRecord:
    """What a scenario keeps: per tick and per published estimate."""

    model: RegressionModel
    t: list[float] = field(default_factory=list)
    rates: list[np.ndarray] = field(default_factory=list)  # true body rates
    gyro: list[np.ndarray] = field(default_factory=list)  # as telemetry reports them
    attitude: list[np.ndarray] = field(default_factory=list)
    motors: list[np.ndarray] = field(default_factory=list)
    est_t: list[float] = field(default_factory=list)
    est_values: list[np.ndarray] = field(default_factory=list)  # model order; NaN: untrusted
    est_sigmas: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)  # true parameters at est_t
    ndi_values: list[np.ndarray] = field(default_factory=list)  # what the NDI flies
    marks: dict[str, float] = field(default_factory=dict)  # named instants
    event_t: list[float] = field(default_factory=list)  # when each change event was known

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            name: np.array(getattr(self, name))
            for name in ("t", "rates", "gyro", "attitude", "motors", "est_t", "est_values",
                         "est_sigmas", "truth", "ndi_values")
        }

    def flight_log(self, source: str):
        """The flight as the vehicle reported it, a ``gcs.logs.FlightLog`` (gyro and
        the nominal motor commands, each tick, on the vehicle's clock)."""
        from gcs.logs import FlightLog

        a = self.arrays()
        return FlightLog(a["t"], np.column_stack([a["gyro"], a["motors"]]),
                         frame=self.model.frame, source=source)


@dataclass(frozen=True)
class ScenarioResult:
    name: str
    seed: int
    metrics: dict
    record: FlightRecord
    events: tuple[str, ...]


FITTED = ("ok", "feedback_dominated", "restarting")
"""Statuses with a fit behind them (the values are the estimator's, not held)."""


class _Flight:
    """A vehicle flown tick by tick, recording as it goes (the scenarios' own vehicle
    from ``seed``, or ``vehicle`` as given); ``on_tick`` sees each tick as well (a log
    recorder, say)."""

    def __init__(self, seed: int, initial_model: ModelParams | None = None,
                 params: dict[str, float] | None = None,
                 firmware: FirmwareConfig | None = None,
                 vehicle: SimulatedVehicle | None = None,
                 on_tick: Callable[[TickRecord], None] | None = None) -> None:
        if vehicle is None:
            overrides = {P.EXC_ENABLE: 0.0, P.SYS_FAILURE_EN: 1.0, **(params or {})}
            vehicle = SimulatedVehicle(
                seed=seed, initial_model=initial_model, param_overrides=overrides,
                firmware_config=firmware,
            )
        self.vehicle = vehicle
        self.firmware = self.vehicle.firmware
        self.model = self.firmware.model
        self.record = FlightRecord(self.model)
        self._publish_seen: int | None = None
        self._on_tick = on_tick

    def set(self, name: str, value: float) -> None:
        result = self.firmware.params.set(name, value)
        if not result.accepted:
            raise ValueError(result.message)

    def fly(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.vehicle.dt))):
            self.tick()

    def fly_until_liftoff(self, timeout_s: float = 10.0) -> float:
        for _ in range(int(round(timeout_s / self.vehicle.dt))):
            self.tick()
            if self.vehicle.plant.state.position_ned_m[2] < -LIFTOFF_ALTITUDE_M:
                return self.vehicle.t
        raise RuntimeError("the vehicle did not lift off")

    def tick(self) -> None:
        rec = self.vehicle.step()
        if self._on_tick is not None:
            self._on_tick(rec)
        r = self.record
        r.t.append(rec.imu.t_s)
        r.rates.append(rec.true_rates)
        r.gyro.append(rec.imu.gyro_rad_s)
        r.attitude.append(rec.out.attitude_rad)
        r.motors.append(rec.out.motor_us)
        while len(r.event_t) < len(self.firmware.events):
            r.event_t.append(rec.imu.t_s)  # when each change event became known
        estimates = self.firmware.estimates
        if estimates and id(estimates) != self._publish_seen:
            self._publish_seen = id(estimates)
            values = {}
            sigmas = {}
            for e in estimates:
                # an axis without a fit reports held values (the prior, at first): not an
                # estimate, so it is recorded as missing. The paper's figures measure the
                # estimator, so a fit the excitation check calls feedback-dominated (an
                # over-gained NDI's ringing) is recorded; the verdict is measured apart.
                fitted = e.status in FITTED
                values.update(e.named() if fitted else dict.fromkeys(e.parameters, np.nan))
                sigmas.update(e.named_sigmas())
            names = self.model.parameter_names
            # when the estimate is available onboard (what the NDI and the operator
            # have), not the older instant of the data it refers to: a slow link to
            # the estimator then counts against convergence, as in the paper
            r.est_t.append(rec.imu.t_s)
            r.est_values.append(np.array([values.get(n, np.nan) for n in names]))
            r.est_sigmas.append(np.array([sigmas.get(n, np.inf) for n in names]))
            r.truth.append(np.array([self.vehicle.true_model().value(self.model, n)
                                     for n in names]))
            r.ndi_values.append(np.array([self.firmware.ndi.params.value(self.model, n)
                                          for n in names]))


# -- metrics -------------------------------------------------------------------------
def _motor_terms(model: RegressionModel, axes: tuple[str, ...]) -> list[str]:
    return [p for a in model.axes if a.axis in axes for p in a.parameters
            if not p.startswith("A")]


def convergence_time(t: np.ndarray, est: np.ndarray, truth: np.ndarray, start: float,
                     band: float = CONVERGENCE_BAND, dwell_s: float | None = None
                     ) -> float | None:
    """Seconds after ``start`` until the estimate is within ``band`` of the truth.

    With ``dwell_s`` None (settling): from then on it stays inside until the end of the
    record. With ``dwell_s``: the first entry after which it stays inside for at least
    ``dwell_s`` -- the paper's "90 % convergence", which a later noisy excursion does
    not undo. None if that never happens.
    """
    after = t >= start
    if not np.any(after):
        return None
    ta = t[after]
    inside = np.abs(est[after] - truth[after]) <= band * np.abs(truth[after])
    if dwell_s is None:
        if not inside[-1]:
            return None
        outside = np.nonzero(~inside)[0]
        first_inside = 0 if outside.size == 0 else outside[-1] + 1
        return float(ta[first_inside] - start)
    k = 0
    while k < inside.size:
        if not inside[k]:
            k += 1
            continue
        run_end = k
        while run_end + 1 < inside.size and inside[run_end + 1]:
            run_end += 1
        # a run reaching the end of the record counts only if it lasted dwell_s
        if ta[run_end] - ta[k] >= dwell_s:
            return float(ta[k] - start)
        k = run_end + 1
    return None


def _index(record: FlightRecord, name: str) -> int:
    return record.model.parameter_names.index(name)


def _series(record: FlightRecord, name: str):
    a = record.arrays()
    j = _index(record, name)
    return a["est_t"], a["est_values"][:, j], a["est_sigmas"][:, j], a["truth"][:, j]


def _std_deg(record: FlightRecord, start: float, stop: float) -> np.ndarray:
    a = record.arrays()
    sel = (a["t"] >= start) & (a["t"] < stop)
    return np.degrees(a["attitude"][sel].std(axis=0))


def _rate_std(record: FlightRecord, axis: str, start: float, stop: float,
              band_hz: tuple[float, float] | None = None) -> float:
    """Body-rate standard deviation over [start, stop); with ``band_hz``, of the rate
    band-passed (zero phase, over the whole record) to that band first."""
    a = record.arrays()
    rate = a["rates"][:, AXES.index(axis)]
    if band_hz is not None:
        sos = butter(4, band_hz, btype="bandpass", fs=1.0 / float(np.median(np.diff(a["t"]))),
                     output="sos")
        rate = sosfiltfilt(sos, rate)
    sel = (a["t"] >= start) & (a["t"] < stop)
    return float(rate[sel].std())


def _coverage(record: FlightRecord, name: str, start: float) -> float:
    t, v, s, truth = _series(record, name)
    sel = (t >= start) & np.isfinite(s)
    if not np.any(sel):
        return float("nan")
    return float(np.mean(np.abs(v[sel] - truth[sel]) <= 2 * s[sel]))


def _convergence(record: FlightRecord, name: str, start: float,
                 dwell_s: float | None = 1.0) -> float | None:
    t, v, _, truth = _series(record, name)
    return convergence_time(t, v, truth, start, dwell_s=dwell_s)


def _relative_error_at(record: FlightRecord, name: str, when: float) -> float | None:
    """Relative error of the estimate published at ``when``; None if untrusted then."""
    t, v, _, truth = _series(record, name)
    k = min(int(np.searchsorted(t, when)), t.size - 1)
    error = (v[k] - truth[k]) / abs(truth[k])
    return float(error) if np.isfinite(error) else None


# -- the three flights ---------------------------------------------------------------
def run_normal(seed: int = 0, duration_s: float = 30.0, amplitude_us: float = 40.0,
               axes: int = 3, lam: float = 0.999,
               params: dict[str, float] | None = None) -> ScenarioResult:
    """Estimation from take-off, benchmark model programmed, estimates not used."""
    baseline = _Flight(seed, params=params)
    baseline.fly_until_liftoff()
    t_base = baseline.vehicle.t
    baseline.fly(15.0)  # A = 0: the attitude the controller holds without excitation
    unexcited = _std_deg(baseline.record, t_base + 5.0, t_base + 15.0)

    flight = _Flight(seed, params={P.EXC_AMP_RP: amplitude_us, P.EXC_AXES: axes,
                                   P.FTR_LAMBDA: lam, **(params or {})})
    liftoff = flight.fly_until_liftoff()
    flight.set(P.EXC_ENABLE, 1)
    flight.firmware.start_estimation()
    flight.record.marks["estimation start"] = liftoff
    flight.fly(duration_s)
    rec = flight.record
    end = liftoff + duration_s
    excited = _std_deg(rec, end - 10.0, end)
    terms = _motor_terms(rec.model, ("roll", "pitch"))
    metrics = {
        "error_at_20s": {p: _relative_error_at(rec, p, liftoff + 20.0) for p in terms},
        "final_error": {p: _relative_error_at(rec, p, end) for p in rec.model.parameter_names},
        "convergence_90_s": {p: _convergence(rec, p, liftoff) for p in terms},
        "settled_10pct_s": {p: _convergence(rec, p, liftoff, dwell_s=None) for p in terms},
        "coverage_2sigma_after_10s": {p: _coverage(rec, p, liftoff + 10.0)
                                      for p in rec.model.parameter_names},
        "attitude_std_deg": {
            "excited": dict(zip(AXES, excited.round(3).tolist(), strict=True)),
            "unexcited": dict(zip(AXES, unexcited.round(3).tolist(), strict=True)),
            "paper_roll_excited": PAPER["roll_std_deg_excited"],
            "paper_roll_unexcited": PAPER["roll_std_deg_unexcited"],
        },
        "false_alarms": len(flight.firmware.events),
    }
    errors = list(metrics["error_at_20s"].values())
    metrics["max_abs_error_at_20s"] = (
        None if any(e is None for e in errors) else max(abs(e) for e in errors)
    )
    return ScenarioResult("normal", seed, metrics, rec, _describe(flight))


def run_failure(seed: int = 0, motor: int = 2, before_s: float = 10.0,
                after_s: float = 10.0, lam: float = 0.999,
                params: dict[str, float] | None = None,
                serial: SerialLinkConfig | None = None) -> ScenarioResult:
    """A 30 % output cut on ``motor``, 10 s into estimation; estimates drive the NDI
    from the failure on. ``serial`` models the link to the onboard estimator (the
    paper's serial buffer delayed its estimates by about 1 s)."""
    firmware = FirmwareConfig(serial=serial) if serial is not None else None
    flight = _Flight(seed, params={P.FTR_LAMBDA: lam, **(params or {})}, firmware=firmware)
    liftoff = flight.fly_until_liftoff()
    flight.set(P.EXC_ENABLE, 1)
    flight.firmware.start_estimation()
    flight.record.marks["estimation start"] = liftoff
    flight.fly(before_s)
    cut = flight.vehicle.t
    result = flight.firmware.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, motor)
    if result != 0:
        raise RuntimeError(f"failure injection refused (MAV_RESULT {result})")
    flight.set(P.FTR_ADAPT, 1)
    flight.record.marks["failure"] = cut
    flight.fly(after_s)
    rec = flight.record
    model = rec.model
    axis = "roll" if motor in _motors_serving(model, "roll") else "pitch"
    failed = _parameter_of(model, axis, motor)
    nominal = [p for p in _motor_terms(model, (axis,)) if p != failed]
    t, v, s, truth = _series(rec, failed)
    after = t >= cut
    events = flight.firmware.events
    # events keep their place in the list as their isolation is refined
    known_at = {id(e): t for e, t in zip(events, rec.event_t, strict=False)}
    detected = [e for e in events if e.onset_t >= cut - 0.1]
    false_alarms = [e for e in events if e.onset_t < cut - 0.1]
    undershoot = {}
    for p in nominal:
        tn, vn, _, truth_n = _series(rec, p)
        window = (tn >= cut) & (tn < cut + 3.0)
        ratio = np.abs(vn[window]) / np.abs(truth_n[window])
        low = float(np.nanmin(ratio)) if np.any(np.isfinite(ratio)) else 1.0
        undershoot[p] = float(max(0.0, 1.0 - low))
    k_half = min(int(np.searchsorted(t, cut + 0.5)), t.size - 1)
    k_before = max(int(np.searchsorted(t, cut)) - 1, 0)
    metrics = {
        "axis": axis,
        "motor": motor,
        "failed_parameter": failed,
        "new_value": float(truth[after][0]) if np.any(after) else None,
        # from the cut to the alarm being known onboard (includes any link delay)
        "detection_delay_s": (known_at[id(detected[0])] - cut) if detected else None,
        "isolated_motor": detected[0].motor if detected else None,
        "reported": detected[0].describe() if detected else "no change detected",
        "convergence_10pct_s": convergence_time(t, v, truth, cut),
        "error_at_0.5s": _relative_error_at(rec, failed, cut + 0.5),
        # what the station would report: the estimate against the one before the cut
        "relative_change_at_0.5s": _finite_or_none(v[k_half] / v[k_before] - 1.0),
        "final_error": {p: _relative_error_at(rec, p, cut + after_s)
                        for p in _motor_terms(model, (axis,))},
        "nominal_undershoot": undershoot,
        "false_alarms_before_cut": len(false_alarms),
        "rate_std_rad_s": {
            "before_cut": _rate_std(rec, axis, cut - 3.0, cut),
            "first_2s_after": _rate_std(rec, axis, cut, cut + 2.0),
            "4_to_8s_after": _rate_std(rec, axis, cut + 4.0, cut + 8.0),
        },
        "max_attitude_excursion_deg": float(np.degrees(np.max(np.abs(
            rec.arrays()["attitude"][np.array(rec.t) >= cut, AXES.index(axis)])))),
        "paper_convergence_s": PAPER["failure_convergence_s"],
    }
    return ScenarioResult("failure", seed, metrics, rec, _describe(flight))


def run_recovery(seed: int = 0, motor: int = 1, before_s: float = 10.0,
                 fault_s: float = 10.0, after_s: float = 10.0, lam: float = 0.999,
                 params: dict[str, float] | None = None) -> ScenarioResult:
    """A 30 % output cut on ``motor``, 10 s into estimation, cleared 10 s later; the
    estimates do not drive the NDI. The recovery must be named as that motor's, and
    never as another motor's loss; the terms that did not change must stay within
    their 2-sigma bands throughout."""
    flight = _Flight(seed, params={P.FTR_LAMBDA: lam, **(params or {})})
    liftoff = flight.fly_until_liftoff()
    flight.set(P.EXC_ENABLE, 1)
    flight.firmware.start_estimation()
    flight.record.marks["estimation start"] = liftoff
    flight.fly(before_s)
    cut = flight.vehicle.t
    for failure in (FAILURE_TYPE_WRONG, FAILURE_TYPE_OK):
        result = flight.firmware.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, failure, motor)
        if result != 0:
            raise RuntimeError(f"failure injection refused (MAV_RESULT {result})")
        if failure == FAILURE_TYPE_WRONG:
            flight.record.marks["failure"] = cut
            flight.fly(fault_s)
            cleared = flight.vehicle.t
            flight.record.marks["cleared"] = cleared
    flight.fly(after_s)
    rec = flight.record
    model = rec.model
    axis = "roll" if motor in _motors_serving(model, "roll") else "pitch"
    failed = _parameter_of(model, axis, motor)
    unchanged = [p for p in _motor_terms(model, (axis,)) if p != failed]
    events = flight.firmware.events
    named = [e for e in events if e.motor is not None]
    recoveries = [e for e in named if e.onset_t >= cleared - 0.1 and e.motor == motor
                  and (e.relative_change or 0) > 0]
    outside, worst_error = {}, {}
    for p in unchanged:
        t, v, sd, truth = _series(rec, p)
        window = (t >= cut) & np.isfinite(v)
        miss = np.abs(v[window] - truth[window]) > 2 * sd[window]
        outside[p] = float(miss.mean()) if miss.size else None
        # a dip of a term that did not change, as a restarted fit can make
        errors = np.abs(v[window] / truth[window] - 1.0)
        worst_error[p] = float(errors.max()) if errors.size else None
    t, v, _, truth = _series(rec, failed)
    metrics = {
        "axis": axis,
        "motor": motor,
        "events": [e.describe() for e in events],
        "other_motor_named": sorted({e.motor for e in named if e.motor != motor}),
        "other_motor_events": sum(e.motor != motor for e in named),
        "recovery_named": bool(recoveries),
        "recoveries_named": len(recoveries),
        "recovery": recoveries[0].describe() if recoveries else None,
        "recovery_alarm_delay_s": (recoveries[0].detected_t - cleared) if recoveries else None,
        "recovered_10pct_s": convergence_time(t, v, truth, cleared),
        "unchanged_outside_2sigma": outside,
        "unchanged_worst_error": worst_error,
        "false_alarms_before_cut": len([e for e in events if e.onset_t < cut - 0.1]),
    }
    return ScenarioResult("recovery", seed, metrics, rec, _describe(flight))


def run_learning(seed: int = 0, initial_scale: float = 0.5, hover_s: float = 8.0,
                 adapt_after_s: float = 1.0, after_s: float = 10.0,
                 lam: float = 0.999, params: dict[str, float] | None = None) -> ScenarioResult:
    """The NDI starts with every B at ``initial_scale``; estimation starts after a
    stabilized hover and drives the NDI ``adapt_after_s`` later."""
    start_model = PAPER_TRUTH.scaled_effectiveness(initial_scale)
    flight = _Flight(seed, initial_model=start_model,
                     params={P.FTR_LAMBDA: lam, **(params or {})})
    flight.fly_until_liftoff()
    flight.set(P.EXC_ENABLE, 1)
    flight.fly(hover_s)
    t0 = flight.vehicle.t
    flight.firmware.start_estimation()
    flight.record.marks["estimation start"] = t0
    flight.fly(adapt_after_s)
    flight.set(P.FTR_ADAPT, 1)
    flight.record.marks["adaptation on"] = flight.vehicle.t
    flight.fly(after_s)
    rec = flight.record
    terms = _motor_terms(rec.model, ("roll", "pitch"))
    convergence = {}
    settled = {}
    ndi_convergence = {}
    a = rec.arrays()
    for p in terms:
        t, v, _, truth = _series(rec, p)
        convergence[p] = convergence_time(t, v, truth, t0, dwell_s=1.0)
        settled[p] = convergence_time(t, v, truth, t0)
        # what the controller flies, not just what the estimator says
        ndi_convergence[p] = convergence_time(t, a["ndi_values"][:, _index(rec, p)], truth, t0,
                                              dwell_s=1.0)
    oscillation = {}
    after_window = (t0 + 3.0, t0 + 3.0 + min(after_s - 2.0, 6.0))
    for axis in ("roll", "pitch"):
        # the whole rate (the paper's Fig. 9), and the part above the excitation band
        # (2-10 Hz): the ringing of an over-gained loop, without the excitation's
        # response, which a well-gained NDI lets through more
        for key, band in (("total", None), ("above_excitation", OSCILLATION_BAND_HZ)):
            before = _rate_std(rec, axis, t0 - 3.0, t0, band)
            after = _rate_std(rec, axis, *after_window, band)
            oscillation.setdefault(axis, {})[key] = {
                "before": before, "after": after,
                "reduction": before / after if after > 0 else float("inf")}
    metrics = {
        "initial_scale": initial_scale,
        "convergence_90_s": convergence,
        "max_convergence_90_s": _max_or_none(convergence.values()),
        "settled_10pct_s": settled,
        "max_settled_10pct_s": _max_or_none(settled.values()),
        "ndi_convergence_90_s": ndi_convergence,
        "rate_oscillation_rad_s": oscillation,
        "final_error": {p: _relative_error_at(rec, p, t0 + adapt_after_s + after_s)
                        for p in terms},
        "paper_convergence_s": PAPER["learning_convergence_s"],
        "paper_oscillation_reduction": PAPER["learning_oscillation_reduction"],
    }
    return ScenarioResult("learning", seed, metrics, rec, _describe(flight))


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _max_or_none(values) -> float | None:
    values = list(values)
    if any(v is None for v in values) or not values:
        return None
    return float(max(values))


def _motors_serving(model: RegressionModel, axis: str) -> list[int]:
    a = model.axis(axis)
    return [int(r[1]) for r in a.regressors if r.startswith("u")]


def _parameter_of(model: RegressionModel, axis: str, motor: int) -> str:
    a = model.axis(axis)
    return a.parameters[a.regressors.index(f"u{motor}")]


def _describe(flight: _Flight) -> tuple[str, ...]:
    return tuple(e.describe() for e in flight.firmware.events)


RUNNERS = {"normal": run_normal, "failure": run_failure, "learning": run_learning,
           "recovery": run_recovery}


def run(name: str, seed: int = 0, **options) -> ScenarioResult:
    if name not in RUNNERS:
        raise ValueError(f"unknown scenario {name!r}; expected one of {SCENARIOS}")
    return RUNNERS[name](seed=seed, **options)


def _run_metrics(args: tuple[str, int, dict]) -> dict:
    name, seed, options = args
    return run(name, seed, **options).metrics


def monte_carlo(name: str, seeds: list[int], processes: int = 2, progress=None,
                **options) -> dict:
    """Run ``name`` over ``seeds`` (in ``processes`` worker processes) and summarize
    every numeric metric: median, 10th/90th percentile, worst, and the runs."""
    jobs = [(name, s, options) for s in seeds]
    results: list[dict] = []
    if processes > 1 and len(jobs) > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(processes) as pool:
            for i, m in enumerate(pool.imap(_run_metrics, jobs)):
                results.append(m)
                if progress:
                    progress(i + 1, len(jobs))
    else:
        for i, job in enumerate(jobs):
            results.append(_run_metrics(job))
            if progress:
                progress(i + 1, len(jobs))
    return {"scenario": name, "seeds": seeds, "runs": results,
            "summary": summarize(results)}


def summarize(results: list[dict]) -> dict:
    """Spread of every numeric leaf over the runs (None counts as 'never')."""
    leaves: dict[str, list] = {}

    def walk(prefix: str, node) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif node is None or isinstance(node, int | float) and not isinstance(node, bool):
            leaves.setdefault(prefix, []).append(node)

    for r in results:
        walk("", r)
    summary = {}
    for key, values in leaves.items():
        numbers = np.array([v for v in values if v is not None], dtype=float)
        numbers = numbers[np.isfinite(numbers)]  # NaN/inf count as missing too
        entry = {"runs": len(values), "missing": len(values) - int(numbers.size)}
        if numbers.size:
            entry.update(
                median=float(np.median(numbers)),
                p10=float(np.percentile(numbers, 10)),
                p90=float(np.percentile(numbers, 90)),
                min=float(numbers.min()),
                max=float(numbers.max()),
            )
        summary[key] = entry
    return summary


