"""Test inputs flown through the vehicle's feedback loop: a pilot's frequency sweeps and
doublets, and an autopilot's own chirp (ArduCopter's SYSTEMID mode).

Our multisine is added to the motor commands (``gcs.sim.firmware``); flight-test teams
identifying a real vehicle do not have that: a pilot flies frequency sweeps and doublets
on the sticks (CIFER practice: Tischler & Remple, *Aircraft and Rotorcraft System
Identification*, ch. 5), or the autopilot adds a chirp to one of its loops' targets. The
input then reaches the motors through the controller, shaped by it, and the feedback
answers the vehicle's response as well: the data are closed-loop.

Each input is a signal ``s(t)`` on one axis at a time (``INPUT_AXES``: roll, pitch, yaw,
and heave, all four motors together), entering at an injection point (``INJECTIONS``)
of the NDI (``gcs.controller.ndi``, eqs. 8-10), whose virtual input is
``v = Kd (rate target - rate) + Kp (attitude target - attitude) + ...``:

=================  =====================================  ==============================
injection          attitude target, rate target           as flown by
=================  =====================================  ==============================
``attitude``       ``+ s``, ``+ ds/dt`` (feed-forward)    a pilot in a stabilized mode;
                                                          SYSTEMID "input" axes 1-2
``attitude_no_ff`` ``+ s``, unchanged                     SYSTEMID "recovery" axes 4-5
``rate``           ``+ integral of s``, ``+ s``           a pilot in a rate (acro) mode;
                                                          SYSTEMID axis 3 (yaw input)
``rate_no_ff``     ``+ integral of s``, unchanged         SYSTEMID axis 6
``rate_target``    unchanged, ``+ s``                     SYSTEMID rate axes 7-9: the
                                                          attitude loop still holds
``mixer``          unchanged; ``s`` (a fraction of full   SYSTEMID mixer axes 10-12:
                   authority) added to the motors         past the controller, which
                   in the axis's torque direction         still answers the response
=================  =====================================  ==============================

Units of ``s``: rad for the attitude injections, rad/s for the rate ones, a fraction of
``MIXER_FULL_SCALE_US`` for the mixer.

Heave has no attitude to target; its injections (``HEAVE_INJECTIONS``):

=================  =====================================  ==============================
``collective``     ``s`` (us) added to the collective     a pilot's throttle stick, on
                   the altitude hold computes, before     top of the altitude hold,
                   the NDI's mixer and its limits         which answers the climb it
                                                          makes (closed loop)
``mixer``          ``s`` (a fraction of the thrust        SYSTEMID axis 13, mixer
                   range, ``MIXER_THRUST_FULL_SCALE_US``) thrust: ArduCopter adds it to
                   added to every motor                   the throttle (0-1) it mixes
=================  =====================================  ==============================

A pilot's sweep or doublets on heave enter at ``collective`` whatever the sticks'
injection, except ``mixer``, where heave is the mixer's thrust too
(``heave_injection``). For an X frame every motor serves every axis, and each
axis's effectiveness per motor is only pinned down when all four combinations of the
motors (roll, pitch, yaw and the collective) are driven from outside the loop: heave
is the fourth.

The kinds (frozen settings; ``program(rng)`` realises one flight of them, seeded):

- ``PilotSweep``: a frequency sweep as a pilot flies it, axis by axis with pauses: a few
  whole cycles at each of log-spaced frequencies across the band, low to high, each
  cycle's period and amplitude a little off (a hand is not a signal generator). The
  amplitude is the target's peak *rate* (rad/s): a pilot keeps the motion about as brisk
  at every frequency, so on an attitude injection the angle shrinks as ``1 / (2 pi f)``
  (capped at ``max_angle_rad``). On heave it is the throttle's travel (us of
  collective), the same at every frequency: a few tens of us, as a pilot's throttle
  sweep moves the vehicle some centimetres up and down.
- ``Doublets``: 3-2-1-1 (pulses of 3, 2, 1, 1 widths, alternating sign) or plain
  doublets, repeated on each axis with pauses, alternately starting up and down, with
  the stick's travel time as ramps and the same irregularity.
- ``SystemIdChirp``: ArduCopter's SYSTEMID waveform, parameter for parameter (SID_AXIS,
  SID_MAGNITUDE in deg, deg/s or 0-1 (mixer axes 10-12: of full authority; 13: of the
  thrust range), SID_F_START_HZ, SID_F_STOP_HZ, SID_T_FADE_IN,
  SID_T_REC, SID_T_FADE_OUT): after a 1 s delay, two cycles at the start frequency,
  then an exponential sweep to the stop frequency, under a raised-cosine fade in and out
  over the recording time ``SID_T_REC``. One run per SID_AXIS listed, with pauses.

A program (``InputProgram``) is the list of its segments; the firmware evaluates it at
its own tick times, so the same program flies the same at any loop rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.controller.mixer import DEFAULT_LIMITS
from gcs.estimator.model import AXES

HEAVE = "heave"
INPUT_AXES = (*AXES, HEAVE)
"""The axes a test input flies: the three rotations, and heave (the collective: all
four motors together)."""
INJECTIONS = ("attitude", "attitude_no_ff", "rate", "rate_no_ff", "rate_target", "mixer")
"""Where a rotation's input enters (a stick's, or SYSTEMID's)."""
HEAVE_INJECTIONS = ("collective", "mixer")
"""Where a heave input enters: the collective the altitude hold computes (a pilot's
throttle, us) or the mixer's thrust (SYSTEMID axis 13, a fraction of the thrust range)."""
MIXER_FULL_SCALE_US = 500.0
"""A mixer input of 1 moves the axis's motors by this much (half the command range),
each by its share of the frame's torque direction."""
MIXER_THRUST_FULL_SCALE_US = DEFAULT_LIMITS.span_us
"""A mixer thrust of 1 moves every motor by this much: the whole command range, as
ArduCopter's throttle 0-1 spans its motors' (without its thrust linearisation)."""
HEAVE_AMPLITUDE_US = 30.0
"""A pilot's throttle travel on heave when none is given: us of collective (a sweep's
peak, a doublet's level); at the mixer, the same as a fraction of the thrust range."""
DERIVATIVE_STEP_S = 1e-4
"""Half-width of the central difference giving the rate feed-forward ``ds/dt``."""

_ATTITUDE_LIKE = ("attitude", "attitude_no_ff")


def _check_axes(axes: tuple[str, ...]) -> tuple[str, ...]:
    axes = tuple(axes)
    if not axes or any(a not in INPUT_AXES for a in axes) or len(set(axes)) != len(axes):
        raise ValueError(f"axes must be distinct names out of {INPUT_AXES}, got {axes}")
    return axes


def heave_injection(injection: str) -> str:
    """Where a pilot's heave enters when the sticks enter at ``injection``: the mixer's
    thrust with the mixer, else the collective (the throttle stick)."""
    return "mixer" if injection == "mixer" else "collective"


def _heave_unit(injection: str) -> float:
    """``HEAVE_AMPLITUDE_US`` in the heave injection's units (us, or a fraction)."""
    if heave_injection(injection) == "mixer":
        return HEAVE_AMPLITUDE_US / MIXER_THRUST_FULL_SCALE_US
    return HEAVE_AMPLITUDE_US


def _per_axis(value, name: str, injection: str) -> tuple[float, float, float, float]:
    """One value per input axis (roll, pitch, yaw, heave): one for the three rotations,
    three (roll, pitch, yaw) or four. Heave's, when not given, is a pilot's throttle
    (``HEAVE_AMPLITUDE_US``), never a rotation's value in other units."""
    a = np.array(value, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.size == 3:
        a = np.append(a, _heave_unit(injection))
    if a.shape != (4,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be one value >= 0 (roll, pitch, yaw), three "
                         "(roll, pitch, yaw) or four (roll, pitch, yaw, heave)")
    return tuple(float(v) for v in a)  # type: ignore[return-value]


def _check_injection(injection: str, axis: str | None = None) -> None:
    """A rotation's injection (``INJECTIONS``), or heave's (``HEAVE_INJECTIONS``)."""
    allowed = HEAVE_INJECTIONS if axis == HEAVE else INJECTIONS
    if injection not in allowed:
        which = "heave's" if axis == HEAVE else "injection"
        raise ValueError(f"{which} must be one of {allowed}, got {injection!r}")


def _check_pilot_input(settings) -> None:
    """What a pilot's input (a sweep, doublets) has in common, checked and normalised
    in place: its axes, amplitude per axis, injection, irregularity and pauses."""
    object.__setattr__(settings, "axes", _check_axes(settings.axes))
    _check_injection(settings.injection)
    object.__setattr__(settings, "amplitude", _per_axis(settings.amplitude, "amplitude",
                                                        settings.injection))
    if not (0 <= settings.irregularity <= 0.5 and settings.pause_s >= 0):
        raise ValueError("irregularity must be in [0, 0.5] and pause_s >= 0")


# -- a realised program --------------------------------------------------------------


@dataclass(frozen=True)
class Segment:
    """One axis's input from ``start_s`` (program time) for ``duration_s``, in its
    injection's units (``unit``).

    The signal is ``amplitude * sin(2 pi (t - t0) / period)`` over whole cycles
    (``cycles``: rows (t0, period, amplitude), program time), or the piecewise-linear
    curve through ``knots`` ((t, value) rows), or the SYSTEMID waveform of ``chirp``.
    Zero outside ``[start_s, start_s + duration_s)``.
    """

    axis: str
    injection: str
    start_s: float
    duration_s: float
    label: str
    cycles: np.ndarray | None = None
    knots: np.ndarray | None = None
    chirp: SystemIdWaveform | None = None

    def __post_init__(self) -> None:
        if self.axis not in INPUT_AXES:
            raise ValueError(f"axis must be one of {INPUT_AXES}")
        _check_injection(self.injection, self.axis)
        if not (self.duration_s > 0 and math.isfinite(self.start_s)):
            raise ValueError("a segment needs a finite start and a positive duration")
        if sum(x is not None for x in (self.cycles, self.knots, self.chirp)) != 1:
            raise ValueError("a segment is made of cycles, knots or a chirp: exactly one")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    @property
    def unit(self) -> str:
        """The signal's unit: rad, rad/s, us (of collective) or a mixer fraction."""
        if self.injection == "mixer":
            return "thrust range fraction" if self.axis == HEAVE else "mixer fraction"
        if self.injection == "collective":
            return "us"
        return "rad" if self.injection in _ATTITUDE_LIKE else "rad/s"

    def value(self, t: float) -> float:
        """The signal at program time ``t``."""
        if not self.start_s <= t < self.end_s:
            return 0.0
        if self.cycles is not None:
            k = int(np.searchsorted(self.cycles[:, 0], t, side="right")) - 1
            if k < 0:
                return 0.0
            t0, period, amplitude = self.cycles[k]
            if t - t0 >= period:
                return 0.0
            return float(amplitude * math.sin(2.0 * math.pi * (t - t0) / period))
        if self.knots is not None:
            return float(np.interp(t, self.knots[:, 0], self.knots[:, 1]))
        assert self.chirp is not None
        return self.chirp.value(t - self.start_s)

    def describe(self) -> dict:
        """The segment as JSON (for a flight's truth file)."""
        out = {"axis": self.axis, "injection": self.injection, "label": self.label,
               "start_s": self.start_s, "duration_s": self.duration_s, "unit": self.unit}
        if self.cycles is not None:
            freqs = 1.0 / self.cycles[:, 1]
            out.update(cycles=int(self.cycles.shape[0]), f_min_hz=float(freqs.min()),
                       f_max_hz=float(freqs.max()),
                       amplitude_range=[float(self.cycles[:, 2].min()),
                                        float(self.cycles[:, 2].max())])
        if self.chirp is not None:
            out.update(self.chirp.describe())
        if self.knots is not None:
            out.update(peak=float(np.max(np.abs(self.knots[:, 1]))))
        return out


@dataclass(frozen=True)
class InputProgram:
    """The segments of one flight of a test input, in program time (0 = its start)."""

    segments: tuple[Segment, ...]
    kind: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "segments", tuple(self.segments))
        ends = [s.end_s for s in self.segments]
        if not self.segments or min(s.start_s for s in self.segments) < 0:
            raise ValueError("a program has segments, none before its start")
        object.__setattr__(self, "_duration", max(ends))

    @property
    def duration_s(self) -> float:
        return self._duration  # type: ignore[attr-defined]

    def active(self, t: float) -> Segment | None:
        """The segment flying at program time ``t`` (one at a time), or None."""
        for s in self.segments:
            if s.start_s <= t < s.end_s:
                return s
        return None

    def describe(self) -> list[dict]:
        return [s.describe() for s in self.segments]


# -- the kinds -----------------------------------------------------------------------


def _irregular(rng: np.random.Generator, spread: float, n: int) -> np.ndarray:
    """n factors around 1 with a pilot's spread: lognormal, kept within 1 +- 2.5 spread."""
    if spread == 0:
        return np.ones(n)
    f = np.exp(spread * rng.standard_normal(n))
    return np.clip(f, 1.0 / (1.0 + 2.5 * spread), 1.0 + 2.5 * spread)


@dataclass(frozen=True)
class PilotSweep:
    """A pilot's frequency sweep, axis by axis (see the module docstring).

    axes:             flown in this order, one at a time, out of ``INPUT_AXES``
                      (``(*AXES, "heave")`` for the four combinations of the motors).
    band_hz:          (lowest, highest) frequency, Hz.
    frequencies:      how many log-spaced frequencies across the band.
    cycles:           whole cycles flown at each frequency.
    amplitude:        per axis (roll, pitch, yaw[, heave]): the target's peak rate, rad/s,
                      or the mixer fraction for the mixer injection; heave's is the
                      throttle's peak, us of collective (``HEAVE_AMPLITUDE_US`` when only
                      three are given), a fraction of the thrust range at the mixer.
    injection:        where the stick enters (``INJECTIONS``): ``rate`` (acro) by default;
                      heave enters at ``heave_injection(injection)``.
    irregularity:     the pilot's spread: each cycle's amplitude varies by about this
                      fraction (lognormal), its period by half as much.
    pause_s:          hover between axes (and before the first).
    max_angle_rad:    an attitude injection's angle never exceeds this.
    """

    axes: tuple[str, ...] = AXES
    band_hz: tuple[float, float] = (0.5, 8.0)
    frequencies: int = 9
    cycles: int = 3
    amplitude: tuple[float, float, float] = (0.5, 0.5, 0.08)
    injection: str = "rate"
    irregularity: float = 0.2
    pause_s: float = 3.0
    max_angle_rad: float = 0.3

    kind = "sweep"

    def __post_init__(self) -> None:
        _check_pilot_input(self)
        lo, hi = (float(v) for v in self.band_hz)
        object.__setattr__(self, "band_hz", (lo, hi))
        if not (0 < lo <= hi and math.isfinite(hi)):
            raise ValueError(f"band_hz must be 0 < low <= high, got {self.band_hz}")
        if not (isinstance(self.frequencies, int) and self.frequencies >= 1
                and isinstance(self.cycles, int) and self.cycles >= 1):
            raise ValueError("frequencies and cycles must be whole numbers >= 1")
        if not self.max_angle_rad > 0:
            raise ValueError("max_angle_rad must be > 0")
        if lo == hi and self.frequencies > 1:
            raise ValueError("a band of one frequency takes frequencies=1")

    def frequencies_hz(self) -> np.ndarray:
        lo, hi = self.band_hz
        return lo * (hi / lo) ** np.linspace(0.0, 1.0, self.frequencies) \
            if self.frequencies > 1 else np.array([lo])

    def program(self, rng: np.random.Generator) -> InputProgram:
        segments = []
        t = self.pause_s
        spread = self.irregularity
        for axis in self.axes:
            rate_amp = self.amplitude[INPUT_AXES.index(axis)]
            if rate_amp == 0:
                continue
            freqs = np.repeat(self.frequencies_hz(), self.cycles)
            periods = 1.0 / freqs * _irregular(rng, 0.5 * spread, freqs.size)
            amps = rate_amp * _irregular(rng, spread, freqs.size)
            heave = axis == HEAVE
            if self.injection in _ATTITUDE_LIKE and not heave:  # as brisk: angle = rate / w
                amps = np.minimum(amps * periods / (2.0 * math.pi), self.max_angle_rad)
            starts = t + np.concatenate(([0.0], np.cumsum(periods)[:-1]))
            duration = float(periods.sum())
            injection = heave_injection(self.injection) if heave else self.injection
            segments.append(Segment(axis, injection, t, duration, "sweep",
                                    cycles=np.column_stack([starts, periods, amps])))
            t += duration + self.pause_s
        return InputProgram(tuple(segments), self.kind)


DOUBLET_SHAPES = {"3211": (3, 2, 1, 1), "doublet": (1, 1)}


@dataclass(frozen=True)
class Doublets:
    """3-2-1-1 or plain doublets, repeated on each axis (see the module docstring).

    shape:       ``"3211"`` (pulses of 3, 2, 1 and 1 widths) or ``"doublet"`` (1, 1);
                 signs alternate pulse to pulse.
    pulse_s:     the unit width, s (a 3-2-1-1 of 0.15 s lasts 1.05 s and puts its power
                 at about 0.3-3 Hz; halve it to reach twice as high).
    amplitude:   per axis (roll, pitch, yaw[, heave]), in the injection's units (rad,
                 rad/s or mixer fraction); heave's in us of collective
                 (``HEAVE_AMPLITUDE_US`` when only three are given) or, at the mixer, a
                 fraction of the thrust range.
    repeats:     per axis, alternately starting up and down.
    edge_s:      the stick's travel time from one level to the next.
    """

    axes: tuple[str, ...] = AXES
    shape: str = "3211"
    pulse_s: float = 0.15
    amplitude: tuple[float, float, float] = (0.4, 0.4, 0.08)
    injection: str = "rate"
    repeats: int = 4
    irregularity: float = 0.15
    edge_s: float = 0.04
    pause_s: float = 2.0

    kind = "doublet"

    def __post_init__(self) -> None:
        _check_pilot_input(self)
        if self.shape not in DOUBLET_SHAPES:
            raise ValueError(f"shape must be one of {tuple(DOUBLET_SHAPES)}")
        if not (self.pulse_s > 0 and 0 <= self.edge_s < self.pulse_s):
            raise ValueError("pulse_s > 0 and 0 <= edge_s < pulse_s")
        if not (isinstance(self.repeats, int) and self.repeats >= 1):
            raise ValueError("repeats must be a whole number >= 1")

    def program(self, rng: np.random.Generator) -> InputProgram:
        widths = np.array(DOUBLET_SHAPES[self.shape], dtype=float)
        signs = np.where(np.arange(widths.size) % 2 == 0, 1.0, -1.0)
        segments = []
        t = self.pause_s
        for axis in self.axes:
            amp = self.amplitude[INPUT_AXES.index(axis)]
            if amp == 0:
                continue
            injection = heave_injection(self.injection) if axis == HEAVE else self.injection
            for k in range(self.repeats):
                pulses = widths * self.pulse_s * _irregular(rng, 0.5 * self.irregularity,
                                                            widths.size)
                levels = amp * signs * (-1.0) ** k * _irregular(rng, self.irregularity,
                                                                widths.size)
                knots = [(0.0, 0.0)]
                edge = self.edge_s
                at = 0.0
                for width, level in zip(pulses, levels, strict=True):
                    knots += [(at + edge, level), (at + width, level)]
                    at += width
                knots.append((at + edge, 0.0))
                rows = np.array(knots)
                rows[:, 0] += t
                duration = at + edge
                segments.append(Segment(axis, injection, t, duration, self.shape,
                                        knots=rows))
                t += duration + self.pause_s
        return InputProgram(tuple(segments), self.kind)


# -- ArduCopter's SYSTEMID mode ------------------------------------------------------

SID_DELAY_S = 1.0
"""SYSTEMID waits this long after the mode starts before the waveform begins."""
SID_AXES = {
    1: ("roll", "attitude"), 2: ("pitch", "attitude"), 3: ("yaw", "rate"),
    4: ("roll", "attitude_no_ff"), 5: ("pitch", "attitude_no_ff"), 6: ("yaw", "rate_no_ff"),
    7: ("roll", "rate_target"), 8: ("pitch", "rate_target"), 9: ("yaw", "rate_target"),
    10: ("roll", "mixer"), 11: ("pitch", "mixer"), 12: ("yaw", "mixer"),
    13: (HEAVE, "mixer"),
}
"""SID_AXIS values and where SYSTEMID adds its waveform. 13 is "mixer thrust": ArduCopter
adds the waveform (0-1) to the throttle it hands its mixer, here a fraction of
``MIXER_THRUST_FULL_SCALE_US`` on every motor, past the controller (the altitude hold
still answers the climb it makes). The position axes 14-19 are not flown here."""
SID_DEFAULT_MAGNITUDE = {1: 2.0, 2: 2.0, 3: 4.0, 4: 2.0, 5: 2.0, 6: 4.0, 7: 25.0, 8: 25.0,
                         9: 4.0, 10: 0.04, 11: 0.04, 12: 0.1, 13: 0.03}
"""SID_MAGNITUDE per SID_AXIS when none is given (ArduCopter's one default, 15, does not
suit every axis's units): each flies the paper's vehicle through the 0.5-8 Hz chirp
without a motor at its limit, tilting it 2-6 deg (attitude, rate, roll and pitch mixer
axes) or moving it +-5 cm (13: 30 us on every motor)."""
_SID_UNIT = {"attitude": math.radians(1.0), "attitude_no_ff": math.radians(1.0),
             "rate": math.radians(1.0), "rate_no_ff": math.radians(1.0),
             "rate_target": math.radians(1.0), "mixer": 1.0}
"""SID_MAGNITUDE's units (deg, deg/s, 0-1) in the injection's (rad, rad/s, 0-1); by the
injection alone, so the mixer's thrust (13) is 0-1 as its torques are."""


@dataclass(frozen=True)
class SystemIdWaveform:
    """One SYSTEMID run's waveform, time from the mode's start (its 1 s delay first).

    window w(t): 0 -> 1 as ``0.5 - 0.5 cos(pi t / T_in)`` over the fade in, 1, then
    1 -> 0 over the last ``T_out`` of ``T_rec``; with ``w0 = 2 pi f_start``,
    ``t_c = 2 / f_start`` (two cycles) and ``B = ln(f_stop / f_start)``:

        s = w M sin(w0 (t - t_c))                                   t <= t_c
        s = w M sin(w0 (T_rec - t_c) / B (exp(B (t - t_c) / (T_rec - t_c)) - 1))
                                                                     t_c < t <= T_rec

    (instantaneous frequency ``f_start exp(B (t - t_c) / (T_rec - t_c))``, reaching
    f_stop at T_rec). ``magnitude`` is in the injection's units.
    """

    magnitude: float
    f_start_hz: float
    f_stop_hz: float
    t_fade_in_s: float
    t_rec_s: float
    t_fade_out_s: float

    def __post_init__(self) -> None:
        if not (self.f_start_hz > 0 and self.f_stop_hz > 0 and self.t_fade_in_s >= 0
                and self.t_rec_s > 0 and self.t_fade_out_s >= 0):
            raise ValueError("SystemIdChirp: frequencies and SID_T_REC must be positive, "
                             "the fade times >= 0 (SYSTEMID's 'Parameter Error')")
        if self.t_rec_s <= 2.0 / self.f_start_hz:
            raise ValueError(f"SID_T_REC ({self.t_rec_s:g} s) must exceed the two cycles at "
                             f"SID_F_START_HZ ({2.0 / self.f_start_hz:g} s)")
        if self.t_fade_in_s + self.t_fade_out_s > self.t_rec_s:
            raise ValueError("SID_T_FADE_IN + SID_T_FADE_OUT must fit in SID_T_REC")
        if not (math.isfinite(self.magnitude) and self.magnitude >= 0):
            raise ValueError("SID_MAGNITUDE must be a number >= 0")

    @property
    def duration_s(self) -> float:
        return SID_DELAY_S + self.t_rec_s

    def frequency_hz(self, t: float) -> float:
        """The waveform's instantaneous frequency at ``t`` after the mode's start."""
        time = t - SID_DELAY_S
        t_c = 2.0 / self.f_start_hz
        if time <= t_c:
            return self.f_start_hz
        b = math.log(self.f_stop_hz / self.f_start_hz)
        span = min(time, self.t_rec_s) - t_c
        return self.f_start_hz * math.exp(b * span / (self.t_rec_s - t_c))

    def value(self, t: float) -> float:
        time = t - SID_DELAY_S
        if time <= 0.0 or time > self.t_rec_s:
            return 0.0
        if time <= self.t_fade_in_s:
            window = 0.5 - 0.5 * math.cos(math.pi * time / self.t_fade_in_s)
        elif time <= self.t_rec_s - self.t_fade_out_s:
            window = 1.0
        else:
            window = 0.5 - 0.5 * math.cos(
                math.pi * (time - (self.t_rec_s - self.t_fade_out_s)) / self.t_fade_out_s
                + math.pi)
        w0 = 2.0 * math.pi * self.f_start_hz
        t_c = 2.0 / self.f_start_hz
        if time <= t_c:
            phase = w0 * (time - t_c)
        else:
            b = math.log(self.f_stop_hz / self.f_start_hz)
            span = self.t_rec_s - t_c
            phase = (w0 * span / b * math.expm1(b * (time - t_c) / span) if b != 0
                     else w0 * (time - t_c))
        return window * self.magnitude * math.sin(phase)

    def describe(self) -> dict:
        return {"f_start_hz": self.f_start_hz, "f_stop_hz": self.f_stop_hz,
                "t_fade_in_s": self.t_fade_in_s, "t_rec_s": self.t_rec_s,
                "t_fade_out_s": self.t_fade_out_s, "magnitude": self.magnitude}


@dataclass(frozen=True)
class SystemIdChirp:
    """ArduCopter's SYSTEMID mode, one run per ``sid_axis`` entry (see the module
    docstring); parameters as ArduCopter names them, except that the frequency band
    defaults to the identification band (ArduCopter's SID_F_STOP_HZ default is 40 Hz,
    its SID_T_FADE_IN 15 s and SID_T_REC 70 s, for a slower, longer test).

    sid_axis:       SID_AXIS of each run, flown in order (``SID_AXES``).
    sid_magnitude:  SID_MAGNITUDE of each run (one for all, or one per run): deg for the
                    attitude axes, deg/s for the rate axes, 0-1 for the mixer axes (of
                    full authority for 10-12, of the thrust range for 13: 0.03 is 30 us
                    on every motor); None: ``SID_DEFAULT_MAGNITUDE`` of each run's axis.
    pause_s:        hover between runs (and before the first).
    """

    sid_axis: tuple[int, ...] = (7, 8, 9)
    sid_magnitude: tuple[float, ...] | None = None
    sid_f_start_hz: float = 0.5
    sid_f_stop_hz: float = 8.0
    sid_t_fade_in: float = 3.0
    sid_t_rec: float = 30.0
    sid_t_fade_out: float = 2.0
    pause_s: float = 3.0

    kind = "chirp"

    def __post_init__(self) -> None:
        axes = tuple(int(a) for a in np.atleast_1d(self.sid_axis))
        if not axes or any(a not in SID_AXES for a in axes):
            raise ValueError(f"SID_AXIS must be among {sorted(SID_AXES)}, got {axes}")
        object.__setattr__(self, "sid_axis", axes)
        mags = (tuple(SID_DEFAULT_MAGNITUDE[a] for a in axes) if self.sid_magnitude is None
                else tuple(float(m) for m in np.atleast_1d(self.sid_magnitude)))
        if len(mags) == 1:
            mags *= len(axes)
        if len(mags) != len(axes):
            raise ValueError("SID_MAGNITUDE: one value, or one per SID_AXIS run")
        object.__setattr__(self, "sid_magnitude", mags)
        if self.pause_s < 0:
            raise ValueError("pause_s must be >= 0")
        for magnitude in mags:  # refuses what SYSTEMID would (its "Parameter Error")
            self._waveform(magnitude, "rate")

    def _waveform(self, magnitude: float, injection: str) -> SystemIdWaveform:
        return SystemIdWaveform(magnitude * _SID_UNIT[injection], self.sid_f_start_hz,
                                self.sid_f_stop_hz, self.sid_t_fade_in, self.sid_t_rec,
                                self.sid_t_fade_out)

    def program(self, rng: np.random.Generator) -> InputProgram:  # noqa: ARG002 (exact)
        segments = []
        t = self.pause_s
        for code, magnitude in zip(self.sid_axis, self.sid_magnitude, strict=True):
            axis, injection = SID_AXES[code]
            waveform = self._waveform(magnitude, injection)
            segments.append(Segment(axis, injection, t, waveform.duration_s,
                                    f"SID_AXIS={code}", chirp=waveform))
            t += waveform.duration_s + self.pause_s
        return InputProgram(tuple(segments), self.kind)


TestInput = PilotSweep | Doublets | SystemIdChirp
"""A test input flown through the feedback loop."""


# -- what the firmware adds to its setpoint ------------------------------------------


@dataclass
class SetpointOffsets:
    """What a test input adds this tick, per axis (roll, pitch, yaw): to the attitude
    target (rad), to the rate target (rad/s), and to the mixer (a fraction of full
    authority); for heave, to the collective (us) or the mixer's thrust (a fraction of
    the thrust range). ``signal`` is ``s`` itself per input axis (roll, pitch, yaw,
    heave), in its injection's units."""

    attitude_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mixer: np.ndarray = field(default_factory=lambda: np.zeros(3))
    collective_us: float = 0.0
    mixer_thrust: float = 0.0
    signal: np.ndarray = field(default_factory=lambda: np.zeros(len(INPUT_AXES)))


class InputPlayer:
    """Plays programs of a ``TestInput`` against the firmware's clock: ``start(t)`` at
    program time 0, then ``offsets(t)`` once per tick. With ``repeat``, a new flight of
    the input (a fresh realisation) follows each one; otherwise it flies once.

    The ``rate`` injections' attitude target is the running (trapezoidal) integral of
    ``s`` over the ticks, as an autopilot integrates a rate stick into its attitude
    target. Off the rate stick the pilot levels the vehicle again: the integral decays
    with ``RELEVEL_TIME_S`` (the sweeps' whole cycles integrate to zero anyway; a
    3-2-1-1 with irregular pulses does not)."""

    RELEVEL_TIME_S = 1.0

    def __init__(self, test_input: TestInput, rng: np.random.Generator,
                 repeat: bool = True) -> None:
        self.test_input = test_input
        self._rng = rng
        self.repeat = repeat
        self.programs: list[tuple[float, InputProgram]] = []
        """(start time, program) of every flight of the input so far."""
        self.finished = False
        self.reset()

    @property
    def started(self) -> bool:
        return bool(self.programs)

    def start(self, t: float) -> None:
        """Fly a new realisation of the input from ``t`` (its program time 0)."""
        self.programs.append((t, self.test_input.program(self._rng)))
        self.finished = False

    def reset(self) -> None:
        """Forget the integrated attitude target (the vehicle disarmed or landed)."""
        self._integral = np.zeros(3)
        self._rate_prev = np.zeros(3)
        self._t_prev: float | None = None

    def _segment_at(self, t: float) -> tuple[Segment | None, float]:
        start, program = self.programs[-1]
        if not self.finished and t - start >= program.duration_s:
            if self.repeat:
                self.start(start + program.duration_s)
                start, program = self.programs[-1]
            else:
                self.finished = True
        if self.finished:
            return None, 0.0
        return program.active(t - start), t - start

    def offsets(self, t: float) -> SetpointOffsets | None:
        """This tick's offsets, or None when no input is flying (nothing to add)."""
        if not self.programs:
            return None
        segment, tau = self._segment_at(t)
        out = SetpointOffsets()
        rate_stick = np.zeros(3)
        if segment is not None and segment.axis == HEAVE:
            s = segment.value(tau)
            out.signal[INPUT_AXES.index(HEAVE)] = s
            if segment.injection == "collective":
                out.collective_us = s
            else:
                out.mixer_thrust = s
        elif segment is not None:
            k = AXES.index(segment.axis)
            s = segment.value(tau)
            out.signal[k] = s
            injection = segment.injection
            if injection in _ATTITUDE_LIKE:
                out.attitude_rad[k] = s
            if injection == "attitude":  # the feed-forward: the target's own rate
                h = DERIVATIVE_STEP_S
                out.rates_rad_s[k] = (segment.value(tau + h) - segment.value(tau - h)) / (2 * h)
            if injection in ("rate", "rate_target"):
                out.rates_rad_s[k] = s
            if injection in ("rate", "rate_no_ff"):
                rate_stick[k] = s
            if injection == "mixer":
                out.mixer[k] = s
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        if 0.0 < dt <= 0.1:
            self._integral = self._integral + 0.5 * dt * (rate_stick + self._rate_prev)
            off_stick = (rate_stick == 0) & (self._rate_prev == 0)
            self._integral[off_stick] *= math.exp(-dt / self.RELEVEL_TIME_S)
        self._t_prev, self._rate_prev = t, rate_stick
        if self.finished and not np.any(np.abs(self._integral) > 1e-9):
            return None
        out.attitude_rad = out.attitude_rad + self._integral
        return out
