"""Change detection and fast re-identification after a fault.

A forgetting factor trades noise for speed: lam = 0.999 (a 10 s window at 100 Hz)
gives steady, accurate estimates but needs seconds to follow a 30 % motor cut; lam =
0.95 follows in 0.2 s but is noisy all the time and its wandering estimates raise
false alarms. Instead we keep lam = 0.999 and watch the equation error.

Innovation. With the current trusted estimate gamma and the estimator's window means
(x_bar, z_bar, the trim the regression is taken about), each aligned sample gives

    eps_k = (z_k - z_bar) - (x_k - x_bar)^T gamma

which, while the model holds, is the equation error. A motor losing effectiveness
adds ``dB * (u_k - u_bar)`` (the excitation makes it visible) and, much larger, a trim
step: a 30 % cut of a hover motor is a 6 rad/s^2 torque the old model cannot explain.

The equation error is strongly coloured (overlapping slope windows, turbulence with
0.5 s correlation, residual unmodelled dynamics at the excitation frequencies), so
a per-sample test would either raise false alarms or need huge thresholds. The test
runs on blocks of ``block_s`` (0.1 s): the block's mean square innovation over the
reference variance,

    r_b = mean_block(eps^2) / v_hat,     g = max(0, g + r_b - k),    alarm when g > h

(Page's CUSUM on the variance ratio). Fault-free simulated flight with excitation
gives r_b < 6 at the 99.9th percentile; a 30 % motor cut gives r_b ~ 200 in its first
block. ``v_hat`` is a slow exponential average of the block mean squares, frozen
while g > 0, so a fault cannot teach the detector that it is normal. The onset is
dated at the first sample of the alarm's run whose innovation exceeds 3 sigma (else
the start of the run's first block).

Isolation. Motor commands are PWM with zero thrust at ``u0`` (1000 us) and thrust
linear in the command (as the flight controller linearizes it), so a motor's torque
is ``B_i (u_i - u0)``. Then, exactly, after motor i's effectiveness changes by dB_i,

    eps_k = dB_i * (u_i,k - u0)        (+ equation error)

because the pre-change window means satisfy the old model. This is the trim step the
FTR (which removes all constants) cannot see, and it is very informative: at hover
``u_i - u0`` is ~480 us, so a tenth of a second of innovations pins dB_i to a few
percent. Each motor that serves the axis is tried as the sole cause (least squares
of eps on ``u_i - u0``), as a loss (motors fail weaker: at hover all levers are
~480 us, so a loss on one motor fits nearly as well as a gain on another, and only
physics tells them apart); the hypothesis with the smallest residual is taken if it
explains most of the innovation energy (else no motor is named: a change of trim or
a gust front rather than a motor). Its standard error counts one independent
innovation per slope window (six samples), since consecutive aligned samples share
five of their six.

Re-identification. On an alarm, that axis's estimator is restarted on the buffered
samples since the onset, less the actuator's transition (its settling time, the
delay plus five motor time constants: after a step in effectiveness the motors'
state still holds the old regime, consistent with neither model, and a tenth of a
second of that biased the restarted fit by 5-30 % depending on where the onset
fell); it then
holds only post-change data, still with lam =
0.999, so its estimate converges as the data allow and is as steady as before once
the window fills. A motor fault changes B, not the damping, so the damping is held
at its pre-change value, and with a motor isolated the other motors' terms are held
too, for ``release_s``; meanwhile the isolated term is published from whichever of
the isolation fit and the restarted FTR has the smaller sigma. All bounds are
honest throughout, so a consumer such as the NDI adaptation gate can wait until they
are tight.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

import numpy as np

from gcs.estimator.derivative import AlignedSample
from gcs.estimator.ftr import FourierRegression, FtrConfig
from gcs.estimator.instrument import ExcitationMonitor
from gcs.estimator.model import (
    MOTOR_SIGNALS,
    RATE_SIGNALS,
    SIGNAL_INDEX,
    AxisEstimate,
    AxisModel,
    ModelParams,
    RegressionModel,
)
from gcs.estimator.preprocess import Preprocessor

LATE_REFERENCE_S = 5.0
"""Aligned samples kept (with ``check_excitation``) for a fit that starts afresh where
the excitation started although its reference came later (``update``'s ``started_t``):
a station designs a multisine it has not built before in a second or two."""


@dataclass(frozen=True)
class ChangeDetectorConfig:
    """The block CUSUM (see module doc).

    block_s:         block length.
    reference_blocks: blocks that set the reference variance before testing starts (the
                     warm-up's last ones: testing starts when the warm-up ends).
    drift:           k, in units of the reference variance per block.
    threshold:       h.
    variance_time_s: time constant of the reference variance.
    hold_off_s:      no new alarm on an axis for this long after one (re-convergence).
    buffer_s:        raw samples kept for restarting from the onset.
    warmup_s:        detection starts this long after the estimator first trusts a fit.
    release_s:       after a restart, parameters not suspected of the change (the
                     damping; with a motor isolated, the other motors) are held at
                     their pre-change values for this long
                     (``FourierRegression.fix_parameters``).
    zero_thrust_us:  the command at which a motor makes no thrust (isolation).
    min_explained:   fraction of the innovation energy a single-motor hypothesis must
                     explain to name that motor.
    isolation_s:     innovations against the pre-change model are collected this long
                     after the onset to refine the isolated motor's new value.
    """

    block_s: float = 0.1
    drift: float = 4.0
    threshold: float = 40.0
    reference_blocks: int = 20
    variance_time_s: float = 5.0
    hold_off_s: float = 2.0
    buffer_s: float = 2.0
    warmup_s: float = 3.0
    release_s: float = 5.0
    zero_thrust_us: float = 1000.0
    min_explained: float = 0.6
    isolation_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("block_s", "drift", "threshold", "variance_time_s", "buffer_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if self.hold_off_s < 0 or self.warmup_s < 0:
            raise ValueError("hold_off_s and warmup_s must be non-negative")


@dataclass(frozen=True)
class ChangeEvent:
    """An alarm: ``axis`` changed at about ``onset_t``; detected at ``detected_t``.

    before:    the estimate in force before the change (to report what moved).
    motor:     the isolated motor (1-4), or None when no single motor explains it.
    parameter: that motor's parameter on this axis (e.g. ``"Br"``), or None.
    value, sigma: the isolation's new value of ``parameter`` and its standard error.
    explained: fraction of the innovation energy the isolated motor explains.
    recovery:  the motor had lost effectiveness earlier on this axis and is coming back.
    """

    axis: str
    onset_t: float
    detected_t: float
    before: AxisEstimate
    motor: int | None = None
    parameter: str | None = None
    value: float | None = None
    sigma: float | None = None
    explained: float = 0.0
    recovery: bool = False

    @property
    def relative_change(self) -> float | None:
        """New over old effectiveness minus one (-0.3 for a 30 % cut)."""
        if self.parameter is None or self.value is None:
            return None
        old = self.before.named()[self.parameter]
        return self.value / old - 1.0 if old else None

    def describe(self) -> str:
        when = f"{self.axis} model changed at t = {self.onset_t:.2f} s"
        change = self.relative_change
        if self.motor is None or change is None:
            return when + " (no single motor explains it)"
        text = f"{when}: motor {self.motor} effectiveness {change:+.0%}"
        return text + " (recovering from an earlier loss)" if self.recovery else text


class _BlockCusum:
    """Page's CUSUM on the block mean-square innovation ratio, for one axis."""

    def __init__(self, config: ChangeDetectorConfig) -> None:
        self.config = config
        self.alpha = min(1.0, config.block_s / config.variance_time_s)
        self.reset()

    def reset(self) -> None:
        self.variance: float | None = None
        self._reference: list[float] = []  # block mean squares while learning v_hat
        self.g = 0.0
        self._block_start: float | None = None
        self._block: list[tuple[float, float, np.ndarray]] = []
        self.run: list[tuple[float, float, np.ndarray]] = []  # samples since g left zero

    def update(self, t: float, eps: float, signals: np.ndarray) -> float | None:
        """Add one innovation (and the aligned signals it came with); return the onset
        time when an alarm is raised (``run`` then holds the evidence)."""
        if self._block_start is None:
            self._block_start = t
        self._block.append((t, eps, signals))
        if t - self._block_start < self.config.block_s:
            return None
        block, self._block, self._block_start = self._block, [], None
        mean_square = float(np.mean([e * e for _, e, _ in block]))
        if self.variance is None:
            # Learn the reference over several blocks before testing: one block of
            # strongly correlated innovations is too few to know the normal level by.
            self._reference.append(mean_square)
            if len(self._reference) >= self.config.reference_blocks:
                self.variance = max(float(np.median(self._reference)), 1e-12)
            return None
        ratio = mean_square / self.variance
        self.g = max(0.0, self.g + ratio - self.config.drift)
        if self.g == 0.0:
            self.run = []
            self.variance += self.alpha * (min(mean_square, 9 * self.variance) - self.variance)
            return None
        self.run.extend(block)
        if self.g <= self.config.threshold:
            return None
        three_sigma = 3.0 * np.sqrt(self.variance)
        onset = next((ts for ts, e, _ in self.run if abs(e) > three_sigma), self.run[0][0])
        return float(onset)


@dataclass(frozen=True)
class Isolation:
    """The single-motor explanation of a change (see module doc).

    index: the parameter's index within the axis; value, sigma: its new value and
    standard error; explained: fraction of the innovation energy explained; samples:
    innovations used.
    """

    index: int
    value: float
    sigma: float
    explained: float
    samples: int


def isolate_motor(
    axis: AxisModel,
    before: AxisEstimate,
    eps: np.ndarray,
    signals: np.ndarray,
    x_bar: np.ndarray,
    zero_thrust_us: float,
    min_explained: float,
    max_gain: float = 0.05,
    recoverable: dict[int, float] | None = None,
) -> Isolation | None:
    """Single-motor hypotheses ``eps = dB_i (u_i - u0)``; the best one if it explains at
    least ``min_explained`` of the innovation energy (see module doc).

    eps: (n,) innovations since the onset against the pre-change model; signals: (n, 7)
    the aligned signals they came with; x_bar: (7,) the pre-change window means;
    max_gain: the largest relative gain of effectiveness a hypothesis may claim
    (motors fail weaker; a little slack for noise); recoverable: for motors that lost
    effectiveness earlier, their parameter index -> the value before the loss: such a
    motor may come back up to it (and a little more), and when its recovery explains
    the change about as well as another motor's loss, the recovery is taken (a motor
    known to be down is far likelier to come back than another to fail just then).

    The standard error has two parts: the equation error of the innovations, and the
    pre-change model's own uncertainty, which enters every innovation through
    ``(x - x_bar) * d_gamma`` and the new value through ``gamma_i`` itself.
    """
    n = eps.size
    if n < 6:
        return None
    energy = float(eps @ eps)
    best: Isolation | None = None
    best_recovery: Isolation | None = None
    for index, regressor in enumerate(axis.regressors):
        if regressor not in MOTOR_SIGNALS:
            continue
        lever = signals[:, SIGNAL_INDEX[regressor]] - zero_thrust_us
        norm = float(lever @ lever)
        if norm <= 0:
            continue
        delta = float(eps @ lever) / norm
        old = float(before.values[index])
        ceiling = max_gain
        if recoverable and index in recoverable and old != 0.0:
            ceiling = max(max_gain, recoverable[index] / old - 1.0 + RECOVERY_SLACK)
        if old != 0.0 and delta / old > ceiling:
            # A failing motor only gets weaker. At hover the motors' levers are all
            # ~480 us, so a loss on one is nearly as well fitted by a gain on another;
            # physics settles what the data cannot.
            continue
        rss = float(np.sum((eps - delta * lever) ** 2))
        explained = 1.0 - rss / energy if energy > 0 else 0.0
        # Consecutive aligned samples share five of their six gyro samples: count one
        # independent innovation per window, i.e. inflate the white-noise variance 6x.
        noise_var = 6.0 * rss / max(n - 1, 1) / norm
        # Sensitivity of the new value to the old estimate: e_i - c, c_j the regression
        # of (x_j - x_bar_j) on the lever.
        deviations = signals[:, list(axis.regressor_indices)] - x_bar[list(axis.regressor_indices)]
        sensitivity = -(lever @ deviations) / norm
        sensitivity[index] += 1.0
        model_var = float(np.sum((sensitivity * before.sigmas) ** 2))
        sigma = float(np.sqrt(noise_var + model_var))
        found = Isolation(index, float(before.values[index]) + delta, sigma, explained, n)
        recovering = bool(recoverable) and index in recoverable and old != 0.0 and delta / old > 0
        if recovering:
            best_recovery = found if (best_recovery is None
                                      or explained > best_recovery.explained) else best_recovery
        if best is None or explained > best.explained:
            best = found
    if (best is not None and best_recovery is not None and best_recovery is not best
            and best_recovery.explained >= best.explained - RECOVERY_PREFERENCE):
        best = best_recovery
    if best is None or best.explained < min_explained:
        return None
    return best


RECOVERY_SLACK = 0.15
"""A recovering motor may come back this much (relative) above its pre-loss value."""
RECOVERY_PREFERENCE = 0.1
"""A recovery within this much explained energy of the best other hypothesis wins."""
MIN_KEPT = 0.05
"""The least fraction of its effectiveness a motor is remembered to keep (a total loss,
or noise across zero, would make its way back unbounded)."""


class _Reference:
    """The pre-change model frozen at an alarm, against which the innovations keep
    being collected for the isolation."""

    def __init__(self, before: AxisEstimate, x_bar: np.ndarray, z_bar: np.ndarray,
                 evidence: list[tuple[float, float, np.ndarray]], onset_t: float) -> None:
        self.before = before
        self.x_bar = x_bar
        self.z_bar = z_bar
        kept = [(e, x) for t, e, x in evidence if t >= onset_t]
        self.eps = [e for e, _ in kept]
        self.signals = [x for _, x in kept]


class _AxisTracker:
    """One axis: its FTR, detector, trust bookkeeping and post-change state."""

    def __init__(self, axis: AxisModel, est: FourierRegression,
                 detector: ChangeDetectorConfig) -> None:
        self.axis = axis
        self.est = est
        self.cusum = _BlockCusum(detector)
        self.trusted: AxisEstimate | None = None
        self.trusted_since: float | None = None
        self.hold_until = -np.inf
        self.fit_from = -np.inf  # a restarted fit takes samples from this time on
        self.release_at: float | None = None
        self.reference: _Reference | None = None
        # Recent trusted fits with the window means they were taken about: at an alarm
        # the reference is the last one from before the onset, not the latest, whose
        # window already holds the first post-change samples.
        self.history: deque[tuple[float, AxisEstimate, np.ndarray, np.ndarray]] = deque()
        self.collect_until = -np.inf
        self.isolation: Isolation | None = None
        self.restarting = False  # re-identifying after a change, not yet on its own
        # motors that lost effectiveness: parameter index -> the fraction they kept (the
        # ratio, not the value before the loss: that value was only as good as the fit
        # then, and a fault soon after the start leaves a poor one)
        self.losses: dict[int, float] = {}
        self.regressors = list(axis.regressor_indices)
        self.output = axis.output_index
        self._dense_of: np.ndarray | None = None  # the gamma self._dense spreads
        self._dense = np.zeros(len(SIGNAL_INDEX))

    def innovation(self, accel, signals, gamma, x_bar, z_bar) -> float:
        """eps = (z - z_bar) - (x - x_bar)^T gamma."""
        o = self.output
        # gamma spread over all 7 signals (zeros elsewhere): one dot, no fancy indexing
        if gamma is not self._dense_of:
            self._dense = np.zeros(len(SIGNAL_INDEX))
            self._dense[self.regressors] = gamma
            self._dense_of = gamma
        return float((accel[o] - z_bar[o]) - (signals - x_bar) @ self._dense)


class ChangeDetectingEstimator:
    """FTR per axis with change detection, motor isolation and restart-from-onset.

    ``update(t, signals, reference)`` takes raw samples like ``FourierRegression.update``
    and returns a ``ChangeEvent`` on the sample that raised an alarm (else None).
    ``estimates()`` returns the current ``AxisEstimate`` of every axis; an axis
    re-identifying after a change is ``restarting`` until its restarted fit stands on
    its own.

    With ``check_excitation`` each axis is checked against the known excitation
    (``reference``, ``gcs.estimator.instrument``), and the fit starts afresh when the
    excitation starts, so that its window holds excited data only. With
    ``detect_unexcited=False`` as well, the detector trusts only a fit the check judges
    excited: a vehicle flying no known excitation (a third-party autopilot) then raises
    no change from a fit the data do not support (on a real unexcited flight such
    fits gave "motor 3 effectiveness -65 %" out of trim drift). ``losses``: the motors
    known to be down, ``motor_losses()`` of the estimator this one replaces.
    """

    def __init__(
        self,
        model: RegressionModel,
        config: FtrConfig | None = None,
        detector: ChangeDetectorConfig | None = None,
        prior: ModelParams | None = None,
        check_excitation: bool = False,
        detect_unexcited: bool = True,
        losses: dict[str, dict[int, float]] | None = None,
    ) -> None:
        self.model = model
        self.config = config or FtrConfig()
        if self.config.derivative != "slope6":
            raise ValueError("change detection needs the slope6 derivative (time-domain z)")
        self.detector = detector or ChangeDetectorConfig()
        self.check_excitation = bool(check_excitation)
        self.detect_unexcited = bool(detect_unexcited) or not self.check_excitation
        self._axes = [
            _AxisTracker(a, FourierRegression(model.select((a.axis,)), self.config, prior),
                         self.detector)
            for a in model.axes
        ]
        # The check against the excitation: one for every axis, as each axis's would see
        # the same commands and excitation through the same filter into the same bins
        # (an axis reads its own motors' bins, at ``check``).
        self._monitor = ExcitationMonitor(
            self.config.frequencies_hz, self.config.forgetting,
            self.config.sample_period_s) if self.check_excitation else None
        # One front end for every axis and for the innovations; the buffer keeps its
        # aligned samples, so a restart replays what the motors did.
        self._front = Preprocessor(self.config.actuator, self.config.max_gap_s)
        self._buffer: deque[AlignedSample] = deque()
        self._buffer_s = (max(self.detector.buffer_s, LATE_REFERENCE_S) if self.check_excitation
                          else self.detector.buffer_s)
        self._excited = False
        self.events: list[ChangeEvent] = []
        for tracker in self._axes:  # motors known to be down (``motor_losses``)
            tracker.losses = dict((losses or {}).get(tracker.axis.axis, {}))

    def update(self, t: float, signals: np.ndarray,
               reference: np.ndarray | None = None,
               started_t: float | None = None) -> ChangeEvent | None:
        """One raw sample; ``reference``: the (4,) excitation in its motor commands (us),
        None while there is none (used with ``check_excitation``); ``started_t``: when
        that excitation started (its phase zero), if known. The fit starts afresh there,
        from the samples kept since, when the reference comes later than the excitation
        (a station learns it from the vehicle's announcement and builds its design
        first), so the live fit does not depend on how late that was."""
        aligned = self._front.update(t, signals)
        if not self._front.accepted:
            return None
        if self.check_excitation:
            motors = np.asarray(signals, dtype=float)[-len(MOTOR_SIGNALS):]  # as reported
            reference = None if reference is None else np.asarray(reference, dtype=float)
            excited = reference is not None
            if excited and not self._excited:  # the excitation starts: a window of its own
                self._start_afresh(float(t) if started_t is None else min(float(t), started_t))
            self._excited = excited
            self._monitor.add(float(t), motors, reference)
        if aligned is None:
            return None
        self._buffer.append(aligned)
        while self._buffer and self._buffer[0].t < aligned.t - self._buffer_s:
            self._buffer.popleft()
        event = None
        for tracker in self._axes:
            if aligned.t >= tracker.fit_from:
                tracker.est.add_aligned(aligned)
            self._collect(tracker, aligned.t, aligned.accel, aligned.signals)
            if tracker.release_at is not None and aligned.t >= tracker.release_at:
                tracker.est.release_parameters()
                tracker.release_at = None
                tracker.isolation = None
            found = self._detect(tracker, aligned.t, aligned.accel, aligned.signals)
            if found is not None:
                event = found
        return event

    def _detect(self, tracker: _AxisTracker, t: float, accel: np.ndarray,
                signals: np.ndarray) -> ChangeEvent | None:
        trusted = tracker.trusted
        if trusted is None or t < tracker.hold_until:
            return None
        # the reference level is learnt over the warm-up's last seconds, so that testing
        # starts when the warm-up ends (a fault then is seen, not learnt as normal)
        learn_s = self.detector.reference_blocks * self.detector.block_s
        if tracker.trusted_since is None or (
                t - tracker.trusted_since < self.detector.warmup_s - learn_s):
            return None
        x_bar, z_bar = tracker.est.window_means()
        eps = tracker.innovation(accel, signals, trusted.values, x_bar, z_bar)
        onset = tracker.cusum.update(t, eps, signals)
        if onset is None:
            return None
        before = [h for h in tracker.history if h[0] < onset]
        if before:
            _, trusted, x_bar, z_bar = before[-1]
            tracker.trusted = trusted
        tracker.reference = _Reference(trusted, x_bar, z_bar, tracker.cusum.run, onset)
        tracker.collect_until = onset + self.detector.isolation_s
        found = self._isolate(tracker)
        event = self._event(tracker, onset, float(t), found)
        self.events.append(event)
        self._restart(tracker, onset, found)
        return event

    def _collect(self, tracker: _AxisTracker, t: float, accel: np.ndarray,
                 signals: np.ndarray) -> None:
        """After an alarm, keep collecting innovations against the frozen pre-change
        model and refine the isolation (``isolation_s`` after the onset)."""
        ref = tracker.reference
        if ref is None:
            return
        if t > tracker.collect_until:
            self._settle(tracker)
            tracker.reference = None
            return
        ref.eps.append(tracker.innovation(accel, signals, ref.before.values, ref.x_bar,
                                          ref.z_bar))
        ref.signals.append(signals)
        if len(ref.eps) % 10:
            return
        found = self._isolate(tracker)
        if found is None:
            return
        current = tracker.isolation
        if current is not None and found.index != current.index:
            return  # keep the motor first named; the evidence only refines its value
        if current is None:
            # Named late (too few innovations at the alarm): hold the other motors now.
            tracker.est.fix_parameters(self._held_terms(tracker.axis, ref.before, found))
        tracker.isolation = found
        self._update_event(tracker, found)

    def _isolate(self, tracker: _AxisTracker) -> Isolation | None:
        ref = tracker.reference
        assert ref is not None
        return isolate_motor(
            tracker.axis, ref.before, np.array(ref.eps), np.array(ref.signals), ref.x_bar,
            self.detector.zero_thrust_us, self.detector.min_explained,
            recoverable=ChangeDetectingEstimator._back_at(tracker, ref.before),
        )

    @staticmethod
    def _back_at(tracker: _AxisTracker, before: AxisEstimate) -> dict[int, float]:
        """For each motor down on this axis, the value it comes back to from the
        reference ``before``: the reference value over the fraction it kept."""
        return {i: float(before.values[i]) / kept for i, kept in tracker.losses.items()}

    @staticmethod
    def _settle(tracker: _AxisTracker) -> None:
        """The isolation window closed: remember a motor's loss (its pre-loss value),
        forget it once the motor is back within two standard errors of that value."""
        found, ref = tracker.isolation, tracker.reference
        if found is None or ref is None:
            return
        old = float(ref.before.values[found.index])
        if old == 0.0:
            return
        if found.index in tracker.losses:
            before_loss = ChangeDetectingEstimator._back_at(tracker, ref.before)[found.index]
            if (found.value / before_loss >= 1.0
                    or abs(found.value - before_loss) <= 2.0 * found.sigma):
                del tracker.losses[found.index]
            else:  # partly back: it now keeps more of what it had
                tracker.losses[found.index] = max(
                    tracker.losses[found.index] * found.value / old, MIN_KEPT)
        elif abs(found.value) < abs(old):
            tracker.losses[found.index] = max(found.value / old, MIN_KEPT)

    @staticmethod
    def _held_terms(axis: AxisModel, before: AxisEstimate,
                    isolation: Isolation | None) -> dict[str, tuple[float, float]]:
        """What the change is not suspected of, held at its pre-change value: the
        damping always, the other motors when one was isolated."""
        return {
            p: (float(v), float(sd))
            for j, (p, r, v, sd) in enumerate(zip(
                axis.parameters, axis.regressors, before.values, before.sigmas, strict=True,
            ))
            if r in RATE_SIGNALS or (isolation is not None and j != isolation.index)
        }

    def _update_event(self, tracker: _AxisTracker, found: Isolation) -> None:
        """Refine the axis's latest event with the isolation as the evidence grows."""
        for k in range(len(self.events) - 1, -1, -1):
            old = self.events[k]
            if old.axis == tracker.axis.axis:
                self.events[k] = self._event(tracker, old.onset_t, old.detected_t, found)
                return

    @staticmethod
    def _event(tracker: _AxisTracker, onset: float, detected: float,
               found: Isolation | None) -> ChangeEvent:
        axis, before = tracker.axis, tracker.reference.before  # type: ignore[union-attr]
        if found is None:
            return ChangeEvent(axis.axis, onset, detected, before)
        return ChangeEvent(
            axis.axis, onset, detected, before,
            motor=MOTOR_SIGNALS.index(axis.regressors[found.index]) + 1,
            parameter=axis.parameters[found.index],
            value=found.value, sigma=found.sigma, explained=found.explained,
            recovery=found.index in tracker.losses
            and abs(found.value) > abs(float(before.values[found.index])),
        )

    def _start_afresh(self, t: float) -> None:
        """Every axis's fit from ``t`` on (the excitation started; the samples kept
        since, too); the values held until the new fit stands are the last trusted
        ones."""
        kept = [aligned for aligned in self._buffer if aligned.t >= t]
        for tracker in self._axes:
            before = tracker.trusted
            tracker.est.reset(hold=[before.values] if before is not None else None)
            tracker.fit_from = t
            tracker.cusum.reset()
            tracker.trusted = None
            tracker.trusted_since = None
            tracker.history.clear()
            tracker.reference = None
            tracker.isolation = None
            tracker.release_at = None
            tracker.restarting = False
            for aligned in kept:
                tracker.est.add_aligned(aligned)
        if self._monitor is not None:
            self._monitor.reset()

    def _restart(self, tracker: _AxisTracker, onset_t: float,
                 isolation: Isolation | None) -> None:
        """Re-identify the axis from the buffered samples since the change onset."""
        before = tracker.trusted
        est = tracker.est
        est.reset(hold=[before.values] if before is not None else None)
        if before is not None:
            est.fix_parameters(self._held_terms(tracker.axis, before, isolation))
        # the motors' state after the step is as unknown as at a start
        tracker.fit_from = onset_t + self.config.actuator.settling_time_s
        # (the excitation monitor runs on: a changed motor changes the fit, not how much
        # of the commands the excitation is)
        if self._buffer:  # the detector's buffer: its last buffer_s of what is kept
            since = max(tracker.fit_from, self._buffer[-1].t - self.detector.buffer_s)
            for aligned in self._buffer:
                if aligned.t >= since:
                    est.add_aligned(aligned)
        tracker.restarting = True
        tracker.cusum.reset()
        tracker.trusted = None
        tracker.trusted_since = None
        tracker.history.clear()
        tracker.isolation = isolation
        tracker.hold_until = onset_t + self.detector.hold_off_s
        tracker.release_at = onset_t + self.detector.release_s

    @property
    def rejected_samples(self) -> int:
        """Raw samples the front end refused (non-finite, out of range, out of order)."""
        return self._front.rejected_samples

    def motor_losses(self) -> dict[str, dict[int, float]]:
        """The motors known to be down, per axis: parameter index -> the fraction of its
        effectiveness the motor kept. An estimator made afresh (a new forgetting factor,
        new bins) takes them as ``losses``, so that a motor down before it can still be
        named coming back (else its return reads as another motor's loss)."""
        return {t.axis.axis: dict(t.losses) for t in self._axes if t.losses}

    def estimates(self) -> list[AxisEstimate]:
        """Solve every axis now (eq. 24); call at the publish rate (50 Hz).

        The detector trusts the fit as it stands (with the isolated term while a
        change is recent); what is published says more: ``restarting`` until the
        restarted fit stands on its own, and, with ``check_excitation``, whether the
        fit is the excitation's (``gcs.estimator.instrument``)."""
        out = []
        checks = (self._monitor.checks([t.axis for t in self._axes]) if self._monitor is not None
                  else [None] * len(self._axes))
        for tracker, check in zip(self._axes, checks, strict=True):
            fit = tracker.est.estimates()[0]
            if tracker.restarting and fit.ok:
                tracker.restarting = False  # the restarted fit stands on its own
            estimate = self._with_isolation(tracker, fit)
            trust = estimate.ok and (self.detect_unexcited or check is None
                                     or check.judge()[0] == "ok")
            if trust:
                tracker.trusted = estimate
                if tracker.trusted_since is None:
                    tracker.trusted_since = estimate.t
                tracker.history.append((estimate.t, estimate, *tracker.est.window_means()))
                while tracker.history and (
                    tracker.history[0][0] < estimate.t - self.detector.buffer_s
                ):
                    tracker.history.popleft()
            if check is not None:
                status = check.judge()[0] if estimate.ok else estimate.status
                estimate = dataclasses.replace(estimate, status=status, excitation=check)
            if tracker.restarting:
                estimate = dataclasses.replace(estimate, status="restarting")
            out.append(estimate)
        return out

    @staticmethod
    def _with_isolation(tracker: _AxisTracker, estimate: AxisEstimate) -> AxisEstimate:
        """While a motor is isolated, its term is the inverse-variance combination of
        the isolation fit (the trim step) and the restarted FTR (the excitation band):
        the two draw on disjoint parts of the spectrum."""
        found = tracker.isolation
        if found is None:
            return estimate
        j = found.index
        values = estimate.values.copy()
        sigmas = estimate.sigmas.copy()
        if estimate.ok and np.isfinite(sigmas[j]) and sigmas[j] > 0:
            w_iso, w_ftr = 1.0 / found.sigma**2, 1.0 / sigmas[j] ** 2
            values[j] = (w_iso * found.value + w_ftr * values[j]) / (w_iso + w_ftr)
            sigmas[j] = float(np.sqrt(1.0 / (w_iso + w_ftr)))
        else:
            # Not yet re-fitted: the held values and bounds are the pre-change ones.
            ref = tracker.reference
            if ref is not None:
                sigmas = np.where(np.isfinite(sigmas), sigmas, ref.before.sigmas)
            values[j], sigmas[j] = found.value, found.sigma
        return AxisEstimate(
            axis=estimate.axis, t=estimate.t, parameters=estimate.parameters,
            values=values, sigmas=sigmas, status="ok", excitation=estimate.excitation,
            condition=estimate.condition if np.isfinite(estimate.condition) else 1.0,
            fit_error=estimate.fit_error if np.isfinite(estimate.fit_error) else 0.0,
        )
