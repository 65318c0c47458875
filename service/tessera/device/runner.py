"""One OpenCL device: its context and queue, its program cache, the scene buffers uploaded
to it (once per scene, shared by every tile) and the launch of one tile.

A ``DeviceRunner`` is driven by exactly one worker thread (pyopencl kernel objects are not
thread-safe), so kernels are fetched once per program and reused.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..scene.compile import CompiledScene
from . import layout as L
from .program import BuiltProgram, ProgramCache, configure_environment

LOCAL = 8  # work-group edge: global sizes are padded to multiples of it
SCENE_SLOTS = 4  # scenes whose buffers stay resident per device


@dataclass
class DeviceInfo:
    index: int
    name: str
    platform: str
    type: str
    compute_units: int
    fp64: bool


@dataclass
class DeviceCounters:
    tiles: int = 0
    rays: int = 0
    busy_seconds: float = 0.0
    failures: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)


def _device_type(dev) -> str:
    import pyopencl as cl

    t = dev.type
    if t & cl.device_type.GPU:
        return "gpu"
    if t & cl.device_type.CPU:
        return "cpu"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "other"


def list_devices() -> list[tuple[DeviceInfo, object]]:
    """Every OpenCL device of every platform, with a global index."""
    configure_environment()
    import pyopencl as cl

    out = []
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        return []
    for p in platforms:
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        for d in devs:
            info = DeviceInfo(
                index=len(out),
                name=d.name.strip(),
                platform=p.name.strip(),
                type=_device_type(d),
                compute_units=d.max_compute_units,
                fp64="cl_khr_fp64" in d.extensions,
            )
            out.append((info, d))
    return out


def select_devices(spec: str | None) -> list[tuple[DeviceInfo, object]]:
    """Choose devices by spec: "all", "cpu", "gpu", or a comma list of global indices or
    name fragments (case-insensitive). Default: the PoCL CPU device(s)."""
    devices = list_devices()
    spec = (spec or "cpu").strip().lower()
    if spec == "all":
        chosen = devices
    elif spec in ("cpu", "gpu"):
        chosen = [d for d in devices if d[0].type == spec]
    else:
        chosen = []
        for part in (s.strip() for s in spec.split(",")):
            if not part:
                continue
            if part.isdigit():
                chosen += [d for d in devices if d[0].index == int(part)]
            else:
                chosen += [d for d in devices if part in d[0].name.lower() or part in d[0].platform.lower()]
        seen: set[int] = set()
        chosen = [d for d in chosen if not (d[0].index in seen or seen.add(d[0].index))]
    if not chosen:
        from ..errors import NoDeviceError

        names = ", ".join(f"{i.index}: {i.name} ({i.platform})" for i, _ in devices) or "none"
        raise NoDeviceError(f"no OpenCL device matches {spec!r}; available: {names}")
    return chosen


class _SceneBuffers:
    def __init__(self, ctx, cs: CompiledScene) -> None:
        import pyopencl as cl

        mf = cl.mem_flags
        ro = mf.READ_ONLY | mf.COPY_HOST_PTR

        def buf(a: np.ndarray):
            return cl.Buffer(ctx, ro, hostbuf=np.ascontiguousarray(a))

        self.params = buf(cs.params)
        self.objects = buf(cs.objects)
        self.materials = buf(cs.materials)
        self.lights = buf(cs.lights)
        self.nodes = buf(cs.nodes)
        self.order = buf(cs.order)
        self.texels = buf(cs.texels)
        self.texinfo = buf(cs.texture_info)

    def args(self) -> tuple:
        return (self.params, self.objects, self.materials, self.lights, self.nodes, self.order,
                self.texels, self.texinfo)  # fmt: skip


class DeviceRunner:
    """Runs tiles on one device."""

    def __init__(self, info: DeviceInfo, device) -> None:
        import pyopencl as cl

        self.info = info
        self.device = device
        self.context = cl.Context([device])
        self.queue = cl.CommandQueue(self.context, device)
        self.programs = ProgramCache(self.context, device)
        self.counters = DeviceCounters()
        self.healthy = True
        self.error: str | None = None
        self._scenes: OrderedDict[str, _SceneBuffers] = OrderedDict()
        self._scene_lock = threading.Lock()
        self._local = threading.local()  # kernels and output buffers, per calling thread
        self._warm: set[tuple] = set()
        self._warm_lock = threading.Lock()
        self.fault_after: int | None = None  # tests: fail after this many tiles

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
        sb = self._scenes.get(cs.key)
        if sb is None:
            sb = _SceneBuffers(self.context, cs)
            self._scenes[cs.key] = sb
            while len(self._scenes) > SCENE_SLOTS:
                self._scenes.popitem(last=False)
        else:
            self._scenes.move_to_end(cs.key)
        return sb

    def _output(self, n: int):
        import pyopencl as cl

        loc = self._local
        if getattr(loc, "out", None) is None or loc.out_size < n:
            loc.out = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, size=max(n, 1) * 16)
            loc.out_size = n
        return loc.out

    def _bind_scene(self, k, sb: _SceneBuffers, n: int) -> None:
        """Set the scene's buffer arguments of kernel ``k`` unless they are already set."""
        bound = getattr(self._local, "bound", None)
        if bound is None:
            bound = self._local.bound = {}
        if bound.get(id(k)) is not sb:
            for i, b in enumerate(sb.args()[:n]):
                k.set_arg(i, b)
            bound[id(k)] = sb

    @staticmethod
    def padded(n: int) -> int:
        return (n + LOCAL - 1) // LOCAL * LOCAL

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
    def render_tile(self, cs: CompiledScene, x: int, y: int, w: int, h: int, tile_size: int,
                    samples: int, bp: BuiltProgram | None = None, fault: bool = True
                    ) -> tuple[np.ndarray, int]:
        """Render the w x h tile at (x, y); the launch is padded to ``tile_size`` so every
        tile of a render uses the same work-group function. Returns (pixels, rays)."""
        import pyopencl as cl

        if fault:
            self._maybe_fault()
        bp = bp or self.program(cs.features)
        sb = self._scene(cs)
        k = self._kernel(bp, "render_tile")
        size = max(tile_size, w, h)
        # Each work-item traces a packet of W pixels of one row; the launch is padded to the
        # tile size so every tile runs the same work-group function.
        gx = (size + self.programs.packet - 1) // self.programs.packet
        gy = self.padded(size)
        out = self._output(max(w * h, 1))
        self._bind_scene(k, sb, 8)
        k.set_arg(8, np.int32(x))
        k.set_arg(9, np.int32(y))
        k.set_arg(10, np.int32(w))
        k.set_arg(11, np.int32(h))
        k.set_arg(12, np.int32(samples))
        k.set_arg(13, out)
        cl.enqueue_nd_range_kernel(self.queue, k, (gx, gy), (gx, LOCAL))
        res = np.empty((max(w * h, 1), 4), dtype=np.float32)
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        res = res[: w * h]
        rays = int(res[:, 3].sum(dtype=np.float64))
        return res[:, :3].reshape(h, w, 3), rays

    def render_pixels(self, cs: CompiledScene, ids: np.ndarray, samples: int,
                      bp: BuiltProgram | None = None) -> tuple[np.ndarray, int]:
        """Render a list of pixel ids (y * width + x) with ``samples`` per pixel."""
        import pyopencl as cl

        self._maybe_fault()
        bp = bp or self.program(cs.features)
        sb = self._scene(cs)
        k = self._kernel(bp, "render_pixels")
        n = len(ids)
        ids_buf = cl.Buffer(self.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                            hostbuf=np.ascontiguousarray(ids, dtype=np.uint32))
        out = self._output(n)
        k.set_args(*sb.args(), ids_buf, np.int32(n), np.int32(samples), out)
        packets = (n + self.programs.packet - 1) // self.programs.packet
        cl.enqueue_nd_range_kernel(self.queue, k, (self.padded(max(packets, 1)),), (LOCAL,))
        res = np.empty((max(n, 1), 4), dtype=np.float32)
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        res = res[:n]
        return res[:, :3], int(res[:, 3].astype(np.int64).sum())

    def probe_rays(self, cs: CompiledScene, origins: np.ndarray, dirs: np.ndarray,
                   bp: BuiltProgram | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Closest hit of world-space rays (n, 3) against the compiled scene: (t, normal) in
        world units (t = inf on a miss). The rays are mapped into the kernel's normalized
        camera-relative space in float64 first, exactly as the scene was."""
        import pyopencl as cl

        bp = bp or self.program(cs.features)
        sb = self._scene(cs)
        k = self._kernel(bp, "probe_rays")
        o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
        d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
        o, d = np.broadcast_arrays(o, d)
        n = len(o)
        o4 = np.zeros((n, 4), dtype=np.float32)
        d4 = np.zeros((n, 4), dtype=np.float32)
        o4[:, :3] = (o - cs.eye) / cs.scale
        d4[:, :3] = d
        mf = cl.mem_flags
        ob = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o4)
        db = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d4)
        out = cl.Buffer(self.context, mf.WRITE_ONLY, size=max(n, 1) * 16)
        k.set_args(*sb.args(), ob, db, np.int32(n), out)
        packets = (n + self.programs.packet - 1) // self.programs.packet
        cl.enqueue_nd_range_kernel(self.queue, k, (self.padded(max(packets, 1)),), (LOCAL,))
        res = np.empty((max(n, 1), 4), dtype=np.float32)
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        res = res[:n].astype(np.float64)
        t = np.where(res[:, 0] >= np.finfo(np.float32).max, np.inf, res[:, 0] * cs.scale)
        return t, res[:, 1:4]

    def probe_layout(self) -> np.ndarray:
        """sizeof/offsetof of the kernel structs as this device's compiler lays them out."""
        import pyopencl as cl

        from ..scene.compile import KernelFeatures

        bp = self.program(KernelFeatures())
        k = self._kernel(bp, "layout_probe")
        out = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, size=4 * len(L.PROBE))
        k.set_args(out)
        cl.enqueue_nd_range_kernel(self.queue, k, (1,), None)
        res = np.empty(len(L.PROBE), dtype=np.uint32)
        cl.enqueue_copy(self.queue, res, out, is_blocking=True)
        return res

    def _maybe_fault(self) -> None:
        if self.fault_after is not None:
            if self.fault_after <= 0:
                from ..errors import DeviceError

                raise DeviceError(f"injected fault on {self.info.name}")
            self.fault_after -= 1
