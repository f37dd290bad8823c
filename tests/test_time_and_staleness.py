"""Time and staleness through the real link and session: a spoofed far-future packet
freezes nothing, a silent vehicle makes every estimate stale, and a restarted vehicle
(its clock from zero again) is estimated afresh within 2 s."""

from __future__ import annotations

import time

import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.contract.dialect import HIGHRES_IMU_GYRO_FIELDS, connect
from gcs.server.session import StationSession
from gcs.telemetry.link import Link


@pytest.fixture
def station():
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link).start()
    yield port, session
    session.stop()
    link.stop()


def _roll_t(session) -> float | None:
    roll = session.snapshot().station.get("roll")
    return None if roll is None else roll.t


def test_a_far_future_packet_does_not_freeze_the_estimates(station):
    port, session = station
    with FlyingVehicle(speed=2.0, seed=7, max_wall_s=20.0, port=port) as flying:
        wait_for(lambda: (_roll_t(session) or 0) > 2.0, 10.0, "estimates")
        spoof = connect(f"udpout:127.0.0.1:{port}", 1, 1)
        spoof.mav.highres_imu_send(2**63, 0, 0, 0, 0.1, 0.1, 0.1, 0, 0, 0, 0, 0, 0, 0,
                                   HIGHRES_IMU_GYRO_FIELDS)
        spoof.mav.servo_output_raw_send((2**63) % 2**32, 0, *[1500] * 4, 0, 0, 0, 0)
        spoof.close()
        t_spoof = flying.t
        wait_for(lambda: (_roll_t(session) or 0) > t_spoof + 2.0, 10.0,
                 "estimates 2 s past the spoofed packet")
    assert session.feed.stats.rejected_jumps >= 1


def test_silence_makes_every_estimate_stale_and_a_restart_resumes_within_2_s(station):
    port, session = station
    with FlyingVehicle(speed=2.0, seed=8, max_wall_s=20.0, port=port) as first:
        wait_for(lambda: (_roll_t(session) or 0) > 4.0 and first.t > 6.0, 15.0, "estimates")
    wait_for(lambda: session.snapshot().stale, 2.0, "the estimates to turn stale")
    snap = session.snapshot()
    for source in ("station", "onboard"):
        for axis in snap.verdicts.get(source, {}):
            verdict = snap.verdict(source, axis)
            assert verdict.word == "stale" and not verdict.usable, (source, axis)
    with FlyingVehicle(speed=1.0, seed=9, max_wall_s=20.0, port=port) as second:
        start = time.monotonic()
        wait_for(lambda: not session.snapshot().stale and (_roll_t(session) or 99) < 3.0
                 and session.snapshot().station["roll"].ok, 4.0,
                 "fresh station estimates of the restarted vehicle")
        resumed_s = time.monotonic() - start
        wait_for(lambda: session.snapshot().onboard.get("roll") is not None
                 and session.snapshot().onboard["roll"].t < second.t + 0.5, 4.0,
                 "the restarted vehicle's onboard estimates")
    assert resumed_s < 2.0, f"estimates resumed {resumed_s:.2f} s after the vehicle came back"
