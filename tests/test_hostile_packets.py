"""Single hostile packets on an unsigned link, each against the real link and session
on loopback, followed by the real simulated vehicle: nothing hangs, nothing locks the
vehicle out, nothing the contract refuses becomes state or is recorded."""

from __future__ import annotations

import json
import math
import time

import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.contract.dialect import HIGHRES_IMU_GYRO_FIELDS, connect, mavlink
from gcs.server.report import read_estimates
from gcs.server.session import StationSession
from gcs.telemetry.link import Link


@pytest.fixture
def station(tmp_path):
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link, record_dir=tmp_path / "record").start()
    yield port, session, tmp_path / "record"
    session.stop()
    link.stop()


def _spoofer(port: int, system: int = 1):
    return connect(f"udpout:127.0.0.1:{port}", system, 1)


def _fly_and_get_usable(port: int, session, seconds: float = 5.0) -> float:
    """Fly the real vehicle to the station; seconds until its roll estimate is usable."""
    with FlyingVehicle(speed=1.0, seed=11, max_wall_s=20.0, port=port):
        start = time.monotonic()

        def usable() -> bool:
            verdict = session.snapshot().verdict("station", "roll")
            return verdict is not None and verdict.usable

        wait_for(usable, seconds + 1.0, "a usable station estimate")
        return time.monotonic() - start


def test_a_spoofed_parameter_list_of_one_hangs_nothing(station):
    port, session, _ = station
    spoof = _spoofer(port)
    spoof.mav.param_value_send(b"EXC_PERIOD", 1000.0, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0)
    spoof.mav.param_value_send(b"EXC_FMIN", 0.1, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0)
    spoof.close()
    start = time.monotonic()
    session.snapshot()
    assert time.monotonic() - start < 0.5
    assert _fly_and_get_usable(port, session) < 5.0
    assert session.snapshot().params["EXC_PERIOD"] == 10.0  # the vehicle's, not the spoof's
    assert session.snapshot().rejected_inputs["parameter"] >= 1


def test_a_stray_heartbeat_does_not_lock_the_vehicle_out(station):
    port, session, _ = station
    stray = _spoofer(port, system=42)
    stray.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                             mavlink.MAV_STATE_ACTIVE)
    stray.close()
    assert _fly_and_get_usable(port, session) < 5.0
    assert session.snapshot().link.vehicle[0] == 1
    assert 42 in session.snapshot().link.systems


def test_out_of_contract_values_are_refused_not_stored_nor_recorded(station):
    port, session, folder = station
    spoof = _spoofer(port)
    spoof.mav.param_value_send("ÄXC".encode("latin-1") + b"\x01", 1.0,
                               mavlink.MAV_PARAM_TYPE_REAL32, 29, 3)
    spoof.mav.param_value_send(b"EXC_PERIOD", 3.4e38, mavlink.MAV_PARAM_TYPE_REAL32, 29, 11)
    spoof.mav.param_value_send(b"FTR_LAMBDA", 915311.0, mavlink.MAV_PARAM_TYPE_REAL32, 29, 15)
    spoof.mav.param_value_send(b"FAIL_MOT_SCALE", math.nan, mavlink.MAV_PARAM_TYPE_REAL32,
                               29, 16)
    spoof.mav.attitude_send(1000, 0.1, 0.1, -1e30, 0, 0, 0)
    spoof.mav.statustext_send(mavlink.MAV_SEVERITY_WARNING,
                              b"CHANGE roll t=-5.00 motor=2 change=-30%")
    t = 17_000_000_000_000  # 1.7e13 s: far beyond any flight
    spoof.mav.highres_imu_send(t * 1_000_000 % 2**64, 0, 0, 0, 0.1, 0.1, 0.1, 0, 0, 0, 0, 0,
                               0, 0, HIGHRES_IMU_GYRO_FIELDS)
    spoof.mav.servo_output_raw_send((t * 1_000_000) % 2**32, 0, *[1500] * 4, 0, 0, 0, 0)
    spoof.close()
    _fly_and_get_usable(port, session)
    time.sleep(0.5)
    snap = session.snapshot()
    params = snap.params
    assert params["EXC_PERIOD"] == 10.0 and params["FTR_LAMBDA"] == pytest.approx(0.999)
    assert all(n.isascii() and n.isprintable() for n in params)
    assert all(math.isfinite(v) for v in params.values())
    assert snap.attitude_rad is None or all(abs(a) < 7 for a in snap.attitude_rad)
    assert all(e.onset_t >= 0 for e in snap.events)
    assert snap.rejected_inputs["parameter"] >= 4
    assert snap.rejected_inputs["attitude"] >= 1 and snap.rejected_inputs["event"] >= 1
    session.stop()
    before = json.loads((folder / "params_before.json").read_text())
    assert all(isinstance(v, float) and math.isfinite(v) for v in before.values())
    assert "NaN" not in (folder / "params_before.json").read_text()
    columns = read_estimates(folder)
    assert columns["t"].size and columns["t"].max() < 100.0  # no row at t = 1.7e13
    events = (folder / "events.jsonl").read_text()
    assert "t=-5" not in events and "NaN" not in events
