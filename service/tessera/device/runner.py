"""One OpenCL device: its context and queue, its program cache, the scene buffers uploaded
to it (once per scene, shared by every tile) and the launch of one tile.

A ``DeviceRunner`` is driven by exactly one worker thread (pyopencl kernel objects are not
thread-safe), so kernels are fetched once per program and reused.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import OrderedDict

import numpy as np

from .. import abi as L
from ..passes import RAW_FIELDS as PASS_FLOATS  # floats a pixel in the passes buffer
from ..scene.compile import SHARED_ARRAYS, CompiledScene
from .info import DeviceCounters, DeviceInfo
from .program import BuiltProgram, ProgramCache

LOCAL = 8  # work-group edge: global sizes are padded to multiples of it
SCENE_SLOTS = 4  # scenes whose buffers stay resident per device
DERIVED_SLOTS = 16  # derived scenes (own params, a base's other buffers) kept per device
SCENE_ARGS = 9  # leading kernel arguments that are scene buffers (_SceneBuffers.args)


class _SceneBuffers:
    """A scene's device buffers. With ``share`` (its base scene's, CompiledScene.derive)
    only ``params`` is uploaded and the rest are the base's; with ``params=False`` all but
    ``params`` (a base first met through a derived scene: its own camera constants come
    with its own first use, ``ensure_params``)."""

    def __init__(
        self, ctx, cs: CompiledScene, share: _SceneBuffers | None = None, params: bool = True
    ) -> None:
        self.ctx = ctx
        self.base_key = ""  # a derived scene's base (its shared buffers' owner)
        self.params = self._buf(cs.params) if params else None
        for name in SHARED_ARRAYS:  # a derived scene's are its base's (CompiledScene.derive)
            setattr(
                self,
                name,
                getattr(share, name) if share is not None else self._buf(getattr(cs, name)),
            )

    def _buf(self, a: np.ndarray):
        import pyopencl as cl

        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        return cl.Buffer(self.ctx, flags, hostbuf=np.ascontiguousarray(a))

    def ensure_params(self, cs: CompiledScene) -> None:
        if self.params is None:
            self.params = self._buf(cs.params)

    def args(self) -> tuple:
        """The scene's buffers in the order of the kernels' TRACE_ARGS (kernels/entry/render.cl)."""
        return (
            self.params,
            self.objects,
            self.materials,
            self.lights,
            self.nodes,
            self.order,
            self.texels,
            self.texture_info,
            self.geometry,
        )


class DeviceRunner:
    """Runs tiles on one device."""

    def __init__(self, info: DeviceInfo, device) -> None:
        import pyopencl as cl

        self.info = info
        self.device = device
        self.context = cl.Context([device])
        # Profiling events cost ~7 us a launch on PoCL (a tile takes ~1 ms): always on, so
        # every launch made through ``launch`` reports its device time.
        try:
            self.queue = cl.CommandQueue(
                self.context, device, properties=cl.command_queue_properties.PROFILING_ENABLE
            )
            self.profiling = True
        except cl.Error:
            self.queue = cl.CommandQueue(self.context, device)
            self.profiling = False
        self.programs = ProgramCache(self.context, device)
        self.counters = DeviceCounters()
        self.healthy = True
        self.error: str | None = None
        self._scenes: OrderedDict[str, _SceneBuffers] = OrderedDict()
        self._derived: OrderedDict[str, _SceneBuffers] = OrderedDict()
        self._scene_lock = threading.Lock()
        self._local = threading.local()  # kernels and output buffers, per calling thread
        self._warm: set[tuple] = set()
        self._warm_lock = threading.Lock()
        self._preparing: set[tuple] = set()
        self.fault_after: int | None = None  # tests: fail after this many tiles

    # ------------------------------------------------------------------ TileRunner
    def ready(self, features) -> bool:
        """The variant is built in this process or saved on disk."""
        return self.programs.ready(features)

    def prepare(self, cs: CompiledScene, tile_size: int | None) -> str:
        """Build (or fetch) the variant and, with a tile size, its launch shape; returns
        the cache level."""
        cache = self.program(cs.features).cache
        if tile_size:
            self.warm_up(cs, tile_size)
        return cache

    def render(
        self, cs: CompiledScene, item, tile_size: int, samples: int
    ) -> tuple[np.ndarray, int, float | None]:
        """Render a scheduler's work item (a tile, or a chunk of a pixel list): (pixels,
        rays, kernel seconds from profiling events, None where profiling is off)."""
        programs = getattr(self._local, "programs", None)
        if programs is None:
            programs = self._local.programs = {}
        try:
            bp = programs.get(cs.features)
            if bp is None:  # one lookup per variant and thread, not per tile
                bp = programs[cs.features] = self.program(cs.features)
                if len(programs) > 16:
                    programs.pop(next(iter(programs)))
            if item.pixel_ids is not None:
                pixels, rays = self.render_pixels(cs, item.pixel_ids, samples, bp=bp)
            else:
                t = item.tile
                pixels, rays = self.render_tile(cs, t.x, t.y, t.w, t.h, tile_size, samples, bp=bp)
            _, kernel_s = self.collect_launches()
        except Exception:
            try:  # drop the failed launch's events
                self.collect_launches()
            except Exception:  # noqa: BLE001 - the device is going out anyway
                pass
            raise
        return pixels, rays, (kernel_s if self.profiling else None)

    def recover(self, error: BaseException) -> bool:
        """A local device that failed a launch stays out of service."""
        return False

    def describe(self) -> dict:
        """Where it is and its program cache counters, for ``devices()``."""
        return {
            "backend": "local",
            "node": socket.gethostname(),
            "program_cache_hits": self.programs.hits,
            "program_cache_misses": self.programs.misses,
        }

    # ------------------------------------------------------------------ resources
    def program(self, features) -> BuiltProgram:
        return self.programs.get(features)

    def _kernel(self, bp: BuiltProgram, name: str):
        import pyopencl as cl

        cache = getattr(self._local, "kernels", None)
        if cache is None:
            cache = self._local.kernels = {}
        ks = cache.setdefault(id(bp.program), (bp.program, {}))[1]
        if name not in ks:
            ks[name] = cl.Kernel(bp.program, name)
        return ks[name]

    def _scene(self, cs: CompiledScene) -> _SceneBuffers:
        with self._scene_lock:
            return self._scene_locked(cs)

    def _scene_locked(self, cs: CompiledScene) -> _SceneBuffers:
        """The scene's buffers, uploaded at its first use. A derived scene (a progressive
        pass, an estimate's probe: CompiledScene.derive) uploads its ``params`` only and
        takes the rest from its base's slot (made, without the base's params, if the base
        is not resident), which it keeps fresh; derived scenes have slots of their own
        (DERIVED_SLOTS), so passes never evict the scenes."""
        derived = bool(cs.base_key) and cs.base_key != cs.key
        if derived:
            base = self._slot(self._scenes, SCENE_SLOTS, cs.base_key, cs, params=False)
            sb = self._derived.get(cs.key)
            if sb is None:
                sb = _SceneBuffers(self.context, cs, share=base)
                sb.base_key = cs.base_key
                self._put(self._derived, DERIVED_SLOTS, cs.key, sb)
            else:
                self._derived.move_to_end(cs.key)
            return sb
        sb = self._slot(self._scenes, SCENE_SLOTS, cs.key, cs)
        sb.ensure_params(cs)
        return sb

    def _slot(self, slots, bound: int, key: str, cs: CompiledScene, params: bool = True):
        sb = slots.get(key)
        if sb is None:
            sb = _SceneBuffers(self.context, cs, params=params)
            self._put(slots, bound, key, sb)
        else:
            slots.move_to_end(key)
        return sb

    def _put(self, slots, bound: int, key: str, sb: _SceneBuffers) -> None:
        slots[key] = sb
        while len(slots) > bound:
            gone, _ = slots.popitem(last=False)
            if slots is self._scenes:  # its derived scenes go with it (they hold its buffers)
                for k in [k for k, d in self._derived.items() if d.base_key == gone]:
                    del self._derived[k]

    def _output(self, n: int):
        import pyopencl as cl

        loc = self._local
        if getattr(loc, "out", None) is None or loc.out_size < n:
            loc.out = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, size=max(n, 1) * 16)
            loc.out_size = n
        return loc.out

    def _pass_output(self, n: int):
        """The passes buffer (PASS_FLOATS floats a pixel) of a variant with ``passes``."""
        import pyopencl as cl

        loc = self._local
        if getattr(loc, "pass_out", None) is None or loc.pass_out_size < n:
            loc.pass_out = cl.Buffer(
                self.context, cl.mem_flags.WRITE_ONLY, size=max(n, 1) * 4 * PASS_FLOATS
            )
            loc.pass_out_size = n
        return loc.pass_out

    def _with_passes(self, k, bp: BuiltProgram, n: int):
        """Bind the passes buffer where the variant writes passes; returns it or None."""
        if not bp.features.passes:
            return None
        buf = self._pass_output(n)
        k.set_arg(SCENE_ARGS + 8, buf)
        return buf

    def _read_passes(self, buf, n: int, colour: np.ndarray) -> np.ndarray:
        """``colour`` (n, 3) with the n pixels' passes appended: (n, 3 + PASS_FLOATS)."""
        import pyopencl as cl

        if buf is None:
            return colour
        res = np.empty((max(n, 1), PASS_FLOATS), dtype=np.float32)
        cl.enqueue_copy(self.queue, res, buf, is_blocking=True)
        return np.concatenate([colour, res[:n]], axis=1)

    def _bind_scene(self, k, sb: _SceneBuffers, n: int) -> None:
        """Set the scene's buffer arguments of kernel ``k`` unless they are already set."""
        bound = getattr(self._local, "bound", None)
        if bound is None:
            bound = self._local.bound = {}
        if bound.get(id(k)) is not sb:
            for i, b in enumerate(sb.args()[:n]):
                k.set_arg(i, b)
            bound[id(k)] = sb

    # ------------------------------------------------------------------ launch wrapper
    def launch(
        self,
        kernel,
        global_size: tuple[int, ...],
        local_size: tuple[int, ...] | None,
        wait_for=None,
    ):
        """Enqueue ``kernel``: every kernel launch of this runner goes through here.

        The event is kept (per calling thread) until :meth:`collect_launches` reads its
        profiling times, after the work that follows it has completed, so the wrapper
        adds no synchronisation of its own. Returns the event."""
        import pyopencl as cl

        ev = cl.enqueue_nd_range_kernel(
            self.queue, kernel, global_size, local_size, wait_for=wait_for
        )
        events = getattr(self._local, "events", None)
        if events is None:
            events = self._local.events = []
        events.append(ev)
        return ev

    def collect_launches(self) -> tuple[int, float]:
        """The launches made by this thread since the last call and their device seconds
        (from profiling events; 0.0 where profiling is off). Adds both to the counters."""
        import pyopencl as cl

        events = getattr(self._local, "events", None) or []
        self._local.events = []
        seconds = 0.0
        for ev in events:
            try:
                ev.wait()
                if self.profiling:
                    seconds += (ev.profile.end - ev.profile.start) * 1e-9
            except cl.Error:  # a failed launch raised where it was made; nothing to time
                pass
        if events:
            self.counters.record_launches(len(events), seconds)
        return len(events), seconds

    def _no_ids(self):
        """A one-element placeholder for the pixel-list argument in tile mode."""
        import pyopencl as cl

        if getattr(self, "_ids_placeholder", None) is None:
            self._ids_placeholder = cl.Buffer(self.context, cl.mem_flags.READ_ONLY, size=4)
        return self._ids_placeholder

    @staticmethod
    def padded(n: int) -> int:
        return (n + LOCAL - 1) // LOCAL * LOCAL

    def prepare_in_background(self, cs: CompiledScene, tile_size: int) -> None:
        """Build ``cs.features`` and compile its work-group function for ``tile_size`` on a
        daemon thread (no-op while one is under way for the same variant and size)."""
        key = (cs.features, self.padded(tile_size))
        with self._warm_lock:
            if key in self._preparing:
                return
            self._preparing.add(key)

        def work() -> None:
            try:
                self.warm_up(cs, tile_size)
            except Exception:  # noqa: BLE001 - a failed build surfaces on the next render
                pass
            finally:
                with self._warm_lock:
                    self._preparing.discard(key)

        threading.Thread(target=work, name=f"tessera-prepare{self.info.index}", daemon=True).start()

    def warm_up(self, cs: CompiledScene, tile_size: int) -> float:
        """Build (or fetch) the program and make PoCL compile the work-group function for
        this launch shape now, so tile timings are render time only. Returns seconds."""
        t0 = time.perf_counter()
        bp = self.program(cs.features)
        key = (id(bp.program), self.padded(tile_size))
        with self._warm_lock:
            if key not in self._warm:
                self.render_tile(cs, 0, 0, 0, 0, tile_size, 1, bp=bp, fault=False)
                self._warm.add(key)
        return time.perf_counter() - t0

    # ------------------------------------------------------------------ launches
    def render_tile(
        self,
        cs: CompiledScene,
        x: int,
        y: int,
        w: int,
        h: int,
        tile_size: int,
        samples: int,
        bp: BuiltProgram | None = None,
        fault: bool = True,
    ) -> tuple[np.ndarray, int]:
        """Render the w x h tile at (x, y); the launch is padded to ``tile_size`` so every
        tile of a render uses the same work-group function. Returns (pixels, rays)."""
        import pyopencl as cl

        if fault:
            self._maybe_fault()
        bp = bp or self.program(cs.features)
        sb = self._scene(cs)
        k = self._kernel(bp, "render")
        size = max(tile_size, w, h)
        # gx x gy work-items, padded to the tile size so every tile runs the same work-group
        # function; each traces one packet of W pixels, a 4 x W/4 block (kernels/entry/render.cl
        # reads only the launch's size: gx * W >= the tile's width, gy >= its height, gy a
        # multiple of LOCAL and so of W/4).
        gx = (size + self.programs.packet - 1) // self.programs.packet
        gy = self.padded(size)
        out = self._output(max(w * h, 1))
        self._bind_scene(k, sb, SCENE_ARGS)
        # the kernel takes the grid edge n of the n x n sub-pixel grid
        for i, v in enumerate((x, y, w, h, math.isqrt(samples)), start=SCENE_ARGS):
            k.set_arg(i, np.int32(v))
        k.set_arg(SCENE_ARGS + 5, self._no_ids())
        k.set_arg(SCENE_ARGS + 6, np.int32(0))  # tile mode
        k.set_arg(SCENE_ARGS + 7, out)
        pbuf = self._with_passes(k, bp, max(w * h, 1))
        self.launch(k, (gx, gy), (gx, LOCAL))
        res = np.empty((max(w * h, 1), 4), dtype=np.float32)
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        res = res[: w * h]
        rays = int(res[:, 3].sum(dtype=np.float64))
        if pbuf is not None:  # colour, then the passes: (h, w, 3 + PASS_FLOATS)
            px = self._read_passes(pbuf, w * h, res[:, :3])
            return px.reshape(h, w, px.shape[1]), rays
        return res[:, :3].reshape(h, w, 3), rays

    def render_pixels(
        self, cs: CompiledScene, ids: np.ndarray, samples: int, bp: BuiltProgram | None = None
    ) -> tuple[np.ndarray, int]:
        """Render a list of pixel ids (y * width + x) with ``samples`` per pixel."""
        import pyopencl as cl

        self._maybe_fault()
        bp = bp or self.program(cs.features)
        sb = self._scene(cs)
        k = self._kernel(bp, "render")
        n = len(ids)
        ids_buf = cl.Buffer(
            self.context,
            cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
            hostbuf=np.ascontiguousarray(ids, dtype=np.uint32),
        )
        out = self._output(n)
        self._bind_scene(k, sb, SCENE_ARGS)
        for i, v in enumerate((0, 0, 0, 0, math.isqrt(samples)), start=SCENE_ARGS):
            k.set_arg(i, np.int32(v))
        k.set_arg(SCENE_ARGS + 5, ids_buf)
        k.set_arg(SCENE_ARGS + 6, np.int32(n))  # list mode
        k.set_arg(SCENE_ARGS + 7, out)
        pbuf = self._with_passes(k, bp, max(n, 1))
        packets = (n + self.programs.packet - 1) // self.programs.packet
        self.launch(k, (self.padded(max(packets, 1)),), (LOCAL,))
        res = np.empty((max(n, 1), 4), dtype=np.float32)
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        res = res[:n]
        return self._read_passes(pbuf, n, res[:, :3]), int(res[:, 3].astype(np.int64).sum())

    def _probe(
        self,
        cs: CompiledScene,
        name: str,
        origins: np.ndarray,
        dirs: np.ndarray,
        row: tuple[int, ...],
        dtype: type,
        *,
        tmax: np.ndarray | None = None,
        bp: BuiltProgram | None = None,
    ) -> np.ndarray:
        """Run the probe kernel ``name`` over world-space rays (n, 3), mapped into the
        kernel's normalized camera-relative space in float64 first, exactly as the scene
        was (``tmax``, world units, goes in the directions' fourth lane); returns what it
        wrote, n rows of shape ``row`` and type ``dtype``."""
        import pyopencl as cl

        bp = bp or self.program(cs.features)
        sb = self._scene(cs)
        k = self._kernel(bp, name)
        o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
        d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
        o, d = np.broadcast_arrays(o, d)
        n = len(o)
        o4 = np.zeros((n, 4), dtype=np.float32)
        d4 = np.zeros((n, 4), dtype=np.float32)
        o4[:, :3] = (o - cs.eye) / cs.scale
        d4[:, :3] = d
        if tmax is not None:
            d4[:, 3] = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,)) / cs.scale
        res = np.empty((max(n, 1), *row), dtype=dtype)
        mf = cl.mem_flags
        ob = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o4)
        db = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d4)
        out = cl.Buffer(self.context, mf.WRITE_ONLY, size=res.nbytes)
        k.set_args(*sb.args(), ob, db, np.int32(n), out)
        packets = (n + self.programs.packet - 1) // self.programs.packet
        self.launch(k, (self.padded(max(packets, 1)),), (LOCAL,))
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        self.collect_launches()
        return res[:n]

    def probe_rays(
        self,
        cs: CompiledScene,
        origins: np.ndarray,
        dirs: np.ndarray,
        bp: BuiltProgram | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Closest hit of world-space rays (n, 3) against the compiled scene: (t, normal) in
        world units (t = inf on a miss). The rays are mapped into the kernel's normalized
        camera-relative space in float64 first, exactly as the scene was."""
        res = self._probe(cs, "probe_rays", origins, dirs, (4,), np.float32, bp=bp)
        res = res.astype(np.float64)
        t = np.where(res[:, 0] >= np.finfo(np.float32).max, np.inf, res[:, 0] * cs.scale)
        return t, res[:, 1:4]

    def probe_occluded(
        self, cs: CompiledScene, origins: np.ndarray, dirs: np.ndarray, tmax: np.ndarray
    ) -> np.ndarray:
        """Whether each world-space ray (n, 3) is blocked within (0, tmax) world units (t
        along ``dirs`` as given), by the shadow rays' any-hit walk: (n,) bool."""
        return self._probe(cs, "probe_occluded", origins, dirs, (), np.int32, tmax=tmax) != 0

    def probe_layout(self) -> np.ndarray:
        """sizeof/offsetof of the kernel structs as this device's compiler lays them out."""
        import pyopencl as cl

        from ..scene.compile import KernelFeatures

        bp = self.program(KernelFeatures())
        k = self._kernel(bp, "layout_probe")
        out = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, size=4 * len(L.PROBE))
        k.set_args(out)
        self.launch(k, (1,), None)
        res = np.empty(len(L.PROBE), dtype=np.uint32)
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        self.collect_launches()
        return res

    def _maybe_fault(self) -> None:
        if self.fault_after is not None:
            if self.fault_after <= 0:
                from ..errors import DeviceError

                raise DeviceError(f"injected fault on {self.info.name}")
            self.fault_after -= 1
