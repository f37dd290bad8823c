"""The ``gcs onboard`` command line: arguments, and running the companion until its
duration ends, Ctrl-C or SIGTERM (a service manager stopping it)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--autopilot", default="udpin:127.0.0.1:14560", metavar="CONN",
                        help="the autopilot: a serial device (/dev/serial0, with --baud) or "
                             "a pymavlink string (default udpin:127.0.0.1:14560)")
    parser.add_argument("--baud", type=int, default=921600,
                        help="serial speed of the autopilot link (default 921600)")
    parser.add_argument("--ground", default="udpout:127.0.0.1:14550", metavar="CONN",
                        help="the link to the ground station: pymavlink string or serial "
                             "device (default udpout:127.0.0.1:14550)")
    parser.add_argument("--ground-baud", type=int, default=57600,
                        help="serial speed of a ground link that is a radio (default 57600)")
    parser.add_argument("--frame", choices=("plus", "x"), default="plus",
                        help="vehicle frame (default plus)")
    parser.add_argument("--estimate-rate", type=float, default=10.0, metavar="HZ",
                        help="estimate sets sent to the ground per second (default 10)")
    parser.add_argument("--telemetry-rate", type=float, metavar="HZ",
                        help="forward the per-tick telemetry at most this often (default: "
                             "all of it; a slow radio wants less)")
    parser.add_argument("--alarm-repeats", type=int, default=2, metavar="N",
                        help="copies of each change text sent (default 2: a lossy link)")
    parser.add_argument("--parameter-wait", type=float, default=10.0, metavar="S",
                        help="estimate with the contract's defaults if the autopilot's "
                             "parameter list is not whole after this long (default 10)")
    parser.add_argument("--stream-rate", type=float, metavar="HZ",
                        help="ask the autopilot for HIGHRES_IMU and SERVO_OUTPUT_RAW at this "
                             "rate (MAV_CMD_SET_MESSAGE_INTERVAL; default: as it streams)")
    parser.add_argument("--signing-key-file", metavar="FILE",
                        help="MAVLink 2 signing secret, 64 hex characters in a file "
                             "(readable by its owner only; default: no signing)")
    parser.add_argument("--motor-lag", dest="motor_lag_s", type=float, metavar="S",
                        help="the motors' first-order time constant the estimator "
                             "compensates, s (default: the simulated vehicle's 0.03)")
    parser.add_argument("--motor-delay", dest="motor_delay_s", type=float, metavar="S",
                        help="the delay from a reported motor command to its effect, s "
                             "(default: the simulated vehicle's 0.005, half a 100 Hz tick)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="seconds to run (default: until Ctrl-C or SIGTERM)")


def run(args: argparse.Namespace) -> int:
    def fail(message: str) -> int:
        print(f"gcs onboard: error: {message}", file=sys.stderr)
        return 2

    duration = math.inf if args.duration is None else args.duration
    if not duration > 0 or math.isnan(duration):
        return fail("--duration must be a positive number of seconds")
    if args.telemetry_rate is not None and not (
            math.isfinite(args.telemetry_rate) and args.telemetry_rate > 0):
        return fail("--telemetry-rate must be a positive number")
    key = None
    if args.signing_key_file is not None:
        from pathlib import Path

        from gcs.contract.dialect import parse_signing_key

        try:
            key = parse_signing_key(Path(args.signing_key_file).read_text().strip())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            return fail(f"--signing-key-file {args.signing_key_file}: {exc}")
    from gcs.contract.excitation import VEHICLE_ACTUATOR
    from gcs.estimator.actuator import Actuator
    from gcs.onboard.companion import Companion

    try:
        default = VEHICLE_ACTUATOR
        actuator = Actuator(
            default.delay_s if args.motor_delay_s is None else args.motor_delay_s,
            default.lag_s if args.motor_lag_s is None else args.motor_lag_s,
            "default" if args.motor_delay_s is None else "configured",
            "default" if args.motor_lag_s is None else "configured")
    except ValueError as exc:
        return fail(f"--motor-lag / --motor-delay: {exc}")
    try:
        companion = Companion(
            args.autopilot, args.ground, baud=args.baud, ground_baud=args.ground_baud,
            frame=args.frame,
            estimate_rate_hz=args.estimate_rate, telemetry_rate_hz=args.telemetry_rate,
            alarm_repeats=args.alarm_repeats, parameter_wait_s=args.parameter_wait,
            stream_rate_hz=args.stream_rate, signing_key=key, actuator=actuator)
    except (ValueError, OSError) as exc:  # a bad setting, an unusable address or device
        return fail(str(exc))
    # SIGTERM (a service manager) ends the run as Ctrl-C does; set before anything says
    # the companion runs, so a stop that follows at once is not lost
    stop = threading.Event()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda _s, _f: stop.set())
    until = "until Ctrl-C" if math.isinf(duration) else f"for {duration:g} s"
    thin = ("all telemetry" if args.telemetry_rate is None
            else f"telemetry at {args.telemetry_rate:g} Hz")
    print(f"gcs onboard: autopilot {args.autopilot} -> ground {args.ground} ({thin}, "
          f"estimates at {args.estimate_rate:g} Hz, actuator {actuator.describe()}, "
          f"component {companion_id()}, signing "
          f"{'on' if key else 'off'}), {until}",
          flush=True)
    why = "its duration ran out"
    try:
        companion.run(duration, should_stop=stop.is_set)
        if stop.is_set():
            why = "terminated (SIGTERM)"
    except KeyboardInterrupt:
        why = "interrupted (SIGINT)"
    finally:
        companion.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    s, e = companion.stats, companion.estimator.stats
    print(f"gcs onboard: stopped ({why}); {s.from_autopilot} from the autopilot, "
          f"{s.to_ground} forwarded, {s.thinned} thinned, {s.withheld} withheld; "
          f"{s.from_ground} from the ground, {s.to_autopilot} forwarded; {e.samples} samples, "
          f"{e.estimates} estimates and {e.events} change texts sent; {s.bad_packets} bad, "
          f"{s.errors} errors", flush=True)
    return 0


def companion_id() -> int:
    from gcs.onboard.companion import ONBOARD_COMPONENT_ID

    return ONBOARD_COMPONENT_ID
