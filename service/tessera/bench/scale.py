"""``tessera bench --scale``: cost against scene size, beside POV-Ray.

The scenes are generated here (no data files): the sphere grid of the scale issue
(N spheres on a plane, two lights, 1280x720, 1 spp, depth 3), the CS1230 course's
recursive-sphere series at any depth (nested template groups of spheres: depth 8 is the
course's 117,187-primitive scene, depth 10 its 2.9 M one), and a finely tessellated
torus written as binary PLY (1M triangles at the default size).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np


def sphere_grid(n: int) -> dict:
    """N spheres on a k x k x k grid (k = ceil(N^(1/3))) over a plane."""
    k = int(math.ceil(n ** (1 / 3)))
    objs: list[dict] = []
    i = np.arange(n)
    x, y, z = i % k, (i // k) % k, i // (k * k)
    for a, b, c, m in zip(
        (x - k / 2).tolist(),
        (y - k / 2 + 0.5).tolist(),
        (-z * 1.0 - 3).tolist(),
        (i % 3).tolist(),
        strict=True,
    ):
        objs.append({"type": "sphere", "center": [a, b, c], "radius": 0.4, "material": f"m{m}"})
    objs.append(
        {"type": "plane", "point": [0, -k / 2 - 0.5, 0], "normal": [0, 1, 0], "material": "floor"}
    )
    return {
        "version": 1,
        "camera": {
            "eye": [0, 0, k * 1.2 + 2],
            "look_at": [0, 0, -k / 2],
            "up": [0, 1, 0],
            "fov_y": 50,
        },
        "image": {
            "width": 1280,
            "height": 720,
            "samples": 1,
            "max_depth": 3,
            "background": [0.1, 0.1, 0.15],
        },
        "ambient": [0.1, 0.1, 0.1],
        "lights": [
            {"type": "point", "position": [k, k * 2, k * 2], "color": [1, 1, 1]},
            {"type": "directional", "direction": [-1, -1, -0.5], "color": [0.4, 0.4, 0.4]},
        ],
        "materials": {
            "m0": {"diffuse": [0.8, 0.2, 0.2], "specular": [0.5, 0.5, 0.5], "shininess": 30},
            "m1": {
                "diffuse": [0.2, 0.8, 0.2],
                "specular": [0.5, 0.5, 0.5],
                "shininess": 30,
                "reflective": [0.3, 0.3, 0.3],
            },
            "m2": {"diffuse": [0.2, 0.2, 0.8], "specular": [0.5, 0.5, 0.5], "shininess": 30},
            "floor": {"diffuse": [0.7, 0.7, 0.7]},
        },
        "objects": objs,
    }


# The course's colours per level (recursive_sphere_8), reused cyclically for deeper levels.
_LEVEL_COLOURS = [[0.75, 0.75, 1], [1, 0.75, 0.75], [0.75, 1, 0.75]]
_CHILDREN = [  # (axis offset, rotation axis + angle): the five children of a level
    ([-1, 0, 0], [0, 0, 1, 90]),
    ([1, 0, 0], [0, 0, 1, -90]),
    ([0, 1, 0], [1, 0, 0, 0]),
    ([0, 0, -1], [1, 0, 0, -90]),
    ([0, 0, 1], [1, 0, 0, 90]),
]


def recursive_spheres(depth: int) -> dict:
    """The CS1230 recursive-sphere scenefile with ``depth`` levels (the course's
    ``recursive_sphere_<depth>``): a sphere of scale 6 with six children of half its size
    2.25 x scale / 3 away, each with five children, and so on."""

    def sphere(colour: list) -> dict:
        return {
            "type": "sphere",
            "diffuse": colour,
            "reflective": colour,
            "specular": [1, 1, 1],
            "shininess": 25,
        }

    templates = []
    for level in range(depth - 1, 0, -1):
        scale = 3 * 0.5 ** (level - 1)
        groups: list[dict[str, Any]] = [
            {
                "translate": [0, 0, 0],
                "scale": [scale] * 3,
                "primitives": [sphere(_LEVEL_COLOURS[level % 3])],
            }
        ]
        if level < depth - 1:
            d = 0.75 * scale
            groups += [
                {
                    "translate": [d * o for o in off],
                    "rotate": rot,
                    "groups": [{"name": f"level {level + 1}"}],
                }
                for off, rot in _CHILDREN
            ]
        templates.append({"name": f"level {level}", "groups": groups})
    top: list[dict[str, Any]] = [
        {"translate": [0, 0, 0], "scale": [6, 6, 6], "primitives": [sphere(_LEVEL_COLOURS[0])]}
    ]
    if depth > 1:
        top += [
            {"translate": [4.5 * o for o in off], "rotate": rot, "groups": [{"name": "level 1"}]}
            for off, rot in [*_CHILDREN, ([0, -1, 0], [0, 0, 1, 180])]
        ]
    return {
        "name": "root",
        "globalData": {
            "ambientCoeff": 0.5,
            "diffuseCoeff": 0.7,
            "specularCoeff": 0.54,
            "transparentCoeff": 0,
        },
        "cameraData": {
            "position": [10, 4.1, 16],
            "up": [0, 1, 0],
            "heightAngle": 49.5,
            "look": [-9, -3.2, -16],
        },
        "templateGroups": templates,
        "groups": [
            {"lights": [{"type": "directional", "color": [1, 1, 1], "direction": [-3, -2, -1]}]},
            {"groups": top},
        ],
    }


def write_ply(path: str | Path, verts: np.ndarray, faces: np.ndarray) -> int:
    """Write vertices (n, 3) and triangles (m, 3) as binary little-endian PLY (float32
    positions, int32 indices); returns the triangle count written."""
    verts = np.asarray(verts, dtype="<f4")
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(verts)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"], rec["i"] = 3, faces
    Path(path).write_bytes(head + verts.tobytes() + rec.tobytes())
    return len(faces)


def torus_ply(path: str | Path, triangles: int = 1_000_000, R: float = 1.0, r: float = 0.35) -> int:
    """A torus of about ``triangles`` triangles as binary little-endian PLY; returns the
    triangle count written."""
    nu = int(math.sqrt(triangles))
    nv = max(3, triangles // (2 * nu))
    nu = max(3, nu // 1)
    u = np.arange(nu) * (2 * math.pi / nu)
    v = np.arange(nv) * (2 * math.pi / nv)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    verts = (
        np.stack(
            [(R + r * np.cos(vv)) * np.cos(uu), r * np.sin(vv), (R + r * np.cos(vv)) * np.sin(uu)],
            axis=-1,
        )
        .reshape(-1, 3)
        .astype("<f4")
    )
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    faces = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    return write_ply(path, verts, faces)


def torus_scene(ply_name: str) -> dict:
    return {
        "camera": {"eye": [0, 2.2, 2.6], "look_at": [0, 0, 0], "fov_y": 45},
        "image": {"width": 1280, "height": 720, "max_depth": 0},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [2, 4, 3], "color": [1, 1, 1]}],
        "objects": [
            {
                "type": "mesh",
                "file": ply_name,
                "material": {"diffuse": [0.8, 0.6, 0.3], "specular": [0.4, 0.4, 0.4]},
            },
            {"type": "plane", "point": [0, -0.4, 0]},
        ],
    }


def write_scene(path: str | Path, data: dict) -> Path:
    p = Path(path)
    p.write_text(json.dumps(data), encoding="utf-8")
    return p


# --------------------------------------------------------------------------- running


_RENDER_RE = re.compile(r"render\s+([0-9.]+) s")
_RAYS_RE = re.compile(r"rays\s+([0-9.]+) M\s+\(([0-9.]+) Mrays/s")


def _timed_child(cmd: list[str], cwd: str | Path | None = None) -> dict[str, Any]:
    """Run ``cmd`` under :mod:`tessera.bench.timed_command`: its wall time and peak RSS."""
    res = subprocess.run(
        [sys.executable, "-m", "tessera.bench.timed_command", *cmd],
        cwd=cwd,
        capture_output=True,
        check=True,
    )
    return json.loads(res.stdout)


def _tessera(scene: Path, out_png: Path, extra: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "tessera", "render", str(scene), "-o", str(out_png), *extra]
    r = _timed_child(cmd)
    if r["rc"] != 0:
        raise RuntimeError(f"tessera render {scene.name} failed: {r['err'][-600:]}")
    m, k = _RENDER_RE.search(r["out"]), _RAYS_RE.search(r["out"])
    return {
        "wall_s": r["wall"],
        "rss_mb": r["rss_mb"],
        "render_s": float(m.group(1)) if m else None,
        "mrays": float(k.group(1)) if k else None,
        "mrays_per_s": float(k.group(2)) if k else None,
    }


def _povray(scene: Path, workdir: Path, w: int, h: int, extra: list[str]) -> dict[str, Any] | None:
    from ..formats.pov import povray_command
    from .povray import parse_trace_time

    exe = shutil.which("povray")
    if exe is None:
        return None
    pov = workdir / (scene.stem + ".pov")
    r = _timed_child(
        [sys.executable, "-m", "tessera", "export", "--pov", str(scene), "-o", str(pov), *extra]
    )
    if r["rc"] != 0:
        return {"error": r["err"][-300:]}
    r = _timed_child(
        povray_command(pov, workdir / (scene.stem + "_pov.png"), w, h, executable=exe), cwd=workdir
    )
    if r["rc"] != 0:
        return {"error": r["err"][-300:]}
    return {"wall_s": r["wall"], "rss_mb": r["rss_mb"], "trace_s": parse_trace_time(r["err"])}


def run_scale(
    out: str | Path,
    *,
    sizes: tuple[int, ...] = (7, 400, 10_000, 100_000, 1_000_000),
    recursive_depth: int = 10,
    mesh_triangles: int = 1_000_000,
    povray: bool = True,
    log=print,
) -> dict[str, Any]:
    """Render each scale scene twice in a new process (the first run fills the kernel
    cache: the second, reported, renders with the specialised kernel loaded from disk),
    then POV-Ray on its export; plus the host pipeline in process (parse, compile, BVH)."""
    out = Path(out).resolve()  # POV-Ray runs in it and is given absolute paths
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    cases: list[tuple[str, Path, list[str], int]] = []
    for n in sizes:
        if n == 7:
            from ..examples import example_path

            p = write_scene(out / "bench_scene.json", json.loads(example_path("bench").read_text()))
            data = json.loads(p.read_text())
            data["image"].update(width=1280, height=720)
            write_scene(p, data)
        else:
            p = write_scene(out / f"spheres_{n}.json", sphere_grid(n))
        cases.append((f"sphere grid {n:,}" if n != 7 else "bench_scene (7)", p, [], n))
    if mesh_triangles:
        tri = torus_ply(out / "torus.ply", mesh_triangles)
        cases.append(
            (
                f"torus mesh {tri:,} triangles",
                write_scene(out / "torus.json", torus_scene("torus.ply")),
                [],
                tri,
            )
        )
    if recursive_depth:
        p = write_scene(
            out / f"recursive_sphere_{recursive_depth}.json", recursive_spheres(recursive_depth)
        )
        cases.append(
            (
                f"CS1230 recursive_sphere_{recursive_depth}",
                p,
                ["--stage", "intersect"],
                1 + 6 * (5 ** (recursive_depth - 1) - 1) // 4,
            )
        )
    for label, path, extra, n in cases:
        log(f"scale: {label}")
        _tessera(path, out / (path.stem + ".png"), extra)  # fills the kernel cache
        t = _tessera(path, out / (path.stem + ".png"), extra)
        host = _host_pipeline(path, extra)
        pov = None
        if povray and not extra:
            w, h = (1280, 720)
            pov = _povray(path, out, w, h, [])
        rows.append({"scene": label, "primitives": n, "tessera": t, "host": host, "povray": pov})
        log(
            f"  tessera {t['wall_s']:.2f} s ({t['rss_mb']:.0f} MB), kernel {t['render_s']} s, "
            f"{t['mrays_per_s']} Mrays/s; povray {pov and pov.get('wall_s')}"
        )
    report = {"rows": rows, "machine": _machine()}
    (out / "scale.json").write_text(json.dumps(report, indent=2))
    (out / "scale.md").write_text(markdown(report))
    return report


def _host_pipeline(path: Path, extra: list[str]) -> dict[str, Any]:
    """Parse, compile and BVH build times in a fresh process (no kernel):
    :mod:`tessera.bench.host_pipeline`."""
    stage = ["intersect"] if extra else []
    res = subprocess.run(
        [sys.executable, "-m", "tessera.bench.host_pipeline", str(path), *stage],
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        return {"error": res.stderr[-300:]}
    return json.loads(res.stdout)


def _machine() -> dict[str, Any]:
    return {"cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]}


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def markdown(report: dict[str, Any]) -> str:
    head = (
        "| scene | primitives | tessera whole process | peak RSS | kernel render | Mrays/s "
        "| parse | compile (incl. BVH) | SAH cost | POV-Ray whole process (trace) | tessera / POV-Ray |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in report["rows"]:
        t, h, p = r["tessera"], r["host"], r["povray"] or {}
        pw = p.get("wall_s")
        ratio = f"{t['wall_s'] / pw:.2f}x" if pw else "-"
        pov = f"{pw:.2f} s ({p.get('trace_s')} s)" if pw else "-"
        lines.append(
            f"| {r['scene']} | {r['primitives']:,} | {t['wall_s']:.2f} s | {t['rss_mb']:.0f} MB | "
            f"{t['render_s']} s | {t['mrays_per_s']} | {h.get('parse_s', 0):.2f} s | "
            f"{h.get('compile_s', 0):.2f} s | {_num(h.get('sah'))} | {pov} | {ratio} |"
        )
    m = report["machine"]
    return (
        head
        + "\n".join(lines)
        + f"\n\n{m['cpus']} CPUs, load {m['load_1min']:.2f} at the end of the run.\n"
    )
