"""An action the vehicle stops answering because it is rebooting (gcs.server.actions),
with the real link and session over loopback UDP: the simulated vehicle's thread is
stopped (power off) in the middle of an excitation switch and a new vehicle started
on the same port (power on) after the switch's retries are spent. The switch's
outcome waits for it and names the reboot; the station then shows what the new
vehicle holds."""

from __future__ import annotations

import threading
import time

from flying import FlyingVehicle, wait_for

from gcs.server.session import StationSession
from gcs.server.state import Refusal
from gcs.telemetry.link import Link

OFF_S = 3.5  # longer than the switch's three sets and their holds


def test_an_action_the_vehicle_fell_silent_in_names_the_reboot_that_followed():
    first = FlyingVehicle(speed=1.0, seed=8, params={"EXC_ENABLE": 0})
    first.__enter__()
    link = Link(first.station_connection, heartbeat_timeout_s=2.0).start()
    session = StationSession(link, action_timeout_s=0.5).start()
    second = None
    try:
        wait_for(lambda: session.snapshot().params.get("EXC_ENABLE") == 0.0, 15.0,
                 "the vehicle's parameters")
        assert session.inject_fault(3, "alice", confirm=True).ok
        wait_for(lambda: session.snapshot().vehicle.injected_faults == (3,), 2.0,
                 "the fault in the state")
        answer: list = []
        switching = threading.Thread(target=lambda: answer.append(
            session.set_excitation(True, "alice")))
        first.__exit__(None, None, None)  # the power goes off
        started = time.monotonic()
        switching.start()
        time.sleep(OFF_S)
        assert not answer, answer  # still waiting to tell a reboot from a lost link
        second = FlyingVehicle(speed=1.0, seed=9, port=first.port, params={"EXC_ENABLE": 0})
        second.__enter__()
        switching.join(timeout=15.0)
        (result,) = answer
        took = time.monotonic() - started
        assert result.refusal == Refusal.INTERRUPTED, result
        assert result.message.startswith("interrupted: the vehicle rebooted at "), \
            result.message
        # the retries were not sent into the silence: a vehicle silent past an answer's
        # wait may be booting again
        assert "silent for" in result.message and "not sent" in result.message \
            and "while setting EXC_ENABLE" in result.message, result.message
        assert took < OFF_S + 3.0
        wait_for(lambda: (r := session.snapshot().vehicle.reboot) is not None
                 and not r.rereading, 5.0, "the re-read")
        snap = session.snapshot()
        assert snap.vehicle.excitation is False  # what the new vehicle holds
        assert second.vehicle.firmware.params.get("EXC_ENABLE") == 0.0  # nothing landed
        assert snap.vehicle.injected_faults == ()
        assert any("motor 3" in lost for lost in snap.vehicle.reboot.lost)
        assert any("excitation by alice" in i for i in snap.vehicle.reboot.interrupted)
    finally:
        session.stop()
        link.stop()
        if second is not None:
            second.__exit__(None, None, None)
