"""What must not read as a reboot, with the real link and session over loopback UDP: a
link lost for 3 s that comes back (a relay that stops carrying datagrams, the vehicle
flying on), and a recorded session replayed twice back to back (``gcs replay``'s
``TlogReplay`` looping). The parameters stay known, no reboot is said anywhere."""

from __future__ import annotations

import time

import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.server.session import StationSession
from gcs.telemetry.link import Link
from gcs.telemetry.netem import LinkEmulator
from gcs.telemetry.replay import TlogReplay


class PausableRelay(LinkEmulator):
    """A relay whose uplink can be cut (``paused``): a radio out of range."""

    paused = False

    def _schedule(self, direction, out, to, data: bytes) -> None:
        if self.paused:
            direction.dropped += 1
            return
        super()._schedule(direction, out, to, data)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lost")
    with FlyingVehicle(speed=3.0, seed=7) as flying:
        port = free_udp_port()
        relay = PausableRelay(flying.port, port).start()
        link = Link(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=2.0).start()
        session = StationSession(link, record_dir=folder, action_timeout_s=0.5).start()
        try:
            wait_for(lambda: session.snapshot().params, 15.0, "the vehicle's parameters")
            yield flying, relay, link, session, folder
        finally:
            session.stop()
            link.stop()
            relay.stop()


def test_a_lost_link_that_comes_back_is_no_reboot(flight):
    flying, relay, link, session, _ = flight
    wait_for(lambda: session.snapshot().link.connected, 5.0, "the link up")
    relay.paused = True
    wait_for(lambda: not session.snapshot().link.connected, 5.0, "the link lost")
    time.sleep(1.0)
    relay.paused = False
    wait_for(lambda: session.snapshot().link.connected, 5.0, "the link back")
    time.sleep(0.5)
    snap = session.snapshot()
    assert link.reboots == 0 and snap.vehicle.reboot is None and snap.vehicle.boots == 0
    assert snap.params.get("EXC_ENABLE") == 1.0  # still known: nothing to re-read
    assert not any("reboot" in p for p in snap.problems)


def test_a_recorded_session_replayed_twice_back_to_back_is_no_reboot(flight):
    _, _, _, recorded, folder = flight
    recorded.recorder.flush()
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=2.0).start()
    session = StationSession(link, action_timeout_s=0.5).start()
    try:
        replay = TlogReplay(folder / "telemetry.tlog", f"udpout:127.0.0.1:{port}", speed=6.0)
        try:
            for _ in range(2):  # looped: the second pass follows the first at once
                replay.run()
        finally:
            replay.close()
        wait_for(lambda: link.health().clock_restarts >= 1, 3.0, "the clock's restart")
        snap = session.snapshot()
        assert link.reboots == 0 and snap.vehicle.reboot is None
        assert snap.samples > 0
    finally:
        session.stop()
        link.stop()


def test_a_parameter_list_of_another_length_is_read_again_not_called_a_reboot(flight):
    """One PARAM_VALUE saying the list is 31 long (it is 30): the station reads the
    whole list again and keeps what the vehicle answers; nothing is called a reboot.
    Last: it speaks as the vehicle from a second address."""
    import json

    from gcs.contract.dialect import connect, mavlink

    flying, relay, link, session, folder = flight
    count = len(flying.vehicle.firmware.params.names())
    port = int(link.connection.rsplit(":", 1)[1])
    spoof = connect(f"udpout:127.0.0.1:{port}", 1, 1)
    try:
        spoof.mav.param_value_send(b"EXC_AMP_RP", 40.0, mavlink.MAV_PARAM_TYPE_REAL32,
                                   count + 1, count)
    finally:
        spoof.close()

    def records() -> list[dict]:
        session.recorder.flush()
        return [json.loads(line).get("parameters") for line in
                (folder / "events.jsonl").read_text().splitlines()
                if "parameters" in json.loads(line)]

    wait_for(lambda: any(r.get("reread") for r in records()), 10.0, "the list read again")
    assert records()[0] == {"relisted": True, "count_before": count, "count": count + 1}
    assert [r for r in records() if r.get("reread")][-1]["count"] == count
    snap = session.snapshot()
    assert len(snap.params) == count and link.reboots == 0 and snap.vehicle.reboot is None
