"""``POST /v1/estimate``: what a render would cost on this server's devices, before it
runs (``tessera.estimate``: the scene compiled as for its render and a probe of its frame).

The body is a scene (as ``POST /v1/render`` takes), ``{"scene": S, "frames": "1-48"}`` for
frames of an animated scene, or ``{"scenes": [S, ...]}`` for a batch. The probe renders run
on the synchronous pool (``limits.max_sync_renders`` at once) at low priority, within
``limits.sync_timeout_s``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse

from ...errors import FieldError, SceneError
from ...estimate import combine, estimate
from ...scene.animation import parse_frames
from .. import guard
from ..deps import State, owner
from ..scenes import accept_scene

router = APIRouter(prefix="/v1", tags=["estimate"], dependencies=[Depends(owner)])

MAX_ESTIMATE_SCENES = 64  # scenes one estimate request may hold


def _accept(body: bytes, limits, texture_dir) -> list[tuple[Any, list[int] | None]]:
    """(prepared scene, frames or None) per scene of the body."""
    data = guard.load_json(body, limits.max_json_depth)
    if isinstance(data, dict) and "scenes" in data:
        extra = sorted(set(data) - {"scenes"})
        if extra:
            raise SceneError([FieldError(extra[0], "unknown key beside scenes")])
        scenes = data["scenes"]
        if not isinstance(scenes, list) or not scenes:
            raise SceneError([FieldError("scenes", "must be a non-empty list of scenes")])
        if len(scenes) > MAX_ESTIMATE_SCENES:
            raise SceneError(
                [FieldError("scenes", f"at most {MAX_ESTIMATE_SCENES} scenes per estimate")]
            )
        return [
            (accept_scene(s, limits, texture_dir, f"scenes[{i}]"), None)
            for i, s in enumerate(scenes)
        ]
    if isinstance(data, dict) and "scene" in data:
        extra = sorted(set(data) - {"scene", "frames"})
        if extra:
            raise SceneError([FieldError(extra[0], "unknown key beside scene and frames")])
        prepared = accept_scene(data["scene"], limits, texture_dir, "scene")
        frames = data.get("frames")
        if frames is None:
            return [(prepared, None)]
        if not isinstance(frames, str):
            raise SceneError([FieldError("frames", "must be a frame list like 1-48 or 1,5,10-20")])
        if prepared.model().animation is None:
            raise SceneError([FieldError("frames", "the scene has no animation block")])
        try:
            return [(prepared, parse_frames(frames))]
        except ValueError as e:
            raise SceneError([FieldError("frames", str(e))]) from None
    return [(accept_scene(data, limits, texture_dir), None)]


@router.post(
    "/estimate",
    summary="Predict a render's time on this server",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"type": "object"}}},
        }
    },
)
async def estimate_route(request: Request, state: State) -> JSONResponse:
    """``{"seconds": per frame, "total_seconds", "frames", "scenes", "probe_seconds",
    "parts": [per probed frame: compile, render and encode seconds, method]}``. Seconds
    are this server's wall time for the render itself (host compile, devices, encoding),
    not time waiting in a queue."""
    s = state.settings
    body = await request.body()
    tdir = str(s.texture_dir) if s.texture_dir else None
    accepted = await state.prepare(_accept, body)
    t0 = time.perf_counter()
    engine = await state.wait_engine(s.limits.sync_timeout_s)  # as a render does at start-up
    cancel = threading.Event()

    def work() -> tuple[bytes, dict]:
        parts = [estimate(engine, p, frames=f, texture_dir=tdir) for p, f in accepted]
        return b"", combine(parts).as_dict()

    _, result = await state.run_sync(
        work, cancel, max(0.001, s.limits.sync_timeout_s - (time.perf_counter() - t0))
    )
    result["request_seconds"] = round(time.perf_counter() - t0, 6)
    return JSONResponse(result)
