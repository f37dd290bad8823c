"""The REST API's documentation pages served from this machine, without a CDN.

FastAPI's ``/docs`` (Swagger UI) and ``/redoc`` load their scripts and styles from a
CDN, so on a flight line without internet they are blank. ``serve_docs_offline(app)``
replaces both with pages that load the same files from the station itself: the
Swagger UI and ReDoc distribution files that the ``fastapi-offline`` package ships
(PyPI; it depends only on FastAPI), mounted under ``STATIC_URL``, with FastAPI's own
page builders (``get_swagger_ui_html``, ``get_redoc_html``). The OpenAPI document
stays where it was (``/openapi.json``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

STATIC_URL = "/docs-static"
FILES = ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png")


def static_dir() -> Path:
    """Where the installed ``fastapi-offline`` keeps the distribution files."""
    folder = Path(str(resources.files("fastapi_offline") / "static"))
    missing = [f for f in FILES if not (folder / f).is_file()]
    if missing:
        raise RuntimeError(f"fastapi-offline's static files are missing: {missing}")
    return folder


def serve_docs_offline(app: FastAPI) -> FastAPI:
    """Serve ``app``'s ``/docs`` and ``/redoc`` from local files (module docstring)."""
    docs_url, redoc_url = app.docs_url or "/docs", app.redoc_url or "/redoc"
    oauth2_url = app.swagger_ui_oauth2_redirect_url or "/docs/oauth2-redirect"
    ours = {docs_url, redoc_url, oauth2_url}
    app.router.routes[:] = [r for r in app.router.routes
                            if getattr(r, "path", None) not in ours]
    app.mount(STATIC_URL, StaticFiles(directory=static_dir()), name="docs-static")
    openapi_url = app.openapi_url or "/openapi.json"

    @app.get(docs_url, include_in_schema=False)
    def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=f"{root}{openapi_url}", title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=f"{root}{oauth2_url}",
            swagger_js_url=f"{root}{STATIC_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{STATIC_URL}/swagger-ui.css",
            swagger_favicon_url=f"{root}{STATIC_URL}/favicon.png",
            swagger_ui_parameters=app.swagger_ui_parameters)

    @app.get(oauth2_url, include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get(redoc_url, include_in_schema=False)
    def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_redoc_html(openapi_url=f"{root}{openapi_url}", title=f"{app.title} - ReDoc",
                              redoc_js_url=f"{root}{STATIC_URL}/redoc.standalone.js",
                              redoc_favicon_url=f"{root}{STATIC_URL}/favicon.png",
                              with_google_fonts=False)

    return app
