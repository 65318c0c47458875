"""What the bench times: renders (a warm-up, then repeated timed runs), the compile time of a
new variant in fresh processes (cold cache, then disk cache), and ``tessera render`` against
``povray`` as whole processes."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..scene import Scene
from .config import Point, sized_scene


def median_min_max(values: Sequence[float]) -> dict[str, float | None]:
    """Median, min and max of ``values`` (each None when there are none)."""
    if not values:
        return {"median": None, "min": None, "max": None}
    return {
        "median": float(np.median(values)),
        "min": float(min(values)),
        "max": float(max(values)),
    }


def merge_timings(recs: list[dict[str, Any]]) -> dict[str, Any]:
    """One record from several single-run records of the same configuration (the first
    record's compile and feature facts; timings pooled over all)."""
    if len(recs) == 1:
        return recs[0]
    out = dict(recs[0])
    walls = [r["wall"]["median"] for r in recs]  # each record holds one timed run
    kern = [r["kernel"]["median"] for r in recs]
    out["wall"] = median_min_max(walls)
    out["kernel"] = median_min_max(kern)
    k_med = float(np.median(kern))
    out["mrays_per_second"] = (out["rays"] / k_med / 1e6) if k_med > 0 else None
    return out


def time_render(
    engine, scene: Scene, point: Point, repeat: int
) -> tuple[dict[str, Any], np.ndarray]:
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
        "wall": median_min_max(walls),
        "kernel": median_min_max(kernels),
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


def compile_times(scene: Scene, options: dict[str, Any], workdir: Path) -> dict[str, Any]:
    """Compile time of ``scene``'s variant in a fresh process with an empty cache (cold),
    in a second fresh process on that cache (disk) and again in that process (memory): two
    runs of :mod:`tessera.bench.compile_child`."""
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / "compile_scene.json"
    small = sized_scene(scene, 16, 16)
    path.write_text(small.model_dump_json(), encoding="utf-8")
    cache = Path(tempfile.mkdtemp(prefix="tessera-cold-cache-", dir=workdir))
    env = {k: v for k, v in os.environ.items() if k not in ("POCL_CACHE_DIR", "PYOPENCL_CACHE_DIR")}
    env["TESSERA_CACHE_DIR"] = str(cache)
    out: dict[str, Any] = {}
    try:
        for label in ("cold", "disk"):
            res = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "tessera.bench.compile_child",
                    str(path),
                    json.dumps(options),
                ],
                env=env,
                capture_output=True,
                text=True,
                timeout=600,
            )
            if res.returncode != 0:
                raise RuntimeError(f"compile subprocess failed: {res.stderr[-800:]}")
            out[label] = json.loads(res.stdout.strip().splitlines()[-1])
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return out


def _process_walls(cmd: list[str], repeat: int, what: str, cwd: Path | None = None) -> list[float]:
    """Wall seconds of ``repeat`` runs of ``cmd``, after one unmeasured run when ``repeat``
    > 1; RuntimeError (the end of its stderr) when a run fails."""
    walls = []
    warm = 1 if repeat > 1 else 0
    for i in range(repeat + warm):
        t0 = time.perf_counter()
        res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
        dt = time.perf_counter() - t0
        if res.returncode != 0:
            raise RuntimeError(f"{what} failed: {res.stderr[-800:]}")
        if i >= warm:
            walls.append(dt)
    return walls


def process_times(scene_path: Path, workdir: Path, repeat: int, pov: str | None) -> dict[str, Any]:
    """``tessera render SCENE -o out.png`` vs ``povray`` on the exported scene, each as a
    whole process (wall), after one unmeasured run of each when ``repeat`` > 1 (the bench
    has already built the variant, so Tessera's disk cache is warm either way)."""
    from ..formats.pov import povray_command, write_pov
    from ..scene import load_scene

    workdir.mkdir(parents=True, exist_ok=True)
    scene = load_scene(scene_path)
    out_png = workdir / "tessera_process.png"
    cmd = [sys.executable, "-m", "tessera", "render", str(scene_path), "-o", str(out_png), "-q"]
    rec: dict[str, Any] = {
        "scene": str(scene_path),
        "tessera_command": " ".join(["tessera", "render", str(scene_path), "-o", str(out_png)]),
    }
    rec["tessera_wall"] = median_min_max(_process_walls(cmd, repeat, "tessera render"))
    if pov:
        w, h = scene.image.width, scene.image.height
        exp_path = workdir / "process_scene.pov"
        write_pov(scene, exp_path)
        pov_cmd = povray_command(exp_path.name, "povray_process.png", w, h)
        rec["povray_wall"] = median_min_max(_process_walls(pov_cmd, repeat, "povray", cwd=workdir))
        rec["povray_command"] = " ".join(povray_command(exp_path.name, "out.png", w, h))
    return rec
