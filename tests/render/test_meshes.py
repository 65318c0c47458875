"""Triangle meshes in the kernels: images against the float64 reference renderer (flat and
smooth normals, a transformed instance, a textured mesh with its own (u, v), closed and open
refraction, OBJ and PLY files), watertightness at shared edges and vertices, and instancing
(a mesh used many times is stored once).

Bounds: the fraction of pixels with a channel off by more than 1/255 after the spec's 8-bit
encoding, ~3x what was measured here (printed with -s), with a floor of 0.05%.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tessera.reference import render_reference
from tessera.scene.flat import flatten
from tessera.scene.meshes import load_meshes
from tessera.scene.parse import parse_scene

CHECKER_PNG = (
    "iVBORw0KGgoAAAANSUhEUgAAAAQAAAAECAIAAAAmkwkpAAAAAXNSR0IDN8dNUwAAAARnQU1BAACxjwv8YQUAAAAgY0hSTQAAeiYAAICE"
    "AAD6AAAAgOgAAHUwAADqYAAAOpgAABdwnLpRPAAAAA5lWElmTU0AKgAAAAgAAAAAAAAA0lOTAAAACW9GRnMAAAAAAAAAAADaKrbOAAAA"
    "GElEQVQImWN4pqEhZ3MHQjLAWUCSAacMAPgDE2HzQ5IRAAAAAElFTkSuQmCC"
)


def encode(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def frac_off(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(encode(a) - encode(b)).max(axis=2) > 1.0 / 255.0))


def uv_sphere(
    n_lat: int = 12, n_lon: int = 24
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A closed unit sphere: vertices, faces (outward winding), normals, (u, v)."""
    verts, uvs = [], []
    for i in range(n_lat + 1):
        th = math.pi * i / n_lat
        for j in range(n_lon + 1):
            ph = 2 * math.pi * j / n_lon
            verts.append([math.sin(th) * math.cos(ph), math.cos(th), math.sin(th) * math.sin(ph)])
            uvs.append([j / n_lon, 1 - i / n_lat])
    faces = []
    row = n_lon + 1
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, c, d = i * row + j, i * row + j + 1, (i + 1) * row + j, (i + 1) * row + j + 1
            if i > 0:
                faces.append([a, b, c])
            if i < n_lat - 1:
                faces.append([b, d, c])
    v = np.array(verts)
    return v, np.array(faces), v.copy(), np.array(uvs)


def mesh_obj(smooth=False, with_uv=False, **extra) -> dict:
    v, f, n, uv = uv_sphere()
    o = {"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "smooth": smooth, **extra}
    if smooth:
        o["normals"] = n.tolist()
    if with_uv:
        o["uvs"] = uv.tolist()
    return o


def scene_with(objects: list, **image) -> dict:
    return {
        "camera": {"eye": [0.5, 1.2, 4.0], "look_at": [0, 0.2, 0], "fov_y": 40},
        "image": {"width": 96, "height": 72, "max_depth": 3, **image},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [
            {"type": "point", "position": [3, 5, 4], "color": [0.9, 0.9, 0.9]},
            {"type": "directional", "direction": [-1, -1, -0.4], "color": [0.3, 0.3, 0.3]},
        ],
        "textures": {"checker": {"data": CHECKER_PNG}},
        "materials": {
            "red": {"diffuse": [0.8, 0.2, 0.2], "specular": [0.6, 0.6, 0.6], "shininess": 40},
            "tex": {"diffuse": [0.9, 0.9, 0.9], "texture": {"image": "checker", "repeat": [2, 2]}},
            "glass": {
                "diffuse": [0.02, 0.02, 0.02],
                "specular": [0.7, 0.7, 0.7],
                "transparent": [0.8, 0.8, 0.8],
                "ior": 1.4,
            },
            "floor": {"diffuse": [0.5, 0.6, 0.5], "reflective": [0.2, 0.2, 0.2]},
        },
        "objects": [{"type": "plane", "point": [0, -1, 0], "material": "floor"}, *objects],
    }


CASES = {
    # name: (objects, bound)
    "flat": ([mesh_obj(material="red")], 0.0005),  # measured 0.000%
    "smooth": ([mesh_obj(smooth=True, material="red")], 0.002),  # 0.058%
    "instance": (
        [
            mesh_obj(
                smooth=True,
                material="red",
                transform=[
                    {"scale": [0.8, 0.5, 1.1]},
                    {"rotate": {"axis": [1, 1, 0], "angle": 35}},
                    {"translate": [0.3, 0.1, -0.5]},
                ],
            )
        ],
        0.001,
    ),  # 0.029%
    "textured": ([mesh_obj(with_uv=True, material="tex")], 0.0005),  # 0.000%
    "closed_glass": (
        [
            mesh_obj(smooth=True, closed=True, material="glass"),
            {"type": "sphere", "center": [0.6, 0.0, -2.0], "radius": 0.5, "material": "red"},
        ],
        0.003,
    ),  # 0.101%
    "open_glass": (
        [
            mesh_obj(material="glass"),
            {"type": "sphere", "center": [0.6, 0.0, -2.0], "radius": 0.5, "material": "red"},
        ],
        0.0005,
    ),  # 0.000%
}


@pytest.mark.parametrize("name", list(CASES))
def test_mesh_against_reference(cl_engine, name: str) -> None:
    objects, bound = CASES[name]
    scene = parse_scene(scene_with(objects))
    img = cl_engine.render(scene).image
    ref = render_reference(scene)
    f = frac_off(img, ref)
    print(f"{name}: {100 * f:.3f}% of pixels off by > 1/255 (bound {100 * bound:.2f}%)")
    assert f <= bound


def test_smooth_and_flat_differ(cl_engine) -> None:
    """The smooth case must not silently render flat (or the reverse)."""
    flat = cl_engine.render(parse_scene(scene_with(CASES["flat"][0]))).image
    smooth = cl_engine.render(parse_scene(scene_with(CASES["smooth"][0]))).image
    assert frac_off(flat, smooth) > 0.05


def _write_obj(path, v, f, uv=None) -> None:
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in v]
    if uv is not None:
        lines += [f"vt {float(a)!r} {float(b)!r}" for a, b in uv]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in f]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def _write_ply(path, v, f) -> None:
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\n"
        f"property float y\nproperty float z\nelement face {len(f)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode()
    body = v.astype("<f4").tobytes()
    rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"], rec["i"] = 3, f
    path.write_bytes(head + body + rec.tobytes())


@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_mesh_files_render_like_inline(cl_engine, tmp_path, fmt: str) -> None:
    v, f, _n, uv = uv_sphere()
    v32 = v.astype(np.float32).astype(np.float64)  # PLY stores float32 here: compare like with like
    if fmt == "obj":
        _write_obj(tmp_path / "m.obj", v32, f, uv)
    else:
        _write_ply(tmp_path / "m.ply", v32, f)
    inline = {"type": "mesh", "vertices": v32.tolist(), "faces": f.tolist(), "material": "red"}
    from_file = {"type": "mesh", "file": f"m.{fmt}", "material": "red"}
    a = cl_engine.render(parse_scene(scene_with([inline]))).image
    b = cl_engine.render(parse_scene(scene_with([from_file])), scene_dir=str(tmp_path)).image
    assert np.array_equal(a, b)


def test_a_mesh_used_many_times_is_stored_once(cl_engine, tmp_path) -> None:
    v, f, _n, _uv = uv_sphere()
    _write_ply(tmp_path / "m.ply", v, f)
    objs = [
        {
            "type": "mesh",
            "file": "m.ply",
            "material": "red",
            "transform": [
                {"scale": 0.1},
                {"translate": [0.3 * (i % 10) - 1.4, 0.3 * (i // 10) - 1.4, -1]},
            ],
        }
        for i in range(100)
    ]
    scene = parse_scene(scene_with(objs))
    flat = flatten(scene)
    assert len(flat.meshes) == 1
    cs = cl_engine.compile(scene, scene_dir=str(tmp_path))
    assert cs.stats["triangles"] == len(f)
    img = cl_engine.render_compiled(cs).image
    ref = render_reference(scene, meshes=load_meshes(flat, scene_dir=str(tmp_path)))
    fo = frac_off(img, ref)
    print(f"100 instances: {100 * fo:.3f}% off")
    assert fo <= 0.001  # measured 0.029%


# --------------------------------------------------------------------------- watertight


def _closed_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A closed, finely tessellated, irregular surface (a perturbed sphere)."""
    v, f, _n, _uv = uv_sphere(24, 48)
    rng = np.random.default_rng(4)
    # Weld the seam (j = 0 and j = n_lon share positions) and the poles so edges are shared.
    key = {tuple(np.round(p, 12)): i for i, p in enumerate(v)}
    remap = np.array([key[tuple(np.round(p, 12))] for p in v])
    f = remap[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    scale = 1.0 + 0.15 * rng.uniform(-1, 1, size=len(v))
    return v * scale[:, None], f


def test_no_leaks_at_shared_edges_and_vertices(cl_engine) -> None:
    """Rays from inside a closed mesh aimed exactly at its vertices and at points of its
    edges (as float32 rounds them) must all hit it: a crack would let some through."""
    v, f = _closed_mesh()
    scene = parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "image": {"width": 8, "height": 8},
            "objects": [
                {"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "closed": True}
            ],
        }
    )
    cs = cl_engine.compile(scene)
    edges = np.unique(
        np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0
    )
    targets = [v]
    for w in (0.5, 0.25, 1 / 3, 0.9):
        targets.append((1 - w) * v[edges[:, 0]] + w * v[edges[:, 1]])
    targets = np.concatenate(targets)
    runner = cl_engine.scheduler.runners[0]
    for origin in ([0.0, 0.0, 0.0], [0.13, -0.21, 0.07], [-0.3, 0.25, -0.1]):
        o = np.broadcast_to(np.asarray(origin), targets.shape)
        t, _n = runner.probe_rays(cs, o, targets - o)
        missed = int(np.count_nonzero(~np.isfinite(t)))
        print(f"origin {origin}: {len(t)} rays at vertices and edges, {missed} missed")
        assert missed == 0
