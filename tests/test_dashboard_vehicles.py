"""Several vehicles in the dashboard, in a real browser (Debian's headless Chromium through
playwright, as tests/test_dashboard_browser.py launches it) against a real station and
its roster (gcs.server.roster) serving two fake vehicles that speak plain pymavlink on one
loopback UDP port (tests/test_rest_vehicles.py's), a third waiting to be accepted.

One page: the fleet strip shows both served vehicles and the waiting one; the tab turns
to vehicle 2 and its strip and operator panel are vehicle 2's; a fault offered for
vehicle 1, confirmed after the tab turned to vehicle 2, is refused (on vehicle 1's
operator log, nothing sent); an action then goes to vehicle 2 only. Without a browser
(fast): with one vehicle the strip and the selector stay hidden and the confirm reads as
always; a second vehicle brings them. Every wait is bounded."""

from __future__ import annotations

import re
import time

import pytest
from dashboard_fakes import FakeSession
from test_dashboard import _Client
from test_dashboard_browser import _page, browser  # noqa: F401 (the fixture)
from test_rest_vehicles import TOKEN, Api, Fake, free_port, wait_for

from gcs.contract.dialect import mavlink
from gcs.server.station import Station
from gcs.settings import Settings
from gcs.ui.dashboard import Dashboard

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)


def _pick(page, label: str) -> None:
    """Choose ``label`` in the tab's "Vehicle" selector (viser's dropdown)."""
    page.get_by_role("combobox", name="Vehicle", exact=True).click()
    page.get_by_role("option", name=label).click()


def _log(api: Api, sysid: int, action: str) -> list[dict]:
    return [e for e in api.call("GET", f"/api/vehicles/{sysid}/events")[1]["operator"]
            if e["action"] == action]


@pytest.fixture
def fleet(tmp_path):
    port = free_port()
    station = Station(Settings(connect=f"udpin:127.0.0.1:{port}", rest_port=0,
                               operator_token=TOKEN, action_timeout_s=0.3,
                               vehicles="1=alpha 2=bravo", record_dir=str(tmp_path)),
                      dashboard=False).start()
    fakes = {1: Fake(port, 1, name="alpha"),
             2: Fake(port, 2, name="bravo", base_mode=mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
             3: Fake(port, 3, name="charlie")}
    dashboard = None
    try:
        dashboard = Dashboard(station.session, TOKEN, port=0, roster=station.roster,
                              cards=station.card_services, confirm_arm_s=0.5,
                              confirm_window_s=30.0).start()
        wait_for(lambda: all(v.session.snapshot().link.connected
                             for v in station.roster.served())
                 and [w["sysid"] for w in station.roster.waiting()[0]] == [3],
                 what="vehicles 1 and 2 served, 3 waiting")
        yield station, dashboard, fakes
    finally:
        if dashboard is not None:
            dashboard.stop()
        station.stop()
        for fake in fakes.values():
            fake.close()


def test_a_tab_looks_at_one_vehicle_and_acts_on_it_only(browser, fleet):  # noqa: F811
    from playwright.sync_api import expect

    station, dashboard, fakes = fleet
    api = Api(station)
    page = _page(browser, dashboard, 1280, 720)
    strip, tiles = page.locator(".gcs-strip").first, page.locator(".gcs-fleet")
    expect(tiles).to_contain_text("1 alpha · shown")
    expect(tiles).to_contain_text("2 bravo")
    expect(page.locator(".gcs-fleet-off")).to_contain_text("3 'charlie'waiting for acceptance")
    expect(strip).to_contain_text("DISARMED")  # vehicle 1's
    expect(page.get_by_text("Acting on vehicle 1 (alpha)")).to_be_visible()
    page.locator("xpath=//label[normalize-space()='Operator token']"
                 "/ancestor::div[.//input][1]//input").fill(TOKEN)
    page.get_by_role("button", name="Unlock").click()
    expect(page.get_by_text("UNLOCKED").first).to_be_visible()

    # A fault offered for vehicle 1, named in its confirm...
    page.get_by_role("button", name="Inject fault…").click()
    expect(page.get_by_text("On vehicle 1 (alpha):", exact=True)).to_be_visible()
    live = page.get_by_role("button", name="CONFIRM CUT MOTOR 1 ON VEHICLE 1 (ALPHA)")
    expect(live).to_be_enabled()

    # ... then the tab turns to vehicle 2: its strip, its panel, its tile.
    _pick(page, "vehicle 2 (bravo)")
    expect(page.get_by_text("Acting on vehicle 2 (bravo)")).to_be_visible()
    expect(strip).not_to_contain_text("DISARMED")
    expect(strip).to_contain_text("ARMED")
    expect(tiles).to_contain_text("2 bravo · shown")
    [view] = dashboard.views()
    assert view.feed.session is station.roster.find(2).session

    # The confirm offered for vehicle 1 is refused: said here and on vehicle 1's log.
    live.click()
    expect(page.get_by_text("offered for vehicle 1 (alpha), but this tab now looks at "
                            "vehicle 2 (bravo); nothing was sent").first).to_be_visible()
    wait_for(lambda: _log(api, 1, "fault"), 30.0, "the refusal on vehicle 1's log")
    [refused] = _log(api, 1, "fault")
    assert not refused["ok"] and refused["vehicle"]["sysid"] == 1
    assert _log(api, 2, "fault") == []

    # An action now goes to vehicle 2 only (the fakes do not answer: it fails there).
    page.get_by_role("checkbox", name=re.compile("^Excitation")).click()
    wait_for(lambda: _log(api, 2, "excitation"), 30.0, "the excitation on vehicle 2's log")
    time.sleep(0.3)
    assert "PARAM_SET" in fakes[2].kinds()
    assert "PARAM_SET" not in fakes[1].kinds() and "PARAM_SET" not in fakes[3].kinds()
    assert _log(api, 1, "excitation") == []
    [asked] = _log(api, 2, "excitation")
    assert asked["who"].startswith("dashboard:") and asked["vehicle"]["sysid"] == 2


# -- the same rules without a browser (fast): fake sessions in a fake roster --------------
class _Named(FakeSession):
    """A fake session that says which vehicle it is."""

    def __init__(self, sysid: int, name: str) -> None:
        super().__init__()
        self.sysid, self.name = sysid, name

    def identity(self) -> dict:
        return {"sysid": self.sysid, "name": self.name}


class _Served:
    def __init__(self, session: _Named, primary: bool) -> None:
        self.session, self.primary = session, primary

    def label(self) -> str:
        return f"vehicle {self.session.sysid} ({self.session.name})"


class _Roster:
    def __init__(self, *sessions: _Named) -> None:
        self.list = tuple(_Served(s, i == 0) for i, s in enumerate(sessions))

    def served(self) -> tuple:
        return self.list

    def status(self) -> dict:
        return {"vehicles": [{"sysid": v.session.sysid, "name": v.session.name, "link": "up",
                              "health": "ok", "usable_axes": "6 of 6"} for v in self.list],
                "waiting": []}


def test_one_vehicle_looks_as_always_and_a_second_brings_the_picker():
    one, two = _Named(1, "alpha"), _Named(2, "bravo")
    roster = _Roster(one)
    now = [0.0]
    dashboard = Dashboard(one, TOKEN, port=0, roster=roster, clock=lambda: now[0]).start()
    client = None
    try:
        client = _Client(dashboard.url)
        wait_for(lambda: dashboard.views(), 30.0, "the tab's panels")
        [view] = dashboard.views()
        panel = view.controls
        time.sleep(0.7)  # a plot period: the fleet strip's look
        assert not view.fleet.visible and not view.picker.visible and not panel.several
        panel.enter_token(TOKEN)
        panel.request_fault(2)
        now[0] += 3.2
        panel.tick()
        assert panel.confirm_button.label == "CONFIRM CUT MOTOR 2 (10 s)"  # as always
        panel.cancel_pending()

        roster.list = (*roster.list, _Served(two, False))  # an operator accepted bravo
        wait_for(lambda: view.picker.visible, 30.0, "the selector")
        assert view.fleet.visible and panel.several
        assert view.picker.options == ("vehicle 1 (alpha)", "vehicle 2 (bravo)")
        panel.request_fault(2)
        now[0] += 3.2
        panel.tick()
        assert panel.confirm_button.label == "CONFIRM CUT MOTOR 2 ON VEHICLE 1 (ALPHA) (10 s)"
        [feed_two] = [f for f in dashboard.feeds() if f.session is two]
        dashboard.watch(view, feed_two)
        assert panel.session is two and view.alarms.session is two
        panel.confirm_pending()
        assert one.of("inject_fault") == two.of("inject_fault") == []
        assert "offered for vehicle 1 (alpha), but this tab now looks at vehicle 2 (bravo)" \
            in panel.result.content
        [(_, who, action, message)] = one.of("note_operator")
        assert action == "fault" and "nothing was sent" in message and two.of(
            "note_operator") == []
        panel.set_excitation(True)  # now vehicle 2's
        assert two.of("set_excitation") == [("set_excitation", True, panel.who)]
        assert one.of("set_excitation") == []
    finally:
        if client is not None:
            client.close()
        dashboard.stop()
