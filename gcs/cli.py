"""The ``gcs`` command: one place for every subcommand's arguments."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcs", description="Ground control station for NDI + FTR quadrotors."
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_excitation_command(sub)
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


def _version() -> str:
    from gcs import __version__

    return f"gcs {__version__}"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.handler(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
