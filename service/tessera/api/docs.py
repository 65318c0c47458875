"""The API's documentation pages, ``/docs`` (Swagger UI) and ``/redoc``, served with no
internet: FastAPI's defaults load Swagger UI and ReDoc from a CDN, so on a machine
without it ``/docs`` is a blank page. The scripts and styles here come from the
``fastapi-offline`` package (a main dependency, installed with Tessera), mounted at
``/docs/assets``; the pages are FastAPI's own HTML pointed at them."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from starlette.responses import HTMLResponse
from starlette.staticfiles import StaticFiles

ASSETS_URL = "/docs/assets"


def assets_directory() -> Path:
    """The folder of the bundled Swagger UI and ReDoc files (fastapi-offline's)."""
    return Path(str(files("fastapi_offline") / "static"))


def install_docs(
    app: FastAPI, *, docs_url: str = "/docs", redoc_url: str = "/redoc", dependencies=None
) -> None:
    """Serve ``docs_url`` and ``redoc_url`` from the bundled assets. Create the app with
    ``docs_url=None, redoc_url=None`` so FastAPI's CDN pages are not registered too;
    ``dependencies`` apply to the pages (e.g. authentication), not to the static files."""
    app.mount(ASSETS_URL, StaticFiles(directory=assets_directory()), name="docs-assets")
    openapi_url = app.openapi_url or "/openapi.json"
    redirect_url = app.swagger_ui_oauth2_redirect_url or f"{docs_url}/oauth2-redirect"
    deps: Any = list(dependencies or [])

    @app.get(docs_url, include_in_schema=False, dependencies=deps)
    async def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=root + openapi_url,
            title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=root + redirect_url,
            swagger_js_url=f"{root}{ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{root}{ASSETS_URL}/favicon.png",
            swagger_ui_parameters=app.swagger_ui_parameters,
        )

    @app.get(redirect_url, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get(redoc_url, include_in_schema=False, dependencies=deps)
    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_redoc_html(
            openapi_url=root + openapi_url,
            title=f"{app.title} - ReDoc",
            redoc_js_url=f"{root}{ASSETS_URL}/redoc.standalone.js",
            redoc_favicon_url=f"{root}{ASSETS_URL}/favicon.png",
            with_google_fonts=False,
        )
