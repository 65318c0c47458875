"""Kernel program assembly, specialisation flags and the build cache.

One OpenCL source is assembled from the small ``.cl`` files of ``kernels/`` in a declared
order, each preceded by a ``#line`` marker so build errors name the real file and line.
Files are read with ``importlib.resources`` so an installed wheel finds them.  A variant
is specialised by ``-D TESSERA_*`` flags from :class:`KernelFeatures`.

Caching: built programs are kept per (source + options, device) in the process; on disk,
each variant's program binary is saved under ``<cache>/programs/<key>.bin`` (the key hashes
the full source, the options and the device/driver), and PoCL's own kernel cache
(``POCL_CACHE_DIR``, pointed under Tessera's cache folder by ``configure_environment``)
keeps the work-group functions, so a second process loads the variant instead of
compiling it (about 20 ms instead of seconds). The folder is kept within
``kernel_cache_max_bytes`` and free of temporary files (``device/kernel_cache.py``).
"""

from __future__ import annotations

import functools
import hashlib
import os
import threading
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .. import abi, lights, materials, shapes
from ..scene.compile import KernelFeatures

# The declared order of the sources: types, the generated shape, light and material constants,
# helpers, shapes (the registry's .cl files, tessera/shapes/), dispatch, shading (the material
# models' .cl files, tessera/materials/), camera, entry.
GENERATED = "<generated from tessera/shapes, tessera/lights, tessera/materials and tessera/abi>"
SOURCES = [
    "common/_types.cl",
    GENERATED,
    "common/_funcs.cl",
    *shapes.kernel_sources(),
    "shading/texture.cl",
    "shapes/dispatch.cl",
    "shading/lights.cl",
    "shading/material.cl",
    *materials.kernel_sources(),
    "camera/camera.cl",
    "entry/passes.cl",
    "entry/render.cl",
]
# Where dispatch.cl and texture.cl take each shape's code (shapes.cl_cases).
CASE_MARKERS = {
    "/* @shape-cases intersect */\n": "intersect",
    "/* @shape-cases occluded */\n": "occluded",
    "/* @shape-normals */\n": "normals",
    "/* @shape-uv */\n": "uv",
}
MATERIAL_MARKER = "/* @material-cases */\n"  # where render.cl takes each model's shading


def _generated() -> str:
    """The shape, light and material codes, the check that every such flag is defined and
    the Object flag bits (abi/flags.py)."""
    return (
        f"#if !({shapes.cl_flags_check()} && {lights.cl_flags_check()} && {materials.cl_flags_check()})\n"
        '#error "a TESSERA_HAS_<shape, light or material> flag is missing: the host must define every flag to 0 or 1"\n'
        "#endif\n"
        + shapes.cl_codes()
        + lights.cl_codes()
        + materials.cl_codes()
        + abi.cl_object_flags()
    )


def _read(root, rel: str) -> str:
    if rel == GENERATED:
        return _generated()
    text = root.joinpath(rel).read_text(encoding="utf-8")
    out = []
    for k, line in enumerate(text.splitlines(keepends=True), start=1):
        which = CASE_MARKERS.get(line)
        if line == MATERIAL_MARKER:  # the models' shading calls, then the file's lines again
            out.append(materials.cl_cases() + f'#line {k + 1} "{rel}"\n')
        elif which is None:
            out.append(line)
        else:  # the shapes' code, then the file's own line numbers again
            out.append(shapes.cl_cases(which) + f'#line {k + 1} "{rel}"\n')
    return "".join(out)


def _settings():
    """The kernel settings (``cl_options``, ``packet``, ``kernel_cache_dir``), read from the
    environment each time: a render worker or a Ray node reads its own (the defaults without
    pydantic-settings where none is set: ``tessera/engine_settings.py``)."""
    from ..engine_settings import engine_settings

    return engine_settings()


UNKNOWN_CPU_HINT = (
    "this OpenCL compiler does not know this CPU (its LLVM is older than the processor); "
    "install a newer PoCL (Debian/Ubuntu: apt install pocl-opencl-icd) or choose another "
    "device with --devices / TESSERA_DEVICES"
)


def build_hint(log_text: str) -> str:
    """What to do about a failed build, where the log says something a user can act on."""
    if "unknown target CPU" in log_text:
        return UNKNOWN_CPU_HINT
    return ""


def cache_dir() -> Path:
    """Built programs and PoCL's kernel cache: ``TESSERA_CACHE_DIR``, else the user's cache."""
    base = _settings().kernel_cache_dir
    if base is not None:
        return Path(base)
    return Path(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")) / "tessera"


def configure_environment() -> None:
    """Set PoCL/pyopencl cache variables before the first OpenCL call (idempotent).

    pyopencl's own binary cache makes PoCL build twice; PoCL's kernel cache is the disk
    cache we rely on."""
    os.environ.setdefault("PYOPENCL_NO_CACHE", "1")
    os.environ.setdefault("POCL_CACHE_DIR", str(cache_dir() / "pocl"))
    os.environ.setdefault("PYOPENCL_COMPILER_OUTPUT", "0")


_source_lock = threading.Lock()
_source_text: str | None = None


def kernel_source() -> str:
    """The assembled kernel source (without the flags)."""
    global _source_text
    with _source_lock:
        if _source_text is None:
            root = resources.files("tessera.kernels")
            parts = []
            for rel in SOURCES:
                text = _read(root, rel)
                parts.append(f'#line 1 "{rel}"\n{text}\n')
            _source_text = "".join(parts)
        return _source_text


RAY_LANES_CPU = 4  # the CPU's switch to per-ray traversal (docs/bench/traversal.md)


def build_options(features: KernelFeatures, packet: int = 8, gpu: bool = False) -> list[str]:
    defines = features.defines()
    # Traversal mode (kernels/shapes/mesh.cl): a walk whose packet has at most this many
    # active lanes goes ray by ray; -1 picks by device (a GPU always per ray).
    lanes = defines.pop("TESSERA_RAY_LANES")
    if lanes < 0:
        lanes = packet if gpu else RAY_LANES_CPU
    defines["TESSERA_RAY_LANES"] = lanes
    flags = [f"-D{k}={v}" for k, v in sorted(defines.items())]
    return [*flags, f"-DTESSERA_PACKET={packet}", *_settings().cl_options.split()]


def packet_width(device) -> int:
    """Rays per work-item: the device's preferred float vector width (16 on AVX-512 CPUs),
    at least 8."""
    try:
        w = int(device.preferred_vector_width_float)
    except Exception:  # noqa: BLE001 - any driver quirk: fall back to 8
        w = 8
    forced = _settings().packet
    if forced:
        return forced
    return 16 if w >= 16 else 8


def _is_gpu(device) -> bool:
    import pyopencl as cl

    try:
        return bool(device.type & cl.device_type.GPU)
    except Exception:  # noqa: BLE001 - a stand-in device without a type: a CPU
        return False


_source_digest: bytes | None = None


def _source_hash() -> bytes:
    """sha256 of the assembled source, computed once per process."""
    global _source_digest
    if _source_digest is None:
        _source_digest = hashlib.sha256(kernel_source().encode()).digest()
    return _source_digest


@functools.lru_cache(maxsize=1024)
def variant_key(
    features: KernelFeatures, device_id: str, packet: int = 8, gpu: bool = False
) -> str:
    """Cache key of a variant: the full source, the options and the device."""
    h = hashlib.sha256(_source_hash())
    h.update(" ".join(build_options(features, packet, gpu)).encode())
    h.update(device_id.encode())
    return h.hexdigest()[:24]


@dataclass
class BuiltProgram:
    program: object  # pyopencl.Program
    features: KernelFeatures
    seconds: float
    cache: str  # "memory", "disk" or "miss"


def _binary_path(key: str) -> Path:
    return cache_dir() / "programs" / f"{key}.bin"


class ProgramCache:
    """Built programs of one device, per feature set. Thread-safe; one build at a time per
    key (a second caller waits for the first build instead of compiling again)."""

    def __init__(self, context, device) -> None:  # pyopencl types
        from .kernel_cache import maybe_prune

        settings = _settings()
        maybe_prune(cache_dir(), settings.kernel_cache_max_bytes)
        self.context = context
        self.device = device
        self.device_id = f"{device.platform.name}|{device.name}|{device.driver_version}"
        self.packet = packet_width(device)
        self.gpu = _is_gpu(device)
        self._programs: dict[str, BuiltProgram] = {}
        self._locks: dict[str, threading.Lock] = {}
        self._lock = threading.Lock()
        self.hits = 0  # found in this process
        self.disk_hits = 0  # loaded from the saved binary
        self.misses = 0  # compiled from source

    def _load_binary(self, key: str, features: KernelFeatures):
        """The program from this device's saved binary, or (None, "miss")."""
        import pyopencl as cl

        path = _binary_path(key)
        try:
            binary = path.read_bytes()
        except OSError:
            return None, "miss"
        try:
            prg = cl.Program(self.context, [self.device], [binary])
            prg.build(options=build_options(features, self.packet, self.gpu), devices=[self.device])
            from .kernel_cache import touch

            touch(path)  # used now: the last to go when the cache is over its size
            return prg, "disk"
        except cl.Error:  # stale or corrupt: rebuild from source and overwrite it
            return None, "miss"

    def _save_binary(self, key: str, prg) -> None:
        import pyopencl as cl

        try:
            (binary,) = prg.get_info(cl.program_info.BINARIES)
            path = _binary_path(key)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(bytes(binary))
            os.replace(tmp, path)  # atomic: concurrent processes never read half a file
        except (OSError, cl.Error):
            pass  # the disk cache is an optimisation only

    def ready(self, features: KernelFeatures) -> bool:
        """True when ``get`` would not compile: built in this process or saved on disk."""
        key = variant_key(features, self.device_id, self.packet, self.gpu)
        with self._lock:
            if key in self._programs:
                return True
        return _binary_path(key).exists()

    def get(self, features: KernelFeatures) -> BuiltProgram:
        import pyopencl as cl

        key = variant_key(features, self.device_id, self.packet, self.gpu)
        with self._lock:
            if key in self._programs:
                self.hits += 1
                bp = self._programs[key]
                return BuiltProgram(bp.program, features, 0.0, "memory")
            lock = self._locks.setdefault(key, threading.Lock())
        with lock:
            with self._lock:
                if key in self._programs:
                    self.hits += 1
                    return BuiltProgram(self._programs[key].program, features, 0.0, "memory")
            t0 = time.perf_counter()
            prg, cache = self._load_binary(key, features)
            if prg is None:
                prg = cl.Program(self.context, kernel_source())
                try:
                    prg.build(
                        options=build_options(features, self.packet, self.gpu),
                        devices=[self.device],
                    )
                except cl.RuntimeError as e:
                    from ..errors import DeviceError

                    hint = build_hint(str(e))
                    raise DeviceError(
                        f"kernel build failed on {self.device.name}: {e}"
                        + (f"\n({hint})" if hint else "")
                    ) from e
                self._save_binary(key, prg)
                cache = "miss"
            seconds = time.perf_counter() - t0
            built = BuiltProgram(prg, features, seconds, cache)
            with self._lock:
                self._programs[key] = built
                if cache == "disk":
                    self.disk_hits += 1
                else:
                    self.misses += 1
            return built
