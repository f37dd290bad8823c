"""Per-tab views of a team station's dashboard (several vehicles, one station).

- The 3D view: a real viser server with a fake roster of two fake sessions
  (tests/test_dashboard_vehicles.py's) and two tabs as real websocket clients that decode
  what viser sends them (its wire format: two sizes, zstd-compressed msgpack), so what a
  tab's scene shows is read from the messages that reached that tab: each tab draws its
  own vehicle's attitude and failed motor, turns at once, and is marked when not live.
- An action goes to the vehicle the panel last drew (viser's callbacks run on a thread
  pool): the operator controls and the card panel on a real viser GUI with fake sessions.
- Test cards per vehicle: a real station serving two fake pymavlink vehicles (a third
  waiting), its REST API's per-vehicle card routes and its dashboard's card panels.

Every wait is bounded."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from dashboard_fakes import make_snapshot
from test_dashboard import _Client
from test_dashboard_vehicles import _Named, _Roster, fleet  # noqa: F401 (the fixture)
from test_rest_vehicles import TOKEN, Api, wait_for

from gcs.server.events import EventLog
from gcs.ui.dashboard import Dashboard
from gcs.ui.scene import MOTOR_FAILED_RGB, attitude_wxyz

ALPHA_RAD = (0.3, 0.0, 0.0)  # vehicle 1 rolled right
BRAVO_RAD = (0.0, -0.4, 1.0)  # vehicle 2 nose down, heading east of north


class _Tab(_Client):
    """A tab that keeps, per scene node, the last orientation and properties viser sent
    it (its own scene: client-scoped messages carry its owner id)."""

    def __init__(self, url: str) -> None:
        self.nodes: dict[str, dict] = {}
        self.scene_messages = 0
        self._lock = threading.Lock()
        super().__init__(url)

    def _drain(self) -> None:
        import msgspec
        import zstandard

        unzip = zstandard.ZstdDecompressor()
        try:
            while True:
                raw = self.ws.recv()
                if not isinstance(raw, bytes):
                    continue
                size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16],
                                                                                 "little")
                inner = msgspec.msgpack.decode(unzip.decompress(raw[16:16 + packed],
                                                                max_output_size=size))
                with self._lock:
                    for m in inner["messages"]:
                        name = m.get("name")
                        if m["type"] == "SetOrientationMessage" and name:
                            self.nodes.setdefault(name, {})["wxyz"] = tuple(m["wxyz"])
                            self.scene_messages += 1
                        elif m["type"] == "SceneNodeUpdateMessage":
                            self.nodes.setdefault(name, {}).update(m["updates"])
                            self.scene_messages += 1
        except Exception:
            return

    def node(self, name: str) -> dict:
        with self._lock:
            return dict(self.nodes.get(name, {}))

    def turned_to(self, attitude_rad) -> bool:
        wxyz = self.node("/vehicle").get("wxyz")
        return wxyz is not None and abs(float(np.dot(wxyz, attitude_wxyz(attitude_rad)))) \
            > 1 - 1e-9


def _open_tab(dashboard, client_type, timeout_s: float):
    """A new websocket tab on ``dashboard`` and the panels the dashboard built for it."""
    before = {v.client_id for v in dashboard.views()}
    client = client_type(dashboard.url)
    wait_for(lambda: {v.client_id for v in dashboard.views()} - before, timeout_s,
             "a tab's panels")
    [new] = {v.client_id for v in dashboard.views()} - before
    return client, dashboard.view(new)


def _vehicle(sysid: int, name: str, attitude_rad) -> _Named:
    """A fake vehicle flying level-or-not at ``attitude_rad`` with no change event yet."""
    session = _Named(sysid, name)
    session.events = EventLog(lambda _e: None, time.time)
    session.snap = replace(make_snapshot(events=()), attitude_rad=attitude_rad)
    return session


@pytest.fixture
def two_tabs():
    """Vehicles 1 and 2 served, a tab on each (the second turned to vehicle 2)."""
    one, two = _vehicle(1, "alpha", ALPHA_RAD), _vehicle(2, "bravo", BRAVO_RAD)
    dashboard = Dashboard(one, TOKEN, port=0, roster=_Roster(one, two)).start()
    tabs: list[_Tab] = []
    try:
        views = []
        for _ in range(2):
            tab, view = _open_tab(dashboard, _Tab, 5.0)
            tabs.append(tab)
            views.append(view)
        feed_one, feed_two = dashboard.feeds()
        assert feed_two.session is two
        dashboard.watch(views[1], feed_two)
        yield dashboard, (one, two), (feed_one, feed_two), views, tabs
    finally:
        for tab in tabs:
            tab.close()
        dashboard.stop()


def _publish_until(sessions, predicate, what: str, timeout_s: float = 5.0) -> None:
    """Publish every session's snapshot (25 a second, as a station) until ``predicate``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for session in sessions:
            session.publish()
        if predicate():
            return
        time.sleep(0.04)
    raise AssertionError(f"timed out waiting for {what}")


def test_each_tab_draws_its_own_vehicle_and_its_failed_motor(two_tabs):
    dashboard, (one, two), (feed_one, feed_two), (view_a, view_b), (tab_a, tab_b) = two_tabs
    assert view_a.scene is not view_b.scene  # one 3D view per tab
    _publish_until((one, two), lambda: tab_a.turned_to(ALPHA_RAD) and tab_b.turned_to(BRAVO_RAD),
                   "each tab's model at its own vehicle's attitude")
    assert np.allclose(view_a.scene.wxyz, attitude_wxyz(ALPHA_RAD))
    assert np.allclose(view_b.scene.wxyz, attitude_wxyz(BRAVO_RAD))

    # Vehicle 2 loses motor 3: red in the tab on vehicle 2 only.
    two.events.report("onboard", "cut", "roll", 31.0, 3, -0.3)
    _publish_until((one, two),
                   lambda: tuple(tab_b.node("/vehicle/rotor3").get("color", ())) ==
                   MOTOR_FAILED_RGB, "rotor 3 red in vehicle 2's tab")
    time.sleep(0.3)  # a scene period more: tab A would have had its push by now
    for session in (one, two):
        session.publish()
    time.sleep(0.3)
    assert view_b.scene.rotor_rgb[2] == MOTOR_FAILED_RGB
    assert view_a.scene.rotor_rgb[2] != MOTOR_FAILED_RGB
    assert tuple(tab_a.node("/vehicle/rotor3").get("color", ())) != MOTOR_FAILED_RGB
    assert tab_a.turned_to(ALPHA_RAD)  # still vehicle 1

    # Tab A turns to vehicle 2: its view shows vehicle 2 at once, failed motor included,
    # with nothing new published.
    dashboard.watch(view_a, feed_two)
    assert view_a.scene.rotor_rgb[2] == MOTOR_FAILED_RGB
    assert np.allclose(view_a.scene.wxyz, attitude_wxyz(BRAVO_RAD))
    wait_for(lambda: tab_a.turned_to(BRAVO_RAD) and tuple(
        tab_a.node("/vehicle/rotor3").get("color", ())) == MOTOR_FAILED_RGB,
        5.0, "tab A's model at vehicle 2's attitude, rotor 3 red")


def test_a_lost_link_marks_the_tabs_of_that_vehicle_and_a_stop_marks_every_tab(two_tabs):
    dashboard, (one, two), _feeds, (view_a, view_b), (tab_a, tab_b) = two_tabs
    two.snap = replace(two.snap, stale=True, sample_age_s=4.2,
                       link=replace(two.snap.link, connected=False, heartbeat_age_s=4.2,
                                    message_age_s=4.2))
    _publish_until((one, two), lambda: (tab_b.node("/status").get("text") or "").startswith(
        "LINK LOST"), "vehicle 2's tab marked LINK LOST")
    assert view_b.scene.frozen_text.startswith("LINK LOST")
    assert view_a.scene.frozen_text is None and tab_a.node("/status").get("text") in (None, "")
    dashboard.stop()
    for view, tab in ((view_a, tab_a), (view_b, tab_b)):
        assert view.scene.frozen_text == "STATION STOPPED"
        wait_for(lambda tab=tab: tab.node("/status").get("text") == "STATION STOPPED", 5.0,
                 "STATION STOPPED on every tab")


def test_a_push_in_flight_for_the_vehicle_left_behind_is_not_drawn():
    """The update thread may have picked a tab for vehicle 1's push just before the tab
    turned to vehicle 2 and drew it: that late push must not repaint the tab."""
    import viser

    from gcs.ui.scene import SceneView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = SceneView(server.scene, "plus")
        alpha, bravo = object(), object()  # the two vehicles' feeds
        fault = EventLog(lambda _e: None, time.time)
        fault.report("onboard", "cut", "roll", 31.0, 3, -0.3)
        view.follow(bravo)
        view.show(replace(make_snapshot(events=fault.events()), attitude_rad=BRAVO_RAD),
                  None, bravo)
        sent = view.messages
        view.show(replace(make_snapshot(events=()), attitude_rad=ALPHA_RAD), None, alpha)
        assert view.messages == sent  # nothing sent for vehicle 1
        assert np.allclose(view.wxyz, attitude_wxyz(BRAVO_RAD))
        assert view.rotor_rgb[2] == MOTOR_FAILED_RGB
    finally:
        server.stop()


# -- an action goes to the vehicle the panel showed ----------------------------------------
@pytest.fixture
def gui():
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server.gui
    finally:
        server.stop()


ACTIONS = ("set_excitation", "clear_fault", "set_adaptive", "inject_fault", "plan_push",
           "push_plan")


def test_an_action_goes_to_the_vehicle_the_panel_last_drew(gui):
    """viser's thread pool may handle a click made on vehicle 1's panel after the tab's
    turn to vehicle 2: before vehicle 2 is drawn it is refused, then it goes to vehicle 2."""
    from types import SimpleNamespace

    from gcs.ui.controls import HoldToConfirm, OperatorControls, TokenGate

    one, two = _vehicle(1, "alpha", ALPHA_RAD), _vehicle(2, "bravo", BRAVO_RAD)
    now = [0.0]
    panel = OperatorControls(gui, one, "dashboard:7", TokenGate(TOKEN), clock=lambda: now[0],
                             confirm=HoldToConfirm(0.0, 10.0))
    panel.several = True
    panel.show(one.snapshot(), one)
    assert panel.enter_token(TOKEN)
    assert "Acting on **vehicle 1**" in panel.vehicle_text.content

    panel.follow(two)  # the tab turned to vehicle 2; its panel is not drawn yet
    clicks = (("excitation", lambda: panel.set_excitation(True)),
              ("clear fault", panel.clear_fault), ("adaptive", panel.set_adaptive_off),
              ("fault", lambda: panel.request_fault(2)), ("adaptive", panel.request_adaptive),
              ("push", lambda: panel.request_push("station")))
    for action, click in clicks:
        click()
        assert panel.result.content.startswith(
            f"**REFUSED** {action}: asked while this tab showed vehicle 1 (alpha), but it has "
            "turned to vehicle 2 (bravo), not drawn yet; nothing was sent"), action
        assert panel.pending_view().state == "idle"  # no confirm opened
    panel.excitation.value = True  # the box clicked, as viser hands it to the callback
    panel._excitation_clicked(SimpleNamespace(client=object()))
    assert "REFUSED** excitation: asked while" in panel.result.content
    assert panel.excitation.value is False  # back to what the vehicle drawn has (unknown)
    panel.show(one.snapshot(), one)  # a late snapshot of vehicle 1: not drawn as the panel's
    panel.clear_fault()
    assert "REFUSED** clear fault: asked while" in panel.result.content
    for session in (one, two):
        assert [c for c in session.calls if c[0] in ACTIONS] == []
    logged = one.of("note_operator")
    assert [action for _, _who, action, _m in logged] == [
        "excitation", "clear fault", "adaptive", "fault", "adaptive", "push", "excitation",
        "clear fault"]
    assert all("nothing was sent" in m and who == "dashboard:7" for _, who, _a, m in logged)
    assert two.of("note_operator") == []

    panel.show(two.snapshot(), two)  # vehicle 2 drawn: actions go to it
    assert "Acting on **vehicle 2**" in panel.vehicle_text.content
    panel.set_excitation(True)
    panel.request_fault(3)
    panel.confirm_pending()
    assert two.of("set_excitation") == [("set_excitation", True, "dashboard:7")]
    assert two.of("inject_fault") == [("inject_fault", 3, "dashboard:7", True)]
    assert [c for c in one.calls if c[0] in ACTIONS] == []



def test_an_acknowledgement_goes_to_the_vehicle_whose_alarms_the_panel_last_drew(gui):
    """Both vehicles have an alarm #1. A click made on vehicle 1's list and handled after
    the tab's turn to vehicle 2 is refused until vehicle 2's list is drawn; a late list
    of vehicle 1 is not drawn over it; the acknowledgement goes to vehicle 2's #1 only."""
    from gcs.ui.alarms import AlarmPanel, alarm_rows, alarms_html

    one, two = _vehicle(1, "alpha", ALPHA_RAD), _vehicle(2, "bravo", BRAVO_RAD)
    one.events.report("station", "cut", "roll", 10.0, 2, -0.3)  # #1 of vehicle 1
    two.events.report("onboard", "cut", "pitch", 12.0, 3, -0.3)  # #1 of vehicle 2
    reports: list[tuple[bool, str]] = []
    panel = AlarmPanel(gui, one, lambda: "dashboard:7",
                       lambda ok, text: reports.append((ok, text)))

    def draw(session) -> None:
        events = session.events.events()
        panel.show(events, alarms_html(*alarm_rows(events)), session)

    draw(one)
    assert panel.choice.value.startswith("#1") and "roll" in panel.table.content
    panel.follow(two)  # the tab turned to vehicle 2; its list is not drawn yet
    for click, action in ((panel.acknowledge_selected, "acknowledge"),
                          (panel.acknowledge_every, "acknowledge all")):
        click()
        assert reports[-1] == (False, f"{action}: asked while this tab showed the alarms "
                                      "of vehicle 1 (alpha), but it has turned to vehicle 2 "
                                      "(bravo), not drawn yet; nothing was acknowledged")
    assert one.of("acknowledge_event") == two.of("acknowledge_event") == []

    draw(two)
    draw(one)  # a late list of vehicle 1 (a pass that began before the turn): not drawn
    assert "pitch" in panel.table.content and "roll" not in panel.table.content
    panel.acknowledge_selected()
    assert reports[-1][0], reports[-1]
    assert two.of("acknowledge_event") == [("acknowledge_event", 1, "dashboard:7")]
    assert one.of("acknowledge_event") == []
    assert one.events.events()[0].acknowledged_by is None


def test_the_export_says_whose_archive_it_made(gui, tmp_path):
    """An archive downloaded from a tab is named after its session and said to be that
    vehicle's: a click handled after the tab's turn exports the vehicle turned to, and
    the operator reads which."""
    from dashboard_fakes import write_session_folder

    from gcs.ui.export import ExportPanel

    one, two = _vehicle(1, "alpha", ALPHA_RAD), _vehicle(2, "bravo", BRAVO_RAD)
    one.record_dir = write_session_folder(tmp_path / "20261224-100000", 5.0)
    two.record_dir = write_session_folder(tmp_path / "20261224-100500", 5.0)
    sent: list[str] = []
    panel = ExportPanel(gui, one, lambda name, _content: sent.append(name),
                        lambda: "dashboard:7", lambda ok, text: None)
    panel.session = two  # the tab turned (ClientView.follow)
    assert panel.download()
    assert sent == ["gcs-session-20261224-100500.zip"] and one.of("export") == []
    assert "gcs-session-20261224-100500.zip (vehicle 2 (bravo)):" in panel.status.content

# -- test cards per vehicle ------------------------------------------------------------
def test_each_vehicle_flies_its_own_card(fleet):  # noqa: F811 (the fixture)
    """A real station serving vehicles 1 and 2 (3 waiting), its REST API and dashboard."""
    station, dashboard, _fakes = fleet
    api = Api(station)
    status, doc = api.call("POST", "/api/card/start", {})  # unnamed: which vehicle?
    assert status == 409 and "name the vehicle, POST /api/vehicles/{sysid}/card/start" \
        in doc["message"]
    status, doc = api.call("POST", "/api/vehicles/2/card/start", {})
    assert status == 200 and doc["ok"] and doc["run"]["state"] == "running", doc
    name = doc["run"]["card"]
    assert api.call("GET", "/api/vehicles/2/card")[1]["run"]["card"] == name
    assert api.call("GET", "/api/vehicles/1/card")[1]["run"] is None  # vehicle 1: none
    assert api.call("GET", "/api/card")[1]["run"] is None  # the unnamed view: the primary's
    assert station.cards.status()["run"] is None
    assert api.call("GET", "/api/vehicles/1/card/prediction")[0] == 200
    status, doc = api.call("POST", "/api/vehicles/2/card/start", {})
    assert status == 409 and "still running" in doc["detail"]

    # Two tabs, one per vehicle: each card panel shows its vehicle's card.
    views = []
    clients = []
    try:
        for _ in range(2):
            client, view = _open_tab(dashboard, _Client, 10.0)
            clients.append(client)
            views.append(view)
        on_one, on_two = views
        [feed_two] = [f for f in dashboard.feeds() if f.session is station.roster.find(2).session]
        dashboard.watch(on_two, feed_two)
        wait_for(lambda: f"Card <b>{name}</b>" in on_two.card.text.content, 10.0,
                 "vehicle 2's run on the tab looking at it")
        assert "RUNNING" in on_two.card.text.content
        assert "No card running" in on_one.card.text.content

        # The tab on vehicle 1 starts vehicle 1's card; vehicle 2's runs on.
        assert on_one.controls.enter_token(TOKEN)
        on_one.card.start_card()
        assert "card started by dashboard:" in on_one.controls.result.content
        assert "on vehicle 1 (alpha)" in on_one.controls.result.content
        assert station.cards.status()["run"]["state"] == "running"
        assert api.call("GET", "/api/vehicles/2/card")[1]["run"]["state"] == "running"
        assert on_two.controls.enter_token(TOKEN)
        on_two.card.abort_card()  # vehicle 2's card, from its tab
        wait_for(lambda: api.call("GET", "/api/vehicles/2/card")[1]["run"]["state"]
                 == "aborted", 10.0, "vehicle 2's card aborted")
        assert station.cards.status()["run"]["state"] == "running"  # vehicle 1's runs on
    finally:
        for client in clients:
            client.close()

    # A vehicle accepted while the station runs gets its own cards.
    status, doc = api.call("POST", "/api/vehicles/3/accept", {"confirm": True})
    assert status == 200, doc
    status, doc = api.call("GET", "/api/vehicles/3/card")
    assert status == 200 and doc["run"] is None and doc["default_card"]["steps"]


class _Cards:
    """A vehicle's test cards as the card panel uses them; records what it is asked."""

    def __init__(self, session) -> None:
        self.session, self.asked, self.running = session, [], False

    def status(self) -> dict:
        run = ({"card": "roll card", "state": "running", "steps": [], "current": 0,
                "current_step": None, "awaiting_confirmation": None} if self.running else None)
        return {"run": run, "prediction": [],
                "default_card": {"name": "roll card", "steps": ["a"]}}

    def start(self, who):
        self.asked.append(("start", who))
        self.running = True
        return type("Run", (), {"card": type("Card", (), {"name": "roll card"})})()

    def abort(self, who) -> str:
        self.asked.append(("abort", who))
        self.running = False
        return "aborted"


def test_a_card_action_goes_to_the_card_the_panel_last_drew(gui):
    from gcs.ui.card import CardPanel
    from gcs.ui.controls import HoldToConfirm

    one, two = _Cards(_Named(1, "alpha")), _Cards(_Named(2, "bravo"))
    reports: list[tuple[bool, str]] = []
    panel = CardPanel(gui, one, lambda: "dashboard:7", lambda ok, text: reports.append(
        (ok, text)), confirm=HoldToConfirm(0.0, 10.0), clock=time.monotonic,
        vehicle=lambda: None)
    panel.show()
    panel.follow(two)  # the tab turned to vehicle 2: its card not drawn yet
    panel.start_card()
    assert reports[-1] == (False, "card start: asked while this tab showed the card of "
                                  "vehicle 1 (alpha), but it has turned to vehicle 2 (bravo), "
                                  "not drawn yet; nothing was done")
    assert one.asked == two.asked == []
    panel.show()  # vehicle 2's card drawn
    assert "No card running" in panel.text.content
    panel.start_card()
    assert reports[-1][0] and two.asked == [("start", "dashboard:7")] and one.asked == []
    assert "RUNNING" in panel.text.content
    panel.follow(None)  # a vehicle without cards
    panel.show()
    assert "none for this vehicle" in panel.text.content and not panel.start.visible
    panel.abort_card()
    assert reports[-1] == (False, "card abort: this vehicle has no test cards")


# -- the operator's pick is not undone by the dashboard's own refresh -----------------------
def test_a_pick_on_its_way_is_not_undone_by_the_fleet_refresh(two_tabs):
    """viser stores the selector's new value, then runs ``_picked`` on its thread pool; a
    fleet refresh in between (the plot loop's) must not put the old vehicle back, or the
    operator's pick is lost under load."""
    dashboard, _sessions, (feed_one, feed_two), (view_a, _view_b), _tabs = two_tabs
    assert view_a.feed is feed_one
    view_a.picker.value = feed_two.label()  # the browser's pick has arrived
    dashboard._show_fleet([view_a])  # the plot loop's refresh, before the callback
    view_a._picked(type("Event", (), {"client": object()})())  # the callback, late
    assert view_a.feed is feed_two
    assert view_a.picker.value == feed_two.label()


def test_a_click_acts_on_the_value_the_client_sent_not_one_set_since():
    """``on_client_value`` reads the value in viser's message handler; the work runs on a
    thread, after the dashboard may already have set the widget back from a snapshot."""
    import asyncio
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from gcs.ui.controls import on_client_value

    class Box:  # viser's handle, as far as on_client_value uses it
        value = False

        def on_update(self, callback):
            self.callback = callback

    box, release, seen = Box(), threading.Event(), []
    on_client_value(box, lambda event, value: seen.append((event.client, value, box.value)))

    async def client_clicks() -> None:
        loop = asyncio.get_running_loop()
        loop.set_default_executor(ThreadPoolExecutor(max_workers=1))
        loop.run_in_executor(None, release.wait, 5.0)  # the pool is busy with another
        box.value = True  # viser stores what the client sent ...
        event = type("Event", (), {"client": "tab", "target": box})()
        await box.callback(event)  # ... and runs the async callback at once
        box.value = False  # the dashboard's refresh from the vehicle's state, meanwhile
        release.set()

    asyncio.run(client_clicks())  # waits for the pool's work to end
    assert seen == [("tab", True, False)]  # the operator's True, though the box says False
