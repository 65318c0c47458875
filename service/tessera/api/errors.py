"""Every error the API answers, in one place: domain exceptions -> status + JSON body.

The body is the contract's (docs/api-contract.md)::

    {"error": {"code": "scene_invalid", "message": "...", "errors": [{"path": ..., "message": ...}]}}

Handlers are registered by :func:`install`; routes raise either a domain
exception (``SceneError``, ``LimitError``, ``RenderTimeout``, ``QueueFull``, ...)
or an :class:`HTTPError` for conditions that exist only over HTTP.
"""

from __future__ import annotations

import logging
import re
import tempfile
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from ..errors import (
    FieldError,
    LimitError,
    MemoryBusy,
    NoDeviceError,
    RenderCanceled,
    RenderTimeout,
    RenderWorkerCrashed,
    SceneError,
    SceneTooLarge,
    TesseraError,
    WorkerCrashed,
)
from ..jobs.store import (
    ClientTokenConflict,
    DependencyError,
    QueueFull,
    QuotaExceeded,
    StorageError,
)
from ..jobs.webhooks import UrlRefused
from ..scene.parse import format_loc

log = logging.getLogger("tessera.api")


class HTTPError(Exception):
    """An error that only exists over HTTP (bad format, unknown id, no token, ...)."""

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        *,
        errors: list[FieldError] | None = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.errors = errors or []
        self.headers = headers or {}


class MalformedJSON(HTTPError):
    """The body is not JSON."""

    def __init__(self, message: str):
        super().__init__(400, "malformed_json", message)


class BadFormat(HTTPError):
    """``?format=`` names no known format (400) or ``Accept`` allows none (406)."""

    def __init__(self, message: str, *, status: int = 400):
        super().__init__(status, "bad_format", message, errors=[FieldError("format", message)])


class NotFound(HTTPError):
    """No such resource (or not this token's)."""

    def __init__(self, message: str = "not found"):
        super().__init__(404, "not_found", message)


class Conflict(HTTPError):
    """The resource is not in a state that allows the request."""

    def __init__(self, message: str):
        super().__init__(409, "conflict", message)


class Unauthorized(HTTPError):
    """A bearer token is required and the request had none (or an unknown one)."""

    def __init__(self, message: str = "a valid bearer token is required"):
        super().__init__(401, "unauthorized", message, headers={"WWW-Authenticate": "Bearer"})


class Unavailable(HTTPError):
    """The engine is not open (yet, or at all)."""

    def __init__(self, message: str, *, retry_after: int = 2):
        super().__init__(503, "unavailable", message, headers={"Retry-After": str(retry_after)})


class InternalError(HTTPError):
    """A bug (ours or the engine's): 500 with no internals in the body; the log has them."""

    def __init__(self) -> None:
        super().__init__(500, "internal", "internal server error (see the server log)")


class BodyTooLarge(LimitError):
    """The request body is larger than ``limits.max_body_bytes`` (413)."""

    def __init__(self, limit: int):
        self.limit = limit
        super().__init__([FieldError("", f"request body larger than {limit} bytes")])


class RequestTimeout(HTTPError):
    """The body did not arrive within ``http.body_timeout_s`` (408)."""

    def __init__(self, seconds: float):
        super().__init__(
            408,
            "request_timeout",
            f"the request body did not arrive within this server's limit of {seconds:g} s",
            headers={"Connection": "close"},
        )


class InsufficientStorage(HTTPError):
    """The store cannot write (disk full, read-only): 507 with Retry-After."""

    def __init__(self, message: str, *, retry_after: int = 30):
        super().__init__(
            507, "insufficient_storage", message, headers={"Retry-After": str(retry_after)}
        )


# Absolute paths on this server (temporary files, the data and texture folders) never
# reach a client: they are cut out of every message.
_PATH = re.compile(r"(?<![\w.])/(?:[\w.+-]+/)*[\w.+-]+")
_scrub_roots: list[str] = [tempfile.gettempdir()]
_SYSTEM_DIRS = frozenset(
    "tmp var home root usr etc opt srv mnt media proc dev sys run work data private".split()
)


def scrub_roots(*roots: Any) -> None:
    """Folders whose paths :func:`scrub` hides (the data and texture folders)."""
    for r in roots:
        if r is not None:
            text = str(Path(r).resolve())
            if text not in _scrub_roots:
                _scrub_roots.append(text)


def scrub(text: str) -> str:
    """``text`` without absolute server paths (each becomes ``<path>``)."""
    if "/" not in text:
        return text

    def repl(m: re.Match) -> str:
        path = m.group(0)
        top = path.split("/", 2)[1]
        if top in _SYSTEM_DIRS or any(path.startswith(r) for r in _scrub_roots):
            return "<path>"
        return path

    return _PATH.sub(repl, text)


# Which setting each limit message is about, so every limit error says what raises it.
# The messages are worded where the limit is checked (guard, scenes, textures, the
# middleware, ...); this table is the one place that maps them onto settings, and
# tests/api/test_limit_messages.py trips every limit and checks that its setting is named.
LIMIT_SETTINGS: tuple[tuple[re.Pattern[str], tuple[str, ...]], ...] = tuple(
    (re.compile(pattern), settings)
    for pattern, settings in (
        (r"\bobjects is above this server's limit", ("limits.max_objects",)),
        (r"\blights is above this server's limit", ("limits.max_lights",)),
        (r"\bmaterials is above this server's limit", ("limits.max_materials",)),
        (r"\btextures is above this server's limit", ("limits.max_textures",)),
        (r"pixels is above this server's limit", ("limits.max_pixels",)),
        (r"max\(1, max_depth\) x samples", ("limits.max_depth_x_samples",)),
        (r"nesting (is )?too deep|nesting deeper than", ("limits.max_json_depth",)),
        (r"longer than this server's limit of \d+ characters", ("limits.max_string_chars",)),
        (r"request body larger than", ("limits.max_body_bytes",)),
        (r"scenes is above this server's batch limit", ("limits.max_batch",)),
        (r"per-texture limit", ("limits.max_texture_bytes",)),
        (r"per-scene limit of \d+ bytes", ("limits.max_scene_texture_bytes",)),
        (r"compiled scene would take about", ("limits.max_scene_bytes",)),
        (r"more memory than a worker process may use", ("limits.worker_memory_bytes",)),
        (r"expands to more than \d+ groups", ("limits.max_objects", "limits.max_lights")),
        (r"render took longer than this server's limit", ("limits.sync_timeout_s",)),
        (r"request headers of \d+ bytes", ("http.max_header_bytes",)),
        (r"did not arrive within this server's limit", ("http.body_timeout_s",)),
        (r"the job queue is full", ("jobs.max_queued",)),
        (r"quota max_queued exceeded", ("quotas.max_queued",)),
        (r"quota pixels_per_day exceeded", ("quotas.pixels_per_day",)),
        (r"jobs to wait for is above this server's limit", ("limits.max_after",)),
    )
)


def setting_env(name: str) -> str:
    """The environment variable of a dotted setting name (``limits.max_objects`` ->
    ``TESSERA_LIMITS__MAX_OBJECTS``), as tessera.settings reads it."""
    from ..settings import ENV_PREFIX

    return ENV_PREFIX + name.upper().replace(".", "__")


def name_setting(message: str) -> str:
    """``message`` with the setting (and its environment variable) that raises the limit
    it reports, when it reports one: "... limit of 10000 (setting limits.max_objects;
    environment TESSERA_LIMITS__MAX_OBJECTS)"."""
    if "(setting" in message:
        return message
    names: list[str] = []
    for pattern, these in LIMIT_SETTINGS:
        if pattern.search(message):
            names.extend(n for n in these if n not in names)
    if not names:
        return message
    word = "setting" if len(names) == 1 else "settings"
    envs = ", ".join(setting_env(n) for n in names)
    return f"{message} ({word} {', '.join(names)}; environment {envs})"


def error_body(code: str, message: str, errors: list[FieldError] | None = None) -> dict[str, Any]:
    """The contract's error object (server paths scrubbed from every message; a limit's
    message names its setting)."""
    return {
        "error": {
            "code": code,
            "message": name_setting(scrub(message)),
            "errors": [
                {"path": e.path, "message": name_setting(scrub(e.message))} for e in errors or []
            ],
        }
    }


def error_response(
    status: int,
    code: str,
    message: str,
    errors: list[FieldError] | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    """A JSONResponse with the contract's error body."""
    return JSONResponse(error_body(code, message, errors), status_code=status, headers=headers)


def _request_errors(exc: RequestValidationError) -> list[FieldError]:
    """FastAPI's query/path errors with locations like ``query.limit`` -> ``limit``."""
    out = []
    for err in exc.errors():
        loc = tuple(err.get("loc", ()))
        if loc and loc[0] in ("query", "path", "header", "body"):
            loc = loc[1:]
        out.append(FieldError(format_loc(loc), str(err.get("msg", "invalid"))))
    return out


def allowed_methods(app: Any, scope: dict) -> list[str]:
    """Every method some route serves at this path (asked of each route, so included
    routers and mounts answer for themselves)."""
    from starlette.routing import Match

    out = []
    for method in ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE"):
        probe = {**scope, "method": method}
        for route in app.router.routes:
            try:
                match, _ = route.matches(probe)
            except Exception:  # noqa: BLE001 - a route that cannot judge this scope
                continue
            if match is Match.FULL and getattr(route, "name", None) != "web":
                out.append(method)
                break
    return out


def install(app: FastAPI, *, retry_after_s: int) -> None:
    """Register the handlers that turn every exception into the contract's body."""

    @app.exception_handler(HTTPError)
    async def _http_error(request: Request, exc: HTTPError) -> JSONResponse:
        return error_response(exc.status, exc.code, exc.message, exc.errors, exc.headers)

    @app.exception_handler(SceneError)
    async def _scene(request: Request, exc: SceneError) -> JSONResponse:
        return error_response(422, "scene_invalid", str(exc), exc.errors)

    @app.exception_handler(LimitError)
    async def _limit(request: Request, exc: LimitError) -> JSONResponse:
        status = 413 if isinstance(exc, BodyTooLarge | SceneTooLarge) else 422
        return error_response(status, "limit_exceeded", str(exc), exc.errors)

    @app.exception_handler(QueueFull)
    async def _queue_full(request: Request, exc: QueueFull) -> JSONResponse:
        return error_response(
            429, "queue_full", str(exc), headers={"Retry-After": str(retry_after_s)}
        )

    @app.exception_handler(QuotaExceeded)
    async def _quota(request: Request, exc: QuotaExceeded) -> JSONResponse:
        body = error_body("quota_exceeded", str(exc), [FieldError(f"quotas.{exc.quota}", str(exc))])
        body["error"]["quota"] = {
            "name": exc.quota,
            "limit": exc.limit,
            "used": exc.used,
            "requested": exc.requested,
            "retry_after_s": exc.retry_after_s,
        }
        return JSONResponse(body, status_code=429, headers={"Retry-After": str(exc.retry_after_s)})

    @app.exception_handler(MemoryBusy)
    async def _memory_busy(request: Request, exc: MemoryBusy) -> JSONResponse:
        return error_response(
            429,
            "memory_busy",
            str(exc),
            [FieldError("memory.budget_bytes", str(exc))],
            headers={"Retry-After": str(exc.retry_after_s)},
        )

    @app.exception_handler(ClientTokenConflict)
    async def _token_conflict(request: Request, exc: ClientTokenConflict) -> JSONResponse:
        return error_response(409, "conflict", str(exc), [FieldError("client_token", str(exc))])

    @app.exception_handler(DependencyError)
    @app.exception_handler(UrlRefused)
    async def _dependency(request: Request, exc: DependencyError | UrlRefused) -> JSONResponse:
        message = f"{exc.path}: {exc}"
        return error_response(422, "invalid_request", message, [FieldError(exc.path, str(exc))])

    @app.exception_handler(RenderTimeout)
    async def _timeout(request: Request, exc: RenderTimeout) -> JSONResponse:
        return error_response(504, "render_timeout", str(exc))

    @app.exception_handler(RenderCanceled)
    async def _canceled(request: Request, exc: RenderCanceled) -> JSONResponse:
        return error_response(503, "render_timeout", str(exc) or "the render was stopped")

    @app.exception_handler(NoDeviceError)
    async def _no_device(request: Request, exc: NoDeviceError) -> JSONResponse:
        return error_response(503, "unavailable", str(exc), headers={"Retry-After": "10"})

    @app.exception_handler(StorageError)
    async def _storage(request: Request, exc: StorageError) -> JSONResponse:
        log.warning("storage: %s", exc)
        return error_response(
            507,
            "insufficient_storage",
            f"{exc}; try again later",
            headers={"Retry-After": str(max(retry_after_s, 10))},
        )

    @app.exception_handler(WorkerCrashed)
    async def _worker_crashed(request: Request, exc: WorkerCrashed) -> JSONResponse:
        return error_response(422, "limit_exceeded", str(exc), [FieldError("", str(exc))])

    @app.exception_handler(RenderWorkerCrashed)
    async def _render_crashed(request: Request, exc: RenderWorkerCrashed) -> JSONResponse:
        # The request's render took its worker process down (memory, a driver crash): the
        # service lives on (a new worker is started); this request is not retried.
        log.error("render worker crashed: %s", exc)
        if exc.too_large:  # it ran out of memory on this scene alone: its size is the cause
            field = FieldError("limits.render_worker_memory_bytes", str(exc))
            return error_response(413, "limit_exceeded", str(exc), [field])
        return error_response(422, "render_crashed", str(exc), [FieldError("", str(exc))])

    @app.exception_handler(ClientDisconnect)
    async def _disconnect(request: Request, exc: ClientDisconnect) -> JSONResponse:
        log.info("client went away during %s %s", request.method, request.url.path)
        return error_response(400, "client_disconnected", "the client closed the connection")

    @app.exception_handler(TesseraError)
    async def _tessera(request: Request, exc: TesseraError) -> JSONResponse:
        log.error("render failed: %s", exc)
        return error_response(500, "internal", f"{type(exc).__name__}: {exc}")

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = _request_errors(exc)
        message = "invalid request: " + "; ".join(str(e) for e in errors)
        return error_response(422, "invalid_request", message, errors)

    @app.exception_handler(StarletteHTTPException)
    async def _starlette(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        codes = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized"}
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            # Starlette names only the methods of the first route that matched the path;
            # /v1/jobs/{id} is two routes (GET, DELETE): every route's methods count.
            headers["Allow"] = ", ".join(allowed_methods(request.app, request.scope))
        return error_response(
            exc.status_code,
            codes.get(exc.status_code, "http_error"),
            str(exc.detail),
            headers=headers,
        )

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return error_response(500, "internal", "internal server error")
