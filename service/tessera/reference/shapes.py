"""Ray-shape intersection in object space, float64, vectorised over rays.

Every function takes ray origins ``o`` and directions ``d`` as ``(n, 3)`` arrays
in the shape's own (untransformed) space and returns, per ray, the nearest hit
parameter ``t > t_min`` (``inf`` on a miss), the unit outward normal at that hit
(zeros on a miss) and an integer ``part`` saying which piece of the surface was
hit (used by texture mapping, see :mod:`.textures`).

Directions need not be unit length: ``t`` is the parameter of ``o + t d``, so a
ray carried into object space by the inverse transform keeps the world ``t``.

Conventions (SCENE_FORMAT.md, "Objects"):

* sphere: ``|p - center| = radius``; closed.
* box: axis-aligned ``[min, max]``; closed.  At an edge or corner (ties between
  slabs) the face of the lowest axis (x, then y, then z) is reported.
* cylinder: ``x^2 + z^2 = r^2`` for ``y0 <= y <= y1``; with ``capped`` the discs
  ``x^2 + z^2 <= r^2`` at ``y = y0`` and ``y = y1`` (all bounds inclusive).  On a
  rim the side is reported (it is listed first among equal ``t``).
* cone: base disc of radius ``r`` at ``y0``, apex at ``y1``:
  ``x^2 + z^2 = (k (y1 - y))^2`` with ``k = r / (y1 - y0)``, ``y0 <= y <= y1``;
  with ``capped`` the base disc.  The normal at the apex is ``+y``.
* plane: ``normal . (p - point) = 0``, infinite and two-sided; a ray parallel to
  the plane (also one lying in it) misses.  The reported normal is the plane's
  own normalised ``normal`` whatever side the ray comes from.

Quadrics use the cancellation-free roots of Ray Tracing Gems ch. 7 (NOTES.md):
the discriminant from the closest-approach vector ``l`` and
``q = -(b + sign(b) sqrt(disc))``, ``t0 = c / q``, ``t1 = q / a``.  A zero
discriminant (tangent ray) counts as a hit.  The cone has no such geometric form
for its discriminant, so its roots are polished by Newton steps on the quadratic
restarted at the root (kept only where they lower the residual); every quadric's
hit points then satisfy the surface equation to ~1e-16 of |origin|.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# Parts of a surface (the ``part`` array).
PART_SIDE = 0  # sphere, plane, cylinder/cone side
PART_CAP_TOP = 1  # cylinder disc at y1
PART_CAP_BOTTOM = 2  # cylinder disc at y0, cone base
# Box faces: 2 * axis + (0 for the + face, 1 for the - face).
BOX_XPOS, BOX_XNEG, BOX_YPOS, BOX_YNEG, BOX_ZPOS, BOX_ZNEG = range(6)

# Shapes that enclose a volume whatever their parameters (cylinders and cones
# are closed only when capped).
CLOSED_SHAPES = ("sphere", "box")

DEFAULTS: dict[str, dict[str, Any]] = {
    "sphere": {"center": (0.0, 0.0, 0.0), "radius": 1.0},
    "box": {"min": (-1.0, -1.0, -1.0), "max": (1.0, 1.0, 1.0)},
    "cylinder": {"radius": 1.0, "y0": -1.0, "y1": 1.0, "capped": True},
    "cone": {"radius": 1.0, "y0": -1.0, "y1": 1.0, "capped": True},
    "plane": {"point": (0.0, 0.0, 0.0), "normal": (0.0, 1.0, 0.0)},
}


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _nearest_of_pair(t0: np.ndarray, t1: np.ndarray, ok: np.ndarray, t_min: float) -> np.ndarray:
    """Smallest of two roots that is > t_min, inf where neither is (or ``ok`` is false)."""
    lo = np.minimum(t0, t1)
    hi = np.maximum(t0, t1)
    t = np.where(lo > t_min, lo, np.where(hi > t_min, hi, np.inf))
    return np.where(ok, t, np.inf)


def _stable_roots(a, b, c, disc):
    """Roots of a t^2 + 2 b t + c with quarter discriminant ``disc`` (>= 0 where used).

    ``q = -(b + sign(b) sqrt(disc))``; ``t0 = c / q``, ``t1 = q / a``.  Where
    ``q == 0`` (then b = disc = 0 and c = 0 for a real root) both roots are 0.
    """
    sq = np.sqrt(np.maximum(disc, 0.0))
    q = -(b + np.where(b >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = np.where(q != 0, c / np.where(q != 0, q, 1.0), 0.0)
        t1 = np.where((q != 0) & (a != 0), q / np.where(a != 0, a, 1.0), t0)
    return t0, t1


def params_of(kind: str, params: Any) -> dict[str, Any]:
    """Shape parameters as a dict with the spec's defaults filled in.

    ``params`` is a dict, a pydantic primitive (Sphere, Box, ...) or None.
    """
    if kind not in DEFAULTS:
        raise ValueError(f"unknown shape kind {kind!r}")
    out = dict(DEFAULTS[kind])
    if params is None:
        return out
    if hasattr(params, "model_dump"):
        params = params.model_dump()
    for key in DEFAULTS[kind]:
        if key in params and params[key] is not None:
            out[key] = params[key]
    return out


# --------------------------------------------------------------------------- sphere


def sphere(o, d, center, radius, t_min=0.0):
    """Sphere ``|p - center| = radius``."""
    c0 = np.asarray(center, dtype=np.float64)
    r = float(radius)
    f = o - c0
    a = _dot(d, d)
    b = _dot(f, d)  # half of the usual b
    c = _dot(f, f) - r * r
    # Closest approach of the ray to the centre: disc = a (r^2 - |l|^2), cancellation-free.
    l_vec = f - (b / a)[:, None] * d
    ll = np.sqrt(_dot(l_vec, l_vec))
    disc = a * (r + ll) * (r - ll)
    t0, t1 = _stable_roots(a, b, c, disc)
    t = _nearest_of_pair(t0, t1, disc >= 0, t_min)
    # Normal at the hit: (p - centre) / r.
    hit = np.isfinite(t)
    n = np.zeros_like(o)
    th = t[hit]
    n[hit] = (f[hit] + th[:, None] * d[hit]) / r
    return t, n, np.zeros(len(o), dtype=np.int8)


# --------------------------------------------------------------------------- box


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


# --------------------------------------------------------------------------- cylinder, cone


def _caps(o, d, radius, heights, parts, t_min):
    """Candidate hits on horizontal discs of ``radius`` at the given heights."""
    out = []
    dy = d[:, 1]
    nz = dy != 0
    safe = np.where(nz, dy, 1.0)
    for yc, part in zip(heights, parts, strict=True):
        t = (yc - o[:, 1]) / safe
        x = o[:, 0] + t * d[:, 0]
        z = o[:, 2] + t * d[:, 2]
        ok = nz & (t > t_min) & (x * x + z * z <= radius * radius)
        out.append((np.where(ok, t, np.inf), part))
    return out


def _pick(cands, n_rays):
    """Nearest candidate: (t, index into cands); ties go to the earlier candidate."""
    ts = np.stack([c[0] for c in cands], axis=1)
    k = np.argmin(ts, axis=1)
    t = ts[np.arange(n_rays), k]
    return t, k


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
    t0, t1 = _stable_roots(a, b, c, disc)
    cands = []
    for tr in (t0, t1):
        tr = np.where(ok, tr, np.inf)
        y = o[:, 1] + np.where(ok, tr, 0.0) * d[:, 1]
        good = ok & (tr > t_min) & (y >= y0) & (y <= y1)
        cands.append((np.where(good, tr, np.inf), PART_SIDE))
    if capped:
        cands += _caps(o, d, r, (y1, y0), (PART_CAP_TOP, PART_CAP_BOTTOM), t_min)
    t, k = _pick(cands, n_rays)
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
    t0, t1 = _stable_roots(a, b, c, disc)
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
        cands += _caps(o, d, r, (y0,), (PART_CAP_BOTTOM,), t_min)
    t, kk = _pick(cands, n_rays)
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


# --------------------------------------------------------------------------- plane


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


# --------------------------------------------------------------------------- dispatch


def intersect_shape_parts(kind: str, params: Any, origins, dirs, t_min: float = 0.0):
    """Nearest hit ``t > t_min`` of each ray with one shape in object space.

    Returns ``(t, normal, part)``: ``t`` (n,) with ``inf`` on a miss, the unit
    outward normal (n, 3) (zeros on a miss), and the part id (n,) int8.
    ``origins``/``dirs`` may be a single (3,) ray or an (n, 3) array.
    """
    p = params_of(kind, params)
    o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
    d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    o, d = np.broadcast_arrays(o, d)
    o = np.ascontiguousarray(o)
    d = np.ascontiguousarray(d)
    if kind == "sphere":
        return sphere(o, d, p["center"], p["radius"], t_min)
    if kind == "box":
        return box(o, d, p["min"], p["max"], t_min)
    if kind == "cylinder":
        return cylinder(o, d, p["radius"], p["y0"], p["y1"], p["capped"], t_min)
    if kind == "cone":
        return cone(o, d, p["radius"], p["y0"], p["y1"], p["capped"], t_min)
    return plane(o, d, p["point"], p["normal"], t_min)


def intersect_shape(kind: str, params: Any, origins, dirs, t_min: float = 0.0):
    """``(t, normal)`` of :func:`intersect_shape_parts` (the analytic-test helper)."""
    t, n, _ = intersect_shape_parts(kind, params, origins, dirs, t_min)
    return t, n


def is_closed(kind: str, params: Any) -> bool:
    """True for shapes with an inside (refraction bends); False for thin sheets."""
    if kind in CLOSED_SHAPES:
        return True
    if kind in ("cylinder", "cone"):
        return bool(params_of(kind, params)["capped"])
    return False
