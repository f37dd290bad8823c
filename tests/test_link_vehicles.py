"""Several vehicles on one connection (gcs.telemetry.link: Transport shared by one Link
per vehicle), over real UDP sockets on 127.0.0.1 against fake vehicles that speak plain
pymavlink: each link gets its own vehicle's messages only, the station's answers go to
that vehicle's own address, an electing link never takes a system another link
claims, a vehicle's name is read from what it says. Every wait is bounded."""

from __future__ import annotations

import socket
import time

import pytest

from gcs.contract.dialect import STATION_SYSTEM_ID, connect, mavlink
from gcs.telemetry.link import Link, Transport

HOST = "127.0.0.1"
DEADLINE_S = 3.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return bool(predicate())


class Vehicle:
    """A fake vehicle as system ``system`` sending to the station's port; ``drain``
    reads (without blocking) what reached its own socket."""

    def __init__(self, port: int, system: int) -> None:
        self.system = system
        self.conn = connect(f"udpout:{HOST}:{port}", system, 1)
        self.received: list = []

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR,
                                     mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                     mavlink.MAV_STATE_ACTIVE)

    def telemetry(self, n: int) -> None:
        for k in range(n):
            self.conn.mav.attitude_send(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def say(self, text: str) -> None:
        self.conn.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, text.encode())

    def drain(self) -> list:
        while (msg := self.conn.recv_msg()) is not None:
            if msg.get_type() != "BAD_DATA":
                self.received.append(msg)
        return self.received

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def port():
    return free_port()


@pytest.fixture
def transport(port):
    with Transport(f"udpin:{HOST}:{port}", heartbeat_period_s=0.2) as t:
        yield t


@pytest.fixture
def vehicles(port):
    fleet = [Vehicle(port, 1), Vehicle(port, 2)]
    yield fleet
    for v in fleet:
        v.close()


def test_each_link_gets_its_own_vehicle_only(transport, vehicles):
    one = Link(transport, vehicle_system=1).start()
    two = Link(transport, vehicle_system=2).start()
    got = {1: [], 2: []}
    one.subscribe(lambda m: got[1].append(m.get_srcSystem()))
    two.subscribe(lambda m: got[2].append(m.get_srcSystem()))
    for v in vehicles:
        v.heartbeat()
    vehicles[0].telemetry(30)
    vehicles[1].telemetry(20)
    assert wait_for(lambda: len(got[1]) == 31 and len(got[2]) == 21), got
    assert set(got[1]) == {1} and set(got[2]) == {2}
    h1, h2 = one.health(), two.health()
    assert h1.connected and h2.connected
    assert (h1.messages_received, h1.other_messages) == (31, 21)
    assert (h2.messages_received, h2.other_messages) == (21, 31)
    assert set(h1.systems) == {2} and set(h2.systems) == {1}  # the other one, listed


def test_an_answer_reaches_its_own_vehicle_only(transport, vehicles):
    """On a port two vehicles share, what the station sends vehicle 2 goes to vehicle
    2's address only; its HEARTBEAT goes to both (pymavlink alone writes everything to
    every sender)."""
    one = Link(transport, vehicle_system=1).start()
    two = Link(transport, vehicle_system=2).start()
    for v in vehicles:
        v.heartbeat()
    assert wait_for(lambda: one.address is not None and two.address is not None)
    assert one.address != two.address
    sent = []
    two.subscribe_sent(sent.append)
    for k in range(5):
        two.send(two.mav.param_request_read_encode(2, 1, b"EXC_ENABLE", k))
    assert wait_for(lambda: sum(m.get_type() == "PARAM_REQUEST_READ"
                                for m in vehicles[1].drain()) == 5)
    assert wait_for(lambda: any(m.get_type() == "HEARTBEAT" for m in vehicles[0].drain()))
    time.sleep(0.2)  # anything misaddressed would have arrived by now
    kinds_at_one = {m.get_type() for m in vehicles[0].drain()}
    assert kinds_at_one == {"HEARTBEAT"}, kinds_at_one
    assert {m.get_srcSystem() for m in vehicles[1].received} == {STATION_SYSTEM_ID}
    assert [m.get_type() for m in sent].count("PARAM_REQUEST_READ") == 5


def test_before_its_vehicle_spoke_nothing_is_sent_to_anyone(transport, vehicles):
    one = Link(transport, vehicle_system=1).start()
    two = Link(transport, vehicle_system=2).start()
    vehicles[0].heartbeat()
    assert wait_for(lambda: one.address is not None)
    two.send(two.mav.param_request_list_encode(2, 1))  # vehicle 2 never spoke
    time.sleep(0.2)
    assert "PARAM_REQUEST_LIST" not in {m.get_type() for m in vehicles[0].drain()}
    assert two.health().not_sent == 0  # nobody to send to: not a device gone


def test_an_electing_link_never_takes_a_claimed_system(transport, vehicles):
    pinned = Link(transport, vehicle_system=1).start()
    electing = Link(transport).start()
    vehicles[0].heartbeat()  # the contract's system 1: elected at once if free
    vehicles[0].telemetry(20)
    assert wait_for(lambda: pinned.health().messages_received == 21)
    assert electing.claim is None and electing.health().messages_received == 0
    vehicles[1].heartbeat()
    vehicles[1].telemetry(12)  # streams telemetry: a vehicle to adopt
    assert wait_for(lambda: electing.claim == 2)
    assert electing.pin() == 2 and electing.pinned == 2


def test_pin_keeps_the_vehicle_elected(port):
    with Transport(f"udpin:{HOST}:{port}") as transport:
        link = Link(transport).start()
        assert link.pin() is None  # nothing elected yet: it still elects
        first = Vehicle(port, 5)
        try:
            first.heartbeat()
            first.telemetry(12)
            assert wait_for(lambda: link.claim == 5)
            assert link.pin() == 5
        finally:
            first.close()


def test_the_name_a_vehicle_says_is_read_and_shown(transport, vehicles):
    one = Link(transport, vehicle_system=1).start()
    vehicles[0].heartbeat()
    vehicles[0].say("NAME alpha")
    vehicles[1].heartbeat()
    vehicles[1].say("NAME no spaces allowed")  # not a name: ignored
    vehicles[1].say("CHANGE roll t=1.0 motor=2 change=-30%")  # not a name either
    assert wait_for(lambda: one.said_name == "alpha")
    systems = transport.systems()
    assert wait_for(lambda: 2 in transport.systems())
    systems = transport.systems()
    assert systems[1]["name"] == "alpha" and systems[2]["name"] is None
    assert systems[2]["address"] == f"{HOST}:{vehicles[1].conn.port.getsockname()[1]}"


def test_a_vehicle_on_several_connections_is_bound_to_the_first_it_speaks_on():
    ports = free_port(), free_port()
    with Transport(f"udpin:{HOST}:{ports[0]}") as a, Transport(f"udpin:{HOST}:{ports[1]}") as b:
        link = Link((a, b), vehicle_system=3).start()
        assert link.transport is None and link.connection == f"{a.connection} {b.connection}"
        here, there = Vehicle(ports[1], 3), Vehicle(ports[0], 3)
        try:
            here.heartbeat()
            assert wait_for(lambda: link.transport is b)
            assert link.connection == b.connection
            there.heartbeat()  # the same system on the other connection: not delivered
            assert wait_for(lambda: link.health().other_messages == 1)
            health = link.health()
            assert health.messages_received == 1
            assert any("as well as" in p for p in health.problems)
        finally:
            here.close()
            there.close()


def test_a_shared_link_needs_its_transport_started():
    transport = Transport(f"udpin:{HOST}:{free_port()}")
    with pytest.raises(RuntimeError, match="started by their owner"):
        Link(transport, vehicle_system=2).start()
    with pytest.raises(ValueError, match="signs as its transport does"):
        Link(transport, signing_key=bytes(32))
    with pytest.raises(ValueError, match="one or more Transports"):
        Link(())


def test_the_simulated_vehicle_speaks_as_its_system_and_says_its_name():
    """``gcs sim --sysid 7 --name alpha``'s endpoint: system 7 in every packet, its name
    at boot and to a station it had not heard, not to one it hears; what is addressed to
    another system is counted, not acted on."""
    from endpoint_link import Link as Bench

    bench = Bench(system_id=7, name="alpha")
    try:
        booted = bench.received + bench.tick(2)
        assert {m.get_srcSystem() for m in booted} == {7}
        names = [m for m in booted if m.get_type() == "STATUSTEXT" and m.text == "NAME alpha"]
        assert len(names) == 1 and names[0].severity == mavlink.MAV_SEVERITY_INFO

        def named_after_a_station_heartbeat() -> int:
            bench.station.mav.heartbeat_send(mavlink.MAV_TYPE_GCS,
                                             mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(0.02)
            return sum(m.get_type() == "STATUSTEXT" and m.text == "NAME alpha"
                       for m in bench.tick(3))

        assert named_after_a_station_heartbeat() == 1  # a station not heard before
        assert named_after_a_station_heartbeat() == 0  # heard a moment ago
        assert bench.param_set("EXC_ENABLE", 0.0, target=1) == []  # vehicle 1's
        assert bench.endpoint.stats.for_others == 1
        assert bench.param_set("EXC_ENABLE", 0.0, target=7)  # its own: answered
        assert bench.endpoint.stats.for_others == 1
    finally:
        bench.close()
    with pytest.raises(ValueError, match="1..254"):
        Bench(system_id=255)
    with pytest.raises(ValueError, match="a vehicle's name"):
        Bench(name="two words")
