"""``POST /v1/render``: a scene in, the image out (synchronously, within a time limit)."""

from __future__ import annotations

import logging
import threading
import time
from typing import Annotated

from fastapi import APIRouter, BackgroundTasks, Depends, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from ... import memory
from ...assets import check_access
from ...errors import FieldError, RenderTimeout
from ...imageio import MEDIA_TYPES
from ...jobs.results import encode_result
from ...jobs.store import StorageError
from ...progressive import is_progressive, render_progressive
from ..deps import Owner, Results, State, owner
from ..errors import HTTPError
from ..prepare import prepare_render, prepare_render_on_loop
from ..responses import FORMAT_DOC, IMAGE_RESPONSES, cache_policy, stats_headers
from ..scenes import negotiate_format
from ..state import SYNC_PRIORITY

log = logging.getLogger("tessera.api")

router = APIRouter(prefix="/v1", tags=["render"], dependencies=[Depends(owner)])

SMALL_BODY = 16 * 1024
"""Bodies below this are parsed on the event loop (well under a millisecond for a small
scene): no thread hand-off on the lean path of small renders. A body whose parsed document
names a CS1230 key, a mesh or textures (``prepare.OFF_LOOP_WORDS``: it can expand to many
objects, or name a large file to read) still goes through ``state.prepare``."""


async def _accept(state, body: bytes):
    if len(body) < SMALL_BODY:
        s = state.settings
        accepted = prepare_render_on_loop(body, s.limits, s.texture_dir)
        if accepted is not None:
            return accepted
    return await state.prepare(prepare_render, body)


PASS_DOC = (
    "one render pass of the scene's image.passes (color, alpha, depth, normal, albedo, "
    "position, object_id, material_id): as float channels in exr, exr32 or tiff, normalised "
    "to [0, 1] in png or jpeg (docs/api-contract.md, Render passes); absent: every pass in a "
    "float format, the colour image otherwise"
)


def check_pass(name: str | None, scene) -> str | None:
    """``?pass=``: a pass the scene asked for (422 naming ``pass`` otherwise)."""
    if name is None:
        return None
    from ...passes import PASS_NAMES, asked

    if name not in PASS_NAMES:
        msg = f"unknown pass {name!r}; must be one of {', '.join(PASS_NAMES)}"
    elif name not in asked(scene.image):
        msg = (
            f"pass {name!r} is not in the scene's image.passes "
            f"({', '.join(asked(scene.image))}): add it there to render it"
        )
    else:
        return name
    raise HTTPError(422, "invalid_request", msg, errors=[FieldError("pass", msg)])


async def _render_progressive(
    state, prepared, fmt: str, t_request: float, disconnected
) -> tuple[bytes, dict]:
    """image.quality / image.budget_ms: progressive passes (tessera.progressive) on the sync
    pool (``limits.max_sync_renders`` at once, like every synchronous render), admitted to
    the memory budget with its half images and estimates, the budget counted from the
    request's arrival, encoding included; 504 past ``sync_timeout_s``."""
    s = state.settings
    timeout = s.limits.sync_timeout_s
    engine = await state.wait_engine(max(0.0, t_request + timeout - time.perf_counter()))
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
    responses={
        **IMAGE_RESPONSES,
        429: {
            "description": "memory_busy, or quota_exceeded (quotas.pixels_per_day), with "
            "Retry-After"
        },
    },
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
    pass_: Annotated[str | None, Query(alias="pass", description=PASS_DOC)] = None,
) -> Response:
    """Render synchronously. Identical requests of the same caller may come from the
    result cache (``X-Cache: hit``); send ``Cache-Control: no-cache`` to force a render
    and ``no-store`` to keep the result out of the cache."""
    t_request = time.perf_counter()
    settings = state.settings
    fmt = negotiate_format(format_, request.headers.get("accept"))
    # parsing, validation, texture checks and hashing: off the event loop unless small
    body = await request.body()
    check_access(state.assets, body, who)  # asset:sha256: names: this tenant's only
    accepted = await _accept(state, body)
    read_cache, write_cache = cache_policy(
        request.headers.get("cache-control"), settings.cache.enabled
    )
    if pass_ is not None:  # one pass of a render: checked now, never cached
        if accepted.scene is None:
            await run_in_threadpool(accepted.model)
        check_pass(pass_, accepted.model())
        read_cache = write_cache = False
    # the tenant's pixels of today (quotas.pixels_per_day: 429 past it), counted in the store
    try:
        await run_in_threadpool(state.store.charge_pixels, who, accepted.width * accepted.height)
    except StorageError as e:
        if state.store.quotas.pixels_per_day is not None:
            raise  # a quota that cannot be counted is not passed over: 507
        log.warning("pixels of a render not counted (no quota is set): %s", e)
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
        image, stats = await state.render_sync(accepted, fmt, request.is_disconnected, only=pass_)
    if write_cache:
        background.add_task(results.write_cache, accepted.digest, fmt, image, stats, who)
    return Response(
        image, media_type=media_type, headers=stats_headers(stats, "miss", accepted.digest)
    )
