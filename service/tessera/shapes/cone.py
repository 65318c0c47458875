"""The cone: base disc of radius ``r`` at ``y0``, apex at ``y1``, closed when ``capped``;
kernel side: kernels/shapes/cone.cl. Row layout, packing, bounds and (u, v) as the
cylinder's."""

from __future__ import annotations

from typing import Literal

import numpy as np

from . import cylinder as _cyl
from ._num import PART_CAP_BOTTOM, PART_SIDE, caps, pick, stable_roots
from .spec import Shape


class Cone(_cyl.Cylinder):
    type: Literal["cone"] = "cone"  # type: ignore[assignment]


def _cone_residual(o, d, k2, y1, t):
    """(c', b') of the cone quadratic restarted at o + t d: F(o + t d) and half its slope."""
    px = o[:, 0] + t * d[:, 0]
    pz = o[:, 2] + t * d[:, 2]
    h = y1 - (o[:, 1] + t * d[:, 1])
    return px * px + pz * pz - k2 * h * h, px * d[:, 0] + pz * d[:, 2] + k2 * h * d[:, 1]


def _cone_newton(o, d, k2, y1, t):
    """One Newton step t + s, s = -c' / (2 b'), kept only where it lowers |F|
    (near tangency b' ~ 0 and the step is not to be trusted)."""
    fin = np.isfinite(t)
    tt = np.where(fin, t, 0.0)
    c, b = _cone_residual(o, d, k2, y1, tt)
    t_new = tt + np.where(b != 0, -c / np.where(b != 0, 2 * b, 1.0), 0.0)
    c_new, _ = _cone_residual(o, d, k2, y1, t_new)
    return np.where(fin & (np.abs(c_new) < np.abs(c)), t_new, t)


def cone(o, d, radius, y0, y1, capped=True, t_min=0.0):
    """Cone: base disc of ``radius`` at y0, apex at y1; x^2 + z^2 = (k (y1 - y))^2."""
    r = float(radius)
    n_rays = len(o)
    k2 = (r / (y1 - y0)) ** 2
    # With s = y1 - y along the ray (s = h0 - t dy):
    #   (dx^2 + dz^2 - k^2 dy^2) t^2 + 2 (ox dx + oz dz + k^2 h0 dy) t + (ox^2 + oz^2 - k^2 h0^2) = 0
    h0 = y1 - o[:, 1]
    dy = d[:, 1]
    a = d[:, 0] ** 2 + d[:, 2] ** 2 - k2 * dy * dy
    b = o[:, 0] * d[:, 0] + o[:, 2] * d[:, 2] + k2 * h0 * dy
    c = o[:, 0] ** 2 + o[:, 2] ** 2 - k2 * h0 * h0
    disc = b * b - a * c
    quad = a != 0
    t0, t1 = stable_roots(a, b, c, disc)
    # Ray parallel to a generator (a == 0): one root of the linear equation 2 b t + c = 0.
    with np.errstate(divide="ignore", invalid="ignore"):
        t_lin = np.where(b != 0, -c / np.where(b != 0, 2 * b, 1.0), np.inf)
    ok_q = quad & (disc >= 0)
    r0 = np.where(quad, np.where(ok_q, t0, np.inf), t_lin)
    r1 = np.where(quad, np.where(ok_q, t1, np.inf), np.inf)
    # b^2 - a c cancels for far origins (no geometric form as for spheres): polish each
    # root by two Newton steps on the quadratic restarted at the root, o' = o + t d.
    for _ in range(2):
        r0 = _cone_newton(o, d, k2, y1, r0)
        r1 = _cone_newton(o, d, k2, y1, r1)
    cands = []
    for tr in (r0, r1):
        fin = np.isfinite(tr)
        y = o[:, 1] + np.where(fin, tr, 0.0) * dy
        good = fin & (tr > t_min) & (y >= y0) & (y <= y1)
        cands.append((np.where(good, tr, np.inf), PART_SIDE))
    if capped:
        cands += caps(o, d, r, (y0,), (PART_CAP_BOTTOM,), t_min)
    t, kk = pick(cands, n_rays)
    part = np.array([c[1] for c in cands], dtype=np.int8)[kk]
    # Normals: gradient (x, k^2 (y1 - y), z) on the side, +y at the apex, -y on the base.
    hit = np.isfinite(t)
    p = o + np.where(hit, t, 0.0)[:, None] * d
    n = np.zeros_like(o)
    side = hit & (part == PART_SIDE)
    g = np.stack([p[side, 0], k2 * (y1 - p[side, 1]), p[side, 2]], axis=1)
    gl = np.linalg.norm(g, axis=1)
    apex = gl == 0
    g[apex] = (0.0, 1.0, 0.0)
    gl[apex] = 1.0
    n[side] = g / gl[:, None]
    n[hit & (part == PART_CAP_BOTTOM), 1] = -1.0
    return t, n, np.where(hit, part, 0).astype(np.int8)


def _model(p, capped):
    return Cone.model_construct(radius=p[0], y0=p[1], y1=p[2], capped=capped)


def _pov(s, num, vec):
    body = f"<0, {num(s.y0)}, 0>, {num(s.radius)}, <0, {num(s.y1)}, 0>, 0"
    return "cone", body + ("" if s.capped else " open")


SHAPE = Shape(
    name="cone",
    model_class=Cone,
    kernel="shapes/cone.cl",
    kernel_deps=("shapes/cylinder.cl",),  # its caps and (u, v)
    cl_uv=True,
    to_row=_cyl.row,
    from_row=_model,
    bounds=_cyl.bounds,
    pack=_cyl.pack,
    capped_flag=True,
    defaults=dict(_cyl.DEFAULTS),
    ref_params=_cyl.ref_params,
    closed=lambda p: bool(p["capped"]),
    intersect=lambda o, d, p, t_min: cone(o, d, p["radius"], p["y0"], p["y1"], p["capped"], t_min),
    uv=_cyl.uv,
    bounding_sphere=_cyl.bounding_sphere,
    pov=_pov,
    course_name="cone",
    course_unit={"type": "cone", "radius": 0.5, "y0": -0.5, "y1": 0.5, "capped": True},
    bulk_fields=_cyl.BULK_FIELDS,
    bulk_rows=_cyl.bulk_rows,
)
