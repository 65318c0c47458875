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
from pathlib import Path
from typing import Any

import numpy as np


def sphere_grid(n: int) -> dict:
    """N spheres on a k x k x k grid (k = ceil(N^(1/3))) over a plane."""
    k = int(math.ceil(n ** (1 / 3)))
    objs: list[dict] = []
    i = np.arange(n)
    x, y, z = i % k, (i // k) % k, i // (k * k)
    for a, b, c, m in zip((x - k / 2).tolist(), (y - k / 2 + 0.5).tolist(), (-z * 1.0 - 3).tolist(),
                          (i % 3).tolist(), strict=True):  # fmt: skip
        objs.append({"type": "sphere", "center": [a, b, c], "radius": 0.4, "material": f"m{m}"})
    objs.append({"type": "plane", "point": [0, -k / 2 - 0.5, 0], "normal": [0, 1, 0], "material": "floor"})
    return {
        "version": 1,
        "camera": {"eye": [0, 0, k * 1.2 + 2], "look_at": [0, 0, -k / 2], "up": [0, 1, 0], "fov_y": 50},
        "image": {"width": 1280, "height": 720, "samples": 1, "max_depth": 3, "background": [0.1, 0.1, 0.15]},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [k, k * 2, k * 2], "color": [1, 1, 1]},
                   {"type": "directional", "direction": [-1, -1, -0.5], "color": [0.4, 0.4, 0.4]}],
        "materials": {
            "m0": {"diffuse": [0.8, 0.2, 0.2], "specular": [0.5, 0.5, 0.5], "shininess": 30},
            "m1": {"diffuse": [0.2, 0.8, 0.2], "specular": [0.5, 0.5, 0.5], "shininess": 30, "reflective": [0.3, 0.3, 0.3]},
            "m2": {"diffuse": [0.2, 0.2, 0.8], "specular": [0.5, 0.5, 0.5], "shininess": 30},
            "floor": {"diffuse": [0.7, 0.7, 0.7]},
        },
        "objects": objs,
    }  # fmt: skip


# The course's colours per level (recursive_sphere_8), reused cyclically for deeper levels.
_LEVEL_COLOURS = [[0.75, 0.75, 1], [1, 0.75, 0.75], [0.75, 1, 0.75]]
_CHILDREN = [  # (axis offset, rotation axis + angle): the five children of a level
    ([-1, 0, 0], [0, 0, 1, 90]), ([1, 0, 0], [0, 0, 1, -90]), ([0, 1, 0], [1, 0, 0, 0]),
    ([0, 0, -1], [1, 0, 0, -90]), ([0, 0, 1], [1, 0, 0, 90]),
]  # fmt: skip


def recursive_spheres(depth: int) -> dict:
    """The CS1230 recursive-sphere scenefile with ``depth`` levels (the course's
    ``recursive_sphere_<depth>``): a sphere of scale 6 with six children of half its size
    2.25 x scale / 3 away, each with five children, and so on."""

    def sphere(colour: list) -> dict:
        return {"type": "sphere", "diffuse": colour, "reflective": colour, "specular": [1, 1, 1],
                "shininess": 25}  # fmt: skip

    templates = []
    for level in range(depth - 1, 0, -1):
        scale = 3 * 0.5 ** (level - 1)
        groups: list[dict[str, Any]] = [{"translate": [0, 0, 0], "scale": [scale] * 3,
                                         "primitives": [sphere(_LEVEL_COLOURS[level % 3])]}]  # fmt: skip
        if level < depth - 1:
            d = 0.75 * scale
            groups += [{"translate": [d * o for o in off], "rotate": rot, "groups": [{"name": f"level {level + 1}"}]}
                       for off, rot in _CHILDREN]  # fmt: skip
        templates.append({"name": f"level {level}", "groups": groups})
    top: list[dict[str, Any]] = [{"translate": [0, 0, 0], "scale": [6, 6, 6], "primitives": [sphere(_LEVEL_COLOURS[0])]}]
    if depth > 1:
        top += [{"translate": [4.5 * o for o in off], "rotate": rot, "groups": [{"name": "level 1"}]}
                for off, rot in [*_CHILDREN, ([0, -1, 0], [0, 0, 1, 180])]]  # fmt: skip
    return {
        "name": "root",
        "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.7, "specularCoeff": 0.54, "transparentCoeff": 0},
        "cameraData": {"position": [10, 4.1, 16], "up": [0, 1, 0], "heightAngle": 49.5, "look": [-9, -3.2, -16]},
        "templateGroups": templates,
        "groups": [{"lights": [{"type": "directional", "color": [1, 1, 1], "direction": [-3, -2, -1]}]},
                   {"groups": top}],
    }  # fmt: skip


def torus_ply(path: str | Path, triangles: int = 1_000_000, R: float = 1.0, r: float = 0.35) -> int:
    """A torus of about ``triangles`` triangles as binary little-endian PLY; returns the
    triangle count written."""
    nu = int(math.sqrt(triangles))
    nv = max(3, triangles // (2 * nu))
    nu = max(3, nu // 1)
    u = np.arange(nu) * (2 * math.pi / nu)
    v = np.arange(nv) * (2 * math.pi / nv)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    verts = np.stack([(R + r * np.cos(vv)) * np.cos(uu), r * np.sin(vv), (R + r * np.cos(vv)) * np.sin(uu)],
                     axis=-1).reshape(-1, 3).astype("<f4")  # fmt: skip
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(verts)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()  # fmt: skip
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"], rec["i"] = 3, faces
    Path(path).write_bytes(head + verts.tobytes() + rec.tobytes())
    return len(faces)


def torus_scene(ply_name: str) -> dict:
    return {
        "camera": {"eye": [0, 2.2, 2.6], "look_at": [0, 0, 0], "fov_y": 45},
        "image": {"width": 1280, "height": 720, "max_depth": 0},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [2, 4, 3], "color": [1, 1, 1]}],
        "objects": [{"type": "mesh", "file": ply_name, "material": {"diffuse": [0.8, 0.6, 0.3],
                     "specular": [0.4, 0.4, 0.4]}},
                    {"type": "plane", "point": [0, -0.4, 0]}],
    }  # fmt: skip


def write_scene(path: str | Path, data: dict) -> Path:
    p = Path(path)
    p.write_text(json.dumps(data), encoding="utf-8")
    return p
