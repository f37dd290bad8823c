"""Who the vehicle is, and what the link says of itself, against hostile peers on
loopback: a stray heartbeat locks nobody out, two senders with one id are flagged,
unknown message ids leave nothing behind, and signing says what is wrong."""

from __future__ import annotations

import os
import struct
import time

import pytest
from test_link import KEY, FakeVehicle, free_port, wait_for

from gcs.contract.dialect import mavlink
from gcs.telemetry.link import Link, SampleFeed


@pytest.fixture
def port():
    return free_port()


def _ticks(vehicle: FakeVehicle, n: int, t0: float = 0.0) -> None:
    for k in range(n):
        vehicle.tick(t0 + 0.01 * k, (0.01, 0.02, 0.0), (1500, 1510, 1490, 1500))


def test_a_stray_heartbeat_locks_nobody_out(port):
    with Link(f"udpin:127.0.0.1:{port}") as link:
        stray = FakeVehicle(port, system=42)
        real = FakeVehicle(port, system=1)
        try:
            feed = SampleFeed(link)
            samples = []
            feed.subscribe(samples.append)
            stray.heartbeat()
            assert wait_for(lambda: 42 in link.health().systems)
            real.heartbeat()
            _ticks(real, 50)
            assert wait_for(lambda: len(samples) >= 40)
            health = link.health()
            assert health.vehicle == (1, 1) and health.connected
            assert health.systems[42]["type"] == "MAV_TYPE_QUADROTOR"
            assert health.systems[42]["telemetry"] == 0
        finally:
            stray.close()
            real.close()


def test_a_pinned_vehicle_is_the_only_one(port):
    with Link(f"udpin:127.0.0.1:{port}", vehicle_system=7) as link:
        one, seven = FakeVehicle(port, system=1), FakeVehicle(port, system=7)
        try:
            one.heartbeat()
            _ticks(one, 20)
            seven.heartbeat()
            assert wait_for(lambda: link.health().connected)
            assert link.vehicle[0] == 7 and link.health().other_messages >= 41
        finally:
            one.close()
            seven.close()


def test_two_senders_with_the_vehicles_id_are_flagged(port):
    with Link(f"udpin:127.0.0.1:{port}") as link:
        a, b = FakeVehicle(port, system=1), FakeVehicle(port, system=1)
        try:
            for vehicle in (a, b):
                vehicle.heartbeat()
                _ticks(vehicle, 5)
            assert wait_for(lambda: link.health().conflict is not None)
            health = link.health()
            assert "two senders claim system 1" in health.conflict
            assert health.status == "degraded" and health.conflict in health.problems
        finally:
            a.close()
            b.close()


def test_unknown_message_ids_leave_nothing_behind(port):
    with Link(f"udpin:127.0.0.1:{port}") as link:
        vehicle = FakeVehicle(port)
        try:
            vehicle.heartbeat()
            for msg_id in range(20000, 22000):  # ids the dialect does not have
                payload = os.urandom(8)
                header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1,
                                     msg_id & 0xFFFF, msg_id >> 16)
                vehicle.raw(header + payload + b"\x00\x00")
                if msg_id % 100 == 0:
                    time.sleep(0.01)  # the kernel's buffer, not the link, would drop
            vehicle.heartbeat()
            assert wait_for(lambda: link.health().unknown_messages >= 1000)
            assert len(link._conn.messages) < 20  # nothing kept per unknown id
            assert len(link.health().rates_hz) < 5
        finally:
            vehicle.close()


@pytest.mark.parametrize(("station_key", "vehicle_key", "word"), [
    (None, None, "off"),
    (None, KEY, "no key: the vehicle signs"),
    (KEY, KEY, "on"),
    (KEY, bytes(32), "wrong key"),
    (KEY, None, "vehicle unsigned"),
])
def test_signing_says_what_is_wrong(port, station_key, vehicle_key, word):
    with Link(f"udpin:127.0.0.1:{port}", signing_key=station_key) as link:
        vehicle = FakeVehicle(port, key=vehicle_key)
        try:
            vehicle.heartbeat(mavlink.MAV_TYPE_QUADROTOR)
            _ticks(vehicle, 5)
            assert wait_for(lambda: link.health().signing == word), link.health().signing
            if word not in ("off", "on") and link.health().connected:
                assert f"signing: {word}" in link.health().problems
        finally:
            vehicle.close()
