"""A station (pymavlink, udpin) and the simulated vehicle's endpoint (udpout) on loopback
UDP, the vehicle stepped by hand in the test's thread: deterministic, and about ten
times faster than real time. Every wait is bounded by a deadline of a few seconds."""

from __future__ import annotations

import socket
import time

import numpy as np

from gcs.contract.dialect import STATION_COMPONENT_ID, STATION_SYSTEM_ID, connect, mavlink
from gcs.contract.parameters import decode_value
from gcs.sim.endpoint import VehicleEndpoint
from gcs.sim.vehicle import SimulatedVehicle

DEADLINE_S = 3.0
IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
SERVO = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def f32(x: float) -> float:
    return float(np.float32(x))


def param_value(msg) -> float:
    """A PARAM_VALUE's value, decoded by its type (integers bytewise)."""
    return decode_value(msg.param_value, msg.param_type)


class Link:
    """A station (udpin, sysid 255) and a vehicle endpoint (udpout) flown by hand."""

    def __init__(self, vehicle: SimulatedVehicle | None = None, **endpoint_kwargs) -> None:
        self.port = free_port()
        self.station = connect(f"udpin:127.0.0.1:{self.port}", STATION_SYSTEM_ID,
                               STATION_COMPONENT_ID)
        self.vehicle = vehicle or SimulatedVehicle(seed=0, start_altitude_m=1.0)
        self.endpoint = VehicleEndpoint(self.vehicle, f"udpout:127.0.0.1:{self.port}",
                                        **endpoint_kwargs)
        self.received: list = []
        self.records: list = []
        # The station learns the vehicle's address from its first datagram.
        self.tick()
        deadline = time.monotonic() + DEADLINE_S
        while not self.station.clients and time.monotonic() < deadline:
            self.drain()
        assert self.station.clients, "the vehicle's first heartbeat never arrived"

    def drain(self) -> list:
        """Everything the station has received so far (non-blocking)."""
        new = []
        while (msg := self.station.recv_msg()) is not None:
            if msg.get_type() != "BAD_DATA":
                new.append(msg)
        self.received += new
        return new

    def tick(self, n: int = 1) -> list:
        """Fly n ticks (send, then answer), draining the station as we go (a UDP
        receive buffer holds only a few hundred datagrams); returns what arrived."""
        new = []
        for _ in range(n):
            record = self.vehicle.step()
            self.records.append(record)
            self.endpoint.on_tick(record)
            self.endpoint.poll()
            new += self.drain()
        return new

    def wait_for(self, kind: str, condition=lambda m: True, max_ticks: int = 100) -> list:
        """Tick until a ``kind`` message meeting ``condition`` arrives; all of them."""
        deadline = time.monotonic() + DEADLINE_S
        found: list = []
        for _ in range(max_ticks):
            found += [m for m in self.tick() if m.get_type() == kind and condition(m)]
            if found or time.monotonic() > deadline:
                break
        # allow for the last datagrams still in flight
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            found += [m for m in self.drain() if m.get_type() == kind and condition(m)]
        return found

    def param_set(self, name: str, value: float, target: int = 1, component: int = 1,
                  param_type: int = mavlink.MAV_PARAM_TYPE_REAL32) -> list:
        """PARAM_SET as a REAL32 (as MAVProxy sends any parameter) unless told; the
        PARAM_VALUEs of ``name`` that came back."""
        self.station.mav.param_set_send(target, component, name.encode(), value,
                                        param_type)
        return self.wait_for("PARAM_VALUE", lambda m: m.param_id == name, max_ticks=20)

    def command(self, command: int, *params: float) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.station.mav.command_long_send(1, 1, command, 0, *p)
        acks = self.wait_for("COMMAND_ACK", lambda m: m.command == command, max_ticks=20)
        return acks[0].result if acks else None

    def close(self) -> None:
        self.endpoint.close()
        self.station.close()
