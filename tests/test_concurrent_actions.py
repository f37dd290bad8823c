"""Two operators at once, over the real REST API (uvicorn) of a station on the simulated
vehicle, with a loopback relay delaying each datagram by ``DELAY_S`` (a push then holds
the vehicle about a second, as over a radio): requests sent within a millisecond of
each other (both connections open, released by one barrier).

- two different plans pushed at once: one is pushed and read back, the other refused
  as stale naming the push that made it so; the vehicle commits once;
- the overwritten operator told: the other re-plans and pushes; the first is sent a
  notice (REST state, operator log) naming who replaced their model, with which plan;
- the same plan pushed twice at once: one push (the vehicle commits once), both
  answers carry its outcome (the second marked ``already_pushed``); later, refused;
- toggles from both while a push holds the vehicle: each waits its turn, none lands
  in the middle of the push; with a short wait, refused as ``busy``.

Counts are printed (``-s``).
"""

from __future__ import annotations

import http.client
import json
import threading
import time

import pytest
from flying import FlyingVehicle, free_udp_port, wait_for

from gcs.server.app import create_app, serve
from gcs.server.app import stop as stop_rest
from gcs.server.session import StationSession
from gcs.telemetry.link import Link
from gcs.telemetry.netem import LinkEmulator

TOKEN = "concurrent-operators-token-0123456789"
DELAY_S = 0.02


class Operator:
    """One REST client with its own open connection, naming itself (X-Operator)."""

    def __init__(self, port: int, name: str) -> None:
        self.name = name
        self.who = f"rest:{name}@127.0.0.1"
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        self.sent_s: float | None = None

    def post(self, path: str, body: dict) -> tuple[int, dict]:
        self.sent_s = time.perf_counter()
        self.conn.request("POST", path, body=json.dumps(body), headers={
            "Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json",
            "X-Operator": self.name})
        answer = self.conn.getresponse()
        return answer.status, json.loads(answer.read())

    def get(self, path: str) -> dict:
        self.conn.request("GET", path)
        answer = self.conn.getresponse()
        return json.loads(answer.read())


def at_once(*calls) -> tuple[list, float]:
    """Run each ``(operator, path, body)`` on its own thread, released together; the
    answers in order, and the spread of their send times (s)."""
    barrier = threading.Barrier(len(calls))
    answers: list = [None] * len(calls)

    def run(i: int, operator: Operator, path: str, body: dict) -> None:
        barrier.wait()
        answers[i] = operator.post(path, body)

    threads = [threading.Thread(target=run, args=(i, *c)) for i, c in enumerate(calls)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60.0)
    sent = [c[0].sent_s for c in calls]
    return answers, max(sent) - min(sent)


@pytest.fixture(scope="module")
def station():
    with FlyingVehicle(speed=3.0, seed=5, max_wall_s=120.0) as flying:
        station_port = free_udp_port()
        relay = LinkEmulator(flying.port, station_port, delay_s=DELAY_S).start()
        link = Link(f"udpin:127.0.0.1:{station_port}", heartbeat_timeout_s=2.0).start()
        session = StationSession(link, action_timeout_s=1.0).start()
        server, thread = serve(create_app(session, TOKEN), port=0)
        port = server.servers[0].sockets[0].getsockname()[1]
        try:
            yield flying, session, Operator(port, "alice"), Operator(port, "bob")
        finally:
            stop_rest(server, thread)
            session.stop()
            link.stop()
            relay.stop()


def _plan(operator: Operator) -> dict | None:
    state = operator.get("/api/state")["estimates"]["station"]
    if not all(state.get(a, {}).get("verdict") and state[a]["verdict"]["usable"]
               for a in ("roll", "pitch")):
        return None
    plan = operator.get("/api/push/plan?source=station")
    return plan if sum(r["included"] for r in plan["rows"]) >= 2 else None


def _a_plan(operator: Operator) -> dict:
    plans: list = []
    wait_for(lambda: plans.append(_plan(operator)) or plans[-1] is not None, 180.0,
             f"a plan for {operator.name}")
    return plans[-1]


def test_two_plans_pushed_at_once_one_is_pushed_the_other_refused_as_stale(station):
    flying, session, alice, bob = station
    store = flying.vehicle.firmware.params
    plan_a, plan_b = _a_plan(alice), _a_plan(bob)
    assert plan_a["id"] != plan_b["id"]
    commits = store.commits
    (a, b), spread = at_once((alice, "/api/push", {"plan": plan_a["id"], "confirm": True}),
                             (bob, "/api/push", {"plan": plan_b["id"], "confirm": True}))
    pushed = [x for x in (a, b) if x[0] == 200]
    refused = [x for x in (a, b) if x[0] == 409]
    print(f"\ntwo plans within {1000 * spread:.2f} ms: {len(pushed)} pushed, "
          f"{len(refused)} refused, the vehicle committed {store.commits - commits} time(s)")
    assert spread < 0.1  # together: well within the second a push holds the vehicle
    assert len(pushed) == 1 and len(refused) == 1, (a, b)
    assert store.commits - commits == 1
    winner, loser = (alice, bob) if a[0] == 200 else (bob, alice)
    won = plan_a if winner is alice else plan_b
    _, body = refused[0]
    assert body["refusal"] == "stale", body
    assert f"{winner.who} pushed plan {won['id']}" in body["message"], body["message"]
    for row in won["rows"]:  # the vehicle flies the winner's plan, as reviewed
        if row["included"]:
            assert store.get(row["name"]) == pytest.approx(row["after"], rel=1e-6)

    # the loser reviews again and pushes: the winner is told their model was replaced
    again = _a_plan(loser)
    code, body = loser.post("/api/push", {"plan": again["id"], "confirm": True})
    assert code == 200, body
    assert body["detail"]["replaced"]["who"] == winner.who
    assert f"replaced plan {won['id']} pushed by {winner.who}" in body["message"]
    wait_for(lambda: loser.get("/api/state")["vehicle"]["model"]["plan"] == again["id"],
             2.0, "the state's pushed model")
    state = loser.get("/api/state")
    notices = [n for n in state["notices"] if n["to"] == winner.who]
    assert notices and notices[-1]["plan"] == won["id"]
    assert f"your push of plan {won['id']}" in notices[-1]["text"]
    assert f"replaced by {loser.who}'s plan {again['id']}" in notices[-1]["text"]
    log = winner.get("/api/events")["operator"]
    told = [e for e in log if e["action"] == "push replaced"]
    assert told and told[-1]["who"] == winner.who and told[-1]["message"] == notices[-1]["text"]
    assert state["vehicle"]["model"]["state"] == "flown"
    assert state["vehicle"]["model"]["who"] == loser.who


def test_the_same_plan_pushed_twice_at_once_is_pushed_once(station):
    flying, session, alice, bob = station
    store = flying.vehicle.firmware.params
    plan = _a_plan(alice)
    commits = store.commits
    body = {"plan": plan["id"], "confirm": True}
    (a, b), spread = at_once((alice, "/api/push", body), (bob, "/api/push", body))
    print(f"\nthe same plan twice within {1000 * spread:.2f} ms: answers {a[0]}, {b[0]}; "
          f"the vehicle committed {store.commits - commits} time(s)")
    assert a[0] == b[0] == 200, (a, b)
    assert store.commits - commits == 1
    assert a[1]["detail"]["commits"] == b[1]["detail"]["commits"] == store.commits
    first, second = (a, b) if not a[1]["detail"].get("already_pushed") else (b, a)
    assert not first[1]["detail"].get("already_pushed")
    assert second[1]["detail"]["already_pushed"] is True
    assert "is pushed once" in second[1]["message"]
    code, later = bob.post("/api/push", body)
    assert code == 409 and "already pushed" in later["message"], later
    assert store.commits - commits == 1


def _push_holding_the_vehicle(session, operator: Operator, plan: dict) -> tuple:
    """Start ``operator``'s push of ``plan`` on a thread; return once it holds the
    vehicle (the thread and its answer list)."""
    answer: list = []
    thread = threading.Thread(target=lambda: answer.append(
        operator.post("/api/push", {"plan": plan["id"], "confirm": True})))
    thread.start()
    wait_for(lambda: session.actions.busy is not None and "push" in session.actions.busy,
             5.0, "the push holding the vehicle")
    return thread, answer


def test_toggles_wait_for_a_push_and_are_busy_past_the_wait(station):
    flying, session, alice, bob = station
    carol = Operator(alice.conn.port, "carol")
    store = flying.vehicle.firmware.params
    commits = store.commits
    thread, pushed = _push_holding_the_vehicle(session, alice, _a_plan(alice))
    (off, on), spread = at_once((bob, "/api/excitation", {"on": False}),
                                (carol, "/api/excitation", {"on": True}))
    thread.join(timeout=30.0)
    assert pushed[0][0] == 200 and off[0] == on[0] == 200, (pushed, off, on)
    assert store.commits - commits == 1
    log = session.operator_log()
    push = max(i for i, e in enumerate(log) if e.action == "push")
    toggles = [i for i, e in enumerate(log) if e.action == "excitation"][-2:]
    assert all(i > push for i in toggles)  # each waited for the push to end
    assert store.get("EXC_ENABLE") == float(log[toggles[-1]].request["on"])
    print(f"\ntwo toggles within {1000 * spread:.2f} ms during a push: both waited and were "
          "answered after it")

    # with a short wait, a toggle that finds the vehicle held by a push is refused
    session.actions.wait_s = 0.2
    try:
        thread, pushed = _push_holding_the_vehicle(session, alice, _a_plan(alice))
        code, toggle = bob.post("/api/excitation", {"on": True})
        thread.join(timeout=30.0)
    finally:
        session.actions.wait_s = 10.0
    assert pushed[0][0] == 200, pushed
    assert code == 409 and toggle["refusal"] == "busy", toggle
    assert f"push by {alice.who}" in toggle["message"], toggle["message"]
