"""Packet loss as the station reports it, against what a dropping, reordering relay on
loopback really did (gcs.telemetry.sequence through the real link)."""

from __future__ import annotations

import time

import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.telemetry.link import Link
from gcs.telemetry.netem import LinkEmulator
from gcs.telemetry.sequence import SequenceCounter


def test_counter_tells_late_and_duplicate_packets_from_lost_ones():
    counter = SequenceCounter()
    order = [250, 251, 253, 252, 254, 254, 255, 0, 3, 1, 2, 250]
    for k, seq in enumerate(order):
        counter.add((1, 1), seq, 0.01 * k)
    stats = counter.stats
    # 253 before 252 (late), 254 twice (duplicate), 0 then 3: 1, 2 late; 250 is an old
    # duplicate (it arrived first)
    assert (stats.lost, stats.late, stats.duplicates) == (0, 3, 2)
    assert stats.received == 10


def test_counter_counts_across_the_wrap_and_resyncs_after_silence():
    counter = SequenceCounter(resync_s=0.5)
    sent = [s % 256 for s in range(1000)]
    for k, seq in enumerate(sent):
        if k % 10 != 3:
            counter.add((1, 1), seq, 0.001 * k)
    assert counter.stats.lost == 100 and counter.stats.received == 900
    counter.add((1, 1), 77, 10.0)  # after a 9 s silence: no guess at what was missed
    assert counter.stats.lost == 100 and counter.stats.resyncs == 1


@pytest.mark.parametrize("drop", [0.0, 0.05, 0.20])
def test_reported_loss_is_the_real_loss_through_a_lossy_reordering_relay(drop):
    station_port = free_udp_port()
    with FlyingVehicle(speed=2.0, seed=4, max_wall_s=20.0) as flying, LinkEmulator(
            flying.port, station_port, jitter_s=0.03, drop_probability=drop,
            seed=7) as relay, Link(f"udpin:127.0.0.1:{station_port}") as link:
        wait_for(lambda: link.health().messages_received > 2500, 15.0, "2500 messages")
        flying._stop.set()  # stop sending, let the last datagrams through
        time.sleep(0.2)
        health = link.health()
    real = relay.uplink_loss_percent
    assert health.loss_percent == pytest.approx(real, abs=1.0), (health, real)
    if drop:
        assert health.late_packets > 0  # jitter reordered packets: late, not lost
