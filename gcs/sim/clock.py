"""Real-time pacing for the simulated vehicle.

The firmware and the plant know nothing of wall time: ``SimulatedVehicle.step()``
advances one control period. Headless scenarios call it in a tight loop; a vehicle
that a ground station talks to must instead keep pace with the wall clock, which is
what ``RealTimeRunner`` does: it steps whenever the vehicle falls behind wall time,
sleeps until the next tick otherwise, and, if the machine cannot keep up, drops the
backlog (counting the overruns) rather than running ever further behind.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from gcs.sim.vehicle import SimulatedVehicle, TickRecord


@dataclass
class PacingStats:
    ticks: int = 0
    overruns: int = 0  # times the runner fell more than ``max_lag_s`` behind and skipped
    worst_lag_s: float = 0.0


class RealTimeRunner:
    """Step ``vehicle`` at its control rate against ``clock`` (seconds)."""

    def __init__(
        self,
        vehicle: SimulatedVehicle,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        max_lag_s: float = 0.1,
    ) -> None:
        if not max_lag_s > 0:
            raise ValueError("max_lag_s must be positive")
        self.vehicle = vehicle
        self._clock = clock
        self._sleep = sleep
        self.max_lag_s = max_lag_s
        self.stats = PacingStats()

    def run(self, duration_s: float, on_tick: Callable[[TickRecord], None] | None = None,
            should_stop: Callable[[], bool] | None = None) -> PacingStats:
        """Fly for ``duration_s`` of wall time (or until ``should_stop()``)."""
        dt = self.vehicle.dt
        deadline = self._clock() + duration_s
        origin = self._clock() - self.vehicle.t  # wall time of simulated t = 0
        while True:
            wall = self._clock()
            if wall >= deadline or (should_stop is not None and should_stop()):
                return self.stats
            lag = wall - (origin + self.vehicle.t)  # how late the next tick is
            if lag < -1e-6:  # not yet due (a microsecond's slack: clocks are discrete)
                self._sleep(min(-lag, dt))
                continue
            if lag > self.max_lag_s:
                # Cannot keep up: skip the backlog in wall time, not in simulated time.
                self.stats.overruns += 1
                origin += lag
            self.stats.worst_lag_s = max(self.stats.worst_lag_s, min(lag, self.max_lag_s))
            record = self.vehicle.step()
            self.stats.ticks += 1
            if on_tick is not None:
                on_tick(record)
