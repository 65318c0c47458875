"""Rendering an animated scene's frames (``tessera render --frames``).

The scene's textures and meshes are read and decoded once for the whole sequence (the
files a scene names do not change with the frame); each frame's static scene
(``scene/animation.scene_at``) is compiled on a host thread while the devices render the
frame before it, so host work and rendering overlap. A frame whose objects do not move
keeps the scene's flattened primitives; meshes keep their bottom-level BVHs
(``scene/compile/geometry.pack_meshes`` caches them per loaded mesh).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from .engine import Engine
from .render_result import RenderResult
from .scene.animation import scene_at
from .scene.compile import CompiledScene, compile_scene
from .scene.model import Scene
from .scene.prepared import PreparedScene, load_assets


@dataclass
class FrameResult:
    """One rendered frame: its number, its static scene and the render."""

    frame: int
    scene: Scene
    result: RenderResult
    host_seconds: float  # building and compiling the frame's scene (overlapped with renders)


def render_sequence(
    engine: Engine,
    scene: Scene | PreparedScene,
    frames: list[int],
    *,
    scene_dir: str | None = None,
    texture_dir: str | None = None,
    tile_size: int | None = None,
    cancel: threading.Event | None = None,
    timeout: float | None = None,
) -> Iterator[FrameResult]:
    """Render ``frames`` of an animated scene in order, yielding each as it is done.
    ``timeout`` bounds each frame's render. Quality or budget scenes refine each frame
    progressively (``tessera.progressive``)."""
    from .progressive import is_progressive, render_progressive

    model = scene.model() if isinstance(scene, PreparedScene) else scene
    if model.animation is None:
        raise ValueError("the scene has no animation block: there are no frames to render")
    if not frames:
        return
    if isinstance(scene, PreparedScene) and scene.assets_loaded:
        textures, meshes = scene.textures, scene.meshes
    else:
        textures, meshes = load_assets(
            scene_at(model, frames[0]),
            scene_dir=scene_dir,
            asset_dir=texture_dir,
            max_scene_bytes=engine.max_scene_bytes,
        )

    def build(frame: int) -> tuple[Scene, CompiledScene | None, float]:
        t0 = time.perf_counter()
        s = scene_at(model, frame)
        cs = None
        if not is_progressive(s):
            cs = compile_scene(s, textures=textures or None, meshes=meshes or None)
        return s, cs, time.perf_counter() - t0

    with ThreadPoolExecutor(1, thread_name_prefix="tessera-sequence") as pool:
        pending = pool.submit(build, frames[0])
        for i, frame in enumerate(frames):
            s, cs, host = pending.result()
            if i + 1 < len(frames):
                pending = pool.submit(build, frames[i + 1])
            if cs is None:
                result = render_progressive(engine, s, tile_size=tile_size, scene_dir=scene_dir)
                yield FrameResult(frame, s, result, host)
                continue
            result = engine.render_compiled(cs, tile_size=tile_size, cancel=cancel, timeout=timeout)
            yield FrameResult(frame, s, result, host)
