"""Every socket the product opens toward a loopback address stays on 127.0.0.1.

pymavlink leaves a ``udpout:`` socket unbound until its first send, when the system
binds it to 0.0.0.0 (every interface): the simulated vehicle would then take commands
from the network. ``gcs.contract.dialect.connect`` binds it to 127.0.0.1 instead; these
tests read the bound address from the socket and, for a running ``gcs sim``, from the
kernel's table of UDP sockets.
"""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import pytest
from flying import free_udp_port

from gcs import cli
from gcs.contract.dialect import VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID, connect
from gcs.sim.endpoint import VehicleEndpoint
from gcs.sim.vehicle import SimulatedVehicle

PROC_UDP = Path("/proc/net/udp")


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "127.0.0.5"])
def test_udpout_to_loopback_binds_loopback_before_and_after_sending(host):
    port = free_udp_port()
    conn = connect(f"udpout:{host}:{port}", VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
    try:
        assert conn.port.getsockname()[0] == "127.0.0.1"
        conn.mav.heartbeat_send(0, 0, 0, 0, 0)
        assert conn.port.getsockname()[0] == "127.0.0.1"
    finally:
        conn.close()


def test_udpout_elsewhere_is_left_to_the_system():
    """A vehicle sending to another machine needs a routable source: not bound here."""
    conn = connect("udpout:192.0.2.1:14550", VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
    try:
        assert conn.port.getsockname() == ("0.0.0.0", 0)
    finally:
        conn.close()


def test_the_vehicle_endpoint_replies_from_loopback():
    """The station's commands reach the vehicle's socket, which listens on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.bind(("127.0.0.1", 0))
        station.settimeout(3.0)
        endpoint = VehicleEndpoint(SimulatedVehicle(seed=0),
                                   f"udpout:127.0.0.1:{station.getsockname()[1]}")
        try:
            endpoint.send_heartbeat()
            _, sender = station.recvfrom(4096)
            assert endpoint.conn.port.getsockname() == sender
            assert sender[0] == "127.0.0.1"
        finally:
            endpoint.close()


def _local_udp_address(port: int) -> str | None:
    """The local IPv4 address of the UDP socket bound to ``port``, from /proc/net/udp."""
    for line in PROC_UDP.read_text().splitlines()[1:]:
        local = line.split()[1]
        address_hex, port_hex = local.split(":")
        if int(port_hex, 16) == port:
            return socket.inet_ntoa(bytes.fromhex(address_hex)[::-1])
    return None


@pytest.mark.skipif(not PROC_UDP.exists(), reason="needs Linux's /proc/net/udp")
def test_gcs_sim_udpout_does_not_bind_every_interface():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.bind(("127.0.0.1", 0))
        station.settimeout(5.0)
        port = station.getsockname()[1]
        argv = ["sim", "--connect", f"udpout:127.0.0.1:{port}", "--duration", "2"]
        sim = threading.Thread(target=cli.main, args=(argv,), daemon=True)
        sim.start()
        try:
            _, sender = station.recvfrom(4096)
            assert _local_udp_address(sender[1]) == "127.0.0.1"
        finally:
            sim.join(timeout=10.0)
    assert not sim.is_alive()
