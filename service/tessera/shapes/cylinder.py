"""The cylinder ``x^2 + z^2 = r^2``, ``y0 <= y <= y1``, closed when ``capped``; kernel side:
kernels/shapes/cylinder.cl. The cone shares its row layout, packing, bounds and (u, v)."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from ..abi import OBJ_CAPPED
from ..scene.model_base import _Object
from ._num import PART_CAP_BOTTOM, PART_CAP_TOP, PART_SIDE, caps, longitude_u, pick, stable_roots
from .spec import Shape


class Cylinder(_Object):
    type: Literal["cylinder"] = "cylinder"
    radius: float = Field(1.0, gt=0)
    y0: float = -1.0
    y1: float = 1.0
    capped: bool = True

    @model_validator(mode="after")
    def _ordered(self) -> Cylinder:
        if not self.y0 < self.y1:
            raise ValueError("y0 must be < y1")
        return self


def cylinder(o, d, radius, y0, y1, capped=True, t_min=0.0):
    """Cylinder of the seed lecture: side x^2 + z^2 = r^2, y0 <= y <= y1, optional caps."""
    r = float(radius)
    n_rays = len(o)
    # Side: 2D quadratic in (x, z).
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 2] * d[:, 2]
    c = o[:, 0] ** 2 + o[:, 2] ** 2 - r * r
    has_a = a > 0
    a_safe = np.where(has_a, a, 1.0)
    lx = o[:, 0] - b / a_safe * d[:, 0]
    lz = o[:, 2] - b / a_safe * d[:, 2]
    ll = np.sqrt(lx * lx + lz * lz)
    disc = a * (r + ll) * (r - ll)
    ok = has_a & (disc >= 0)
    t0, t1 = stable_roots(a, b, c, disc)
    cands = []
    for tr in (t0, t1):
        tr = np.where(ok, tr, np.inf)
        y = o[:, 1] + np.where(ok, tr, 0.0) * d[:, 1]
        good = ok & (tr > t_min) & (y >= y0) & (y <= y1)
        cands.append((np.where(good, tr, np.inf), PART_SIDE))
    if capped:
        cands += caps(o, d, r, (y1, y0), (PART_CAP_TOP, PART_CAP_BOTTOM), t_min)
    t, k = pick(cands, n_rays)
    part = np.array([c[1] for c in cands], dtype=np.int8)[k]
    # Normals: side (x, 0, z) / r; caps +-y.
    hit = np.isfinite(t)
    p = o + np.where(hit, t, 0.0)[:, None] * d
    n = np.zeros_like(o)
    side = hit & (part == PART_SIDE)
    n[side, 0] = p[side, 0] / r
    n[side, 2] = p[side, 2] / r
    n[hit & (part == PART_CAP_TOP), 1] = 1.0
    n[hit & (part == PART_CAP_BOTTOM), 1] = -1.0
    # Renormalise the side normal (p lies on the side only up to rounding).
    ln = np.linalg.norm(n[side], axis=1)
    n[side] /= ln[:, None]
    return t, n, np.where(hit, part, 0).astype(np.int8)


def revolved_uv(p: np.ndarray, radius, y0, y1, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cylinder and cone: side by angle and height, discs by planar projection."""
    r = float(radius)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    u_side = longitude_u(x, z)
    v_side = np.clip((y - y0) / (y1 - y0), 0.0, 1.0)
    u_disc = np.clip(0.5 + x / (2 * r), 0.0, 1.0)
    v_top = np.clip(0.5 - z / (2 * r), 0.0, 1.0)
    v_bot = np.clip(0.5 + z / (2 * r), 0.0, 1.0)
    u = np.where((part == PART_CAP_TOP) | (part == PART_CAP_BOTTOM), u_disc, u_side)
    v = np.select([part == PART_CAP_TOP, part == PART_CAP_BOTTOM], [v_top, v_bot], v_side)
    return u, v


def row(o) -> tuple[list[float], int]:
    """(params, flags) of a cylinder or cone model (flags: OBJ_CAPPED when capped)."""
    return [o.radius, o.y0, o.y1, 0.0, 0.0, 0.0], OBJ_CAPPED if o.capped else 0


def _model(p, capped):
    return Cylinder.model_construct(radius=p[0], y0=p[1], y1=p[2], capped=capped)


def bounds(p):
    r = p[:, 0]
    return np.stack([-r, p[:, 1], -r], axis=1), np.stack([r, p[:, 2], r], axis=1)


def pack(p):
    p0 = np.zeros((len(p), 4))
    p0[:, :3] = p[:, :3]
    return p0, np.zeros((len(p), 4))


def ref_params(v, capped):
    return {"radius": v[0], "y0": v[1], "y1": v[2], "capped": capped}


def bounding_sphere(p):
    half = (p["y1"] - p["y0"]) / 2
    return np.array([0.0, p["y0"] + half, 0.0]), math.hypot(p["radius"], half)


def uv(q, p, part):
    return revolved_uv(q, p["radius"], p["y0"], p["y1"], part)


def _pov(s, num, vec):
    body = f"<0, {num(s.y0)}, 0>, <0, {num(s.y1)}, 0>, {num(s.radius)}"
    return "cylinder", body + ("" if s.capped else " open")


BULK_FIELDS = {
    "radius": ("num", 1.0),
    "y0": ("num", -1.0),
    "y1": ("num", 1.0),
    "capped": ("bool", True),
}


def bulk_rows(cols, n):
    """Cylinder and cone columns: radius > 0, y0 < y1; capped -> OBJ_CAPPED."""
    if not (np.all(cols["radius"] > 0) and np.all(cols["y0"] < cols["y1"])):
        return None
    params = np.zeros((n, 6))
    flags = np.zeros(n, dtype=np.uint8)
    params[:, 0], params[:, 1], params[:, 2] = cols["radius"], cols["y0"], cols["y1"]
    flags[cols["capped"]] = OBJ_CAPPED
    return params, flags


DEFAULTS = {"radius": 1.0, "y0": -1.0, "y1": 1.0, "capped": True}

SHAPE = Shape(
    name="cylinder",
    model_class=Cylinder,
    kernel="shapes/cylinder.cl",
    cl_uv=True,
    to_row=row,
    from_row=_model,
    bounds=bounds,
    pack=pack,
    capped_flag=True,
    defaults=DEFAULTS,
    ref_params=ref_params,
    closed=lambda p: bool(p["capped"]),
    intersect=lambda o, d, p, t_min: cylinder(
        o, d, p["radius"], p["y0"], p["y1"], p["capped"], t_min
    ),
    uv=uv,
    bounding_sphere=bounding_sphere,
    pov=_pov,
    course_name="cylinder",
    course_unit={"type": "cylinder", "radius": 0.5, "y0": -0.5, "y1": 0.5, "capped": True},
    bulk_fields=BULK_FIELDS,
    bulk_rows=bulk_rows,
)
