"""The dashboard's Host and Origin checks, in front of viser's own server.

The dashboard is a web page whose websocket carries the live state and the operator's
controls. Any other page the operator opens could open that websocket too (a browser
sends the page's ``Origin`` and lets the server decide), and a rebound DNS name could
fetch the page itself. So every request viser's server answers must name an allowed
host (``Host``: the loopback names and the configured bind address, as the REST API's
``gcs.server.http_guard``), and a websocket opened from a page must come from one
(``Origin``); a request without ``Origin`` is not from a page (a script on this
machine, which the token still gates) and passes. Refusals are 403 and logged.

A connection that a TLS front made (``gcs.server.front``: a browser on the network)
was admitted there, with its own checks (a token or the session cookie, and a
websocket's ``Origin`` the page's own), and passes. Who it is (``current_peer()``) is
known to viser's connect callbacks, which run in the connection's handler: the
dashboard names each tab after the person and the address behind it.

viser 1.1 has no hook for this: it calls ``websockets.asyncio.server.serve`` with its
own ``process_request``. ``install`` gives viser's server module a view of the
websockets package whose ``serve`` puts the check in front of viser's, for viser's
server alone; everything else in the package is the package itself.
"""

from __future__ import annotations

import contextvars
import http
import logging
import threading
from typing import Any

from gcs.server.http_guard import allowed_host_names, is_allowed_host, is_allowed_origin
from gcs.server.peers import Peer, peer_of

log = logging.getLogger(__name__)

_installed = threading.Lock()
_done = False
_peer: contextvars.ContextVar[Peer | None] = contextvars.ContextVar("gcs_peer", default=None)


def current_peer() -> Peer | None:
    """The network client of the connection being handled (None: a loopback one)."""
    return _peer.get()


class _View:
    """A module as it is, but for the attributes given."""

    def __init__(self, module: Any, **overrides: Any) -> None:
        self._module = module
        self.__dict__.update(overrides)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)


def refusal(headers: Any, allowed: frozenset[str]) -> str | None:
    """Why a request with these headers is refused (None: it is not): a ``Host`` not
    in ``allowed``, or a websocket upgrade from a page served elsewhere."""
    if not is_allowed_host(headers.get("Host"), allowed):
        return "host not allowed"
    origin = headers.get("Origin")
    upgrade = (headers.get("Upgrade") or "").lower() == "websocket"
    if upgrade and origin is not None and not is_allowed_origin(origin, allowed):
        return "websocket from a page served elsewhere"
    return None


def guarded_serve(serve: Any) -> Any:
    """``serve`` (websockets' asyncio server) with ``refusal`` in front of the caller's
    ``process_request``; the allowed names follow from the bind address."""

    def wrapped(handler: Any, host: Any = None, port: Any = None, *args: Any,
                process_request: Any = None, **kwargs: Any) -> Any:
        allowed = allowed_host_names(str(host or "127.0.0.1"))

        def check(connection: Any, request: Any) -> Any:
            if peer_of(connection.remote_address) is not None:  # admitted by its front
                return None if process_request is None else process_request(connection,
                                                                            request)
            why = refusal(request.headers, allowed)
            if why is not None:
                log.warning("dashboard: refused a request (%s): Host %r, Origin %r", why,
                            request.headers.get("Host"), request.headers.get("Origin"))
                return connection.respond(http.HTTPStatus.FORBIDDEN, f"forbidden: {why}\n")
            return None if process_request is None else process_request(connection, request)

        async def identified(connection: Any) -> Any:
            token = _peer.set(peer_of(connection.remote_address))
            try:
                return await handler(connection)
            finally:
                _peer.reset(token)

        return serve(identified, host, port, *args, process_request=check, **kwargs)

    return wrapped


class _LeftBeforeItsRequest(logging.Filter):
    """websockets logs, with its traceback, every connection that closed before it sent
    a request: a browser's spare connection (Chromium opens one ahead and drops it
    unused), a port check. Nothing failed: one line at debug level instead."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() != "opening handshake failed" or not record.exc_info:
            return True
        exc = record.exc_info[1]
        if isinstance(getattr(exc, "__cause__", None), EOFError | ConnectionError):
            log.debug("dashboard: a connection closed before its request (%s)", exc)
            return False
        return True


def install() -> None:
    """Put the checks in front of viser's server (once per process; idempotent)."""
    global _done
    with _installed:
        if _done:
            return
        import websockets
        import websockets.asyncio.server
        from viser.infra import _infra

        logging.getLogger("websockets.server").addFilter(_LeftBeforeItsRequest())

        server = websockets.asyncio.server
        _infra.websockets = _View(
            websockets, asyncio=_View(websockets.asyncio, server=_View(
                server, serve=guarded_serve(server.serve))))
        _done = True
