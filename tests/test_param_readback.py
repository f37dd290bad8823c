"""Parameters read back from a recording, on every path that reads PARAM_VALUE after the
fact: the tlog reader (``read_tlog``, ``tlog_parameters``), ``gcs replay`` into a
station, ``gcs fleet``'s rows and the export's flown model.

A PARAM_VALUE carries every value in one float field. The contract's vehicle and PX4
put an integer there bytewise (EXC_ENABLE = 1 travels as the float whose bits are
0x00000001, 1.4e-45), ArduPilot casts it (1 travels as 1.0); the HEARTBEAT's autopilot
says which (``gcs.contract.parameters.bytewise_encoding``). Each path must read both
back as the integer: read as a plain float, a bytewise EXC_AXES = 5 is 7e-45, int() of
it 0, and the excitation the offline estimate rebuilds reaches no motor.
"""

from __future__ import annotations

import os

import pytest
from flying import free_udp_port, wait_for

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (docs/testing.md)

from gcs.contract import parameters as P  # noqa: E402
from gcs.contract.dialect import mavlink  # noqa: E402
from gcs.estimator.model import PAPER_TRUTH, model_for  # noqa: E402
from gcs.fleet import FleetLog, estimate_log  # noqa: E402
from gcs.logs import read_tlog, tlog_parameters  # noqa: E402
from gcs.logs.tlogformat import encode_record  # noqa: E402
from gcs.server import report  # noqa: E402
from gcs.server.session import StationSession  # noqa: E402
from gcs.sim.logbook import fly_tlog  # noqa: E402
from gcs.telemetry.link import Link  # noqa: E402
from gcs.telemetry.replay import TlogReplay  # noqa: E402

WALL_S = 1.78e9
INT8, INT16, INT32 = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16,
                      mavlink.MAV_PARAM_TYPE_INT32)
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
GENERIC, ARDUPILOT, PX4 = (mavlink.MAV_AUTOPILOT_GENERIC,
                           mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_AUTOPILOT_PX4)


def contract_params() -> list[tuple[str, float, int]]:
    """The contract vehicle's whole list (plus frame), excitation on roll and yaw."""
    table = P.parameter_table(model_for("plus"), PAPER_TRUTH)
    values = {n: s.default for n, s in table.items()}
    values.update({P.EXC_ENABLE: 1.0, P.EXC_AXES: 5.0, P.SYS_FAILURE_EN: 1.0})
    return [(n, values[n], table[n].param_type) for n in table]


def ardupilot_params() -> list[tuple[str, float, int]]:
    """An ArduCopter X quad's list as it types it (INT8 / INT16 / INT32 / REAL32), long
    enough to be a whole list of a real autopilot (``FOREIGN_LIST_MIN``)."""
    params = [("FRAME_CLASS", 1.0, INT8), ("FRAME_TYPE", 1.0, INT8),
              ("BRD_SERIAL_NUM", 123456.0, INT32), ("ATC_RAT_RLL_P", 0.135, REAL32)]
    params += [(f"SERVO{n}_FUNCTION", float(32 + n if n <= 4 else 0), INT16)
               for n in range(1, 17)]
    params += [(f"ATC_FILL_{k:02d}", 0.5 * k, REAL32) for k in range(40)]
    return params


def px4_params() -> list[tuple[str, float, int]]:
    """A PX4 quad X's list: its airframe and motor outputs are INT32, packed bytewise."""
    return [("SYS_AUTOSTART", 4001.0, INT32), ("MAV_TYPE", 2.0, INT32),
            *[(f"PWM_MAIN_FUNC{n}", 100.0 + n, INT32) for n in range(1, 5)],
            ("MC_ROLLRATE_P", 0.15, REAL32)]


VEHICLES = {  # autopilot, its parameters, integers bytewise (else cast), its rate message
    "contract": (GENERIC, contract_params, True, "HIGHRES_IMU"),
    "ardupilot": (ARDUPILOT, ardupilot_params, False, "RAW_IMU"),
    "px4": (PX4, px4_params, True, "HIGHRES_IMU"),
}


def write_tlog(path, kind: str, seconds: float = 2.0) -> list[tuple[str, float, int]]:
    """A tlog of the vehicle ``kind``: HEARTBEATs, its whole parameter list as it encodes
    it, then rates and motors at 100 Hz (with a ground station's HEARTBEAT in it)."""
    autopilot, make, bytewise, rates = VEHICLES[kind]
    params = make()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    stamp = [WALL_S]

    def record(file, msg, sender=mav) -> None:
        file.write(encode_record(stamp[0], msg.pack(sender)))
        stamp[0] += 0.001

    with path.open("wb") as file:
        record(file, mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), gcs)
        record(file, mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))
        for index, (name, value, kind_) in enumerate(params):
            record(file, mavlink.MAVLink_param_value_message(
                name.encode(), P.encode_value(value, kind_, bytewise), kind_, len(params),
                index))
        for k in range(int(seconds * 100)):
            us = 1_000_000 + k * 10_000
            if rates == "RAW_IMU":
                record(file, mavlink.MAVLink_raw_imu_message(us, 0, 0, 0, 10, -5, 2, 0, 0,
                                                              0, 0, 0))
            else:
                record(file, mavlink.MAVLink_highres_imu_message(
                    us, 0, 0, -9.8, 0.01, -0.005, 0.002, 0, 0, 0, 0, 0, 0, 0, 0b111111, 0))
            record(file, mavlink.MAVLink_servo_output_raw_message(
                us & 0xFFFFFFFF, 0, *(1500 + 10 * m for m in range(4)), *([0] * 12)))
    return params


def _whole(params) -> dict[str, float]:
    return {n: v for n, v, _ in params}


# -- the tlog reader ---------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(VEHICLES))
def test_the_tlog_reader_decodes_each_parameter_by_its_type(tmp_path, kind):
    path = tmp_path / f"{kind}.tlog"
    params = write_tlog(path, kind)
    expected = {n: float(P.encode_value(v, REAL32)) if t == REAL32 else v
                for n, v, t in params}
    log = read_tlog(path)
    assert log.params == pytest.approx(expected, rel=1e-7)  # REAL32 at float32
    assert all(log.params[n] == v for n, v, t in params if t != REAL32)  # integers exactly
    heard = tlog_parameters(path)
    assert [(p.system, p.component, p.name) for p in heard] == [(1, 1, n) for n, _, _ in params]
    assert heard[0].stamp_s == pytest.approx(WALL_S + 0.002)
    frame = {"contract": None, "ardupilot": "x", "px4": "x"}[kind]
    assert log.frame == frame, log.notes  # FRAME_CLASS / SYS_AUTOSTART read as integers


def test_a_parameter_the_contract_refuses_is_left_out(tmp_path):
    """What the live station refuses (out of the contract's range) is not read back
    either: EXC_AXES = 9 is no bitmask of three axes."""
    path = tmp_path / "bad.tlog"
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as file:
        for i, (name, value) in enumerate(((P.EXC_AXES, 9), (P.EXC_ENABLE, 1))):
            msg = mavlink.MAVLink_param_value_message(
                name.encode(), P.encode_value(value, INT32), INT32, 2, i)
            file.write(encode_record(WALL_S + i, msg.pack(mav)))
    assert [(p.name, p.value) for p in tlog_parameters(path)] == [(P.EXC_ENABLE, 1.0)]


# -- gcs replay --------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["contract", "ardupilot"])
def test_a_replayed_tlog_gives_the_station_the_integers(tmp_path, kind):
    path = tmp_path / f"{kind}.tlog"
    params = write_tlog(path, kind, seconds=0.5)
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link).start()
    replay = TlogReplay(path, f"udpout:127.0.0.1:{port}", speed=1.0)
    try:
        replay.run()
        wait_for(lambda: len(session.snapshot().params) == len(params), 10.0,
                 "the replayed parameter list")
        snap = session.snapshot()
    finally:
        session.stop()
        link.stop()
        replay.close()
    whole = _whole(params)
    for name, value, kind_ in params:
        if kind_ != REAL32:
            assert snap.params[name] == value, name
    if kind == "contract":
        assert snap.vehicle.excitation is True and snap.params[P.EXC_AXES] == 5.0
    else:
        assert snap.vehicle.frame == "x" and snap.params["SERVO4_FUNCTION"] == 36.0
    assert set(snap.params) == set(whole)


# -- gcs fleet ---------------------------------------------------------------------------
def test_fleet_rows_see_the_excited_axes_the_vehicle_set(tmp_path):
    """A flight excited on roll only (EXC_AXES = 1, bytewise in the log): the check
    finds the excitation on roll and, rightly, none on pitch."""
    path = tmp_path / "v0" / "flight.tlog"
    path.parent.mkdir()
    fly_tlog(path, seed=2, duration_s=12.0, excited_axes=1.0)
    rows = estimate_log(FleetLog(str(path), "v0", "2026-05-28T00:00:00Z", "name"), {})
    found = {r["axis"]: r["excitation"] for r in rows}
    assert found["roll"] == "found" and found["pitch"] == "not found", rows
    roll = next(r for r in rows if r["axis"] == "roll")
    assert roll["trusted"] and roll["frame"] == "plus"


def test_fleet_reads_an_ardupilot_frame_from_cast_integers(tmp_path):
    path = tmp_path / "ap" / "flight.tlog"
    path.parent.mkdir()
    write_tlog(path, "ardupilot")
    rows = estimate_log(FleetLog(str(path), "ap", "2026-05-28T00:00:00Z", "name"), {})
    assert {r["frame"] for r in rows} == {"x"}, rows


# -- the export --------------------------------------------------------------------------
def test_the_export_reads_the_flown_model_among_integer_parameters(tmp_path):
    """The report's flown model: the vehicle's staged model terms (REAL32), read by the
    same typed reader, the integers beside them (NDI_COMMIT, NDI_COMMITS) and the gains
    not taken for model terms."""
    path = tmp_path / "telemetry.tlog"
    params = write_tlog(path, "contract", seconds=1.0)
    facts = report.scan_tlog(path)
    terms = [(n, v) for n, v, _ in params if n.startswith(P.MODEL_PREFIX)
             and not P.is_fixed(n)]
    assert len(terms) == len(model_for("plus").parameter_names)
    assert [(n, pytest.approx(v, rel=1e-7)) for _, n, v in facts.params] == terms
    assert len(facts.clock) == 1  # a second of HIGHRES_IMU, a pair a second
