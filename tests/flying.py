"""A simulated vehicle flying behind its MAVLink endpoint on loopback UDP, for the tests
that need a real vehicle at the other end of the link."""

from __future__ import annotations

import socket
import threading
import time

from gcs.sim.endpoint import VehicleEndpoint, run
from gcs.sim.vehicle import SimulatedVehicle


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll ``condition`` every ``poll_s`` until true; AssertionError naming ``what`` after
    the timeout."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


class _VehicleThread:
    """The vehicle behind ``self.endpoint`` flown on a thread of its own, ``with``-scoped
    (the subclass builds ``vehicle`` and ``endpoint``, then calls ``_fly``)."""

    def _fly(self, speed: float, max_wall_s: float) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=run, args=(self.vehicle, self.endpoint, max_wall_s),
            kwargs={"should_stop": self._stop.is_set, "speed": speed}, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.endpoint.close()
        assert not self._thread.is_alive(), "the vehicle thread did not stop"


class FlyingVehicle(_VehicleThread):
    """``with FlyingVehicle(speed=3) as fv:`` the vehicle flies (excited hover, onboard
    estimation on, fault injection allowed) ``speed`` times faster than the wall clock,
    sending to ``udpout:127.0.0.1:<fv.port>`` (a free port unless ``port`` is given);
    at most ``max_wall_s``."""

    def __init__(self, speed: float = 3.0, seed: int = 1, max_wall_s: float = 60.0,
                 params: dict[str, float] | None = None, port: int | None = None) -> None:
        self.port = free_udp_port() if port is None else port
        self.vehicle = SimulatedVehicle(seed=seed, param_overrides={
            "EXC_ENABLE": 1, "SYS_FAILURE_EN": 1, **(params or {})})
        self.vehicle.firmware.start_estimation()
        self.endpoint = VehicleEndpoint(self.vehicle, f"udpout:127.0.0.1:{self.port}",
                                        estimate_rate_hz=10.0)
        self._fly(speed, max_wall_s)

    @property
    def station_connection(self) -> str:
        return f"udpin:127.0.0.1:{self.port}"

    @property
    def t(self) -> float:
        return self.vehicle.t


class ServedVehicle(_VehicleThread):
    """``with ServedVehicle(speed=2) as sv:`` the vehicle flies ``speed`` times faster
    than the wall clock behind ``udpin:127.0.0.1:<sv.port>``: it answers whoever
    speaks to it, so several ground stations can share it (each connects with
    ``sv.client_connection``: pymavlink ``udpout:``, MAVSDK ``udpout://``). Armed and
    hovering unless ``armed=False``; at most ``max_wall_s``."""

    def __init__(self, speed: float = 1.0, seed: int = 0, max_wall_s: float = 60.0,
                 params: dict[str, float] | None = None, armed: bool = True) -> None:
        from gcs.sim.firmware import FirmwareConfig

        self.port = free_udp_port()
        self.vehicle = SimulatedVehicle(seed=seed, param_overrides=params,
                                        firmware_config=FirmwareConfig(armed=armed))
        self.endpoint = VehicleEndpoint(self.vehicle, f"udpin:127.0.0.1:{self.port}")
        self._fly(speed, max_wall_s)

    @property
    def client_connection(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

