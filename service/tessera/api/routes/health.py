"""``/healthz`` (the process answers), ``/readyz`` (it can render), ``/metrics`` (Prometheus)."""

from __future__ import annotations

import time

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST
from starlette.concurrency import run_in_threadpool

from ... import __version__
from ..deps import Owner, State, token_hash
from ..errors import error_body

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: the process answers")
async def healthz(state: State) -> dict:
    """Always 200 while the server runs (no token needed)."""
    return {
        "status": "ok",
        "version": __version__,
        "uptime_s": round(time.time() - state.started_at, 3),
    }


@router.get(
    "/readyz",
    summary="Readiness: the engine is open with a healthy device and the store can write",
    responses={503: {"description": "starting, no device, or the store cannot write"}},
)
async def readyz(state: State) -> JSONResponse:
    """200 once the engine is open and at least one device is healthy, else 503 (no token needed)."""
    engine = state.engines.engine
    if engine is None:
        if state.engines.error:
            status, message = "error", f"no render engine: {state.engines.error}"
        else:
            status, message = "starting", "the render engine is starting"
        body = {**error_body("unavailable", message), "status": status}
        return JSONResponse(body, status_code=503, headers={"Retry-After": "2"})
    devices = await run_in_threadpool(engine.devices)
    healthy = [d for d in devices if d.get("healthy", True)]
    if not healthy:
        body = {**error_body("unavailable", "no healthy device"), "status": "degraded"}
        return JSONResponse(body, status_code=503, headers={"Retry-After": "10"})
    database, problem = await run_in_threadpool(_database, state)
    if problem is not None:  # the job store does not answer: do not send work here
        body = {**error_body("unavailable", problem), "status": "database", "database": database}
        return JSONResponse(body, status_code=503, headers={"Retry-After": "5"})
    problem = await run_in_threadpool(state.check_storage)
    if problem is not None:  # results and jobs cannot be written: do not send work here
        body = {**error_body("unavailable", problem), "status": "storage"}
        return JSONResponse(body, status_code=503, headers={"Retry-After": "10"})
    return JSONResponse({"status": "ready", "devices": len(healthy), "database": database})


def _database(state) -> tuple[dict, str | None]:
    """The job store's backend, schema version and round trip, or why it does not answer."""
    store = state.store
    if store is None:
        return {}, "the job store is not open"
    try:
        return store.health(), None
    except Exception as e:  # noqa: BLE001 - any failure is the answer
        info = {"backend": store.backend, "server_id": store.server_id}
        return info, f"the job store ({store.where()}) does not answer: {e}"


@router.get(
    "/metrics",
    summary="Prometheus metrics (text format)",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {}}}},
)
async def metrics(state: State, who: Owner) -> Response:
    """Requests, render seconds, rays, queue depth, jobs by state, compile-cache hits,
    the memory budget. With API keys a tenant sees its own requests and jobs; the
    server-wide counts need an admin key (``auth.admin_keys``)."""
    admins = {token_hash(k) for k in state.settings.auth.admin_keys}
    tenant = who if who is not None and who not in admins else None
    text = await run_in_threadpool(state.metrics.render_text, tenant)
    return Response(text, media_type=CONTENT_TYPE_LATEST)
