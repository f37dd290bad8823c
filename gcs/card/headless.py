"""``gcs card run [CARD.toml]``: a test card without the dashboard.

It starts the station for the vehicle (``--connect``, the settings as for ``gcs
serve``: the session is recorded and the REST API serves ``/api/card`` meanwhile) and
runs the card as the operator. The operator token is required, and taken as the other
commands take it: ``operator_token_file`` or ``GCS_OPERATOR_TOKEN`` (``--operator-token``
works but is visible in the process list, and is warned about). The push and the
fault need confirmation: ``--yes`` confirms them as they come; otherwise the terminal
asks (type ``yes``), and without a terminal they wait for ``POST /api/card/confirm``
within the step's time. Ctrl-C aborts the card (the excitation it switched on goes
off). Prints each step as it ends and the forecast while converging; ``--json`` prints
the result alone, as JSON. Exit status: 0 passed, 1 failed or aborted, 2 bad usage.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gcs.card.card import Step


def add_arguments(card: argparse.ArgumentParser) -> None:
    card.add_argument("card", nargs="?", default=None, metavar="CARD.toml",
                      help="the card (default: the default card shipped with the station)")
    card.add_argument("--yes", action="store_true",
                      help="confirm the card's push and fault as they come")
    card.add_argument("--json", action="store_true", help="print the result as JSON only")
    card.add_argument("--timeout", type=float, default=600.0, metavar="S",
                      help="abort the card after this many seconds (default 600)")


def run(args: argparse.Namespace, settings: Any) -> int:
    from gcs.card.card import load_card
    from gcs.server.station import Station
    from gcs.server.strict_json import strict_json

    def say(text: str) -> None:
        if not args.json:
            print(text, flush=True)

    if not settings.read_operator_token():
        print("gcs card run: error: the card acts as the operator: give the operator token "
              "(operator_token_file or GCS_OPERATOR_TOKEN)", file=sys.stderr)
        return 2
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        print("gcs card run: error: --timeout must be positive", file=sys.stderr)
        return 2
    station = Station(settings, dashboard=False, say=lambda text: say(f"  {text}"))
    try:
        station.start()
    except (RuntimeError, OSError, ValueError) as exc:
        print(f"gcs card run: error: cannot start the station: {exc}", file=sys.stderr)
        return 2
    try:
        assert station.session is not None and station.cards is not None
        try:
            card = load_card(args.card, tuple(station.session.model.parameter_names))
        except (OSError, ValueError) as exc:
            print(f"gcs card run: error: {exc}", file=sys.stderr)
            return 2
        say(f"gcs card run: {card.name} ({len(card.steps)} steps) on {settings.connect}; "
            f"recording to {station.record_dir}")
        say(f"  REST API   {station.urls()['rest'].replace('/state', '/card')}")
        run_ = station.cards.start("cli", card, auto_confirm=_confirmer(args, say))
        result = _follow(run_, args.timeout, say)
    finally:
        station.stop(reason="card finished")
    if args.json:
        print(json.dumps(strict_json(result), indent=2))
    else:
        say(f"gcs card run: {result['state'].upper()}; session in {station.record_dir}")
    return 0 if result["state"] == "passed" else 1


def _confirmer(args: argparse.Namespace, say):
    def confirm(step: Step, what: str) -> bool:  # noqa: F821 (a type only)
        if args.yes:
            say(f"  confirmed (--yes): {what}")
            return True
        if sys.stdin.isatty():
            answer = input(f"  {step.name}: {what}? type yes to confirm: ")
            return answer.strip().lower() == "yes"
        say(f"  {step.name}: waiting for POST /api/card/confirm: {what}")
        return False
    return confirm


def _follow(run_: Any, timeout_s: float, say) -> dict[str, Any]:
    """Print each step as it ends, the forecast every few seconds; abort on Ctrl-C or
    after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    reported = 0
    last_forecast = 0.0
    try:
        while not run_.wait(0.25):
            status = run_.status()
            reported = _report_steps(status, reported, say)
            step = status.get("current_step")
            now = time.monotonic()
            if step and step["kind"] == "converge" and now - last_forecast >= 2.0:
                last_forecast = now
                say("    " + " | ".join(p["text"] for p in status["prediction"]))
            if now > deadline:
                run_.abort(f"the command's --timeout ({timeout_s:g} s)")
                run_.wait(30.0)
                break
    except KeyboardInterrupt:
        run_.abort("the operator (Ctrl-C)")
        run_.wait(30.0)
    _report_steps(run_.status(), reported, say)
    return run_.result()


def _report_steps(status: dict[str, Any], reported: int, say) -> int:
    steps = status["steps"]
    running = status["state"] == "running"
    while reported < len(steps) and steps[reported]["state"] in (
            "passed", "failed", "skipped", "aborted", "not run") and not (
            running and status["current"] == reported):  # (export: said before it writes)
        s = steps[reported]
        took = "" if s["duration_s"] is None else f" ({s['duration_s']:.1f} s)"
        say(f"  {reported + 1}. {s['name']}: {s['state'].upper()}{took}: {s['message']}")
        reported += 1
    return reported
