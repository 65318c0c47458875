"""``POST /v1/render``: a scene in, the image out (synchronously, within a time limit)."""

from __future__ import annotations

import logging
import threading
import time
from typing import Annotated

from fastapi import APIRouter, BackgroundTasks, Depends, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from ... import memory
from ...errors import RenderTimeout
from ...imageio import MEDIA_TYPES
from ...jobs.results import encode_result
from ...progressive import is_progressive, render_progressive
from ..deps import Owner, Results, State, owner
from ..prepare import prepare_render
from ..responses import FORMAT_DOC, IMAGE_RESPONSES, cache_policy, stats_headers
from ..scenes import negotiate_format
from ..state import SYNC_PRIORITY

log = logging.getLogger("tessera.api")

router = APIRouter(prefix="/v1", tags=["render"], dependencies=[Depends(owner)])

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


async def _render_progressive(
    state, prepared, fmt: str, t_request: float, disconnected
) -> tuple[bytes, dict]:
    """image.quality / image.budget_ms: progressive passes (tessera.progressive) on the sync
    pool (``limits.max_sync_renders`` at once, like every synchronous render), admitted to
    the memory budget with its half images and estimates, the budget counted from the
    request's arrival, encoding included; 504 past ``sync_timeout_s``."""
    engine = state.engine()
    s = state.settings
    timeout = s.limits.sync_timeout_s
    cancel = threading.Event()
    scene = prepared.model()

    def work() -> tuple[bytes, dict]:
        if cancel.is_set():  # timed out while waiting for a free slot
            raise RenderTimeout("the render waited past the time limit")
        result = render_progressive(
            engine,
            prepared,
            tile_size=s.tile_size,
            priority=SYNC_PRIORITY,
            cancel=cancel,
            timeout=max(0.001, t_request + timeout - time.perf_counter()),
            t_start=t_request,
            texture_dir=str(s.texture_dir) if s.texture_dir else None,
        )
        stats = result.stats
        data = encode_result(result.image, fmt, scene.image.encoding, stats, scene=scene)
        stats["total_seconds"] = time.perf_counter() - t_request
        return data, stats

    left = max(0.001, t_request + timeout - time.perf_counter())
    need = memory.footprint(prepared)
    # the same sync pool, limit and memory budget
    return await state.run_sync(work, cancel, left, timeout, need=need, disconnected=disconnected)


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
        image, stats = await _render_progressive(
            state, accepted, fmt, t_request, request.is_disconnected
        )
    else:
        image, stats = await state.render_sync(accepted, fmt, request.is_disconnected)
    if write_cache:
        background.add_task(results.write_cache, accepted.digest, fmt, image, stats, who)
    return Response(
        image, media_type=media_type, headers=stats_headers(stats, "miss", accepted.digest)
    )
