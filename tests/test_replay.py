"""Replaying a recorded session (gcs.telemetry.replay, ``gcs replay``): the packets go
out as recorded, at the recorded pace times the speed, and a station fed by the
replay sees the flight it recorded, parameters included."""

from __future__ import annotations

import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.cli import main
from gcs.logs import LogFormatError, read_tlog, tlog_packets
from gcs.server.session import StationSession
from gcs.telemetry.link import Link
from gcs.telemetry.replay import TlogReplay

RECORDED_AT = 3.0  # the recorded vehicle flew this many times faster than real time
SPEED = 1.0  # the recorded pace: what the station handled live (at 3x and 6x of it, on
# two busy cores, the station dropped 11 % of the packets)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A session recorded from the simulated vehicle: ~12 simulated seconds."""
    record = tmp_path_factory.mktemp("recorded")
    with FlyingVehicle(speed=RECORDED_AT, seed=3) as flying:
        link = Link(flying.station_connection).start()
        session = StationSession(link, record_dir=record).start()
        try:
            wait_for(lambda: flying.t > 12.0 and session.snapshot().station.get("roll")
                     is not None and session.snapshot().station["roll"].ok, 20.0,
                     "12 simulated seconds with a trusted estimate")
            samples = session.snapshot().samples
        finally:
            session.stop()
            link.stop()
    return record / "telemetry.tlog", samples


def test_a_replayed_session_is_the_recorded_flight_to_the_station(recorded, tmp_path):
    path, recorded_samples = recorded
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link, record_dir=tmp_path / "replayed").start()
    replay = TlogReplay(path, f"udpout:127.0.0.1:{port}", speed=SPEED)
    try:
        stats = replay.run()
        wait_for(lambda: session.snapshot().samples >= 0.95 * recorded_samples, 5.0,
                 f"the replayed samples ({link.health().describe()})")
        snap = session.snapshot()
    finally:
        session.stop()
        link.stop()
        replay.close()
    assert stats.sent == stats.packets and not stats.stopped
    assert stats.wall_s == pytest.approx(stats.recorded_s / SPEED, rel=0.25, abs=0.3)
    # the parameters were heard in the replay (nobody answered a request) and the
    # station's estimator ran on the replayed samples
    assert snap.params["EXC_ENABLE"] == 1.0
    assert snap.station["roll"].ok and snap.station["pitch"].ok
    # the new recording holds the same flight
    again = read_tlog(tmp_path / "replayed" / "telemetry.tlog")
    original = read_tlog(path)
    assert len(again) >= 0.95 * len(original)


def test_pace_speed_and_stop_on_an_injected_clock(recorded):
    path, _ = recorded
    now = [0.0]

    def sleep(s: float) -> None:
        now[0] += s

    replay = TlogReplay(path, f"udpout:127.0.0.1:{free_udp_port()}", speed=2.0,
                        clock=lambda: now[0], sleep=sleep)
    try:
        stats = replay.run()
        assert stats.wall_s == pytest.approx(replay.recorded_s / 2.0, abs=0.06)
        seen = []
        now[0] = 0.0
        half = replay.recorded_s / 4.0  # half the replay at 2x
        stopped = replay.run(should_stop=lambda: now[0] > half,
                             progress=lambda done, total: seen.append((done, total)))
        assert stopped.stopped and 0 < stopped.sent < stopped.packets
        assert seen and seen[-1][1] == stopped.packets
    finally:
        replay.close()


def test_packets_are_read_as_recorded(recorded):
    path, _ = recorded
    packets, skipped = tlog_packets(path)
    assert skipped == 0 and packets
    stamps = [t for t, _ in packets]
    assert stamps == sorted(stamps)
    assert all(p[0] in (0xFD, 0xFE) for _, p in packets)


def test_bad_inputs(tmp_path, capsys):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        TlogReplay(empty)
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"not mavlink at all" * 10)
    with pytest.raises(LogFormatError, match="no MAVLink packets"):
        TlogReplay(junk)
    assert main(["replay", str(tmp_path / "missing.tlog"), "--no-dashboard"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.tlog" in err[0], err


def test_speed_must_be_positive(recorded):
    path, _ = recorded
    with pytest.raises(ValueError, match="speed"):
        TlogReplay(path, speed=0.0)
