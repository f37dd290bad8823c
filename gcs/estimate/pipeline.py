"""The estimation run of ``gcs estimate``: a log through FTR or RLS.

Both estimators publish at ``publish_rate_hz`` (the paper's 50 Hz) on the log's real
sample times, so the history is what the live station would have shown, and the
final estimate what it would show at the end of the flight. The motor columns pass
through the known actuator first (``gcs.estimator.actuator``).

The final estimate is then checked against the excitation as the live station checks
it (``gcs.estimator.instrument``): a station recording holds the vehicle's excitation
announcements and parameters, so the multisine in its commands is rebuilt and the
same rule says not excited, feedback-dominated or ok. A log without such a record
(another vehicle's flight, a CSV) cannot be checked and is not excited unless the user
says it was (``excited``), which is then noted.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from gcs.controller.frames import geometry
from gcs.estimate.options import MAX_GAP_S, EstimateError, EstimateSettings
from gcs.estimator.actuator import NO_ACTUATOR
from gcs.estimator.ftr import FtrHistory, ftr_batch
from gcs.estimator.identify import Identification, band_bins, identify
from gcs.estimator.instrument import ExcitationMonitor
from gcs.estimator.model import AxisEstimate
from gcs.estimator.preprocess import preprocess_record
from gcs.estimator.rls import RecursiveLeastSquares, RlsHistory
from gcs.logs import FlightLog
from gcs.progress import Progress, quiet


@dataclass(frozen=True)
class EstimateResult:
    """One estimation run over a log.

    history:          every published estimate (``FtrHistory`` or ``RlsHistory``).
    final:            the last published estimate of each axis.
    samples_used:     samples the estimator accepted (raw log samples for FTR, aligned
                      slope6 samples for RLS).
    samples_rejected: samples the estimator's own screening refused.
    notes:            what was assumed or cleaned, in words.
    """

    log: FlightLog
    settings: EstimateSettings
    history: FtrHistory | RlsHistory
    final: list[AxisEstimate]
    samples_used: int
    samples_rejected: int
    notes: tuple[str, ...] = ()
    identification: Identification | None = None
    """What the data said of a vehicle that is not ours (``gcs.estimator.identify``):
    the actuator, each axis's excitation, band, fit and quality; ``final`` is its fit."""

    @property
    def all_ok(self) -> bool:
        return all(e.ok for e in self.final)


def estimate(log: FlightLog, settings: EstimateSettings,
             progress: Progress = quiet) -> EstimateResult:
    """Run the chosen estimator over the whole log (raises ``EstimateError`` if the log
    is too short to publish a single estimate)."""
    publish_period = 1.0 / settings.publish_rate_hz
    t, signals = log.t, log.signals
    if settings.start_after_t is not None:
        keep = t > settings.start_after_t
        t, signals = t[keep], signals[keep]
    front_rejected = 0  # FTR's front end counts in its history; RLS's runs first, here
    identification = None
    if settings.identify:
        identification, settings = identify_log(t, signals, settings)
    # The live fit started afresh at fit_from_t (the excitation started) while its front
    # end ran on: so here too, or the first samples of the fit would be other ones.
    fit_from = settings.fit_from_t
    if settings.ftr is not None:
        # A long log is cut into a segment per thread (``ftr_batch``: the same numbers);
        # the compiled kernel releases the GIL, so they run side by side.
        with ThreadPoolExecutor(max(1, settings.threads - 1),
                                thread_name_prefix="gcs-ftr-segment") as pool:
            history: FtrHistory | RlsHistory = ftr_batch(
                settings.model, settings.ftr, t, signals,
                publish_period_s=publish_period, progress=progress,
                segments=settings.threads, submit=pool.submit, fit_from_t=fit_from,
            )
    else:
        tau, aligned, accel, _, _, front_rejected = preprocess_record(
            t, signals, settings.actuator, MAX_GAP_S)
        if fit_from is not None:
            fitted = tau >= fit_from
            tau, aligned, accel = tau[fitted], aligned[fitted], accel[fitted]
        estimator = RecursiveLeastSquares(settings.model, **settings.rls_options)
        history = estimator.update_batch(tau, aligned, accel, publish_period, progress)
    if history.t.size == 0:
        raise EstimateError(
            f"{log.source}: too short to estimate ({len(log)} samples over "
            f"{log.duration_s:.3g} s; the slope needs 6 samples without a gap "
            f"over {MAX_GAP_S:g} s)"
        )
    notes = []
    final = history.final()
    if identification is not None:
        final, more = _identified_final(identification, settings, final)
        if not log.excitation:
            notes.append("the log holds no record of an excitation: its excited stretches "
                         "are those where the inputs stand above the feedback")
        notes += more
    elif settings.excited_asserted:
        notes.append("the log was flown with excitation, as the user says (--excited): "
                     "the check against it was not made")
    else:
        checks = excitation_checks(log, settings, t, signals)
        final = [est if not est.ok else dataclasses.replace(
            est, status="not_excited" if check is None else check.judge()[0],
            excitation=check) for est, check in zip(final, checks, strict=True)]
        if checks[0] is None:
            notes.append("the log holds no record of an excitation: the fits cannot be told "
                         "from the feedback's (pass --excited if it was flown with one)")
    # FTR publishes on its grid only, so a slow publish rate can end well before the log.
    unseen_s = log.t[-1] - history.t[-1]
    if unseen_s > 0.1:  # more than the slope lag and a 50 Hz publish step
        notes.append(f"the final estimate is at t = {history.t[-1]:.2f} s, {unseen_s:.2f} s "
                     f"before the end of the log (raise --publish-rate)")
    return EstimateResult(
        log=log,
        settings=settings,
        history=history,
        final=final,
        samples_used=int(history.accepted_samples),
        samples_rejected=int(history.rejected_samples) + front_rejected,
        notes=tuple(notes),
        identification=identification,
    )


MIN_IDENTIFY_S = 4.0
"""A record shorter than this holds no stretch to identify from."""
def identify_log(t: np.ndarray, signals: np.ndarray, settings: EstimateSettings
                 ) -> tuple[Identification | None, EstimateSettings]:
    """The identification of the log (``gcs.estimator.identify``) and the settings it
    completes: the identified actuator (a configured or recorded one as its prior, or
    used as it is when fixed) and, unless bins were asked for, the identified band as
    the history's bins. (None, settings) for a record too short to identify anything
    (the estimate then says it is too short)."""
    tau, xs, accel, _, _, _ = preprocess_record(t, signals, NO_ACTUATOR, MAX_GAP_S)
    if tau.size < 2 or tau[-1] - tau[0] < MIN_IDENTIFY_S:
        return None, settings
    given = settings.actuator
    fixed = given if settings.actuator_mode == "fixed" else None
    prior = None if fixed is not None or "default" in (given.lag_from, given.delay_from) \
        else given
    ident = identify(tau, xs, accel, settings.sample_period_s, settings.model,
                     geometry(settings.frame).torque_directions(), prior=prior, fixed=fixed,
                     assume_excited=settings.excited_asserted)
    actuator = ident.actuator if ident.actuator is not None else given
    changes: dict = {"actuator": actuator}
    if settings.ftr is not None:
        ftr_changes: dict = {"actuator": actuator}
        if settings.bins_from != "option" and ident.bins_hz:
            bins = band_bins(ident.bins_hz)
            if max(bins) < 0.5 / settings.ftr.sample_period_s:
                ftr_changes["frequencies_hz"] = bins
                changes["bins_from"] = "identified"
        changes["ftr"] = dataclasses.replace(settings.ftr, **ftr_changes)
    return ident, dataclasses.replace(settings, **changes)


def _identified_final(ident: Identification, settings: EstimateSettings,
                      history_final: list[AxisEstimate]) -> tuple[list[AxisEstimate], list]:
    """The final estimates of an identified log: the identification's fit over the
    excited stretches (FTR), or the RLS's last with the identification's verdict."""
    notes = list(ident.notes)
    identified = ident.estimates(settings.model)
    if settings.ftr is not None:
        notes.append("the final estimate is the identification's fit over the excited "
                     "stretches (no forgetting); the history is the FTR's with its window")
        return identified, notes
    out = []
    for rls, found in zip(history_final, identified, strict=True):
        if found.status != "ok" and rls.ok:
            rls = dataclasses.replace(rls, status=found.status,
                                      identification=found.identification)
        out.append(rls)
    return out, notes




def excitation_checks(log: FlightLog, settings: EstimateSettings, t: np.ndarray,
                      signals: np.ndarray) -> list:
    """The check against the excitation per axis at the end of the log, as live (None
    per axis when the log has no record of one)."""
    if not log.excitation or not log.params:
        return [None] * len(settings.model.axes)
    # the contract (pymavlink with it) only for a log that holds the vehicle's record
    from gcs.contract.excitation import excitation_frequencies_hz, reference_signal

    bins = (settings.ftr.frequencies_hz if settings.ftr is not None
            else excitation_frequencies_hz(log.params))
    torque = geometry(settings.frame).torque_directions()
    reference = reference_signal(log.params, torque, log.excitation, t)
    monitor = ExcitationMonitor(bins, settings.forgetting, settings.sample_period_s)
    monitor.run(t, signals[:, -reference.shape[1]:], reference)
    return [monitor.check(axis) for axis in settings.model.axes]
