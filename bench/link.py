"""The MAVLink path from the simulated vehicle to the station's samples (``make bench``).

Prints figures, asserts nothing. The vehicle (``gcs.sim.endpoint``) flies an excited
hover with onboard estimation on, in real time and then faster, sending on loopback
UDP; the station's ``Link`` + ``SampleFeed`` turn its telemetry into samples. For every
sample: the latency from the vehicle handing the tick to its endpoint to the sample
reaching a station subscriber (one process, one clock), and whether any were lost.

    python bench/link.py [--seconds 10] [--reorder-ms 20]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from stamped import StampedEndpoint, free_port

from gcs.sim.endpoint import run
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.link import Link, SampleFeed


def measure(seconds: float, speed: float, reorder_s: float) -> dict:
    port = free_port()
    vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1})
    vehicle.firmware.start_estimation()
    endpoint = StampedEndpoint(vehicle, f"udpout:127.0.0.1:{port}")
    received: list[tuple[int, float]] = []
    with Link(f"udpin:127.0.0.1:{port}") as link:
        feed = SampleFeed(link, max_reorder_s=reorder_s)
        feed.subscribe(lambda s: received.append((round(s.t_s * 1e6), time.perf_counter())))
        start = time.perf_counter()
        stats = run(vehicle, endpoint, seconds, speed=speed)
        wall = time.perf_counter() - start
        time.sleep(0.3)  # the last samples in flight
        health = link.health()
        feed.close()
    endpoint.close()
    latency = np.array([at - endpoint.sent_at[us] for us, at in received
                        if us in endpoint.sent_at])
    return {
        "ticks": len(endpoint.sent_at), "samples": len(received), "wall_s": wall,
        "simulated_s": vehicle.t, "latency_ms": 1e3 * latency,
        "messages_out": stats.messages_out, "lost": health.lost_packets,
        "bad": health.bad_packets,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds per run")
    parser.add_argument("--reorder-ms", type=float, default=20.0,
                        help="the sample feed's reorder window (default 20 ms, the product's)")
    args = parser.parse_args(argv)
    print("== vehicle -> station samples over loopback UDP ==")
    for speed in (1.0, 3.0, 10.0):
        m = measure(args.seconds, speed, args.reorder_ms / 1e3)
        lat = m["latency_ms"]
        rate = m["messages_out"] / m["wall_s"]
        print(f"  {speed:4g}x real time ({m['simulated_s'] / m['wall_s']:.1f}x achieved, "
              f"{rate:.0f} messages/s): {m['samples']}/{m['ticks']} ticks as samples, "
              f"{m['lost']} lost, {m['bad']} bad; latency ms p50 {np.median(lat):.1f} "
              f"p95 {np.percentile(lat, 95):.1f} max {lat.max():.1f}")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
