"""Screenshots of the dashboard and the session report, for the README.

The simulated vehicle flies in real time (excitation on, onboard estimation) behind its
MAVLink endpoint; the whole station runs in this process with a recording; Debian's
headless Chromium (software WebGL, as docs/testing.md says) takes the pictures:

- ``dashboard-normal.png``: the estimates converged, 1280 x 720;
- ``dashboard-fault.png``: motor 2 cut by 30 %: the alarm, the red rotor, the change
  in the plots and the readouts;
- ``dashboard-push-review.png``: the push plan under review, its countdown running;
- ``dashboard-link-lost.png``: the vehicle silent: the banner, greyed estimates and
  the marked 3D view;
- ``dashboard-tablet.png``: the same station on a tablet, 820 x 1180;
- ``dashboard-card.png``: ``gcs demo``'s test card at its push, waiting for the operator;
- ``report.png``: the top of the exported session's HTML report;
- ``campaign.png``: the sessions page (``gcs campaign``) of 24 linear-model flights of six
  vehicles, one with motor 2 cut on its last flight: the flag, a term's trend, the
  table, 1400 x 900 (``--campaign-only`` makes this one alone).

The pictures are quantized to 256 colours to keep them small.

    python docs/screenshots.py [--out docs]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from stamped import StampedEndpoint, free_port  # noqa: E402

from gcs.card.card import DEMO_CARD, load_card  # noqa: E402
from gcs.card.service import CardService  # noqa: E402
from gcs.server.session import StationSession  # noqa: E402
from gcs.sim.endpoint import run  # noqa: E402
from gcs.sim.vehicle import SimulatedVehicle  # noqa: E402
from gcs.telemetry.link import Link  # noqa: E402
from gcs.ui.dashboard import Dashboard  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
TOKEN = "screenshot-operator-token-0123"


def _small(path: Path) -> None:
    from PIL import Image

    with Image.open(path) as im:
        im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(
            path, optimize=True)


def _shot(page, path: Path, top: bool = True, **kwargs) -> None:
    _close_notices(page)
    if top:  # the control panel scrolled back to its status strip
        page.evaluate("() => document.querySelector('.gcs-strip').scrollIntoView()")
        page.wait_for_timeout(300)
    page.screenshot(path=str(path), **kwargs)
    _small(path)
    print(f"  {path} ({path.stat().st_size // 1024} kB)")


def _close_notices(page) -> None:
    # viser's "software WebGL" notice covers the 3D view in a picture; close it.
    for button in page.locator(".mantine-Notification-closeButton").all():
        try:
            button.click(timeout=2_000)
        except Exception:
            pass


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    parser.add_argument("--settle", type=float, default=30.0,
                        help="seconds of excited flight before the first picture")
    parser.add_argument("--campaign-only", action="store_true",
                        help="the sessions page's picture alone")
    args = parser.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    if args.campaign_only:
        campaign_picture(out)
        return 0

    record = Path(tempfile.mkdtemp(prefix="gcs-screenshots-")) / "20261215-093000"
    port = free_port()
    vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1, "SYS_FAILURE_EN": 1})
    vehicle.firmware.start_estimation()
    endpoint = StampedEndpoint(vehicle, f"udpout:127.0.0.1:{port}")
    link = Link(f"udpin:127.0.0.1:{port}").start()
    session = StationSession(link, record_dir=record).start()
    # gcs demo's card, for a vehicle that allows fault injection as this one does
    cards = CardService(session, default_card=load_card(
        model_terms=tuple(session.model.parameter_names), shipped=DEMO_CARD))
    dashboard = Dashboard(session, TOKEN, port=0, cards=cards).start()
    silent = threading.Event()
    flying = threading.Thread(target=run, args=(vehicle, endpoint, 3600.0, silent.is_set),
                              daemon=True)
    flying.start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=CHROMIUM_ARGS, timeout=60_000)
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            page.set_default_timeout(30_000)
            page.goto(dashboard.url)
            page.wait_for_selector(".gcs-strip")
            page.wait_for_timeout(1_000 * args.settle)
            _close_notices(page)
            page.locator("xpath=//label[normalize-space()='Operator token']"
                         "/ancestor::div[.//input][1]//input").fill(TOKEN)
            page.get_by_role("button", name="Unlock").click()
            page.get_by_text("UNLOCKED").first.wait_for()
            page.wait_for_timeout(2_000)
            _shot(page, out / "dashboard-normal.png")

            tablet = browser.new_page(viewport={"width": 820, "height": 1180})
            tablet.goto(dashboard.url)
            tablet.wait_for_selector(".gcs-strip")
            tablet.wait_for_timeout(8_000)
            _close_notices(tablet)
            _shot(tablet, out / "dashboard-tablet.png")
            tablet.close()

            page.get_by_role("button", name="Start default card").click()
            card = page.locator(".gcs-card").first
            card.locator(".gcs-card-pending").wait_for(timeout=120_000)
            page.wait_for_timeout(1_000)
            page.evaluate("() => document.querySelector('.gcs-card').scrollIntoView()")
            page.wait_for_timeout(300)
            _shot(page, out / "dashboard-card.png", top=False)
            page.get_by_role("button", name="Abort card").click()
            page.wait_for_timeout(2_000)

            result = session.inject_fault(2, "dashboard:screenshots", confirm=True)
            print(f"  fault: {result.message}")
            page.wait_for_timeout(8_000)
            _shot(page, out / "dashboard-fault.png")
            session.clear_fault("dashboard:screenshots")
            page.wait_for_timeout(5_000)

            page.get_by_role("button", name="Review push…").click()
            confirm = page.get_by_role("button", name="Confirm push plan").first
            confirm.wait_for()
            page.wait_for_timeout(1_000)
            confirm.scroll_into_view_if_needed()
            _shot(page, out / "dashboard-push-review.png", top=False)
            page.get_by_role("button", name="Cancel").click()

            silent.set()  # the vehicle goes silent: the link is lost after 3 s
            page.wait_for_timeout(5_500)
            _shot(page, out / "dashboard-link-lost.png")

            archive = session.export(record.parent / "session.zip")
            with zipfile.ZipFile(archive) as z:
                z.extractall(record.parent / "archive")
            report = browser.new_page(viewport={"width": 1000, "height": 1500})
            report.goto((record.parent / "archive" / "report.html").as_uri())
            report.wait_for_timeout(1_000)
            _shot(report, out / "report.png", top=False)
            browser.close()
    finally:
        silent.set()
        flying.join(timeout=10)
        dashboard.stop()
        cards.close()
        session.stop()
        link.stop()
        endpoint.close()
    campaign_picture(out)
    return 0


def campaign_picture(out: Path) -> None:
    """``campaign.png``: the sessions page over a small fleet's flights."""
    from playwright.sync_api import sync_playwright

    from gcs.campaign.engine import Campaign
    from gcs.campaign.web import campaign_app
    from gcs.server.app import bound_address, serve, stop
    from gcs.sim.logbook import fly_linear_csv

    root = Path(tempfile.mkdtemp(prefix="gcs-screenshots-campaign-")) / "week-22"
    for v in range(6):
        for k in range(4):
            path = root / f"quad-{chr(ord('a') + v)}" / f"2026-05-{26 + k:02d}-flight{k}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            fly_linear_csv(path, seed=10 * v + k, duration_s=40.0,
                           degraded_motor=2 if (v, k) == (2, 3) else None)
    campaign = Campaign(root)
    server = serve(campaign_app(campaign, TOKEN, title="Flight-test campaign: week 22"),
                   "127.0.0.1", 0)
    host, port = bound_address(server[0])
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and campaign.progress()["by_state"]["done"] < 24:
            time.sleep(0.5)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=CHROMIUM_ARGS, timeout=60_000)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"http://{host}:{port}/")
            page.wait_for_selector("#flights tbody tr")
            page.get_by_role("button", name="Draw trend").click()
            page.wait_for_selector("#trend svg")
            page.wait_for_timeout(500)
            path = out / "campaign.png"
            page.screenshot(path=str(path))
            _small(path)
            print(f"  {path} ({path.stat().st_size // 1024} kB)")
            browser.close()
    finally:
        stop(*server)
        campaign.close()


if __name__ == "__main__":
    sys.exit(main())
