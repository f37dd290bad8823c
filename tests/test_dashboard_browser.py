"""The dashboard in a real browser: Debian's headless Chromium through playwright,
launched as docs/testing.md says (WebGL on SwiftShader), against a dashboard over a
fake session (tests/dashboard_fakes.py).

Five pages, kept few because software WebGL on two shared cores is slow: a laptop
(1280 x 720) watching the station's states (waiting, live, degraded, link lost,
stopped; the plots of a tab opened before telemetry; wrong tokens and the lockout;
viser's share and settings menus gone; the token field masked), a laptop operating
(unlock, hold-to-confirm, acknowledge, export and the archive's contents), a tablet
(820 x 1180) for the layout, and issue 20's new operator at 1400 x 900 and 820 x 1180
(one page each: verdict words and colours, alarms and recoveries, what stays in reach).
"""

from __future__ import annotations

import io
import time
import zipfile
from pathlib import Path

import pytest
from dashboard_fakes import FakeSession, Feeder, link, make_snapshot, write_session_folder

from gcs.ui.dashboard import Dashboard

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)

TOKEN = "correct horse battery staple"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
# Upper bounds, not expectations: a page answers in well under a second alone, but
# beside the other worker's tests (make test TEST_WORKERS=2) software WebGL took over 20 s.
WAIT_MS = 60_000
WAIT_S = WAIT_MS / 1000
CHARTS = """() => Object.values((window.__viserTestpoints || {}).uplots || {}).map(e => {
  const c = e.chart, r = c.root.getBoundingClientRect();
  return {x: [c.scales.x.min, c.scales.x.max], y: [c.scales.y.min, c.scales.y.max],
          top: r.top, bottom: r.bottom, left: r.left, right: r.right}; })"""


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium "
                    "(apt-get install -y chromium)")
    from playwright.sync_api import expect, sync_playwright

    expect.set_options(timeout=WAIT_MS)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                              timeout=30_000)
        yield b
        b.close()


TICKS = """() => Object.values(window.__viserTestpoints.uplots).map(e => {
  const a = e.chart.axes[1], ctx = document.createElement('canvas').getContext('2d');
  ctx.font = a.font[0];
  return a._values.map(v => [v, ctx.measureText(v).width,
                             a._size - a.ticks.size - a.gap - a.labelSize]); })"""


def _page(browser, dashboard, width, height):
    context = browser.new_context(viewport={"width": width, "height": height},
                                  accept_downloads=True)
    context.set_default_timeout(WAIT_MS)
    page = context.new_page()
    page.goto(dashboard.url)
    page.wait_for_selector(".gcs-strip")  # viser's page (0.8 MB of script) started
    return page


def _wait(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    value = None
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what} (last: {value!r})")


def _charts_settled(page):
    charts = page.evaluate(CHARTS)
    ok = len(charts) == 3 and all(c["x"] == [-60, 0] and all(
        isinstance(v, int | float) and v == v for v in c["y"]) and c["y"][0] < c["y"][1]
        for c in charts)
    return charts if ok else None


def test_laptop_shows_every_state_of_the_station(browser):
    from playwright.sync_api import expect

    session = FakeSession()
    feeder = Feeder(session)
    feeder.frozen_t = 0.0
    feeder.options = {"link_health": link(heartbeat_age_s=None, message_age_s=None,
                                          received=0)}
    session.history_fn = lambda seconds: {"t": []}  # a tab opened before any telemetry
    session.snap = make_snapshot(t=0.0, **feeder.options)
    dashboard = Dashboard(session, TOKEN, port=0).start()
    feeder.start()
    try:
        page = _page(browser, dashboard, 1280, 720)
        expect(page.locator(".gcs-banner").first).to_contain_text("WAITING FOR THE VEHICLE")
        # viser's share button and its configuration & diagnostics menu are gone; the
        # token field draws dots.
        assert page.locator("svg.tabler-icon-share, svg.tabler-icon-share-2").count() == 0
        for display in page.evaluate("""() => [...document.querySelectorAll(
                'svg.tabler-icon-adjustments')].map(s => getComputedStyle(s.closest('button'))
                .display)"""):
            assert display == "none"
        masked = page.evaluate("""() => [...document.querySelectorAll('input')].filter(i =>
            getComputedStyle(i).webkitTextSecurity === 'disc').length""")
        assert masked == 1

        # Telemetry arrives: the plots of this old tab must follow it.
        feeder.frozen_t, feeder.options = None, {}
        session.history_fn = feeder.history
        strip = page.locator(".gcs-strip").first
        expect(strip).to_contain_text("UP 100 Hz")
        expect(strip).to_contain_text("ARMED · STABILIZE")
        charts = _wait(lambda: _charts_settled(page), WAIT_S, "three plots over the window")
        assert all(c["bottom"] <= 720 and c["top"] >= 0 for c in charts)  # no scrolling
        # Every y tick label fits its axis, the minus sign included (it used to be cut).
        labels = page.evaluate(TICKS)
        assert any(text.startswith("-") for chart in labels for text, _w, _room in chart)
        assert all(width <= room for chart in labels for _t, width, room in chart), labels
        assert all(c["right"] <= 520 for c in charts)  # their own column, left of the 3D view

        feeder.options = {"link_health": link(imu_hz=64.0,
                                              problems=("IMU at 64 Hz (nominal 100)",))}
        expect(strip).to_contain_text("DEGRADED 64 Hz")
        expect(page.locator(".gcs-banner").first).to_contain_text("LINK DEGRADED")

        feeder.frozen_t = feeder.t()
        feeder.options = {"link_health": link(connected=False, heartbeat_age_s=4.2,
                                               message_age_s=4.2),
                          "stale": True, "sample_age_s": 4.2}
        expect(page.locator(".gcs-banner").first).to_contain_text("LINK LOST 4.2 s")
        grey = page.evaluate("""() => getComputedStyle(document.querySelector(
            '.uplot-container')).opacity""")
        assert float(grey) < 0.6  # the estimates greyed
        _wait(lambda: dashboard.views()[0].scene.frozen_text == "LINK LOST 4.2 s", 5.0,
              "the 3D mark")

        # Wrong tokens: said so, counted, then a lockout with its time.
        field = page.locator("xpath=//label[normalize-space()='Operator token']"
                             "/ancestor::div[.//input][1]//input")
        unlock = page.get_by_role("button", name="Unlock")
        for k in range(1, 6):
            field.fill("not the token")
            unlock.click()
            words = f"wrong token ({k} of 5" if k < 5 else "locked out for 30 s"
            expect(page.locator(".gcs-gate-refused")).to_contain_text(words)
        expect(field).to_have_value("")
        field.fill(TOKEN)
        unlock.click()
        expect(page.locator(".gcs-gate-refused")).to_contain_text("try again in")

        feeder.stop()
        dashboard.stop()  # a stopped station leaves no page saying "link up"
        expect(page.locator(".gcs-strip").first).to_contain_text("STATION STOPPED")
        assert "link up" not in page.locator(".gcs-strip").first.inner_text().lower()
    finally:
        feeder.stop()
        dashboard.stop()


def test_laptop_operator_confirms_acknowledges_and_exports(browser, tmp_path):
    from playwright.sync_api import expect

    session = FakeSession(write_session_folder(tmp_path / "session"))
    dashboard = Dashboard(session, TOKEN, port=0).start()
    feeder = Feeder(session).start()
    try:
        page = _page(browser, dashboard, 1280, 720)
        page.locator("xpath=//label[normalize-space()='Operator token']"
                     "/ancestor::div[.//input][1]//input").fill(TOKEN)
        page.get_by_role("button", name="Unlock").click()
        expect(page.get_by_text("UNLOCKED").first).to_be_visible()

        # Hold-to-confirm: the first press shows a countdown and a disabled Confirm.
        page.get_by_role("button", name="Inject fault…").click()
        waiting = page.get_by_role("button", name="Confirm cut motor 1: wait")
        expect(waiting).to_be_disabled()
        assert session.of("inject_fault") == []
        live = page.get_by_role("button", name="CONFIRM CUT MOTOR 1")
        expect(live).to_be_enabled()
        live.click()
        _wait(lambda: session.of("inject_fault"), 10.0, "the confirmed fault")
        assert session.of("inject_fault")[0][1:] == (1, session.of("inject_fault")[0][2], True)

        # Acknowledge the alarm: its row says who.
        expect(page.locator(".gcs-alarm-active").first).to_be_visible()
        page.get_by_role("button", name="Acknowledge", exact=True).click()
        expect(page.locator(".gcs-alarm-acknowledged").first).to_contain_text(
            "acknowledged by dashboard:")
        assert [c[1] for c in session.of("acknowledge_event")] == [1]

        # Export: the browser downloads the archive; it holds the report and the files.
        with page.expect_download(timeout=60_000) as download:
            page.get_by_role("button", name="Download session archive (.zip)").click()
        path = tmp_path / download.value.suggested_filename
        download.value.save_as(path)
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            report = archive.read("report.html").decode()
            figure = archive.read("roll.png")
        assert {"estimates.csv", "events.jsonl", "params_before.json", "params_after.json",
                "settings.json", "report.html", "report.md", "estimates.png", "roll.png",
                "pitch.png", "yaw.png"} <= names
        for words in ("Flight-test session report", "Operator log", "Settings used",
                      "roll: motor 2 effectiveness -29 %", "NDI_BR", "data:image/png;base64"):
            assert words in report, words
        assert figure.startswith(b"\x89PNG") and len(io.BytesIO(figure).getvalue()) > 10_000
    finally:
        feeder.stop()
        dashboard.stop()


def test_tablet_keeps_the_3d_view_clear_and_the_plots_under_the_controls(browser):
    session = FakeSession()
    dashboard = Dashboard(session, TOKEN, port=0).start()
    feeder = Feeder(session).start()
    try:
        page = _page(browser, dashboard, 820, 1180)
        assert [v.layout.name for v in dashboard.views()] == ["stacked"]
        charts = _wait(lambda: _charts_settled(page), WAIT_S, "three plots over the window")
        canvas = page.evaluate("""() => { const r = document.querySelector('canvas')
            .getBoundingClientRect(); return [r.left, r.right, r.top, r.bottom]; }""")
        left, right = canvas[0], canvas[1]
        assert right - left >= 360  # the 3D view keeps a usable width, not covered
        assert all(c["left"] >= right - 5 for c in charts)  # the plots beside it, not over it
        strip = page.evaluate("""() => { const r = document.querySelector('.gcs-strip')
            .getBoundingClientRect(); return [r.left, r.top]; }""")  # replaced 12 times a second
        assert strip[0] >= right - 5 and all(c["top"] > strip[1] for c in charts)
    finally:
        feeder.stop()
        dashboard.stop()


OK_RGB, AMBER_RGB, BLUE_RGB = "rgb(43, 138, 62)", "rgb(230, 119, 0)", "rgb(28, 126, 214)"
SCROLL_PANEL = """(to) => { for (const v of document.querySelectorAll(
    '.mantine-ScrollArea-viewport')) v.scrollTop = to; }"""
IN_VIEW = """(sel) => [...document.querySelectorAll(sel)].map(e => {
  const r = e.getBoundingClientRect(), x = (r.left + r.right) / 2, y = (r.top + r.bottom) / 2;
  const hit = document.elementFromPoint(x, y);
  return {top: r.top, bottom: r.bottom, left: r.left, right: r.right,
          visible: !!hit && (e.contains(hit) || hit.contains(e))}; })"""
UNUSABLE_DRAWN = """(label) => Object.values(window.__viserTestpoints.uplots).map(e => {
  const i = e.chart.series.findIndex(s => s.label === label);
  return i < 0 ? 0 : e.chart.data[i].filter(v => v !== null && Number.isFinite(v)).length;
}).reduce((a, b) => a + b, 0)"""


@pytest.mark.parametrize("size", [(1400, 900), (820, 1180)], ids=["1400x900", "820x1180"])
def test_a_new_operator_reads_one_meaning_per_colour_and_reaches_everything(browser, size):
    """Issue 20 as a new operator found it, one page per window size: one word and one
    colour per verdict, poorly determined said in the readout (2); a recovery as
    information, acknowledged alarms not new (3); the strip on screen after a scroll,
    and a pop-up for a new alarm (4); unusable estimates drawn grey with the reason on
    the plot (5); outcomes in words, TIMED OUT not REFUSED (7); Confirm on screen while
    live, the alarm table and the strip not cut, the token label focusing its field (8);
    the axes whose changes may go unnamed (10). On the code before the fix: the label
    focused nothing, an amber "ok" stood beside green ones, no plot said why it was
    empty, Confirm sat at y = 1240 of 900 and the strip scrolled off (both sizes)."""
    from playwright.sync_api import expect

    width, height = size
    session = FakeSession()
    feeder = Feeder(session)
    feeder.station_statuses = {"roll": "not_excited"}  # the demo's first 100 s
    feeder.station_sd = {"By3": 0.58}  # 2σ ±116 %: poorly determined
    dashboard = Dashboard(session, TOKEN, port=0, confirm_arm_s=0.5,
                          confirm_window_s=6.0).start()
    feeder.start()
    try:
        page = _page(browser, dashboard, width, height)
        strip = page.locator(".gcs-strip").first

        # 8: the label focuses its field (its `for` names the input).
        page.locator("label", has_text="Operator token").click()
        focused = page.evaluate("""() => { const a = document.activeElement, l = [...document
            .querySelectorAll('label')].find(l => l.textContent === 'Operator token');
            return [a.tagName, a.id === l.htmlFor]; }""")
        assert focused == ["INPUT", True]
        page.keyboard.type(TOKEN)
        page.get_by_role("button", name="Unlock").click()
        expect(page.get_by_role("button", name="Lock controls")).to_be_visible()

        # 2: one word, one colour; the poorly determined term said in its row.
        yaw = page.locator(".gcs-readout[data-axis=yaw]")
        expect(yaw).to_contain_text("poorly determined")
        expect(yaw).to_contain_text("(±116 % poor)")
        expect(yaw).to_contain_text("station poorly determined: By3 ±116 %")
        colours = page.evaluate("""() => [...document.querySelectorAll('.gcs-verdict')]
            .map(e => [e.textContent, getComputedStyle(e).color])""")
        assert {c for w, c in colours if w == "ok"} == {OK_RGB}, colours
        assert {c for w, c in colours if w == "poorly determined"} == {AMBER_RGB}, colours
        expect(page.locator(".gcs-readout[data-axis=roll]")).to_contain_text("not excited ✗")

        # 5: the unexcited roll drawn grey, with the reason on the plot.
        expect(page.locator(".gcs-plot-reason").first).to_contain_text(
            "roll: station not excited")
        _wait(lambda: page.evaluate(UNUSABLE_DRAWN, "Br station not usable") > 10, WAIT_S,
              "the unusable roll estimate drawn")
        # 10: the alarm list says which changes may go unnamed.
        expect(page.locator(".gcs-alarm-watch", has_text="yaw:")).to_contain_text(
            "yaw: motor terms poorly determined (By3 ±116 %")
        expect(page.locator(".gcs-alarm-watch", has_text="roll:")).to_contain_text(
            "not judged until the estimates are usable")

        # 3 and 4: acknowledged is not new; a new alarm pops up; a recovery is news.
        expect(strip).to_contain_text("1 ACTIVE · 1 NEW")
        page.get_by_role("button", name="Acknowledge", exact=True).click()
        expect(strip).to_contain_text("1 ACKNOWLEDGED")
        session.events.report("station", "cut3", "pitch", 41.0, 3, -0.31)
        expect(page.get_by_text("pitch: motor 3 effectiveness -31 % (station, #2)")
               ).to_be_visible()
        expect(strip).to_contain_text("2 ACTIVE · 1 NEW")
        assert page.evaluate("""() => [...document.querySelectorAll('tr.gcs-alarm')]
            .map(r => r.dataset.id)""") == ["2", "1"]  # newest first; #1 kept its place
        session.events.report("onboard", "back2", "roll", 45.0, 2, 0.40)  # clears #1
        expect(page.locator(".gcs-alarm-recovered")).to_contain_text("recovered")
        expect(page.get_by_text("roll: motor 2 recovered (+40 %) (onboard, #3)")).to_be_visible()
        expect(strip).to_contain_text("1 ACTIVE · 1 NEW")  # the recovery is not an alarm
        page.get_by_role("button", name="Acknowledge all active").click()
        expect(strip).to_contain_text("1 ACKNOWLEDGED")
        recovered = page.locator(".gcs-alarm-recovered").first
        # (retried: the alarm list may be drawn again between locating and reading it)
        expect(recovered).to_have_css("color", BLUE_RGB)
        # 8: the alarm table and the strip's tiles fit their panel.
        fits = page.evaluate("""() => { const t = document.querySelector('.gcs-alarms');
            const s = document.querySelector('.gcs-strip').getBoundingClientRect();
            return [t.scrollWidth <= t.clientWidth + 1, [...document.querySelectorAll(
              '.gcs-strip .gcs-chip')].every(c => { const r = c.getBoundingClientRect();
              return r.left >= s.left - 1 && r.right <= s.right + 1; })]; }""")
        assert fits == [True, True]

        # 8: the push plan's Confirm is on screen while live, without a scroll.
        page.evaluate(SCROLL_PANEL, 0)
        page.get_by_role("button", name="Review push…").click()
        live = page.get_by_role("button", name="CONFIRM PUSH PLAN PLAN1")
        expect(live).to_be_enabled()
        box = live.bounding_box()
        assert box is not None and 0 <= box["y"] and box["y"] + box["height"] <= height, box
        # 4: scrolled to the bottom of the panel, the strip is still on screen.
        page.evaluate(SCROLL_PANEL, 10_000)
        time.sleep(0.5)
        chips = page.evaluate(IN_VIEW, ".gcs-strip .gcs-chip")
        assert chips and all(c["visible"] and 0 <= c["top"] and c["bottom"] <= height
                             for c in chips), chips
        # 7: a plan nobody confirmed timed out (not "refused"), and the next one's
        # Confirm does not sit over that old word.
        outcome = page.locator("p", has_text="push plan plan1: not confirmed within 6 s")
        expect(outcome).to_contain_text("TIMED OUT")
        expect(outcome).to_contain_text("nothing was sent")
        expect(page.locator("p", has_text="REFUSED")).to_have_count(0)
        assert session.of("note_operator")[-1][2] == "push"  # on the operator log
        page.evaluate(SCROLL_PANEL, 0)
        page.get_by_role("button", name="Review push…").click()
        expect(live).to_be_enabled()
        expect(outcome).to_have_count(0)  # not under the next plan's live Confirm
        # 7: what a fault did, in words (its request replaces the plan's).
        page.get_by_role("button", name="Inject fault…").click()
        fault = page.get_by_role("button", name="CONFIRM CUT MOTOR 1")
        expect(fault).to_be_enabled()
        fault.click()
        expect(page.get_by_text("motor 1 cut to 70 % of its effectiveness; the vehicle "
                                "confirmed").first).to_be_visible()
    finally:
        feeder.stop()
        dashboard.stop()
