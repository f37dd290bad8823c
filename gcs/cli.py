"""The ``gcs`` command: one place for every subcommand's arguments."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable
from pathlib import Path

# Set before numpy is imported; a setting of the user's own wins. The large arrays here
# (a log, its history) are written once and read once: numpy's transparent huge pages
# would only make the kernel zero 2 MB at a time (gcs estimate of an hour: 0.05-0.1 s
# of its ~1 s).
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

_SETTINGS_FOR: set[str] | None = None
"""The subcommands whose station-settings options are built (None: all)."""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``command`` (the subcommand about to run) the other
    subcommands' station-settings options are left out: importing the station's
    settings (pymavlink with them) costs a tenth of a second that ``gcs estimate`` on
    a CSV log need not pay."""
    global _SETTINGS_FOR
    _SETTINGS_FOR = None if command is None else {command}
    parser = argparse.ArgumentParser(
        prog="gcs", description="Ground control station for NDI + FTR quadrotors."
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_excitation_command(sub)
    _add_estimate_command(sub)
    _add_scenario_command(sub)
    _add_demo_command(sub)
    _add_serve_command(sub)
    _add_replay_command(sub)
    _add_settings_command(sub)
    _add_sim_command(sub)
    _add_export_command(sub)
    _add_onboard_command(sub)
    _add_fleet_command(sub)
    _add_campaign_command(sub)
    _add_card_command(sub)
    _add_users_command(sub)
    return parser


def _add_excitation_command(sub: argparse._SubParsersAction) -> None:
    """``gcs excitation design``: the orthogonal multisine for given EXC_* settings."""
    excitation = sub.add_parser(
        "excitation",
        help="orthogonal phase-optimized multisine excitation",
        description="Orthogonal phase-optimized multisine excitation (Morelli 2003).",
    )
    actions = excitation.add_subparsers(dest="excitation_command", required=True, metavar="ACTION")
    design = actions.add_parser(
        "design",
        help="design the multisine and print or write it",
        description=(
            "Harmonics of 1/T in [fmin, fmax] dealt out interleaved to the inputs, phases "
            "optimized for a low relative peak factor, each input starting at zero. The "
            "vehicle builds the same design from the same settings."
        ),
    )
    design.add_argument("--inputs", type=int, default=4, help="number of inputs (default 4)")
    design.add_argument("--period", type=float, default=10.0, help="period T, s (default 10)")
    design.add_argument("--fmin", type=float, default=0.1, help="lowest frequency, Hz (0.1)")
    design.add_argument("--fmax", type=float, default=1.5, help="highest frequency, Hz (1.5)")
    design.add_argument("--dt", type=float, default=0.01, help="sample period, s (0.01)")
    design.add_argument(
        "--amplitude",
        type=float,
        nargs="+",
        default=[40.0],
        metavar="US",
        help="peak |u| per input in command units (us): one value, or one per input (default 40)",
    )
    design.add_argument(
        "--json", action="store_true", help="print the design (frequencies, phases, RPF) as JSON"
    )
    design.add_argument("--csv", metavar="FILE", help="write t,u1,...,um over one period to FILE")

    def run(args: argparse.Namespace) -> int:
        import json

        import numpy as np

        from gcs.estimator.multisine import design_multisine

        amplitude = args.amplitude[0] if len(args.amplitude) == 1 else args.amplitude
        try:
            d = design_multisine(args.inputs, args.period, args.fmin, args.fmax, args.dt, amplitude)
        except ValueError as exc:
            print(f"gcs excitation design: error: {exc}", file=sys.stderr)
            return 2
        if args.csv:
            t, u = d.sampled()
            header = ",".join(["t"] + [f"u{j + 1}" for j in range(d.n_inputs)])
            np.savetxt(
                args.csv,
                np.column_stack([t, u]),
                delimiter=",",
                header=header,
                comments="",
                fmt="%.9g",
            )
            print(f"wrote {args.csv} ({t.size} samples)", file=sys.stderr)
        if args.json:
            print(json.dumps(d.to_dict(), indent=2))
            return 0
        print(
            f"multisine: {d.n_inputs} inputs, T = {d.period_s:g} s, "
            f"{d.f_min_hz:g}-{d.f_max_hz:g} Hz, dt = {d.sample_period_s:g} s"
        )
        print(f"{'input':>5}  {'amp':>7}  {'RPF':>6}  frequencies (Hz)")
        for j in range(d.n_inputs):
            freqs = " ".join(f"{f:g}" for f in d.frequencies_hz(j))
            print(f"{j + 1:>5}  {d.amplitudes[j]:>7g}  {d.rpf[j]:>6.3f}  {freqs}")
        return 0

    design.set_defaults(handler=run)


def _add_estimate_command(sub: argparse._SubParsersAction) -> None:
    """``gcs estimate LOG``: offline FTR (or the RLS baseline) over a recorded log."""
    estimate = sub.add_parser(
        "estimate",
        help="estimate the model offline from a recorded log (FTR or RLS)",
        description=(
            "Run recursive Fourier transform regression (or the time-domain RLS baseline) "
            "over a recorded flight log, on its real sample times, publishing estimates "
            "as the live station would. Prints the final estimates with 2-sigma bounds "
            "per axis, and says clearly when an axis must not be trusted. Logs: MAVLink "
            ".tlog (HIGHRES_IMU + SERVO_OUTPUT_RAW), ArduPilot DataFlash .bin (IMU + RCOU), "
            "PX4 ULog .ulg (sensor_combined + actuator_outputs), or CSV with columns "
            "t,p,q,r,u1,u2,u3,u4 (s, rad/s, us)."
        ),
    )
    estimate.add_argument("log", metavar="LOG",
                          help="the flight log to read (.tlog, .bin, .ulg or .csv), or a station "
                               "session folder (its telemetry.tlog, estimated as it was live)")
    model = estimate.add_argument_group("model")
    model.add_argument("--frame", choices=("plus", "x"),
                       help="frame type (default: the log's, else plus)")
    model.add_argument("--axes", metavar="LIST",
                       help="comma list of roll,pitch,yaw to estimate (default all)")
    model.add_argument("--no-drag", dest="drag", action="store_false",
                       help="drop the damping term (Ar, Ap, Ay), as the paper's later tests")
    est = estimate.add_argument_group("estimator")
    est.add_argument("--estimator", choices=("ftr", "rls"), default="ftr",
                     help="ftr (default) or the time-domain rls baseline")
    est.add_argument("--window", dest="window_s", type=float, metavar="S",
                     help="the forgetting's time window, s, the same at any log rate "
                          "(default 10; inf with --sidpac: none)")
    est.add_argument("--lambda", dest="forgetting", type=float, metavar="LAM",
                     help="the forgetting as the paper's factor per sample period, (0.5, 1] "
                          "(0.999 is 10 s at 100 Hz, 1 s at 1 kHz; instead of --window)")
    est.add_argument("--sample-period", dest="sample_period_s", type=float, metavar="S",
                     help="nominal sample period a --lambda refers to, s "
                          "(default: the log's median sample interval)")
    est.add_argument("--bins", metavar="HZ",
                     help="FTR bins: fmin:step:fmax or a comma list, Hz (default 0.1:0.04:1.5)")
    est.add_argument("--derivative", choices=("slope6", "jw"),
                     help="angular acceleration: slope6 (eq. 19, default) or jw (FTR only)")
    est.add_argument("--bias", choices=("window_mean", "first_sample", "none"),
                     help="offset removal (default window_mean; first_sample with --sidpac)")
    est.add_argument("--bounds", choices=("corrected", "eq25"),
                     help="FTR error bounds (default corrected; eq25 with --sidpac)")
    est.add_argument("--sidpac", action="store_true",
                     help="SIDPAC-compatible preset: no forgetting, jw, first_sample, eq25 "
                          "(explicit options still apply)")
    est.add_argument("--motor-delay", dest="motor_delay_s", type=float,
                     metavar="S", help="delay from a reported motor command to its effect, "
                                       "s (default: the session's; the station's default for "
                                       "a tlog of the contract's vehicle; else 0)")
    est.add_argument("--motor-lag", dest="motor_lag_s", type=float,
                     metavar="S", help="the motors' first-order time constant, s (default: "
                                       "the session's; the station's default for a tlog of "
                                       "the contract's vehicle; else 0)")
    est.add_argument("--no-identify", dest="identify", action="store_false",
                     help="estimate with the settings as given (bins, forgetting, actuator) "
                          "instead of identifying a log that is not our session from its "
                          "data")
    est.add_argument("--actuator", choices=("identify", "fixed"),
                     help="identify: the motors' lag and delay from the data (--motor-lag "
                          "and --motor-delay, if given, as a prior); fixed: as given or "
                          "recorded (default: fixed for a session of ours, which repeats "
                          "the live numbers; identify otherwise)")
    est.add_argument("--excited", action="store_true",
                     help="the log was flown with an excitation it holds no record of: "
                          "trust fits without the check against it (noted in the output)")
    est.add_argument("--no-session-settings", dest="session_settings", action="store_false",
                     help="ignore how the live station estimated (by default a session "
                          "folder's settings.json and events.jsonl give the bins, "
                          "forgetting, actuator and samples; a tlog of the contract's "
                          "vehicle without them, the settings its parameters give)")
    est.add_argument("--publish-rate", dest="publish_rate_hz", type=float, default=50.0,
                     metavar="HZ", help="estimates per second of log (default 50)")
    est.add_argument("--threads", type=int, metavar="N",
                     help="threads for a long FTR run: the log is cut into N segments run "
                          "side by side, with the same numbers (default: one per core)")
    output = estimate.add_argument_group("output")
    output.add_argument("--json", action="store_true",
                        help="print the final estimates, settings and log facts as JSON")
    output.add_argument("--csv", dest="csv_path", metavar="FILE",
                        help="write the estimate history to FILE")

    def run(args: argparse.Namespace) -> int:
        from gcs.estimate import EstimateOptions
        from gcs.estimate import run as run_estimate

        options = EstimateOptions(
            log_path=args.log,
            **{k: v for k, v in vars(args).items()
               if k in EstimateOptions.__dataclass_fields__ and k != "log_path"},
        )
        return run_estimate(options)

    estimate.set_defaults(handler=run)


def _add_scenario_command(sub: argparse._SubParsersAction) -> None:
    """``gcs scenario normal|failure|learning``: the paper's flights, headless."""
    scenario = sub.add_parser(
        "scenario",
        help="fly one of the paper's three flights on the simulated vehicle, headless",
        description=(
            "The paper's normal, failure and learning flights on the simulated vehicle, "
            "in simulated time (faster than real time). Prints the metrics against the "
            "simulated truth beside the paper's figures and writes paper-style figures "
            "(estimate, 2-sigma band, truth, 90 %% convergence) as PNG."
        ),
    )
    scenario.add_argument("name", choices=("normal", "failure", "learning", "recovery",
                                           "unknown"),
                          help="the paper's normal, failure, learning flights, a motor cut "
                               "and its recovery, or unknown: a vehicle drawn at random "
                               "(motor lag 30-90 ms, delay 0-20 ms, 100-1000 Hz, plus or X, "
                               "B scaled, a pilot's 0.5-8 Hz sweeps through its rate loop "
                               "on roll, pitch, yaw and heave) "
                               "flown into flight.csv, flight.tlog and truth.json, its truth "
                               "printed (--runs N: N vehicles)")
    scenario.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    scenario.add_argument("--runs", type=int, default=1,
                          help="Monte Carlo: run seeds seed..seed+N-1 and print the spread")
    scenario.add_argument("--out", type=Path, help="output folder (default runs/...)")
    scenario.add_argument("--no-figures", dest="figures", action="store_false",
                          help="metrics only")
    scenario.add_argument("--json", action="store_true", help="print the metrics as JSON")
    scenario.add_argument("--lambda", dest="lam", type=float, default=0.999,
                          help="FTR forgetting factor (FTR_LAMBDA, default 0.999)")
    scenario.add_argument("--motor", type=int, choices=(1, 2, 3, 4),
                          help="failure, recovery: the motor to cut (failure: 2, roll, as "
                               "the paper; recovery: 1, pitch)")
    scenario.add_argument("--duration", type=float,
                          help="normal: seconds of estimation after take-off (default 30); "
                               "unknown: seconds logged (default: one flight of its sweeps)")
    scenario.add_argument("--serial-delay", type=float, default=0.0, metavar="S",
                          help="failure: delay of the link to the onboard estimator, s "
                               "(the paper's serial buffer: about 1)")
    scenario.add_argument("--serial-drop", type=float, default=0.0, metavar="P",
                          help="failure: fraction of samples the link drops (paper: 2 %%)")
    scenario.add_argument("--initial-scale", type=float, default=0.5,
                          help="learning: the NDI's starting B as a fraction of truth (0.5)")
    scenario.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                          help="vehicle parameter override, e.g. --param EXC_AMP_RP=60")

    def run(args: argparse.Namespace) -> int:
        from gcs.sim.report import run_command

        params = {}
        for item in args.param:
            name, sep, value = item.partition("=")
            try:
                params[name.strip()] = float(value)
            except ValueError:
                sep = ""
            if not sep:
                print(f"gcs scenario: error: --param wants NAME=VALUE, got {item!r}",
                      file=sys.stderr)
                return 2
        options: dict = {"lam": args.lam, "params": params}
        if args.name in ("failure", "recovery") and args.motor is not None:
            options["motor"] = args.motor
        if args.name == "failure" and (args.serial_delay or args.serial_drop):
            from gcs.sim.firmware import SerialLinkConfig

            options["serial"] = SerialLinkConfig(
                delay_s=args.serial_delay, drop_probability=args.serial_drop
            )
        elif args.name == "normal":
            options["duration_s"] = 30.0 if args.duration is None else args.duration
        elif args.name == "unknown":
            options = {"duration_s": args.duration}
        elif args.name == "learning":
            options["initial_scale"] = args.initial_scale
        if args.runs < 1:
            print("gcs scenario: error: --runs must be at least 1", file=sys.stderr)
            return 2
        try:
            return run_command(args.name, args.seed, args.runs, args.out, args.figures,
                               args.json, options)
        except ValueError as exc:  # a refused parameter, an impossible setting
            print(f"gcs scenario: error: {exc}", file=sys.stderr)
            return 2

    scenario.set_defaults(handler=run)


def _add_demo_command(sub: argparse._SubParsersAction) -> None:
    """``gcs demo``: the simulated vehicle and the station together, on this machine."""
    demo = sub.add_parser(
        "demo",
        help="the simulated vehicle and the station together (prints the dashboard URL)",
        description=(
            "Flies the simulated vehicle in real time (NDI, multisine excitation, fault "
            "injection, onboard FTR) behind its MAVLink endpoint and runs the station "
            "attached to it on 127.0.0.1: live estimates with 2-sigma bounds beside a 3D "
            "attitude view, operator controls (token), the REST API, session recording. "
            "The station's settings apply (see `gcs settings`); the vehicle sends to the "
            "port of --connect."
        ),
    )
    demo.add_argument("--seed", type=int, default=0, help="the vehicle's random seed")
    demo.add_argument("--duration", type=float, metavar="S",
                      help="seconds to run (default: until Ctrl-C)")
    demo.add_argument("--no-dashboard", action="store_true",
                      help="the REST API only (no viser dashboard)")
    add_settings_arguments(demo)

    def run(args: argparse.Namespace) -> int:
        settings = _settings_or_exit(args, "demo")
        if settings is None:
            return 2
        vehicle_side = _vehicle_connection(settings.connect)
        if vehicle_side is None:
            print(f"gcs demo: error: --connect must be udpin:127.0.0.1:PORT for the demo, "
                  f"got {settings.connect!r}", file=sys.stderr)
            return 2
        import math

        from gcs.contract import parameters as P
        from gcs.sim.endpoint import VehicleEndpoint
        from gcs.sim.endpoint import run as run_endpoint
        from gcs.sim.vehicle import SimulatedVehicle

        vehicle = SimulatedVehicle(seed=args.seed, param_overrides={P.SYS_FAILURE_EN: 1.0})
        vehicle.firmware.start_estimation()
        endpoint = VehicleEndpoint(vehicle, vehicle_side,
                                   signing_key=settings.signing_key_bytes)
        from gcs.card.card import DEMO_CARD

        return _run_station_beside(
            lambda stop: run_endpoint(vehicle, endpoint, math.inf, should_stop=stop.is_set),
            endpoint.close, settings, args, "demo",
            f"simulated vehicle (seed {args.seed}) on {vehicle_side}", card=DEMO_CARD)

    demo.set_defaults(handler=run)


def _add_serve_command(sub: argparse._SubParsersAction) -> None:
    """``gcs serve``: the station for a vehicle that speaks the MAVLink contract, or an
    ArduPilot or PX4 vehicle monitored over the telemetry it streams."""
    serve = sub.add_parser(
        "serve",
        help="run the station: MAVLink link, live estimation, dashboard and REST API",
        description=(
            "Connects to a vehicle over MAVLink (--connect, default udpin:127.0.0.1:14550; "
            "several vehicles: by system id, on one connection or several, --vehicle "
            "naming those served, any other waiting until an operator accepts it), "
            "estimates its model live and mirrors its onboard estimates (an ArduPilot or "
            "PX4 vehicle: from the rates and motors it streams, in the frame its "
            "parameters say, offering only the actions it has), records the "
            "session, and serves the dashboard and the REST API on 127.0.0.1 unless told "
            "otherwise. Settings: a TOML file, GCS_* variables or these flags."
        ),
    )
    serve.add_argument("--duration", type=float, metavar="S",
                       help="seconds to run (default: until Ctrl-C)")
    serve.add_argument("--no-dashboard", action="store_true",
                       help="the REST API only (no viser dashboard)")
    add_settings_arguments(serve)

    def run(args: argparse.Namespace) -> int:
        settings = _settings_or_exit(args, "serve")
        if settings is None:
            return 2
        return _run_station(settings, args, "serve", not args.no_dashboard,
                            _vehicles_text(settings))

    serve.set_defaults(handler=run)


def _vehicles_text(settings) -> str:
    """``vehicle on udpin:...`` (as always, for one), else which vehicles on which."""
    listed = settings.vehicle_list
    where = ", ".join(settings.connections)
    if not listed:
        more = "; any other waits until accepted" if len(settings.connections) > 1 else ""
        return f"vehicle on {where}{more}"
    names = ", ".join(f"{sysid}" + (f" ({name})" if name else "") for sysid, name in listed)
    return f"vehicle{'s' if len(listed) > 1 else ''} {names} on {where}"


def _add_replay_command(sub: argparse._SubParsersAction) -> None:
    """``gcs replay LOG``: a recorded session through the station, at a chosen speed."""
    replay = sub.add_parser(
        "replay",
        help="replay a recorded session (.tlog) or a flight log (.bin, .ulg) through the "
             "station",
        description=(
            "Sends a recorded telemetry log's packets (a session's telemetry.tlog, or any "
            "tlog of a vehicle that speaks the contract) to the station at the recorded "
            "pace times --speed, and runs the station on it: estimates, mirror, "
            "dashboard, REST API and a new recording, as for a live vehicle. An "
            "ArduPilot DataFlash log (.bin) or a PX4 ULog (.ulg) is streamed as that "
            "autopilot streams it (its HEARTBEAT, AUTOPILOT_VERSION, parameters, rate and "
            "motor messages at their logged times). The station stays up after the "
            "replay ends, until Ctrl-C or --duration."
        ),
    )
    replay.add_argument("log", type=Path, help="the .tlog, .bin or .ulg to replay")
    replay.add_argument("--speed", type=float, default=1.0,
                        help="times the recorded pace (default 1)")
    replay.add_argument("--duration", type=float, metavar="S",
                        help="seconds to run in all (default: until Ctrl-C)")
    replay.add_argument("--no-dashboard", action="store_true",
                        help="the REST API only (no viser dashboard)")
    add_settings_arguments(replay)

    def run(args: argparse.Namespace) -> int:
        settings = _settings_or_exit(args, "replay")
        if settings is None:
            return 2
        target = _vehicle_connection(settings.connect)
        if target is None:
            print(f"gcs replay: error: --connect must be udpin:127.0.0.1:PORT to replay "
                  f"into, got {settings.connect!r}", file=sys.stderr)
            return 2
        import threading

        from gcs.logs import LogFormatError
        from gcs.progress import progress_bar
        from gcs.telemetry.replay import TlogReplay

        try:
            if args.log.suffix.lower() in (".bin", ".ulg"):
                from gcs.telemetry.logstream import LogReplay

                replay = LogReplay(args.log, target, speed=args.speed)
            else:
                replay = TlogReplay(args.log, target, speed=args.speed)
        except (LogFormatError, OSError, ValueError) as exc:
            print(f"gcs replay: error: {exc}", file=sys.stderr)
            return 2
        def send(stop: threading.Event) -> None:
            with progress_bar("replay") as progress:
                stats = replay.run(should_stop=stop.is_set, progress=progress)
            if not stats.stopped:
                print(f"gcs replay: replay finished ({stats.sent} packets, "
                      f"{stats.recorded_s:.1f} s recorded, {stats.wall_s:.1f} s)", flush=True)

        return _run_station_beside(
            send, replay.close, settings, args, "replay",
            f"replaying {args.log} ({len(replay.packets)} packets, "
            f"{replay.recorded_s:.1f} s) at {args.speed:g}x"
            + (f"; left out {replay.station_packets} the recording station sent"
               if getattr(replay, "station_packets", 0) else ""))

    replay.set_defaults(handler=run)


def _add_settings_command(sub: argparse._SubParsersAction) -> None:
    """``gcs settings``: every station setting, its value, origin and meaning."""
    command = sub.add_parser(
        "settings",
        help="show the station's settings (value, where it came from, what it does)",
        description="Shows every station setting with its value and origin; --toml "
                    "prints a complete commented settings file to start from.",
    )
    command.add_argument("--toml", action="store_true", help="print a settings file")
    add_settings_arguments(command)

    def run(args: argparse.Namespace) -> int:
        from gcs.settings import describe, example_toml

        if args.toml:
            print(example_toml())
            return 0
        settings = _settings_or_exit(args, "settings")
        if settings is None:
            return 2
        print(describe(settings, args.origin))
        return 0

    command.set_defaults(handler=run)


def add_settings_arguments(parser: argparse.ArgumentParser) -> None:
    # prog is "gcs COMMAND [ACTION]": the settings belong to the command being run
    if _SETTINGS_FOR is not None and parser.prog.split()[1] not in _SETTINGS_FOR:
        return  # another subcommand runs (see build_parser)
    from gcs.settings import add_arguments

    add_arguments(parser)


def _settings_or_exit(args: argparse.Namespace, command: str):
    """The settings, the operator token file read and checked; None after printing
    the one-line error. Warnings about exposed secrets go to stderr."""
    from gcs.settings import SettingsError, load, secret_warnings

    try:
        settings, args.origin = load(args)
        settings.read_operator_token()
    except SettingsError as exc:
        print(f"gcs {command}: error: {exc}", file=sys.stderr)
        return None
    for warning in secret_warnings(settings, args.origin):
        print(f"gcs {command}: warning: {warning}", file=sys.stderr)
    return settings


def _vehicle_connection(station_connection: str) -> str | None:
    """The simulated vehicle's side of a station listening on udpin:HOST:PORT (one
    connection: None for several)."""
    if len(station_connection.split()) != 1:
        return None
    kind, _, address = station_connection.partition(":")
    host, _, port = address.rpartition(":")
    if kind != "udpin" or not port.isdigit() or not host.startswith("127."):
        return None
    return f"udpout:{host}:{port}"


def _run_station_beside(source, close, settings, args: argparse.Namespace, command: str,
                        vehicle: str, card: str | None = None) -> int:
    """The station, with ``source(stop_event)`` (the simulated vehicle, a replay)
    feeding it on a thread of its own once the station listens (nothing the source
    sends first is lost); the source is stopped and ``close()``d after."""
    import threading

    stop = threading.Event()
    feeding = threading.Thread(target=source, args=(stop,), daemon=True)
    try:
        return _run_station(settings, args, command, not args.no_dashboard, vehicle,
                            on_started=feeding.start, card=card)
    finally:
        stop.set()
        if feeding.is_alive():
            feeding.join(timeout=5.0)
        close()


def token_origin_text(origin: dict[str, str] | None) -> str:
    """Where the operator token came from, in words (never the token): ``given on the
    command line``, ``read from the file given on the command line``, ``from the
    environment (GCS_OPERATOR_TOKEN)``, ``read from the file named in the settings file
    gcs.toml``."""
    origin = origin or {}
    for name in ("operator_token_file", "operator_token"):
        where = origin.get(name, "default")
        if where == "default":
            continue
        file = name == "operator_token_file"
        if where == "command line":
            return ("read from the file given on the command line" if file
                    else "given on the command line")
        if where.startswith("GCS_"):
            return (f"read from the file named in the environment ({where})" if file
                    else f"from the environment ({where})")
        return (f"read from the file named in the settings file {where}" if file
                else f"from the settings file {where}")
    return "from the settings"


def _freeze_startup_heap() -> None:
    """Leave what start-up made (some 245,000 objects: modules, functions, classes of
    pymavlink, numba, FastAPI, viser) out of the garbage collector's scans from now on
    (``gc.freeze``). A running station adds few objects, but each full collection
    scanned all of those while holding the GIL: 150-300 ms, every few seconds, during
    which no telemetry was read, no REST request answered and no tab updated (measured
    in ``bench/team.py``; now about 16 ms with 21 tabs open). Collected first, so no
    garbage is frozen with them. Only for the process's own command (its main thread):
    a station run inside another program (a test) leaves that program's collector as
    it is."""
    import gc
    import threading

    if threading.current_thread() is threading.main_thread():
        gc.collect()
        gc.freeze()


def _run_station(settings, args: argparse.Namespace, command: str, dashboard: bool,
                 vehicle: str, on_started=None, card: str | None = None) -> int:
    from gcs.server.station import Station

    duration = args.duration
    if duration is not None and not duration > 0:
        print(f"gcs {command}: error: --duration must be positive", file=sys.stderr)
        return 2
    station = Station(settings, dashboard=dashboard, origin=getattr(args, "origin", None),
                      say=lambda text: print(f"gcs {command}: {text}", flush=True), card=card)
    try:
        station.start()
    except (RuntimeError, OSError, ValueError) as exc:
        print(f"gcs {command}: error: cannot start the station: {exc}", file=sys.stderr)
        return 2
    if on_started is not None:
        on_started()
    _freeze_startup_heap()
    why = "failed"
    try:
        urls = station.urls()
        print(f"gcs {command}: {vehicle}; recording to {station.record_dir}")
        if "dashboard" in urls:
            print(f"  dashboard  {urls['dashboard']}")
        print(f"  REST API   {urls['rest']}  (OpenAPI: {urls['docs']})")
        if "sessions" in urls:
            print(f"  sessions   {urls['sessions']}")
        else:  # its guards know the operator token, not the network's roles
            print(f"  sessions   not served over the network: gcs campaign "
                  f"{station.settings.record_dir} on this laptop")
        if station.token_generated:
            print(f"  operator token (this run only): {station.token}")
        else:
            print(f"  operator token: {token_origin_text(getattr(args, 'origin', None))}")
        if station.tls_identity is not None:
            for line in _network_lines(station):
                print(f"  {line}")
        print("  Ctrl-C to stop" if duration is None else f"  running for {duration:g} s",
              flush=True)
        with _stop_on_signal(ctrl_c=False, then=station.request_stop) as terminated:
            try:
                station.wait(duration)
                why = "terminated (SIGTERM)" if terminated() else "its duration ran out"
            except KeyboardInterrupt:
                why = "interrupted (SIGINT)"
    finally:
        station.stop(reason=why)
    print(f"gcs {command}: stopped ({why}); session in {station.record_dir}", flush=True)
    return 0


def _network_lines(station) -> list[str]:
    """What the operator tells observers: the certificate to check, the run's viewer
    token, who the users file names."""
    identity = station.tls_identity
    people = station.credentials.people()
    lines = [f"TLS        {identity.describe()}",
             "           observers check this fingerprint against their browser's "
             "certificate viewer",
             f"           (a script can pin its key: curl --pinnedpubkey "
             f"sha256//{identity.spki_sha256})",
             f"viewer token (this run only): {station.viewer_token}",
             f"observers  open {station.urls().get('dashboard', '(no dashboard)')}"
             "?token=<their token>",
             f"users      {len(people)} in {station.settings.users_path()} "
             "(gcs users add NAME --role viewer|operator)"]
    return lines


@contextlib.contextmanager
def _stop_on_signal(ctrl_c: bool = True, then: Callable[[], None] | None = None):
    """SIGTERM (a service manager, ``kill``, a test harness), and Ctrl-C with ``ctrl_c``,
    ask a loop to stop at its next step: yields the question, and calls ``then()`` when
    a signal comes. The loop then ends as it ends on its own, closing what it holds (a
    recording, the simulated vehicle's counts), instead of the process dying, or a
    KeyboardInterrupt raised wherever the main thread happens to be. A second Ctrl-C
    interrupts at once. Ctrl-C is left alone if the process inherited it ignored (a
    script's ``gcs sim &``); nothing is installed off the main thread."""
    import signal
    import threading

    came = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield came.is_set
        return

    def ask(_signum, _frame) -> None:
        came.set()
        if signal.getsignal(signal.SIGINT) is ask:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        if then is not None:
            then()

    signals = [signal.SIGTERM]
    if ctrl_c and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signals.append(signal.SIGINT)
    previous = {sig: signal.signal(sig, ask) for sig in signals}
    try:
        yield came.is_set
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _add_sim_command(sub: argparse._SubParsersAction) -> None:
    """``gcs sim``: the simulated vehicle in real time, speaking MAVLink to a station."""
    sim = sub.add_parser(
        "sim",
        help="fly the simulated vehicle in real time behind a MAVLink endpoint",
        description=(
            "Runs the simulated vehicle (NDI, excitation, fault injection, onboard FTR) "
            "in real time and speaks the vehicle side of the MAVLink contract: heartbeat, "
            "per-tick HIGHRES_IMU / SERVO_OUTPUT_RAW / ATTITUDE, onboard estimates as "
            "NAMED_VALUE_FLOAT, change events as STATUSTEXT, the PARAM protocol and "
            "COMMAND_LONG / COMMAND_INT (failure injection, message intervals, "
            "AUTOPILOT_VERSION, arm/disarm, modes), and what any ground station expects: "
            "SYS_STATUS, empty mission/fence/rally lists, TIMESYNC, PING. It powers up "
            "armed and takes off to hover at 1 m (--disarmed: on the ground until armed). "
            "By default it is the paper's vehicle; the vehicle options make it another "
            "one (motor lag and delay, loop and telemetry rate, frame, B, and a pilot's "
            "sweeps or doublets or an autopilot's chirp through its setpoints), which "
            "the station then has to identify as it would a real one."
        ),
    )
    sim.add_argument("--connect", default="udpout:127.0.0.1:14550", metavar="CONN",
                     help="pymavlink connection string (default udpout:127.0.0.1:14550)")
    sim.add_argument("--sysid", type=int, default=1, metavar="N",
                     help="the vehicle's MAVLink system id, 1..254 (default 1, the "
                          "contract's): several vehicles on one station are told apart by it")
    sim.add_argument("--name", metavar="NAME",
                     help="the vehicle's name (1-32 of A-Z a-z 0-9 . _ -), said in a "
                          "STATUSTEXT 'NAME <name>' at boot and to each ground station that "
                          "starts listening (default: none)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--duration", type=float, metavar="S",
                     help="seconds of wall time to fly (default: until Ctrl-C)")
    sim.add_argument("--signing-key", metavar="HEX",
                     help="MAVLink 2 signing secret, 64 hex characters (default: no signing)")
    sim.add_argument("--failure-enable", action="store_true",
                     help="allow MAV_CMD_INJECT_FAILURE from the start (SYS_FAILURE_EN=1)")
    sim.add_argument("--excite", action="store_true",
                     help="start with the multisine excitation on (EXC_ENABLE=1)")
    sim.add_argument("--disarmed", action="store_true",
                     help="power up disarmed on the ground (arm with "
                          "MAV_CMD_COMPONENT_ARM_DISARM; by default it is armed and flies)")
    sim.add_argument("--speed", type=float, default=1.0, metavar="X",
                     help="fly simulated time X times faster than the wall clock (tests and "
                          "benches; default 1: real time)")
    sim.add_argument("--no-onboard-estimation", dest="onboard", action="store_false",
                     help="do not run the onboard FTR (by default it runs from the start "
                          "and streams its estimates, as NAMED_VALUE_FLOAT, to the station)")
    if _SETTINGS_FOR is None or "sim" in _SETTINGS_FOR:  # the simulator's own imports
        from gcs.sim.command import add_vehicle_arguments

        add_vehicle_arguments(sim)
    sim.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="boot with this parameter value (repeatable; e.g. "
                          "--param EXC_AMP_RP=30; a model term such as NDI_BR=-0.09 is "
                          "the model the NDI boots with)")

    def run(args: argparse.Namespace) -> int:
        import math

        def fail(message: str) -> int:
            print(f"gcs sim: error: {message}", file=sys.stderr)
            return 2

        duration = math.inf if args.duration is None else args.duration
        if not duration > 0 or math.isnan(duration):
            return fail("--duration must be a positive number of seconds")
        if not (math.isfinite(args.speed) and args.speed > 0):
            return fail("--speed must be a positive number")
        if not 1 <= args.sysid <= 254:
            return fail(f"--sysid must be 1..254 (255 is the station's), got {args.sysid}")
        if args.name is not None:
            from gcs.contract.dialect import check_vehicle_name

            try:
                check_vehicle_name(args.name)
            except ValueError as exc:
                return fail(f"--name: {exc}")
        key = None
        if args.signing_key is not None:
            from gcs.contract.dialect import parse_signing_key

            try:
                key = parse_signing_key(args.signing_key)
            except ValueError as exc:
                return fail(f"--signing-key: {exc}")

        from gcs.contract import parameters as P
        from gcs.sim.command import description_from_arguments
        from gcs.sim.endpoint import VehicleEndpoint
        from gcs.sim.endpoint import run as run_endpoint

        try:
            description = description_from_arguments(args)
        except ValueError as exc:
            return fail(str(exc))
        overrides = {P.SYS_FAILURE_EN: 1.0} if args.failure_enable else {}
        for given in args.param:
            name, equals, value = given.partition("=")
            try:
                overrides[name.strip()] = float(value)
            except ValueError:
                equals = ""
            if not equals or not name.strip():
                return fail(f"--param {given!r}: expected NAME=VALUE with a number")
        from gcs.estimator.model import model_for

        model = model_for(description.frame)
        terms = {P.model_param_name(p): p for p in model.parameter_names}
        booted = {terms[n]: overrides.pop(n) for n in list(overrides) if n in terms}
        try:
            initial = description.truth.with_values(model, booted) if booted else None
            vehicle = description.build(args.seed, armed=not args.disarmed,
                                        repeat=not args.once, param_overrides=overrides,
                                        initial_model=initial)
        except ValueError as exc:  # a parameter the vehicle refuses
            return fail(f"--param: {exc}")
        if args.truth_json:
            import json

            try:
                Path(args.truth_json).write_text(
                    json.dumps(description.truth_dict(), indent=2) + "\n")
            except OSError as exc:
                return fail(f"--truth-json: {exc}")
        if args.onboard:
            vehicle.firmware.start_estimation()
        try:
            endpoint = VehicleEndpoint(vehicle, args.connect, signing_key=key,
                                       system_id=args.sysid, name=args.name)
        except (ValueError, OSError) as exc:  # a bad connection string, an unusable address
            return fail(f"cannot open {args.connect!r}: {exc}")
        until = "until Ctrl-C" if math.isinf(duration) else f"for {duration:g} s"
        named = f" ({args.name})" if args.name else ""
        try:
            # Stopped by a signal from here on: the line below says the vehicle is up.
            with _stop_on_signal() as stopping:
                print(f"gcs sim: vehicle sysid {args.sysid}{named} on {args.connect} "
                      f"(signing {'on' if key else 'off'}, onboard FTR "
                      f"{'on' if args.onboard else 'off'}, "
                      f"{'disarmed' if args.disarmed else 'armed'}"
                      + (f", {args.speed:g}x real time" if args.speed != 1.0 else "")
                      + f"), {until}", flush=True)
                if description.name != "paper" or description.excitation.kind not in (
                        "none", "multisine"):
                    print(f"gcs sim: {_vehicle_line(description)}", flush=True)
                run_endpoint(vehicle, endpoint, duration, should_stop=stopping,
                             speed=args.speed)
        except KeyboardInterrupt:
            pass  # a second Ctrl-C: at once
        finally:
            endpoint.close()
        s = endpoint.stats
        print(f"gcs sim: {vehicle.ticks} ticks, {s.messages_out} sent, {s.messages_in} "
              f"received, {s.bad_packets} bad, {s.refused_unsigned} refused unsigned, "
              f"{s.for_others} for another system", file=sys.stderr)
        return 0

    sim.set_defaults(handler=run)


def _vehicle_line(description) -> str:
    """What the simulated vehicle is, in one line."""
    gains = description.ndi_gains()
    tune = ("contract gains" if not gains else
            "tuned Kp " + f"{gains['NDI_KP_RP']:g} Kd {gains['NDI_KD_RP']:g} "
            f"Ki {gains['NDI_KI_RP']:g}")
    return (f"{description.name} {description.frame} vehicle, {description.rate_hz:g} Hz, "
            f"motors {1e3 * description.motor_lag_s:g} ms lag + "
            f"{1e3 * description.motor_delay_s:g} ms delay, excitation "
            f"{description.excitation.kind}, {tune}")


def _add_export_command(sub: argparse._SubParsersAction) -> None:
    """``gcs export SESSION_DIR``: the archive of a recorded session, after the fact."""
    export = sub.add_parser(
        "export",
        help="make the archive of a recorded session (finished, stopped or killed)",
        description=(
            "Zips a session folder (telemetry.tlog, estimates.csv, events.jsonl, the "
            "parameters and settings) with its report and figures, made from the "
            "recorded files alone: it works for a session that ended normally, was "
            "stopped, or was killed."),
    )
    export.add_argument("session", type=Path, help="the session folder (under sessions/)")
    export.add_argument("--out", type=Path, metavar="FILE",
                        help="the archive to write (default: SESSION_DIR.zip beside it)")

    def run(args: argparse.Namespace) -> int:
        from gcs.server.report import export_session

        try:
            path = export_session(args.session, args.out)
        except (OSError, ValueError) as exc:
            print(f"gcs export: error: {exc}", file=sys.stderr)
            return 2
        print(f"gcs export: wrote {path}")
        return 0

    export.set_defaults(handler=run)


def _add_onboard_command(sub: argparse._SubParsersAction) -> None:
    """``gcs onboard``: the estimator on a companion computer next to the autopilot."""
    from gcs.onboard import command

    onboard = sub.add_parser(
        "onboard",
        help="run the estimator on a companion computer, between autopilot and ground",
        description=(
            "Runs on a companion computer next to the autopilot (serial or UDP): "
            "estimates the model on the autopilot's full-rate stream, sends its estimates "
            "and change events to the ground as the station's mirror expects (its own "
            "component id, 191), forwards the autopilot's traffic to the ground (at a "
            "reduced telemetry rate if asked) and the ground's commands to the autopilot."
        ),
    )
    command.add_arguments(onboard)
    onboard.set_defaults(handler=command.run)


def _add_fleet_command(sub: argparse._SubParsersAction) -> None:
    """``gcs fleet LOGS_OR_DIRS... --out fleet.parquet``: every log through ``gcs
    estimate`` in parallel on Dask, one table, a summary of dropped motors."""
    fleet = sub.add_parser(
        "fleet",
        help="estimate every log of a fleet in parallel (Dask) into one Parquet table",
        description=(
            "Runs every flight log found (.tlog, .bin, .ulg, .csv; folders searched "
            "recursively, DIR/<vehicle>/... naming the vehicle) through the same code as "
            "gcs estimate, in parallel on a Dask cluster: a local one on 127.0.0.1 by "
            "default, or an existing one with --scheduler. Writes one row per log and "
            "axis (vehicle, date, duration, frame, estimates and 2-sigma bounds, verdict, "
            "excitation found) as Parquet and CSV, and prints a summary naming every "
            "vehicle whose latest log shows a motor's effectiveness dropped against its "
            "own earlier logs or the fleet's median by more than its 2 sigma. A log that "
            "fails is recorded with its error; the run goes on."),
    )
    fleet.add_argument("paths", nargs="+", metavar="LOGS_OR_DIRS",
                       help="flight logs, or folders to search for them")
    fleet.add_argument("--out", required=True, metavar="FILE.parquet",
                       help="the Parquet table to write")
    fleet.add_argument("--csv", metavar="FILE",
                       help="the same table as CSV (default: --out with .csv)")
    fleet.add_argument("--scheduler", metavar="ADDRESS",
                       help="an existing Dask scheduler (e.g. tcp://127.0.0.1:8786); its "
                            "workers need gcs installed (default: a local cluster)")
    fleet.add_argument("--workers", type=int, default=2,
                       help="worker processes of the local cluster (default 2)")
    fleet.add_argument("--min-drop", type=float, default=0.10, metavar="FRACTION",
                       help="a flagged drop also exceeds this fraction of the reference "
                            "(default 0.10)")
    fleet.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_estimation_options(fleet, "the logs")

    def run(args: argparse.Namespace) -> int:
        from gcs.fleet import run as run_fleet

        return run_fleet(args.paths, args.out, csv=args.csv, scheduler=args.scheduler,
                         workers=args.workers, min_drop=args.min_drop,
                         json_summary=args.json, options=_estimation_options(args))

    fleet.set_defaults(handler=run)


_ESTIMATION_OPTIONS = ("frame", "estimator", "window_s", "forgetting", "bins", "motor_delay_s",
                       "motor_lag_s", "excited")


def _add_estimation_options(parser: argparse.ArgumentParser, logs: str) -> None:
    """The options of ``gcs estimate`` a command running many logs passes on to each."""
    est = parser.add_argument_group("estimation (as gcs estimate)")
    est.add_argument("--frame", choices=("plus", "x"),
                     help="frame type (default: each log's, else plus)")
    est.add_argument("--estimator", choices=("ftr", "rls"), default="ftr",
                     help="ftr (default) or the time-domain rls baseline")
    est.add_argument("--window", dest="window_s", type=float, metavar="S",
                     help="the forgetting's time window, s (default 10)")
    est.add_argument("--lambda", dest="forgetting", type=float, metavar="LAM",
                     help="the forgetting per sample period, instead of --window")
    est.add_argument("--bins", metavar="HZ",
                     help="FTR bins: fmin:step:fmax or a comma list, Hz")
    est.add_argument("--motor-delay", dest="motor_delay_s", type=float, metavar="S",
                     help="delay from a reported motor command to its effect, s")
    est.add_argument("--motor-lag", dest="motor_lag_s", type=float, metavar="S",
                     help="the motors' first-order time constant, s")
    est.add_argument("--excited", action="store_true",
                     help=f"{logs} were flown with an excitation they hold no record of")


def _estimation_options(args: argparse.Namespace) -> dict:
    return {k: v for k, v in vars(args).items() if k in _ESTIMATION_OPTIONS and v is not None}


def _add_campaign_command(sub: argparse._SubParsersAction) -> None:
    """``gcs campaign DIR``: the sessions page of a folder of flights (``gcs.campaign``)."""
    campaign = sub.add_parser(
        "campaign",
        help="the sessions page of a folder of flights: listed, compared, trended",
        description=(
            "Serves the sessions page of DIR on 127.0.0.1: every station session folder "
            "and flight log found (.tlog, .bin, .ulg, .csv; DIR/<vehicle>/... naming the "
            "vehicle) estimated through gcs fleet's code on a local Dask cluster or an "
            "existing one, cached by content in DIR/.campaign (a reload or a new flight "
            "estimates only what changed); each flight's verdicts, what was flown, its "
            "report; every model term compared across flights and trended with the "
            "fleet's flags; the table as CSV and Parquet; logs uploaded from the browser "
            "(with the operator token)."),
    )
    from gcs.campaign.command import add_arguments as add_campaign_arguments

    add_campaign_arguments(campaign)
    _add_estimation_options(campaign, "the logs")

    def run(args: argparse.Namespace) -> int:
        from gcs.campaign.command import run as run_campaign

        return run_campaign(args, _estimation_options(args))

    campaign.set_defaults(handler=run)


def _add_card_command(sub: argparse._SubParsersAction) -> None:
    """``gcs card run [CARD.toml]``: a flight-test card, headless (``gcs.card.headless``)."""
    card = sub.add_parser("card", help="flight-test cards: run one headless",
                          description="Flight-test cards (steps with pass criteria).")
    actions = card.add_subparsers(dest="card_command", required=True, metavar="ACTION")
    run_card = actions.add_parser(
        "run", help="run a card against a vehicle (default: the default card)",
        description=("Starts the station for the vehicle (--connect) and runs the card's "
                     "steps as the operator: pre-flight checks, excitation, converge to "
                     "the target accuracy (with a time-to-accuracy forecast), push and "
                     "verify, an optional fault test, excitation off, export. The "
                     "operator token comes from operator_token_file or "
                     "GCS_OPERATOR_TOKEN."))
    from gcs.card.headless import add_arguments as add_card_arguments

    add_card_arguments(run_card)
    add_settings_arguments(run_card)

    def run(args: argparse.Namespace) -> int:
        from gcs.card.headless import run as run_headless

        settings = _settings_or_exit(args, "card run")
        if settings is None:
            return 2
        return run_headless(args, settings)

    run_card.set_defaults(handler=run)


def _add_users_command(sub: argparse._SubParsersAction) -> None:
    """``gcs users add|list|remove``: the people who may watch or act (``gcs.server.users``)."""
    users = sub.add_parser(
        "users", help="the people who may watch (viewer) or act (operator), with their tokens",
        description=("The station's users file (users_file, default state_dir/users.toml): "
                     "each person's name, role and the SHA-256 of their token. A running "
                     "station reads it again when it changes."))
    actions = users.add_subparsers(dest="users_command", required=True, metavar="ACTION")
    add = actions.add_parser(
        "add", help="add a person and print their token (once: only its hash is kept)",
        description=("Adds NAME with a new random token and prints it once, with the "
                     "dashboard's address for that person when the station serves the "
                     "network and the certificate's fingerprint to check it by."))
    add.add_argument("name", help="1-32 of A-Z a-z 0-9 . _ - (the operator log's name)")
    add.add_argument("--role", choices=("viewer", "operator"), default="viewer",
                     help="viewer: reads only (default); operator: also acts")
    listing = actions.add_parser("list", help="the people in the users file")
    remove = actions.add_parser("remove", help="remove a person (their token stops working)")
    remove.add_argument("name")
    for parser in (add, listing, remove):
        add_settings_arguments(parser)

    def run(args: argparse.Namespace) -> int:
        from gcs.server.users import NAME_PATTERN, UsersError, add_user, read_users, remove_user

        command = f"users {args.users_command}"
        settings = _settings_or_exit(args, command)
        if settings is None:
            return 2
        path = settings.users_path()
        try:
            if args.users_command == "list":
                people = read_users(path)
                for r in people:
                    print(f"{r.name:<32} {r.role:<8} added {r.added or '?'}")
                print(f"{len(people)} in {path}")
                return 0
            if args.users_command == "remove":
                if not remove_user(path, args.name):
                    print(f"gcs {command}: error: {args.name} is not in {path}",
                          file=sys.stderr)
                    return 2
                print(f"removed {args.name} from {path}: their token no longer works")
                return 0
            if not NAME_PATTERN.match(args.name):
                raise UsersError(f"a name is 1-32 of A-Z a-z 0-9 . _ -, got {args.name!r}")
            token = add_user(path, args.name, args.role)
        except (UsersError, OSError) as exc:
            print(f"gcs {command}: error: {exc}", file=sys.stderr)
            return 2
        print(f"added {args.name} ({args.role}) to {path}")
        print(f"  token (shown this once): {token}")
        for line in _observer_lines(settings, token):
            print(f"  {line}")
        return 0

    for parser in (add, listing, remove):
        parser.set_defaults(handler=run)


def _observer_lines(settings, token: str) -> list[str]:
    """How a person reaches this station's dashboard with ``token``, and the certificate
    to check, when it serves the network (nothing when it serves loopback only)."""
    import socket

    from gcs.server.tls import CERT_NAME, TlsError, identity_of

    host = settings.dashboard_host
    if not settings.serves_tls(host):
        return ["the dashboard serves loopback only (dashboard_host "
                f"{host}): set it to this machine's address to serve observers"]
    if host in ("0.0.0.0", "::", ""):
        host = socket.gethostname()
    out = [f"dashboard: https://{host}:{settings.dashboard_port}/?token={token}"]
    if settings.tls_cert_file:
        cert, key = settings.tls_cert_file, settings.tls_key_file
    else:
        folder = settings.state_path() / "tls"
        cert, key = folder / CERT_NAME, folder / "station.key"
    try:
        identity = identity_of(Path(cert), Path(key), "operator")
    except (TlsError, OSError):
        out.append("certificate: made at the station's first start on the network; its "
                   "fingerprint is printed then")
    else:
        out.append(f"certificate SHA-256 fingerprint: {identity.fingerprint}")
    return out


def _version() -> str:
    from gcs import __version__

    return f"gcs {__version__}"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # The top level has no option taking a value: the first word is the subcommand.
    parser = build_parser(next((a for a in argv if not a.startswith("-")), None))
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except BrokenPipeError:
        # the reader went away (``| head``): stop quietly, as command-line tools do
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
