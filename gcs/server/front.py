"""The TLS front: how the station serves the network (observers, a second operator).

The REST API (uvicorn) and the dashboard (viser, whose websocket server takes no TLS
settings) keep listening on 127.0.0.1, on a port of their own. A ``TlsFront`` listens
on the network address instead, one per server, in its own thread and event loop:

1. It **peeks** at a new connection's first byte. A TLS handshake starts with 0x16;
   anything else is plain text, most likely ``http://``: it gets a clear ``400`` (this
   port speaks https only: the address to use) and is closed, so nothing in clear
   reaches the station, and the client learns why instead of seeing a reset.
2. It does the **TLS handshake** (``gcs.server.tls``: the operator's certificate or the
   station's self-signed one), TLS 1.2 or later.
3. With an ``admit`` policy (the dashboard's ``BrowserAdmission``), it reads the first
   request head and lets the policy answer it (a login page, a refusal, the page that
   sets the session cookie) or admit it. Without one (the REST API, whose guard checks
   every request itself: ``gcs.server.http_guard``) every connection is admitted.
4. An admitted connection is joined to the server behind on loopback and **bytes pass
   through** both ways unchanged, so viser's websocket works as it is. Before the first
   byte the front registers the local address of its loopback connection (what the
   server behind sees as the client) with the real client's address and, from the
   policy, the person (``gcs.server.peers``): ``peer_of(scope_client)`` is how the
   server behind knows the request came from the network, from whom and from where.
   A connection made to the server behind directly (not through a front) has no
   entry: it is a loopback client, served as on a loopback-only station.

Why a front and not uvicorn's own ``ssl_certfile``: one TLS implementation for both
servers; a plain-http request answered with a clear 400 on both (uvicorn's TLS
listener can only drop it); and the dashboard, which has no TLS of its own, needs the
front anyway. The cost is one loopback hop per connection: a keep-alive ``GET
/api/state`` through the front takes what it takes through uvicorn's own TLS
(``bench/tls.py``).
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import hmac
import html
import logging
import math
import socket
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

from gcs.server.http_guard import FailureLimiter, client_key, host_name
from gcs.server.peers import Peer, register, unregister
from gcs.server.users import Credentials, Person

log = logging.getLogger(__name__)

TLS_HANDSHAKE = 0x16
"""The first byte of every TLS connection (a handshake record)."""
MAX_HEAD_BYTES = 16 * 1024
HEAD_TIMEOUT_S = 10.0
HANDSHAKE_TIMEOUT_S = 10.0
MAX_CONNECTIONS = 512
CHUNK_BYTES = 64 * 1024


# -- request heads and answers --------------------------------------------------------------
@dataclass(frozen=True)
class RequestHead:
    """The first request of a connection, as the front read it."""

    method: str
    target: str
    headers: tuple[tuple[str, str], ...]

    def header(self, name: str) -> str | None:
        name = name.lower()
        return next((v for k, v in self.headers if k.lower() == name), None)

    @property
    def path(self) -> str:
        return urlsplit(self.target).path or "/"

    @property
    def query(self) -> list[tuple[str, str]]:
        return parse_qsl(urlsplit(self.target).query, keep_blank_values=True)

    @property
    def is_websocket(self) -> bool:
        return (self.header("upgrade") or "").lower() == "websocket"


def parse_head(raw: bytes) -> RequestHead | None:
    """A request head (up to and without the blank line); None when it is not HTTP/1."""
    try:
        text = raw.decode("latin-1")
    except UnicodeDecodeError:  # latin-1 decodes any byte; kept for clarity
        return None
    lines = text.split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
        return None
    headers = []
    for line in lines[1:]:
        name, sep, value = line.partition(":")
        if not sep or not name or name != name.strip():
            return None
        headers.append((name, value.strip()))
    return RequestHead(parts[0], parts[1], tuple(headers))


@dataclass(frozen=True)
class Answer:
    """A response the front gives itself (the connection is closed after it)."""

    status: int
    reason: str
    body: str
    content_type: str = "text/plain; charset=utf-8"
    headers: tuple[tuple[str, str], ...] = ()

    def encode(self) -> bytes:
        body = self.body.encode("utf-8")
        lines = [f"HTTP/1.1 {self.status} {self.reason}", f"Content-Type: {self.content_type}",
                 f"Content-Length: {len(body)}", "Connection: close", "Cache-Control: no-store",
                 "X-Content-Type-Options: nosniff", "Referrer-Policy: no-referrer",
                 *(f"{k}: {v}" for k, v in self.headers)]
        return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1") + body


@dataclass(frozen=True)
class Admit:
    """Join the connection to the server behind, as ``person``."""

    person: Person | None = None


def plain_http_answer(host_header: str | None, default_host: str, port: int) -> Answer:
    """The 400 for plain text on a TLS port, naming the address to use."""
    name = host_name(host_header) if host_header else None
    host = name or default_host
    if ":" in host:
        host = f"[{host}]"
    url = f"https://{host}:{port}/"
    return Answer(400, "Bad Request",
                  f"this port speaks https only: use {url}\n"
                  "(plain http would carry the token and the telemetry in clear over the "
                  "network; nothing sent here was passed on)\n")


# -- the front ----------------------------------------------------------------------------
class TlsFront:
    """TLS on ``host:port`` in front of a server on ``127.0.0.1:target_port`` (module
    docstring). ``start()`` binds (OSError if the address is taken) and returns self;
    ``address``: where it listens; ``stop()`` closes the listener and every connection."""

    def __init__(self, host: str, port: int, target_port: int, context: ssl.SSLContext,
                 *, admit: Callable[[RequestHead, tuple[str, int]], Admit | Answer] | None
                 = None, name: str = "front") -> None:
        self.host = host
        self.port = int(port)
        self.target = ("127.0.0.1", int(target_port))
        self.context = context
        self.admit = admit
        self.name = name
        self.refused_plain = 0
        self.handshake_failures = 0
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._tasks: set[asyncio.Task] = set()
        self._ready = threading.Event()

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("the front is not started")
        host, port = self._sock.getsockname()[:2]
        return host, port

    def url(self) -> str:
        host, port = self.address
        if host in ("0.0.0.0", "::"):
            host = socket.gethostname()
        return f"https://[{host}]:{port}" if ":" in host else f"https://{host}:{port}"

    def start(self) -> TlsFront:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        self._sock = socket.create_server((self.host, self.port), family=family, backlog=128)
        self._sock.setblocking(False)
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-tls",
                                        daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            raise RuntimeError(f"the TLS front on {self.host}:{self.port} did not start")
        return self

    def stop(self) -> None:
        loop = self._loop
        if loop is not None and self._thread is not None:
            loop.call_soon_threadsafe(self._shutdown)
            self._thread.join(timeout=5.0)
        self._loop = self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _shutdown(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        assert self._loop is not None
        self._loop.stop()

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        accept = loop.create_task(self._accept())
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            accept.cancel()
            pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for task in pending:
                task.cancel()
            loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.close()

    async def _accept(self) -> None:
        loop = asyncio.get_running_loop()
        assert self._sock is not None
        while True:
            try:
                conn, addr = await loop.sock_accept(self._sock)
            except asyncio.CancelledError:
                raise
            except OSError as exc:  # out of descriptors, say: keep listening
                log.warning("%s: accept failed: %s", self.name, exc)
                await asyncio.sleep(0.1)
                continue
            if len(self._tasks) >= MAX_CONNECTIONS:
                conn.close()
                continue
            conn.setblocking(False)
            # asyncio sets TCP_NODELAY only on sockets it made itself: without it the
            # response's second small write waits for the client's delayed ACK (40 ms)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            task = loop.create_task(self._serve(conn, (addr[0], addr[1])))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _serve(self, conn: socket.socket, peer: tuple[str, int]) -> None:
        try:
            first = await asyncio.wait_for(_peek(conn), HANDSHAKE_TIMEOUT_S)
        except (TimeoutError, OSError):
            conn.close()
            return
        if not first:
            conn.close()
            return
        if first[0] != TLS_HANDSHAKE:
            await self._refuse_plain(conn)
            return
        loop = asyncio.get_running_loop()
        reader = asyncio.StreamReader(limit=MAX_HEAD_BYTES, loop=loop)
        try:
            transport, protocol = await loop.connect_accepted_socket(
                lambda: asyncio.StreamReaderProtocol(reader, loop=loop), conn,
                ssl=self.context, ssl_handshake_timeout=HANDSHAKE_TIMEOUT_S)
        except (OSError, ssl.SSLError, TimeoutError, ConnectionError) as exc:
            self.handshake_failures += 1
            log.info("%s: TLS handshake with %s failed: %s", self.name, peer[0], exc)
            conn.close()
            return
        writer = asyncio.StreamWriter(transport, protocol, reader, loop)
        try:
            await self._forward(reader, writer, peer)
        except (OSError, ssl.SSLError, ConnectionError, asyncio.IncompleteReadError,
                TimeoutError, asyncio.LimitOverrunError, ValueError):
            pass
        finally:
            writer.close()

    async def _refuse_plain(self, conn: socket.socket) -> None:
        self.refused_plain += 1
        loop = asyncio.get_running_loop()
        reader = asyncio.StreamReader(limit=MAX_HEAD_BYTES, loop=loop)
        try:
            transport, protocol = await loop.connect_accepted_socket(
                lambda: asyncio.StreamReaderProtocol(reader, loop=loop), conn)
        except OSError:
            conn.close()
            return
        writer = asyncio.StreamWriter(transport, protocol, reader, loop)
        try:
            raw = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 2.0)
            head = parse_head(raw[:-4])
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError,
                OSError, ValueError):
            head = None
        answer = plain_http_answer(head.header("host") if head else None,
                                   self.address[0], self.address[1])
        try:
            writer.write(answer.encode())
            await asyncio.wait_for(writer.drain(), 2.0)
        except (OSError, TimeoutError):
            pass
        writer.close()

    async def _forward(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                       peer: tuple[str, int]) -> None:
        first = b""
        person = None
        if self.admit is not None:
            try:
                raw = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HEAD_TIMEOUT_S)
            except asyncio.LimitOverrunError:
                writer.write(Answer(431, "Request Header Fields Too Large",
                                    "the request head is too large\n").encode())
                await writer.drain()
                return
            head = parse_head(raw[:-4])
            if head is None:
                writer.write(Answer(400, "Bad Request", "not an HTTP/1.1 request\n").encode())
                await writer.drain()
                return
            verdict = self.admit(head, peer)
            if isinstance(verdict, Answer):
                writer.write(verdict.encode())
                await writer.drain()
                return
            person = verdict.person
            first = raw
        back_reader, back_writer = await asyncio.open_connection(*self.target)
        local = back_writer.get_extra_info("sockname")
        key = register(local, Peer(peer[0], peer[1], person))
        try:
            if first:
                back_writer.write(first)
            await _pump_both(reader, writer, back_reader, back_writer)
        finally:
            unregister(key)
            back_writer.close()


async def _peek(conn: socket.socket) -> bytes:
    """The connection's first byte, left in the socket (b"": it closed)."""
    loop = asyncio.get_running_loop()
    while True:
        try:
            return conn.recv(1, socket.MSG_PEEK)
        except BlockingIOError:
            ready = loop.create_future()
            loop.add_reader(conn.fileno(), _settle, ready)
            try:
                await ready
            finally:
                loop.remove_reader(conn.fileno())


def _settle(future: asyncio.Future) -> None:
    if not future.done():
        future.set_result(None)


async def _pump_both(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                     back_reader: asyncio.StreamReader,
                     back_writer: asyncio.StreamWriter) -> None:
    """Bytes both ways until the server behind closes, or the client does and the server
    has answered (a client's end of sending is passed on as a half-close)."""

    async def copy(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
        while True:
            data = await src.read(CHUNK_BYTES)
            if not data:
                return
            dst.write(data)
            await dst.drain()

    upstream = asyncio.ensure_future(copy(reader, back_writer))
    downstream = asyncio.ensure_future(copy(back_reader, writer))
    try:
        done, _ = await asyncio.wait({upstream, downstream},
                                     return_when=asyncio.FIRST_COMPLETED)
        if upstream in done and upstream.exception() is None:
            if back_writer.can_write_eof():
                back_writer.write_eof()
            await downstream
    finally:
        for task in (upstream, downstream):
            task.cancel()
        await asyncio.gather(upstream, downstream, return_exceptions=True)


# -- the dashboard's admission: a token once, then a cookie -----------------------------
COOKIE_NAME = "gcs_session"
COOKIE_LIFETIME_S = 24 * 3600.0
"""A browser stays admitted for a flight-test day, across station restarts."""

_PAGE = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width,initial-scale=1">{head}
<title>gcs station</title><style>body{{font-family:system-ui,sans-serif;max-width:36em;
margin:3em auto;padding:0 1em;color:#212529}}input{{font:inherit;width:100%;padding:.4em;
box-sizing:border-box}}button{{font:inherit;margin-top:.6em;padding:.4em 1.2em}}
.why{{color:#c92a2a}}</style></head><body><h1>gcs station</h1>{body}</body></html>"""


def _page(body: str, head: str = "") -> str:
    return _PAGE.format(head=head, body=body)


@dataclass
class BrowserAdmission:
    """Who may open the dashboard from the network (``TlsFront``'s ``admit``).

    - ``?token=<token>`` (the link handed to an observer, or the form below): a viewer
      or operator token answers with a page that sets the session cookie and moves on to
      the same address without the token (the token leaves the address bar; a page, not
      a redirect, because a browser withholds a ``SameSite=Strict`` cookie from a
      redirect that a link on another site started); a wrong one is 403, counted by the
      station's wrong-token lockout (``FailureLimiter``, shared with the REST API and
      the dashboard's own token field), and locked out as there (429, ``Retry-After``).
    - the cookie (``Secure; HttpOnly; SameSite=Strict``) on every later request, the
      websocket's upgrade too: ``<key>.<issued>.<HMAC>``, HMAC-SHA256 under the station's
      cookie key over the person's key, the time issued and their token's digest, so a
      removed person or a replaced token ends their cookies, and it lasts
      ``COOKIE_LIFETIME_S``;
    - ``Authorization: Bearer <token>`` instead (a script's websocket client).

    Anything else is a 401 page with a token field. The front reads a connection's
    first request only; viser's server answers one request per connection and closes
    it (or upgrades it to the websocket), so every request of the dashboard is one
    that this policy admitted. A websocket upgrade's ``Origin``,
    when sent, must be the page's own (``https://`` and the same ``Host``), so no other
    site's page can open it even with the cookie."""

    credentials: Credentials
    limiter: FailureLimiter
    cookie_key: bytes
    on_wrong_token: Callable[[str, str, float], None] | None = None
    clock: Callable[[], float] = time.time
    lifetime_s: float = COOKIE_LIFETIME_S

    def __call__(self, head: RequestHead, peer: tuple[str, int]) -> Admit | Answer:
        key = client_key(peer[0])
        wait_s = self.limiter.retry_after_s(key)
        if wait_s > 0:
            seconds = math.ceil(wait_s)
            return Answer(429, "Too Many Requests",
                          f"too many wrong tokens from this address: try again in "
                          f"{seconds} s\n", headers=(("Retry-After", str(seconds)),))
        if head.is_websocket:
            origin = head.header("origin")
            if origin is not None and origin != f"https://{head.header('host')}":
                return Answer(403, "Forbidden", "a websocket from a page served elsewhere\n")
        query = head.query
        offered = [v for k, v in query if k == "token"]
        authorization = head.header("authorization") or ""
        scheme, _, bearer = authorization.partition(" ")
        if scheme.lower() == "bearer" and bearer.strip():
            offered.append(bearer.strip())
        if offered:
            person = self.credentials.identify(offered[-1])
            if person is None:
                return self._wrong(key, head)
            self.limiter.succeeded(key)
            if head.is_websocket or not any(k == "token" for k, _ in query):
                return Admit(person)
            rest = urlencode([(k, v) for k, v in query if k != "token"])
            where = head.path + (f"?{rest}" if rest else "")
            cookie = (f"{COOKIE_NAME}={self.cookie_for(person)}; Path=/; Max-Age="
                      f"{int(self.lifetime_s)}; Secure; HttpOnly; SameSite=Strict")
            target = html.escape(where, quote=True)
            return Answer(200, "OK", _page(
                f"<p>Welcome, {html.escape(person.describe())}: opening the dashboard…</p>"
                f'<p><a href="{target}">Open it</a> if it does not open by itself.</p>'
                f"<script>location.replace({_js_string(where)})</script>",
                head=f'<meta http-equiv="refresh" content="0;url={target}">'),
                "text/html; charset=utf-8", (("Set-Cookie", cookie),))
        person = self.person_of_cookie(head.header("cookie"))
        if person is not None:
            return Admit(person)
        if head.is_websocket:
            return Answer(401, "Unauthorized", "a token is needed: open the dashboard's "
                          "address with ?token=<your token> first\n")
        return Answer(401, "Unauthorized", _page(
            "<p>This station's dashboard needs a token: the one you were given (a viewer "
            "token to watch, an operator token to act). Open the link you were given, or "
            "paste the token here.</p>"
            f'<form method="get" action="{html.escape(head.path, quote=True)}">'
            '<label for="token">Token</label><input id="token" name="token" type="password" '
            'autocomplete="off" autofocus><button type="submit">Open</button></form>'),
            "text/html; charset=utf-8")

    def _wrong(self, key: str, head: RequestHead) -> Answer:
        lock_s = self.limiter.failed(key)
        if self.on_wrong_token is not None:
            try:
                self.on_wrong_token(key, f"{head.method} {head.path}", lock_s)
            except Exception:  # the audit trail failed; the refusal stands regardless
                log.exception("recording a wrong token failed")
        locked = (f" This address is locked out for {lock_s:.0f} s." if lock_s else "")
        return Answer(403, "Forbidden", _page(
            f'<p class="why">Wrong token: this one is refused (wrong tokens count towards '
            f"a lockout).{locked}</p>"
            f'<p><a href="{html.escape(head.path, quote=True)}">Try again</a></p>'),
            "text/html; charset=utf-8")

    def _mac(self, key: str, issued: int, digest: str) -> str:
        return hmac.new(self.cookie_key, f"{key}|{issued}|{digest}".encode(),
                        hashlib.sha256).hexdigest()

    def cookie_for(self, person: Person) -> str:
        """The session cookie's value for ``person`` (issued now)."""
        key = self.credentials.key_of(person)
        found = self.credentials.by_key(key)
        if found is None:
            raise ValueError(f"{person.describe()} has no token")
        issued = int(self.clock())
        name = base64.urlsafe_b64encode(key.encode()).decode().rstrip("=")
        return f"{name}.{issued}.{self._mac(key, issued, found[1])}"

    def person_of_cookie(self, header: str | None) -> Person | None:
        """The person a ``Cookie`` header's session cookie names, if it is valid now."""
        if not header:
            return None
        try:
            morsel = SimpleCookie(header).get(COOKIE_NAME)
        except CookieError:
            return None
        if morsel is None:
            return None
        try:
            name, issued_text, mac = morsel.value.split(".")
            key = base64.urlsafe_b64decode(name + "=" * (-len(name) % 4)).decode()
            issued = int(issued_text)
        except (ValueError, UnicodeDecodeError):
            return None
        if not 0 <= self.clock() - issued <= self.lifetime_s:
            return None
        found = self.credentials.by_key(key)
        if found is None:
            return None
        person, digest = found
        return person if hmac.compare_digest(mac, self._mac(key, issued, digest)) else None


def _js_string(text: str) -> str:
    """``text`` as a JavaScript string literal safe inside a <script> element."""
    out = ['"']
    for c in text:
        out.append(c if c.isalnum() or c in "/?=&.-_~%" else f"\\u{ord(c):04x}")
    out.append('"')
    return "".join(out)


def cookie_key(path: Any) -> bytes:
    """The station's cookie key, kept in ``path`` (made once, readable by its owner)."""
    import os
    from pathlib import Path

    path = Path(path)
    try:
        data = path.read_bytes()
        if len(data) >= 32:
            return data
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    data = os.urandom(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)
    return data

