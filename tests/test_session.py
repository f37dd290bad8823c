"""The station's session (gcs.server.session) against the simulated vehicle over real
loopback UDP: estimates from both sources, operator actions confirmed by the vehicle
and recorded, the session archive."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from flying import FlyingVehicle, wait_for

from gcs.estimator.model import PAPER_TRUTH
from gcs.server.session import StationSession
from gcs.telemetry.link import Link

MOTOR_TERMS = ("Br", "Cr", "Bp", "Cp")


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    record = tmp_path_factory.mktemp("record")
    with FlyingVehicle(speed=3.0, seed=2) as flying:
        link = Link(flying.station_connection, heartbeat_timeout_s=2.0).start()
        session = StationSession(link, record_dir=record, action_timeout_s=0.5).start()
        try:
            yield flying, session
        finally:
            session.stop()
            link.stop()


def test_parameters_known_and_state_published(flight):
    flying, session = flight
    seen = []
    unsubscribe = session.subscribe(seen.append)
    wait_for(lambda: session.snapshot().params.get("EXC_ENABLE") == 1.0, 10.0, "parameters")
    wait_for(lambda: len(seen) >= 3 and seen[-1].link.connected and seen[-1].samples > 0,
             5.0, "published snapshots with the link up")
    unsubscribe()
    snap = seen[-1]
    assert snap.attitude_rad is not None and snap.motors_us is not None
    assert set(snap.params) == set(flying.vehicle.firmware.params.names())


def test_both_sources_find_the_truth(flight):
    flying, session = flight
    wait_for(lambda: flying.t > 16.0, 30.0, "16 simulated seconds")
    snap = session.snapshot()
    model = session.model
    for source in ("station", "onboard"):
        estimates = getattr(snap, source)
        for axis in ("roll", "pitch"):
            assert estimates[axis].ok, (source, axis, estimates[axis].status)
        for name in MOTOR_TERMS:
            axis = "roll" if name.endswith("r") else "pitch"
            value = estimates[axis].named()[name]
            assert value == pytest.approx(PAPER_TRUTH.value(model, name), rel=0.05), (
                source, name)
    history = session.history(10.0)
    assert history["t"] and len(history["station.Br"]) == len(history["t"])
    assert history["t"][-1] - history["t"][0] <= 10.0 + 1e-9


def test_dangerous_actions_need_confirmation_and_are_logged(flight):
    flying, session = flight
    refused = session.inject_fault(2, who="test")
    assert not refused.ok and "confirmation required" in refused.message
    assert flying.vehicle.firmware.output_scale.tolist() == [1.0] * 4
    wait_for(lambda: session.snapshot().params, 10.0, "the vehicle's parameters")
    # a plan to push needs a trustworthy row: on a loaded machine the flight's first
    # usable fit comes later than its parameters
    wait_for(lambda: session.snapshot().verdict("station", "roll") is not None
             and session.snapshot().verdict("station", "roll").usable, 20.0, "usable roll")
    plan = session.plan_push("station")
    result = session.push_plan(plan.id, who="test")
    assert not result.ok and "confirmation required" in result.message
    log = session.operator_log()
    assert [(e.action, e.ok) for e in log[-2:]] == [("fault", False), ("push", False)]


def test_excitation_switch_is_confirmed_by_the_vehicle(flight):
    flying, session = flight
    off = session.set_excitation(False, who="test")
    assert off.ok and flying.vehicle.firmware.params.get("EXC_ENABLE") == 0.0
    on = session.set_excitation(True, who="test")
    assert on.ok and flying.vehicle.firmware.params.get("EXC_ENABLE") == 1.0


def test_a_confirmed_push_lands_whole(flight):
    flying, session = flight
    # Both axes: the excitation switched off and on just before restarts both fits, and
    # a term joins the plan once its verdict says usable (on a loaded machine the real-
    # time flight gets there later than a trusted estimate).
    wanted = {"NDI_BR", "NDI_CR", "NDI_BP", "NDI_CP"}
    plans: list = []
    wait_for(lambda: plans.append(session.plan_push("station")) or wanted <= {
        r.name for r in plans[-1].rows if r.included}, 120.0,
        f"a plan with {sorted(wanted)}")
    plan = plans[-1]
    result = session.push_plan(plan.id, who="test", confirm=True)
    assert result.ok, result.message
    assert [r["name"] for r in result.detail["readback"]] == [
        r.name for r in plan.rows if r.included]
    assert all(r["match"] for r in result.detail["readback"])
    firmware = flying.vehicle.firmware
    for row in plan.rows:
        if row.included:
            assert firmware.params.get(row.name) == np.float32(row.after)
    again = session.push_plan(plan.id, who="test", confirm=True)
    assert not again.ok and "already pushed" in again.message


def test_the_push_sends_the_reviewed_plan_not_the_live_estimate(flight):
    """Review, let the estimates move on, confirm: the vehicle reads back exactly the
    reviewed values (float32), over repeated pushes."""
    flying, session = flight
    wait_for(lambda: session.snapshot().verdict("station", "roll") is not None
             and session.snapshot().verdict("station", "roll").usable, 20.0, "usable roll")
    model = session.model
    firmware = flying.vehicle.firmware
    for _ in range(20):
        wait_for(lambda: session.snapshot().verdict("station", "roll").usable, 20.0,
                 "usable roll")  # (a plan of nothing trustworthy is refused, rightly)
        plan = session.plan_push("station")
        t_plan = session.snapshot().vehicle_time_s
        wait_for(lambda t=t_plan: session.snapshot().vehicle_time_s > t + 0.3, 5.0,
                 "the estimates to move on")
        live = session.snapshot().station["roll"].named()
        result = session.push_plan(plan.id, who="test", confirm=True)
        assert result.ok, result.message
        sent = [row for row in plan.rows if row.included]
        for row in sent:
            read = firmware.params.get(row.name)
            assert read == row.after == np.float32(read)  # what was reviewed, to float32
        wait_for(lambda sent=sent: all(  # the NDI takes the commit on its next tick
            firmware.ndi.params.value(model, r.parameter) == r.after for r in sent), 2.0,
            "the NDI to fly the pushed model")
    reviewed = {r.parameter: r.after for r in plan.rows}
    assert live["Br"] != reviewed["Br"]  # the estimate had moved on: it was not sent


def test_a_confirmed_fault_is_seen_by_both_estimators(flight):
    flying, session = flight
    result = session.inject_fault(2, who="test", confirm=True)
    assert result.ok, result.message

    def both() -> bool:
        sources = {e.source for e in session.snapshot().events
                   if e.axis == "roll" and e.motor == 2}
        return sources == {"station", "onboard"}

    wait_for(both, 10.0, "the roll motor 2 change from the station and the vehicle")
    assert session.clear_fault(who="test").ok


def test_export_holds_the_whole_session(flight, tmp_path):
    _, session = flight
    path = session.export(tmp_path / "session.zip")
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        assert {"telemetry.tlog", "estimates.csv", "events.jsonl", "params_before.json",
                "params_after.json", "report.md", "estimates.png"} <= names
        events = [json.loads(line) for line in archive.read("events.jsonl").splitlines()]
        report = archive.read("report.md").decode()
    actions = [e["operator"]["action"] for e in events if "operator" in e]
    assert "fault" in actions and "push" in actions
    assert any("change" in e for e in events)
    assert "## Operator actions" in report and "test fault" in report


def test_reads_never_wait_on_the_estimator(flight):
    """The REST API and the dashboard read the published snapshot: while the
    estimator's lock is held (a solve, a rebuild), reads still answer."""
    import threading

    _, session = flight
    wait_for(lambda: session.snapshot().samples > 0, 10.0, "a published snapshot")
    answers = []
    with session._lock:
        reader = threading.Thread(target=lambda: answers.append(
            (session.snapshot(), session.history(5.0), session.operator_log())))
        reader.start()
        reader.join(timeout=2.0)
        assert not reader.is_alive(), "a read waited on the estimator's lock"
    snap, history, _ = answers[0]
    assert snap.samples > 0 and "t" in history


def test_a_new_forgetting_factor_restarts_the_station_estimator(flight, tmp_path):
    """FTR_LAMBDA set on the vehicle (through the station's parameter client, as another
    ground station would set it): the vehicle estimates afresh with it, and so does the
    station, which records that it did (before, it went on with the old window while
    the vehicle used the new one). Last in this module: it restarts the estimator."""
    flying, session = flight
    wait_for(lambda: session.snapshot().station.get("roll") is not None, 20.0,
             "a station estimate")
    assert session._params_client.set("FTR_LAMBDA", 0.995) == pytest.approx(0.995)
    assert flying.vehicle.firmware.params.get("FTR_LAMBDA") == pytest.approx(0.995)

    def restarted() -> list[dict]:
        path = session.export(tmp_path / "session.zip")
        with zipfile.ZipFile(path) as archive:
            lines = archive.read("events.jsonl").splitlines()
        return [json.loads(line)["estimator"] for line in lines
                if "estimator" in json.loads(line)]
    def for_lambda() -> list[dict]:  # (an identified actuator may rebuild it too)
        return [r for r in restarted() if r["cause"] == "FTR_LAMBDA"]
    wait_for(lambda: for_lambda(), 10.0, "the estimator's restart in the recording")
    record = for_lambda()[-1]
    assert record["forgetting"] == pytest.approx(0.995)
    assert session._estimator_config.forgetting == pytest.approx(0.995)
    # the new fit stands on its own again
    wait_for(lambda: (e := session.snapshot().station.get("roll")) is not None and e.ok,
             30.0, "a trusted estimate from the new estimator")


def test_a_stopped_session_asks_the_vehicle_for_nothing_more():
    """Stopping the session ends its parameter thread there and then: it used to read
    the vehicle's whole list again on its way out (a vehicle already gone cost the
    fetch's retries, and ``stop()`` waited 3 s for them)."""
    with FlyingVehicle(speed=3.0, seed=3) as flying:
        link = Link(flying.station_connection).start()
        session = StationSession(link).start()
        try:
            wait_for(lambda: session.snapshot().station.get("roll") is not None, 20.0,
                     "the station's estimator, built from the vehicle's parameters")
            sent: list[str] = []
            send = link.send

            def noted(msg, *args, **kwargs):
                sent.append(msg.get_type())
                return send(msg, *args, **kwargs)

            link.send = noted
            session.stop()
            [fetcher] = [t for t in session._threads if t.name.endswith("_fetch_parameters")]
            assert not fetcher.is_alive()
            assert "PARAM_REQUEST_LIST" not in sent, sent
        finally:
            session.stop()
            link.stop()
