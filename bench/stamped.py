"""Shared by the MAVLink benches: a free loopback port, and a vehicle endpoint that
notes when each tick was handed to it (to time what the station does with it)."""

from __future__ import annotations

import socket
import time

from gcs.sim.endpoint import VehicleEndpoint


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class StampedEndpoint(VehicleEndpoint):
    """``sent_at[time_usec]``: the wall time (perf_counter) each tick was sent."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.sent_at: dict[int, float] = {}

    def on_tick(self, record) -> None:
        self.sent_at[round(record.imu.t_s * 1e6)] = time.perf_counter()
        super().on_tick(record)
