"""``gcs sim``'s vehicle options: which vehicle it simulates (``gcs.sim.vehicles``).

Without any of them it is the paper's vehicle exactly, hovering until the operator
switches the multisine on (``--excite`` switches it on from the start). With them it is
another vehicle: its motors' lag and delay, its loop/IMU/telemetry rate, its frame and
effectiveness, and how it is excited (a pilot's sweeps or doublets, ArduCopter's
SYSTEMID chirp, our multisine, or nothing).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from gcs.sim.inputs import (
    DOUBLET_SHAPES,
    HEAVE_AMPLITUDE_US,
    INJECTIONS,
    INPUT_AXES,
    SID_AXES,
    SID_DEFAULT_MAGNITUDE,
    Doublets,
    PilotSweep,
    SystemIdChirp,
)
from gcs.sim.vehicles import (
    EXCITATION_KINDS,
    RATE_RANGE_HZ,
    Hover,
    Multisine,
    VehicleDescription,
    base_truth,
)


def _floats(text: str, name: str, count: tuple[int, ...]) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{name} wants comma-separated numbers, got {text!r}") from None
    if len(values) not in count or not all(math.isfinite(v) for v in values):
        want = " or ".join(str(c) for c in count)
        raise ValueError(f"{name} wants {want} finite numbers, got {text!r}")
    return values


def add_vehicle_arguments(parser: argparse.ArgumentParser) -> None:
    """The vehicle options, in their own group of ``parser``."""
    v = parser.add_argument_group(
        "vehicle", "which vehicle it is (default: the paper's); the station is not told "
                   "the lag, delay or B, it identifies them")
    v.add_argument("--frame", choices=("plus", "x"), default="plus",
                   help="plus (the paper's numbering) or x (ArduCopter's); default plus")
    v.add_argument("--motor-lag-ms", type=float, default=30.0, metavar="MS",
                   help="the motors' first-order time constant, ms (default 30)")
    v.add_argument("--input-delay-ms", type=float, default=0.0, metavar="MS",
                   help="pure delay from a command to the motors following it, ms "
                        "(default 0; a logged command is held half a tick besides)")
    v.add_argument("--imu-rate-hz", type=float, default=100.0, metavar="HZ",
                   help=f"control loop, IMU and telemetry rate, {RATE_RANGE_HZ[0]:g}-"
                        f"{RATE_RANGE_HZ[1]:g} Hz (default 100)")
    v.add_argument("--b-scale", default="1,1,1", metavar="R,P,Y",
                   help="effectiveness B scaled per axis (default 1,1,1)")
    v.add_argument("--motor-scale", default="1,1,1,1", metavar="M1,M2,M3,M4",
                   help="effectiveness B scaled per motor (default 1,1,1,1)")
    v.add_argument("--excitation", choices=EXCITATION_KINDS,
                   help="multisine (ours, on the motors; as --excite), sweep (a pilot's "
                        "frequency sweeps), doublet (3-2-1-1 or doublets), chirp "
                        "(ArduCopter's SYSTEMID), none (a hover; the default); sweeps, "
                        "doublets and chirps go through the NDI's setpoints, 3 s after "
                        "it reaches its hover, and repeat (--once: one flight of them)")
    v.add_argument("--once", action="store_true",
                   help="fly the sweep, doublets or chirp once, then hover")
    v.add_argument("--sweep-axes", default="roll,pitch,yaw", metavar="LIST",
                   help="sweep, doublet: the axes flown, one after the other, out of "
                        "roll,pitch,yaw,heave (heave: the throttle, added to the "
                        "collective the altitude hold computes; default roll,pitch,yaw)")
    v.add_argument("--sweep-band", default="0.5,8", metavar="LO,HI",
                   help="sweep: the band, Hz (default 0.5,8)")
    v.add_argument("--sweep-input", choices=INJECTIONS, default="rate",
                   help="sweep, doublet: where the stick enters: rate (a rate/acro mode, "
                        "default), attitude (a stabilized mode, with feed-forward), "
                        "attitude_no_ff, rate_no_ff, rate_target (the rate loop's target "
                        "only), mixer (heave too: the mixer's thrust)")
    v.add_argument("--sweep-amplitude", metavar="R,P,Y[,H]",
                   help="sweep: peak target rate per axis, rad/s (default 0.5,0.5,0.08); "
                        "doublet: the level in the input's units (default 0.4,0.4,0.08); "
                        f"heave: us of collective (default {HEAVE_AMPLITUDE_US:g}), a "
                        "fraction of the thrust range with --sweep-input mixer")
    v.add_argument("--doublet-shape", choices=tuple(DOUBLET_SHAPES), default="3211",
                   help="doublet: 3211 (default) or doublet")
    v.add_argument("--doublet-pulse-ms", type=float, default=150.0, metavar="MS",
                   help="doublet: the unit pulse width, ms (default 150)")
    chirp = SystemIdChirp()
    v.add_argument("--sid-axis", default=",".join(map(str, chirp.sid_axis)), metavar="LIST",
                   help="chirp: SID_AXIS of each run, flown in order (1-3 attitude input, "
                        "4-6 without feed-forward, 7-9 rate, 10-12 mixer, 13 mixer thrust; "
                        "default "
                        f"{','.join(map(str, chirp.sid_axis))})")
    v.add_argument("--sid-magnitude", metavar="LIST",
                   help="chirp: SID_MAGNITUDE, one or one per run: deg, deg/s or 0-1 "
                        "(13: of the thrust range, 0.03 is 30 us on every motor); default "
                        "per SID_AXIS " + ", ".join(f"{a}: {m:g}" for a, m
                                                    in SID_DEFAULT_MAGNITUDE.items()))
    v.add_argument("--sid-f-start-hz", type=float, default=chirp.sid_f_start_hz, metavar="HZ",
                   help=f"chirp: SID_F_START_HZ (default {chirp.sid_f_start_hz:g})")
    v.add_argument("--sid-f-stop-hz", type=float, default=chirp.sid_f_stop_hz, metavar="HZ",
                   help=f"chirp: SID_F_STOP_HZ (default {chirp.sid_f_stop_hz:g})")
    v.add_argument("--sid-t-fade-in", type=float, default=chirp.sid_t_fade_in, metavar="S",
                   help=f"chirp: SID_T_FADE_IN (default {chirp.sid_t_fade_in:g})")
    v.add_argument("--sid-t-rec", type=float, default=chirp.sid_t_rec, metavar="S",
                   help=f"chirp: SID_T_REC (default {chirp.sid_t_rec:g})")
    v.add_argument("--sid-t-fade-out", type=float, default=chirp.sid_t_fade_out, metavar="S",
                   help=f"chirp: SID_T_FADE_OUT (default {chirp.sid_t_fade_out:g})")
    v.add_argument("--truth-json", metavar="FILE",
                   help="write the vehicle's truth (B, A, lag, delay, rate, excitation, "
                        "gains) to FILE, to score a station's estimates by")


def _excitation(args: argparse.Namespace):
    kind = args.excitation
    if getattr(args, "excite", False):
        if kind not in (None, "multisine"):
            raise ValueError(f"--excite is --excitation multisine, not {kind}")
        kind = "multisine"
    kind = kind or "none"
    if kind == "multisine":
        return Multisine()
    if kind == "none":
        return Hover()
    if kind == "chirp":
        codes = _floats(args.sid_axis, "--sid-axis", tuple(range(1, 13)))
        if any(c != int(c) or int(c) not in SID_AXES for c in codes):
            raise ValueError(f"--sid-axis takes values among {sorted(SID_AXES)}")
        magnitudes = None if args.sid_magnitude is None else _floats(
            args.sid_magnitude, "--sid-magnitude", (1, len(codes)))
        return SystemIdChirp(
            sid_axis=tuple(int(c) for c in codes), sid_magnitude=magnitudes,
            sid_f_start_hz=args.sid_f_start_hz, sid_f_stop_hz=args.sid_f_stop_hz,
            sid_t_fade_in=args.sid_t_fade_in, sid_t_rec=args.sid_t_rec,
            sid_t_fade_out=args.sid_t_fade_out)
    axes = tuple(a.strip() for a in args.sweep_axes.split(",") if a.strip())
    if not axes or any(a not in INPUT_AXES for a in axes) or len(set(axes)) != len(axes):
        raise ValueError(f"--sweep-axes takes distinct names out of {','.join(INPUT_AXES)}, "
                         f"got {args.sweep_axes!r}")
    options = {"axes": axes, "injection": args.sweep_input}
    if args.sweep_amplitude is not None:
        options["amplitude"] = _floats(args.sweep_amplitude, "--sweep-amplitude",
                                       (1, 3, 4))
    if kind == "sweep":
        return PilotSweep(band_hz=_floats(args.sweep_band, "--sweep-band", (2,)), **options)
    return Doublets(shape=args.doublet_shape, pulse_s=args.doublet_pulse_ms / 1e3, **options)


def description_from_arguments(args: argparse.Namespace) -> VehicleDescription:
    """The vehicle the options describe (ValueError naming the option at fault)."""
    for name in ("motor_lag_ms", "input_delay_ms", "imu_rate_hz", "doublet_pulse_ms"):
        if not math.isfinite(getattr(args, name)):
            raise ValueError(f"--{name.replace('_', '-')} must be a number")
    if not 1.0 <= args.motor_lag_ms <= 500.0:
        raise ValueError("--motor-lag-ms must be in [1, 500]")
    if not 0.0 <= args.input_delay_ms <= 200.0:
        raise ValueError("--input-delay-ms must be in [0, 200]")
    if not RATE_RANGE_HZ[0] <= args.imu_rate_hz <= RATE_RANGE_HZ[1]:
        raise ValueError(f"--imu-rate-hz must be in [{RATE_RANGE_HZ[0]:g}, "
                         f"{RATE_RANGE_HZ[1]:g}]")
    axis_scale = _floats(args.b_scale, "--b-scale", (1, 3))
    motor_scale = _floats(args.motor_scale, "--motor-scale", (1, 4))
    if min(axis_scale + motor_scale) <= 0:
        raise ValueError("--b-scale and --motor-scale must be positive")
    base = base_truth(args.frame)
    paper = (args.frame == "plus" and set(axis_scale) == {1.0} and set(motor_scale) == {1.0})
    description = VehicleDescription(
        frame=args.frame, damping=base.damping, effectiveness=base.effectiveness,
        motor_lag_s=args.motor_lag_ms / 1e3, motor_delay_s=args.input_delay_ms / 1e3,
        rate_hz=args.imu_rate_hz, excitation=_excitation(args))
    if paper:
        return description if description.is_paper_actuator else dataclasses.replace(
            description, name="paper airframe")
    return dataclasses.replace(description, name="simulated").scaled(
        axis_scale if len(axis_scale) == 3 else axis_scale * 3,
        motor_scale if len(motor_scale) == 4 else motor_scale * 4)
