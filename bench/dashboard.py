"""Telemetry to dashboard latency at 100 Hz (``make bench``; DESIGN.md section 7: p95
under 100 ms).

Prints figures, asserts nothing. The simulated vehicle flies in real time behind its
MAVLink endpoint on loopback UDP; the station (link, session, viser dashboard) runs in
the same process. For every tick whose state the dashboard pushed to its clients: the
time from the vehicle handing that tick to its endpoint to the dashboard assigning its
attitude (one clock). The browser's websocket hop and render come on top (a few ms on
loopback).

    python bench/dashboard.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np
from stamped import StampedEndpoint, free_port

from gcs.server.session import StationSession
from gcs.sim.endpoint import run
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.link import Link
from gcs.ui.dashboard import Dashboard


class _TimedDashboard(Dashboard):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.shown: list[tuple[int, float, bool]] = []

    def refresh(self, snap, plots: bool = True) -> None:
        super().refresh(snap, plots)
        if snap.vehicle_time_s is not None:
            self.shown.append((round(snap.vehicle_time_s * 1e6), time.perf_counter(), plots))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="wall seconds to fly")
    args = parser.parse_args(argv)
    port = free_port()
    vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1})
    vehicle.firmware.start_estimation()
    endpoint = StampedEndpoint(vehicle, f"udpout:127.0.0.1:{port}")
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link).start()
    dashboard = _TimedDashboard(session, "bench-operator-token-0123", port=0).start()
    flying = threading.Thread(target=run, args=(vehicle, endpoint, args.seconds), daemon=True)
    flying.start()
    flying.join()
    dashboard.stop()
    session.stop()
    link.stop()
    endpoint.close()
    shown = [(at - endpoint.sent_at[us], plots) for us, at, plots in dashboard.shown
             if us in endpoint.sent_at]
    latency = 1e3 * np.array([lat for lat, _ in shown])
    plotted = 1e3 * np.array([lat for lat, plots in shown if plots])
    print("== vehicle tick -> dashboard (server side), 100 Hz telemetry ==")
    print(f"  {len(shown)} updates in {args.seconds:g} s ({len(shown) / args.seconds:.1f}/s; "
          f"session snapshots at {session.publish_rate_hz:g} Hz, plots at "
          f"{dashboard.update_rate_hz:g} Hz)")
    print(f"  latency ms: p50 {np.median(latency):.1f}  p95 {np.percentile(latency, 95):.1f}  "
          f"max {latency.max():.1f}; updates with plots p95 "
          f"{np.percentile(plotted, 95):.1f}; dashboard errors {dashboard.update_errors}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
