"""Several vehicles in the dashboard, in a real browser (Debian's headless Chromium through
playwright, as tests/test_dashboard_browser.py launches it) against a real station and
its roster (gcs.server.roster) serving two fake vehicles that speak plain pymavlink on one
loopback UDP port (tests/test_rest_vehicles.py's), a third waiting to be accepted.

One page: the fleet strip shows both served vehicles and the waiting one; the tab turns
to vehicle 2 and its strip and operator panel are vehicle 2's; a fault offered for
vehicle 1, confirmed after the tab turned to vehicle 2, is refused (on vehicle 1's
operator log, nothing sent), and so is the test card, which flies vehicle 1; an action
then goes to vehicle 2 only. Every wait is
bounded."""

from __future__ import annotations

import re
import time

import pytest
from test_dashboard_browser import _page, browser  # noqa: F401 (the fixture)
from test_rest_vehicles import TOKEN, Api, Fake, free_port, wait_for

from gcs.contract.dialect import mavlink
from gcs.server.station import Station
from gcs.settings import Settings
from gcs.ui.dashboard import Dashboard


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
                              cards=station.cards, confirm_arm_s=0.5, confirm_window_s=30.0).start()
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
    expect(page.locator(".gcs-fleet-scene")).to_contain_text(
        "The 3D view shows vehicle 1 (alpha), the primary vehicle")
    page.get_by_role("button", name="Start default card").click()  # the card flies vehicle 1
    expect(page.get_by_text("the test card flies vehicle 1 (alpha) and this tab looks at "
                            "vehicle 2 (bravo)").first).to_be_visible()
    assert station.cards.status().get("run") is None

    # The confirm offered for vehicle 1 is refused: said here and on vehicle 1's log.
    live.click()
    expect(page.get_by_text("offered for vehicle 1 (alpha), but this tab now looks at "
                            "vehicle 2 (bravo); nothing was sent").first).to_be_visible()
    wait_for(lambda: _log(api, 1, "fault"), 5.0, "the refusal on vehicle 1's log")
    [refused] = _log(api, 1, "fault")
    assert not refused["ok"] and refused["vehicle"]["sysid"] == 1
    assert _log(api, 2, "fault") == []

    # An action now goes to vehicle 2 only (the fakes do not answer: it fails there).
    page.get_by_role("checkbox", name=re.compile("^Excitation")).click()
    wait_for(lambda: _log(api, 2, "excitation"), 10.0, "the excitation on vehicle 2's log")
    time.sleep(0.3)
    assert "PARAM_SET" in fakes[2].kinds()
    assert "PARAM_SET" not in fakes[1].kinds() and "PARAM_SET" not in fakes[3].kinds()
    assert _log(api, 1, "excitation") == []
    [asked] = _log(api, 2, "excitation")
    assert asked["who"].startswith("dashboard:") and asked["vehicle"]["sysid"] == 2
