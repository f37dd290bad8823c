"""The station's memory over a long session (``make bench``; docs/architecture.md §7: flat
over a one-hour session).

Prints figures, asserts nothing. The simulated vehicle flies an excited hover with
onboard estimation behind its MAVLink endpoint, ``--speed`` times faster than real
time, into the whole station in this process (link, session with recording, REST API,
dashboard). The process's resident memory is sampled as the flight goes on; after a
warm-up the growth per simulated hour is what a long session would add.

    python bench/memory.py [--minutes 24] [--speed 4]   (six minutes of wall time)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from stamped import free_port

from gcs.server.station import Station
from gcs.settings import Settings
from gcs.sim.endpoint import VehicleEndpoint, run
from gcs.sim.vehicle import SimulatedVehicle

WARM_UP_WALL_S = 150.0


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=24.0, help="simulated minutes")
    parser.add_argument("--speed", type=float, default=4.0, help="times real time")
    args = parser.parse_args(argv)
    udp = free_port()
    with tempfile.TemporaryDirectory() as record:
        settings = Settings(connect=f"udpin:127.0.0.1:{udp}", rest_port=0,
                            dashboard_port=0, record_dir=record)
        vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1})
        vehicle.firmware.start_estimation()
        endpoint = VehicleEndpoint(vehicle, f"udpout:127.0.0.1:{udp}")
        wall_s = 60.0 * args.minutes / args.speed
        samples: list[tuple[float, float, float]] = []
        start = time.monotonic()
        with Station(settings) as station:
            flying = threading.Thread(target=run, args=(vehicle, endpoint, wall_s),
                                      kwargs={"speed": args.speed}, daemon=True)
            flying.start()
            while flying.is_alive():
                samples.append((time.monotonic() - start, vehicle.t, _rss_mb()))
                time.sleep(2.0)
            flying.join()
            snap = station.session.snapshot()
            recorded_mb = sum(p.stat().st_size for p in Path(record).rglob("*")
                              if p.is_file()) / 1e6
        endpoint.close()
    wall = np.array([s[0] for s in samples])
    t = np.array([s[1] for s in samples])
    rss = np.array([s[2] for s in samples])
    # warm-up: the session's plot history (120 s of 10 Hz estimates, in wall time) and
    # the estimator's buffers fill first; growth after that is what a long session adds
    warm = wall > WARM_UP_WALL_S
    slope = np.polyfit(t[warm], rss[warm], 1)[0] * 3600.0 if warm.sum() > 2 else float("nan")
    print(f"== station memory, {t[-1] / 60:.1f} simulated min at {args.speed:g}x "
          f"({snap.samples} samples, link: {snap.link.describe()}) ==")
    print(f"  RSS MB: start {rss[0]:.0f}, after warm-up {rss[warm][0]:.0f}, end {rss[-1]:.0f}; "
          f"growth after warm-up {slope:+.1f} MB per simulated hour")
    print(f"  recorded to disk: {recorded_mb:.1f} MB "
          f"({recorded_mb / (t[-1] / 3600.0):.0f} MB per hour)")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
