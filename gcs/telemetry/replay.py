"""Replaying a recorded session: a tlog's packets sent again over MAVLink, at the pace
they were recorded (or ``speed`` times faster), so the station (``gcs replay``, or any
ground station listening) sees the flight as it happened.

The packets go out exactly as recorded (bytes, sequence numbers, signatures): the
station's link, estimators, mirror and dashboard treat them as a live vehicle. A
station's tlog holds what that station sent too (its heartbeats, PARAM_SET,
COMMAND_LONG, from its system id 255): those are left out (``station_packets``), or
the station listening would hear another ground station's old commands. The pace
comes from the tlog's wall-clock stamps; ``progress(done, total)`` is called as
packets go out (a terminal progress bar, ``gcs.progress``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from gcs.contract.dialect import (
    STATION_SYSTEM_ID,
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    connect,
    packet_source,
)
from gcs.logs import LogFormatError, tlog_packets
from gcs.progress import Progress, quiet


@dataclass(frozen=True)
class ReplayStats:
    packets: int
    sent: int
    skipped_bytes: int
    recorded_s: float
    wall_s: float
    stopped: bool


class TlogReplay:
    """``TlogReplay(path, "udpout:127.0.0.1:14550", speed=4).run()``."""

    def __init__(self, path: str | Path, connection: str = "udpout:127.0.0.1:14550",
                 speed: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError("speed must be a positive number")
        self.path = Path(path)
        packets, self.skipped_bytes = tlog_packets(self.path)
        self.packets = [(stamp, packet) for stamp, packet in packets
                        if (packet_source(packet) or (0,))[0] != STATION_SYSTEM_ID]
        self.station_packets = len(packets) - len(self.packets)
        if not self.packets:
            raise LogFormatError(f"{self.path}: no MAVLink packets to replay")
        self.speed = float(speed)
        self._clock = clock
        self._sleep = sleep
        self._conn = connect(connection, VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)

    @property
    def recorded_s(self) -> float:
        return self.packets[-1][0] - self.packets[0][0]

    def run(self, should_stop: Callable[[], bool] | None = None,
            progress: Progress = quiet) -> ReplayStats:
        """Send every packet at its recorded time / speed; returns when done or when
        ``should_stop()`` (checked between packets and while waiting)."""
        first = self.packets[0][0]
        start = self._clock()
        total = len(self.packets)
        sent = 0
        stopped = False
        for index, (stamp, packet) in enumerate(self.packets):
            due = start + (stamp - first) / self.speed
            while (wait := due - self._clock()) > 0:
                if should_stop is not None and should_stop():
                    stopped = True
                    break
                self._sleep(min(wait, 0.05))
            if stopped or (should_stop is not None and should_stop()):
                stopped = True
                break
            try:
                self._conn.write(packet)
                sent += 1
            except OSError:
                pass  # nobody listening yet (ICMP refused): the replay keeps its pace
            if index % 100 == 0 or index == total - 1:
                progress(index + 1, total)
        return ReplayStats(total, sent, self.skipped_bytes, self.recorded_s,
                           self._clock() - start, stopped)

    def close(self) -> None:
        self._conn.close()
