"""The REST API's guards (``gcs.server.http_guard``) tried as an attacker on this machine
would: a real uvicorn server on 127.0.0.1 over a fake session that records every call,
driven with urllib and raw sockets (chunked bodies, forged Host headers, bodies that
never end)."""

from __future__ import annotations

import http.client
import json
import logging
import socket
import time

import pytest
from test_rest import TOKEN, FakeSession, _free_port, request

from gcs.server.app import bound_address, create_app, serve, stop
from gcs.server.http_guard import (
    FailureLimiter,
    GuardLimits,
    allowed_host_names,
    client_key,
    host_name,
    is_allowed_host,
    is_allowed_origin,
    sanitize_errors,
)

LIMIT = GuardLimits().max_body_bytes
ACTIONS = [
    ("/api/excitation", {"on": True}),
    ("/api/fault", {"motor": 2, "confirm": True}),
    ("/api/fault/clear", None),
    ("/api/push", {"plan": "a1b2c3", "confirm": True}),
    ("/api/adaptive", {"on": True, "confirm": True}),
    ("/api/events/1/acknowledge", None),
    ("/api/export", None),
]


# -- servers -----------------------------------------------------------------------------------
class Served:
    def __init__(self, session: FakeSession, limits: GuardLimits | None = None,
                 hosts: tuple[str, ...] = ()) -> None:
        self.session = session
        self.app = create_app(session, TOKEN, hosts=hosts, limits=limits)
        self.server, self.thread = serve(self.app, port=_free_port())
        self.host, self.port = bound_address(self.server)
        self.base = f"http://{self.host}:{self.port}"

    def close(self) -> None:
        stop(self.server, self.thread)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    s = Served(FakeSession(tmp_path_factory.mktemp("export")), hosts=("gcs-station.local",))
    yield s
    s.close()


@pytest.fixture
def srv(served) -> Served:
    served.session.reset()
    served.app.state.guard.reset()
    return served


# -- raw HTTP ----------------------------------------------------------------------------------
def _connect(port: int, source: str | None = None) -> socket.socket:
    return socket.create_connection(("127.0.0.1", port), timeout=5.0,
                                    source_address=None if source is None else (source, 0))


def _read_response(sock: socket.socket) -> tuple[int, dict[str, str], bytes]:
    response = http.client.HTTPResponse(sock)
    response.begin()
    body = response.read()
    return response.status, {k.lower(): v for k, v in response.getheaders()}, body


def _closed(sock: socket.socket) -> bool:
    """True when the server closed the connection (no more bytes, or a reset)."""
    sock.settimeout(2.0)
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def raw(port: int, method: str, path: str, *, host: str | None = "127.0.0.1",
        headers: dict[str, str] | None = None, body: bytes = b"", token: str | None = TOKEN,
        source: str | None = None, version: str = "HTTP/1.1"
        ) -> tuple[int, dict[str, str], bytes]:
    lines = [f"{method} {path} {version}"]
    if host is not None:
        lines.append(f"Host: {host}")
    if token is not None:
        lines.append(f"Authorization: Bearer {token}")
    for name, value in (headers or {}).items():
        lines.append(f"{name}: {value}")
    if body and not any(n.lower() in ("content-length", "transfer-encoding")
                        for n in (headers or {})):
        lines.append(f"Content-Length: {len(body)}")
    lines.append("Connection: close")
    with _connect(port, source) as sock:
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1") + body)
        return _read_response(sock)


def _chunk(data: bytes) -> bytes:
    return f"{len(data):x}\r\n".encode() + data + b"\r\n"


def _head(path: str, port: int, extra: str, token: str | None = TOKEN) -> bytes:
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    return (f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{auth}"
            f"Content-Type: application/json\r\n{extra}\r\n").encode()


# -- 1. the body limit -------------------------------------------------------------------------
@pytest.mark.parametrize("token", [TOKEN, None])
def test_a_huge_declared_body_is_refused_before_a_byte_is_read(srv, token):
    """50 MB announced, nothing sent: the answer comes at once (413 with the token, 401
    without), the connection is closed, and the body is never taken in."""
    with _connect(srv.port) as sock:
        sock.sendall(_head("/api/excitation", srv.port, "Content-Length: 52428800\r\n", token))
        started = time.monotonic()
        status, headers, body = _read_response(sock)
        assert time.monotonic() - started < 2.0
        assert status == (413 if token else 401), body
        assert headers["connection"] == "close"
        sent, chunk = 0, b" " * 65536
        with pytest.raises(OSError):  # the server is gone: the rest cannot be sent
            while sent < 50 * 2**20:
                sock.sendall(chunk)
                sent += len(chunk)
        assert sent < 20 * 2**20, f"{sent} bytes accepted after the refusal"
    assert srv.session.action_calls == []


def test_a_chunked_body_is_cut_off_at_the_limit(srv):
    """A chunked body that never ends: 413 as soon as the limit is passed, without
    waiting for the rest, and the connection closes."""
    with _connect(srv.port) as sock:
        sock.sendall(_head("/api/fault", srv.port, "Transfer-Encoding: chunked\r\n"))
        sock.sendall(_chunk(b'{"motor": 2, "confirm": true, "pad": "'))
        for _ in range(LIMIT // 1024 + 1):
            sock.sendall(_chunk(b"x" * 1024))
        status, headers, body = _read_response(sock)  # no final chunk was sent
        assert status == 413 and headers["connection"] == "close"
        assert json.loads(body) == {"detail": f"the body is over {LIMIT} bytes"}
        assert _closed(sock)
    assert srv.session.action_calls == []


def test_a_chunked_body_within_the_limit_is_served(srv):
    with _connect(srv.port) as sock:
        sock.sendall(_head("/api/excitation", srv.port, "Transfer-Encoding: chunked\r\n"
                           "Connection: close\r\n"))
        sock.sendall(_chunk(b'{"on": ') + _chunk(b"true}") + b"0\r\n\r\n")
        status, _, body = _read_response(sock)
    assert status == 200, body
    assert [c.method for c in srv.session.action_calls] == ["set_excitation"]


def test_the_limit_is_exact(srv):
    at_limit = b'{"on": true}'.ljust(LIMIT)  # trailing spaces: still JSON
    assert request(srv.base, "POST", "/api/excitation", raw=at_limit).status == 200
    over = request(srv.base, "POST", "/api/excitation", raw=at_limit + b" ")
    assert over.status == 413 and len(over.body) < 200
    assert len(srv.session.action_calls) == 1


def test_the_limit_holds_on_the_open_routes_too(srv):
    status, _, _ = raw(srv.port, "GET", "/api/state", token=None, body=b"x" * (LIMIT + 1))
    assert status == 413


# -- 2. the token before the body --------------------------------------------------------------
@pytest.mark.parametrize(("path", "_body"), ACTIONS)
@pytest.mark.parametrize(("content_type", "raw_body"), [
    ("application/json", b"not json at all"),
    ("application/json", b'{"motor": 1, "confirm": false, "confirm": true}'),
    ("application/json", b'{"motor": NaN}'),
    ("text/plain", b"hello"),
    ("application/json", b"[" * 5000),
    ("application/json", b"\xff\xfe"),
])
def test_no_token_is_401_whatever_the_body(srv, path, _body, content_type, raw_body):
    status, headers, body = raw(srv.port, "POST", path, token=None, body=raw_body,
                                headers={"Content-Type": content_type})
    assert status == 401, body
    assert headers["www-authenticate"] == "Bearer"
    assert json.loads(body)["detail"].startswith("operator token required")
    assert srv.session.action_calls == []


def test_a_wrong_token_with_a_big_body_is_403_not_413(srv):
    status, headers, _ = raw(srv.port, "POST", "/api/fault", token="x" * 32,
                             body=b"{" * (2 * LIMIT), headers={"Content-Type": "application/json"})
    assert status == 403 and "www-authenticate" not in headers


# -- 3. the lockout ----------------------------------------------------------------------------
def test_wrong_tokens_lock_the_address_for_a_growing_time(tmp_path, caplog):
    limits = GuardLimits(failures=10, window_s=60.0, lock_s=1.0, max_lock_s=4.0)
    s = Served(FakeSession(tmp_path), limits=limits)
    wrong = "Bearer wrong-token-but-long-enough"
    try:
        with caplog.at_level(logging.WARNING, logger="gcs.server.http_guard"):
            for _ in range(10):
                assert request(s.base, "POST", "/api/excitation", {"on": True},
                               auth=wrong).status == 403
            locked = request(s.base, "POST", "/api/excitation", {"on": True}, auth=wrong)
        assert locked.status == 429 and locked.headers["retry-after"] == "1"
        assert "try again in 1 s" in locked.json()["detail"]
        assert any("locked for 1 s" in r.getMessage() for r in caplog.records)

        # the right token waits out the lock too; the read-only views stay open
        assert request(s.base, "POST", "/api/excitation", {"on": True}).status == 429
        assert request(s.base, "GET", "/api/state", token=None).status == 200
        # another loopback source address is the same client
        status, headers, _ = raw(s.port, "POST", "/api/fault/clear", source="127.0.0.2")
        assert status == 429 and int(headers["retry-after"]) >= 1
        assert s.session.action_calls == []

        time.sleep(1.1)
        for _ in range(10):
            request(s.base, "POST", "/api/excitation", {"on": True}, auth=wrong)
        second = request(s.base, "POST", "/api/excitation", {"on": True})
        assert second.status == 429 and second.headers["retry-after"] == "2"  # doubled

        time.sleep(2.1)
        assert request(s.base, "POST", "/api/excitation", {"on": True}).status == 200
        assert len(s.session.action_calls) == 1
    finally:
        s.close()


def test_a_missing_token_is_not_counted_as_a_guess(srv):
    for _ in range(15):
        assert request(srv.base, "POST", "/api/excitation", {"on": True},
                       token=None).status == 401
    assert request(srv.base, "POST", "/api/excitation", {"on": True}).status == 200


def test_the_limiter_counts_in_a_window_and_doubles_each_lock():
    now = [0.0]
    limiter = FailureLimiter(GuardLimits(failures=3, window_s=10.0, lock_s=5.0,
                                         max_lock_s=12.0, forget_s=100.0, max_clients=2),
                             clock=lambda: now[0])
    assert [limiter.failed("a") for _ in range(3)] == [0.0, 0.0, 5.0]
    assert limiter.retry_after_s("a") == 5.0 and limiter.retry_after_s("b") == 0.0
    now[0] = 5.0
    assert limiter.retry_after_s("a") == 0.0
    assert [limiter.failed("a") for _ in range(3)] == [0.0, 0.0, 10.0]
    now[0] = 20.0
    assert [limiter.failed("a") for _ in range(3)] == [0.0, 0.0, 12.0]  # capped
    now[0] = 200.0  # quiet for longer than forget_s: back to the first lock
    assert [limiter.failed("a") for _ in range(3)] == [0.0, 0.0, 5.0]
    now[0] = 300.0
    limiter.failed("a")
    limiter.failed("a")
    now[0] = 311.0  # outside the window: the two old failures no longer count
    assert limiter.failed("a") == 0.0
    limiter.succeeded("a")
    assert limiter.failed("a") == 0.0 and limiter.failed("a") == 0.0
    limiter.failed("b")
    limiter.failed("c")  # max_clients 2: the least recently seen ("a") is dropped
    assert limiter.failed("a") == 0.0


def test_client_keys_put_all_loopback_addresses_together():
    assert {client_key(h) for h in ("127.0.0.1", "127.0.0.2", "127.9.9.9", "::1",
                                    "::ffff:127.0.0.1")} == {"loopback"}
    assert client_key("10.0.0.1") == "10.0.0.1" != client_key("10.0.0.2")
    assert client_key(None) == "unknown"


# -- 4. strict JSON bodies ---------------------------------------------------------------------
@pytest.mark.parametrize(("path", "raw_body", "kind"), [
    ("/api/fault", b'{"motor": 1, "confirm": false, "confirm": true}', "json_duplicate_key"),
    ("/api/fault", b'{"motor": 1, "motor": 1, "confirm": true}', "json_duplicate_key"),
    ("/api/push", b'{"plan": "a1b2c3", "confirm": true, "x": [{"a": {"b": 1, "b": 2}}]}',
     "json_duplicate_key"),
    ("/api/fault/clear", b'{"a": 1, "a": 1}', "json_duplicate_key"),
    ("/api/fault", b'{"motor": NaN, "confirm": true}', "json_not_finite"),
    ("/api/fault", b'{"motor": 1e400, "confirm": true}', "json_not_finite"),
    ("/api/fault", b'{"motor": -Infinity}', "json_not_finite"),
    ("/api/fault", b"[" * 40 + b"]" * 40, "json_too_deep"),
    ("/api/fault", b"[" * 8000, "json_too_deep"),
    ("/api/fault", b'{"motor": ' + b"9" * 5000 + b"}", "json_invalid"),
    ("/api/fault", b'{"motor": 2,', "json_invalid"),
    ("/api/fault", b'\xff{"motor": 2}', "json_invalid"),
])
def test_bodies_that_are_not_strict_json_are_422(srv, path, raw_body, kind):
    reply = request(srv.base, "POST", path, raw=raw_body)
    assert reply.status == 422, reply.body
    [error] = reply.json()["detail"]
    assert error["type"] == kind and error["loc"][0] == "body"
    assert set(error) == {"type", "loc", "msg"}
    assert srv.session.action_calls == []


def test_a_duplicate_confirm_never_injects_the_fault(srv):
    for body in (b'{"motor":1,"confirm":false,"confirm":true}',
                 b'{"confirm":true,"motor":1,"confirm":false}'):
        assert request(srv.base, "POST", "/api/fault", raw=body).status == 422
    assert srv.session.action_calls == []
    assert request(srv.base, "POST", "/api/fault", raw=b'{"motor":1,"confirm":true}'
                   ).status == 200


@pytest.mark.parametrize("content_type", [None, "text/plain", "application/x-www-form-urlencoded",
                                          "multipart/form-data; boundary=x"])
def test_a_body_that_is_not_json_is_415(srv, content_type):
    headers = {} if content_type is None else {"Content-Type": content_type}
    status, _, body = raw(srv.port, "POST", "/api/excitation", body=b'{"on": true}',
                          headers=headers)
    assert status == 415, body
    assert srv.session.action_calls == []


@pytest.mark.parametrize("content_type", ["application/json; charset=utf-8", "APPLICATION/JSON"])
def test_json_content_types_are_taken(srv, content_type):
    status, _, body = raw(srv.port, "POST", "/api/excitation", body=b'{"on": true}',
                          headers={"Content-Type": content_type})
    assert status == 200, body


# -- 4b. no echo -------------------------------------------------------------------------------
@pytest.mark.parametrize("raw_body", [
    json.dumps({"motor": "A" * 15000, "confirm": True}).encode(),
    json.dumps({"motor": 2, "confirm": True, "B" * 15000: 1}).encode(),
    json.dumps({"plan": "C" * 15000, "confirm": True}).encode(),
    json.dumps([{"D" * 100: i} for i in range(100)]).encode(),
])
def test_validation_errors_never_echo_the_input(srv, raw_body):
    path = "/api/push" if b"plan" in raw_body else "/api/fault"
    reply = request(srv.base, "POST", path, raw=raw_body)
    assert reply.status == 422
    assert len(reply.body) < 2000, len(reply.body)
    for letter in b"ABCD":
        assert bytes([letter]) * 80 not in reply.body
    for error in reply.json()["detail"]:
        assert set(error) == {"type", "loc", "msg"}


def test_sanitize_errors_caps_everything():
    errors = [{"type": "t", "loc": ("body", "k" * 500, 3), "msg": "m" * 5000, "input": "secret",
               "ctx": {"error": "secret"}, "url": "https://errors.pydantic.dev"}] * 50
    out = sanitize_errors(errors)
    assert len(out) == 20
    assert out[0]["loc"][0] == "body" and len(out[0]["loc"][1]) == 64 and out[0]["loc"][2] == 3
    assert len(out[0]["msg"]) == 200 and "secret" not in json.dumps(out)


# -- 5. the OpenAPI document -------------------------------------------------------------------
def test_every_status_code_is_documented(srv):
    spec = request(srv.base, "GET", "/openapi.json").json()
    documented = {(method.upper(), path): set(op["responses"])
                  for path, ops in spec["paths"].items() for method, op in ops.items()}
    guard = {"400", "401", "413", "415", "422", "429"}
    for (method, path), codes in documented.items():
        if method == "GET":
            assert {"200", "400", "413", "503"} <= codes, (path, codes)
        else:
            assert guard | {"200", "409", "503"} <= codes, (path, codes)
    for path in ("/api/fault", "/api/push", "/api/adaptive"):
        assert "428" in documented[("POST", path)]
    assert "428" not in documented[("POST", "/api/excitation")]
    fault = spec["paths"]["/api/fault"]["post"]["responses"]
    assert "Retry-After" in fault["429"]["headers"]
    assert "duplicate key" in fault["422"]["description"]


# -- 6. the Host allow-list --------------------------------------------------------------------
@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "127.0.0.1.nip.io",
                                  "localhost.evil.example", "10.0.0.1", "[::2]:80", "",
                                  "localhost:abc", "user@localhost", "127.0.0.1:80/x"])
@pytest.mark.parametrize(("method", "path"), [("GET", "/api/state"), ("GET", "/openapi.json"),
                                              ("GET", "/docs"), ("POST", "/api/excitation")])
def test_a_foreign_host_is_400(srv, host, method, path):
    body = b'{"on": true}' if method == "POST" else b""
    status, _, reply = raw(srv.port, method, path, host=host, body=body,
                           headers={"Content-Type": "application/json"} if body else None)
    assert status == 400, reply
    assert json.loads(reply) == {"detail": "the Host header names no host this server answers to"}
    assert srv.session.calls == []


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.1:{port}", "localhost:{port}",
                                  "LocalHost", "[::1]:{port}", "[::1]",
                                  "gcs-station.local:{port}"])
def test_the_allowed_hosts_are_served(srv, host):
    status, _, body = raw(srv.port, "GET", "/api/state", host=host.format(port=srv.port))
    assert status == 200, body


def test_no_host_header_is_400(srv):
    status, _, _ = raw(srv.port, "GET", "/api/state", host=None, version="HTTP/1.0")
    assert status == 400


def test_host_names_and_origins():
    assert host_name("LocalHost:8000") == "localhost"
    assert host_name("[::1]:8000") == host_name("[::1]") == "::1"
    for bad in (None, "", "a b", "[::1", "[zz]:80", "host:", "host:x", "[::1]x", "a/b"):
        assert host_name(bad) is None, bad
    allowed = allowed_host_names("192.168.1.20")
    assert allowed == {"127.0.0.1", "localhost", "::1", "192.168.1.20"}
    assert is_allowed_host("192.168.1.20:8000", allowed)
    assert not is_allowed_host("192.168.1.21:8000", allowed)
    assert socket.gethostname().lower() in allowed_host_names("0.0.0.0")
    assert is_allowed_origin("http://localhost:8080", allowed)
    assert is_allowed_origin("https://[::1]:8080", allowed)
    for bad in ("null", None, "", "http://evil.example:8080", "file://localhost",
                "http://localhost:8080/path", "ws://localhost:8080"):
        assert not is_allowed_origin(bad, allowed), bad


def test_the_station_allows_its_configured_rest_host(tmp_path):
    """``gcs serve --rest-host 127.0.0.2``: that name is served, a neighbour is not."""
    from flying import free_udp_port

    from gcs.server.station import Station
    from gcs.settings import Settings

    settings = Settings(connect=f"udpin:127.0.0.1:{free_udp_port()}", rest_host="127.0.0.2",
                        rest_port=_free_port(), record_dir=str(tmp_path), operator_token=TOKEN)
    with Station(settings, dashboard=False) as station:
        port = int(station.urls()["rest"].split(":")[2].split("/")[0])

        def get(host: str) -> int:
            with socket.create_connection(("127.0.0.2", port), timeout=5.0) as sock:
                sock.sendall(f"GET /api/health HTTP/1.1\r\nHost: {host}\r\n"
                             "Connection: close\r\n\r\n".encode())
                return _read_response(sock)[0]

        assert get(f"127.0.0.2:{port}") == 200
        assert get(f"localhost:{port}") == 200
        assert get(f"127.0.0.3:{port}") == 400
