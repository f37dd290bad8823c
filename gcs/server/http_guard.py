"""The guards in front of the station's HTTP servers: what a request must show before
any route, any body parser or the session sees it.

The REST API listens on 127.0.0.1, so its attackers are other users and programs on
this machine, and web pages in the operator's browser (DNS rebinding). Serving the
network, it stays there behind a TLS front (``gcs.server.front``); a request that came
through the front (``gcs.server.peers.peer_of``) is from the network, and rules 1-3
read "any route" for "operator routes": every request needs a viewer's or an
operator's token, and its lockout is counted by the network client's address.
``HttpGuard`` is an ASGI middleware; ``install`` puts it in front of a FastAPI app. Its
rules, in the order they are applied (thresholds in ``GuardLimits``):

1. **Host allow-list** (every request): the ``Host`` header must name 127.0.0.1,
   localhost, [::1] or the configured REST host, else 400. A rebound DNS name (a page at
   ``http://evil.example:8000`` resolving to 127.0.0.1) is refused before any route.
2. **Lockout** (operator routes): an address that sent ``failures`` (5) wrong tokens
   within ``window_s`` (60 s) is locked for ``lock_s`` (30 s), twice as long for each
   lock that follows (up to ``max_lock_s``, 15 min); while locked every operator request
   from it is 429 with ``Retry-After``, the right token too. All of 127.0.0.0/8 counts
   as one address (a local process can pick any source address in it). The dashboard's
   token gate applies the same ``GuardLimits`` through the same ``FailureLimiter``
   (``gcs.ui.controls.TokenGate``; the station shares one limiter between them): one
   lockout policy for the operator token wherever it is typed.
3. **Token before body** (operator routes): no ``Authorization`` header (or another
   scheme) is 401 with ``WWW-Authenticate: Bearer`` (the client has to authenticate);
   a Bearer token that is wrong is 403 (it did, and is refused) and counts towards the
   lockout; both before a byte of the body is read or parsed. Every wrong token is
   put on the session's operator log (``on_wrong_token``). A viewer's token on an
   operator route is 403 with that reason and counts for nothing (it is not a guess).
   Whose token it was (``gcs.server.users.Person``) and the network client are left in
   the scope (``gcs.person``, ``gcs.peer``) for the operator log.
4. **Body limit** (every request): more than ``max_body_bytes`` (16 KiB) is 413, from
   ``Content-Length`` before reading, and for a chunked body as soon as the limit is
   passed (the rest is not read; the connection is closed).
5. **JSON content type** (operator routes): a non-empty body must be
   ``application/json``, else 415.
6. **Strict JSON** (operator routes): a body that is not strict JSON (a syntax error,
   a duplicate key at any depth, NaN or Infinity, nested over 32 deep:
   ``gcs.server.strict_json.loads_strict``) is 422 before FastAPI parses it, so
   ``{"confirm": false, "confirm": true}`` can never mean true.
7. **No echo**: validation errors (422) carry type, location and message only (no
   ``input``, no ``ctx``), each string capped, at most 20 errors.

``is_allowed_host`` and ``is_allowed_origin`` take host names, so the dashboard's
websocket can check its ``Origin`` against the same list.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable, Iterable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.datastructures import Headers
from starlette.routing import BaseRoute, Match

from gcs.server.auth import (
    FORBIDDEN_DETAIL,
    TOKEN_REQUIRED,
    UNAUTHORIZED_DETAIL,
    VIEWER_CANNOT_ACT,
    bearer_token,
    check_token_strength,
    presents_bearer,
)
from gcs.server.peers import peer_of
from gcs.server.strict_json import StrictJSONError, loads_strict

if TYPE_CHECKING:
    from gcs.server.users import Credentials

log = logging.getLogger(__name__)

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
"""Host names every station server answers to."""

WILDCARD_HOSTS = ("0.0.0.0", "::", "")
MAX_ERRORS = 20
MAX_MESSAGE_CHARS = 200
MAX_LOC_CHARS = 64


# -- host names ------------------------------------------------------------------------------
def host_name(authority: str | None) -> str | None:
    """The host name of a ``Host`` header (``name``, ``name:port``, ``[v6]:port``),
    lower case and without brackets; None when it is missing or malformed."""
    if not authority or any(c.isspace() or c in "/@?#\\" for c in authority):
        return None
    if authority.startswith("["):
        name, sep, rest = authority[1:].partition("]")
        if not sep or (rest and not (rest.startswith(":") and rest[1:].isdigit())):
            return None
        try:
            ipaddress.IPv6Address(name)
        except ValueError:
            return None
    else:
        name, sep, port = authority.partition(":")
        if sep and not port.isdigit():
            return None
    return name.lower() or None


def allowed_host_names(*configured: str) -> frozenset[str]:
    """The loopback names plus each configured bind address or name. A wildcard bind
    (0.0.0.0, ::) cannot say which name clients use: this machine's host name is added,
    and other names need to be configured."""
    names = set(LOOPBACK_NAMES)
    for entry in configured:
        entry = entry.strip().lower()
        if entry in WILDCARD_HOSTS:
            names.add(socket.gethostname().lower())
        else:
            names.add(entry.strip("[]"))
    return frozenset(names)


def is_allowed_host(authority: str | None, allowed: Iterable[str]) -> bool:
    """True when a ``Host`` header names one of ``allowed`` (any port)."""
    name = host_name(authority)
    return name is not None and name in set(allowed)


def is_ip_literal(authority: str | None) -> bool:
    """True when a ``Host`` header names an IP address (a DNS rebinding attack needs a
    name: a client that typed an address is not one)."""
    name = host_name(authority)
    if name is None:
        return False
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


def is_allowed_origin(origin: str | None, allowed: Iterable[str]) -> bool:
    """True when an ``Origin`` header (``http://localhost:8080``) is a page served from
    one of ``allowed``; ``null`` and other schemes are refused."""
    if not origin:
        return False
    try:
        parts = urlsplit(origin)
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or parts.path or parts.query:
        return False
    return is_allowed_host(parts.netloc, allowed)


# -- wrong-token lockout ----------------------------------------------------------------------
@dataclass(frozen=True)
class GuardLimits:
    """The guards' thresholds (see the module docstring)."""

    max_body_bytes: int = 16 * 1024
    failures: int = 5
    window_s: float = 60.0
    lock_s: float = 30.0
    max_lock_s: float = 900.0
    forget_s: float = 3600.0
    """An address's lock count is forgotten after this long without a wrong token."""
    max_clients: int = 4096
    """Addresses tracked at once; the least recently seen is dropped first."""

    def __post_init__(self) -> None:
        if self.max_body_bytes < 1 or self.failures < 1 or self.max_clients < 1:
            raise ValueError("max_body_bytes, failures and max_clients must be positive")
        if not 0 < self.lock_s <= self.max_lock_s or not self.window_s > 0:
            raise ValueError("need 0 < lock_s <= max_lock_s and window_s > 0")


@dataclass
class _Client:
    failures: list[float]
    locked_until: float = -math.inf
    locks: int = 0
    last_failure: float = -math.inf


def client_key(host: str | None) -> str:
    """The address a lockout counts for: the client's, with every loopback address
    (127.0.0.0/8, ::1, ::ffff:127.x) as one."""
    if host is None:
        return "unknown"
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return host
    mapped = getattr(address, "ipv4_mapped", None)
    if address.is_loopback or (mapped is not None and mapped.is_loopback):
        return "loopback"
    return str(address)


class FailureLimiter:
    """Wrong operator tokens per client address, and the locks they earn (thread-safe:
    the REST server and the dashboard may share one). ``clock`` is seconds, monotonic."""

    def __init__(self, limits: GuardLimits | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limits = limits or GuardLimits()
        self._clock = clock
        self._clients: OrderedDict[str, _Client] = OrderedDict()
        self._lock = threading.Lock()

    def retry_after_s(self, key: str) -> float:
        """Seconds ``key`` stays locked; 0 when it may try a token."""
        with self._lock:
            client = self._clients.get(key)
            return 0.0 if client is None else max(0.0, client.locked_until - self._clock())

    def failed(self, key: str) -> float:
        """Count a wrong token from ``key``; the lock it earned (s), 0 if none."""
        limits = self.limits
        with self._lock:
            now = self._clock()
            client = self._clients.pop(key, None) or _Client([])
            self._clients[key] = client  # most recently seen last
            while len(self._clients) > limits.max_clients:
                self._clients.popitem(last=False)
            if now - client.last_failure > limits.forget_s:
                client.locks = 0
            client.last_failure = now
            client.failures = [t for t in client.failures if now - t < limits.window_s]
            client.failures.append(now)
            if len(client.failures) < limits.failures:
                return 0.0
            lock_s = min(limits.lock_s * 2.0 ** client.locks, limits.max_lock_s)
            client.locks += 1
            client.failures = []
            client.locked_until = now + lock_s
            return lock_s

    def failures(self, key: str) -> int:
        """Wrong tokens from ``key`` within the window that have not earned a lock yet."""
        with self._lock:
            client = self._clients.get(key)
            now = self._clock()
            return 0 if client is None else sum(
                1 for t in client.failures if now - t < self.limits.window_s)

    def succeeded(self, key: str) -> None:
        """The right token from ``key`` (not locked): its record is cleared."""
        with self._lock:
            self._clients.pop(key, None)

    def reset(self) -> None:
        with self._lock:
            self._clients.clear()


# -- error bodies ----------------------------------------------------------------------------
class ErrorBody(BaseModel):
    """A refusal: ``{"detail": "..."}``."""

    detail: str


class ValidationErrorItem(BaseModel):
    type: str
    loc: list[str | int]
    msg: str


class ValidationErrorBody(BaseModel):
    """A 422: what was wrong where, never the input itself."""

    detail: list[ValidationErrorItem]


def _cap(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "\u2026"


def sanitize_errors(errors: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """FastAPI's validation errors without ``input``, ``ctx`` or ``url``, each string
    capped (a location can hold a client's key), at most ``MAX_ERRORS``."""
    out = []
    for error in list(errors)[:MAX_ERRORS]:
        loc = [p if isinstance(p, int) and not isinstance(p, bool) else _cap(str(p), MAX_LOC_CHARS)
               for p in list(error.get("loc", ()))[:16]]
        out.append({"type": _cap(str(error.get("type", "invalid")), MAX_LOC_CHARS), "loc": loc,
                    "msg": _cap(str(error.get("msg", "")), MAX_MESSAGE_CHARS)})
    return out


def _describe(limits: GuardLimits) -> dict[str, str]:
    return {
        "host": "the Host header names no allowed host (127.0.0.1, localhost, [::1], the "
                "configured REST host)",
        "401": "no operator token: send 'Authorization: Bearer <token>' (checked before "
               "the body is read)",
        "403": "a wrong operator token (counts towards the lockout)",
        "413": f"the body is over {limits.max_body_bytes} bytes",
        "415": "a body that is not application/json",
        "422": "a malformed body or parameter: not strict JSON (syntax, a duplicate key, "
               "NaN, nested too deep) or not the schema; the input is never echoed",
        "429": f"locked after {limits.failures} wrong tokens within {limits.window_s:g} s: "
               "wait Retry-After seconds (the right token too)",
    }


def open_responses(limits: GuardLimits | None = None) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` the guard can add to any route."""
    text = _describe(limits or GuardLimits())
    return {400: {"model": ErrorBody, "description": text["host"]},
            413: {"model": ErrorBody, "description": text["413"]}}


def operator_responses(limits: GuardLimits | None = None) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` the guard can add to an operator route."""
    text = _describe(limits or GuardLimits())
    retry = {"Retry-After": {"description": "seconds until the address may try again",
                             "schema": {"type": "integer"}}}
    return {
        **open_responses(limits),
        401: {"model": ErrorBody, "description": text["401"],
              "headers": {"WWW-Authenticate": {"schema": {"type": "string"}}}},
        403: {"model": ErrorBody, "description": text["403"]},
        415: {"model": ErrorBody, "description": text["415"]},
        422: {"model": ValidationErrorBody, "description": text["422"]},
        429: {"model": ErrorBody, "description": text["429"], "headers": retry},
    }


# -- the middleware --------------------------------------------------------------------------
_TOO_LARGE = object()


class HttpGuard:
    """ASGI middleware applying the rules of the module docstring. ``is_protected(scope)``
    says whether a request is for an operator route; ``credentials`` (``gcs.server.users``)
    which tokens are whose, else ``token`` is the one operator token."""

    def __init__(self, app: Callable[..., Awaitable[None]], *, token: str,
                 allowed_hosts: Iterable[str], is_protected: Callable[[Scope], bool],
                 limiter: FailureLimiter,
                 on_wrong_token: Callable[[str, str, float], None] | None = None,
                 credentials: Credentials | None = None) -> None:
        self.app = app
        self.on_wrong_token = on_wrong_token
        if credentials is None:
            from gcs.server.users import Credentials

            credentials = Credentials(check_token_strength(token))
        self.credentials = credentials
        self.allowed = frozenset(allowed_hosts)
        self.is_protected = is_protected
        self.limiter = limiter
        self.limits = limiter.limits
        self._hosts_logged: set[str] = set()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        peer = peer_of(scope.get("client"))  # through the TLS front: from the network
        if not (is_allowed_host(headers.get("host"), self.allowed)
                or (peer is not None and is_ip_literal(headers.get("host")))):
            self._log_host(headers.get("host"))
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            await self._refuse(send, 400, "the Host header names no host this server "
                               "answers to", close=True)
            return
        if scope["type"] == "websocket":
            if peer is not None:  # no route takes one; from the network, none is opened
                await send({"type": "websocket.close", "code": 1008})
                return
            await self.app(scope, receive, send)
            return
        if peer is not None:
            scope["gcs.peer"] = peer

        try:
            length = int(headers.get("content-length", "0"))
        except ValueError:
            length = -1
        chunked = "transfer-encoding" in headers
        max_bytes = self.limits.max_body_bytes
        unread = {"body": chunked or length != 0}

        async def refuse(status: int, detail: Any, extra: Mapping[str, str] | None = None
                         ) -> None:
            """Refuse, reading a small declared body first so the connection stays
            usable; a large or chunked body is left unread and the connection closed."""
            close = unread["body"]
            if close and not chunked and 0 < length <= max_bytes:
                drained = await _read_body(receive, max_bytes)
                if drained is None:
                    return  # the client went away
                close = drained is _TOO_LARGE
            await self._refuse(send, status, detail, extra, close=close)

        protected = self.is_protected(scope)
        if protected or peer is not None:  # an action; or any request from the network
            address = peer.address if peer is not None else (
                scope["client"][0] if scope.get("client") else None)
            key = client_key(address)
            wait_s = self.limiter.retry_after_s(key)
            if wait_s > 0:
                seconds = math.ceil(wait_s)
                await refuse(429, f"too many wrong operator tokens from this address: try "
                                  f"again in {seconds} s", {"retry-after": str(seconds)})
                return
            authorization = headers.get("authorization")
            person = self.credentials.identify(bearer_token(authorization))
            if person is None:
                if not presents_bearer(authorization):  # nothing guessed: authenticate
                    await refuse(401, UNAUTHORIZED_DETAIL if protected else TOKEN_REQUIRED,
                                 {"www-authenticate": "Bearer"})
                    return
                self._count_failure(key, f"{scope.get('method', '?')} {scope.get('path', '')}")
                await refuse(403, FORBIDDEN_DETAIL)
                return
            if protected and not person.can_act:  # a valid token, not a guess: not counted
                await refuse(403, VIEWER_CANNOT_ACT.format(who=person.describe()))
                return
            self.limiter.succeeded(key)
            scope["gcs.person"] = person

        if length < 0:
            await self._refuse(send, 400, "a malformed Content-Length", close=True)
            return
        if length > max_bytes:
            await self._refuse(send, 413, f"the body is over {max_bytes} bytes", close=True)
            return
        if not unread["body"]:
            await self.app(scope, receive, send)
            return
        body = await _read_body(receive, max_bytes)
        if body is None:  # the client went away
            return
        if body is _TOO_LARGE:
            await self._refuse(send, 413, f"the body is over {max_bytes} bytes", close=True)
            return
        unread["body"] = False
        if protected and body:
            if not _is_json(headers.get("content-type")):
                await refuse(415, "the body must be application/json")
                return
            try:
                loads_strict(body)
            except StrictJSONError as exc:
                loc: list[str | int] = ["body"] if exc.pos is None else ["body", exc.pos]
                await refuse(422, [{"type": exc.kind, "loc": loc, "msg": str(exc)}])
                return

        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if replayed:
                return await receive()  # the disconnect, when it comes
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    def _count_failure(self, key: str, what: str) -> None:
        lock_s = self.limiter.failed(key)
        if lock_s:
            log.warning("operator token: %d wrong tokens from %s within %g s; locked for %g s",
                        self.limits.failures, key, self.limits.window_s, lock_s)
        else:
            log.info("operator token: a wrong token from %s", key)
        if self.on_wrong_token is not None:
            try:
                self.on_wrong_token(key, what, lock_s)
            except Exception:  # the audit trail failed; the refusal stands regardless
                log.exception("recording a wrong operator token failed")

    def _log_host(self, host: str | None) -> None:
        name = (host or "")[:MAX_LOC_CHARS]
        if name not in self._hosts_logged and len(self._hosts_logged) < 64:
            self._hosts_logged.add(name)
            log.warning("refused a request for host %r (not in the allow-list: a DNS "
                        "rebinding page or a misconfigured client)", name)

    @staticmethod
    async def _refuse(send: Send, status: int, detail: Any,
                      extra: Mapping[str, str] | None = None, close: bool = False) -> None:
        response = JSONResponse({"detail": detail}, status_code=status, headers=dict(extra or {}))
        if close:  # the body was not read: do not let the client send the rest
            response.headers["connection"] = "close"
        await send({"type": "http.response.start", "status": status,
                    "headers": response.raw_headers})
        await send({"type": "http.response.body", "body": response.body})


async def _read_body(receive: Receive, limit: int) -> bytes | object | None:
    """The whole body, ``_TOO_LARGE`` as soon as it passes ``limit`` bytes (the rest is
    left unread), None if the client disconnected."""
    chunks, size = [], 0
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return None
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > limit:
            return _TOO_LARGE
        chunks.append(chunk)
        if not message.get("more_body", False):
            return b"".join(chunks)


def _is_json(content_type: str | None) -> bool:
    media = (content_type or "").split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/")
                                           and media.endswith("+json"))


# -- wiring ------------------------------------------------------------------------------------
def install(app: FastAPI, token: str, hosts: Iterable[str] = (), *,
            protected: Sequence[BaseRoute], limits: GuardLimits | None = None,
            limiter: FailureLimiter | None = None,
            on_wrong_token: Callable[[str, str, float], None] | None = None,
            credentials: Credentials | None = None) -> FailureLimiter:
    """Put ``HttpGuard`` in front of ``app``: allowed hosts are the loopback names and
    ``hosts``; operator routes are ``protected`` (a router's ``routes`` list, read at each
    request, so routes added to it later count). Validation errors are answered without
    echoing the input. ``limiter``: the lockout's (shared with the dashboard), else a new
    one with ``limits``; ``on_wrong_token(address, request, lock_s)`` hears each wrong
    token; ``credentials``: whose tokens are accepted (``gcs.server.users``; else
    ``token`` alone, an operator's). Returns the lockout's limiter."""
    limiter = limiter if limiter is not None else FailureLimiter(limits)

    def is_protected(scope: Scope) -> bool:
        return any(route.matches(scope)[0] is Match.FULL for route in protected)

    app.add_middleware(HttpGuard, token=token, allowed_hosts=allowed_host_names(*hosts),
                       is_protected=is_protected, limiter=limiter,
                       on_wrong_token=on_wrong_token, credentials=credentials)

    async def invalid_request(_request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": sanitize_errors(exc.errors())}, status_code=422)

    app.add_exception_handler(RequestValidationError, invalid_request)
    return limiter
