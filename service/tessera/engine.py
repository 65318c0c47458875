"""The local render engine: devices, their workers and the render of one scene.

``Engine.render`` compiles the scene on the host, builds (or fetches) the specialised
program on every device (``Scheduler.prepare``), submits the frame to the scheduler (which
cuts it into tiles of each device's own size and hands them out centre-out), waits, and, for
adaptive supersampling, refines the pixels whose neighbours differ by more than the
threshold in a second pass over the whole base image (so the result does not depend on
the tiling).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from . import memory
from .errors import RenderCanceled, RenderTimeout
from .render_result import RenderResult, RenderStats
from .scene.compile import CompiledScene, RenderOptions, compile_scene
from .scene.compile.budget import DEFAULT_MAX_SCENE_BYTES
from .scene.model import Scene
from .scene.prepared import PreparedScene, load_assets
from .schedule.scheduler import Frame, FrameHandle, LocalScheduler, Scheduler
from .schedule.tiles import TilePolicy

DEFAULT_TILE = TilePolicy.base  # the per-device policy's defaults (schedule/tiles.py)
GPU_TILE_MIN = TilePolicy.gpu_min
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


def compile_with_assets(
    scene: Scene | PreparedScene,
    *,
    scene_dir: str | None = None,
    options=None,
    texture_dir: str | None = None,
    max_scene_bytes: int | None = DEFAULT_MAX_SCENE_BYTES,
) -> CompiledScene:
    """Compile a scene with its textures and meshes: a :class:`PreparedScene`'s own, loaded
    when it was prepared, else loaded now (files from ``scene_dir``, else the server's
    ``texture_dir``); :class:`SceneTooLarge` (naming the estimate) when the compiled scene
    would exceed ``max_scene_bytes``."""
    opts = options if isinstance(options, RenderOptions) else RenderOptions(**(options or {}))
    if isinstance(scene, PreparedScene) and scene.assets_loaded:
        textures, meshes = scene.textures, scene.meshes
        model = scene.model()
    else:
        model = scene.model() if isinstance(scene, PreparedScene) else scene
        textures, meshes = load_assets(
            model, scene_dir=scene_dir, asset_dir=texture_dir, max_scene_bytes=max_scene_bytes
        )
    return compile_scene(model, options=opts, textures=textures or None, meshes=meshes or None)


class Engine:
    """Compile a scene and hand its frames to a :class:`Scheduler` (the local OpenCL
    devices by default, ``schedule.cluster.RayScheduler`` for a Ray cluster).

    Tile size has one meaning: the scheduler's per-device :class:`TilePolicy` (a CPU takes
    ``tile_size``, a GPU ``tile_size * 2**k >= gpu_tile_min``); ``render(tile_size=N)`` is
    an explicit override that makes every device use N. The image depends on neither: a
    pixel is a pure function of scene and pixel.
    """

    def __init__(
        self,
        devices: str | None = None,
        *,
        tile_size: int = DEFAULT_TILE,
        gpu_tile_min: int = GPU_TILE_MIN,
        scheduler: Scheduler | None = None,
        stand_in: bool = True,
        max_scene_bytes: int | None = DEFAULT_MAX_SCENE_BYTES,
    ) -> None:
        # Let the generic variant render while a new specialised one builds (a service);
        # False: always wait for the specialised build (benchmarks: no background compile
        # competes with the timed renders).
        self.stand_in = stand_in
        self.max_scene_bytes = max_scene_bytes  # compiled-size budget (None: no limit)
        # the server-wide memory budget every render is admitted to (None: none; the
        # service sets it, see tessera.memory)
        self.memory: memory.MemoryBudget | None = None
        self.scheduler: Scheduler = scheduler or LocalScheduler.open(
            devices, policy=TilePolicy(base=tile_size, gpu_min=gpu_tile_min)
        )

    # ------------------------------------------------------------------ API
    def devices(self) -> list[dict]:
        """Every device with its health, tile size and counters (``GET /v1/devices``)."""
        return self.scheduler.devices()

    def close(self) -> None:
        """Stop the device workers."""
        self.scheduler.close()

    def compile(
        self,
        scene: Scene | PreparedScene,
        *,
        scene_dir: str | None = None,
        options=None,
        texture_dir: str | None = None,
    ) -> CompiledScene:
        """The host side of a render: scene -> flat arrays (textures and meshes loaded)."""
        return compile_with_assets(
            scene,
            scene_dir=scene_dir,
            options=options,
            texture_dir=texture_dir,
            max_scene_bytes=self.max_scene_bytes,
        )

    def render(
        self,
        scene: Scene | PreparedScene,
        *,
        tile_size: int | None = None,
        on_tile=None,
        cancel: threading.Event | None = None,
        scene_dir: str | None = None,
        options=None,
        priority: int = 0,
        timeout: float | None = None,
        texture_dir: str | None = None,
    ) -> RenderResult:
        """Render ``scene``; ``on_tile`` gets each tile as it lands (from device threads).
        With a memory budget the render is admitted first (waiting within ``timeout``)
        unless this thread runs under its caller's reservation (``memory.holding``)."""
        t_start = time.perf_counter()
        with memory.admit(self.memory, scene, wait_s=timeout, cancel=cancel) as res:
            cs = self.compile(scene, scene_dir=scene_dir, options=options, texture_dir=texture_dir)
            memory.scene_compiled(res, scene, cs.nbytes())
            return self.render_compiled(
                cs,
                tile_size=tile_size,
                on_tile=on_tile,
                cancel=cancel,
                priority=priority,
                timeout=timeout,
                t_start=t_start,
            )

    def render_compiled(
        self,
        cs: CompiledScene,
        *,
        tile_size: int | None = None,
        on_tile=None,
        cancel: threading.Event | None = None,
        priority: int = 0,
        timeout: float | None = None,
        t_start: float | None = None,
        order: str = "centre",
    ) -> RenderResult:
        """Render an already compiled scene (see ``render``)."""
        t_start = t_start or time.perf_counter()
        cancel = cancel or threading.Event()
        deadline = None if timeout is None else t_start + timeout
        cs, stand_in = self.scheduler.variant(cs, stand_in=self.stand_in)
        frame = Frame(cs, cs.samples, tile_size=tile_size, order=order, priority=priority)

        # Build the variant on every healthy device now: compile time is not render time.
        compile_s, cache = self.scheduler.prepare(frame)
        cache = stand_in or cache
        handle = self._run(frame, deadline, cancel, on_tile)
        image = np.zeros((cs.height, cs.width, 3), dtype=np.float32)
        raw = None  # image.passes: the kernels' passes records (tessera/passes.py)
        if cs.features.passes:
            from .passes import RAW_FIELDS

            raw = np.zeros((cs.height, cs.width, RAW_FIELDS), dtype=np.float32)
        for r in handle.results:
            t = r.tile
            image[t.y : t.y + t.h, t.x : t.x + t.w] = r.pixels
            if raw is not None and r.passes is not None:
                raw[t.y : t.y + t.h, t.x : t.x + t.w] = r.passes
        handles = [handle]
        refined = 0

        if cs.adaptive_threshold is not None:
            mask = refine_mask(image, cs.adaptive_threshold)
            ids = np.flatnonzero(mask).astype(np.uint32)
            refined = len(ids)
            if refined:
                f2 = Frame(
                    cs, cs.adaptive_samples, pixel_ids=ids, chunk=REFINE_CHUNK, priority=priority
                )
                h2 = self._run(f2, deadline, cancel, None)
                flat = image.reshape(-1, 3)
                for r in h2.results:
                    flat[r.pixel_ids] = r.pixels
                    if raw is not None and r.passes is not None:
                        raw.reshape(-1, raw.shape[2])[r.pixel_ids] = r.passes
                handles.append(h2)

        passes = {}
        if raw is not None:  # before the stats: the whole call's time includes it
            from .passes import assemble

            passes = assemble(raw, cs, cs.passes)
        per_device: dict[str, int] = {}
        seconds: dict[str, float] = {}
        for h in handles:
            for d, n in h.tiles_per_device.items():
                per_device[d] = per_device.get(d, 0) + n
            for d, sec in h.seconds_per_device.items():
                seconds[d] = seconds.get(d, 0.0) + sec
        stats = RenderStats(
            width=cs.width,
            height=cs.height,
            samples=cs.samples,
            render_seconds=sum((h.last_end or 0) - (h.first_start or 0) for h in handles),
            compile_seconds=compile_s,
            total_seconds=time.perf_counter() - t_start,
            rays=sum(h.rays for h in handles),
            tiles=handle.tiles_total,
            compile_cache=cache,
            features=cs.features.compiled(),
            skipped=cs.features.skipped(),
            devices=[d["label"] for d in self.scheduler.devices() if d["healthy"]],
            tiles_per_device=per_device,
            refined_pixels=refined,
            tile_size=handle.tile_size,
            tile_sizes=dict(handle.tile_sizes),
            tiles_rendered=sum(per_device.values()),
            requeued_tiles=sum(h.requeued for h in handles),
            device_seconds={d: round(v, 6) for d, v in seconds.items()},
            kernel_seconds=sum(h.kernel_seconds for h in handles),
        )
        return RenderResult(image, stats, passes)

    def prewarm(self) -> None:
        """Build the generic (all-features) float variants and their launch shapes in the
        background, so a scene of a new kind renders at once with them while its specialised
        variant compiles (a service calls this at start-up)."""
        probe = Scene.model_validate(
            {"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]}, "image": {"width": 8, "height": 8}}
        )
        self.scheduler.prewarm(self.compile(probe))

    # ------------------------------------------------------------------ internals
    def _run(
        self, frame: Frame, deadline: float | None, cancel: threading.Event, on_tile
    ) -> FrameHandle:
        handle = self.scheduler.submit(frame, on_tile=on_tile, cancel=cancel)
        try:
            handle.wait(None if deadline is None else max(0.0, deadline - time.perf_counter()))
        except TimeoutError:
            self.scheduler.cancel(handle)
            raise RenderTimeout("render ran past its time limit") from None
        except RenderCanceled:
            self.scheduler.cancel(handle)
            raise
        return handle


_default: Engine | None = None
_default_lock = threading.Lock()


def default_engine() -> Engine:
    """The process's engine on the devices and tile size of the settings
    (``TESSERA_DEVICES``, ``TESSERA_TILE_SIZE``; default the PoCL CPU device)."""
    global _default
    with _default_lock:
        if _default is None:
            from .engine_settings import engine_settings

            settings = engine_settings()
            _default = Engine(settings.devices, tile_size=settings.tile_size or DEFAULT_TILE)
        return _default
