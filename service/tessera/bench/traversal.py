"""``tessera bench --traversal``: ray rates of BVH traversal per scene, beside the peers.

Per scene (generated here or shipped; 1280x720, 1 spp): Tessera's rays/s on kernel time
(median of the timed renders after a warm-up, compiled once, in this process) for every
BVH node width asked for, run interleaved (width by width, round by round) so load from
other work falls on each alike; native Embree 3 on the meshes (the peer program
``shared/peers/embree_mesh_bench.c``, built here where ``gcc`` and Debian ``libembree-dev``
are present: 16-ray packets primary and shadow, all threads); Mitsuba 3 where the Python
package imports (``depth`` integrator for primary rays, ``direct`` for primary + shadow,
its llvm variant); and the ratios, all from the same run. A peer that is absent is stated
with the reason. JSON and Markdown land under ``artifacts/traversal`` by default.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import scale

WIDTHS = (2, 4, 8)
SIZE = (1280, 720)


def displaced_sphere_ply(path: str | Path, triangles: int = 2_000_000) -> int:
    """A unit UV sphere with a smooth bumpy displacement (a scanned-like closed surface) of
    about ``triangles`` triangles as binary PLY; returns the triangle count written."""
    n_th = max(4, int(math.sqrt(triangles / 4)))
    n_ph = max(8, triangles // (2 * n_th))
    th = (np.arange(n_th - 1) + 1) * (math.pi / n_th)
    ph = np.arange(n_ph) * (2 * math.pi / n_ph)
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    bump = 1.0 + 0.08 * np.sin(7 * tt) * np.cos(5 * pp) + 0.03 * np.sin(23 * tt + 17 * pp)
    ring = np.stack([np.sin(tt) * np.cos(pp), np.cos(tt), np.sin(tt) * np.sin(pp)], -1)
    ring = (ring * bump[..., None]).reshape(-1, 3)
    verts = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]]).astype("<f4")
    last = len(verts) - 1
    i, j = np.meshgrid(np.arange(n_th - 2), np.arange(n_ph), indexing="ij")
    a = 1 + i * n_ph + j
    b = 1 + i * n_ph + (j + 1) % n_ph
    c = 1 + (i + 1) * n_ph + (j + 1) % n_ph
    d = 1 + (i + 1) * n_ph + j
    jj = np.arange(n_ph)
    caps = [
        np.stack([np.zeros(n_ph, int), 1 + (jj + 1) % n_ph, 1 + jj], -1),
        np.stack(
            [
                np.full(n_ph, last),
                1 + (n_th - 2) * n_ph + jj,
                1 + (n_th - 2) * n_ph + (jj + 1) % n_ph,
            ],
            -1,
        ),
    ]
    faces = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3), *caps]
    )
    return scale.write_ply(path, verts, faces)


def _mesh_scene(ply: str, eye: list, light: bool) -> dict:
    d = {
        "camera": {"eye": eye, "look_at": [0, 0, 0], "fov_y": 45},
        "image": {"width": SIZE[0], "height": SIZE[1], "max_depth": 0},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [2, 4, 3], "color": [1, 1, 1]}] if light else [],
        "objects": [
            {"type": "mesh", "file": ply, "material": {"diffuse": [0.8, 0.6, 0.3]}},
        ],
    }
    return d


def scenes(workdir: Path, grids: tuple[int, ...], torus: int, extra_mesh: int) -> list[dict]:
    """The scene list: (name, scene dict, scene_dir, mesh info for the peers or None)."""
    import json as _json

    from ..examples import example_path

    out = []
    bench = _json.loads(example_path("bench").read_text())
    bench["image"].update(width=SIZE[0], height=SIZE[1], samples=1)
    out.append({"name": "bench example (7 objects)", "key": "bench", "scene": bench})
    for n in grids:
        out.append({"name": f"sphere grid {n:,}", "key": f"grid{n}", "scene": scale.sphere_grid(n)})
    meshes = []
    if torus:
        tri = scale.torus_ply(workdir / "torus.ply", torus)
        meshes.append(("torus", "torus.ply", tri, [0, 2.2, 2.6]))
    if extra_mesh:
        tri = displaced_sphere_ply(workdir / "displaced_sphere.ply", extra_mesh)
        meshes.append(("displaced sphere", "displaced_sphere.ply", tri, [0, 1.2, 2.6]))
    for label, ply, tri, eye in meshes:
        for light in (False, True):
            out.append(
                {
                    "name": f"{label} {tri:,} triangles, "
                    + ("primary + shadow" if light else "primary"),
                    "key": f"{label.split()[0]}_{'lit' if light else 'primary'}",
                    "scene": _mesh_scene(ply, eye, light),
                    "mesh": {"ply": str(workdir / ply), "eye": eye, "light": light},
                }
            )
    return out


def _tessera(engine, case: dict, workdir: Path, widths, repeat: int) -> dict[str, Any]:
    from ..scene.parse import parse_scene

    sc = parse_scene(case["scene"])
    compiled, host = {}, {}
    for w in widths:
        t0 = time.perf_counter()
        compiled[w] = engine.compile(sc, scene_dir=str(workdir), options={"bvh_width": w})
        host[w] = time.perf_counter() - t0
    images, secs, rays = {}, {w: [] for w in widths}, {}
    for w in widths:  # warm-up: kernel builds, buffers
        images[w] = engine.render_compiled(compiled[w]).image
    for _ in range(repeat):
        for w in widths:
            r = engine.render_compiled(compiled[w])
            secs[w].append(r.stats.render_seconds)
            rays[w] = r.stats.rays
    out: dict[str, Any] = {}
    for w in widths:
        k = float(np.median(secs[w]))
        out[str(w)] = {
            "kernel_ms": 1e3 * k,
            "kernel_ms_min": 1e3 * min(secs[w]),
            "rays": rays[w],
            "mrays_per_s": rays[w] / k / 1e6 if k > 0 else None,
            "host_compile_s": host[w],
            "same_image_as_binary": bool(np.array_equal(images[w], images[widths[0]])),
        }
    return out


def _raw_mesh(ply: str, out: Path) -> None:
    """The peer's raw mesh from one of the PLY files written here (float xyz vertices,
    uchar-counted int triangles: the layout torus_ply and displaced_sphere_ply write)."""
    data = Path(ply).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode().split("\n")
    nv = int(next(ln for ln in head if ln.startswith("element vertex")).split()[2])
    nf = int(next(ln for ln in head if ln.startswith("element face")).split()[2])
    v = np.frombuffer(data, dtype="<f4", count=3 * nv, offset=end).reshape(nv, 3)
    rec = np.frombuffer(
        data, dtype=[("n", "u1"), ("i", "<i4", (3,))], count=nf, offset=end + 12 * nv
    )
    f = rec["i"].astype("<u4")
    with open(out, "wb") as fh:
        fh.write(np.array([len(v), len(f)], dtype="<u4").tobytes())
        fh.write(v.tobytes())
        fh.write(f.tobytes())
        fh.write(np.zeros(1, dtype="<u4").tobytes())


def build_embree(workdir: Path) -> tuple[Path | None, str]:
    """The peer program built from shared/peers (path, "") or (None, why not)."""
    src = Path(__file__).resolve().parents[3].parent / "shared" / "peers" / "embree_mesh_bench.c"
    if not src.exists():
        return None, "no shared/peers/embree_mesh_bench.c beside this checkout"
    cc = shutil.which("g++") or shutil.which("gcc")
    if cc is None:
        return None, "no C/C++ compiler (gcc/g++)"
    if not Path("/usr/include/embree3/rtcore.h").exists():
        return None, "Embree 3 headers missing (apt-get install -y libembree-dev)"
    exe = workdir / "embree_mesh_bench"
    cmd = [cc, "-x", "c++", "-O3", "-march=native", "-fopenmp", "-o", str(exe), str(src)]
    cmd += ["-lembree3", "-lm"]
    if cc.endswith("gcc"):
        cmd.append("-lstdc++")
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        return None, f"build failed: {r.stderr.strip()[-300:]}"
    return exe, ""


def _embree(exe: Path, case: dict, workdir: Path) -> dict[str, Any]:
    raw = workdir / (Path(case["mesh"]["ply"]).stem + ".raw")
    if not raw.exists():
        _raw_mesh(case["mesh"]["ply"], raw)
    eye = case["mesh"]["eye"]
    args = [str(exe), str(raw), str(SIZE[0]), str(SIZE[1]), *map(str, eye), "0", "0", "0", "45"]
    args += ["2", "4", "3", "7"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        return {"skipped": f"embree_mesh_bench failed: {r.stderr.strip()[-300:]}"}
    return json.loads(line[len("RESULT ") :])


def _mitsuba_available() -> tuple[Any, str]:
    try:
        import mitsuba as mi  # noqa: PLC0415
    except ImportError as e:
        return None, f"mitsuba not installed ({e}; pip install mitsuba)"
    for variant in ("llvm_ad_rgb", "scalar_rgb"):
        try:
            mi.set_variant(variant)
            return mi, variant
        except Exception:  # noqa: BLE001 - a variant this build or machine lacks
            continue
    return None, "no usable mitsuba variant"


def _mitsuba(mi, case: dict, repeat: int) -> dict[str, Any]:
    eye = case["mesh"]["eye"]
    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "direct" if case["mesh"]["light"] else "depth"},
            "sensor": {
                "type": "perspective",
                "fov": 45,
                "fov_axis": "y",
                "to_world": mi.ScalarTransform4f.look_at(
                    origin=eye, target=[0, 0, 0], up=[0, 1, 0]
                ),
                "film": {"type": "hdrfilm", "width": SIZE[0], "height": SIZE[1]},
                "sampler": {"type": "independent", "sample_count": 1},
            },
            "mesh": {"type": "ply", "filename": case["mesh"]["ply"]},
            "light": {
                "type": "point",
                "position": [2, 4, 3],
                "intensity": {"type": "rgb", "value": 1},
            },
        }
    )
    mi.render(scene)  # warm-up (JIT)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        img = mi.render(scene)
        np.asarray(img)  # force evaluation
        ts.append(time.perf_counter() - t0)
    return {
        "frame_ms": 1e3 * float(np.median(ts)),
        "integrator": "direct" if case["mesh"]["light"] else "depth",
    }


def run_traversal(
    out: str | Path = "artifacts/traversal",
    *,
    grids: tuple[int, ...] = (100_000, 1_000_000),
    torus: int = 1_000_000,
    extra_mesh: int = 2_000_000,
    widths: tuple[int, ...] = WIDTHS,
    repeat: int = 5,
    peers: bool = True,
    log=print,
) -> dict[str, Any]:
    from ..engine import default_engine

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    workdir = Path(tempfile.mkdtemp(prefix="tessera-traversal-"))
    engine = default_engine()
    exe, embree_why = build_embree(workdir) if peers else (None, "peers off (--no-peers)")
    mi, mi_why = _mitsuba_available() if peers else (None, "peers off (--no-peers)")
    rows = []
    try:
        for case in scenes(workdir, grids, torus, extra_mesh):
            log(f"traversal: {case['name']}")
            row: dict[str, Any] = {"scene": case["name"], "key": case["key"]}
            row["tessera"] = _tessera(engine, case, workdir, widths, repeat)
            if "mesh" in case:
                row["embree"] = _embree(exe, case, workdir) if exe else {"skipped": embree_why}
                try:
                    row["mitsuba"] = _mitsuba(mi, case, repeat) if mi else {"skipped": mi_why}
                except Exception as e:  # noqa: BLE001 - a peer failure is reported, not fatal
                    row["mitsuba"] = {"skipped": f"mitsuba failed: {type(e).__name__}: {e}"}
            rows.append(row)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    report = {
        "machine": {"cpus": os.cpu_count(), "uname": " ".join(os.uname())},
        "widths": list(widths),
        "mitsuba_variant": mi_why if mi else None,
        "rows": rows,
    }
    _ratios(report)
    (out / "traversal.json").write_text(json.dumps(report, indent=1))
    (out / "traversal.md").write_text(markdown(report))
    return report


def _best(row: dict) -> tuple[str, float]:
    w, rec = max(row["tessera"].items(), key=lambda kv: kv[1]["mrays_per_s"] or 0)
    return w, rec["mrays_per_s"] or 0.0


def _ratios(report: dict) -> None:
    rows = report["rows"]
    base = next((r for r in rows if r["key"] == "bench"), None)
    for r in rows:
        w, best = _best(r)
        r["best_width"] = int(w)
        if base is not None and r["key"].startswith("grid"):
            r["rate_vs_bench"] = best / _best(base)[1]
        e = r.get("embree", {})
        if "primary16_mrays" in e:
            peer = e["shadow16_mrays"] if r["key"].endswith("lit") else e["primary16_mrays"]
            if r["key"].endswith("lit"):  # primary + shadow: both peers' frame rates
                hit = e["hit_rays"] / e["primary_rays"]
                frame = 1 / e["primary16_mrays"] + hit / e["shadow16_mrays"]
                peer = (1 + hit) / frame
            r["vs_embree"] = best / peer
            r["embree_mrays_per_s"] = peer
        m = r.get("mitsuba", {})
        if "frame_ms" in m:  # > 1: Tessera's frame is the shorter
            r["mitsuba_frame_over_tessera"] = m["frame_ms"] / r["tessera"][w]["kernel_ms"]


def _f(x, fmt="{:.1f}") -> str:
    return "–" if x is None else fmt.format(x)


def markdown(report: dict) -> str:
    widths = report["widths"]
    head = "| scene | " + " | ".join(f"Tessera BVH{w} M rays/s" for w in widths)
    head += " | best ÷ bench example | native Embree 3 M rays/s | Tessera ÷ Embree | Mitsuba 3 frame (÷ Tessera's) |\n"
    head += "|---" * (len(widths) + 5) + "|\n"
    lines = []
    for r in report["rows"]:
        cells = [_f(r["tessera"][str(w)]["mrays_per_s"]) for w in widths]
        e = r.get("embree")
        m = r.get("mitsuba")
        em = (
            _f(r.get("embree_mrays_per_s"))
            if e and "skipped" not in e
            else (e or {}).get("skipped", "")
        )
        mm = (
            f"{m['frame_ms']:.1f} ms ({m['integrator']}), "
            f"{_f(r.get('mitsuba_frame_over_tessera'), '{:.2f}')}x Tessera's"
            if m and "frame_ms" in m
            else (m or {}).get("skipped", "")
        )
        lines.append(
            f"| {r['scene']} | "
            + " | ".join(cells)
            + f" | {_f(r.get('rate_vs_bench'), '{:.2f}')} | {em} | {_f(r.get('vs_embree'), '{:.2f}')} | {mm} |"
        )
    same = all(v["same_image_as_binary"] for r in report["rows"] for v in r["tessera"].values())
    tail = (
        f"\nImages of every width identical to the binary BVH's: {'yes' if same else 'NO'}. "
        "Rates are rays traced / kernel time (median of the timed renders, widths "
        "interleaved); Embree: 16-ray packets, all threads, same camera and light "
        "(primary + shadow: its frame rate over both kinds of rays).\n"
    )
    return head + "\n".join(lines) + "\n" + tail
