"""Link and SampleFeed over real UDP sockets on 127.0.0.1, against a fake vehicle that
speaks plain pymavlink. Every wait is bounded by a deadline."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from gcs.contract.dialect import (
    HIGHRES_IMU_GYRO_FIELDS,
    STATION_COMPONENT_ID,
    STATION_SYSTEM_ID,
    connect,
    mavlink,
)
from gcs.telemetry.link import Link, LinkHealth, SampleFeed

HOST = "127.0.0.1"
DEADLINE_S = 3.0
KEY = bytes(range(32))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s: float = DEADLINE_S, period_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


class FakeVehicle:
    """A vehicle as the contract says: sysid 1 compid 1, HEARTBEAT, per-tick telemetry."""

    def __init__(self, port: int, system: int = 1, component: int = 1,
                 key: bytes | None = None) -> None:
        self.conn = connect(f"udpout:{HOST}:{port}", system, component)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.mav = self.conn.mav

    def heartbeat(self, mav_type: int = mavlink.MAV_TYPE_QUADROTOR) -> None:
        self.mav.heartbeat_send(mav_type, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)

    def tick(self, t_s: float, gyro, servo) -> None:
        t_us = round(t_s * 1e6)
        self.mav.highres_imu_send(t_us, 0, 0, -9.81, *gyro, 0, 0, 0, 0, 0, 0, 0,
                                  HIGHRES_IMU_GYRO_FIELDS)
        self.mav.servo_output_raw_send(t_us % 2**32, 0, *servo, 0, 0, 0, 0)

    def named(self, name: str, value: float) -> None:
        self.mav.named_value_float_send(0, name.encode(), value)

    def raw(self, data: bytes) -> None:
        self.conn.write(data)

    def close(self) -> None:
        self.conn.close()


class Recorder:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list = []

    def __call__(self, item) -> None:
        with self.lock:
            self.items.append(item)

    def types(self) -> list[str]:
        with self.lock:
            return [m.get_type() for m in self.items]

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)


@pytest.fixture
def port():
    return free_port()


@pytest.fixture
def link(port):
    with Link(f"udpin:{HOST}:{port}", heartbeat_timeout_s=0.5) as lk:
        yield lk


@pytest.fixture
def vehicle(port):
    v = FakeVehicle(port)
    yield v
    v.close()


def test_bad_configuration_is_refused():
    for kwargs, message in (
        ({"heartbeat_timeout_s": 0}, "heartbeat_timeout_s must be a finite number > 0, got 0"),
        ({"heartbeat_timeout_s": float("inf")}, "heartbeat_timeout_s must be .*got inf"),
        ({"signing_key": b"short"}, "a MAVLink signing key is 32 bytes"),
        ({"clock": 3.0}, "clock must be a callable"),
        ({"rate_window_s": -1}, "rate_window_s must be a finite number > 0, got -1"),
    ):
        with pytest.raises(ValueError, match=message):
            Link(f"udpin:{HOST}:1", **kwargs)
    with pytest.raises(ValueError, match="connection must be a pymavlink connection string"):
        Link("")
    with pytest.raises(RuntimeError, match="the link is not running"):
        Link(f"udpin:{HOST}:1").send(None)


def test_heartbeat_connects_learns_the_vehicle_and_is_answered(link, vehicle):
    health = link.health()
    assert not health.connected and health.heartbeat_age_s is None
    assert health.describe() == "no heartbeat yet"
    assert link.vehicle == (1, 1)  # the contract's default until a heartbeat says
    vehicle.heartbeat()
    assert wait_for(lambda: link.health().connected)
    assert link.vehicle == (1, 1)
    # The station's heartbeat reaches the vehicle (udpin answers whoever spoke).
    hb = vehicle.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=DEADLINE_S)
    assert hb is not None
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (STATION_SYSTEM_ID,
                                                           STATION_COMPONENT_ID)
    assert hb.type == mavlink.MAV_TYPE_GCS and hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    vehicle.heartbeat()  # (the fixture's heartbeat timeout is short)
    assert wait_for(lambda: link.health().heartbeat_age_s < 0.3)
    assert link.health().describe() == "link degraded: no IMU (nominal 100 Hz)"
    assert link.health().status == "degraded"


def test_vehicle_id_is_learnt_from_a_vehicle_heartbeat(port, link):
    station = FakeVehicle(port, system=7, component=190)
    vehicle = FakeVehicle(port, system=42, component=1)
    try:
        got = Recorder()
        link.subscribe(got)
        station.heartbeat(mavlink.MAV_TYPE_GCS)  # not a vehicle: ignored for the id
        vehicle.heartbeat()
        time.sleep(0.2)
        assert link.vehicle == (1, 1)  # a heartbeat alone from another system: not yet
        for k in range(10):  # it streams telemetry: it is the vehicle
            vehicle.tick(0.01 * k, (0.0, 0.0, 0.0), (1500,) * 4)
        assert wait_for(lambda: link.vehicle == (42, 1))
        vehicle.named("x", 1.0)
        station.named("y", 2.0)
        assert wait_for(lambda: "NAMED_VALUE_FLOAT" in got.types())
        assert wait_for(lambda: link.health().other_messages >= 2)
        names = [m.name for m in got.snapshot() if m.get_type() == "NAMED_VALUE_FLOAT"]
        assert names == ["x"]  # only the vehicle's messages are delivered
    finally:
        station.close()
        vehicle.close()


def test_samples_arrive_in_order_and_equal_what_was_sent(link, vehicle):
    feed = SampleFeed(link)
    got = Recorder()
    feed.subscribe(got)
    rng = np.random.default_rng(3)
    n = 100
    t = 12.0 + 0.01 * np.arange(n)
    gyro = rng.uniform(-3, 3, size=(n, 3))
    servo = rng.integers(1100, 1900, size=(n, 4))
    for i in range(n):  # 100 Hz, as the vehicle does
        if i % 25 == 0:
            vehicle.heartbeat()
        vehicle.tick(t[i], gyro[i], servo[i])
        time.sleep(0.01)
    assert wait_for(lambda: len(got.snapshot()) >= n - 6)
    health = link.health()
    assert 50 < health.rates_hz["HIGHRES_IMU"] < 150
    assert "Hz IMU" in health.describe()
    feed.flush()
    samples = got.snapshot()
    assert len(samples) == n
    np.testing.assert_array_equal([s.t_s for s in samples], np.round(t * 1e6) / 1e6)
    sig = np.array([s.signals for s in samples])
    np.testing.assert_array_equal(sig[:, :3], gyro.astype(np.float32))  # float32 on the wire
    np.testing.assert_array_equal(sig[:, 3:], servo)
    assert feed.stats.emitted == n and feed.stats.dropped == 0
    feed.close()


def test_feed_ignores_imu_without_gyro_fields(link, vehicle):
    feed = SampleFeed(link)
    vehicle.heartbeat()
    vehicle.mav.highres_imu_send(1000, 0, 0, 0, 0.1, 0.2, 0.3, 0, 0, 0, 0, 0, 0, 0, 0)
    assert wait_for(lambda: feed.ignored_messages == 1)
    assert feed.stats.emitted == 0


class Streaming:
    """The fake vehicle running: heartbeats at 10 Hz and telemetry at 100 Hz, from a thread."""

    def __init__(self, vehicle: FakeVehicle) -> None:
        self.vehicle = vehicle
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        i = 0
        while not self.stop.wait(0.01):
            if i % 10 == 0:
                self.vehicle.heartbeat()
            self.vehicle.tick(0.01 * i, (0.1, 0.2, 0.3), (1500, 1500, 1500, 1500))
            i += 1

    def __enter__(self) -> Streaming:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(timeout=DEADLINE_S)


def test_lost_link_then_reconnect(link, vehicle):
    with Streaming(vehicle):
        assert wait_for(lambda: link.health().connected)
        assert wait_for(lambda: link.health().rates_hz.get("HIGHRES_IMU", 0) > 50)
    # The vehicle goes quiet: after heartbeat_timeout_s (0.5 s) the link is down.
    assert wait_for(lambda: not link.health().connected, timeout_s=2.0)
    health = link.health()
    assert health.heartbeat_age_s > 0.5 and health.message_age_s > 0.4
    assert health.describe().startswith("no heartbeat for ")
    with Streaming(vehicle):
        assert wait_for(lambda: link.health().connected)
        assert link.health().heartbeat_age_s < 0.5


def test_sequence_gaps_count_lost_packets_across_the_wrap(link, vehicle):
    vehicle.mav.seq = 250  # the first packet sets the reference
    for _ in range(20):  # through 255 -> 0: no loss
        vehicle.named("a", 0.0)
    assert wait_for(lambda: link.health().messages_received == 20)
    assert link.health().lost_packets == 0
    vehicle.mav.seq = (vehicle.mav.seq + 3) % 256  # skip 3
    vehicle.named("b", 0.0)
    vehicle.mav.seq = (vehicle.mav.seq + 1) % 256  # skip 1
    vehicle.named("c", 0.0)
    assert wait_for(lambda: link.health().messages_received == 22)
    health = link.health()
    assert health.lost_packets == 4
    assert health.loss_percent == pytest.approx(100 * 4 / 26)


def test_garbage_and_corrupted_packets_are_counted_not_delivered(port, link, vehicle):
    got = Recorder()
    link.subscribe(got)
    vehicle.heartbeat()
    assert wait_for(lambda: link.health().connected)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"\x00\x01 this is not mavlink \x7f", (HOST, port))
    good = vehicle.mav.named_value_float_encode(0, b"corrupt", 1.0)
    packet = bytearray(good.pack(vehicle.mav))
    packet[14] ^= 0xFF  # a payload byte: the CRC no longer matches
    vehicle.raw(bytes(packet))
    assert wait_for(lambda: link.health().bad_packets >= 2)
    health = link.health()
    assert health.bad_bytes >= 20
    # Still working afterwards.
    vehicle.named("after", 2.0)
    assert wait_for(lambda: any(getattr(m, "name", "") == "after" for m in got.snapshot()))
    names = [m.name for m in got.snapshot() if m.get_type() == "NAMED_VALUE_FLOAT"]
    assert names == ["after"]
    assert "BAD_DATA" not in got.types()
    assert "bad packets" in link.health().describe()


def test_a_truncated_datagram_does_not_swallow_the_next_packet(link, vehicle):
    """A datagram cut inside a packet: its tail is dropped at the datagram's end and
    counted, and the good packet in the next datagram is delivered."""
    got = Recorder()
    link.subscribe(got)
    cut = vehicle.mav.named_value_float_encode(0, b"cut", 1.0).pack(vehicle.mav)
    vehicle.raw(bytes(cut[: len(cut) // 2]))
    vehicle.named("whole", 2.0)
    assert wait_for(lambda: any(getattr(m, "name", "") == "whole" for m in got.snapshot()))
    assert link.health().bad_packets >= 1
    assert [m.name for m in got.snapshot() if m.get_type() == "NAMED_VALUE_FLOAT"] == ["whole"]


def test_a_raising_callback_is_counted_and_others_still_get_messages(link, vehicle):
    def boom(msg):
        raise RuntimeError("subscriber bug")

    got = Recorder()
    link.subscribe(boom)
    link.subscribe(got)
    for i in range(5):
        vehicle.named(f"m{i}", float(i))
    assert wait_for(lambda: len(got.snapshot()) == 5)
    assert link.health().callback_errors == 5
    unsubscribe = link.subscribe(got)
    unsubscribe()
    unsubscribe()  # idempotent
    vehicle.named("last", 9.0)
    assert wait_for(lambda: len(got.snapshot()) == 6)  # delivered once, thread alive


def test_send_is_thread_safe(link, vehicle):
    vehicle.heartbeat()  # so that udpin knows where to send
    assert wait_for(lambda: link.health().connected)
    received = []

    def drain():
        deadline = time.monotonic() + DEADLINE_S
        while len(received) < 200 and time.monotonic() < deadline:
            m = vehicle.conn.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.2)
            if m is not None:
                received.append(m)

    reader = threading.Thread(target=drain)
    reader.start()

    def burst(tag):
        for i in range(50):
            link.send(link.mav.named_value_float_encode(i, tag.encode(), float(i)))

    senders = [threading.Thread(target=burst, args=(f"s{k}",)) for k in range(4)]
    for th in senders:
        th.start()
    for th in senders:
        th.join(timeout=DEADLINE_S)
    reader.join(timeout=DEADLINE_S + 1)
    assert len(received) == 200
    for k in range(4):
        assert [m.time_boot_ms for m in received if m.name == f"s{k}"] == list(range(50))


def test_stop_is_prompt_and_idempotent(port):
    lk = Link(f"udpin:{HOST}:{port}").start()
    time.sleep(0.1)
    t0 = time.monotonic()
    lk.stop()
    assert time.monotonic() - t0 < 1.0
    assert not lk.running
    lk.stop()
    with pytest.raises(RuntimeError, match="the link is not running"):
        lk.send(None)
    with pytest.raises(RuntimeError, match="a Link is started once"):
        lk.start()


def test_signed_messages_flow_with_the_same_key(port):
    with Link(f"udpin:{HOST}:{port}", signing_key=KEY) as lk:
        vehicle = FakeVehicle(port, key=KEY)
        try:
            got = Recorder()
            lk.subscribe(got)
            vehicle.heartbeat()
            vehicle.named("signed", 1.0)
            assert wait_for(lambda: "NAMED_VALUE_FLOAT" in got.types())
            assert lk.health().connected and lk.health().signature_rejected == 0
            assert all(m.get_signed() for m in got.snapshot())
            # The station signs too: the vehicle (same key) accepts its heartbeat.
            hb = vehicle.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=DEADLINE_S)
            assert hb is not None and hb.get_signed()
        finally:
            vehicle.close()


@pytest.mark.parametrize("vehicle_key", [None, bytes(32)])
def test_unsigned_or_wrongly_signed_vehicle_is_ignored(port, vehicle_key):
    with Link(f"udpin:{HOST}:{port}", signing_key=KEY) as lk:
        vehicle = FakeVehicle(port, key=vehicle_key)
        try:
            got = Recorder()
            lk.subscribe(got)
            for _ in range(5):
                vehicle.heartbeat()
                vehicle.named("unsigned", 1.0)
            assert wait_for(lambda: lk.health().signature_rejected == 10)
            health = lk.health()
            assert got.snapshot() == []
            assert not health.connected and health.messages_received == 0
            assert health.bad_packets == 0
        finally:
            vehicle.close()


def test_health_is_a_frozen_snapshot_on_the_link_clock(port):
    now = [100.0]
    with Link(f"udpin:{HOST}:{port}", clock=lambda: now[0]) as lk:
        vehicle = FakeVehicle(port)
        try:
            vehicle.heartbeat()
            assert wait_for(lambda: lk.health().connected)
            now[0] += 4.2
            health = lk.health()
            assert isinstance(health, LinkHealth)
            assert not health.connected
            assert health.heartbeat_age_s == pytest.approx(4.2)
            assert health.describe() == "no heartbeat for 4.2 s"
            with pytest.raises(AttributeError, match="cannot assign to field 'connected'"):
                health.connected = True
        finally:
            vehicle.close()
