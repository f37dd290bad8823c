"""Real-time pacing of the simulated vehicle, with a fake clock and for real."""

import time

import pytest

from gcs.sim.clock import RealTimeRunner
from gcs.sim.vehicle import SimulatedVehicle


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def test_paces_one_tick_per_control_period():
    clock = FakeClock()
    vehicle = SimulatedVehicle(seed=0)
    stats = RealTimeRunner(vehicle, clock=clock, sleep=clock.sleep).run(2.0)
    assert stats.ticks == pytest.approx(200, abs=1)
    assert vehicle.t == pytest.approx(2.0, abs=0.011)
    assert stats.overruns == 0


def test_a_stalled_machine_skips_the_backlog_instead_of_running_behind():
    clock = FakeClock()
    vehicle = SimulatedVehicle(seed=0)
    ticks = []

    def on_tick(record):
        ticks.append(record)
        if len(ticks) == 50:
            clock.now += 1.0  # the machine froze for a second

    stats = RealTimeRunner(vehicle, clock=clock, sleep=clock.sleep).run(3.0, on_tick)
    assert stats.overruns == 1
    # simulated time lost the frozen second instead of replaying it at full speed
    assert vehicle.t == pytest.approx(2.0, abs=0.15)


def test_real_wall_clock_pacing():
    vehicle = SimulatedVehicle(seed=0)
    start = time.monotonic()
    stats = RealTimeRunner(vehicle).run(0.5)
    wall = time.monotonic() - start
    assert 0.5 <= wall < 0.8
    assert vehicle.t == pytest.approx(0.5, abs=0.05)
    assert stats.ticks >= 45
