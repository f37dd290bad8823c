"""The companion computer's estimator: the autopilot's full-rate stream in, the
contract's onboard estimates and change events out.

Messages from the autopilot go in (``add``), in the order they arrived:

- HIGHRES_IMU + SERVO_OUTPUT_RAW become ``Sample`` s (``gcs.telemetry.samples``) that
  feed FTR with change detection (``gcs.estimator.change.ChangeDetectingEstimator``), the
  estimator the simulated vehicle's firmware runs onboard;
- PARAM_VALUE: the autopilot's parameters. Once a whole list has been heard (one that
  speaks the contract, or a real autopilot's long list: the contract's defaults then
  apply) the estimator is configured from it (``gcs.contract.excitation``: the
  multisine's harmonics as bins, FTR_LAMBDA; the NDI_* model as the prior the
  estimates fall back to), as the station configures its own; a new FTR_LAMBDA or
  a new period or band of the multisine (new bins) starts it afresh, as the
  firmware does;
- NAMED_VALUE_FLOAT ``exc``: the autopilot's excitation (``gcs.contract.estimates``),
  so each axis is checked against the multisine in the commands it reads (a fit of
  the controller's answer to turbulence is never called usable).

What goes out (``take``) is what the ground's mirror expects, encoded by the
contract's one encoder (``EstimatePublisher``): per axis the NAMED_VALUE_FLOAT set at
``estimate_rate_hz`` of vehicle time, and a CHANGE STATUSTEXT as soon as an event
appears or its report changes, sent ``alarm_repeats`` times (the ground link drops
packets; the mirror takes a repeat for what it is).

Building a multisine design optimises its phases and takes seconds for a new one, so
``wanted_design`` hands that work to the caller (``build_reference`` on a worker
thread, the design itself in a process of its own: ``gcs.server.designer``);
everything else is single-threaded (the caller's loop).
Bad input is counted (``stats``), never raised.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gcs.contract import parameters as P
from gcs.contract.dialect import mavlink, text_field
from gcs.contract.estimates import EXCITATION_NAME, EstimatePublisher
from gcs.contract.excitation import (
    VEHICLE_ACTUATOR,
    ExcitationReference,
    estimator_config,
    excitation_amplitudes_us,
    excitation_design,
)
from gcs.controller.frames import geometry
from gcs.estimator.actuator import Actuator
from gcs.estimator.change import ChangeDetectingEstimator, ChangeDetectorConfig
from gcs.estimator.ftr import FtrConfig
from gcs.estimator.model import ModelParams, RegressionModel, model_for
from gcs.estimator.multisine import MultisineDesign
from gcs.telemetry.samples import SampleAssembler

FOREIGN_LIST_MIN = 50
"""A parameter list this long without the contract's names is a real autopilot's."""


@dataclass(frozen=True)
class OnboardStats:
    """samples: samples estimated from; estimates: axis estimates sent; events: change
    texts sent (repeats included); restarts: estimators started afresh (a new
    FTR_LAMBDA or multisine shape, the autopilot's clock starting again); rejected:
    parameter values or ``exc`` reports that could not be taken."""

    samples: int
    estimates: int
    events: int
    restarts: int
    rejected: int
    configured: bool
    excitation_checked: bool


class OnboardEstimator:
    """The estimator of ``gcs onboard`` (see the module docstring)."""

    def __init__(self, frame: str = "plus", *, estimate_rate_hz: float = 10.0,
                 alarm_repeats: int = 2, actuator: Actuator = VEHICLE_ACTUATOR,
                 detector: ChangeDetectorConfig | None = None) -> None:
        if not (math.isfinite(estimate_rate_hz) and 0 < estimate_rate_hz <= 100):
            raise ValueError("estimate_rate_hz must be in (0, 100]")
        self.model: RegressionModel = model_for(frame)
        self._torque_directions = geometry(frame).torque_directions()
        self._period_s = 1.0 / estimate_rate_hz
        self.actuator = actuator  # what the estimator compensates
        self._detector = detector
        self._publisher = EstimatePublisher(repeats=alarm_repeats)
        self._assembler = SampleAssembler()
        self._lock = threading.Lock()  # the reference (set by the design worker)
        self._params: dict[str, float] = {}
        self._heard = P.HeardList()
        self._autopilot: int | None = None
        self._estimator: ChangeDetectingEstimator | None = None
        self.config: FtrConfig | None = None
        """The estimator's FTR settings once configured."""
        self._report: tuple[bool, float] | None = None  # (on, t) of the last ``exc``
        self._reference: ExcitationReference | None = None
        self._wanted: tuple[dict[str, float], float] | None = None
        self._next_publish_t: float | None = None
        self._last_t: float | None = None
        self._out: list[tuple[str, Any]] = []
        self._counts = dict.fromkeys(("samples", "estimates", "events", "restarts",
                                      "rejected"), 0)

    # -- reading ------------------------------------------------------------------------
    @property
    def configured(self) -> bool:
        """Whether the parameters are known and the estimator runs."""
        return self._estimator is not None

    @property
    def stats(self) -> OnboardStats:
        with self._lock:
            checked = self._reference is not None
        return OnboardStats(**self._counts, configured=self.configured,
                            excitation_checked=checked)

    def take(self) -> list[tuple[str, Any]]:
        """What to send now, in order: ``("value", (time_boot_ms, name, value))`` for a
        NAMED_VALUE_FLOAT, ``("text", text)`` for a STATUSTEXT."""
        out, self._out = self._out, []
        return out

    # -- input --------------------------------------------------------------------------
    def add(self, msg: Any) -> None:
        """One message from the autopilot (anything else is ignored)."""
        kind = msg.get_type()
        if kind in ("HIGHRES_IMU", "SERVO_OUTPUT_RAW"):
            if kind == "HIGHRES_IMU" and getattr(msg, "id", 0) != 0:
                return  # the primary IMU only
            if kind == "SERVO_OUTPUT_RAW" and getattr(msg, "port", 0) != 0:
                return
            for sample in self._assembler.add_message(msg):
                self._sample(sample.t_s, sample.signals)
        elif kind == "PARAM_VALUE":
            self._parameter(msg)
        elif kind == "NAMED_VALUE_FLOAT":
            if text_field(msg.name) == EXCITATION_NAME:
                self._excitation(msg.value, msg.time_boot_ms)
        elif kind == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self._autopilot = int(msg.autopilot)

    def use_defaults(self) -> None:
        """Estimate with the contract's defaults (an autopilot that gives no list)."""
        if self._estimator is None:
            self._configure(self._heard.partial())  # what was heard of a list

    def _parameter(self, msg: Any) -> None:
        heard = P.heard_value(msg, self._autopilot)
        if heard is None:
            self._counts["rejected"] += 1
            return
        name, value = heard
        if self._estimator is not None:
            if name in self._params or len(self._params) < P.MAX_PARAMETERS:
                changed = self._params.get(name) != value
                self._params[name] = value
                if changed and name in P.ESTIMATOR_PARAMETERS:  # its window or its bins
                    self._configure(self._params)
                elif changed and name.startswith("EXC_") and self._report is not None:
                    self._want_design()
            return
        try:
            whole = self._heard.add(name, value, int(msg.param_count), int(msg.param_index))
        except ValueError:
            self._counts["rejected"] += 1
            return
        if whole is not None and (all(n in whole for n in P.ESTIMATOR_PARAMETERS)
                                  or len(whole) >= FOREIGN_LIST_MIN):
            self._configure(whole)

    def _configure(self, params: dict[str, float], keep_losses: bool = True) -> None:
        try:
            config = estimator_config(params, self.actuator)
        except ValueError:
            self._counts["rejected"] += 1
            return
        self._params = dict(params)
        self.config = config
        losses = None
        if self._estimator is not None:
            self._counts["restarts"] += 1
            if keep_losses:  # a motor down stays known to be
                losses = self._estimator.motor_losses()
        self._estimator = ChangeDetectingEstimator(self.model, config, self._detector,
                                            prior=self._flown_model(params),
                                            check_excitation=True, losses=losses)
        self._publisher.forget_events()
        if self._report is not None and self._report[0]:
            self._want_design()

    def _flown_model(self, params: dict[str, float]) -> ModelParams | None:
        """The model the autopilot's NDI flies (its NDI_* parameters), what the
        estimates fall back to until the data tell (as onboard the vehicle); None
        (the paper's model) for an autopilot without them."""
        names = {p: P.model_param_name(p) for p in self.model.parameter_names}
        if not all(n in params for n in names.values()):
            return None
        try:
            return ModelParams().with_values(self.model, {p: params[n] for p, n in names.items()})
        except ValueError:
            return None

    def _excitation(self, value: Any, time_boot_ms: Any) -> None:
        try:
            on, t = float(value), int(time_boot_ms) / 1000.0
        except (TypeError, ValueError, OverflowError):
            self._counts["rejected"] += 1
            return
        if on not in (0.0, 1.0) or t < 0:
            self._counts["rejected"] += 1
            return
        report = (on == 1.0, t)
        if report == self._report:
            return
        self._report = report
        if not report[0]:
            with self._lock:
                self._reference = None
        elif self._estimator is not None:
            self._want_design()

    # -- the excitation's design (built by the caller's worker) -----------------------
    def _want_design(self) -> None:
        assert self._report is not None
        self._wanted = (dict(self._params), self._report[1])

    def wanted_design(self) -> tuple[dict[str, float], float] | None:
        """(parameters, phase-zero time) of a reference to build, once; None: none."""
        wanted, self._wanted = self._wanted, None
        return wanted

    def build_reference(self, params: dict[str, float], reference_t: float,
                        design: Callable[[dict[str, float]], MultisineDesign | None]
                        = excitation_design) -> None:
        """Build the excitation reference (seconds for a new design: call it off the
        loop; ``design`` may build it in another process, None: given up) and take it,
        unless the autopilot has said something newer since."""
        try:
            multisine = design(params)
        except ValueError:
            return  # an excitation that cannot be rebuilt: not checked, not excited
        if multisine is None:
            return
        amplitudes = excitation_amplitudes_us(params, self._torque_directions)
        reference = ExcitationReference(multisine, amplitudes, reference_t)
        with self._lock:
            if self._report == (True, reference_t):
                self._reference = reference

    # -- the estimator --------------------------------------------------------------------
    def _sample(self, t: float, signals: Any) -> None:
        estimator = self._estimator
        if estimator is None:
            return
        if self._last_t is not None and t <= self._last_t:
            # the autopilot's clock started again: another flight, its motors as they are
            self._configure(self._params, keep_losses=False)
            self._next_publish_t = None
            estimator = self._estimator
            assert estimator is not None
        self._last_t = t
        with self._lock:
            reference = self._reference
        excitation = (reference.at(t) if reference is not None
                      and t >= reference.reference_t else None)
        self._counts["samples"] += 1
        estimator.update(t, signals, excitation)
        if estimator.events:  # new, or refined as isolation gathers evidence
            for text in self._publisher.event_texts(estimator.events):
                self._out.append(("text", text))
                self._counts["events"] += 1
        if self._next_publish_t is None or t >= self._next_publish_t - 1e-6:
            self._next_publish_t = t + self._period_s
            estimates = estimator.estimates()
            for fields in self._publisher.estimate_messages(estimates):
                self._out.append(("value", fields))
            self._counts["estimates"] += len(estimates)


