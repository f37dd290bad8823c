"""The REST API's /docs and /redoc load nothing from outside the station: the pages
name only the station's own files, and those files are served."""

from __future__ import annotations

import re
import socket
import urllib.request

import pytest
from dashboard_fakes import FakeSession

from gcs.server.app import create_app, serve, stop
from gcs.server.docs import STATIC_URL, serve_docs_offline, static_dir

TOKEN = "docs-test-token-0123456789abcdef"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def base_url():
    server, thread = serve(create_app(FakeSession(), TOKEN), port=_free_port())
    host, port = server.servers[0].sockets[0].getsockname()[:2]
    yield f"http://{host}:{port}"
    stop(server, thread)


def _get(url: str) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers.get("content-type", ""), r.read()


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_doc_pages_name_only_local_files(base_url, page):
    status, kind, body = _get(base_url + page)
    text = body.decode()
    assert status == 200 and "text/html" in kind
    assert "cdn." not in text and "fonts.googleapis" not in text
    sources = re.findall(r"""(?:src|href)=["']([^"']+)["']""", text)
    assert sources and all(s.startswith(STATIC_URL) for s in sources), sources
    for source in sources:
        status, _kind, asset = _get(base_url + source)
        assert status == 200 and len(asset) > 1000


def test_the_openapi_document_is_still_served(base_url):
    status, kind, body = _get(base_url + "/openapi.json")
    assert status == 200 and "json" in kind and b'"/api/state"' in body


def test_static_files_come_from_the_declared_package():
    assert (static_dir() / "swagger-ui-bundle.js").stat().st_size > 100_000
    from fastapi import FastAPI

    app = serve_docs_offline(FastAPI())
    paths = [getattr(r, "path", None) for r in app.router.routes]
    assert paths.count("/docs") == 1 and paths.count("/redoc") == 1
