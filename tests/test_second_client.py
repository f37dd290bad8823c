"""The station's parameter client and session actions with another ground station on
the same vehicle (gcs.telemetry.params, gcs.server.actions), over loopback UDP.

The other client asks for the whole parameter list at 4 Hz (every answer is a
broadcast PARAM_VALUE of every parameter, old values included, landing in the middle
of our sets) and, once a second, sets EXC_ENABLE = 5, which the vehicle refuses with a
STATUSTEXT naming EXC_ENABLE. None of it may be taken for an answer to, or a refusal
of, the station's own requests: 50 actions (excitation switched through the session,
model pushes through the station's ParamClient), no false refusal, each push
committed exactly once. Bounded: about 10 s.
"""

from __future__ import annotations

import threading

import pytest
from flying import ServedVehicle, wait_for

from gcs.contract.dialect import connect, mavlink
from gcs.estimator.model import PAPER_TRUTH
from gcs.server.session import StationSession
from gcs.telemetry.link import Link
from gcs.telemetry.params import ParamClient, ParamError, push_values

ACTIONS = 50
PUSH_EVERY = 5  # every fifth action is a model push: 10 pushes, 40 excitation switches


class OtherStation:
    """Another ground station (system 254): PARAM_REQUEST_LIST at 4 Hz, a refused
    EXC_ENABLE = 5 once a second; everything it receives is read and dropped."""

    def __init__(self, connection: str) -> None:
        self.conn = connect(connection, 254, mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.requests = 0
        self.values_heard = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.conn.mav.param_request_list_send(1, 1)
            self.requests += 1
            if self.requests % 4 == 0:
                self.conn.mav.param_set_send(1, 1, b"EXC_ENABLE", 5.0,
                                             mavlink.MAV_PARAM_TYPE_REAL32)
            while (msg := self.conn.recv_msg()) is not None:
                self.values_heard += msg.get_type() == "PARAM_VALUE"
            self._stop.wait(0.25)

    def __enter__(self) -> OtherStation:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


@pytest.fixture(scope="module")
def shared():
    with ServedVehicle(speed=1.0, seed=3, max_wall_s=60.0) as served:
        link = Link(served.client_connection, heartbeat_timeout_s=2.0).start()
        session = StationSession(link, action_timeout_s=1.0).start()
        try:
            wait_for(lambda: session.snapshot().params, 15.0, "the station's parameters")
            with OtherStation(served.client_connection) as other:
                yield served, link, session, other
        finally:
            session.stop()
            link.stop()


def test_no_false_refusals_with_another_station_flooding_the_parameter_list(shared):
    served, link, session, other = shared
    client = ParamClient(link, timeout_s=1.0)
    model = served.vehicle.firmware.model
    store = served.vehicle.firmware.params
    wait_for(lambda: other.values_heard > 0, 5.0, "the other station's list answers")
    refused, commits_before = [], store.commits
    pushes = 0
    for i in range(ACTIONS):
        if i % PUSH_EVERY == PUSH_EVERY - 1:
            scale = 0.95 if pushes % 2 == 0 else 1.0  # each push changes the flown model
            pushes += 1
            try:
                client.push_model(push_values(model, PAPER_TRUTH.scaled_effectiveness(scale)),
                                  model=model)
            except ParamError as exc:
                refused.append(f"push {pushes}: {exc}")
        else:
            on = i % 2 == 0
            result = session.set_excitation(on, who="test")
            if not result.ok:
                refused.append(f"excitation {on}: {result.message}")
            elif store.get("EXC_ENABLE") != float(on):
                refused.append(f"excitation {on} confirmed, but the vehicle holds "
                               f"{store.get('EXC_ENABLE')}")
    assert refused == [], f"{len(refused)} false refusals in {ACTIONS} actions: {refused}"
    assert store.commits - commits_before == pushes == ACTIONS // PUSH_EVERY
    assert other.requests >= 4 and store.get("EXC_ENABLE") in (0.0, 1.0)


def test_the_other_stations_refusals_stay_its_own(shared):
    """The other station's refused EXC_ENABLE = 5 keeps coming; the station's own
    refused request is still told as refused, with the vehicle's reason."""
    served, link, session, other = shared
    client = ParamClient(link, timeout_s=0.5)
    with pytest.raises(ParamError, match=r"refused EXC_AMP_RP=900: outside \[0.0, 200.0\]"):
        client.set("EXC_AMP_RP", 900.0)
    assert client.set("EXC_AMP_RP", 45.0) == 45.0
