"""Identifying a vehicle that is not ours: its excitation, band, actuator and model from
the data, with what the data determine and how well the model explains them.

Our own vehicle flies our multisine, says when, and its actuator is known. Another
vehicle is flown by a pilot's sweeps and doublets or its autopilot's chirps, logged at
50 Hz to 1 kHz, with motors whose lag and delay nobody measured. Flight-test practice
(CIFER: Tischler & Remple, "Aircraft and Rotorcraft System Identification", 2nd ed.,
AIAA 2012, ch. 7-10) identifies such a vehicle from what its inputs put into the loop,
frequency by frequency, where commands and responses are coherent. The same is done
here on the aligned samples every estimator uses (``gcs.estimator.preprocess``, taken
without an actuator: the actuator is what is sought), in the regression of eqs. 4-6:

1. Blocks. The record is cut into blocks of ``BLOCK_S``, each transformed on a dense
   grid of bins (eq. 20 without forgetting, ``kernels.block_transforms``). A union of
   blocks is a sum, its window mean removed over the union (the transform of the
   constant carried along, as in ``gcs.estimator.ftr``): any stretch, band or fold
   below costs no second pass over the samples.
2. Excitation. In closed loop the commands answer the turbulence whether or not anyone
   excites the vehicle, and least squares then fits the controller's inverse inside
   bounds that cannot show it (``gcs.estimator.instrument``). An input from outside the
   loop shows as command activity far above what feedback makes: per axis, the power
   of its command (the motor commands along the frame's torque direction of that axis)
   in each block over the axis's quiet level, a low quantile of the flying blocks'. Runs
   of blocks ``EXCITED_RATIO`` above it and at least ``MIN_STRETCH_S`` long are the
   axis's excited stretches; a record with none is not excited, whatever its fit says.
   Every motor together (the collective) is an input too: a heave input's. A block
   where several stand that high is the one's that stands highest (``input_owners``):
   a roll sweep makes the altitude hold answer on the collective, a heave input moves
   the roll combination of unequal motors through the mixer, each the other's
   by-product.
3. Band. Per axis, the bins where, over its stretches, its command carries power
   ``BAND_RATIO`` above the feedback's (the quiet blocks' at that bin) and command and
   angular acceleration are coherent (``COHERENCE_MIN``, CIFER's 0.6; spectra smoothed
   over ``2 SMOOTH_BINS + 1`` bins), up to ``MAX_BAND_FRACTION`` of the sample rate (the
   slope and its matched filter hold the regression to third order in w T_s) and
   ``MAX_BAND_HZ`` (a rigid body's reach).
4. Actuator. ``exp(-s delay) / (1 + s lag)`` from the reported commands to the motors:
   every axis's regression holds with the same one, so the profile likelihood pools the
   excited axes,

       -2 ln L(lag, delay) = sum_a n_a ln RSS_a(lag, delay),

   RSS_a the least-squares residual (eq. 24) of axis a in its band over the stretches,
   the motor columns multiplied bin by bin by the response (on these long windows
   without forgetting the leakage that makes the time-domain form necessary for a short
   window is negligible). Searched on a grid, refined by a quadratic fit around the
   minimum, whose curvature is the covariance (the Fisher information is half the
   Hessian of -2 ln L); n_a counts two real equations a bin, divided by the bins a
   cluster of correlated neighbours holds (``_cluster_bins``, as the fit's sandwich:
   bins closer than the stretches resolve are not independent equations, and counting
   them so would make the actuator's bounds too narrow). The data alone decide whether
   they determine the actuator: a configured one (``prior``) is used where they do not,
   never mixed into the likelihood, so that a default cannot make the data look
   decisive; fixed, it is used as it is.
5. Fit. Each axis's regression over the stretches of every axis (an X frame's four
   motors serve every axis, and the combinations that one axis's sweep leaves unexcited
   are excited by another's) in its band, with the identified actuator: eq. 24 on the
   bins; the bounds by a sandwich over clusters of neighbouring bins (the equation error
   is coloured and bins closer than the stretches resolve are correlated, so eq. 25's
   independent equal-variance bins would be over-confident), with the actuator's own
   uncertainty carried into the terms (their derivative with respect to lag and delay).
6. What the data determine. The motor terms of an axis, turned into the frame's
   combinations (the axis's own torque direction first, then the other axes' and the
   collective one), each with its bound: the axis's own combination is what its sweeps
   determine; a combination whose 2-sigma bound exceeds ``POOR_COMBINATION`` of it is
   undetermined and named (an X frame's collective part, for one). Signs against the
   frame (a motor's effectiveness points along its torque direction).
7. Damping in closed loop. Where the damping comes out positive beyond its bound
   (unphysical) or its bound spans its value (undetermined), the fit without it is
   also made (the paper drops it in its later tests) and its effect on the motor terms
   given; an unphysical damping is dropped.
8. Fit quality. On data the fit did not see: the axis's own stretches (where its input
   drove it: elsewhere its acceleration is the feedback's small answer, no test of the
   model) cut into ``FOLDS`` folds in time, each predicted from a fit of every other
   stretch; too short an own stretch for two folds leaves the quality unknown, not
   failed. The share of the angular
   acceleration explained in the band (1 - RSS / energy, pooled over the folds), and
   the held-out residual's spectral flatness (geometric over arithmetic mean of its
   smoothed power: 1 for a white residual, near 0 for a structured one). An axis whose
   held-out share is under ``MIN_EXPLAINED`` is not explained by the model, unless
   its residual is white (``WHITE_FLATNESS``) and the share positive: a faint input in
   turbulence, whose bounds already say how little is known (a wrong model leaves a
   structured residual; a share below 0 predicts worse than nothing at all).

Everything is in ``Identification``; ``estimates()`` gives one ``AxisEstimate`` per axis
(``status`` ``ok``, ``not_excited`` or ``unexplained``) carrying its
``AxisIdentification``, which the verdict (``gcs.estimator.verdict``) reads.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from gcs.estimator.actuator import Actuator
from gcs.estimator.derivative import N_SIGNALS
from gcs.estimator.model import (
    AXES,
    MOTOR_SIGNALS,
    RATE_SIGNALS,
    SIGNAL_INDEX,
    AxisEstimate,
    AxisModel,
    RegressionModel,
)

BLOCK_S = 2.0
"""Length of the blocks the record is cut into (activity, stretches, folds)."""
TRANSFORM_THREADS = 4
"""At most this many threads transform a long record's blocks (100,000 samples each at
least)."""
GRID_STEP_HZ = 0.05
"""The dense grid's spacing: a twentieth of a hertz resolves a 20 s stretch."""
MIN_HZ = 0.1
MAX_BAND_HZ = 20.0
MAX_BAND_FRACTION = 0.1
"""Of the sample rate: the highest bin taken."""
EXCITED_RATIO = 10.0
"""A block whose command power is this many times the axis's quiet level is excited."""
QUIET_QUANTILE = 10.0
"""The quiet level: this percentile of the flying blocks' command power."""
MIN_STRETCH_S = 4.0
"""An excited run shorter than this is a gust or a stick blip, not a test input."""
BRIDGE_S = 4.0
"""Excited runs closer than this are one stretch (a pilot's doublets with their pauses);
each run also keeps the block after it (the response outlasts the input)."""
BAND_RATIO = 10.0
"""A bin is in the band where the stretches' command power is this many times the
feedback's (the quiet blocks') there."""
COHERENCE_MIN = 0.6
FLOOR_QUANTILE = 20.0
"""Without quiet blocks (an input said to run throughout), the feedback's level is this
percentile of the stretches' command power over the bins."""
SMOOTH_BINS = 3
"""Half-width of the smoothing over neighbouring bins (a Daniell window of 7 bins)."""
MIN_BAND_BINS = 8
LAG_GRID_S = np.round(np.arange(0.0, 0.2001, 0.005), 6)
DELAY_GRID_S = np.round(np.arange(0.0, 0.0401, 0.002), 6)
PRIOR_SD_S = 0.02
"""The uncertainty carried into the terms for an actuator the data do not determine (the
configured one, or none), per value."""
DETERMINED_SD_S = (0.005, 0.0035)
"""(lag, delay): an identified actuator whose standard errors exceed these is not
determined by the data (a band too low to see the motors' roll-off, or too little of
it yet): the prior, or none, is used, its uncertainty carried as ``PRIOR_SD_S``. Past
them the likelihood is no longer quadratic enough for its curvature to give its width:
on 60 ms motors swept 21-23 s (six seeds), the first answers with a lag's standard
error of 5.4-7.9 ms were 2.7-4.1 of them off (the lag taken for the delay along their
ridge, one with the delay at its bound of 0); below 5 ms every answer was within 1.1."""
DETERMINED_CORRELATION = 0.98
"""Nor is one whose lag and delay lie on so narrow a ridge (below the motors' corner
frequency both are only a phase: their sum is known, not each) that the quadratic fit
around the minimum cannot be trusted to give its width; below that, the standard errors
already carry the correlation."""
FLYING_MIN_US = 1100.0
"""Blocks whose mean motor command is below this are on the ground (idle or off)."""
SETTLING_BLOCKS = 1
"""The first block of each flight (the record's start, a take-off) is not taken: it
holds the transients of getting into the air (ground effect, the integrators taking up
the trim, a simulated vehicle's start), which feedback made and no input did, and which
the excitation's test would otherwise take for a stretch."""
POOR_COMBINATION = 0.25
"""A motor combination whose 2-sigma bound exceeds this fraction of the axis's own is
undetermined."""
ASYMMETRY_PRIOR = 0.05
"""A combination of an axis's motors that no input drove is taken at 0 (the symmetric
frame's: the motors' effectiveness alike) with this standard deviation, as a fraction of
the axis's own combination: motors of one type differ by a few per cent."""
FOLDS = 5
MIN_EXPLAINED = 0.6
"""An axis whose held-out share of the angular acceleration explained is below this is
not explained by the model, unless its held-out residual is white (``WHITE_FLATNESS``)
and the share positive: then the input is faint against the turbulence, not the model
wrong, and the terms' bounds carry it."""
WHITE_FLATNESS = 0.8
"""A held-out residual at least this flat is noise (a wrong model's, such as commands
logged late, leaves a structured one: 0.2-0.6)."""

ONE = 0
SIGNAL0 = 1
ACCEL0 = 1 + N_SIGNALS
OUTPUT_OF = dict(zip(AXES, RATE_SIGNALS, strict=True))


# -- 1. blocks ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Blocks:
    """The aligned record cut into blocks, each block's transform on the grid.

    f_hz: (M,) the grid; X: (B, M, C) each block's transform of ``[1, signals (7), accel
    (3)]`` (columns ``ONE``, ``SIGNAL0``.., ``ACCEL0``..); sums: (B, C) each block's sums
    (its transform at w = 0); start_s: (B,) the blocks' starts; flying: (B,) a block in
    the air (samples, motors above idle).
    """

    f_hz: np.ndarray
    X: np.ndarray
    sums: np.ndarray
    start_s: np.ndarray
    flying: np.ndarray
    sample_period_s: float

    @property
    def counts(self) -> np.ndarray:
        return self.sums[:, ONE]

    def union(self, chosen: np.ndarray) -> np.ndarray:
        """(M, C) the transform over the chosen blocks, their window mean removed."""
        chosen = np.asarray(chosen, dtype=bool)
        X = self.X[chosen].sum(axis=0)
        sums = self.sums[chosen].sum(axis=0)
        if not sums[ONE] > 0:
            return np.zeros_like(self.X[0])
        return X - X[:, ONE : ONE + 1] * (sums / sums[ONE])[None, :]

    def covering(self, stretches) -> np.ndarray:
        """(B,) the blocks inside ``stretches`` [(start_s, end_s)]."""
        chosen = np.zeros(self.start_s.size, dtype=bool)
        for start, end in stretches:
            chosen |= (self.start_s >= start - 1e-9) & (self.start_s < end - 1e-9)
        return chosen


def block_transforms(tau: np.ndarray, xs: np.ndarray, accel: np.ndarray,
                     sample_period_s: float) -> Blocks:
    """Aligned samples (tau, signals, accel) cut into blocks, each transformed on the
    dense grid from ``MIN_HZ`` to the safe top for ``sample_period_s``."""
    from gcs.estimator import ahead

    kernels = ahead.record_kernels()  # compiled ahead of time if built, else numba's

    top = min(MAX_BAND_HZ, MAX_BAND_FRACTION / sample_period_s)
    f = np.round(np.arange(MIN_HZ, top + 1e-9, GRID_STEP_HZ), 9)
    y = np.ascontiguousarray(np.column_stack([np.ones(tau.size), xs, accel]))
    t0 = float(tau[0]) if tau.size else 0.0
    block = np.floor((tau - t0) / BLOCK_S).astype(np.int64)
    n_blocks = int(block.max()) + 1 if tau.size else 0
    X = np.zeros((n_blocks, f.size, y.shape[1]), dtype=complex)
    if n_blocks and f.size:
        tau = np.ascontiguousarray(tau, dtype=float)

        def transform(part: slice) -> None:
            kernels.block_transforms(tau[part], y[part], t0, 2 * np.pi * f[0],
                                     2 * np.pi * GRID_STEP_HZ, f.size, block[part], X)

        # a long record in parts on threads (the kernel releases the GIL), cut at block
        # boundaries so that each block is summed by one of them, in the same order
        parts = min(TRANSFORM_THREADS, os.cpu_count() or 1, max(1, tau.size // 100_000))
        cuts = np.searchsorted(block, np.linspace(0, n_blocks, parts + 1).astype(np.int64))
        slices = [slice(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
        if len(slices) == 1:
            transform(slices[0])
        else:
            with ThreadPoolExecutor(len(slices)) as pool:
                list(pool.map(transform, slices))
    sums = np.zeros((n_blocks, y.shape[1]))
    np.add.at(sums, block, y)
    motor_cols = [SIGNAL0 + SIGNAL_INDEX[m] for m in MOTOR_SIGNALS]
    mean_motor = sums[:, motor_cols].mean(axis=1) / np.maximum(sums[:, ONE], 1.0)
    flying = (sums[:, ONE] > 0) & (mean_motor > FLYING_MIN_US)
    for start, _ in _runs(flying):  # each flight's first block: getting there, no input
        flying[start : start + SETTLING_BLOCKS] = False
    return Blocks(f, X, sums, t0 + BLOCK_S * np.arange(n_blocks), flying,
                  float(sample_period_s))


def _smooth(x: np.ndarray, half: int = SMOOTH_BINS) -> np.ndarray:
    """Sums over 2 half + 1 neighbouring bins along the last axis (a Daniell window)."""
    kernel = np.ones(2 * half + 1)
    return np.apply_along_axis(lambda v: np.convolve(v, kernel, mode="same"), -1, x)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last + 1)] of the True runs of ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _stretches(excited: np.ndarray, flying: np.ndarray) -> list[tuple[int, int]]:
    """Runs of excited blocks, each extended by the block after it (within the flight)
    and merged with the next when the pause between them is under ``BRIDGE_S``."""
    bridge = int(round(BRIDGE_S / BLOCK_S))
    merged: list[list[int]] = []
    for a, b in _runs(excited):
        b = min(b + 1, excited.size) if b < excited.size and flying[b] else b
        if merged and a - merged[-1][1] < bridge and flying[merged[-1][1]:a].all():
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged]


def unit_direction(directions: np.ndarray, axis: str) -> np.ndarray:
    """(4,) the frame's torque direction of ``axis`` over the four motors, unit length."""
    row = np.asarray(directions, dtype=float)[AXES.index(axis)]
    return row / np.linalg.norm(row)


# -- 2, 3. excitation and band --------------------------------------------------------------
@dataclass(frozen=True)
class AxisExcitation:
    """What the data say of one axis's excitation: the excited stretches [(start_s,
    end_s)], the largest block's command power over the quiet level, the band (the bins
    of the grid, Hz), and why it is not excited ("" when it is)."""

    axis: str
    stretches: tuple[tuple[float, float], ...] = ()
    ratio: float = 0.0
    band_hz: tuple[float, ...] = ()
    reason: str = ""

    @property
    def excited(self) -> bool:
        return not self.reason

    @property
    def band_range_hz(self) -> tuple[float, float] | None:
        return (min(self.band_hz), max(self.band_hz)) if self.band_hz else None


@dataclass(frozen=True)
class _Activity:
    """One motor combination's command per block and bin (B, M), its power per block
    over its quiet level, the excited blocks and stretches, or why there are none."""

    command: np.ndarray
    ratio: np.ndarray
    chosen: np.ndarray
    stretches: tuple[tuple[float, float], ...]
    top: float
    reason: str = ""


def _activity(blocks: Blocks, direction: np.ndarray, assume_excited: bool = False,
              taken: np.ndarray | None = None) -> _Activity:
    """Module docstring, step 2, for the motor commands along ``direction`` (4,);
    ``assume_excited``: every flying block is excited (the user says an input ran);
    ``taken``: blocks another input owns (``input_owners``), never this one's."""
    counts = np.maximum(blocks.counts, 1.0)
    # the command along direction, each block's own mean removed (the motors only: the
    # other columns are not needed here)
    motors = slice(SIGNAL0 + SIGNAL_INDEX[MOTOR_SIGNALS[0]],
                   SIGNAL0 + SIGNAL_INDEX[MOTOR_SIGNALS[-1]] + 1)
    mean = (blocks.sums[:, motors] / counts[:, None]) @ direction
    command = blocks.X[:, :, motors] @ direction - blocks.X[:, :, ONE] * mean[:, None]
    power = (np.abs(command) ** 2).sum(axis=1) / counts
    flying = blocks.flying
    none = np.zeros(flying.size, dtype=bool)
    if flying.sum() < 3:
        return _Activity(command, power, none, (), 0.0,
                         "too little of the record in the air to judge")
    quiet_level = float(np.percentile(power[flying], QUIET_QUANTILE))
    if not quiet_level > 0:
        return _Activity(command, power, none, (), 0.0, "the commands did not move at all")
    ratio = power / quiet_level
    top = float(ratio[flying].max())
    excited = flying if assume_excited else flying & (ratio >= EXCITED_RATIO)
    if taken is not None and not assume_excited:
        excited &= ~taken
    runs = [(a, b) for a, b in _stretches(excited, flying)
            if (b - a) * BLOCK_S >= MIN_STRETCH_S - 1e-9]
    if not runs:
        return _Activity(command, ratio, none, (), top, (
            f"no input from outside the loop: the commands' activity rose at most "
            f"{top:.1f}x above their quiet level (a test input makes {EXCITED_RATIO:g}x "
            f"for {MIN_STRETCH_S:g} s)"))
    chosen = none.copy()
    for a, b in runs:
        chosen[a:b] = True
    stretches = tuple((float(blocks.start_s[a]), float(blocks.start_s[b - 1] + BLOCK_S))
                      for a, b in runs)
    return _Activity(command, ratio, chosen, stretches, top)


COLLECTIVE = "collective"
"""Every motor together: what a heave input drives."""


DOMINANCE = 30.0
"""A block where another input's command power is this many times an input's is the
other's (``input_owners``)."""


def input_owners(blocks: Blocks, directions: np.ndarray) -> dict[str, np.ndarray]:
    """Per input (each axis, and ``COLLECTIVE``), the blocks that are another input's.
    A heave input moves the roll combination of unequal motors too, through the
    mixer's inverse, at a few per cent of the collective's amplitude: a block where an
    excited input's command power is ``DOMINANCE`` times this one's is the other's. And
    an axis's input makes the altitude hold answer on the collective (feedback, at up to
    a few times the axis's own power at a sweep's lowest frequencies): the collective's
    own blocks are those where no axis is excited, unless it dominates that axis."""
    names = (*AXES, COLLECTIVE)
    activities = [_activity(blocks, np.full(4, 0.5) if n == COLLECTIVE
                            else unit_direction(directions, n)) for n in names]
    counts = np.maximum(blocks.counts, 1.0)
    power = np.array([(np.abs(a.command) ** 2).sum(axis=1) / counts for a in activities])
    excited = np.array([a.ratio >= EXCITED_RATIO for a in activities]).reshape(power.shape)
    out = {}
    for k, name in enumerate(names):
        others = [j for j in range(len(names)) if j != k]
        dominated = np.zeros(power.shape[1], dtype=bool)
        for j in others:
            dominated |= excited[j] & (power[j] >= DOMINANCE * power[k])
        if name == COLLECTIVE:
            for j in others:
                dominated |= excited[j] & ~(power[k] >= DOMINANCE * power[j])
        out[name] = dominated
    return out


def collective_stretches(blocks: Blocks, taken: np.ndarray
                         ) -> tuple[tuple[float, float], ...]:
    """Where every motor together was driven from outside the loop (a heave input) and
    no axis's input stood higher (``taken``: ``input_owners``): the collective's own
    stretches, which determine an axis's collective part."""
    return _activity(blocks, np.full(4, 0.5), taken=taken).stretches


def axis_excitation(blocks: Blocks, axis: str, directions: np.ndarray,
                    assume_excited: bool = False, taken: np.ndarray | None = None
                    ) -> AxisExcitation:
    """Stretches and band of ``axis`` (module docstring, steps 2 and 3);
    ``assume_excited``: the whole flight is a stretch (the band still has to stand above
    the quietest blocks and be coherent); ``taken``: blocks another input owns."""
    activity = _activity(blocks, unit_direction(directions, axis), assume_excited, taken)
    if activity.reason:
        return AxisExcitation(axis, ratio=activity.top, reason=activity.reason)
    command, ratio, chosen = activity.command, activity.ratio, activity.chosen
    stretches, top, flying = activity.stretches, activity.top, blocks.flying
    motor_cols = [SIGNAL0 + SIGNAL_INDEX[m] for m in MOTOR_SIGNALS]
    direction = unit_direction(directions, axis)
    per_bin = np.abs(command) ** 2
    quiet = flying & ~chosen & (ratio <= np.percentile(ratio[flying], 50))
    if assume_excited:  # no quiet stretch to stand above: the spectrum's own floor
        quiet = np.zeros_like(flying)
    excited_power = _smooth(per_bin[chosen].mean(axis=0))
    X = blocks.union(chosen)
    cmd = X[:, motor_cols] @ direction
    acc = X[:, ACCEL0 + RATE_SIGNALS.index(OUTPUT_OF[axis])]
    coherence = np.abs(_smooth(cmd * np.conj(acc))) ** 2 / np.maximum(
        _smooth(np.abs(cmd) ** 2) * _smooth(np.abs(acc) ** 2), 1e-300)
    in_band = coherence >= COHERENCE_MIN
    if quiet.any():
        floor = _smooth(per_bin[quiet].mean(axis=0))
    else:  # no quiet blocks: what stands above the spectrum's own floor (a multisine's
        # harmonics, a sweep's band) over what the feedback spreads everywhere
        floor = np.full(excited_power.shape, np.percentile(excited_power, FLOOR_QUANTILE))
    in_band &= excited_power >= BAND_RATIO * floor
    band = tuple(float(f) for f in blocks.f_hz[in_band])
    if len(band) < MIN_BAND_BINS:
        return AxisExcitation(axis, stretches, top, band, (
            f"its commands stand above the feedback and are coherent with the response in "
            f"{len(band)} bins of {GRID_STEP_HZ:g} Hz (at least {MIN_BAND_BINS} needed)"))
    return AxisExcitation(axis, stretches, top, band)


BAND_BINS = 100
"""At most this many bins for a recursive FTR on an identified band (the history of
``gcs estimate``, the live station's estimator), equally spaced so that ``ftr_batch``
keeps its O(M) path."""
BAND_STEP_HZ = 0.1


def band_bins(band_hz) -> tuple[float, ...]:
    """Equally spaced bins over an identified band, from its lowest to its highest bin,
    at least ``BAND_STEP_HZ`` apart and at most ``BAND_BINS`` of them."""
    lo, hi = min(band_hz), max(band_hz)
    step = max(BAND_STEP_HZ, (hi - lo) / (BAND_BINS - 1))
    count = int(np.floor((hi - lo) / step + 1e-9)) + 1
    return tuple(np.round(lo + step * np.arange(count), 9).tolist())


# -- the regression on the bins -----------------------------------------------------------
def actuator_response(w: np.ndarray, lag_s, delay_s) -> np.ndarray:
    """(G, M) ``exp(-j w delay) / (1 + j w lag)`` for G candidates at M frequencies."""
    lag_s, delay_s = np.atleast_1d(lag_s), np.atleast_1d(delay_s)
    return np.exp(-1j * np.outer(delay_s, w)) / (1.0 + 1j * np.outer(lag_s, w))


@dataclass(frozen=True)
class Regression:
    """One axis's equations at its bins: rate and motor columns (in the axis model's
    regressor order, motors before the actuator) and the angular acceleration."""

    axis: AxisModel
    w: np.ndarray
    columns: np.ndarray
    accel: np.ndarray
    motor: np.ndarray
    cluster: int = 1
    """Neighbouring bins that are correlated (``_cluster_bins``): the independent
    equations are about ``2 * w.size / cluster``."""

    def design(self, response: np.ndarray) -> np.ndarray:
        """(G, M, s) the regressors with the motor columns through each response."""
        phi = np.broadcast_to(self.columns, (response.shape[0], *self.columns.shape)).copy()
        phi[:, :, self.motor] *= response[:, :, None]
        return phi

    def restricted(self, keep: np.ndarray) -> Regression:
        return Regression(self.axis, self.w[keep], self.columns[keep], self.accel[keep],
                          self.motor, self.cluster)


def regression(blocks: Blocks, chosen: np.ndarray, band_hz, axis: AxisModel) -> Regression:
    X = blocks.union(chosen)
    band = np.isin(np.round(blocks.f_hz, 9), np.round(np.asarray(band_hz), 9))
    cols = [SIGNAL0 + SIGNAL_INDEX[r] for r in axis.regressors]
    motor = np.array([r in MOTOR_SIGNALS for r in axis.regressors])
    return Regression(axis, 2 * np.pi * blocks.f_hz[band], X[band][:, cols],
                      X[band, ACCEL0 + RATE_SIGNALS.index(axis.output)], motor,
                      _cluster_bins(blocks, chosen))


def _solve(phi: np.ndarray, z: np.ndarray):
    """eq. 24 for each candidate: (gamma (G, s), rss (G,), normalized information
    (G, s, s), column scales (G, s))."""
    scale = np.sqrt(np.einsum("gmi,gmi->gi", phi.conj(), phi).real)
    scale = np.where(scale > 0, scale, 1.0)
    phin = phi / scale[:, None, :]
    a = np.einsum("gmi,gmj->gij", phin.conj(), phin).real
    b = np.einsum("gmi,m->gi", phin.conj(), z).real
    a = a + np.eye(a.shape[1])[None] * 1e-12
    gamma_n = np.linalg.solve(a, b[..., None])[..., 0]
    rss = np.maximum(float(np.sum(np.abs(z) ** 2)) - np.einsum("gi,gi->g", b, gamma_n),
                     1e-300)
    return gamma_n / scale, rss, a, scale


# -- 4. actuator --------------------------------------------------------------------------
@dataclass(frozen=True)
class ActuatorFit:
    """The profile likelihood's answer: the actuator (identified, with its standard
    errors), the correlation of lag and delay, the axes it pooled, and ``-2 ln L`` on
    the grid (``LAG_GRID_S`` x ``DELAY_GRID_S``) relative to its minimum."""

    actuator: Actuator
    correlation: float
    axes: tuple[str, ...]
    profile: np.ndarray = field(repr=False)
    covariance: np.ndarray = field(repr=False)

    @property
    def determined(self) -> bool:
        """The data determine lag and delay each (``DETERMINED_SD_S``,
        ``DETERMINED_CORRELATION``), not just a phase along their ridge."""
        a = self.actuator
        return (a.lag_sd_s <= DETERMINED_SD_S[0] and a.delay_sd_s <= DETERMINED_SD_S[1]
                and abs(self.correlation) < DETERMINED_CORRELATION)


def _profile(regressions: list[Regression], lags, delays) -> np.ndarray:
    """-2 ln L at each (lag, delay): every axis's independent equations times the log
    of its residual."""
    total = np.zeros(np.size(lags))
    for r in regressions:
        _, rss, _, _ = _solve(r.design(actuator_response(r.w, lags, delays)), r.accel)
        total += 2.0 * r.w.size / r.cluster * np.log(rss)
    return total


def identify_actuator(regressions: list[Regression]) -> ActuatorFit | None:
    """The actuator under which every excited axis's regression fits best (module
    docstring, step 4), from the data alone; None without one."""
    if not regressions:
        return None
    lags, delays = np.meshgrid(LAG_GRID_S, DELAY_GRID_S, indexing="ij")
    profile = _profile(regressions, lags.ravel(), delays.ravel()).reshape(lags.shape)
    i, j = np.unravel_index(int(np.argmin(profile)), profile.shape)
    lag, delay, cov = _refine(regressions, float(LAG_GRID_S[i]), float(DELAY_GRID_S[j]))
    sd_lag, sd_delay = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
    corr = float(cov[0, 1] / (sd_lag * sd_delay)) if sd_lag > 0 and sd_delay > 0 else 0.0
    actuator = Actuator(delay, lag, "identified", "identified", sd_delay, sd_lag)
    return ActuatorFit(actuator, corr, tuple(r.axis.axis for r in regressions),
                       profile - profile.min(), cov)


def _refine(regressions, lag0: float, delay0: float):
    """A quadratic fit of -2 ln L over a 5 x 5 patch around the grid's best point: its
    minimum (within the patch) and the covariance 2 H^-1."""
    h_lag, h_delay = 0.004, 0.002
    dl, dd = np.meshgrid(np.arange(-2, 3) * h_lag, np.arange(-2, 3) * h_delay, indexing="ij")
    lags, delays = (lag0 + dl).ravel(), (delay0 + dd).ravel()
    ok = (lags >= 0) & (delays >= 0)
    values = _profile(regressions, lags[ok], delays[ok])
    x, y = lags[ok] - lag0, delays[ok] - delay0
    design = np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])
    c = np.linalg.lstsq(design, values - values.min(), rcond=None)[0]
    hessian = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    if not np.all(np.linalg.eigvalsh(hessian) > 0):  # flat or saddle: no curvature
        return lag0, delay0, np.diag([0.1**2, 0.04**2])
    step = np.clip(-np.linalg.solve(hessian, c[1:3]), [-2 * h_lag, -2 * h_delay],
                   [2 * h_lag, 2 * h_delay])
    return (max(lag0 + float(step[0]), 0.0), max(delay0 + float(step[1]), 0.0),
            2.0 * np.linalg.inv(hessian))


# -- 5. fit -------------------------------------------------------------------------------
@dataclass(frozen=True)
class AxisFit:
    """eq. 24 on one axis's bins: values and covariance (with the actuator's uncertainty
    carried in), the equation error's RMS (rad/s^2, time-domain equivalent), bins and
    the share of the acceleration's energy the fit explains in sample."""

    parameters: tuple[str, ...]
    values: np.ndarray
    covariance: np.ndarray
    fit_error: float
    bins: int
    explained: float
    carried: np.ndarray | None = None
    """The part of ``covariance`` the actuator's uncertainty makes, through both stages
    (``actuator_part``; None: not computed, or no actuator uncertainty): what a live fit
    with the same actuator compensated must add to its own bounds."""

    @property
    def sigmas(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.covariance), 0.0))


def _cluster_bins(blocks: Blocks, chosen: np.ndarray) -> int:
    """Neighbouring bins closer than the shortest stretch resolves (1 / its length) are
    correlated: the sandwich sums over clusters this many bins wide."""
    runs = _runs(chosen)
    shortest = min((b - a) for a, b in runs) * BLOCK_S if runs else BLOCK_S
    return max(1, int(math.ceil(2.0 / (shortest * GRID_STEP_HZ))))


def _sandwich(phi: np.ndarray, residual: np.ndarray, a_inv: np.ndarray,
              cluster: int) -> np.ndarray:
    """The cluster sandwich ``A^-1 (sum_g s_g s_g^T) A^-1`` in the real form, s_g the
    scores ``Re(phi^H e)`` summed over each cluster of neighbouring bins."""
    scores = (phi.conj() * residual[:, None]).real  # (M, s): each bin's score
    groups = np.arange(phi.shape[0]) // cluster
    summed = np.zeros((groups.max() + 1 if groups.size else 0, phi.shape[1]))
    np.add.at(summed, groups, scores)
    dof = max(2 * phi.shape[0] - phi.shape[1], 1)
    return a_inv @ (summed.T @ summed * (2 * phi.shape[0] / dof)) @ a_inv


@dataclass(frozen=True)
class KnownCombination:
    """A combination ``direction . gamma`` of an axis's parameters (``direction`` unit
    length, orthogonal to any other known one) taken from other data (its own sweeps) or
    from the frame (a symmetric vehicle's 0), with its variance: the fit determines the
    rest."""

    direction: np.ndarray
    value: float
    variance: float


def _fit(reg: Regression, response: np.ndarray, cluster: int,
         known: tuple[KnownCombination, ...] = ()) -> tuple[np.ndarray, np.ndarray, float]:
    """(gamma, covariance, rss) for one actuator response (M,): eq. 24 with the cluster
    sandwich; with ``known`` combinations (D, their values g, variances G),
    gamma = D g + Q theta, theta fitted to what they leave, and its covariance grown by
    theirs through its sensitivity S = d theta / d g."""
    phi = reg.design(response[None])[0]
    z = reg.accel
    if not known:
        gamma, rss, a_n, scale = (v[0] for v in _solve(phi[None], z))
        a_inv = np.linalg.inv(a_n * np.outer(scale, scale))
        return gamma, _sandwich(phi, z - phi @ gamma, a_inv, cluster), float(rss)
    d = np.column_stack([k.direction for k in known])
    g = np.array([k.value for k in known])
    g_cov = np.diag([k.variance for k in known])
    size = d.shape[0]
    q = np.linalg.svd(np.eye(size) - d @ d.T)[0][:, : size - d.shape[1]]
    along, rest = phi @ d, phi @ q
    left = z - along @ g
    theta, rss, a_n, scale = (v[0] for v in _solve(rest[None], left))
    a_inv = np.linalg.inv(a_n * np.outer(scale, scale))
    cov_theta = _sandwich(rest, left - rest @ theta, a_inv, cluster)
    sens = -a_inv @ (rest.conj().T @ along).real  # d theta / d g
    k = d.shape[1]
    joint = np.zeros((size, size))
    joint[:k, :k] = g_cov
    joint[k:, :k] = sens @ g_cov
    joint[:k, k:] = joint[k:, :k].T
    joint[k:, k:] = cov_theta + sens @ g_cov @ sens.T
    basis = np.column_stack([d, q])
    return d @ g + q @ theta, basis @ joint @ basis.T, float(rss)


def actuator_jacobian(values_at: Callable[[float, float], np.ndarray],
                      actuator: Actuator) -> np.ndarray:
    """(n, 2) the derivative of a fit's values with respect to the actuator's lag and
    delay: central differences (one-sided at 0), ``values_at(lag, delay)`` the fit."""
    jac = []
    for k, h in enumerate((1e-3, 5e-4)):
        at = (actuator.lag_s, actuator.delay_s)[k]
        ends = (at + h, max(at - h, 0.0))
        values = [values_at(*((end, actuator.delay_s) if k == 0 else (actuator.lag_s, end)))
                  for end in ends]
        jac.append((values[0] - values[1]) / (ends[0] - ends[1]))
    return np.column_stack(jac)


def fit_axis(reg: Regression, actuator: Actuator, cluster: int,
             actuator_cov: np.ndarray | None = None, samples: float = 0.0,
             known: tuple[KnownCombination, ...] = ()) -> AxisFit:
    """eq. 24 on the bins with the cluster sandwich for the bounds and the actuator's
    uncertainty carried in (module docstring, step 5); ``known``: combinations taken
    from other data or from the frame (``KnownCombination``)."""
    response = actuator_response(reg.w, actuator.lag_s, actuator.delay_s)[0]
    gamma, cov, rss = _fit(reg, response, cluster, known)
    if actuator_cov is not None:
        jac = actuator_jacobian(lambda lag, delay: _fit(
            reg, actuator_response(reg.w, lag, delay)[0], cluster, known)[0], actuator)
        cov = cov + jac @ actuator_cov @ jac.T
    energy = float(np.sum(np.abs(reg.accel) ** 2))
    fit_error = math.sqrt(rss / max(samples, 1.0)) if samples else math.nan
    return AxisFit(reg.axis.parameters, gamma, cov, fit_error, reg.w.size,
                   1.0 - rss / energy if energy > 0 else 0.0)


# -- 6. combinations ----------------------------------------------------------------------
@dataclass(frozen=True)
class Combination:
    """A combination of an axis's motor terms: a unit vector over its motor regressors,
    what it is (``"roll"``: the frame's roll torque direction; ``"collective"``: every
    motor together), its value and standard error."""

    name: str
    vector: np.ndarray
    value: float
    sigma: float


def combinations(axis: AxisModel, directions: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The axis's own torque direction first, then the other axes' and the collective,
    orthonormalized over the axis's motor regressors (those that add nothing dropped)."""
    motors = [MOTOR_SIGNALS.index(r) for r in axis.regressors if r in MOTOR_SIGNALS]
    rows = [(axis.axis, np.asarray(directions)[AXES.index(axis.axis), motors])]
    rows += [(a, np.asarray(directions)[AXES.index(a), motors]) for a in AXES if a != axis.axis]
    rows.append((COLLECTIVE, np.ones(len(motors))))
    basis: list[tuple[str, np.ndarray]] = []
    for name, v in rows:
        v = v.astype(float)
        for _, b in basis:
            v = v - (v @ b) * b
        if np.linalg.norm(v) > 1e-6:
            basis.append((name, v / np.linalg.norm(v)))
    return basis


def combination_estimates(axis: AxisModel, fit: AxisFit, directions) -> list[Combination]:
    motor = np.array([r in MOTOR_SIGNALS for r in axis.regressors])
    values, cov = fit.values[motor], fit.covariance[np.ix_(motor, motor)]
    return [Combination(name, v, float(v @ values), math.sqrt(max(float(v @ cov @ v), 0.0)))
            for name, v in combinations(axis, directions)]


COMBINATION_WORDS = {"roll": "the roll part", "pitch": "the pitch part",
                     "yaw": "the yaw part", "collective": "the collective part "
                     "(every motor together)"}


# -- 8. fit quality -----------------------------------------------------------------------
@dataclass(frozen=True)
class FitQuality:
    """How well the model explains one axis on data the fit did not see.

    explained: the held-out share of the angular acceleration explained in the band
    (None: too little data for folds); folds: how many; flatness: the held-out
    residual's spectral flatness (1 white, toward 0 structured)."""

    explained: float | None
    folds: int
    flatness: float | None

    @property
    def explains(self) -> bool:
        if self.explained is None or self.explained >= MIN_EXPLAINED:
            return True
        return self.explained > 0 and self.flatness is not None \
            and self.flatness >= WHITE_FLATNESS

    def describe(self) -> str:
        if self.explained is None:
            return "fit quality unknown (too little data to hold some back)"
        flat = f", residual flatness {self.flatness:.2f}" if self.flatness is not None else ""
        return (f"{100 * self.explained:.0f} % of the angular acceleration explained on "
                f"held-out data ({self.folds} folds){flat}")


def fit_quality(blocks: Blocks, own: np.ndarray, chosen: np.ndarray, band_hz,
                axis: AxisModel, actuator: Actuator) -> FitQuality:
    """Module docstring, step 8: folds of the axis's ``own`` blocks held out in turn,
    each predicted from a fit over the rest of ``chosen`` (every stretch)."""
    order = np.flatnonzero(own)
    folds = min(FOLDS, order.size // 2)
    if folds < 2:
        return FitQuality(None, 0, None)
    parts = np.array_split(order, folds)
    rss = energy = 0.0
    powers = []
    for held in parts:
        train = chosen | own
        train[held] = False
        test = np.zeros_like(chosen)
        test[held] = True
        fit = regression(blocks, train, band_hz, axis)
        seen = regression(blocks, test, band_hz, axis)
        response = actuator_response(fit.w, actuator.lag_s, actuator.delay_s)
        gamma = _solve(fit.design(response), fit.accel)[0][0]
        residual = seen.accel - seen.design(response)[0] @ gamma
        rss += float(np.sum(np.abs(residual) ** 2))
        energy += float(np.sum(np.abs(seen.accel) ** 2))
        powers.append(np.abs(residual) ** 2)
    smoothed = _smooth(np.mean(powers, axis=0)) + 1e-300
    flatness = float(np.exp(np.mean(np.log(smoothed))) / np.mean(smoothed))
    return FitQuality(1.0 - rss / energy if energy > 0 else None, folds, flatness)


# -- 7 and the axis's report --------------------------------------------------------------
@dataclass(frozen=True)
class DampingCheck:
    """The damping as fitted, whether it is unphysical (positive beyond 2 sigma) or
    undetermined (its 2-sigma bound spans it), and the fit without it: its motor terms
    and their relative change (effect_on_motors: name -> (without - with) / |with|)."""

    name: str
    value: float
    sigma: float
    unphysical: bool
    undetermined: bool
    without: AxisFit | None = None
    effect_on_motors: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        if not (self.unphysical or self.undetermined):
            return ""
        what = ("positive beyond its bound: unphysical, dropped" if self.unphysical
                else "its bound spans it: undetermined")
        effect = ", ".join(f"{n} {100 * v:+.1f} %" for n, v in self.effect_on_motors.items())
        return (f"damping {self.name} {self.value:+.3g} ±{2 * self.sigma:.2g} 1/s in closed "
                f"loop, {what}; without it {effect}")


@dataclass(frozen=True)
class AxisIdentification:
    """Everything the identification found of one axis (attached to its
    ``AxisEstimate`` as ``identification``; ``gcs.estimator.verdict`` reads it)."""

    axis: str
    excitation: AxisExcitation
    actuator: Actuator | None
    fit: AxisFit | None = None
    combinations: tuple[Combination, ...] = ()
    damping: DampingCheck | None = None
    quality: FitQuality | None = None
    sign_problems: tuple[str, ...] = ()
    assumed: tuple[str, ...] = ()
    """Combinations no input drove, taken at the symmetric frame's 0 (``ASYMMETRY_PRIOR``)."""

    @property
    def own(self) -> Combination | None:
        """The axis's own torque combination (what its sweeps determine)."""
        return self.combinations[0] if self.combinations else None

    @property
    def undetermined(self) -> tuple[str, ...]:
        """The combinations the data do not determine, in words."""
        own = self.own
        if own is None:
            return ()
        limit = POOR_COMBINATION * abs(own.value)
        return tuple(COMBINATION_WORDS.get(c.name, c.name) for c in self.combinations[1:]
                     if not 2 * c.sigma <= limit)

    def judge(self) -> tuple[str, str]:
        """(status, reason): ``not_excited``, ``unexplained`` (the held-out fit, or the
        torque against the frame's), ``unexcited`` (the axis's own combination
        undetermined) or ``ok``."""
        if not self.excitation.excited:
            return "not_excited", self.excitation.reason
        own = self.own
        if self.fit is None or own is None:
            return "not_excited", "no fit could be made"
        # a model that does not explain what it did not see: its bounds are a symptom
        if self.quality is not None and not self.quality.explains:
            return "unexplained", (f"{self.quality.describe()} (at least "
                                   f"{100 * MIN_EXPLAINED:.0f} % needed, or a white residual)")
        if not 2 * own.sigma <= POOR_COMBINATION * abs(own.value):
            return "unexcited", (
                f"the data determine the {self.axis} torque of the motors only to "
                f"±{100 * 2 * own.sigma / max(abs(own.value), 1e-300):.0f} % (2σ)")
        if own.value <= 0:
            return "unexplained", (f"the motors' {self.axis} effectiveness comes out "
                                   f"against the frame's torque direction")
        return "ok", ""

    def notes(self) -> tuple[str, ...]:
        """What a usable axis's operator should know: undetermined combinations, the
        damping, the fit quality, signs."""
        out = []
        if self.undetermined:
            out.append("undetermined: " + ", ".join(self.undetermined))
        if self.assumed:
            out.append(f"assumed as the symmetric frame's (no input drove it; within "
                       f"±{100 * ASYMMETRY_PRIOR:.0f} % of the {self.axis} part): "
                       + ", ".join(COMBINATION_WORDS.get(c, c) for c in self.assumed))
        if self.damping is not None and self.damping.describe():
            out.append(self.damping.describe())
        if self.sign_problems:
            out.append("against the frame: " + ", ".join(self.sign_problems))
        if self.quality is not None and self.quality.explained is not None:
            out.append(self.quality.describe())
        return tuple(out)


# -- the whole -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Identification:
    """The identification of one record (module docstring): the actuator (identified,
    the prior's, the fixed one, or None when nothing was excited), the fit of the
    actuator, each axis's report, the stretches used, and notes in words."""

    actuator: Actuator | None
    actuator_fit: ActuatorFit | None
    axes: dict[str, AxisIdentification]
    stretches: tuple[tuple[float, float], ...]
    t: float
    notes: tuple[str, ...] = ()

    @property
    def bins_hz(self) -> tuple[float, ...]:
        """Every excited axis's band together, sorted."""
        bins = {f for a in self.axes.values() if a.excitation.excited
                for f in a.excitation.band_hz}
        return tuple(sorted(bins))

    def estimates(self, model: RegressionModel) -> list[AxisEstimate]:
        """One ``AxisEstimate`` per axis of ``model``: the identification's fit with its
        status and report; its sigmas only where the status is ok (a fit the verdict
        does not trust claims no bound, as the live estimators' do not: the report keeps
        them for the analyst)."""
        out = []
        for axis in model.axes:
            report = self.axes[axis.axis]
            status = report.judge()[0]
            fit = report.fit
            if fit is None:
                values = np.zeros(len(axis.parameters))
                sigmas = np.full(len(axis.parameters), np.inf)
                fit_error = math.nan
            else:
                values, sigmas, fit_error = fit.values, fit.sigmas, fit.fit_error
                if status != "ok":
                    sigmas = np.full(len(axis.parameters), np.inf)
            out.append(AxisEstimate(
                axis=axis.axis, t=self.t, parameters=axis.parameters, values=values,
                sigmas=sigmas, status=status, condition=math.nan,
                fit_error=fit_error if math.isfinite(fit_error) else 0.0,
                identification=report))
        return out


def _signs(axis: AxisModel, fit: AxisFit, directions) -> tuple[str, ...]:
    """Motor terms whose sign is against their torque direction beyond 2 sigma."""
    out = []
    row = np.asarray(directions)[AXES.index(axis.axis)]
    for name, r, v, sd in zip(axis.parameters, axis.regressors, fit.values, fit.sigmas,
                              strict=True):
        if r not in MOTOR_SIGNALS:
            continue
        d = row[MOTOR_SIGNALS.index(r)]
        if abs(d) > 1e-9 and v * d < 0 and abs(v) > 2 * sd:
            out.append(f"{name} {v:+.3g}")
    return tuple(out)


def _without_damping(axis: AxisModel) -> AxisModel:
    keep = [i for i, r in enumerate(axis.regressors) if r not in RATE_SIGNALS]
    return AxisModel(axis.axis, axis.output, tuple(axis.regressors[i] for i in keep),
                     tuple(axis.parameters[i] for i in keep))


@dataclass(frozen=True)
class _Data:
    """What an axis is fitted on: the blocks, its own stretches, every excited axis's
    stretches, its band, the actuator (and its covariance), the frame's directions."""

    blocks: Blocks
    own: np.ndarray
    union: np.ndarray
    band: tuple[float, ...]
    actuator: Actuator
    actuator_cov: np.ndarray | None
    directions: np.ndarray
    driven: frozenset[str]
    """The combinations some input from outside the loop drove: the axes with stretches,
    and ``"collective"`` if every motor together was."""

    def fit(self, axis: AxisModel) -> tuple[AxisFit, tuple[str, ...]]:
        """Two stages (module docstring, step 5): the axis's own torque combination from
        its own stretches, where its input drove it; the rest (damping, the other
        combinations, which the other axes' inputs drive) over every stretch with that
        combination held, its uncertainty carried. A combination no input drove is known
        only through the feedback, which biases it: it is taken at the symmetric frame's
        0, within ``ASYMMETRY_PRIOR`` of the axis's own; returns the fit and those
        assumed."""
        blocks, samples = self.blocks, float(self.blocks.counts[self.union].sum())
        own_fit = fit_axis(regression(blocks, self.own, self.band, axis), self.actuator,
                           _cluster_bins(blocks, self.own), self.actuator_cov,
                           float(blocks.counts[self.own].sum()))
        motors = np.array([r in MOTOR_SIGNALS for r in axis.regressors])
        known, assumed = [], []
        for k, (name, vector) in enumerate(combinations(axis, self.directions)):
            direction = np.zeros(len(axis.parameters))
            direction[motors] = vector
            if k == 0:
                value = float(direction @ own_fit.values)
                known.append(KnownCombination(
                    direction, value, float(direction @ own_fit.covariance @ direction)))
            elif name not in self.driven:
                known.append(KnownCombination(direction, 0.0,
                                              (ASYMMETRY_PRIOR * known[0].value) ** 2))
                assumed.append(name)
        fit = fit_axis(regression(blocks, self.union, self.band, axis), self.actuator,
                       _cluster_bins(blocks, self.union), self.actuator_cov, samples,
                       tuple(known))
        return fit, tuple(assumed)


def _damping_check(data: _Data, axis: AxisModel,
                   fit: AxisFit) -> tuple[AxisFit, DampingCheck | None]:
    """Step 7: the damping as fitted, and the fit without it where it is unphysical or
    undetermined; returns the fit to report and the check."""
    damping = [i for i, r in enumerate(axis.regressors) if r in RATE_SIGNALS]
    if not damping:
        return fit, None
    i = damping[0]
    value, sigma = float(fit.values[i]), float(fit.sigmas[i])
    unphysical = value - 2 * sigma > 0
    undetermined = not 2 * sigma < abs(value)
    if not (unphysical or undetermined):
        return fit, DampingCheck(axis.parameters[i], value, sigma, False, False)
    bare = _without_damping(axis)
    without, _ = data.fit(bare)
    with_motors = dict(zip(axis.parameters, fit.values, strict=True))
    effect = {n: (v - with_motors[n]) / abs(with_motors[n]) if with_motors[n] else math.nan
              for n, v in zip(bare.parameters, without.values, strict=True)}
    check = DampingCheck(axis.parameters[i], value, sigma, unphysical, undetermined,
                         without, effect)
    if not unphysical:
        return fit, check
    # dropped: the axis's parameters with the damping at 0, not estimated (sigma inf)
    values = np.zeros(len(axis.parameters))
    cov = np.zeros((len(axis.parameters),) * 2)
    others = [k for k in range(len(axis.parameters)) if k != i]
    values[others] = without.values
    cov[np.ix_(others, others)] = without.covariance
    cov[i, i] = np.inf
    return AxisFit(axis.parameters, values, cov, without.fit_error, without.bins,
                   without.explained), check


def actuator_part(data: _Data, axis: AxisModel, fit: AxisFit,
                  damping: DampingCheck | None) -> np.ndarray | None:
    """The covariance the actuator's uncertainty makes in the reported fit, through both
    stages (the own combination held in the second moves with the actuator too): the
    two-stage fit's derivative with respect to lag and delay, by central differences,
    through the actuator's covariance. None without an actuator covariance."""
    if data.actuator_cov is None:
        return None
    dropped = damping is not None and damping.unphysical
    model = _without_damping(axis) if dropped else axis
    keep = [axis.parameters.index(n) for n in model.parameters]
    jac = np.zeros((len(axis.parameters), 2))
    jac[keep] = actuator_jacobian(lambda lag, delay: replace(
        data, actuator=Actuator(delay, lag), actuator_cov=None).fit(model)[0].values,
        data.actuator)
    return jac @ data.actuator_cov @ jac.T


def identify(tau: np.ndarray, xs: np.ndarray, accel: np.ndarray, sample_period_s: float,
             model: RegressionModel, directions: np.ndarray, *,
             prior: Actuator | None = None, fixed: Actuator | None = None,
             assume_excited: bool = False) -> Identification:
    """Identify a record's actuator and model (module docstring) from its aligned
    samples (``gcs.estimator.preprocess.preprocess_record`` without an actuator).

    directions: the frame's (3, 4) torque directions (``gcs.controller.frames``).
    prior: a configured actuator, used where the data do not determine one; fixed: an
    actuator to use as it is (no identification); assume_excited: the user says an
    input ran throughout (the whole flight is each axis's stretch)."""
    blocks = block_transforms(tau, xs, accel, sample_period_s)
    notes = []
    taken = input_owners(blocks, directions)
    excitation = {a.axis: axis_excitation(blocks, a.axis, directions, assume_excited,
                                          taken[a.axis]) for a in model.axes}
    heave = collective_stretches(blocks, taken[COLLECTIVE])
    # every stretch of an input from outside the loop, a heave input's among them
    stretches = sorted({s for e in excitation.values() if e.stretches for s in e.stretches}
                       | set(heave))
    union = blocks.covering(stretches)
    excited = [a for a in model.axes if excitation[a.axis].excited]
    driven = frozenset([a for a, e in excitation.items() if e.stretches]
                       + ([COLLECTIVE] if heave else []))
    if assume_excited:  # the user says an input drove the motors: every combination
        driven = frozenset((*AXES, COLLECTIVE))
    fit_act = None
    if fixed is not None:
        actuator, actuator_cov = fixed, None
    else:
        # each axis where its own input drove it: feedback elsewhere would bias the phase
        regressions = [regression(blocks, blocks.covering(excitation[a.axis].stretches),
                                  excitation[a.axis].band_hz, a) for a in excited]
        fit_act = identify_actuator(regressions)
        determined = fit_act is not None and fit_act.determined
        if determined:
            actuator, actuator_cov = fit_act.actuator, fit_act.covariance
        elif fit_act is not None:
            actuator = prior if prior is not None else Actuator()
            actuator_cov = np.diag([PRIOR_SD_S**2, PRIOR_SD_S**2])
            notes.append(f"the data do not determine the actuator (lag ±"
                         f"{2e3 * fit_act.actuator.lag_sd_s:.0f} ms, delay ±"
                         f"{2e3 * fit_act.actuator.delay_sd_s:.0f} ms at 2σ: a band too low to "
                         f"see the motors' roll-off); "
                         + ("the configured one is used" if prior is not None
                            else "none is compensated")
                         + f", its uncertainty ({1e3 * PRIOR_SD_S:g} ms) carried into the terms")
        else:
            actuator, actuator_cov = prior, None
            notes.append("nothing excited: the actuator could not be identified"
                         + (" (the configured one is used)" if prior is not None else ""))
    axes = {}
    for axis in model.axes:
        ex = excitation[axis.axis]
        if not ex.excited or actuator is None:
            axes[axis.axis] = AxisIdentification(axis.axis, ex, actuator)
            continue
        data = _Data(blocks, blocks.covering(ex.stretches), union, ex.band_hz, actuator,
                     actuator_cov, directions, driven)
        fit, assumed = data.fit(axis)
        fit, damping = _damping_check(data, axis, fit)
        fit = replace(fit, carried=actuator_part(data, axis, fit, damping))
        axes[axis.axis] = AxisIdentification(
            axis.axis, ex, actuator, fit, tuple(combination_estimates(axis, fit, directions)),
            damping, fit_quality(blocks, blocks.covering(ex.stretches), union, ex.band_hz,
                                 axis, actuator),
            _signs(axis, fit, directions), assumed)
    t_end = float(tau[-1]) if tau.size else 0.0
    return Identification(actuator, fit_act, axes, tuple(stretches), t_end, tuple(notes))
