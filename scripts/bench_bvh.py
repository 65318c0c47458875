"""Time the BVH builders and compare their SAH cost: the previous recursive binned-SAH
builder (kept as the oracle in tests/unit/test_bvh.py) against tessera.scene.bvh.

Scenes: the sphere grids of ../shared/peers/gen_spheres.py (N spheres, boxes centre +- 0.4;
the centres are computed here with the same formula rather than through 100 MB of JSON)
and the triangle boxes of a UV sphere of 1M triangles. Prints a Markdown table.

    .venv/bin/python scripts/bench_bvh.py [--sizes 400,10000,100000,1000000]
        [--mesh-triangles 100000,1000000] [--old-max 100000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tessera.scene import bvh

ROOT = Path(__file__).resolve().parent.parent


def _oracle():
    spec = importlib.util.spec_from_file_location("_bvh_oracle", ROOT / "tests/unit/test_bvh.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.reference_build


def sphere_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of gen_spheres.py's N spheres (radius 0.4), same centres, same order."""
    k = int(math.ceil(n ** (1 / 3)))
    i = np.arange(n)
    c = np.stack([i % k - k / 2, (i // k) % k - k / 2 + 0.5, -(i // (k * k)) * 1.0 - 3], axis=1)
    return c - 0.4, c + 0.4


def _check_against_gen_spheres(n: int = 400) -> str:
    gen = ROOT.parent / "shared/peers/gen_spheres.py"
    if not gen.exists():
        gen = Path("/work/shared/peers/gen_spheres.py")
    if not gen.exists():
        return "gen_spheres.py not found: centres not cross-checked"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "s.json"
        subprocess.run([sys.executable, str(gen), str(n), str(out)], check=True)
        objs = [o for o in json.loads(out.read_text())["objects"] if o["type"] == "sphere"]
    c = np.array([o["center"] for o in objs])
    lo, _hi = sphere_grid(n)
    ok = np.allclose(c - 0.4, lo, rtol=0, atol=1e-12) and all(o["radius"] == 0.4 for o in objs)
    return f"centres cross-checked against {gen.name} at N={n}: {'same' if ok else 'DIFFERENT'}"


def uv_sphere_triangles(nt: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of the triangles of a unit UV sphere with about ``nt`` triangles."""
    nv = max(2, int(round(math.sqrt(nt / 4))))  # rings; 2 * nv segments around
    nu = max(3, nt // (2 * nv))
    th = np.linspace(0.0, np.pi, nv + 1)
    ph = np.linspace(0.0, 2 * np.pi, nu + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    i = (np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None, :]).ravel()
    f = np.concatenate(
        [np.stack([i, i + nu + 1, i + 1], 1), np.stack([i + 1, i + nu + 1, i + nu + 2], 1)]
    )
    tri = v[f]
    return tri.min(axis=1), tri.max(axis=1)


def _fmt_t(t: float | None) -> str:
    if t is None:
        return "–"
    return f"{t * 1000:.1f} ms" if t < 1 else f"{t:.2f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="400,10000,100000,1000000")
    ap.add_argument("--mesh-triangles", default="1000000", help="comma list; empty for none")
    ap.add_argument("--old-max", type=int, default=100_000, help="largest N the old builder runs")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    reference_build = _oracle()

    scenes = [(f"sphere grid {int(n):,}", sphere_grid(int(n))) for n in args.sizes.split(",")]
    for nt in filter(None, args.mesh_triangles.split(",")):
        lo, hi = uv_sphere_triangles(int(nt))
        scenes.append((f"UV sphere mesh, {len(lo):,} triangles", (lo, hi)))

    print(
        f"machine: {os.cpu_count()} cores, load average at start {os.getloadavg()[0]:.2f} "
        "(shared machine: compare the columns of one row, measured in the same run)"
    )
    print(_check_against_gen_spheres())
    print()
    print(
        "| scene | old build | new build (first) | new build (best of "
        f"{args.repeat}) | speed-up | old SAH | new SAH | new / old SAH | nodes | depth | valid |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, (lo, hi) in scenes:
        n = len(lo)
        times = []
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            nodes, order = bvh.build_bvh(lo, hi)
            times.append(time.perf_counter() - t0)
        errs = bvh.check_bvh(nodes, order, lo, hi)
        new_sah = bvh.sah_cost(nodes)
        t_old = old_sah = None
        if n <= args.old_max:
            t0 = time.perf_counter()
            old_nodes, _ = reference_build(lo, hi)
            t_old = time.perf_counter() - t0
            old_sah = bvh.sah_cost(old_nodes)
        speed = f"{t_old / min(times):.0f}x" if t_old else "–"
        ratio = f"{new_sah / old_sah:.3f}" if old_sah else "–"
        old_s = f"{old_sah:.2f}" if old_sah is not None else "–"
        valid = "yes" if not errs else errs[0]
        print(
            f"| {name} | {_fmt_t(t_old)} | {_fmt_t(times[0])} | {_fmt_t(min(times))} | {speed} "
            f"| {old_s} | {new_sah:.2f} | {ratio} | {len(nodes):,} | {bvh.tree_depth(nodes)} "
            f"| {valid} |",
            flush=True,
        )
    print()
    print(
        f"load average at end {os.getloadavg()[0]:.2f}; SAH: c_trav = c_isect = 1, "
        "normalised by the root's area; leaf size",
        bvh.LEAF_SIZE,
    )


if __name__ == "__main__":
    main()
