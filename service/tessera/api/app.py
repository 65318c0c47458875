"""The app factory: ``create_app(settings)`` builds the FastAPI app; its lifespan opens
the job store, the result folders, the job runner and the engine, and closes them.

Nothing is opened at import time, and one process (one uvicorn worker) owns the
devices. Tests inject a fake engine with ``engine_factory``.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.resources import files
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from starlette.concurrency import run_in_threadpool
from starlette.routing import Match, Mount
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

from .. import __version__
from ..jobs import STATUSES
from ..jobs.webhooks import Deliverer, server_key
from ..scene.model import Scene
from ..settings import Settings
from .docs import install_docs
from .errors import install as install_errors
from .middleware import BodyLimit, ConnectionLimits, DescriptionAuth, RequestMetrics
from .routes import ROUTERS
from .schemas import ErrorBody, JobRequestDoc
from .state import AppState, EngineFactory

log = logging.getLogger("tessera.api")

DESCRIPTION = """Tessera renders ray-traced scenes on OpenCL devices.

* `POST /v1/render` renders a scene and returns the image;
* `POST /v1/jobs` queues durable jobs (one scene or a batch) with progress over SSE;
* errors are JSON: `{"error": {"code", "message", "errors": [{"path", "message"}]}}`.
"""


def web_directory() -> Path | None:
    """The folder of the web page (package ``tessera.web``), if it is installed with an index."""
    try:
        root = files("tessera.web")
    except (ModuleNotFoundError, TypeError):
        return None
    path = Path(str(root))
    return path if (path / "index.html").is_file() else None


class WebMount(Mount):
    """The web page at ``/``, matching only ``/`` and files that exist in its folder, so
    every other path still gets the API's JSON 404 or 405."""

    def __init__(self, directory: Path):
        self.directory = directory.resolve()
        super().__init__("/", app=StaticFiles(directory=self.directory, html=True), name="web")

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        match, child = super().matches(scope)
        if match is Match.NONE:
            return match, child
        rel = scope.get("path", "/").lstrip("/")
        if rel and not _inside_file(self.directory, rel):
            return Match.NONE, {}
        return match, child


def _inside_file(root: Path, rel: str) -> bool:
    try:
        p = (root / rel).resolve()
    except (OSError, ValueError):
        return False
    return p.is_relative_to(root) and p.is_file()


# Every status an operation can answer besides its own (the error body for each), so
# clients and schemathesis's conformance checks know them all. Per operation:
_COMMON = {
    400: "malformed request, or the client went away mid-body",
    401: "unauthorized: a bearer token is required (when API keys are set)",
    408: "request_timeout: the body did not arrive within http.body_timeout_s",
    413: "limit_exceeded: body larger than limits.max_body_bytes",
    422: "invalid_request / scene_invalid / limit_exceeded, with JSON paths",
    431: "limit_exceeded: request headers larger than http.max_header_bytes",
    503: "unavailable: over http.max_connections, or the engine is not open",
}
_EXTRA: dict[tuple[str, str], dict[int, str]] = {
    ("post", "/v1/render"): {
        406: "bad_format: Accept names no format this server writes",
        504: "render_timeout: past limits.sync_timeout_s",
    },
    ("post", "/v1/jobs"): {
        409: "conflict: client_token reused for another request",
        429: "queue_full, with Retry-After",
        507: "insufficient_storage: the store cannot write now, with Retry-After",
    },
    ("get", "/v1/jobs/{job_id}"): {404: "not_found"},
    ("delete", "/v1/jobs/{job_id}"): {404: "not_found", 409: "conflict: already finished"},
    ("get", "/v1/jobs/{job_id}/image"): {
        404: "not_found (no such job, or its result is no longer stored)",
        406: "bad_format: Accept names no format this server writes",
        409: "conflict: not done (add ?partial=1), or re-rendering a result that failed "
        "its checksum",
    },
    ("get", "/v1/jobs/{job_id}/events"): {404: "not_found"},
    ("get", "/v1/jobs/{job_id}/deliveries"): {404: "not_found"},
    ("get", "/v1/examples/{name}"): {404: "not_found"},
}
_STATUS_WORDS = "|".join(STATUSES)
_STATUS_PATTERN = f"^(|({_STATUS_WORDS})(,({_STATUS_WORDS}))*)$"


def _document_errors(schema: dict[str, Any]) -> None:
    error = {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}}
    for path, ops in schema.get("paths", {}).items():
        for method, op in ops.items():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            responses = op["responses"]
            for status, text in {**_COMMON, **_EXTRA.get((method, path), {})}.items():
                entry = responses.setdefault(str(status), {"description": text})
                if not str(status).startswith("2"):
                    entry["content"] = error
            for p in op.get("parameters", []):
                if p.get("name") == "status" and p.get("in") == "query":
                    items = p.get("schema", {}).get("anyOf", [{}])[0].get("items")
                    if isinstance(items, dict):
                        items["pattern"] = _STATUS_PATTERN


def _openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's schema plus the Scene and job-request schemas the raw-body routes read,
    and every error status of every operation with the error body's schema."""
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(
        title=app.title, version=app.version, description=app.description, routes=app.routes
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name, model in (
        ("Scene", Scene),
        ("JobRequestDoc", JobRequestDoc),
        ("ErrorBody", ErrorBody),
    ):
        js = model.model_json_schema(ref_template="#/components/schemas/{model}")
        components.update(js.pop("$defs", {}))
        components[name] = js
    # exactly one of scene or scenes (the model's validator says so in words)
    doc = components["JobRequestDoc"]
    doc["oneOf"] = [{"required": ["scene"]}, {"required": ["scenes"]}]
    props = doc.get("properties", {})
    props["scene"] = {"$ref": "#/components/schemas/Scene"}
    props["scenes"] = {
        "type": "array",
        "items": {"$ref": "#/components/schemas/Scene"},
        "minItems": 1,
    }
    _document_errors(schema)
    app.openapi_schema = schema
    return schema


def create_app(
    settings: Settings | None = None, *, engine_factory: EngineFactory | None = None
) -> FastAPI:
    """Build the app. ``engine_factory(settings)`` opens the engine (default: tessera.engine)."""
    settings = settings or Settings()
    state = AppState(settings, engine_factory)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await run_in_threadpool(state.open)
        # webhooks: delivered from the job store's outbox by a task of this event loop
        key = await run_in_threadpool(server_key, settings.webhooks.secret, settings.data_dir)
        if (
            state.store is not None
            and not state.store.single_server
            and not settings.webhooks.secret
        ):
            log.warning(
                "webhooks: no webhooks.secret (TESSERA_WEBHOOKS__SECRET) on a shared job "
                "store: this server signs with its own key in %s; give every server the same one",
                settings.data_dir,
            )
        deliverer = Deliverer(state.store, settings, key)
        app.state.webhooks = deliverer
        if state.runner is not None:
            state.runner.progress_event_s = settings.webhooks.progress_interval_s
        deliverer.start()
        log.info("tessera %s serving, data in %s", __version__, settings.data_dir)
        try:
            yield
        finally:
            await deliverer.stop()
            await run_in_threadpool(state.close)

    app = FastAPI(
        title="Tessera",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # install_docs: the same pages from bundled assets (no CDN)
        redoc_url=None,
    )
    install_docs(app)
    app.state.tessera = state
    install_errors(app, retry_after_s=settings.jobs.retry_after_s)
    for module in ROUTERS:
        app.include_router(module.router)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]

    web = web_directory()
    if web is not None:
        # Last, so every API route wins; html=True serves index.html at "/".
        app.router.routes.append(WebMount(web))
    else:
        log.info("no web page installed (package tessera.web has no index.html)")

    # Outermost first: metrics see every answer, including the body limit's 413.
    app.add_middleware(
        BodyLimit,
        max_bytes=settings.limits.max_body_bytes,
        timeout_s=settings.http.body_timeout_s,
        max_header_bytes=settings.http.max_header_bytes,
        upload_max_bytes=settings.limits.max_asset_bytes,
    )
    if not settings.auth.public_docs:
        # the pages install_docs serves (FastAPI's own docs_url/redoc_url are off); their
        # static scripts under ASSETS_URL are fastapi-offline's public files, left open
        paths = (app.openapi_url, "/docs", "/docs/oauth2-redirect", "/redoc")
        app.add_middleware(DescriptionAuth, api_keys=settings.auth.api_keys, paths=paths)
    app.add_middleware(
        ConnectionLimits,
        limits=settings.connections,
        max_requests=settings.http.max_connections,
        api_keys=settings.auth.api_keys,
    )
    app.add_middleware(RequestMetrics, metrics=state.metrics, api_keys=settings.auth.api_keys)
    return app
