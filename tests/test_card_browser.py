"""The test card panel in a real browser (Debian's headless Chromium, as
tests/test_dashboard_browser.py launches it), over the real station: the simulated
vehicle flying on loopback UDP, the station's session and card service, the
dashboard. The vehicle is set up as ``gcs demo`` sets it up (fault injection allowed).
One page: locked until the token; the default card's pre-flight, which wants fault
injection refused, says at once which check fails and what would make it pass (issue
20: it waited 30 s and failed without saying); a short card with the demo card's
pre-flight, started from the panel, advances step by step with its forecast, waits at
the push for the hold-to-confirm, and passes; a second card is skipped past its
pre-flight and then aborted (the excitation it switched on goes off)."""

from __future__ import annotations

import re

import pytest
from flying import FlyingVehicle, wait_for
from test_dashboard_browser import TOKEN, _page, browser  # noqa: F401 (the fixture)

from gcs.card.card import load_card, loads_card
from gcs.card.service import CardService
from gcs.server.session import StationSession
from gcs.telemetry.link import Link
from gcs.ui.dashboard import Dashboard

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)

QUICK_CARD = """
name = "Quick card"
[[step]]
kind = "preflight"
failure_injection = true  # as the demo card's: the demo's vehicle allows fault injection
[[step]]
kind = "excitation"
[[step]]
kind = "converge"
target = 0.5
hold_s = 0.5
[[step]]
kind = "push"
[[step]]
kind = "excitation_off"
"""
SLOW_CARD = """
name = "Slow card"
[[step]]
kind = "preflight"
signing = "on"
timeout_s = 60
[[step]]
kind = "excitation"
[[step]]
kind = "converge"
target = 0.2
min_data_s = 100
timeout_s = 120
"""


def test_card_panel_advances_confirms_and_aborts(browser):  # noqa: F811
    from playwright.sync_api import expect

    params = {"EXC_ENABLE": 0, "SYS_FAILURE_EN": 1}  # as gcs demo flies it
    with FlyingVehicle(speed=1.0, seed=4, max_wall_s=150, params=params) as fv:
        link = Link(fv.station_connection).start()
        session = StationSession(link).start()
        card = loads_card(QUICK_CARD, "quick", tuple(session.model.parameter_names))
        cards = CardService(session, default_card=card)
        dashboard = Dashboard(session, TOKEN, port=0, cards=cards, confirm_arm_s=1.0,
                              confirm_window_s=30.0).start()
        try:
            page = _page(browser, dashboard, 1280, 900)
            panel = page.locator(".gcs-card").first
            expect(panel).to_contain_text("No card running. Default card: Quick card")
            start = page.get_by_role("button", name="Start default card")
            start.click()  # locked: refused, nothing starts
            expect(page.get_by_text(re.compile("card start: locked")).first).to_be_visible()
            assert cards.run is None

            page.locator("xpath=//label[normalize-space()='Operator token']"
                         "/ancestor::div[.//input][1]//input").fill(TOKEN)
            page.get_by_role("button", name="Unlock").click()
            expect(page.get_by_text("UNLOCKED").first).to_be_visible()

            # The default card in the demo's setup: its pre-flight names the failing
            # check and the fix at once, not after its 30 s.
            cards.default_card = load_card(model_terms=tuple(session.model.parameter_names))
            start.click()
            failing = panel.locator(".gcs-card-failing")
            expect(failing).to_contain_text("failure_gate: SYS_FAILURE_EN 1 (card: 0)",
                                            timeout=10_000)
            expect(failing).to_contain_text("To pass: set the vehicle's SYS_FAILURE_EN to 0, "
                                            "or failure_injection = true in the card")
            assert cards.run.status()["steps"][0]["state"] == "running"
            page.get_by_role("button", name="Abort card").click()
            expect(panel).to_contain_text("ABORTED")
            cards.default_card = card

            # Step advance: the card runs from the panel, its steps and forecast shown.
            start.click()
            expect(panel).to_contain_text("Card Quick card: RUNNING")
            expect(panel).to_contain_text("Step 3 of 5: Converge", timeout=60_000)
            expect(panel).to_contain_text("Time to accuracy")
            expect(panel.locator(".gcs-card-term").first).to_contain_text("Br: 2σ")
            expect(panel.locator(".gcs-card-row").nth(1)).to_contain_text("passed")

            # Confirm: the push waits for the operator, hold-to-confirm as elsewhere.
            expect(panel.locator(".gcs-card-pending")).to_contain_text(
                "Needs your confirmation: push plan", timeout=60_000)
            assert cards.run.status()["current_step"]["kind"] == "push"
            page.get_by_role("button", name="Confirm…").click()
            expect(page.get_by_role("button", name=re.compile(r"^Confirm push plan .*: wait"))
                   ).to_be_disabled()
            live = page.get_by_role("button", name=re.compile(r"^CONFIRM \(\d+ s\)"))
            expect(live).to_be_enabled(timeout=10_000)
            assert cards.run.status()["steps"][3]["state"] == "awaiting confirmation"
            live.click()
            expect(panel).to_contain_text("Card Quick card: PASSED", timeout=60_000)
            result = cards.run.result()
            assert [s["state"] for s in result["steps"]] == ["passed"] * 5
            assert all(r["match"] for r in result["steps"][3]["figures"]["readback"])
            assert any(e.who.startswith("card (dashboard:") and e.action == "push" and e.ok
                       for e in session.operator_log())

            # Skip and abort: a card whose pre-flight waits for signing (off here) is
            # skipped past it, then aborted while it converges.
            cards.default_card = loads_card(SLOW_CARD, "slow",
                                            tuple(session.model.parameter_names))
            start.click()
            expect(panel).to_contain_text("Step 1 of 3: Pre-flight checks", timeout=30_000)
            page.get_by_role("button", name="Skip step").click()
            expect(panel.locator(".gcs-card-row").nth(0)).to_contain_text("skipped")
            expect(panel).to_contain_text("Step 3 of 3: Converge", timeout=30_000)
            page.get_by_role("button", name="Abort card").click()
            expect(panel).to_contain_text("Card Slow card: ABORTED", timeout=30_000)
            states = [s["state"] for s in cards.run.result()["steps"]]
            assert states == ["skipped", "passed", "aborted"]
            wait_for(lambda: session.snapshot().vehicle.excitation is False, 10.0,
                     "the aborted card's excitation switched off")
        finally:
            dashboard.stop()
            cards.close()
            session.stop()
            link.stop()
