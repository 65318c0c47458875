"""The one entry point for rendering a scene on OpenCL devices.

``render(scene)`` compiles the scene on the host (float64), picks/builds the
specialised kernel variant, splits the image into tiles, runs them on the
local devices through the tile scheduler and assembles the linear float image.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from .engine import Engine, default_engine
from .render_result import RenderResult, RenderStats
from .scene.model import Scene

TileCallback = Callable[["TileResult"], None]  # noqa: F821  (schedule.tiles.TileResult)


def render(
    scene: Scene,
    *,
    tile_size: int | None = None,
    on_tile: TileCallback | None = None,
    cancel: threading.Event | None = None,
    scene_dir: str | None = None,
    options: dict | None = None,
    devices: str | None = None,
) -> RenderResult:
    """Render ``scene`` on the process's default local engine (see ``engine.py``), or, with
    ``devices``, on an engine opened for that device selection and closed afterwards."""
    kw = dict(
        tile_size=tile_size, on_tile=on_tile, cancel=cancel, scene_dir=scene_dir, options=options
    )
    if devices is None:
        return default_engine().render(scene, **kw)
    engine = Engine(devices)
    try:
        return engine.render(scene, **kw)
    finally:
        engine.close()


__all__ = ["RenderResult", "RenderStats", "TileCallback", "render"]
