"""The sphere ``|p - center| = radius`` (closed); kernel side: kernels/shapes/sphere.cl."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from ..scene.model_base import Vec3, _Object
from ._num import dot, longitude_u, nearest_of_pair, stable_roots
from .spec import Shape


class Sphere(_Object):
    type: Literal["sphere"] = "sphere"
    center: Vec3 = (0.0, 0.0, 0.0)
    radius: float = Field(1.0, gt=0)


def sphere(o, d, center, radius, t_min=0.0):
    """Sphere ``|p - center| = radius``."""
    c0 = np.asarray(center, dtype=np.float64)
    r = float(radius)
    f = o - c0
    a = dot(d, d)
    b = dot(f, d)  # half of the usual b
    c = dot(f, f) - r * r
    # Closest approach of the ray to the centre: disc = a (r^2 - |l|^2), cancellation-free.
    l_vec = f - (b / a)[:, None] * d
    ll = np.sqrt(dot(l_vec, l_vec))
    disc = a * (r + ll) * (r - ll)
    t0, t1 = stable_roots(a, b, c, disc)
    t = nearest_of_pair(t0, t1, disc >= 0, t_min)
    # Normal at the hit: (p - centre) / r.
    hit = np.isfinite(t)
    n = np.zeros_like(o)
    th = t[hit]
    n[hit] = (f[hit] + th[:, None] * d[hit]) / r
    return t, n, np.zeros(len(o), dtype=np.int8)


def sphere_uv(p: np.ndarray, center, radius) -> tuple[np.ndarray, np.ndarray]:
    q = (p - np.asarray(center, dtype=np.float64)) / float(radius)
    u = longitude_u(q[:, 0], q[:, 2])
    v = 0.5 + np.arcsin(np.clip(q[:, 1], -1.0, 1.0)) / np.pi
    return u, v


def _model(p, capped):
    return Sphere.model_construct(center=tuple(p[:3]), radius=p[3])


def _bounds(p):
    return p[:, :3] - p[:, 3:4], p[:, :3] + p[:, 3:4]


def _pack(p):
    p0 = np.zeros((len(p), 4))
    p0[:] = p[:, :4]
    return p0, np.zeros((len(p), 4))


def _bounding_sphere(p):
    return np.asarray(p["center"], dtype=np.float64), float(p["radius"])


def _bulk_rows(cols, n):
    if not np.all(cols["radius"] > 0):
        return None
    params = np.zeros((n, 6))
    params[:, :3], params[:, 3] = cols["center"], cols["radius"]
    return params, np.zeros(n, dtype=np.uint8)


SHAPE = Shape(
    name="sphere",
    model_class=Sphere,
    kernel="shapes/sphere.cl",
    cl_uv=True,
    cl_hit_normal=True,
    to_row=lambda o: ([*o.center, o.radius, 0.0, 0.0], 0),
    from_row=_model,
    bounds=_bounds,
    pack=_pack,
    defaults={"center": (0.0, 0.0, 0.0), "radius": 1.0},
    ref_params=lambda v, capped: {"center": tuple(v[:3]), "radius": v[3]},
    closed=lambda p: True,
    intersect=lambda o, d, p, t_min: sphere(o, d, p["center"], p["radius"], t_min),
    uv=lambda q, p, part: sphere_uv(q, p["center"], p["radius"]),
    bounding_sphere=_bounding_sphere,
    pov=lambda s, num, vec: ("sphere", f"{vec(s.center)}, {num(s.radius)}"),
    course_name="sphere",
    course_unit={"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 0.5},
    bulk_fields={"center": ("vec3", (0.0, 0.0, 0.0)), "radius": ("num", 1.0)},
    bulk_rows=_bulk_rows,
)
