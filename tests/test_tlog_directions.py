"""The session's tlog holds both directions, as MAVProxy's does: what the vehicle sent
and what the station sent (its heartbeats, PARAM_SET, COMMAND_LONG, from system 255),
in one file on one clock; pymavlink's ``mavlogdump.py`` reads both, and the
station's own readers (``gcs.logs.read_tlog``, the report, ``gcs replay``) are not
confused by the station's packets."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.contract.dialect import packet_source
from gcs.logs import read_tlog, tlog_packets
from gcs.logs.tlogformat import encode_record
from gcs.server.recording import TLOG
from gcs.server.session import StationSession
from gcs.telemetry.link import Link
from gcs.telemetry.replay import TlogReplay


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short flight with an excitation switch and a fault injected and cleared."""
    folder = tmp_path_factory.mktemp("both")
    with FlyingVehicle(speed=4.0, seed=5, max_wall_s=30.0) as flying:
        link = Link(flying.station_connection).start()
        session = StationSession(link, record_dir=folder).start()
        try:
            wait_for(lambda: session.snapshot().params, 15.0, "the vehicle's parameters")
            assert session.set_excitation(False, who="test").ok
            assert session.inject_fault(2, who="test", confirm=True).ok
            assert session.clear_fault(who="test").ok
            # the station's heartbeat goes at 1 Hz from the link's start, before the
            # recording: a fast flight may end before the next one without this wait
            time.sleep(1.2 * link.heartbeat_period_s)
        finally:
            session.stop()
            link.stop()
    return folder / TLOG


def test_what_the_station_sent_is_in_the_tlog(recorded):
    packets, skipped = tlog_packets(recorded)
    assert skipped == 0
    ours = [p for _, p in packets if packet_source(p) == (255, 190)]
    ids = {int.from_bytes(p[7:10], "little") for p in ours}  # MAVLink 2 message ids
    assert {0, 21, 23, 76} <= ids  # HEARTBEAT, PARAM_REQUEST_LIST, PARAM_SET, COMMAND_LONG
    stamps = [s for s, _ in packets]
    assert stamps == sorted(stamps)  # one clock for both directions


def test_mavlogdump_reads_both_directions(recorded):
    dump = shutil.which("mavlogdump.py", path=str(Path(sys.executable).parent))
    if dump is None:
        pytest.skip("pymavlink's mavlogdump.py is not installed beside this Python")
    out = subprocess.run([sys.executable, dump, "--types", "PARAM_SET,COMMAND_LONG,PARAM_VALUE",
                          str(recorded)], capture_output=True, text=True, timeout=60,
                         check=True).stdout
    assert "PARAM_SET {target_system : 1" in out and "param_id : EXC_ENABLE" in out
    assert "COMMAND_LONG {target_system : 1" in out and "command : 420" in out
    assert "PARAM_VALUE {param_id : EXC_ENABLE, param_value : 0.0" in out


def test_the_readers_see_the_vehicle_only(recorded, tmp_path):
    """read_tlog gives the same log with and without the station's packets."""
    packets, _ = tlog_packets(recorded)
    vehicle_only = tmp_path / "vehicle.tlog"
    vehicle_only.write_bytes(b"".join(encode_record(s, p) for s, p in packets
                                      if packet_source(p)[0] != 255))
    both, alone = read_tlog(recorded), read_tlog(vehicle_only)
    np.testing.assert_array_equal(both.t, alone.t)
    np.testing.assert_array_equal(both.signals, alone.signals)
    assert both.params == alone.params and both.notes == alone.notes


def test_replay_leaves_the_station_packets_out(recorded):
    replay = TlogReplay(recorded, f"udpout:127.0.0.1:{free_udp_port()}")
    try:
        assert replay.station_packets > 0
        assert {packet_source(p)[0] for _, p in replay.packets} == {1}
    finally:
        replay.close()
