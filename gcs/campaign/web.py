"""The sessions page over HTTP: ``campaign_app`` (FastAPI), served alone by ``gcs
campaign DIR`` or mounted beside the station's REST API (``mount``).

Open (read-only; the server binds 127.0.0.1):

- ``GET /``: the page (``static/``: plain HTML, CSS and JavaScript of the package, no
  CDN: it works offline);
- ``GET /api/flights[?rescan=1]``: every flight's row (``gcs.campaign.listing``), the
  progress, the fleet summary's flags, the vehicles and terms; ``rescan=1`` looks at
  the folder again (what a page load does);
- ``GET /api/progress``: the progress alone (polled while the work runs);
- ``GET /api/compare?ids=a,b``: every term of those flights, a picture each;
- ``GET /api/trend?term=Br[&vehicle=v03]``: one term across the flights (a vehicle's,
  or all) over time, with the flags of that term;
- ``GET /api/table.csv``, ``/api/table.parquet`` (``?ids=`` for some): the fleet's
  table of the estimated flights (``gcs.fleet.table``, as ``gcs fleet`` writes it);
- ``GET /flight/{id}``: a session's report (made on the cluster, cached), a log's page
  (``gcs.campaign.pages``); ``/flight/{id}/estimate``: a session's offline estimate.

Operator (``Authorization: Bearer <token>``, the station's operator token and its
wrong-token lockout, ``gcs.server.http_guard.FailureLimiter``):

- ``POST /api/upload?vehicle=v03&name=flight.tlog``: the log as the body
  (``application/octet-stream``), checked and stored as ``gcs.campaign.upload`` says;
  200 with where it is, else the refusal's status with ``{"detail": why}``.

Every request: 400 for a ``Host`` other than 127.0.0.1, localhost, [::1] or the
configured host (DNS rebinding), 413 for a body over 16 KiB except an upload's. Every
page: a Content-Security-Policy allowing this server's own scripts only.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import hmac
import io
import threading
from collections.abc import Callable, Iterable
from importlib import resources
from typing import Any

from fastapi import FastAPI, Query, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response

from gcs.campaign import views
from gcs.campaign.engine import REPORT_TIMEOUT_S, Campaign, CampaignError
from gcs.campaign.pages import flight_page
from gcs.campaign.upload import (
    DEFAULT_MAX_BYTES,
    Receiver,
    UploadError,
    check_destination,
    check_names,
)
from gcs.server import http_guard
from gcs.server.auth import (
    FORBIDDEN_DETAIL,
    UNAUTHORIZED_DETAIL,
    bearer_token,
    check_token_strength,
    presents_bearer,
)
from gcs.server.strict_json import strict_json

MAX_BODY_BYTES = 16 * 1024
"""Any request but an upload: a larger body is refused before it is read."""
CHECK_TIMEOUT_S = 120.0
STATIC = {"campaign.js": "text/javascript", "campaign.css": "text/css"}
CSP = ("default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
       "script-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'self'")


def _static(name: str) -> bytes:
    return (resources.files("gcs.campaign") / "static" / name).read_bytes()


def _json(doc: Any, status_code: int = 200) -> JSONResponse:
    return JSONResponse(strict_json(doc), status_code=status_code)


def _refuse(status: int, detail: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=status, headers=headers)


class _Guard:
    """ASGI middleware: the Host allow-list, the small-body limit, the page's headers."""

    def __init__(self, app: Callable, *, allowed: frozenset[str], upload_path: str) -> None:
        self.app = app
        self.allowed = allowed
        self.upload_path = upload_path

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict((k.decode("latin-1"), v.decode("latin-1"))
                       for k, v in scope.get("headers") or ())
        if not http_guard.is_allowed_host(headers.get("host"), self.allowed):
            await _refuse(400, "the Host header names no host this server answers to",
                          {"connection": "close"})(scope, receive, send)
            return
        from starlette._utils import get_route_path

        is_upload = get_route_path(scope) == self.upload_path
        length = headers.get("content-length", "0")
        if not is_upload and (not length.isdigit() or int(length) > MAX_BODY_BYTES
                              or "transfer-encoding" in headers):
            await _refuse(413, f"the body is over {MAX_BODY_BYTES} bytes",
                          {"connection": "close"})(scope, receive, send)
            return

        async def send_with_headers(message: dict) -> None:
            if message["type"] == "http.response.start":
                extra = [(b"content-security-policy", CSP.encode()),
                         (b"x-content-type-options", b"nosniff"),
                         (b"referrer-policy", b"no-referrer")]
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def campaign_app(campaign: Campaign, operator_token: str, *, hosts: Iterable[str] = (),
                 limiter: http_guard.FailureLimiter | None = None,
                 max_upload_bytes: int = DEFAULT_MAX_BYTES, title: str = "gcs campaign",
                 start: bool = True) -> FastAPI:
    """The sessions page over ``campaign``. ``operator_token`` unlocks uploads;
    ``limiter``: the wrong-token lockout (the station's, shared with its REST API and
    dashboard; else a new one); ``start``: start the campaign now (else at the first
    request: a station whose page nobody opens spends nothing on it)."""
    expected = check_token_strength(operator_token).encode()
    limiter = limiter or http_guard.FailureLimiter()
    app = FastAPI(title=title, docs_url=None, redoc_url=None, openapi_url=None)
    started = threading.Lock()
    state = {"started": False}

    def ready() -> Campaign:
        if not state["started"]:
            with started:
                if not state["started"]:
                    campaign.start()
                    state["started"] = True
        return campaign

    if start:
        ready()
    app.state.campaign = campaign
    app.state.close = lambda: campaign.close() if state["started"] else None

    @app.get("/", response_class=HTMLResponse)
    def page() -> Response:
        ready()
        return Response(_static("index.html"), media_type="text/html; charset=utf-8",
                        headers={"cache-control": "no-cache"})

    @app.get("/favicon.ico")
    def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/static/{name}")
    def static(name: str) -> Response:
        kind = STATIC.get(name)  # a fixed list: a URL never names a file of its own
        if kind is None:
            return _refuse(404, "no such file")
        return Response(_static(name), media_type=f"{kind}; charset=utf-8",
                        headers={"cache-control": "no-cache"})

    @app.get("/api/flights")
    def flights(rescan: bool = False) -> JSONResponse:
        c = ready()
        if rescan:
            c.request_scan()
        doc = c.snapshot()
        doc["max_upload_bytes"] = max_upload_bytes
        doc["title"] = title
        return _json(doc)

    @app.get("/api/progress")
    def progress() -> JSONResponse:
        return _json(ready().progress())

    def rows_of(ids: str | None) -> list[dict[str, Any]]:
        wanted = [i for i in (ids or "").split(",") if i]
        by_id = {r["id"]: r for r in ready().snapshot()["flights"]}
        return [by_id[i] for i in wanted if i in by_id]

    @app.get("/api/compare")
    def compare(ids: str = Query(..., max_length=4000)) -> JSONResponse:
        rows = rows_of(ids)
        if not rows:
            return _refuse(404, "none of those flights is in the campaign")
        return _json(views.compare(rows))

    @app.get("/api/trend")
    def trend(term: str = Query(..., max_length=16),
              vehicle: str | None = Query(None, max_length=64),
              width: int = Query(960, ge=320, le=2000)) -> JSONResponse:
        snap = ready().snapshot()
        rows = [r for r in snap["flights"] if vehicle in (None, "", r["vehicle"])]
        return _json(views.trend(rows, term, snap["flags"], width=width))

    def table_rows(ids: str | None) -> list[dict[str, Any]]:
        wanted = {i for i in (ids or "").split(",") if i} or None
        return ready().rows(wanted)

    @app.get("/api/table.parquet")
    def table_parquet(ids: str | None = Query(None, max_length=20000)) -> Response:
        import pyarrow.parquet

        from gcs.fleet import table

        buf = io.BytesIO()
        pyarrow.parquet.write_table(table(table_rows(ids)), buf)
        return Response(buf.getvalue(), media_type="application/vnd.apache.parquet",
                        headers={"content-disposition": "attachment; filename=campaign.parquet"})

    @app.get("/api/table.csv")
    def table_csv(ids: str | None = Query(None, max_length=20000)) -> Response:
        import pyarrow.csv

        from gcs.fleet import table

        buf = io.BytesIO()
        pyarrow.csv.write_csv(table(table_rows(ids)), buf)
        return Response(buf.getvalue(), media_type="text/csv; charset=utf-8",
                        headers={"content-disposition": "attachment; filename=campaign.csv"})

    def find(flight_id: str) -> dict[str, Any] | None:
        return next((r for r in ready().snapshot()["flights"] if r["id"] == flight_id), None)

    def not_found(text: str, status: int = 404) -> HTMLResponse:
        return HTMLResponse(f"<!doctype html><meta charset='utf-8'><title>{status}</title>"
                            f"<p>{text}</p><p><a href='../'>← all flights</a></p>",
                            status_code=status)

    @app.get("/flight/{flight_id}", response_class=HTMLResponse)
    async def flight(flight_id: str) -> Response:
        # the event loop is the station's REST API's too: the reading is done on a thread
        row = await asyncio.to_thread(find, flight_id)
        if row is None:
            return not_found("No flight of that id in the campaign.")
        if row["kind"] != "session":
            page = await asyncio.to_thread(
                lambda: flight_page(row, campaign.record(flight_id)))
            return HTMLResponse(page)
        try:
            future = campaign.report(flight_id)
            path = await asyncio.wait_for(asyncio.wrap_future(future), REPORT_TIMEOUT_S)
        except (CampaignError, TimeoutError) as exc:
            return not_found(f"The session's report cannot be made now: {exc}", 503)
        except Exception as exc:  # the report failed on the worker: say so
            return not_found(f"The session's report failed: {type(exc).__name__}: {exc}", 500)
        return FileResponse(path, media_type="text/html; charset=utf-8")

    @app.get("/flight/{flight_id}/estimate", response_class=HTMLResponse)
    def flight_estimate(flight_id: str) -> Response:
        row = find(flight_id)
        if row is None:
            return not_found("No flight of that id in the campaign.")
        return HTMLResponse(flight_page(row, campaign.record(flight_id), back="../../"))

    @app.post("/api/upload")
    async def upload(request: Request, vehicle: str | None = Query(None, max_length=200),
                     name: str | None = Query(None, max_length=400)) -> JSONResponse:
        key = http_guard.client_key(request.client.host if request.client else None)
        wait_s = limiter.retry_after_s(key)
        if wait_s > 0:
            seconds = int(wait_s) + 1
            return _refuse(429, f"too many wrong operator tokens from this address: try "
                                f"again in {seconds} s", {"retry-after": str(seconds),
                                                          "connection": "close"})
        authorization = request.headers.get("authorization")
        if not hmac.compare_digest((bearer_token(authorization) or "").encode(), expected):
            if not presents_bearer(authorization):
                return _refuse(401, UNAUTHORIZED_DETAIL, {"www-authenticate": "Bearer",
                                                          "connection": "close"})
            limiter.failed(key)
            return _refuse(403, FORBIDDEN_DETAIL, {"connection": "close"})
        limiter.succeeded(key)
        c = ready()
        try:
            vehicle, name = check_names(vehicle, name)
            check_destination(c.folder, vehicle)
            length = request.headers.get("content-length")
            if length is not None and (not length.isdigit() or int(length) > max_upload_bytes):
                raise UploadError(413, f"the file is over the upload limit of "
                                       f"{max_upload_bytes / 1e6:.0f} MB: nothing was kept")
            with Receiver(c.folder, max_upload_bytes) as received:
                await received.receive(request.stream())
                suffix = received.kind()
                held = await asyncio.to_thread(c.holding, received.digest)
                if held is not None:
                    raise UploadError(409, f"this log is in the campaign already: {held}")
                checked = received.named(suffix)
                error = await asyncio.wait_for(asyncio.wrap_future(c.check_upload(checked)),
                                               CHECK_TIMEOUT_S)
                if error is not None:
                    raise UploadError(422, "not a readable flight log: "
                                           + error.replace(str(checked), name))
                stored = await asyncio.to_thread(received.store, vehicle, name, suffix,
                                                 f"campaign:{key}")
        except UploadError as exc:
            return _refuse(exc.status, str(exc), {"connection": "close"})
        except (CampaignError, TimeoutError, concurrent.futures.CancelledError) as exc:
            return _refuse(503, f"the log cannot be checked now: {exc}")
        c.request_scan()
        return _json({"ok": True, "stored": stored.path, "kind": stored.kind,
                      "size_bytes": stored.size_bytes,
                      "message": f"stored as {stored.path}; it is being estimated"})

    app.add_middleware(_Guard, allowed=http_guard.allowed_host_names(*hosts),
                       upload_path="/api/upload")
    return app


PREFIX = "/campaign"


class Mounted:
    """The station's REST app with the sessions page under ``/campaign/``, outside the
    REST API's guards (an upload is larger than their 16 KiB and not JSON; the page has
    guards of its own, ``_Guard``). The ASGI lifespan goes to the REST app; its shutdown
    closes the campaign too."""

    def __init__(self, rest: Callable, campaign: FastAPI, prefix: str = PREFIX) -> None:
        self.rest = rest
        self.campaign = campaign
        self.prefix = prefix

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] == "lifespan":

            async def receive_and_close() -> dict:
                message = await receive()
                if message.get("type") == "lifespan.shutdown":
                    await asyncio.to_thread(self.close)
                return message

            await self.rest(scope, receive_and_close, send)
            return
        path = scope.get("path", "")
        if scope["type"] == "http" and path == self.prefix:
            await Response(status_code=307, headers={"location": self.prefix + "/"})(
                scope, receive, send)
            return
        if scope["type"] == "http" and path.startswith(self.prefix + "/"):
            scope = {**scope, "root_path": scope.get("root_path", "") + self.prefix}
            await self.campaign(scope, receive, send)
            return
        await self.rest(scope, receive, send)

    def close(self) -> None:
        self.campaign.state.close()


def mount(rest: Callable, record_dir: Any, operator_token: str, *, hosts: Iterable[str] = (),
          limiter: http_guard.FailureLimiter | None = None,
          busy: Callable[[], Iterable[Any]] | None = None, workers: int = 1) -> Mounted:
    """The station's sessions page: ``rest`` (its REST app) with a campaign over its
    ``record_dir`` under ``/campaign/``, started when first opened, on ``workers`` local
    worker process(es) of low priority with the cluster's scheduler in a process of its
    own (the station's process holds the client only); ``busy()`` names the session
    being recorded."""
    from pathlib import Path

    record_dir = Path(record_dir)
    record_dir.mkdir(parents=True, exist_ok=True)
    campaign = Campaign(record_dir, workers=workers, busy=busy, scheduler_process=True)
    app = campaign_app(campaign, operator_token, hosts=hosts, limiter=limiter,
                       title=f"sessions of this station ({record_dir})", start=False)
    return Mounted(rest, app)
