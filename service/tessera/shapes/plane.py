"""The infinite two-sided plane ``normal . (p - point) = 0`` (a thin sheet); kernel side:
kernels/shapes/plane.cl. Planes are unbounded: the compiler keeps them apart from the
BVH and stores their (u, v) maps in the record (scene/compile/geometry.py)."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import field_validator

from ..scene.model_base import Vec3, _nonzero, _Object
from .spec import Shape


class Plane(_Object):
    type: Literal["plane"] = "plane"
    point: Vec3 = (0.0, 0.0, 0.0)
    normal: Vec3 = (0.0, 1.0, 0.0)

    _nz = field_validator("normal")(lambda cls, v: _nonzero(v, "normal"))


def plane(o, d, point, normal, t_min=0.0):
    """Infinite two-sided plane through ``point`` with ``normal``."""
    nv = np.asarray(normal, dtype=np.float64)
    nv = nv / np.linalg.norm(nv)
    p0 = np.asarray(point, dtype=np.float64)
    denom = d @ nv
    par = denom == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((p0 - o) @ nv) / np.where(par, 1.0, denom)
    t = np.where(~par & (t > t_min), t, np.inf)
    n = np.zeros_like(o)
    n[np.isfinite(t)] = nv
    return t, n, np.zeros(len(o), dtype=np.int8)


def plane_frame(normal) -> tuple[np.ndarray, np.ndarray]:
    """Tangent vectors (t_u, t_v) of a plane, as in the module docstring."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    h = (
        np.array([0.0, 0.0, -1.0])
        if abs(n[1]) > max(abs(n[0]), abs(n[2]))
        else np.array([0.0, 1.0, 0.0])
    )
    tu = np.cross(h, n)
    tu /= np.linalg.norm(tu)
    tv = np.cross(n, tu)
    return tu, tv


def plane_uv(p: np.ndarray, point, normal) -> tuple[np.ndarray, np.ndarray]:
    tu, tv = plane_frame(normal)
    q = p - np.asarray(point, dtype=np.float64)
    return q @ tu, q @ tv


def _model(p, capped):
    return Plane.model_construct(point=tuple(p[:3]), normal=tuple(p[3:6]))


def _pov(s, num, vec):
    n = np.asarray(s.normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    d = float(n @ np.asarray(s.point, dtype=np.float64))
    return "plane", f"{vec(n)}, {num(d)}"


def _bulk_rows(cols, n):
    if not np.all(np.any(cols["normal"] != 0.0, axis=1)):
        return None
    params = np.zeros((n, 6))
    params[:, :3], params[:, 3:6] = cols["point"], cols["normal"]
    return params, np.zeros(n, dtype=np.uint8)


SHAPE = Shape(
    name="plane",
    model_class=Plane,
    kernel="shapes/plane.cl",
    cl_uv=True,
    to_row=lambda o: ([*o.point, *o.normal], 0),
    from_row=_model,
    defaults={"point": (0.0, 0.0, 0.0), "normal": (0.0, 1.0, 0.0)},
    ref_params=lambda v, capped: {"point": tuple(v[:3]), "normal": tuple(v[3:6])},
    closed=lambda p: False,
    intersect=lambda o, d, p, t_min: plane(o, d, p["point"], p["normal"], t_min),
    uv=lambda q, p, part: plane_uv(q, p["point"], p["normal"]),
    bounding_sphere=lambda p: None,
    pov=_pov,
    bulk_fields={"point": ("vec3", (0.0, 0.0, 0.0)), "normal": ("vec3", (0.0, 1.0, 0.0))},
    bulk_rows=_bulk_rows,
)
