"""The axis-aligned box ``[min, max]`` (closed); kernel side: kernels/shapes/box.cl."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import model_validator

from ..scene.model_base import Vec3, _Object
from ._num import BOX_XNEG, BOX_XPOS, BOX_YNEG, BOX_YPOS, BOX_ZNEG, BOX_ZPOS
from .spec import Shape


class Box(_Object):
    type: Literal["box"] = "box"
    min: Vec3 = (-1.0, -1.0, -1.0)
    max: Vec3 = (1.0, 1.0, 1.0)

    @model_validator(mode="after")
    def _ordered(self) -> Box:
        if not all(a < b for a, b in zip(self.min, self.max, strict=True)):
            raise ValueError("box min must be < max on every axis")
        return self


def box(o, d, bmin, bmax, t_min=0.0):
    """Axis-aligned box by slabs: t_near = max of slab entries, t_far = min of exits."""
    lo_b = np.asarray(bmin, dtype=np.float64)
    hi_b = np.asarray(bmax, dtype=np.float64)
    zero = d == 0
    safe = np.where(zero, 1.0, d)
    t_a = (lo_b - o) / safe
    t_b = (hi_b - o) / safe
    enter = np.minimum(t_a, t_b)
    leave = np.maximum(t_a, t_b)
    # A ray parallel to a slab is inside it for all t, or outside for all t.
    inside = (o >= lo_b) & (o <= hi_b)
    enter = np.where(zero, np.where(inside, -np.inf, np.inf), enter)
    leave = np.where(zero, np.where(inside, np.inf, -np.inf), leave)
    ax_near = np.argmax(enter, axis=1)
    ax_far = np.argmin(leave, axis=1)
    rows = np.arange(len(o))
    t_near = enter[rows, ax_near]
    t_far = leave[rows, ax_far]
    ok = t_near <= t_far
    # Nearest of (t_near, t_far) beyond t_min; t_near <= t_far where ok.
    use_near = t_near > t_min
    t = np.where(use_near, t_near, np.where(t_far > t_min, t_far, np.inf))
    t = np.where(ok, t, np.inf)
    # Normal: entering face points against d, leaving face along d.
    hit = np.isfinite(t)
    axis = np.where(use_near, ax_near, ax_far)
    d_ax = d[rows, axis]
    sign = np.where(use_near, -np.sign(d_ax), np.sign(d_ax))
    n = np.zeros_like(o)
    n[rows[hit], axis[hit]] = sign[hit]
    part = (2 * axis + (sign < 0)).astype(np.int8)
    return t, n, np.where(hit, part, 0).astype(np.int8)


def box_uv(p: np.ndarray, bmin, bmax, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(bmin, dtype=np.float64)
    hi = np.asarray(bmax, dtype=np.float64)
    s = np.clip((p - lo) / (hi - lo), 0.0, 1.0)
    sx, sy, sz = s[:, 0], s[:, 1], s[:, 2]
    u = np.select(
        [
            part == BOX_XPOS,
            part == BOX_XNEG,
            part == BOX_YPOS,
            part == BOX_YNEG,
            part == BOX_ZPOS,
            part == BOX_ZNEG,
        ],
        [1.0 - sz, sz, sx, sx, sx, 1.0 - sx],
    )
    v = np.select(
        [
            part == BOX_XPOS,
            part == BOX_XNEG,
            part == BOX_YPOS,
            part == BOX_YNEG,
            part == BOX_ZPOS,
            part == BOX_ZNEG,
        ],
        [sy, sy, 1.0 - sz, sz, sy, sy],
    )
    return u, v


def _model(p, capped):
    return Box.model_construct(min=tuple(p[:3]), max=tuple(p[3:6]))


def _pack(p):
    p0 = np.zeros((len(p), 4))
    p1 = np.zeros((len(p), 4))
    p0[:, :3], p1[:, :3] = p[:, :3], p[:, 3:6]
    return p0, p1


def _bounding_sphere(p):
    lo, hi = np.asarray(p["min"], dtype=np.float64), np.asarray(p["max"], dtype=np.float64)
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2


def _bulk_rows(cols, n):
    if not np.all(cols["min"] < cols["max"]):
        return None
    params = np.zeros((n, 6))
    params[:, :3], params[:, 3:6] = cols["min"], cols["max"]
    return params, np.zeros(n, dtype=np.uint8)


SHAPE = Shape(
    name="box",
    model_class=Box,
    kernel="shapes/box.cl",
    cl_uv=True,
    to_row=lambda o: ([*o.min, *o.max], 0),
    from_row=_model,
    bounds=lambda p: (p[:, :3], p[:, 3:6]),
    pack=_pack,
    defaults={"min": (-1.0, -1.0, -1.0), "max": (1.0, 1.0, 1.0)},
    ref_params=lambda v, capped: {"min": tuple(v[:3]), "max": tuple(v[3:6])},
    closed=lambda p: True,
    intersect=lambda o, d, p, t_min: box(o, d, p["min"], p["max"], t_min),
    uv=lambda q, p, part: box_uv(q, p["min"], p["max"], part),
    bounding_sphere=_bounding_sphere,
    pov=lambda s, num, vec: ("box", f"{vec(s.min)}, {vec(s.max)}"),
    course_name="cube",
    course_unit={"type": "box", "min": [-0.5, -0.5, -0.5], "max": [0.5, 0.5, 0.5]},
    bulk_fields={"min": ("vec3", (-1.0, -1.0, -1.0)), "max": ("vec3", (1.0, 1.0, 1.0))},
    bulk_rows=_bulk_rows,
)
