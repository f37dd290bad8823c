"""``gcs campaign DIR``: the sessions page of a folder of flights, without a vehicle.

Serves ``gcs.campaign.web.campaign_app`` with uvicorn on 127.0.0.1 (``--host`` to
change it), over a campaign of DIR (``gcs.campaign.engine``) whose work runs on a local
Dask cluster (``--workers``) or an existing one (``--scheduler``). The operator token
that unlocks uploads is the station's (``operator_token`` / ``operator_token_file`` of
the settings, or ``GCS_OPERATOR_TOKEN``), else one made for this run and printed once.
Runs until Ctrl-C or SIGTERM (``--duration`` for a bounded run).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from gcs.campaign.engine import DEFAULT_MEMORY_LIMIT, DEFAULT_NICE, DEFAULT_WORKERS
from gcs.campaign.upload import DEFAULT_MAX_BYTES

DEFAULT_PORT = 8090


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", type=Path, metavar="DIR",
                        help="the campaign folder: logs and session folders, searched "
                             "recursively (DIR/<vehicle>/... names the vehicle)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"port (default {DEFAULT_PORT}; 0: any free one)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="an existing Dask scheduler (its workers need gcs installed "
                             "and the folder at the same path; default: a local cluster)")
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS,
                        help=f"worker processes of the local cluster (default "
                             f"{DEFAULT_WORKERS})")
    parser.add_argument("--memory-limit", default=DEFAULT_MEMORY_LIMIT, metavar="SIZE",
                        help=f"memory per local worker (default {DEFAULT_MEMORY_LIMIT}); a "
                             "log that needs more is recorded with that error")
    parser.add_argument("--nice", type=int, default=DEFAULT_NICE,
                        help=f"the local workers' lowered priority (default {DEFAULT_NICE})")
    parser.add_argument("--max-upload-mb", type=float, default=DEFAULT_MAX_BYTES / 1e6,
                        metavar="MB", help="the largest upload accepted (default "
                                           f"{DEFAULT_MAX_BYTES / 1e6:.0f} MB)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="seconds to run (default: until Ctrl-C)")


def run(args: argparse.Namespace, options: dict) -> int:
    """0 after a clean stop, 2 on a user error."""
    from gcs.campaign.engine import Campaign
    from gcs.campaign.web import campaign_app
    from gcs.server.app import bound_address, serve, stop
    from gcs.server.auth import new_token
    from gcs.settings import SettingsError, load

    err = sys.stderr
    folder: Path = args.folder
    if not folder.is_dir():
        print(f"gcs campaign: error: {folder}: no such folder", file=err)
        return 2
    if args.workers < 1 or args.max_upload_mb <= 0:
        print("gcs campaign: error: --workers must be at least 1 and --max-upload-mb "
              "positive", file=err)
        return 2
    try:
        token = load()[0].read_operator_token()
    except SettingsError as exc:
        print(f"gcs campaign: error: {exc}", file=err)
        return 2
    generated = not token
    token = token or new_token()
    campaign = Campaign(folder, options=options, scheduler=args.scheduler,
                        workers=args.workers, memory_limit=args.memory_limit, nice=args.nice)
    try:
        app = campaign_app(campaign, token, hosts=(args.host,),
                           max_upload_bytes=int(args.max_upload_mb * 1e6),
                           title=f"Flight-test campaign: {folder.resolve().name}")
    except OSError as exc:
        print(f"gcs campaign: error: {folder}: {exc}", file=err)
        return 2
    try:
        server = serve(app, args.host, args.port)
    except RuntimeError as exc:
        campaign.close()
        print(f"gcs campaign: error: {exc}", file=err)
        return 2
    host, port = bound_address(server[0])
    shown = f"[{host}]" if ":" in host else host
    where = args.scheduler or f"local cluster, {args.workers} worker(s)"
    print(f"gcs campaign: {folder.resolve()} ({where})\n"
          f"  sessions page  http://{shown}:{port}/", flush=True)
    if generated:
        print(f"  operator token for uploads (this run only): {token}", flush=True)
    print("  Ctrl-C to stop", flush=True)
    stopped = threading.Event()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: stopped.set())
    try:
        stopped.wait(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        stop(*server)
        campaign.close()
    print("gcs campaign: stopped", flush=True)
    return 0
