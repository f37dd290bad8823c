"""The campaign in the browser (issue 22), with real parts: ``gcs campaign DIR`` as its own
process (uvicorn on loopback) over 30 simulated flights (``tests/campaign_flights.py``:
CSV and tlog flights, two station sessions, a motor cut, a file that is not a log),
estimated on a real Dask cluster of two worker processes given with ``--scheduler``;
Debian's headless Chromium on the page; ``gcs serve`` with the sessions page mounted.

- every flight listed with its verdicts and what was flown, the broken file with
  ``gcs estimate``'s own error, the degraded vehicle flagged with its reason, the
  downloads the fleet's table;
- the page: listed, filtered, two flights compared, a term's trend with the degraded
  vehicle ringed, a session's report and a log's page opened, readable at 1400 x 900
  and 820 x 1180;
- uploads: not a log, too large, a path trick, a link out of the folder, a log its
  reader refuses, no or a wrong token: refused with the reason and nothing written
  outside the campaign folder; a new log stored and estimated alone; a re-visit read
  from the cache without a cluster;
- the station serves the page of its own record folder beside its REST API, uploads
  larger than the REST API's body limit included.
"""

from __future__ import annotations

import http.client
import io
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import pyarrow.csv
import pyarrow.parquet
import pytest
from campaign_flights import BROKEN, CARD, DEGRADED, SESSION_VEHICLE, make_campaign
from flying import free_udp_port
from test_dashboard_browser import browser  # noqa: F401 (the fixture: Chromium as there)

from gcs.campaign.engine import Campaign
from gcs.fleet import FleetLog, estimate_log, local_cluster
from gcs.sim.logbook import fly_linear_csv

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)

TOKEN = "campaign-operator-token-0123456789"
MAX_UPLOAD_MB = 2
PLUS_TERMS = ["Ar", "Br", "Cr", "Ap", "Bp", "Cp", "Ay", "By1", "By2", "By3", "By4"]


# -- the fixtures -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """The campaign folder (inside a folder of its own, so that what is written beside
    it shows) and what is known of each flight."""
    outside = tmp_path_factory.mktemp("campaign")
    root = outside / "fleet"
    root.mkdir()
    return root, make_campaign(root)


@pytest.fixture(scope="module")
def scheduler():
    """A real Dask cluster (two worker processes on 127.0.0.1), as ``--scheduler``."""
    with local_cluster(workers=2) as cluster:
        yield cluster.scheduler_address


def _lines(process: subprocess.Popen) -> queue.Queue:
    out: queue.Queue = queue.Queue()

    def read() -> None:
        for line in process.stdout:
            out.put(line)

    threading.Thread(target=read, daemon=True).start()
    return out


def _wait_line(lines: queue.Queue, pattern: str, timeout_s: float, process) -> re.Match:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            assert process.poll() is None, f"exited {process.returncode}: {seen}"
            continue
        seen.append(line)
        match = re.search(pattern, line)
        if match:
            return match
    raise AssertionError(f"no line matching {pattern!r} in {timeout_s} s: {seen}")


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=30) as r:
        return json.loads(r.read())


def _wait_done(url: str, total: int, timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    progress = {}
    while time.monotonic() < deadline:
        progress = _get(url + "api/progress")
        states = progress["by_state"]
        if progress["total"] >= total and states["done"] + states["failed"] == progress["total"]:
            return progress
        time.sleep(0.3)
    raise AssertionError(f"the campaign did not finish in {timeout_s} s: {progress}")


def _gcs(*argv: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "GCS_OPERATOR_TOKEN": TOKEN}
    return subprocess.Popen([sys.executable, "-m", "gcs.cli", *argv], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)


@pytest.fixture(scope="module")
def server(flights, scheduler):
    """``gcs campaign ROOT --port 0 --scheduler ...``: its URL once every flight is in."""
    root, known = flights
    process = _gcs("campaign", str(root), "--port", "0", "--scheduler", scheduler,
                   "--max-upload-mb", str(MAX_UPLOAD_MB))
    try:
        lines = _lines(process)
        url = _wait_line(lines, r"sessions page\s+(http://127\.0\.0\.1:\d+/)", 60, process)[1]
        _wait_done(url, len(known))
        yield url
    finally:
        _stop(process)


@pytest.fixture(scope="module")
def listing(server):
    doc = _get(server + "api/flights")
    return doc, {r["path"]: r for r in doc["flights"]}


# -- the listing --------------------------------------------------------------------------
def test_every_flight_is_listed_and_the_broken_one_with_gcs_estimates_error(flights, listing):
    from gcs.estimate import EstimateOptions
    from gcs.estimate import run as estimate

    root, known = flights
    doc, rows = listing
    assert set(rows) == set(known) and len(rows) == 30
    for path, row in rows.items():
        assert row["vehicle"] == known[path]["vehicle"]
        assert row["kind"] == known[path]["kind"]
        if known[path].get("broken"):
            continue
        assert row["state"] == "done", row
        assert set(row["axes"]) == {"roll", "pitch", "yaw"}
        assert all(a["verdict"] and a["color"].startswith("#") for a in row["axes"].values())
        assert set(row["terms"]) == set(PLUS_TERMS)
    broken = rows[BROKEN]
    err = io.StringIO()
    assert estimate(EstimateOptions(log_path=str(root / BROKEN)), io.StringIO(), err) == 2
    said = err.getvalue().strip().removeprefix("gcs estimate: error: ")
    assert broken["state"] == "failed" and said in broken["error"], (said, broken["error"])
    assert doc["progress"]["by_state"] == {"waiting": 0, "being written": 0, "estimating": 0,
                                           "done": 29, "failed": 1}


def test_what_was_flown_is_said_as_far_as_each_log_records_it(listing):
    _, rows = listing
    pushed, quiet = (rows[f"{SESSION_VEHICLE}/{d}-101500"] for d in ("20260604", "20260605"))
    assert pushed["card"] == f"{CARD}: PASSED" and pushed["card_state"] == "passed"
    assert pushed["faults"] == "motor 3 cut at 4 s; detected loss: roll motor 3 -30 %"
    assert pushed["pushes"] == "1 push (dashboard:1)"
    assert pushed["flown"]["Br"] == [pytest.approx(-0.095), pytest.approx(-0.091)]
    assert pushed["marks"] == {"push": True, "fault": True}
    assert pushed["excitation"] == "found: roll, pitch, yaw (operator: on at 1 s)"
    assert (quiet["faults"], quiet["pushes"]) == ("none", "none")
    csv_row = rows["v01/2026-05-28-flight0.csv"]
    assert (csv_row["card"], csv_row["faults"], csv_row["pushes"]) == ("not recorded",) * 3
    assert csv_row["excitation"] == "identified: roll, pitch, yaw"
    assert "held out" in csv_row["fit"] and csv_row["actuator"].endswith("(default)")
    assert rows["v06/sim-0.tlog"]["pushes"] == "none seen in the log"


def test_the_degraded_vehicle_is_flagged_with_its_reason(listing, server):
    doc, rows = listing
    vehicle, motor = DEGRADED
    assert {f["vehicle"] for f in doc["flags"]} == {vehicle}
    assert {f["parameter"] for f in doc["flags"]} == {"Br", "By2"}  # motor 2: roll and yaw
    assert all(f["motor"] == motor for f in doc["flags"])
    flagged = [r for r in rows.values() if r["flags"]]
    assert [r["path"] for r in flagged] == ["v04/2026-06-01-flight4.csv"]
    assert any("below its own history median" in x for x in flagged[0]["flags"])
    trend = _get(server + "api/trend?term=Br")
    assert [f["id"] for f in trend["flags"]] == [flagged[0]["id"]]
    assert f"class='flag' data-vehicle='{vehicle}' data-id='{flagged[0]['id']}'" in trend["svg"]
    assert trend["points"] == 29  # every flight that estimated Br


def test_compare_draws_every_term_of_the_chosen_flights(listing, server):
    _, rows = listing
    a, b = rows["v01/2026-05-28-flight0.csv"], rows["v04/2026-06-01-flight4.csv"]
    doc = _get(server + f"api/compare?ids={a['id']},{b['id']}")
    assert [t["term"] for t in doc["terms"]] == PLUS_TERMS
    assert [f["id"] for f in doc["flights"]] == [a["id"], b["id"]]
    br = next(t["svg"] for t in doc["terms"] if t["term"] == "Br")
    drawn = dict(re.findall(r"data-id='(\w+)' data-vehicle='\w+' data-value='([^']+)'", br))
    assert float(drawn[a["id"]]) == pytest.approx(a["terms"]["Br"][0], rel=1e-5)
    assert float(drawn[b["id"]]) == pytest.approx(b["terms"]["Br"][0], rel=1e-5)


def test_the_downloads_are_the_fleets_table(flights, listing, server):
    root, known = flights
    with urllib.request.urlopen(server + "api/table.parquet", timeout=30) as r:
        table = pyarrow.parquet.read_table(io.BytesIO(r.read())).to_pylist()
    with urllib.request.urlopen(server + "api/table.csv", timeout=30) as r:
        text = r.read()
    assert pyarrow.csv.read_csv(io.BytesIO(text)).num_rows == len(table)
    assert len(table) == 3 * 29 + 1 and {r["log"] for r in table} == {
        str(root / p / "telemetry.tlog") if known[p]["kind"] == "session" else str(root / p)
        for p in known}
    path = str(root / "v03/2026-05-29-flight1.csv")
    mine = [r for r in table if r["log"] == path]
    expected = estimate_log(FleetLog(path, "v03", mine[0]["start_utc"], "name"), {"threads": 1})
    for got, want in zip(mine, expected, strict=True):
        for key, value in want.items():
            if isinstance(value, float):
                assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-15), key
            elif value is not None:
                assert got[key] == value, key
    _, rows = listing
    some = ",".join(rows[p]["id"] for p in ("v01/2026-05-28-flight0.csv", BROKEN))
    with urllib.request.urlopen(server + f"api/table.csv?ids={some}", timeout=30) as r:
        assert pyarrow.csv.read_csv(io.BytesIO(r.read())).num_rows == 3 + 1


# -- the page in a real browser -------------------------------------------------------------
def _no_overflow(page) -> bool:
    return page.evaluate("""() => { const w = document.querySelector('.table-wrap');
        return w.scrollWidth <= w.clientWidth + 1
            && document.documentElement.scrollWidth <= window.innerWidth + 1; }""")


def test_the_page_lists_filters_compares_trends_and_opens_reports(browser, listing,  # noqa: F811
                                                                   server):
    from playwright.sync_api import expect

    _, rows = listing
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    asked: list[str] = []  # every request the page makes: this server only (offline)
    context.on("request", lambda request: asked.append(request.url))
    try:
        page = context.new_page()
        page.goto(server)
        body = page.locator("#flights tbody tr")
        expect(body).to_have_count(30)
        expect(page.locator("#progress .text")).to_contain_text("30 of 30 estimated · 1 failed")
        broken = page.locator(f"tr[data-id='{rows[BROKEN]['id']}']")
        expect(broken.locator("td.error")).to_contain_text("no MAVLink messages")
        expect(broken).to_contain_text("could not be read")
        expect(page.locator(".flag[data-vehicle='v04']")).to_contain_text("motor 2 (Br")
        assert _no_overflow(page), "the table is wider than the page at 1400 x 900"

        page.fill("#filter", "v04")
        expect(body).to_have_count(5)
        expect(page.locator("#count")).to_have_text("5 of 30 flights")
        expect(page.locator("tr.flagged")).to_have_count(1)
        page.fill("#filter", "")
        page.select_option("#verdict-filter", "failed")
        expect(body).to_have_count(1)
        page.select_option("#verdict-filter", "")
        page.fill("#filter", "Quick card PASSED")
        expect(body).to_have_count(2)
        page.fill("#filter", "")

        for path in ("v01/2026-05-28-flight0.csv", "v04/2026-06-01-flight4.csv"):
            page.locator(f"tr[data-id='{rows[path]['id']}'] td.pick input").check()
        page.get_by_role("button", name="Compare 2 selected").click()
        expect(page.locator("#compare svg.compare")).to_have_count(len(PLUS_TERMS))
        expect(page.locator("#compare table.key tr")).to_have_count(3)

        page.select_option("#trend-term", "Br")
        page.get_by_role("button", name="Draw trend").click()
        trend = page.locator("#trend svg.trend")
        expect(trend.locator("g.flag[data-vehicle='v04']")).to_have_count(1)
        expect(trend.locator("circle.point")).to_have_count(29)
        expect(page.locator("#trend .reasons")).to_contain_text("v04: motor 2 (Br =")

        session = rows[f"{SESSION_VEHICLE}/20260604-101500"]
        with context.expect_page() as opened:
            page.locator(f"tr[data-id='{session['id']}'] td.when a").first.click()
        report = opened.value
        expect(report.locator("h1")).to_contain_text("Flight-test session report")
        expect(report.get_by_text(f"{CARD}: PASSED")).to_be_visible()
        assert report.locator("img[alt='roll estimates']").count() == 1
        with context.expect_page() as opened:
            page.locator(f"tr[data-id='{rows['v04/2026-06-01-flight4.csv']['id']}'] "
                         "td.when a").click()
        log_page = opened.value
        expect(log_page.locator("h2").first).to_have_text("Verdicts")
        expect(log_page.locator("svg.history")).to_have_count(len(PLUS_TERMS))
        expect(log_page.get_by_text("Flagged: v04: motor 2 (Br").first).to_be_visible()

        # an upload from the page: a file that is not a log, refused in words
        page.set_input_files("#upload-file", files=[{
            "name": "minutes.tlog", "mimeType": "application/octet-stream",
            "buffer": b"minutes of the morning briefing\n" * 10}])
        page.fill("#upload-vehicle", "v01")
        page.fill("#upload-token", TOKEN)
        page.get_by_role("button", name="Upload").click()
        expect(page.locator("#upload-result.refused")).to_contain_text(
            "refused (415): not a flight log: text that is not a CSV log")

        tablet = context.new_page()
        tablet.set_viewport_size({"width": 820, "height": 1180})
        tablet.goto(server)
        expect(tablet.locator("#flights tbody tr")).to_have_count(30)
        expect(tablet.locator("td.verdicts").first).to_be_visible()
        expect(tablet.locator("td.axis-roll").first).to_be_hidden()
        assert _no_overflow(tablet), "the table is wider than the page at 820 x 1180"
    finally:
        context.close()
    assert asked and all(url.startswith((server, "data:")) for url in asked), sorted(set(asked))[:5]


# -- uploads -------------------------------------------------------------------------------
def _post(url: str, body: bytes | None, *, token: str | None = TOKEN, length: int | None = None,
          chunks: list[bytes] | None = None) -> tuple[int, dict]:
    parts = urllib.parse.urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=60)
    headers = {"Content-Type": "application/octet-stream"}
    if token is not None:
        headers["Authorization"] = f"Bearer {token}"
    try:
        if chunks is not None:
            conn.request("POST", f"{parts.path}?{parts.query}", body=iter(chunks),
                         headers=headers, encode_chunked=True)
        else:
            headers["Content-Length"] = str(len(body) if length is None else length)
            conn.putrequest("POST", f"{parts.path}?{parts.query}")
            for k, v in headers.items():
                conn.putheader(k, v)
            conn.endheaders()
            conn.send(body)
        response = conn.getresponse()
        return response.status, json.loads(response.read() or b"{}")
    except (BrokenPipeError, ConnectionResetError):  # refused before it was all sent
        response = conn.getresponse()
        return response.status, json.loads(response.read() or b"{}")
    finally:
        conn.close()


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def test_uploads_are_refused_with_a_reason_and_nothing_is_written_outside(flights, server,
                                                                           tmp_path):
    root, _ = flights
    outside = root.parent
    (tmp_path / "elsewhere").mkdir()
    (root / "linked").symlink_to(tmp_path / "elsewhere")
    before = _files(outside) - {"fleet/.campaign/digests.json"}
    upload = server + "api/upload?vehicle={}&name={}"
    fly_linear_csv(tmp_path / "fresh.csv", seed=77, duration_s=5.0)
    log = (tmp_path / "fresh.csv").read_bytes()  # a log the campaign does not hold
    held = (root / "v01/2026-05-28-flight0.csv").read_bytes()
    refused = [
        (upload.format("v07", "flight.tlog"), b"%PDF-1.7\n%\xe2\xe3\xcf\xd3\n" + bytes(4000), {},
         415, "not a flight log: binary data"),
        (upload.format("v07", "notes.csv"), b"day two: wind 4 m/s\nall good\n", {},
         415, "text that is not a CSV log"),
        (upload.format("v07", "big.csv"), b"t,p", {"length": MAX_UPLOAD_MB * 10**6 + 1},
         413, "over the upload limit of 2 MB"),
        (upload.format("v07", "big.csv"), None, {"chunks": [log[:64]] + [bytes(256_000)] * 10},
         413, "over the upload limit of 2 MB"),
        (upload.format("v07", "..%2F..%2Fescape.csv"), log, {}, 400, "not a plain file name"),
        (upload.format("..%2F..%2Foutside", "flight.csv"), log, {}, 400,
         "not a plain folder name"),
        (upload.format(".campaign", "flight.csv"), log, {}, 400, "not a plain folder name"),
        (upload.format("linked", "flight.csv"), log, {}, 400, "not a folder of its own"),
        (upload.format("v07", "cut.csv"), b"t,p,q,r,u1,u2,u3,u4\n0.0,0.1,0.2\n", {}, 422,
         "not a readable flight log: cut.csv: no usable rows"),
        (upload.format("v07", "flight.csv"), log, {"token": None}, 401, "operator token required"),
        (upload.format("v07", "flight.csv"), log, {"token": "x" * 24}, 403,
         "wrong operator token"),
        (upload.format("v09", "copy.csv"), held, {}, 409,
         "in the campaign already: v01/2026-05-28-flight0.csv"),
    ]
    for url, body, extra, status, reason in refused:
        got, doc = _post(url, body, **extra)
        assert (got, reason in doc.get("detail", "")) == (status, True), (url, got, doc)
    parts = urllib.parse.urlsplit(server)  # a page rebound to another name: refused
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
    conn.request("POST", "/api/upload?vehicle=v07&name=f.csv", body=log,
                 headers={"Host": "evil.example", "Authorization": f"Bearer {TOKEN}"})
    assert conn.getresponse().status == 400
    conn.close()
    assert _files(outside) - {"fleet/.campaign/digests.json"} == before
    assert not list((root / ".campaign" / "incoming").iterdir())
    assert not list((tmp_path / "elsewhere").iterdir())
    (root / "linked").unlink()


def test_a_new_log_is_stored_and_estimated_alone_and_a_revisit_reads_the_cache(
        flights, server, scheduler, tmp_path):
    root, known = flights
    before = _get(server + "api/progress")
    fly_linear_csv(tmp_path / "2026-06-02-evening.csv", seed=99, duration_s=20.0)
    status, doc = _post(server + "api/upload?vehicle=v07&name=2026-06-02-evening.csv",
                        (tmp_path / "2026-06-02-evening.csv").read_bytes())
    assert status == 200, doc
    assert re.fullmatch(r"v07/2026-06-02-evening-[0-9a-f]{10}\.csv", doc["stored"])
    assert (root / doc["stored"]).stat().st_mode & 0o111 == 0  # never executable
    after = _wait_done(server, len(known) + 1)
    assert after["estimated"] - before["estimated"] == 1  # the new one alone
    assert after["from_cache"] == before["from_cache"]
    row = next(r for r in _get(server + "api/flights")["flights"] if r["path"] == doc["stored"])
    assert row["vehicle"] == "v07" and row["state"] == "done" and row["date"] == "2026-06-02"
    # a re-visit: another campaign on the folder reads every record from the cache
    start = time.perf_counter()
    with Campaign(root, scheduler=scheduler) as again:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            p = again.progress()
            if p["from_cache"] == len(known) + 1:
                break
            time.sleep(0.05)
        took = time.perf_counter() - start
        assert p["from_cache"] == len(known) + 1 and p["estimated"] == 0, p
        assert p["cluster"] == "not started"  # nothing to estimate: no cluster needed
    print(f"re-visit of {len(known) + 1} flights from the cache: {took:.2f} s")


# -- the station ---------------------------------------------------------------------------
def test_the_station_serves_the_sessions_page_of_its_record_folder(flights, tmp_path):
    root, _ = flights
    record = tmp_path / "sessions"
    record.mkdir()
    for name in ("2026-05-28-flight0.csv", "2026-05-29-flight1.csv"):
        shutil.copy2(root / "v02" / name, record / name)
    station = _gcs("serve", "--no-dashboard", "--rest-port", "0", "--record-dir", str(record),
                   "--connect", f"udpin:127.0.0.1:{free_udp_port()}")
    try:
        lines = _lines(station)
        url = _wait_line(lines, r"sessions\s+(http://127\.0\.0\.1:\d+/campaign/)", 60,
                         station)[1]
        base = url.removesuffix("campaign/")
        assert _get(base + "api/health")["status"] in ("ok", "degraded", "lost")
        _get(url + "api/flights?rescan=1")
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            rows = {r["path"]: r for r in _get(url + "api/flights")["flights"]}
            if sum(r["state"] == "done" for r in rows.values()) == 2:
                break
            time.sleep(0.5)
        live = [r for r in rows.values() if r["kind"] == "session"]
        assert len(rows) == 3 and [r["state"] for r in live] == ["being written"], rows
        assert {r["vehicle"] for r in rows.values()} == {"sessions"}  # the station's own
        # an upload larger than the REST API's 16 KiB body limit goes through the page's
        status, doc = _post(url + "api/upload?vehicle=v02&name=2026-05-30-flight2.csv",
                            (root / "v02/2026-05-30-flight2.csv").read_bytes())
        assert status == 200 and doc["stored"].startswith("v02/"), doc
        with pytest.raises(urllib.error.HTTPError) as refused:
            request = urllib.request.Request(base + "api/excitation", data=bytes(20_000),
                                             headers={"Authorization": f"Bearer {TOKEN}",
                                                      "Content-Type": "application/json"})
            urllib.request.urlopen(request, timeout=10)
        assert refused.value.code == 413  # the REST API's own guards are unchanged
    finally:
        _stop(station)
    assert station.returncode == 0
