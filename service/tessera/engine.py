"""The local render engine: devices, their workers and the render of one scene.

``Engine.render`` compiles the scene on the host, builds (or fetches) the specialised
program on every device, submits the image's tiles to the scheduler, waits, and, for
adaptive supersampling, refines the pixels whose neighbours differ by more than the
threshold in a second pass over the whole base image (so the result does not depend on
the tiling).
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .errors import RenderTimeout
from .render import RenderResult, RenderStats
from .scene.compile import CompiledScene, RenderOptions, compile_scene
from .scene.model import Scene
from .schedule.scheduler import Frame, LocalScheduler, WorkItem
from .schedule.tiles import Tile, split_tiles

DEFAULT_TILE = 128  # CPU: ~16 work-groups per launch; smaller tiles pay PoCL launch overhead
REFINE_CHUNK = 4096  # pixels per adaptive-refinement work item


def refine_mask(base: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels whose value differs from a 4-neighbour's by more than ``threshold`` in any
    channel (both pixels of such a pair are refined)."""
    m = np.zeros(base.shape[:2], dtype=bool)
    dx = np.abs(np.diff(base, axis=1)).max(axis=2) > threshold
    dy = np.abs(np.diff(base, axis=0)).max(axis=2) > threshold
    m[:, :-1] |= dx
    m[:, 1:] |= dx
    m[:-1, :] |= dy
    m[1:, :] |= dy
    return m


class Engine:
    """Local OpenCL devices behind a tile scheduler."""

    def __init__(self, devices: str | None = None, *, tile_size: int = DEFAULT_TILE, runners=None) -> None:
        from .device.runner import DeviceRunner, select_devices

        if runners is None:
            runners = [DeviceRunner(info, dev) for info, dev in select_devices(devices)]
        self.runners = runners
        self.tile_size = tile_size
        self.scheduler = LocalScheduler(runners)

    # ------------------------------------------------------------------ API
    def devices(self) -> list[dict]:
        return self.scheduler.devices()

    def close(self) -> None:
        self.scheduler.close()

    def compile(self, scene: Scene, *, scene_dir: str | None = None, options=None,
                texture_dir: str | None = None) -> CompiledScene:
        opts = options if isinstance(options, RenderOptions) else RenderOptions(**(options or {}))
        textures = None
        if any(True for _ in scene.textures):
            from .scene.textures import load_textures

            textures = load_textures(scene, scene_dir=scene_dir, texture_dir=texture_dir)
        return compile_scene(scene, options=opts, textures=textures)

    def render(self, scene: Scene, *, tile_size: int | None = None, on_tile=None,
               cancel: threading.Event | None = None, scene_dir: str | None = None,
               options=None, priority: int = 0, timeout: float | None = None,
               texture_dir: str | None = None) -> RenderResult:
        t_start = time.perf_counter()
        cs = self.compile(scene, scene_dir=scene_dir, options=options, texture_dir=texture_dir)
        return self.render_compiled(cs, tile_size=tile_size, on_tile=on_tile, cancel=cancel,
                                    priority=priority, timeout=timeout, t_start=t_start)

    def render_compiled(self, cs: CompiledScene, *, tile_size: int | None = None, on_tile=None,
                        cancel: threading.Event | None = None, priority: int = 0,
                        timeout: float | None = None, t_start: float | None = None) -> RenderResult:
        t_start = t_start or time.perf_counter()
        tile = tile_size or self.tile_size
        cancel = cancel or threading.Event()
        deadline = None if timeout is None else t_start + timeout

        # Build the variant on every healthy device now: compile time is not render time.
        compile_s, cache = self._warm_up(cs, tile)

        tiles = split_tiles(cs.width, cs.height, tile)
        frame = Frame(cs, [WorkItem(t) for t in tiles], cs.samples, tile, priority, on_tile, cancel)
        self._run(frame, deadline)
        image = np.zeros((cs.height, cs.width, 3), dtype=np.float32)
        for i, (pixels, _dev) in frame.results.items():
            t = tiles[i]
            image[t.y : t.y + t.h, t.x : t.x + t.w] = pixels
        render_s = (frame.last_end or 0) - (frame.first_start or 0)
        rays = frame.rays
        per_device = dict(frame.per_device)
        refined = 0

        if cs.adaptive_threshold is not None:
            mask = refine_mask(image, cs.adaptive_threshold)
            ids = np.flatnonzero(mask).astype(np.uint32)
            refined = len(ids)
            if refined:
                items = [WorkItem(Tile(k, 0, 0, 0, 0), ids[s : s + REFINE_CHUNK])
                         for k, s in enumerate(range(0, refined, REFINE_CHUNK))]
                f2 = Frame(cs, items, cs.adaptive_samples, tile, priority, None, cancel)
                self._run(f2, deadline)
                flat = image.reshape(-1, 3)
                for k, (vals, _dev) in f2.results.items():
                    flat[items[k].pixel_ids] = vals
                render_s += (f2.last_end or 0) - (f2.first_start or 0)
                rays += f2.rays
                for d, n in f2.per_device.items():
                    per_device[d] = per_device.get(d, 0) + n

        stats = RenderStats(
            width=cs.width, height=cs.height, samples=cs.samples, render_seconds=render_s,
            compile_seconds=compile_s, total_seconds=time.perf_counter() - t_start, rays=rays,
            tiles=len(tiles), compile_cache=cache, features=cs.features.compiled(),
            skipped=cs.features.skipped(), devices=[r.info.name for r in self.runners if r.healthy],
            tiles_per_device=per_device, refined_pixels=refined,
        )  # fmt: skip
        return RenderResult(image, stats)

    # ------------------------------------------------------------------ internals
    def _warm_up(self, cs: CompiledScene, tile: int) -> tuple[float, str]:
        from .errors import DeviceError, NoDeviceError

        healthy = [r for r in self.runners if r.healthy]
        if not healthy:
            raise NoDeviceError("no healthy OpenCL device left")
        t0 = time.perf_counter()
        caches: list[str] = []

        def one(r) -> None:
            try:
                caches.append(r.program(cs.features).cache)
                r.warm_up(cs, tile)
            except DeviceError as e:
                r.healthy, r.error = False, str(e)

        if len(healthy) == 1:
            one(healthy[0])
        else:
            with ThreadPoolExecutor(len(healthy)) as ex:
                list(ex.map(one, healthy))
        if not any(r.healthy for r in self.runners):
            raise NoDeviceError("kernel build failed on every device: " + "; ".join(
                f"{r.info.name}: {r.error}" for r in self.runners))
        order = {"miss": 0, "disk": 1, "memory": 2}
        cache = min(caches, key=order.__getitem__) if caches else "memory"
        return time.perf_counter() - t0, cache

    def _run(self, frame: Frame, deadline: float | None) -> None:
        self.scheduler.submit(frame)
        try:
            frame.wait(None if deadline is None else max(0.0, deadline - time.perf_counter()))
        except TimeoutError:
            frame.cancel()
            raise RenderTimeout("render ran past its time limit") from None


_default: Engine | None = None
_default_lock = threading.Lock()


def default_engine() -> Engine:
    """The process's engine on the devices of ``TESSERA_DEVICES`` (default: PoCL CPU)."""
    global _default
    with _default_lock:
        if _default is None:
            _default = Engine(os.environ.get("TESSERA_DEVICES"),
                              tile_size=int(os.environ.get("TESSERA_TILE_SIZE", DEFAULT_TILE)))
        return _default
