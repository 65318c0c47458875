"""A stand-in engine for API tests that need no OpenCL (the app factory injects it).

It follows ``tessera.engine.Engine``'s interface: ``render(scene or prepared scene, *, tile_size,
on_tile, cancel, scene_dir, options, priority)`` -> ``RenderResult`` and
``devices()``. Pixels are a function of the pixel only (a gradient), tiles come
out through ``on_tile``, ``cancel`` is checked between tiles, and ``delay_s``
per tile makes jobs slow enough to observe.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from tessera.errors import RenderCanceled
from tessera.render_result import RenderResult, RenderStats
from tessera.scene.prepared import PreparedScene
from tessera.schedule.tiles import TileResult, split_tiles


class FakeEngine:
    """Gradient images, real tiling, cancel between tiles."""

    def __init__(self, delay_s: float = 0.0, tile_size: int = 16):
        self.delay_s = delay_s
        self.tile_size = tile_size
        self.calls = 0
        self.prepared: PreparedScene | None = None
        self.lock = threading.Lock()

    def render(
        self,
        scene,
        *,
        tile_size=None,
        on_tile=None,
        cancel=None,
        scene_dir=None,
        options=None,
        priority=0,
        timeout=None,
        texture_dir=None,
    ) -> RenderResult:
        with self.lock:
            self.calls += 1
        if isinstance(scene, PreparedScene):
            self.prepared = scene  # what the service handed over (tests check it)
            scene = scene.model()
        w, h = scene.image.width, scene.image.height
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        image = np.stack([xs / max(w - 1, 1), ys / max(h - 1, 1), np.full_like(xs, 0.25)], -1)
        tiles = split_tiles(w, h, tile_size or self.tile_size)
        t0 = time.perf_counter()
        for i, t in enumerate(tiles):
            if cancel is not None and cancel.is_set():
                raise RenderCanceled("canceled")
            if self.delay_s:
                time.sleep(self.delay_s)
            if on_tile is not None:
                on_tile(
                    TileResult(
                        tile=t,
                        pixels=image[t.y : t.y + t.h, t.x : t.x + t.w],
                        device="fake",
                        seconds=self.delay_s,
                        rays=t.w * t.h,
                        tiles_done=i + 1,
                        tiles_total=len(tiles),
                    )
                )
        dt = time.perf_counter() - t0
        stats = RenderStats(
            width=w,
            height=h,
            samples=scene.image.samples,
            render_seconds=dt,
            total_seconds=dt,
            rays=w * h,
            tiles=len(tiles),
            compile_cache="memory",
            features=["sphere"],
            devices=["fake"],
        )
        return RenderResult(image=image, stats=stats)

    def devices(self) -> list[dict]:
        return [
            {
                "id": 0,
                "name": "fake",
                "type": "cpu",
                "platform": "none",
                "healthy": True,
                "error": None,
                "tiles": 0,
                "busy_seconds": 0.0,
                "rays": 0,
            }
        ]
