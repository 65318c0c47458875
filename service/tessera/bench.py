"""``tessera bench``: run time against error, on a shipped scene set, with POV-Ray as a peer.

For every bench scene and every *sweep point* (a setting that trades time for error:
samples 1/4/9/16, adaptive thresholds, max depth, the ray-weight cutoff "auto" vs 0,
float vs double kernels, tile size, specialisation on/off, BVH on/off) the bench
records

* **time**: the wall time of ``Engine.render`` (host compile + upload + kernel +
  assembly, the program already built) and the kernel time (all tiles), each as the
  median, min and max of ``--repeat`` runs after one warm-up run; Mrays/s (primary,
  shadow and secondary rays over kernel time); the compile time of the warm-up run
  and its cache state (``miss``/``disk``/``memory``);
* **error** against the float64 reference renderer (:mod:`tessera.reference`):

  - *exact*: the reference with the same sample pattern, depth and size (for
    adaptive points the reference at ``max_samples``, the limit of a zero
    threshold): how far the kernel is from what it should compute;
  - *truth*: the reference at a high sample count (``truth_samples``) and the
    scene's own depth: what the setting costs in image quality;

  each as RMSE, PSNR, max abs error, the fraction of pixels off by more than 1/255
  in any channel (all on the 8-bit-equivalent output values: clamped to [0, 1] and
  encoded by the scene's ``image.encoding``, not quantised) and the mean FLIP
  (``flip_evaluator.evaluate(reference, test, "LDR")`` on sRGB-encoded,
  8-bit-quantised floats).

A *speed* section renders the POV-Ray peer scene (``shared/peers/bench_scene.json``,
the shipped ``bench`` example) at 1280x720 (640x360 with ``--quick``): kernel time,
Mrays/s, the specialised over the all-features variant, the BVH over brute force
(on the 400-object ``many`` scene), ``many`` against ``bench`` (BVH), the compile time
of a new variant cold (a subprocess with a fresh ``TESSERA_CACHE_DIR``), cached on
disk (a second subprocess) and in memory, and ``tessera render`` as a whole process
against ``povray`` as a whole process.

When ``povray`` is on the PATH each bench scene is also exported with
:mod:`tessera.formats.pov` and rendered by POV-Ray (one ray per pixel centre,
``-A``), with its trace time parsed from the statistics on stderr; the report gives
the time ratio and the image difference (against the reference and against
Tessera's base render).

Output (under ``--out``): ``bench.json``, ``bench.md`` (the tables),
``time_vs_error.png`` (wall time against truth FLIP and RMSE, Pareto front
marked, one panel per scene), ``heatmaps/SCENE.png`` (base render, truth, FLIP and
abs-error maps) and ``refcache/`` (reference images keyed by a hash of the scene,
the size, the samples and the reference renderer's own source, reused by the next
run).  Timings on a shared machine are noisy: the tables give medians with min/max.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .scene import Scene, parse_scene
from .scene.compile import RenderOptions

__all__ = [
    "BenchConfig",
    "Point",
    "SCENES",
    "SceneSpec",
    "encode_output",
    "error_metrics",
    "pareto_front",
    "parse_trace_time",
    "run_bench",
    "sweep_points",
]

# --------------------------------------------------------------------------- settings

SAMPLES = (1, 4, 9, 16)
QUICK_SAMPLES = (1, 4)
ADAPTIVE_THRESHOLDS = (0.1, 0.03, 0.01)
ADAPTIVE_MAX_SAMPLES = 16
TILE_SIZES = (16, 32, 64, 128, 256)
DEFAULT_TILE = 64
GROUPS = ("base", "samples", "adaptive", "depth", "cutoff", "precision", "tile", "specialize", "bvh")
"""Sweep groups, in table order; ``base`` is the scene's own settings."""

PEER_SCENE = Path(__file__).resolve().parents[2].parent / "shared" / "peers" / "bench_scene.json"
"""The shared POV-Ray peer scene when this is a source checkout beside ``shared/``."""

TARGETS = {
    "render_seconds": 0.1,
    "pov_speedup": 3.0,
    "mrays_per_second": 50.0,
    "many_over_bench": 3.0,
    "cold_compile_seconds": 1.0,
    "cached_compile_seconds": 0.05,
}
"""The speed goals for the peer scene at 1280x720 (reported, never asserted)."""


@dataclass(frozen=True)
class SceneSpec:
    """One bench scene: an example name, the sweep groups run on it (full and quick)."""

    name: str
    groups: tuple[str, ...]
    quick_groups: tuple[str, ...] = ()
    size_scale: float = 1.0  # sweep size relative to the configured size (heavy scenes)
    truth_samples: int | None = None  # None: the configuration's


SCENES: tuple[SceneSpec, ...] = (
    SceneSpec("showcase", GROUPS, ("base", "samples", "specialize")),
    SceneSpec("bench", GROUPS, ("base", "cutoff")),
    SceneSpec("many", ("base", "samples", "tile", "specialize", "bvh"), (), 0.5, 16),
    SceneSpec("glass_tir", ("base", "samples", "depth", "cutoff", "precision"), (), 0.5, 16),
    SceneSpec("far", ("base", "samples", "precision"), ("base",)),
    SceneSpec("tiny", ("base", "samples", "precision"), ()),
    SceneSpec("huge", ("base", "samples", "precision"), ()),
    SceneSpec("thin", ("base", "samples", "adaptive", "precision", "cutoff")),
)
"""The shipped scene set (examples of :mod:`tessera.examples`)."""


@dataclass(frozen=True)
class BenchConfig:
    """What to run; :meth:`quick` and :meth:`full` give the two presets."""

    out: Path
    quick: bool = False
    scenes: tuple[str, ...] | None = None  # None: every scene of SCENES
    repeat: int = 5
    width: int = 256
    height: int = 144
    truth_samples: int = 64
    speed_width: int = 1280
    speed_height: int = 720
    povray: bool = True  # when installed
    process: bool = True  # whole-process comparison (tessera render vs povray)
    compile_subprocess: bool = True  # cold/disk compile in fresh processes
    plots: bool = True
    jobs: int = 0  # reference worker processes (0: cpu count)
    speed_repeat: int = 5  # timed runs per speed-section render
    peer_repeat: int = 3  # POV-Ray runs per scene, whole-process runs
    log: Callable[[str], None] | None = None

    @classmethod
    def preset(cls, out: str | Path, *, quick: bool, **overrides: Any) -> BenchConfig:
        """The quick (CI, < 1 minute) or full preset, with ``overrides``."""
        if quick:
            base = cls(Path(out), quick=True, repeat=3, width=128, height=72, truth_samples=9,
                       speed_width=320, speed_height=180, speed_repeat=2, peer_repeat=1)
        else:
            base = cls(Path(out))
        return replace(base, **{k: v for k, v in overrides.items() if v is not None})


@dataclass(frozen=True)
class Point:
    """One sweep point: render options, tile size and image overrides."""

    group: str
    label: str
    samples: int | None = None
    max_depth: int | None = None
    adaptive: tuple[float, int] | None = None  # (threshold, max_samples)
    weight_cutoff: float | str = "auto"
    double: bool = False
    tile: int = DEFAULT_TILE
    specialize: bool = True
    use_bvh: bool | None = None

    def options(self) -> RenderOptions:
        """The engine options of this point."""
        return RenderOptions(samples=self.samples, max_depth=self.max_depth,
                             weight_cutoff=self.weight_cutoff, use_bvh=self.use_bvh,
                             specialize=self.specialize, double=self.double, adaptive=True)

    def scene(self, scene: Scene) -> Scene:
        """``scene`` with this point's adaptive setting (the only one the options lack)."""
        if self.adaptive is None:
            return scene
        threshold, m = self.adaptive
        data = scene.image.model_dump()
        data["adaptive"] = {"threshold": threshold, "max_samples": m}
        return scene.model_copy(update={"image": type(scene.image).model_validate(data)})

    def exact_samples(self, scene: Scene) -> int:
        """Samples of the reference this point should match exactly."""
        if self.adaptive is not None:
            return self.adaptive[1]
        return self.samples or scene.image.samples

    def depth(self, scene: Scene) -> int:
        """The recursion depth this point renders with."""
        return scene.image.max_depth if self.max_depth is None else self.max_depth


def sweep_points(scene: Scene, groups: Iterable[str], *, n_bounded: int = 0,
                 samples: Sequence[int] = SAMPLES) -> list[Point]:
    """The points of ``groups`` for ``scene`` (``base`` always first, no duplicates)."""
    pts: list[Point] = [Point("base", "base")]
    depth = scene.image.max_depth
    base_samples = scene.image.samples
    for g in groups:
        if g == "samples":
            pts += [Point(g, f"samples={s}", samples=s) for s in samples if s != base_samples]
        elif g == "adaptive":
            pts += [Point(g, f"adaptive t={t:g}", adaptive=(t, ADAPTIVE_MAX_SAMPLES))
                    for t in ADAPTIVE_THRESHOLDS]
        elif g == "depth":
            pts += [Point(g, f"max_depth={d}", max_depth=d) for d in sorted({0, 1, 2, depth // 2})
                    if d < depth]
        elif g == "cutoff":
            pts.append(Point(g, "cutoff=0", weight_cutoff=0.0))
        elif g == "precision":
            pts.append(Point(g, "double", double=True))
        elif g == "tile":
            pts += [Point(g, f"tile={t}", tile=t) for t in TILE_SIZES if t != DEFAULT_TILE]
        elif g == "specialize":
            pts.append(Point(g, "all-features", specialize=False))
        elif g == "bvh":
            from .scene.compile import BVH_MIN_OBJECTS

            on_by_default = n_bounded >= BVH_MIN_OBJECTS
            pts.append(Point(g, "bvh=off" if on_by_default else "bvh=on", use_bvh=not on_by_default))
    return pts


# --------------------------------------------------------------------------- metrics


def _srgb(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)


def encode_output(image: np.ndarray, encoding: str = "srgb") -> np.ndarray:
    """Linear radiance as the 8-bit formats store it, as float64 in [0, 1] (unquantised)."""
    x = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    return _srgb(x) if encoding == "srgb" else x


def error_metrics(test: np.ndarray, reference: np.ndarray, encoding: str = "srgb",
                  *, flip: bool = True) -> dict[str, Any]:
    """RMSE, PSNR (dB, None when identical), max abs error, mean abs error, the fraction
    of pixels off by more than 1/255 in any channel (on the encoded output values) and
    the mean FLIP (sRGB, 8-bit quantised)."""
    a = encode_output(test, encoding)
    b = encode_output(reference, encoding)
    d = np.abs(a - b)
    mse = float(np.mean(d * d))
    out: dict[str, Any] = {
        "rmse": math.sqrt(mse),
        "psnr": None if mse == 0 else 10.0 * math.log10(1.0 / mse),
        "max_abs": float(d.max()) if d.size else 0.0,
        "mean_abs": float(d.mean()) if d.size else 0.0,
        "frac_off": float(np.mean(d.max(axis=2) > 1.0 / 255.0)) if d.size else 0.0,
        "flip": None,
    }
    if flip:
        out["flip"], _ = flip_error(test, reference)
    return out


def _srgb8(image: np.ndarray) -> np.ndarray:
    return (np.round(encode_output(image, "srgb") * 255.0) / 255.0).astype(np.float32)


def flip_error(test: np.ndarray, reference: np.ndarray) -> tuple[float, np.ndarray]:
    """(mean FLIP, per-pixel FLIP map) of sRGB-encoded 8-bit-equivalent images."""
    import flip_evaluator

    ref, tst = _srgb8(reference), _srgb8(test)
    fmap, mean, _ = flip_evaluator.evaluate(ref, tst, "LDR", applyMagma=False)
    fmap = np.asarray(fmap, dtype=np.float32)
    if fmap.ndim == 3:
        fmap = fmap[..., 0]
    return float(mean), fmap


def pareto_front(points: Sequence[tuple[float, float]], rtol: float = 0.005) -> list[int]:
    """Indices of the points not dominated in (time, error), both minimised, by time; a
    slower point joins the front only if it lowers the error by more than ``rtol``
    (relative), so timing noise between equal-error settings does not zigzag the front."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front: list[int] = []
    best = math.inf
    for i in order:
        t, e = points[i]
        if not (math.isfinite(t) and math.isfinite(e)):
            continue
        if e < best * (1.0 - rtol) or not front:
            front.append(i)
            best = e
    return front


_TRACE_RE = re.compile(r"Trace Time:.*?\(\s*([0-9.]+)\s*seconds\)")
_PARSE_RE = re.compile(r"Parse Time:.*?\(\s*([0-9.]+)\s*seconds\)")


def parse_trace_time(stderr: str) -> float | None:
    """POV-Ray 3.7's trace time in seconds from its statistics output, if present."""
    m = _TRACE_RE.search(stderr)
    return float(m.group(1)) if m else None


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "min": None, "max": None}
    return {"median": float(np.median(values)), "min": float(min(values)), "max": float(max(values))}


# --------------------------------------------------------------------------- references


def _reference_version() -> str:
    """A hash of the reference renderer's source: its cached images expire with it."""
    from . import reference

    h = hashlib.sha256()
    for p in sorted(Path(reference.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _sized(scene: Scene, width: int, height: int, *, samples: int | None = None,
           max_depth: int | None = None) -> Scene:
    upd: dict[str, Any] = {"width": width, "height": height}
    if samples is not None:
        upd["samples"] = samples
    if max_depth is not None:
        upd["max_depth"] = max_depth
    return scene.model_copy(update={"image": scene.image.model_copy(update=upd)})


@dataclass(frozen=True)
class RefJob:
    """One reference image: the scene (JSON, already sized), samples, cache file."""

    scene_json: str
    samples: int
    path: str
    scene_dir: str | None = None


def _ref_key(scene: Scene, samples: int, version: str) -> str:
    h = hashlib.sha256(version.encode())
    h.update(scene.model_dump_json().encode())
    h.update(f"|samples={samples}".encode())
    return h.hexdigest()[:24]


def _render_ref_job(job: RefJob) -> tuple[str, float]:
    """Worker: render one reference image into its cache file; returns (path, seconds)."""
    from .reference import render_reference

    scene = parse_scene(job.scene_json)
    t0 = time.perf_counter()
    img = render_reference(scene, samples=job.samples, scene_dir=job.scene_dir)
    seconds = time.perf_counter() - t0
    tmp = job.path + ".tmp.npy"
    np.save(tmp, img.astype(np.float32))
    os.replace(tmp, job.path)
    return job.path, seconds


_REF_WORKER = r"""
import json, sys
from tessera.bench import RefJob, _render_ref_job
for job in json.loads(sys.stdin.read()):
    print(json.dumps(_render_ref_job(RefJob(**job))), flush=True)
"""


class ReferenceCache:
    """Reference images on disk under ``root``, keyed by scene, size, samples and the
    reference renderer's source hash."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.version = _reference_version()
        self.pending: dict[str, RefJob] = {}
        self.seconds: dict[str, float] = {}

    def path(self, scene: Scene, samples: int) -> Path:
        """Cache file of the reference of ``scene`` (already sized) at ``samples``."""
        return self.root / f"{_ref_key(scene, samples, self.version)}.npy"

    def want(self, scene: Scene, samples: int, scene_dir: str | None = None) -> Path:
        """Register a needed reference; returns its file (rendered by :meth:`render_missing`)."""
        p = self.path(scene, samples)
        if not p.exists() and str(p) not in self.pending:
            self.pending[str(p)] = RefJob(scene.model_dump_json(), samples, str(p), scene_dir)
        return p

    def render_missing(self, jobs: int = 0, log: Callable[[str], None] | None = None) -> float:
        """Render every pending reference (in worker processes); returns wall seconds."""
        todo = list(self.pending.values())
        self.pending.clear()
        if not todo:
            return 0.0
        t0 = time.perf_counter()
        n = jobs or os.cpu_count() or 1
        # Biggest first, for balance: cost ~ pixels x samples.
        todo.sort(key=lambda j: -j.samples * len(j.scene_json))
        if n <= 1 or len(todo) == 1:
            for j in todo:
                p, sec = _render_ref_job(j)
                self.seconds[p] = sec
        else:
            # Worker processes started fresh (not forked: the caller may hold OpenCL threads),
            # each given a share of the jobs balanced by cost.
            buckets: list[list[RefJob]] = [[] for _ in range(min(n, len(todo)))]
            load = [0.0] * len(buckets)
            for j in todo:
                k = load.index(min(load))
                buckets[k].append(j)
                load[k] += j.samples * len(j.scene_json)
            procs = [subprocess.Popen([sys.executable, "-c", _REF_WORKER], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                     for _ in buckets]
            for proc, b in zip(procs, buckets, strict=True):
                assert proc.stdin is not None
                proc.stdin.write(json.dumps([asdict(j) for j in b]))
                proc.stdin.close()
            for proc in procs:
                assert proc.stdout is not None and proc.stderr is not None
                text = proc.stdout.read()
                err = proc.stderr.read()
                if proc.wait() != 0:
                    raise RuntimeError(f"reference worker failed: {err[-800:]}")
                for line in text.splitlines():
                    p, sec = json.loads(line)
                    self.seconds[p] = sec
        wall = time.perf_counter() - t0
        if log:
            log(f"  {len(todo)} reference image(s) rendered in {wall:.1f} s")
        return wall

    @staticmethod
    def load(path: Path) -> np.ndarray:
        """A cached reference image (float32 linear radiance)."""
        return np.load(path)


# --------------------------------------------------------------------------- kernels


def _merge_timings(recs: list[dict[str, Any]]) -> dict[str, Any]:
    """One record from several single-run records of the same configuration (the first
    record's compile and feature facts; timings pooled over all)."""
    if len(recs) == 1:
        return recs[0]
    out = dict(recs[0])
    walls = [r["wall"]["median"] for r in recs]  # each record holds one timed run
    kern = [r["kernel"]["median"] for r in recs]
    out["wall"] = _stats(walls)
    out["kernel"] = _stats(kern)
    k_med = float(np.median(kern))
    out["mrays_per_second"] = (out["rays"] / k_med / 1e6) if k_med > 0 else None
    return out


def _time_render(engine, scene: Scene, point: Point, repeat: int) -> tuple[dict[str, Any], np.ndarray]:
    """Warm-up render (compile time and cache state), then ``repeat`` timed renders."""
    sc = point.scene(scene)
    opts = point.options()
    t0 = time.perf_counter()
    first = engine.render(sc, tile_size=point.tile, options=opts)
    first_wall = time.perf_counter() - t0
    walls, kernels, rays = [], [], []
    img = first.image
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        r = engine.render(sc, tile_size=point.tile, options=opts)
        walls.append(time.perf_counter() - t0)
        kernels.append(r.stats.render_seconds)
        rays.append(r.stats.rays)
        img = r.image
    k_med = float(np.median(kernels))
    rec = {
        "wall": _stats(walls),
        "kernel": _stats(kernels),
        "rays": int(np.median(rays)),
        "mrays_per_second": (float(np.median(rays)) / k_med / 1e6) if k_med > 0 else None,
        "compile_seconds": first.stats.compile_seconds,
        "compile_cache": first.stats.compile_cache,
        "first_wall": first_wall,
        "features": first.stats.features,
        "refined_pixels": first.stats.refined_pixels,
        "nonfinite_pixels": int(np.count_nonzero(~np.isfinite(img).all(axis=2))),
    }
    return rec, img


# --------------------------------------------------------------------------- POV-Ray


def povray_executable() -> str | None:
    """``povray`` on the PATH, or None."""
    return shutil.which("povray")


def _read_png(path: Path) -> np.ndarray:
    from .imageio import read_image

    img = np.asarray(read_image(str(path)), dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return img[..., :3]


def run_povray(scene: Scene, width: int, height: int, workdir: Path, name: str,
               repeat: int = 1, threads: int = 2) -> dict[str, Any]:
    """Export ``scene`` and render it with POV-Ray ``repeat`` times (-A, File_Gamma 1).

    Returns trace times (s), process wall times (s), the image (linear, 8-bit) and
    the export's approximations.
    """
    from .formats.pov import povray_command, write_pov

    workdir.mkdir(parents=True, exist_ok=True)
    pov = workdir / f"{name}.pov"
    png = workdir / f"{name}.png"
    exp = write_pov(scene, pov, width=width, height=height, source=name)
    traces, walls = [], []
    err = ""
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        res = subprocess.run(povray_command(pov.name, png.name, width, height, threads),
                             cwd=workdir, capture_output=True, text=True, timeout=600)
        walls.append(time.perf_counter() - t0)
        err = res.stderr
        if res.returncode != 0:
            raise RuntimeError(f"povray failed on {pov}: {err[-800:]}")
        t = parse_trace_time(err)
        if t is not None:
            traces.append(t)
    return {
        "trace": _stats(traces),
        "process_wall": _stats(walls),
        "image": _read_png(png),
        "approximations": exp.approximations,
        "pov": str(pov),
    }


# --------------------------------------------------------------------------- subprocesses

_COMPILE_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from tessera.engine import Engine
from tessera.scene import load_scene
from tessera.scene.compile import RenderOptions
engine = Engine(stand_in=False)
t1 = time.perf_counter()
scene = load_scene(sys.argv[1])
opts = RenderOptions(**json.loads(sys.argv[2]))
r = engine.render(scene, options=opts)
r2 = engine.render(scene, options=opts)
print(json.dumps({"startup": t1 - t0, "compile_seconds": r.stats.compile_seconds,
                  "compile_cache": r.stats.compile_cache,
                  "memory_seconds": r2.stats.compile_seconds,
                  "memory_cache": r2.stats.compile_cache}))
"""


def compile_times(scene: Scene, options: dict[str, Any], workdir: Path) -> dict[str, Any]:
    """Compile time of ``scene``'s variant in a fresh process with an empty cache (cold),
    in a second fresh process on that cache (disk) and again in that process (memory)."""
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / "compile_scene.json"
    small = _sized(scene, 16, 16)
    path.write_text(small.model_dump_json(), encoding="utf-8")
    cache = Path(tempfile.mkdtemp(prefix="tessera-cold-cache-", dir=workdir))
    env = {k: v for k, v in os.environ.items() if k not in ("POCL_CACHE_DIR", "PYOPENCL_CACHE_DIR")}
    env["TESSERA_CACHE_DIR"] = str(cache)
    out: dict[str, Any] = {}
    try:
        for label in ("cold", "disk"):
            res = subprocess.run([sys.executable, "-c", _COMPILE_CHILD, str(path), json.dumps(options)],
                                 env=env, capture_output=True, text=True, timeout=600)
            if res.returncode != 0:
                raise RuntimeError(f"compile subprocess failed: {res.stderr[-800:]}")
            out[label] = json.loads(res.stdout.strip().splitlines()[-1])
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return out


def process_times(scene_path: Path, workdir: Path, repeat: int, pov: str | None) -> dict[str, Any]:
    """``tessera render SCENE -o out.png`` vs ``povray`` on the exported scene, each as a
    whole process (wall), after one unmeasured run of each when ``repeat`` > 1 (the bench
    has already built the variant, so Tessera's disk cache is warm either way)."""
    from .formats.pov import povray_command, write_pov
    from .scene import load_scene

    workdir.mkdir(parents=True, exist_ok=True)
    scene = load_scene(scene_path)
    out_png = workdir / "tessera_process.png"
    cmd = [sys.executable, "-m", "tessera", "render", str(scene_path), "-o", str(out_png), "-q"]
    rec: dict[str, Any] = {"scene": str(scene_path), "tessera_command": " ".join(
        ["tessera", "render", str(scene_path), "-o", str(out_png)])}
    walls = []
    warm = 1 if repeat > 1 else 0  # one unmeasured run first, unless a single run is asked
    for i in range(repeat + warm):
        t0 = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        dt = time.perf_counter() - t0
        if res.returncode != 0:
            raise RuntimeError(f"tessera render failed: {res.stderr[-800:]}")
        if i >= warm:
            walls.append(dt)
    rec["tessera_wall"] = _stats(walls)
    if pov:
        w, h = scene.image.width, scene.image.height
        exp_path = workdir / "process_scene.pov"
        write_pov(scene, exp_path)
        pwalls = []
        for i in range(repeat + warm):
            t0 = time.perf_counter()
            res = subprocess.run(povray_command(exp_path.name, "povray_process.png", w, h),
                                 cwd=workdir, capture_output=True, text=True, timeout=600)
            dt = time.perf_counter() - t0
            if res.returncode != 0:
                raise RuntimeError(f"povray failed: {res.stderr[-800:]}")
            if i >= warm:
                pwalls.append(dt)
        rec["povray_wall"] = _stats(pwalls)
        rec["povray_command"] = " ".join(povray_command(exp_path.name, "out.png", w, h))
    return rec


# --------------------------------------------------------------------------- the run


def _machine() -> dict[str, Any]:
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
    }
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["processor"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        info["loadavg"] = os.getloadavg()
    except OSError:
        pass
    return info


def _scene_of(name: str) -> tuple[Scene, str | None]:
    from .examples import example_path, load_example

    return load_example(name), str(example_path(name).parent)


def _n_bounded(scene: Scene) -> int:
    from .scene.flat import KIND, flatten

    return int(np.count_nonzero(flatten(scene).kind != KIND["plane"]))


def run_bench(cfg: BenchConfig) -> dict[str, Any]:
    """Run the bench; write ``bench.json``, ``bench.md``, the plot and the heat maps under
    ``cfg.out``; return the report (the JSON's content)."""
    log = cfg.log or (lambda s: None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    specs = [s for s in SCENES if cfg.scenes is None or s.name in cfg.scenes]
    if cfg.scenes is not None:
        unknown = set(cfg.scenes) - {s.name for s in SCENES}
        if unknown:
            raise ValueError(f"unknown bench scene(s) {sorted(unknown)}: choose from "
                             f"{', '.join(s.name for s in SCENES)}")
    if cfg.quick and cfg.scenes is None:
        specs = [s for s in specs if s.quick_groups]
    pov = povray_executable() if cfg.povray else None
    refs = ReferenceCache(out / "refcache")

    # 1. Plan every scene's points and the references they need.
    plans = []
    for spec in specs:
        scene, scene_dir = _scene_of(spec.name)
        w = max(8, int(round(cfg.width * spec.size_scale)))
        h = max(8, int(round(cfg.height * spec.size_scale)))
        sized = _sized(scene, w, h)
        groups = spec.quick_groups if cfg.quick else spec.groups
        if cfg.quick and not groups:
            groups = ("base",)
        points = sweep_points(sized, groups, n_bounded=_n_bounded(scene),
                              samples=QUICK_SAMPLES if cfg.quick else SAMPLES)
        truth_n = spec.truth_samples or cfg.truth_samples
        if cfg.quick:
            truth_n = min(truth_n, cfg.truth_samples)
        truth_scene = _sized(scene, w, h, samples=truth_n)
        truth_path = refs.want(truth_scene, truth_n, scene_dir)
        exact_paths = []
        for p in points:
            ref_scene = _sized(scene, w, h, samples=p.exact_samples(sized), max_depth=p.depth(sized))
            exact_paths.append(refs.want(ref_scene, p.exact_samples(sized), scene_dir))
        plans.append((spec, sized, scene_dir, points, truth_path, truth_n, exact_paths))
    log(f"bench: {len(plans)} scene(s), {sum(len(p[3]) for p in plans)} point(s); "
        f"{len(refs.pending)} reference image(s) to render")
    ref_wall = refs.render_missing(cfg.jobs, log)

    # 2. Kernels, scene by scene.
    from .engine import Engine

    engine = Engine(tile_size=DEFAULT_TILE, stand_in=False)  # no background builds while timing
    report: dict[str, Any] = {
        "version": 1,
        "command": "tessera bench" + (" --quick" if cfg.quick else ""),
        "machine": _machine(),
        "devices": engine.devices(),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()
                   if k != "log"},
        "reference_seconds": ref_wall,
        "scenes": {},
        "notes": [
            "timings are medians of repeated runs on a machine shared with other work: noisy",
            "errors on the 8-bit output values (clamped, scene encoding, unquantised); "
            "FLIP on sRGB 8-bit-quantised floats",
        ],
    }
    heat_inputs: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
    phases = report["phases"] = {"references": ref_wall}
    t_phase = time.perf_counter()
    try:
        for spec, sized, _scene_dir, points, truth_path, truth_n, exact_paths in plans:
            log(f"scene {spec.name} ({sized.image.width}x{sized.image.height})")
            truth = refs.load(truth_path)
            enc = sized.image.encoding
            recs = []
            base_img = None
            for p, ep in zip(points, exact_paths, strict=True):
                rec, img = _time_render(engine, sized, p, cfg.repeat)
                exact = refs.load(ep)
                rec.update({"group": p.group, "label": p.label, "tile": p.tile,
                            "exact": error_metrics(img, exact, enc),
                            "truth": error_metrics(img, truth, enc)})
                recs.append(rec)
                if p.group == "base":
                    base_img = img
                log(f"  {p.label:18s} wall {rec['wall']['median'] * 1e3:8.2f} ms  "
                    f"{(rec['mrays_per_second'] or 0):7.2f} Mrays/s  exact>1/255 "
                    f"{rec['exact']['frac_off']:.4%}  truth FLIP {rec['truth']['flip']:.4f}")
            srec: dict[str, Any] = {
                "width": sized.image.width, "height": sized.image.height,
                "encoding": enc, "truth_samples": truth_n, "points": recs,
            }
            if pov and base_img is not None:
                try:
                    pr = run_povray(sized, sized.image.width, sized.image.height,
                                    out / "povray", spec.name, repeat=cfg.peer_repeat)
                    exact1 = refs.load(exact_paths[0])
                    base_kernel = recs[0]["kernel"]["median"]
                    trace = pr["trace"]["median"]
                    srec["povray"] = {
                        "trace": pr["trace"], "process_wall": pr["process_wall"],
                        "tessera_over_povray": (base_kernel / trace) if trace else None,
                        "vs_reference": error_metrics(pr["image"], exact1, "linear", flip=False),
                        "vs_tessera": error_metrics(pr["image"], base_img, "linear", flip=False),
                        "approximations": pr["approximations"],
                    }
                except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
                    srec["povray"] = {"error": str(e)}
            report["scenes"][spec.name] = srec
            if base_img is not None:
                heat_inputs[spec.name] = (base_img, truth, enc)

        phases["sweep"] = time.perf_counter() - t_phase
        # 3. The speed section on the peer scene.
        t_phase = time.perf_counter()
        report["speed"] = _speed_section(engine, cfg, out, pov, log)
        phases["speed"] = time.perf_counter() - t_phase
    finally:
        engine.close()

    t_phase = time.perf_counter()
    if cfg.plots:
        try:
            plot_time_vs_error(report, out / "time_vs_error.png")
            for name, (img, truth, enc) in heat_inputs.items():
                report["scenes"][name]["heatmap"] = heat_map(
                    name, img, truth, enc, out / "heatmaps" / f"{name}.png")
        except ImportError as e:  # matplotlib missing: tables only
            report["notes"].append(f"plots skipped: {e}")
    phases["plots"] = time.perf_counter() - t_phase
    report["total_seconds"] = time.perf_counter() - t_start
    (out / "bench.json").write_text(json.dumps(report, indent=1, default=_json_default), encoding="utf-8")
    (out / "bench.md").write_text(markdown_report(report), encoding="utf-8")
    log(f"bench: done in {report['total_seconds']:.1f} s; wrote {out / 'bench.md'}")
    return report


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _speed_section(engine, cfg: BenchConfig, out: Path, pov: str | None,
                   log: Callable[[str], None]) -> dict[str, Any]:
    """Kernel time, Mrays/s and the speedups on the peer scene; compile and process times."""
    from .examples import example_path

    peer_path = PEER_SCENE if PEER_SCENE.is_file() else example_path("bench")
    from .scene import load_scene

    peer = load_scene(peer_path)
    many, _ = _scene_of("many")
    W, H = cfg.speed_width, cfg.speed_height
    bench_s = _sized(peer, W, H)
    many_s = _sized(many, W, H)
    log(f"speed: {peer_path.name} and many at {W}x{H}")
    t0 = time.perf_counter()
    rec: dict[str, Any] = {"width": W, "height": H, "scene": str(peer_path)}
    runs = {
        "bench": (bench_s, Point("speed", "bench")),
        "bench_all_features": (bench_s, Point("speed", "bench all-features", specialize=False)),
        "bench_bvh": (bench_s, Point("speed", "bench bvh=on", use_bvh=True)),
        "bench_brute_force": (bench_s, Point("speed", "bench bvh=off", use_bvh=False)),
        "many": (many_s, Point("speed", "many")),
        "many_brute_force": (many_s, Point("speed", "many bvh=off", use_bvh=False)),
    }
    rows: dict[str, Any] = {}
    images: dict[str, np.ndarray] = {}
    # Interleaved: one timed render of each configuration per round, so a change in the
    # machine's load falls on every configuration alike (the ratios are what we report).
    rounds: dict[str, list[tuple[dict[str, Any], np.ndarray]]] = {k: [] for k in runs}
    for i in range(max(1, cfg.speed_repeat)):
        for key, (sc, p) in runs.items():
            if key.endswith("brute_force") and key.startswith("many") and i > 0:
                continue  # ~3 s each: one timed run is plenty for a 17x ratio
            rounds[key].append(_time_render(engine, sc, p, 1))
    for key in runs:
        r = _merge_timings([x[0] for x in rounds[key]])
        images[key] = rounds[key][-1][1]
        rows[key] = r
        log(f"  {key:20s} kernel {r['kernel']['median'] * 1e3:8.2f} ms  "
            f"{(r['mrays_per_second'] or 0):7.2f} Mrays/s  compile {r['compile_seconds']:.3f} s "
            f"({r['compile_cache']})")
    rec["runs"] = rows
    sub = rec["phases"] = {"runs": time.perf_counter() - t0}

    def ratio(a: str, b: str) -> float | None:
        x, y = rows[a]["kernel"]["median"], rows[b]["kernel"]["median"]
        return x / y if x and y else None

    rec["specialized_speedup"] = ratio("bench_all_features", "bench")
    rec["bvh_speedup_many"] = ratio("many_brute_force", "many")
    rec["bvh_speedup_bench"] = ratio("bench_brute_force", "bench_bvh")
    rec["many_over_bench"] = ratio("many", "bench")
    if pov:
        t0 = time.perf_counter()
        try:
            pr = run_povray(bench_s, W, H, out / "povray", "speed_bench", repeat=cfg.peer_repeat)
            rec["povray_trace"] = pr["trace"]
            rec["povray_process_wall"] = pr["process_wall"]
            t = pr["trace"]["median"]
            rec["povray_speedup"] = (t / rows["bench"]["kernel"]["median"]) if t else None
            rec["povray_vs_tessera"] = error_metrics(pr["image"], images["bench"], "linear",
                                                     flip=False)
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            rec["povray_error"] = str(e)
        sub["povray"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if cfg.compile_subprocess:
        log("  compile: cold and disk-cached in fresh processes")
        try:
            rec["compile"] = compile_times(peer, {}, out / "compile")
        except (RuntimeError, OSError, subprocess.TimeoutExpired, ValueError) as e:
            rec["compile_error"] = str(e)
    sub["compile"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if cfg.process:
        log("  whole process: tessera render vs povray")
        try:
            rec["process"] = process_times(peer_path, out / "process", cfg.peer_repeat, pov)
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            rec["process_error"] = str(e)
    sub["process"] = time.perf_counter() - t0
    rec["targets"] = _targets(rec)
    return rec


def _targets(rec: dict[str, Any]) -> list[dict[str, Any]]:
    """The speed goals: measured value, goal, met or not (judged only at 1280x720)."""
    rows = rec["runs"]
    full = rec["width"] == 1280 and rec["height"] == 720
    out = []

    def add(name: str, value: float | None, target: float, lower_is_better: bool, unit: str) -> None:
        met = None if value is None else (value <= target if lower_is_better else value >= target)
        out.append({"target": name, "value": value, "goal": target, "unit": unit,
                    "lower_is_better": lower_is_better, "met": met, "at_target_size": full})

    add("render time (kernel, all tiles)", rows["bench"]["kernel"]["median"],
        TARGETS["render_seconds"], True, "s")
    add("speedup over POV-Ray trace", rec.get("povray_speedup"), TARGETS["pov_speedup"], False, "x")
    add("Mrays/s", rows["bench"]["mrays_per_second"], TARGETS["mrays_per_second"], False, "Mrays/s")
    add("many / bench time (BVH)", rec.get("many_over_bench"), TARGETS["many_over_bench"], True, "x")
    comp = rec.get("compile") or {}
    add("new variant compile (cold)", (comp.get("cold") or {}).get("compile_seconds"),
        TARGETS["cold_compile_seconds"], True, "s")
    add("cached variant load (disk, new process)", (comp.get("disk") or {}).get("compile_seconds"),
        TARGETS["cached_compile_seconds"], True, "s")
    proc = rec.get("process") or {}
    tw = (proc.get("tessera_wall") or {}).get("median")
    pw = (proc.get("povray_wall") or {}).get("median")
    add("whole process tessera / povray", (tw / pw) if tw and pw else None, 1.0, True, "x")
    return out


# --------------------------------------------------------------------------- Markdown


def _f(x: Any, fmt: str = ".3g", none: str = "–") -> str:
    if x is None:
        return none
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    return format(x, fmt)


def _ms(s: dict[str, Any]) -> str:
    if s.get("median") is None:
        return "–"
    return f"{s['median'] * 1e3:.2f} [{s['min'] * 1e3:.2f}–{s['max'] * 1e3:.2f}]"


def markdown_report(report: dict[str, Any]) -> str:
    """The bench tables in Markdown."""
    m = report["machine"]
    lines = [
        "# Tessera bench",
        "",
        f"Command: `{report['command']}` · machine: {m.get('processor')}, {m.get('cpus')} CPUs, "
        f"load {tuple(round(x, 1) for x in m.get('loadavg', ()))} · devices: "
        + ", ".join(d.get("name", "?") if isinstance(d, dict) else str(d) for d in report.get("devices", []))
        + f" · {report.get('total_seconds', 0):.0f} s in all",
        "",
        "Times: median [min–max] of repeated runs (ms) on a shared, noisy machine; wall = the whole "
        "`Engine.render` call with the program built, kernel = all tiles. Errors on the 8-bit "
        "output values (clamped, scene encoding); *exact* = vs the float64 reference with the same "
        "sample pattern and depth, *truth* = vs the reference at a high sample count and full depth; "
        ">1/255 = fraction of pixels off by more than 1/255 in any channel; FLIP = mean FLIP (LDR).",
        "",
    ]
    sp = report.get("speed")
    if sp:
        lines += [f"## Speed: peer scene at {sp['width']}x{sp['height']}", ""]
        lines += ["| run | kernel ms | wall ms | Mrays/s | rays | compile s (cache) |",
                  "|---|---|---|---|---|---|"]
        for k, r in sp["runs"].items():
            lines.append(f"| {k} | {_ms(r['kernel'])} | {_ms(r['wall'])} | {_f(r['mrays_per_second'])} "
                         f"| {r['rays']} | {_f(r['compile_seconds'])} ({r['compile_cache']}) |")
        lines += ["", "| measure | value |", "|---|---|"]
        lines.append(f"| specialised over all-features (kernel) | {_f(sp.get('specialized_speedup'))}x |")
        lines.append(f"| BVH over brute force, many (kernel) | {_f(sp.get('bvh_speedup_many'))}x |")
        lines.append(f"| BVH over brute force, bench (kernel) | {_f(sp.get('bvh_speedup_bench'))}x |")
        lines.append(f"| many (400 objects) / bench (7) | {_f(sp.get('many_over_bench'))}x |")
        if "povray_trace" in sp:
            lines.append(f"| POV-Ray trace ms | {_ms(sp['povray_trace'])} |")
            lines.append(f"| POV-Ray trace / Tessera kernel | {_f(sp.get('povray_speedup'))}x |")
            pv = sp.get("povray_vs_tessera") or {}
            lines.append(f"| POV-Ray vs Tessera: >1/255, max abs | {_f(pv.get('frac_off'), '.4%')}, "
                         f"{_f(pv.get('max_abs'))} |")
        comp = sp.get("compile")
        if comp:
            for k in ("cold", "disk"):
                c = comp[k]
                lines.append(f"| compile, new process, {k} cache | {_f(c['compile_seconds'])} s "
                             f"({c['compile_cache']}); startup {_f(c['startup'])} s |")
            lines.append(f"| compile, same process (memory) | {_f(comp['disk']['memory_seconds'])} s |")
        proc = sp.get("process")
        if proc:
            lines.append(f"| `tessera render` whole process ms | {_ms(proc['tessera_wall'])} |")
            if "povray_wall" in proc:
                lines.append(f"| `povray` whole process ms | {_ms(proc['povray_wall'])} |")
        lines += ["", "| speed goal (for 1280x720) | measured | goal | met |", "|---|---|---|---|"]
        judged = True
        for t in sp.get("targets", []):
            judged = judged and t["at_target_size"]
            # a goal is judged only where it was measured, at the size it is set for
            met = "–" if t["met"] is None or not t["at_target_size"] else (
                "yes" if t["met"] else "**no**")
            lines.append(f"| {t['target']} | {_f(t['value'])} {t['unit']} | "
                         f"{'≤' if t['lower_is_better'] else '≥'} {t['goal']} {t['unit']} | {met} |")
        if not judged:
            lines += ["", f"Measured at {sp['width']}x{sp['height']}: the goals are set for "
                      "1280x720, so none is judged here (–)."]
        lines.append("")
    if report["scenes"]:
        lines += ["## Summary: base settings per scene", "",
                  "| scene | size | kernel ms | Mrays/s | exact >1/255 | exact max | truth FLIP "
                  "| POV trace ms | Tessera/POV time | POV vs reference >1/255 |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for name, s in report["scenes"].items():
            b = s["points"][0]
            pv = s.get("povray") or {}
            ok = pv and "error" not in pv
            lines.append(
                f"| {name} | {s['width']}x{s['height']} | {_ms(b['kernel'])} | {_f(b['mrays_per_second'])} "
                f"| {_f(b['exact']['frac_off'], '.3%')} | {_f(b['exact']['max_abs'])} | {_f(b['truth']['flip'], '.4f')} "
                f"| {_ms(pv['trace']) if ok else '–'} | {_f(pv.get('tessera_over_povray')) if ok else '–'} "
                f"| {_f(pv['vs_reference']['frac_off'], '.2%') if ok else '–'} |")
        lines.append("")
    for name, s in report["scenes"].items():
        lines += [f"## {name} ({s['width']}x{s['height']}, truth {s['truth_samples']} spp, "
                  f"{s['encoding']})", ""]
        lines += ["| point | wall ms | kernel ms | Mrays/s | compile s | exact RMSE | exact max "
                  "| exact >1/255 | exact FLIP | truth RMSE | truth PSNR | truth >1/255 | truth FLIP |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in s["points"]:
            e, t = r["exact"], r["truth"]
            lines.append(
                f"| {r['label']} | {_ms(r['wall'])} | {_ms(r['kernel'])} | {_f(r['mrays_per_second'])} "
                f"| {_f(r['compile_seconds'])} ({r['compile_cache']}) | {_f(e['rmse'])} | {_f(e['max_abs'])} "
                f"| {_f(e['frac_off'], '.3%')} | {_f(e['flip'], '.4f')} | {_f(t['rmse'])} "
                f"| {_f(t['psnr'], '.1f', '∞')} | {_f(t['frac_off'], '.2%')} | {_f(t['flip'], '.4f')} |"
            )
        pv = s.get("povray")
        if pv and "error" not in pv:
            vr, vt = pv["vs_reference"], pv["vs_tessera"]
            lines += ["", f"POV-Ray: trace {_ms(pv['trace'])} ms, process {_ms(pv['process_wall'])} ms; "
                      f"Tessera base kernel / POV trace = {_f(pv['tessera_over_povray'])}; "
                      f"POV vs reference (1 spp): >1/255 {_f(vr['frac_off'], '.2%')}, max "
                      f"{_f(vr['max_abs'])}, RMSE {_f(vr['rmse'])}; POV vs Tessera: >1/255 "
                      f"{_f(vt['frac_off'], '.2%')}, RMSE {_f(vt['rmse'])}"
                      + (f"; export approximations: {len(pv['approximations'])}" if pv["approximations"]
                         else "; exact export")]
        elif pv:
            lines += ["", f"POV-Ray: {pv['error']}"]
        lines.append("")
    lines += ["Notes: " + "; ".join(report.get("notes", [])), ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots


def plot_time_vs_error(report: dict[str, Any], path: Path) -> None:
    """Wall time against truth error (FLIP and RMSE), one panel per scene, Pareto marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    scenes = list(report["scenes"].items())
    if not scenes:
        return
    n = len(scenes)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows * 2, cols, figsize=(4.2 * cols, 3.4 * rows * 2), squeeze=False)
    groups = list(GROUPS)
    cmap = plt.get_cmap("tab10")
    for k, (name, s) in enumerate(scenes):
        for metric_row, metric in enumerate(("flip", "rmse")):
            ax = axes[(k // cols) * 2 + metric_row][k % cols]
            pts = [(r["wall"]["median"] * 1e3, r["truth"][metric] if r["truth"][metric] is not None
                    else math.nan) for r in s["points"]]
            for g in groups:
                idx = [i for i, r in enumerate(s["points"]) if r["group"] == g]
                if not idx:
                    continue
                ax.scatter([pts[i][0] for i in idx], [max(pts[i][1], 1e-6) for i in idx],
                           color=cmap(groups.index(g) % 10), label=g, s=22, zorder=3)
            front = pareto_front(pts)
            if front:
                ax.plot([pts[i][0] for i in front], [max(pts[i][1], 1e-6) for i in front], "k--",
                        lw=1, zorder=2, label="Pareto front")
                ax.scatter([pts[i][0] for i in front], [max(pts[i][1], 1e-6) for i in front],
                           facecolors="none", edgecolors="k", s=70, zorder=4)
                for i in front:
                    ax.annotate(s["points"][i]["label"], pts[i], fontsize=6, xytext=(3, 3),
                                textcoords="offset points")
            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_formatter(matplotlib.ticker.FuncFormatter(_tick))
                axis.set_minor_formatter(matplotlib.ticker.FuncFormatter(_tick))
            ax.set_title(f"{name} ({s['width']}x{s['height']})", fontsize=9)
            ax.set_xlabel("wall time per render (ms, median; log scale)", fontsize=8)
            ax.set_ylabel(f"{'mean FLIP' if metric == 'flip' else 'RMSE of 8-bit values'} vs the "
                          "converged reference\n(lower is better; log scale)", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, which="both", alpha=0.3)
            if k == 0 and metric_row == 0:
                ax.legend(fontsize=6, loc="best")
    for k in range(n, rows * cols):
        for metric_row in range(2):
            axes[(k // cols) * 2 + metric_row][k % cols].axis("off")
    fig.suptitle(f"Tessera: time vs error ({report['command']})", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _tick(v: float, _pos: int) -> str:
    """Log-axis tick labels at 1, 2 and 5 times a power of ten only."""
    if v <= 0:
        return ""
    m = v / 10.0 ** math.floor(math.log10(v))
    return f"{v:g}" if any(abs(m - k) < 1e-6 for k in (1, 2, 5)) else ""


HEAT_MAP_TITLES = (
    "Tessera render (base settings)",
    "truth: float64 reference, converged",
    "FLIP error per pixel",
    "|error| of the 8-bit values",
)


def heat_map_figure(name: str, image: np.ndarray, truth: np.ndarray, encoding: str) -> Any:
    """The heat-map figure of a scene: four labelled panels side by side (the base render,
    the truth reference, the FLIP map with its 0..1 scale, the abs-error map of the encoded
    output values on a log scale from 1e-4 to 1 with 1/255 marked), and the mean FLIP and
    fraction off in the title. Returns (figure, mean FLIP, |error| map)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors
    import matplotlib.pyplot as plt

    mean_flip, fmap = flip_error(image, truth)
    d = np.abs(encode_output(image, encoding) - encode_output(truth, encoding)).max(axis=2)
    h, w = d.shape
    width = 4 * max(2.4, min(4.0, w / 80))
    fig, axes = plt.subplots(1, 4, figsize=(width, width / 4 * h / w + 1.1), squeeze=False)
    axes = axes[0]
    for ax, title in zip(axes, HEAT_MAP_TITLES, strict=True):
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0].imshow(np.clip(encode_output(image, "srgb"), 0, 1), interpolation="nearest")
    axes[1].imshow(np.clip(encode_output(truth, "srgb"), 0, 1), interpolation="nearest")
    flip_im = axes[2].imshow(fmap, cmap="magma", vmin=0.0, vmax=1.0, interpolation="nearest")
    bar = fig.colorbar(flip_im, ax=axes[2], fraction=0.046, pad=0.02)
    bar.set_label("FLIP (0 = no visible difference)", fontsize=7)
    bar.ax.tick_params(labelsize=6)
    err_im = axes[3].imshow(np.maximum(d, 1e-4), cmap="inferno", interpolation="nearest",
                            norm=matplotlib.colors.LogNorm(vmin=1e-4, vmax=1.0))
    bar = fig.colorbar(err_im, ax=axes[3], fraction=0.046, pad=0.02)
    bar.set_label("max over channels (log); line: 1/255", fontsize=7)
    bar.ax.axhline(1 / 255, color="w", lw=1)
    bar.ax.tick_params(labelsize=6)
    fig.suptitle(f"{name} ({w}x{h}): mean FLIP {mean_flip:.4f}, "
                 f"{float(np.mean(d > 1 / 255)):.2%} of pixels off by > 1/255", fontsize=9)
    fig.tight_layout()
    return fig, mean_flip, d


def heat_map(name: str, image: np.ndarray, truth: np.ndarray, encoding: str, path: Path) -> dict:
    """One PNG per scene: :func:`heat_map_figure`. Returns a summary of the maps."""
    import matplotlib.pyplot as plt

    fig, mean_flip, d = heat_map_figure(name, image, truth, encoding)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"flip": mean_flip, "frac_off": float(np.mean(d > 1 / 255)), "file": str(path),
            "panels": " | ".join(HEAT_MAP_TITLES)}
