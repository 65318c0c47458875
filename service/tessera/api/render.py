"""``POST /v1/render``: a scene in, the image out (synchronously, within a time limit)."""

from __future__ import annotations

import logging
import threading
import time
from typing import Annotated

from fastapi import APIRouter, BackgroundTasks, Depends, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from ..errors import RenderTimeout
from ..imageio import FORMATS, MEDIA_TYPES
from ..jobs.results import encode_result
from ..progressive import is_progressive, render_progressive
from .deps import Owner, Results, State, owner
from .prepare import prepare_render
from .scenes import negotiate_format
from .state import SYNC_PRIORITY

log = logging.getLogger("tessera.api")

router = APIRouter(prefix="/v1", tags=["render"], dependencies=[Depends(owner)])

FORMAT_DOC = "output format: " + ", ".join(FORMATS) + " (default: Accept header, then png)"

IMAGE_RESPONSES: dict[int | str, dict] = {
    200: {
        "content": {mt: {} for mt in sorted(set(MEDIA_TYPES.values()))},
        "description": "the image",
    },
    400: {"description": "malformed JSON or unknown ?format="},
    406: {"description": "Accept names no image format this server writes"},
    413: {"description": "request body too large"},
    422: {"description": "scene_invalid (with JSON paths) or limit_exceeded"},
    504: {"description": "render_timeout"},
}


def cache_policy(header: str | None, enabled: bool) -> tuple[bool, bool]:
    """(read the cache, write the cache) from ``Cache-Control`` (no-cache, no-store)."""
    if not enabled:
        return False, False
    directives = {d.strip().lower() for d in (header or "").split(",")}
    return "no-cache" not in directives, "no-store" not in directives


def stats_headers(stats: dict | None, cache: str, digest: str) -> dict[str, str]:
    """The contract's render headers (X-Render-Seconds, X-Rays, ..., X-Cache, X-Scene-Hash)."""
    h = {"X-Cache": cache, "X-Scene-Hash": digest}
    if stats:
        h["X-Render-Seconds"] = f"{float(stats.get('render_seconds', 0.0)):.6f}"
        h["X-Total-Seconds"] = f"{float(stats.get('total_seconds', 0.0)):.6f}"
        h["X-Rays-Per-Second"] = f"{float(stats.get('rays_per_second', 0.0)):.0f}"
        h["X-Rays"] = str(int(stats.get("rays", 0)))
        h["X-Samples"] = str(int(stats.get("samples", 0)))
        h["X-Features"] = ",".join(stats.get("features") or [])
        h["X-Features-Skipped"] = ",".join(stats.get("skipped") or [])
        h["X-Compile-Cache"] = str(stats.get("compile_cache", "miss"))
        h["X-Devices"] = ",".join(stats.get("devices") or [])
        if stats.get("stop_reason") is not None:  # a progressive render (quality / budget)
            h["X-Passes"] = str(int(stats.get("passes", 0)))
            h["X-Samples-Used"] = f"{float(stats.get('samples_used', 0.0)):.4f}"
            h["X-Stop-Reason"] = str(stats["stop_reason"])
            h["X-Quality-Metric"] = str(stats.get("error_metric", ""))
            est = stats.get("error_estimate")
            h["X-Quality-Estimate"] = "none" if est is None else f"{float(est):.6g}"
            if stats.get("error_target") is not None:
                h["X-Quality-Target"] = f"{float(stats['error_target']):.6g}"
            if stats.get("budget_ms") is not None:
                h["X-Budget-Ms"] = f"{float(stats['budget_ms']):.6g}"
                h["X-First-Pass-Over-Budget"] = "1" if stats.get("first_pass_over_budget") else "0"
    return h


SMALL_BODY = 16 * 1024
"""Bodies below this are parsed on the event loop (well under a millisecond for a small
scene): no thread hand-off on the lean path of small renders. CS1230 bodies still go
through ``state.prepare`` (they can expand to many objects), and so do scenes with
textures or meshes (a short path can name a large file to decode)."""

OFF_LOOP_MARKERS = (b'"globalData"', b'"cameraData"', b'"textures"', b'"mesh"')


async def _accept(state, body: bytes):
    if len(body) < SMALL_BODY and not any(m in body for m in OFF_LOOP_MARKERS):
        s = state.settings
        return prepare_render(body, s.limits, s.texture_dir)
    return await state.prepare(prepare_render, body)


async def _render_progressive(state, prepared, fmt: str, t_request: float) -> tuple[bytes, dict]:
    """image.quality / image.budget_ms: progressive passes (tessera.progressive) on the sync
    pool (``limits.max_sync_renders`` at once, like every synchronous render), the budget
    counted from the request's arrival, encoding included; 504 past ``sync_timeout_s``."""
    engine = state.engine()
    s = state.settings
    timeout = s.limits.sync_timeout_s
    cancel = threading.Event()
    scene = prepared.model()

    def work() -> tuple[bytes, dict]:
        if cancel.is_set():  # timed out while waiting for a free slot
            raise RenderTimeout("the render waited past the time limit")
        result = render_progressive(
            engine, prepared, tile_size=s.tile_size, priority=SYNC_PRIORITY, cancel=cancel,
            timeout=max(0.001, t_request + timeout - time.perf_counter()), t_start=t_request,
            texture_dir=str(s.texture_dir) if s.texture_dir else None,
        )  # fmt: skip
        stats = result.stats
        data = encode_result(result.image, fmt, scene.image.encoding, stats, scene=scene)
        stats["total_seconds"] = time.perf_counter() - t_request
        return data, stats

    left = max(0.001, t_request + timeout - time.perf_counter())
    return await state.run_sync(work, cancel, left, timeout)  # the same sync pool and limit


@router.post(
    "/render",
    response_class=Response,
    responses=IMAGE_RESPONSES,
    summary="Render a scene and return the image",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Scene"}}},
        }
    },
)
async def render(
    request: Request,
    state: State,
    results: Results,
    background: BackgroundTasks,
    who: Owner,
    format_: Annotated[str | None, Query(alias="format", description=FORMAT_DOC)] = None,
) -> Response:
    """Render synchronously. Identical requests of the same caller may come from the
    result cache (``X-Cache: hit``); send ``Cache-Control: no-cache`` to force a render
    and ``no-store`` to keep the result out of the cache."""
    t_request = time.perf_counter()
    settings = state.settings
    fmt = negotiate_format(format_, request.headers.get("accept"))
    # parsing, validation, texture checks and hashing: off the event loop unless small
    accepted = await _accept(state, await request.body())
    read_cache, write_cache = cache_policy(
        request.headers.get("cache-control"), settings.cache.enabled
    )
    media_type = MEDIA_TYPES[fmt]
    if read_cache:
        hit = await run_in_threadpool(results.find, accepted.digest, fmt, who)
        if hit is not None:
            state.metrics.result_cache.labels("hit").inc()
            return Response(
                hit.data,
                media_type=media_type,
                headers=stats_headers(hit.stats, "hit", accepted.digest),
            )
        state.metrics.result_cache.labels("miss").inc()
    if accepted.scene is None:  # validated in a worker: rebuilt from canonical JSON
        await run_in_threadpool(accepted.model)
    if is_progressive(accepted.model()):
        image, stats = await _render_progressive(state, accepted, fmt, t_request)
    else:
        image, stats = await state.render_sync(accepted, fmt)
    if write_cache:
        background.add_task(results.write_cache, accepted.digest, fmt, image, stats, who)
    return Response(
        image, media_type=media_type, headers=stats_headers(stats, "miss", accepted.digest)
    )
