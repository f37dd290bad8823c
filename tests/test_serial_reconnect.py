"""A serial cable pulled and plugged back under a flying vehicle: the station sees the
device go at once, says so (console, REST, the strip, events.jsonl), looks for it,
and reopens it when it is back, under the same name or, through a pattern in the
connection setting, under a new one.

The cable is two pseudo-terminals joined by a relay, as ``socat pty,link=... pty,
link=...`` makes one: the vehicle (``gcs sim``'s endpoint) on one, the station on the
other through a name in a folder (a symlink, as a USB adapter's udev name).
``pull`` closes the station's pty and removes its name (an unplugged adapter);
``plug`` makes a new pty under a name.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import select
import threading
import time
import tty
import urllib.request
from pathlib import Path

import pytest
from flying import _VehicleThread, wait_for

from gcs import cli
from gcs.contract.dialect import mavlink
from gcs.server.station import Station
from gcs.settings import Settings
from gcs.sim.endpoint import VehicleEndpoint
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.link import Link, LinkEvent
from gcs.telemetry.serial_device import SerialTarget, serial_target
from gcs.ui.status import LinkAssessor, status_view

TOKEN = "serial-reconnect-token-0123456789"


class PtyCable:
    """A relay between the vehicle's pty and the station's (module docstring). What
    arrives while the station's end is pulled is lost, as a radio's would be."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._vehicle_master, self._vehicle_slave = self._pty()
        self.vehicle_path = folder / "vehicle"
        os.symlink(os.ttyname(self._vehicle_slave), self.vehicle_path)
        self._station: tuple[int, int, Path] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, daemon=True, name="pty-cable")
        self._thread.start()

    @staticmethod
    def _pty() -> tuple[int, int]:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: bytes as they are
        os.set_blocking(master, False)
        return master, slave

    def plug(self, name: str) -> Path:
        master, slave = self._pty()
        path = self.folder / name
        os.symlink(os.ttyname(slave), path)
        with self._lock:
            self._station = (master, slave, path)
        return path

    def pull(self) -> None:
        with self._lock:
            master, slave, path = self._station
            self._station = None
        path.unlink()
        os.close(master)
        os.close(slave)

    def _relay(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                station = self._station[0] if self._station else None
            fds = [self._vehicle_master] + ([station] if station is not None else [])
            try:
                ready, _, _ = select.select(fds, [], [], 0.02)
            except OSError:
                continue  # the station's end was closed under the select
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    continue
                other = station if fd == self._vehicle_master else self._vehicle_master
                if other is not None:
                    with contextlib.suppress(OSError):  # a full buffer: lost, as on air
                        os.write(other, data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._station is not None:
            self.pull()
        os.close(self._vehicle_master)
        os.close(self._vehicle_slave)


class SerialVehicle(_VehicleThread):
    """The simulated vehicle flying behind the cable's vehicle end."""

    def __init__(self, path: Path, speed: float = 2.0, max_wall_s: float = 60.0) -> None:
        self.vehicle = SimulatedVehicle(seed=2, param_overrides={"EXC_ENABLE": 1})
        self.endpoint = VehicleEndpoint(self.vehicle, str(path), estimate_rate_hz=10.0)
        self._fly(speed, max_wall_s)


@pytest.fixture
def cable(tmp_path):
    made = PtyCable(tmp_path)
    yield made
    made.close()


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as answer:
        return json.load(answer)


def test_the_cable_pulled_and_plugged_back_under_the_same_name(cable, tmp_path):
    device = cable.plug("ttyUSB0")
    console: list[str] = []
    settings = Settings(connect=str(device), record_dir=str(tmp_path / "sessions"),
                        rest_port=0, operator_token=TOKEN)
    with SerialVehicle(cable.vehicle_path), Station(settings, dashboard=False,
                                                    say=console.append) as station:
        api = station.urls()["rest"].rsplit("/", 1)[0]
        session = station.session
        wait_for(lambda: session.snapshot().link.connected and session.snapshot().samples > 100,
                 15.0, "telemetry over the serial link")
        cable.pull()
        pulled = time.monotonic()
        wait_for(lambda: session.snapshot().link.device_problem is not None, 3.0,
                 "the device to be seen gone")
        seen_gone_s = time.monotonic() - pulled
        wait_for(lambda: not session.snapshot().link.connected, 5.0, "the link lost")
        health = _get(f"{api}/health")
        assert health["status"] == "lost"
        assert health["link"]["device"] == str(device)
        assert health["link"]["device_problem"].startswith(f"{device} gone for ")
        assert f"{device} gone" in health["link"]["describe"]
        snap = session.snapshot()
        view = status_view(snap, LinkAssessor().assess(snap.link, time.time()), time.time())
        assert view.banner.text.startswith("LINK LOST") and f"{device} gone" in view.banner.text
        assert f"serial device {device} gone" in view.html  # the notice, on the strip
        time.sleep(1.0)
        cable.plug("ttyUSB0")
        plugged = time.monotonic()
        wait_for(lambda: session.snapshot().link.reopens == 1, 5.0, "the device reopened")
        reopened_s = time.monotonic() - plugged
        wait_for(lambda: session.snapshot().link.connected, 5.0, "the heartbeat again")
        restored_s = time.monotonic() - plugged
        samples = session.snapshot().samples
        wait_for(lambda: session.snapshot().samples > samples + 100, 5.0, "telemetry again")
        health = _get(f"{api}/health")
        assert health["status"] in ("ok", "degraded") and health["link"]["device_problem"] is None
        notices = [n["text"] for n in _get(f"{api}/events")["notices"]]
        folder = station.record_dir
    assert reopened_s < 5.0 and restored_s < 5.0
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    link_events = [e["link"] for e in events if "link" in e]
    assert [e["event"] for e in link_events] == ["device lost", "lost", "device reopened",
                                                 "restored"]
    assert all(e["device"] == str(device) for e in link_events)
    assert link_events[2]["text"] == (f"serial device {device} reopened after "
                                      f"{link_events[2]['seconds']:.1f} s")
    for words in (f"serial device {device} gone", "link lost: no vehicle heartbeat",
                  f"serial device {device} reopened", "link restored"):
        assert any(words in line for line in console), (words, console)
        assert any(words in text for text in notices), (words, notices)
    print(f"device seen gone {seen_gone_s:.2f} s after the pull; reopened "
          f"{reopened_s:.2f} s and the heartbeat back {restored_s:.2f} s after the plug")


def test_a_new_name_through_a_pattern_and_the_console_of_gcs_serve(cable, tmp_path,
                                                                   monkeypatch):
    monkeypatch.setenv("GCS_OPERATOR_TOKEN", TOKEN)
    cable.plug("ttyUSB0")
    record = tmp_path / "sessions"
    out = io.StringIO()

    def serve() -> None:
        with contextlib.redirect_stdout(out):
            cli.main(["serve", "--connect", f"{cable.folder}/ttyUSB*,115200", "--duration",
                      "12", "--no-dashboard", "--rest-port", "0", "--record-dir", str(record)])

    station = threading.Thread(target=serve, daemon=True)
    with SerialVehicle(cable.vehicle_path, max_wall_s=30.0):
        station.start()

        def tlog_size() -> int:
            found = list(record.glob("*/telemetry.tlog"))
            return found[0].stat().st_size if found else 0

        wait_for(lambda: tlog_size() > 50_000, 15.0, "telemetry recorded")
        cable.pull()
        time.sleep(1.0)
        cable.plug("ttyUSB1")  # the old name is gone: the adapter comes back as the next
        size = tlog_size()
        wait_for(lambda: tlog_size() > size + 50_000, 8.0, "telemetry after the new name")
        station.join(timeout=20.0)
    assert not station.is_alive()
    console = out.getvalue()
    old, new = cable.folder / "ttyUSB0", cable.folder / "ttyUSB1"
    assert console.startswith("gcs serve: ")
    assert f"serial device {old} gone (read failed: device disconnected)" in console
    assert f"serial device {new} reopened (was {old}) after " in console
    assert "pymavlink" not in console and "is dead" not in console


def test_serial_connection_strings():
    assert serial_target("udpin:127.0.0.1:14550") is None
    assert serial_target("tcp:127.0.0.1:5760") is None
    assert serial_target("/data/flight.tlog") is None
    assert serial_target("/dev/ttyUSB0") == SerialTarget(("/dev/ttyUSB0",), 115200)
    assert serial_target("/dev/ttyUSB0,57600") == SerialTarget(("/dev/ttyUSB0",), 57600)
    assert serial_target("/dev/serial/by-id/usb-X,/dev/ttyUSB*,/dev/ttyACM*,57600") == \
        SerialTarget(("/dev/serial/by-id/usb-X", "/dev/ttyUSB*", "/dev/ttyACM*"), 57600)
    assert serial_target("COM3,57600") == SerialTarget(("COM3",), 57600)
    with pytest.raises(ValueError, match="baud"):
        serial_target("/dev/ttyUSB0,7")
    with pytest.raises(ValueError, match="names no serial device"):
        serial_target(",57600")


def test_candidates_are_tried_in_order(tmp_path):
    for name in ("ttyACM0", "ttyUSB3", "ttyUSB1"):
        (tmp_path / name).touch()
    target = serial_target(f"{tmp_path}/by-id-x,{tmp_path}/ttyUSB*,{tmp_path}/ttyACM*")
    assert target.find() == str(tmp_path / "ttyUSB1")
    (tmp_path / "by-id-x").touch()
    assert target.find() == str(tmp_path / "by-id-x")
    assert serial_target(f"{tmp_path}/nothing*").find() is None


def test_no_device_at_the_start_is_a_clear_error(tmp_path):
    with pytest.raises(OSError, match=r"no serial device: nothing at .*ttyUSB\* at 57600 baud"):
        Link(f"{tmp_path}/ttyUSB*,57600").start()


def test_sending_to_a_pulled_device_counts_and_never_prints(cable, capfd):
    device = cable.plug("ttyUSB0")
    events: list[LinkEvent] = []
    with Link(str(device), heartbeat_period_s=0.05) as link:
        link.subscribe_events(events.append)
        cable.pull()
        for _ in range(20):
            link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS,
                                                mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4))
            time.sleep(0.01)
        wait_for(lambda: link.health().device_problem is not None, 2.0, "the device lost")
        health = link.health()
    assert health.not_sent > 0 and health.io_errors == 0
    assert [e.kind for e in events][:1] == ["device lost"]
    assert "is dead" not in capfd.readouterr().out  # pymavlink's own words, not ours
