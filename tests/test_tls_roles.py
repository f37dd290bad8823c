"""Observers and an operator over the network, encrypted (issue 21, part 2), end to end.

One real station (``Station``: link, session, REST API, dashboard) flies the simulated
vehicle and serves "the network" through its TLS fronts. The traffic stays on loopback:
the servers bind 127.0.0.2 and ``tls = "always"`` makes the station treat that address
as it treats a field network (TLS only, a token on every request). The certificate is
the station's own self-signed one, made in the test's state folder.

- the REST API with a real TLS client that verifies the certificate against it
  (``ssl.create_default_context(cafile=...)``), and is refused without it;
- plain http refused on both ports with the https address, and nothing passed on;
- a viewer reads but cannot act (403, not counted as a guess); an operator acts and the
  operator log names them and their address;
- wrong tokens locked out as on loopback, through one lockout for REST and the dashboard;
- Chromium on the dashboard over https, trusting exactly this certificate: Chromium's
  ``--ignore-certificate-errors-spki-list`` pins its public key (an NSS database would
  trust it too, but needs certutil and a HOME of its own; the pin trusts this key and
  nothing else, and every other check of the connection stays on). The token link sets
  the session cookie and leaves the address bar; the viewer watches live data and cannot
  unlock the controls; the operator unlocks and acts, on record by name and address.
"""

from __future__ import annotations

import http.client
import json
import socket
import ssl
import statistics
import time
from pathlib import Path

import pytest
from flying import FlyingVehicle, wait_for

from gcs.server.front import BrowserAdmission, RequestHead
from gcs.server.http_guard import FailureLimiter
from gcs.server.station import Station
from gcs.server.tls import TlsError, station_identity
from gcs.server.users import Credentials, UsersError, add_user, read_users, remove_user
from gcs.settings import Settings, SettingsError

pytestmark = pytest.mark.browser  # one worker drives Chromium (tests/conftest.py)

HOST = "127.0.0.2"
OPERATOR_TOKEN = "the-operator-token-of-this-test"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]


def _free_port(host: str = HOST) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def team(tmp_path_factory):
    """The station serving the network, a viewer (anna) and an operator (bob)."""
    state = tmp_path_factory.mktemp("state")
    tokens = {"anna": add_user(state / "users.toml", "anna", "viewer"),
              "bob": add_user(state / "users.toml", "bob", "operator")}
    with FlyingVehicle(speed=1.0, seed=4, max_wall_s=120.0) as flying:
        settings = Settings(
            connect=flying.station_connection, rest_host=HOST, rest_port=_free_port(),
            dashboard_host=HOST, dashboard_port=_free_port(), tls="always",
            state_dir=str(state), record_dir=str(tmp_path_factory.mktemp("record")),
            operator_token=OPERATOR_TOKEN,
            dashboard_scene_rate_hz=2.0)  # (the browser's 3D view at half the default)
        with Station(settings) as station:
            assert station.dashboard.scene_rate_hz == 2.0  # the setting reaches it
            station.tokens = tokens
            station.flying = flying
            wait_for(lambda: station.session.snapshot().params.get("EXC_ENABLE") == 1.0,
                     15.0, "the vehicle's parameters")
            yield station


def _tls_context(station) -> ssl.SSLContext:
    return ssl.create_default_context(cafile=str(station.tls_identity.cert_path))


def _request(station, method: str, path: str, token: str | None = None,
             body: dict | None = None, port: int | None = None,
             context: ssl.SSLContext | None = None) -> tuple[int, dict]:
    conn = http.client.HTTPSConnection(HOST, port or station.settings.rest_port,
                                       context=context or _tls_context(station), timeout=10)
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    try:
        conn.request(method, path, json.dumps(body) if body is not None else None, headers)
        response = conn.getresponse()
        return response.status, json.loads(response.read() or b"{}")
    finally:
        conn.close()


def _plain(port: int, request: bytes) -> bytes:
    with socket.create_connection((HOST, port), timeout=5.0) as sock:
        sock.sendall(request)
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


def test_rest_over_tls_verifies_the_certificate_and_keeps_the_roles(team):
    anna, bob = team.tokens["anna"], team.tokens["bob"]
    # A client that trusts nothing but the system's CAs refuses the self-signed cert...
    with pytest.raises(ssl.SSLCertVerificationError):
        _request(team, "GET", "/api/health", anna, context=ssl.create_default_context())
    # ...one given this certificate (and checking the host name 127.0.0.2) accepts it.
    times_s = []
    for _ in range(8):  # a new connection each: the handshake and the first state
        start = time.perf_counter()
        status, state = _request(team, "GET", "/api/state", anna)
        times_s.append(time.perf_counter() - start)
        assert status == 200 and state["samples"] > 0
    print(f"\nTLS handshake + first /api/state: median {statistics.median(times_s) * 1e3:.0f} "
          f"ms, max {max(times_s) * 1e3:.0f} ms over {len(times_s)} new connections")
    assert statistics.median(times_s) < 0.5

    assert _request(team, "GET", "/api/state")[0] == 401  # no token from the network
    status, body = _request(team, "POST", "/api/excitation", anna, {"on": False})
    assert status == 403 and "anna (viewer) reads but cannot act" in body["detail"]
    assert team.flying.vehicle.firmware.params.get("EXC_ENABLE") == 1.0
    assert team.limiter.failures("loopback") == 0  # a viewer's token is not a guess
    status, body = _request(team, "POST", "/api/excitation", bob, {"on": False})
    assert status == 200 and body["ok"], body
    assert team.flying.vehicle.firmware.params.get("EXC_ENABLE") == 0.0
    status, body = _request(team, "POST", "/api/excitation", OPERATOR_TOKEN, {"on": True})
    assert status == 200 and body["ok"], body
    whos = [e["who"] for e in _request(team, "GET", "/api/events", anna)[1]["operator"]
            if e["action"] == "excitation"]
    assert whos[-2:] == ["rest:bob@127.0.0.1", "rest:operator@127.0.0.1"]

    # The server behind the front, on 127.0.0.1, is the loopback station it always was.
    inner = team._rest[0].servers[0].sockets[0].getsockname()[1]
    conn = http.client.HTTPConnection("127.0.0.1", inner, timeout=5)
    conn.request("GET", "/api/health")
    assert conn.getresponse().status == 200
    conn.close()


def test_plain_http_is_refused_with_the_address_to_use(team):
    before = len(team.session.operator_log())
    for port in (team.settings.rest_port, team.settings.dashboard_port):
        answer = _plain(port, f"GET /api/state?token={team.tokens['anna']} HTTP/1.1\r\n"
                              f"Host: {HOST}:{port}\r\n\r\n".encode())
        head, _, body = answer.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 400 "), answer
        assert f"this port speaks https only: use https://{HOST}:{port}/".encode() in body
    assert len(team.session.operator_log()) == before  # nothing reached the station


def test_no_configuration_serves_the_network_in_clear(tmp_path):
    with pytest.raises(SettingsError, match="beyond loopback and tls is off"):
        Settings(dashboard_host="0.0.0.0", tls="off")
    with pytest.raises(SettingsError, match="tls_cert_file and tls_key_file"):
        Settings(tls_cert_file=str(tmp_path / "c.pem"))
    from gcs.server.app import create_app, serve
    from gcs.ui.dashboard import Dashboard

    with pytest.raises(ValueError, match="beyond loopback, without TLS"):
        serve(create_app(object(), OPERATOR_TOKEN), "0.0.0.0", 0)
    with pytest.raises(ValueError, match="beyond loopback, and has no TLS"):
        Dashboard(object(), OPERATOR_TOKEN, host="0.0.0.0", port=0).start()
    assert Settings().serves_tls("127.0.0.1") is False  # loopback as today
    assert Settings().serves_tls("192.168.1.20") and Settings().serves_tls("0.0.0.0")


def test_wrong_tokens_are_locked_out_across_rest_and_the_dashboard(team):
    dashboard = team.settings.dashboard_port
    try:
        for _ in range(3):
            assert _request(team, "GET", "/api/state", "not-anyones-token-000")[0] == 403
        for _ in range(2):  # the dashboard's token link counts in the same lockout
            conn = http.client.HTTPSConnection(HOST, dashboard, context=_tls_context(team),
                                               timeout=10)
            conn.request("GET", "/?token=not-anyones-token-000")
            response = conn.getresponse()
            assert response.status == 403 and b"Wrong token" in response.read()
            conn.close()
        status, body = _request(team, "GET", "/api/state", team.tokens["anna"])
        assert status == 429 and "try again in 30 s" in body["detail"]  # the right one too
        conn = http.client.HTTPSConnection(HOST, dashboard, context=_tls_context(team),
                                           timeout=10)
        conn.request("GET", f"/?token={team.tokens['bob']}")
        response = conn.getresponse()
        assert response.status == 429 and response.getheader("Retry-After") == "30"
        conn.close()
        wrong = [e for e in team.session.operator_log() if e.action == "operator token"]
        assert {e.who for e in wrong[-5:]} == {"rest:loopback", "dashboard:loopback"}
    finally:
        team.limiter.reset()


@pytest.mark.filterwarnings(r"ignore:Queued a \w+ on a closed connection")  # a tab that left
def test_the_dashboard_over_https_in_chromium(team):
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium")
    from playwright.sync_api import expect, sync_playwright

    base = team.urls()["dashboard"]
    assert base == f"https://{HOST}:{team.settings.dashboard_port}/"
    pin = f"--ignore-certificate-errors-spki-list={team.tls_identity.spki_sha256}"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=[*CHROMIUM_ARGS, pin], timeout=30_000)
        try:
            expect.set_options(timeout=30_000)
            viewer = browser.new_context(viewport={"width": 1280, "height": 720}).new_page()
            start = time.perf_counter()
            viewer.goto(f"{base}?token={team.tokens['anna']}", timeout=30_000)
            viewer.wait_for_selector(".gcs-strip", timeout=30_000)
            expect(viewer.locator(".gcs-strip")).to_contain_text("UP", timeout=30_000)
            load_s = time.perf_counter() - start
            assert viewer.url == base  # the token left the address bar
            (cookie,) = viewer.context.cookies()
            assert (cookie["name"], cookie["secure"], cookie["httpOnly"],
                    cookie["sameSite"]) == ("gcs_session", True, True, "Strict")
            assert team.tokens["anna"] not in cookie["value"]
            expect(viewer.get_by_text("VIEWING as anna (viewer)")).to_be_visible()
            (tab,) = team.dashboard.views()
            assert tab.who.startswith("dashboard:anna@127.0.0.1#")
            assert not tab.controls.enter_token(team.tokens["anna"])  # her token: no controls
            viewer.context.close()  # one 3D view at a time: software WebGL is slow

            # Without the cookie or a token: the login page, and no websocket.
            stranger = browser.new_context().new_page()
            response = stranger.goto(base, timeout=30_000)
            assert response.status == 401
            expect(stranger.get_by_label("Token")).to_be_visible()

            operator = browser.new_context(viewport={"width": 1280, "height": 720}).new_page()
            operator.goto(f"{base}?token={team.tokens['bob']}", timeout=30_000)
            operator.wait_for_selector(".gcs-strip", timeout=30_000)
            field = operator.locator("xpath=//label[normalize-space()='Operator token']"
                                     "/ancestor::div[.//input][1]//input")
            field.fill(team.tokens["bob"])
            operator.get_by_role("button", name="Unlock").click()
            expect(operator.get_by_text("UNLOCKED").first).to_be_visible()
            expect(operator.get_by_text("dashboard:bob@127.0.0.1#")).to_be_visible()
            box = operator.get_by_role("checkbox", name="Excitation")
            expect(box).to_be_checked()
            box.click()
            wait_for(lambda: team.flying.vehicle.firmware.params.get("EXC_ENABLE") == 0.0,
                     20.0, "the operator's excitation off")
        finally:
            browser.close()
    acts = [e for e in team.session.operator_log() if e.action == "excitation"]
    assert acts[-1].who.startswith("dashboard:bob@127.0.0.1#") and acts[-1].ok
    print(f"\ndashboard over https: token link to a live strip in {load_s:.1f} s")


# -- the parts, without a station ---------------------------------------------------------
def test_the_dashboards_token_field_opens_the_controls_to_operators_only(tmp_path):
    from gcs.ui.controls import TokenGate

    path = tmp_path / "users.toml"
    anna, bob = add_user(path, "anna", "viewer"), add_user(path, "bob", "operator")
    gate = TokenGate(Credentials(OPERATOR_TOKEN, users_file=path))
    answer = gate.check(anna, 0.0, "10.0.0.5")
    assert not answer.ok and "anna (viewer) opens the views, not the controls" in answer.message
    assert gate.limiter.failures("10.0.0.5") == 0  # a viewer's own token is not a guess
    answer = gate.check(bob, 1.0, "10.0.0.5")
    assert answer.ok and answer.person.name == "bob"
    assert gate.check(OPERATOR_TOKEN, 2.0).ok
    assert not gate.check("x" * 32, 3.0, "10.0.0.6").ok
    assert gate.limiter.failures("10.0.0.6") == 1 and gate.limiter.failures("dashboard") == 0


def test_the_users_file_keeps_hashes_and_is_read_again_when_it_changes(tmp_path):
    path = tmp_path / "users.toml"
    token = add_user(path, "anna", "viewer")
    text = path.read_text()
    assert token not in text and "token_sha256" in text
    assert path.stat().st_mode & 0o777 == 0o600
    with pytest.raises(UsersError, match="already"):
        add_user(path, "anna", "operator")
    credentials = Credentials(OPERATOR_TOKEN, users_file=path, reload_s=0.0)
    assert credentials.identify(token).describe() == "anna (viewer)"
    assert credentials.identify(OPERATOR_TOKEN).can_act
    assert credentials.identify("x" * 32) is None and credentials.identify("") is None
    assert remove_user(path, "anna") and read_users(path) == []
    assert credentials.identify(token) is None  # removed: the token stops working
    path.write_text('[[user]]\nname = "a b"\nrole = "viewer"\ntoken_sha256 = "00"\n')
    with pytest.raises(UsersError, match="name"):
        Credentials(OPERATOR_TOKEN, users_file=path)


def test_the_cookie_names_its_person_until_it_expires_or_they_go(tmp_path):
    path = tmp_path / "users.toml"
    token = add_user(path, "anna", "viewer")
    now = [1_000_000.0]
    admission = BrowserAdmission(Credentials(OPERATOR_TOKEN, users_file=path, reload_s=0.0),
                                 FailureLimiter(), b"k" * 32, clock=lambda: now[0])
    page = admission(RequestHead("GET", f"/?token={token}&tab=2", (("Host", "h:1"),)),
                     ("10.0.0.5", 5000))
    assert page.status == 200 and 'location.replace("/?tab=2")' in page.body
    (cookie,) = [v for k, v in page.headers if k == "Set-Cookie"]
    assert "Secure" in cookie and "HttpOnly" in cookie and "SameSite=Strict" in cookie
    value = cookie.split(";")[0]
    ws = (("Host", "h:1"), ("Upgrade", "websocket"), ("Cookie", value))
    assert admission(RequestHead("GET", "/", ws), ("10.0.0.5", 5001)).person.name == "anna"
    evil = (*ws, ("Origin", "https://evil.example"))
    assert admission(RequestHead("GET", "/", evil), ("10.0.0.5", 5002)).status == 403
    forged = value[:-1] + ("0" if value[-1] != "0" else "1")
    assert admission(RequestHead("GET", "/", (("Cookie", forged),)), ("10.0.0.5", 1)
                     ).status == 401
    now[0] += 25 * 3600  # a day and more: expired
    assert admission(RequestHead("GET", "/", ws), ("10.0.0.5", 5003)).status == 401
    now[0] -= 25 * 3600
    remove_user(path, "anna")
    assert admission(RequestHead("GET", "/", ws), ("10.0.0.5", 5004)).status == 401


def test_the_self_signed_certificate_is_kept_and_made_anew_when_needed(tmp_path):
    first = station_identity(tmp_path, ["127.0.0.2"])
    assert first.source == "self-signed, new" and "127.0.0.2" in first.names
    assert first.key_path.stat().st_mode & 0o777 == 0o600
    again = station_identity(tmp_path, ["127.0.0.2"])
    assert (again.source, again.fingerprint) == ("self-signed", first.fingerprint)
    moved = station_identity(tmp_path, ["127.0.0.3"])  # a new address: a new certificate
    assert moved.source == "self-signed, new" and moved.fingerprint != first.fingerprint
    assert {"127.0.0.2", "127.0.0.3"} <= set(moved.names)
    own = station_identity(tmp_path / "x", [], str(moved.cert_path), str(moved.key_path))
    assert own.source == "operator" and own.fingerprint == moved.fingerprint
    other = station_identity(tmp_path / "y", ["127.0.0.2"])
    with pytest.raises(TlsError, match="cannot use the certificate"):
        station_identity(tmp_path, [], str(moved.cert_path), str(other.key_path))


def test_gcs_users_add_prints_the_token_once_with_the_link(tmp_path, capsys):
    from gcs.cli import main

    state = ["--state-dir", str(tmp_path), "--dashboard-host", "192.168.1.20"]
    assert main(["users", "add", "anna", "--role", "viewer", *state]) == 0
    out = capsys.readouterr().out
    token = out.split("token (shown this once): ")[1].split()[0]
    assert f"dashboard: https://192.168.1.20:8080/?token={token}" in out
    assert token not in (tmp_path / "users.toml").read_text()
    assert main(["users", "list", *state]) == 0
    assert "anna" in capsys.readouterr().out
    assert main(["users", "add", "anna", *state]) == 2
    assert "already" in capsys.readouterr().err
    assert main(["serve", "--tls", "off", "--rest-host", "0.0.0.0", "--state-dir",
                 str(tmp_path)]) == 2
    assert "beyond loopback and tls is off" in capsys.readouterr().err


def test_gcs_serve_over_tls_starts_and_says_what_to_hand_the_observers(tmp_path):
    """The command itself, as a field laptop runs it (``tls = always`` on loopback stands
    for the field network): it comes up, prints the certificate's fingerprint and pin,
    the viewer token and the observers' link, and says the sessions page is not served
    over the network, then serves a viewer over https."""
    import os
    import subprocess
    import sys

    state, rest_port = tmp_path / "state", _free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "GCS_OPERATOR_TOKEN": OPERATOR_TOKEN,
           "GCS_TLS": "always", "GCS_STATE_DIR": str(state)}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        mav_port = s.getsockname()[1]
    process = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "serve", "--no-dashboard", "--rest-host", HOST,
         "--rest-port", str(rest_port), "--record-dir", str(tmp_path / "record"),
         "--connect", f"udpin:127.0.0.1:{mav_port}", "--duration", "60"],
        env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines: list[str] = []
    try:
        for line in process.stdout:
            lines.append(line.rstrip("\n"))
            if "Ctrl-C" in line or "running for" in line:
                break
        out = "\n".join(lines)
        assert process.poll() is None, out
        assert f"REST API   https://{HOST}:{rest_port}/api/state" in out, out
        assert "TLS        " in out and "--pinnedpubkey sha256//" in out, out
        viewer = next(line.rsplit(":", 1)[1].strip() for line in lines
                      if "viewer token (this run only):" in line)
        assert "sessions   not served over the network: gcs campaign" in out, out
        context = ssl.create_default_context(cafile=str(state / "tls" / "station.crt"))
        conn = http.client.HTTPSConnection(HOST, rest_port, context=context, timeout=10)
        conn.request("GET", "/api/health", headers={"Authorization": f"Bearer {viewer}"})
        assert conn.getresponse().status == 200
        conn.close()
    finally:
        process.terminate()
        process.wait(timeout=30)
