"""Kernel intersection routines against analytic answers, on every OpenCL device.

Each scene holds one shape (camera at EYE, looking at the origin); rays are traced by
``DeviceRunner.probe_rays``, which returns the nearest hit's world ``t`` (``inf`` on a
miss) and unit normal, through the same compiled arrays and the same ``scene_intersect``
as a render (of the generic variant: one build for all of them).

Oracles, never the kernels' own output:

* hand-derived cases (the arithmetic is in the comment of each case): hits at known
  ``t`` and normal, misses, tangent rays, rays starting inside (the exit hit), caps and
  rims, grazing rays, rays parallel to the axes, transformed shapes;
* random rays against an independent float64 solution: a closed form written here for
  the sphere and the ellipsoid (a transformed sphere), and the float64 reference
  renderer's object-space routines (``tessera.reference.intersect_shape``, which shares
  no code with the kernels) under the inverse transform built here for the others.

Tolerances (float32 kernels): the scenes span L = 10 units (camera 12 from the origin,
shapes a few units across), and float32 carries ~6e-8 relative, so positions are good to
~1e-6 L.  We allow ``t`` an error of 1e-5 * max(L, t) and unit normals 1e-5 * L / r
(r the local radius of curvature, >= 0.5 here: 2e-4).  A ray that only grazes a surface
(a tangent, an edge, a rim) may be classified either way by any float renderer; the
hand-written cases keep such rays 1e-3 (or more) inside or outside the surface, and the
random-ray check accepts a disagreement only where the float64 answer itself changes
when the origin moves by 1e-4 (see ``_ambiguous``).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np
import pytest
from tessera.reference import intersect_shape
from tessera.scene.compile import RenderOptions, compile_scene
from tessera.scene.parse import parse_scene

EYE = (0.3, 2.0, 12.0)
L = 10.0  # length scale of the scenes
T_RTOL = 1e-5  # t: 1e-5 * max(L, t)
N_TOL = 2e-4  # unit normals: 1e-5 * L / r for r >= 0.5
GENERIC = RenderOptions(specialize=False)
EPS_IN = 1e-5 * L  # input error a float32 kernel may have (random-ray test)
SQ5 = math.sqrt(5.0)


def t_tol(t: float) -> float:
    return T_RTOL * max(L, abs(t))


def _scene(obj: dict):
    return parse_scene({"camera": {"eye": list(EYE), "look_at": [0, 0, 0]}, "objects": [obj]})


def one_shape_scene(obj: dict):
    """The one-shape scene compiled for the generic (all-features) variant: one kernel
    build serves every test here (the specialised variants run the same intersection
    source; test_features.py shows their images are bit-identical to the generic's)."""
    return compile_scene(_scene(obj), options=GENERIC)


def features_of(obj: dict):
    """The specialised variant's features for the one-shape scene (host only, no build)."""
    return compile_scene(_scene(obj)).features


@dataclass(frozen=True)
class Case:
    """One ray: origin, direction (need not be unit: t is in units of |d|), expectation.

    ``t`` None means a miss.  ``maybe``: an exactly tangent ray, a hit or a miss are both
    right; a hit must then lie within ``loose`` of ``t`` with its normal within ``loose``.
    ``signed``: False where the surface is two-sided (planes), normal checked up to sign.
    """

    name: str
    o: tuple
    d: tuple
    t: float | None
    n: tuple | None = None
    maybe: bool = False
    loose: float = 0.0
    signed: bool = True
    ntol: float = N_TOL  # 1e-5 * L / r: larger where the local radius r is small


def unit(*v) -> tuple:
    a = np.asarray(v, dtype=np.float64)
    return tuple(a / np.linalg.norm(a))


def check_cases(runner, cs, cases: list[Case]) -> None:
    o = np.array([c.o for c in cases], dtype=np.float64)
    d = np.array([c.d for c in cases], dtype=np.float64)
    t, n = runner.probe_rays(cs, o, d)
    bad = []
    for c, ti, ni in zip(cases, t, n, strict=True):
        got = f"got t={ti:.9g} n={np.round(ni, 6).tolist()}"
        if c.t is None:
            if np.isfinite(ti):
                bad.append(f"{c.name}: expected a miss, {got}")
            continue
        if not np.isfinite(ti):
            if not c.maybe:
                bad.append(f"{c.name}: expected t={c.t:.9g}, got a miss")
            continue
        ttol = c.loose if c.maybe else t_tol(c.t)
        ntol = c.loose if c.maybe else c.ntol
        if abs(ti - c.t) > ttol:
            bad.append(f"{c.name}: expected t={c.t:.9g} (+-{ttol:.2g}), {got}")
        if c.n is not None:
            want = np.asarray(c.n, dtype=np.float64)
            err = np.abs(ni - want).max()
            if not c.signed:
                err = min(err, np.abs(ni + want).max())
            if err > ntol:
                bad.append(
                    f"{c.name}: expected n={np.round(want, 6).tolist()} (+-{ntol:.2g}), {got}"
                )
    assert not bad, "\n".join(bad)


# --------------------------------------------------------------------------- sphere
# Centre C = (0.5, -0.25, 0.3), radius R = 1.5.
C = (0.5, -0.25, 0.3)
R = 1.5


def _c(dx, dy, dz):
    return (C[0] + dx, C[1] + dy, C[2] + dz)


SPHERE_CASES = [
    # From 10 in front along +z: surface at C.z - R, t = 10 - 1.5.
    Case("head-on", _c(0, 0, -10), (0, 0, 1), 8.5, (0, 0, -1)),
    # Same ray, direction of length 2: t halves.
    Case("non-unit direction", _c(0, 0, -10), (0, 0, 2), 4.25, (0, 0, -1)),
    # Offset 0.9 in x: z = -sqrt(2.25 - 0.81) = -1.2, t = 8.8, n = (0.9, 0, -1.2) / 1.5.
    Case("off-centre", _c(0.9, 0, -10), (0, 0, 1), 8.8, (0.6, 0, -0.8)),
    # Rays parallel to each axis from 6 away, both senses: t = 6 - 1.5, n = -d.
    *[
        Case(
            f"axis {s}{ax}",
            _c(*(-6 * s * e for e in np.eye(3)[i])),
            tuple(s * np.eye(3)[i]),
            4.5,
            tuple(-s * np.eye(3)[i]),
        )
        for i, ax in enumerate("xyz")
        for s in (1, -1)
    ],
    # Inside: from the centre the exit is at R along the ray, n = d.
    Case("inside from centre", C, (1, 0, 0), 1.5, (1, 0, 0)),
    # Inside, offset 0.9 in y, along +z: exit at z = +1.2, n = (0, 0.6, 0.8).
    Case("inside off-centre", _c(0, 0.9, 0), (0, 0, 1), 1.2, (0, 0.6, 0.8)),
    # Near-tangent: x offset R - 0.01, z = -sqrt(2.25 - 1.49^2) = -sqrt(0.0299).
    Case(
        "near tangent, inside",
        _c(R - 0.01, 0, -10),
        (0, 0, 1),
        10 - math.sqrt(0.0299),
        (1.49 / 1.5, 0, -math.sqrt(0.0299) / 1.5),
    ),
    Case("near tangent, outside", _c(R + 1e-3, 0, -10), (0, 0, 1), None),
    # Exactly tangent at x = R (double root, t = 10): either answer is right; a hit must
    # be near the tangent point (float32 moves the root by ~sqrt(2 R 1e-6 L) ~ 5e-3).
    Case("tangent", _c(R, 0, -10), (0, 0, 1), 10.0, (1, 0, 0), maybe=True, loose=0.05),
    Case("beside", _c(0, 1.6, -10), (0, 0, 1), None),
    Case("behind the ray", _c(0, 0, 5), (0, 0, 1), None),
    Case("pointing away", _c(0, 0, -5), (0, 0, -1), None),
]


def test_sphere(cl_device):
    obj = {"type": "sphere", "center": list(C), "radius": R}
    f = features_of(obj)
    assert f.has_sphere and not f.has_box and not f.transforms  # baked: a world-space sphere
    cs = one_shape_scene(obj)
    check_cases(cl_device, cs, SPHERE_CASES)


# --------------------------------------------------------------------------- box
# min (-1, -0.5, -2), max (2, 1.5, 1): centre (0.5, 0.5, -0.5), half sizes (1.5, 1, 1.5).
BOX = {"type": "box", "min": [-1, -0.5, -2], "max": [2, 1.5, 1]}
BOX_CASES = [
    # Axis-parallel rays at the centre from 6.5 units out: t = 6.5 - half size... written
    # out: from x = -6, face x = -1 at t = 5; from x = 7, face x = 2 at t = 5; and so on.
    Case("-x face", (-6, 0.5, -0.5), (1, 0, 0), 5.0, (-1, 0, 0)),
    Case("+x face", (7, 0.5, -0.5), (-1, 0, 0), 5.0, (1, 0, 0)),
    Case("-y face", (0.5, -5.5, -0.5), (0, 1, 0), 5.0, (0, -1, 0)),
    Case("+y face", (0.5, 6.5, -0.5), (0, -1, 0), 5.0, (0, 1, 0)),
    Case("-z face", (0.5, 0.5, -7), (0, 0, 1), 5.0, (0, 0, -1)),
    Case("+z face", (0.5, 0.5, 6), (0, 0, -1), 5.0, (0, 0, 1)),
    # Oblique, d = (1, 0.2, 0) from x = -3: x = -1 at t = 2, y = 0.9 (inside the face).
    Case("oblique -x", (-3, 0.5, -0.5), (1, 0.2, 0), 2.0, (-1, 0, 0)),
    # d = (0.3, -1, 0.2) from y = 5: y = 1.5 at t = 3.5, x = 1.55, z = 0.2 (on the face).
    Case("oblique +y", (0.5, 5, -0.5), (0.3, -1, 0.2), 3.5, (0, 1, 0)),
    # Inside from the centre: the exit face.
    Case("inside +x", (0.5, 0.5, -0.5), (1, 0, 0), 1.5, (1, 0, 0)),
    Case("inside -z", (0.5, 0.5, -0.5), (0, 0, -1), 1.5, (0, 0, -1)),
    # Inside along (1, 1, 0): x exits at t = 1.5, y at t = 1: the +y face first.
    Case("inside diagonal", (0.5, 0.5, -0.5), (1, 1, 0), 1.0, (0, 1, 0)),
    # Grazing: parallel to the top face y = 1.5, 1e-3 below it (hits x = -1) and above.
    Case("grazing under top", (-6, 1.5 - 1e-3, -0.5), (1, 0, 0), 5.0, (-1, 0, 0)),
    Case("grazing over top", (-6, 1.5 + 1e-3, -0.5), (1, 0, 0), None),
    # Near an edge: 1e-3 inside the edge x = -1, y = 1.5 going down: the top face.
    Case("near edge", (-1 + 1e-3, 6, -0.5), (0, -1, 0), 4.5, (0, 1, 0)),
    Case("past edge", (-1 - 1e-3, 6, -0.5), (0, -1, 0), None),
    Case("behind", (-6, 0.5, -0.5), (-1, 0, 0), None),
    Case("beside", (-6, 0.5, 1.2), (1, 0, 0), None),
    # d = (1, 0, 1) from (-6, 0.5, -9): inside the x slab for t in [5, 8], the z slab for
    # t in [7, 10]: overlap [7, 8], entered through the -z face at t = 7.
    Case("slab overlap", (-6, 0.5, -9), (1, 0, 1), 7.0, (0, 0, -1)),
    # d = (1, 0, 1) from (-6, 0.5, -12): x in t [5, 8], z in t [10, 13]: no overlap.
    Case("slab miss", (-6, 0.5, -12), (1, 0, 1), None),
]


def test_box(cl_device):
    f = features_of(BOX)
    assert f.has_box and not f.has_sphere
    cs = one_shape_scene(BOX)
    check_cases(cl_device, cs, BOX_CASES)


# --------------------------------------------------------------------------- cylinder
# radius 0.8, y0 = -1, y1 = 1.5.
CYL = {"type": "cylinder", "radius": 0.8, "y0": -1, "y1": 1.5}
CYL_BOTH = [
    # Side from +x at y = 0.2: t = 6 - 0.8.
    Case("side +x", (6, 0.2, 0), (-1, 0, 0), 5.2, (1, 0, 0)),
    Case("side -z", (0, 0.2, -6), (0, 0, 1), 5.2, (0, 0, -1)),
    # x = 0.48: z = -sqrt(0.64 - 0.2304) = -0.64, t = 5.36, n = (0.48, 0, -0.64) / 0.8.
    Case("side off-axis", (0.48, 0, -6), (0, 0, 1), 5.36, (0.6, 0, -0.8)),
    # Tangent region: x = 0.79 hits at z = -sqrt(0.64 - 0.6241) = -sqrt(0.0159).
    Case(
        "near tangent",
        (0.79, 0.3, -6),
        (0, 0, 1),
        6 - math.sqrt(0.0159),
        (0.79 / 0.8, 0, -math.sqrt(0.0159) / 0.8),
    ),
    Case("tangent outside", (0.801, 0.3, -6), (0, 0, 1), None),
    # Horizontal just under / over the top rim y1 = 1.5: side at t = 5.2, or nothing.
    Case("under the top rim", (6, 1.5 - 1e-3, 0), (-1, 0, 0), 5.2, (1, 0, 0)),
    Case("over the top rim", (6, 1.5 + 1e-3, 0), (-1, 0, 0), None),
    Case("under the bottom rim", (6, -1 - 1e-3, 0), (-1, 0, 0), None),
    # Parallel to the axis outside the radius: nothing, capped or not.
    Case("axis-parallel outside", (1.0, 6, 0), (0, -1, 0), None),
    Case("vertical just outside the rim", (0.8 + 1e-3, 6, 0), (0, -1, 0), None),
    # Inside, horizontal: the side at the radius.
    Case("inside to side", (0, 0, 0), (1, 0, 0), 0.8, (1, 0, 0)),
]
CYL_CAPPED = [
    # Top cap from above at (0.3, ., 0.1): y = 1.5 at t = 6 - 1.5.
    Case("top cap", (0.3, 6, 0.1), (0, -1, 0), 4.5, (0, 1, 0)),
    Case("bottom cap", (0.3, -6, 0.1), (0, 1, 0), 5.0, (0, -1, 0)),
    # Rim: 1e-3 inside the cap's edge still hits the cap.
    Case("cap inside the rim", (0.8 - 1e-3, 6, 0), (0, -1, 0), 4.5, (0, 1, 0)),
    # Down at d = (0.2, -1, 0) from (0, 3.5, 0): y = 1.5 at t = 2, x = 0.4: the cap.
    Case("oblique into top", (0, 3.5, 0), (0.2, -1, 0), 2.0, (0, 1, 0)),
    # Inside along +y / -y: the caps from within.
    Case("inside to top cap", (0, 0, 0), (0, 1, 0), 1.5, (0, 1, 0)),
    Case("inside to bottom cap", (0.2, 0, 0.1), (0, -1, 0), 1.0, (0, -1, 0)),
]
CYL_OPEN = [
    # Open ends: down the axis passes straight through (no side hit for a ray parallel
    # to the axis inside the radius).
    Case("down the open tube", (0.3, 6, 0.1), (0, -1, 0), None),
    Case("vertical inside the rim", (0.8 - 1e-3, 6, 0), (0, -1, 0), None),
    # d = (0.2, -1, 0) from (0, 3.5, 0) enters the open top (x = 0.4 at y = 1.5) and
    # meets the inner wall x = 0.8 at t = 4 (y = -0.5); the outward normal is +x.
    Case("oblique onto the inner wall", (0, 3.5, 0), (0.2, -1, 0), 4.0, (1, 0, 0)),
    # d = (0.2, -1, 0) from (0, 2.5, 0): x = 0.8 at t = 4, y = -1.5 < y0: out through
    # the open bottom first (x = 0.7 at y = -1).
    Case("through both open ends", (0, 2.5, 0), (0.2, -1, 0), None),
    Case("inside along the axis", (0, 0, 0), (0, 1, 0), None),
]


@pytest.mark.parametrize("capped", [True, False], ids=["capped", "open"])
def test_cylinder(cl_device, capped):
    f = features_of({**CYL, "capped": capped})
    assert f.has_cylinder and not f.has_cone
    cs = one_shape_scene({**CYL, "capped": capped})
    check_cases(cl_device, cs, CYL_BOTH + (CYL_CAPPED if capped else CYL_OPEN))


# --------------------------------------------------------------------------- cone
# radius 1.2 at y0 = -0.5, apex at y1 = 1.9: k = 1.2 / 2.4 = 0.5, surface radius at
# height y: 0.5 (1.9 - y); outward normal along (x, k^2 (1.9 - y), z) = (x, (1.9 - y)/4, z).
CONE = {"type": "cone", "radius": 1.2, "y0": -0.5, "y1": 1.9}
N_SIDE_X = unit(2, 1, 0)  # at (x, y, 0) on the side x = (1.9 - y) / 2: n ~ (x, x / 2, 0)
CONE_BOTH = [
    # y = 0.3: surface radius 0.8, t = 6 - 0.8, n = (0.8, 0.4, 0) ~ (2, 1, 0).
    Case("side +x", (6, 0.3, 0), (-1, 0, 0), 5.2, N_SIDE_X),
    Case("side -z", (0, 0.3, -6), (0, 0, 1), 5.2, unit(0, 1, -2)),
    # Oblique, along (-1, 0.1, 0) from (6, 0, 0): 6 - t = 0.5 (1.9 - 0.1 t) -> t = 5.05/0.95
    # (y = 0.53, inside [y0, y1]).
    Case("oblique side", (6, 0, 0), (-1, 0.1, 0), 5.05 / 0.95, unit(2, 1, 0)),
    # The double cone's upper nappe above the apex is not part of the shape.
    Case("above the apex", (6, 2.5, 0), (-1, 0, 0), None),
    Case("beside", (6, 0.3, 2), (-1, 0, 0), None),
    # Close under the apex (y = 1.89, surface radius 0.005): still the side at t = 6 -
    # 0.005, n ~ (2, 1, 0); the normal's tolerance grows as 1 / r (1e-5 L / 0.005 = 0.02).
    # Float32 positions (~1e-6 L) allow an error of ~1e-5 in t here: the bound is 1e-4.
    Case("near the apex", (6, 1.89, 0), (-1, 0, 0), 5.995, unit(2, 1, 0), ntol=0.02),
    # The same from 50 away (t tolerance 1e-5 * 50); and 0.1 under the apex (r = 0.05).
    # (Spheres and cylinders of radius 0.005 seen from 200 away are good to 1e-5 in t.)
    Case("near the apex, from afar", (50, 1.89, 0), (-1, 0, 0), 49.995, unit(2, 1, 0), ntol=0.1),
    Case("under the apex, from afar", (50, 1.8, 0), (-1, 0, 0), 49.95, unit(2, 1, 0), ntol=0.01),
    # Inside, along +x at y = 0: surface radius 0.95.
    Case("inside to side", (0, 0, 0), (1, 0, 0), 0.95, N_SIDE_X),
    Case("outside the base rim", (1.2 + 1e-3, -6, 0), (0, 1, 0), None),
    # Horizontal just under the base (y0 - 1e-3): nothing.
    Case("under the base", (6, -0.5 - 1e-3, 0), (-1, 0, 0), None),
    # Just over the base: side at radius 0.5 (2.4 - 1e-3) = 1.2 - 5e-4.
    Case("over the base rim", (6, -0.5 + 1e-3, 0), (-1, 0, 0), 6 - 1.2 + 5e-4, N_SIDE_X),
]
CONE_CAPPED = [
    # Base from below at (0.2, ., 0.3): y = -0.5 at t = 5.5.
    Case("base cap", (0.2, -6, 0.3), (0, 1, 0), 5.5, (0, -1, 0)),
    Case("base inside the rim", (1.2 - 1e-3, -6, 0), (0, 1, 0), 5.5, (0, -1, 0)),
    # Parallel to a generator (a = dx^2 + dz^2 - k^2 dy^2 = 1 - 1 = 0, the linear case):
    # d = (1, 2, 0) from (-0.9, -1.5, 0) crosses y0 at t = 0.5 (x = -0.4): the base.
    Case("generator-parallel, base", (-0.9, -1.5, 0), (1, 2, 0), 0.5, (0, -1, 0)),
    Case("inside to base", (0, 0, 0), (0, -1, 0), 0.5, (0, -1, 0)),
]
CONE_OPEN = [
    # Through the open base, up inside to the wall: sqrt(0.2^2 + 0.3^2) = 0.5 (1.9 - y)
    # -> y = 1.9 - 2 sqrt(0.13); t = y + 6; n ~ (0.2, (1.9 - y)/4, 0.3).
    Case(
        "through the open base",
        (0.2, -6, 0.3),
        (0, 1, 0),
        7.9 - 2 * math.sqrt(0.13),
        unit(0.2, math.sqrt(0.13) / 2, 0.3),
    ),
    # The linear case again: past the open base, the side where -0.9 + t = 0.5 (1.9 -
    # (-1.5 + 2 t)) = 1.7 - t -> t = 1.3 (x = 0.4, y = 1.1), n ~ (0.4, 0.2, 0).
    Case("generator-parallel, side", (-0.9, -1.5, 0), (1, 2, 0), 1.3, N_SIDE_X),
    Case("inside out of the base", (0, 0, 0), (0, -1, 0), None),
]


@pytest.mark.parametrize("capped", [True, False], ids=["capped", "open"])
def test_cone(cl_device, capped):
    f = features_of({**CONE, "capped": capped})
    assert f.has_cone and not f.has_cylinder
    cs = one_shape_scene({**CONE, "capped": capped})
    check_cases(cl_device, cs, CONE_BOTH + (CONE_CAPPED if capped else CONE_OPEN))


# --------------------------------------------------------------------------- plane
PLANE_CASES = [
    # y = -1 (normal given as (0, 2, 0)): from y = 5 down, t = 6; two-sided.
    Case("from above", (0.3, 5, 0.2), (0, -1, 0), 6.0, (0, 1, 0), signed=False),
    Case("from below", (0, -4, 0), (0, 1, 0), 3.0, (0, 1, 0), signed=False),
    # d = (1, -1, 0) from y = 1: y = -1 at t = 2.
    Case("oblique", (0, 1, 0), (1, -1, 0), 2.0, (0, 1, 0), signed=False),
    # Grazing: d = (1, -1e-3, 0) from y = 0 meets y = -1 at t = 1000.
    Case("grazing", (0, 0, 0), (1, -1e-3, 0), 1000.0, (0, 1, 0), signed=False),
    Case("parallel above", (0, 1, 0), (1, 0, 0), None),
    Case("parallel below", (0, -3, 0), (0, 0, 1), None),
    Case("pointing away", (0, 1, 0), (0, 1, 0), None),
]


def test_plane(cl_device):
    cs = one_shape_scene({"type": "plane", "point": [0, -1, 0], "normal": [0, 2, 0]})
    assert cs.stats["planes"] == 1
    check_cases(cl_device, cs, PLANE_CASES)


def test_oblique_plane(cl_device):
    # Through (1, 2, 3) with normal (1, 2, 2) / 3: distance from the origin n.p = 11/3.
    cs = one_shape_scene({"type": "plane", "point": [1, 2, 3], "normal": [1, 2, 2]})
    n = (1 / 3, 2 / 3, 2 / 3)
    check_cases(
        cl_device,
        cs,
        [
            Case("along the normal", (0, 0, 0), n, 11 / 3, n, signed=False),
            # Along +x from the origin: x = n.p / n.x = 11.
            Case("along x", (0, 0, 0), (1, 0, 0), 11.0, n, signed=False),
            Case("away", (0, 0, 0), (-1, 0, 0), None),
        ],
    )


# --------------------------------------------------------------------------- transforms


def test_similarity_sphere(cl_device):
    # Unit sphere, scaled by 2, rotated (any axis: a sphere), moved to (1, 2, -1):
    # the sphere of radius 2 at (1, 2, -1).
    cs = one_shape_scene(
        {
            "type": "sphere",
            "transform": [
                {"scale": 2},
                {"rotate": {"axis": [1, 1, 0], "angle": 30}},
                {"translate": [1, 2, -1]},
            ],
        }
    )
    c = np.array([1.0, 2.0, -1.0])
    cases = [
        Case(f"axis {i}{s}", tuple(c - 6 * s * e), tuple(s * e), 4.0, tuple(-s * e))
        for i, e in enumerate(np.eye(3))
        for s in (1, -1)
    ]
    cases.append(Case("inside", tuple(c), (0, 0, 1), 2.0, (0, 0, 1)))
    check_cases(cl_device, cs, cases)


def test_nonuniform_scale_normal(cl_device):
    # Unit sphere scaled by (3, 1, 1): the ellipsoid x^2/9 + y^2 + z^2 = 1.  Down at
    # x = 1.5: y = sqrt(1 - 1/4) = sqrt(3)/2, t = 5 - sqrt(3)/2.  The normal is the
    # gradient (2x/9, 2y, 0) ~ (1/6, sqrt(3)/2, 0) (inverse transpose), not the scaled
    # object normal (1.5, 0.866, 0) ~ (x, y, 0) that a plain transform would give.
    obj = {"type": "sphere", "transform": [{"scale": [3, 1, 1]}]}
    assert features_of(obj).transforms  # not baked: the kernel's object-space path
    cs = one_shape_scene(obj)
    h = math.sqrt(3) / 2
    check_cases(
        cl_device,
        cs,
        [
            Case("down at x = 1.5", (1.5, 5, 0), (0, -1, 0), 5 - h, unit(1 / 6, h, 0)),
            # Along -x at the centre: x = 3 at t = 3.
            Case("long axis", (6, 0, 0), (-1, 0, 0), 3.0, (1, 0, 0)),
            Case("inside along x", (0, 0, 0), (-1, 0, 0), 3.0, (-1, 0, 0)),
            # x = 2.99 is inside the long axis, z = 1 + 1e-3 outside the short one.
            Case("beside the short axis", (0, 5, 1 + 1e-3), (0, -1, 0), None),
        ],
    )


def test_group_order_and_rotated_box(cl_device):
    # A group's transform applies after its children's own: scale (3, 1, 1) first, then
    # rotate 90 degrees about z: the long axis ends up along y (semi-axes 1, 3, 1).
    # (The other order would leave it along x.)  Beside it a box (-2, -0.5, -0.5) ..
    # (2, 0.5, 0.5) rotated 90 degrees about z by its own transform, then moved by the
    # group's translate (0, 0, -4): long along y, centred at (0, 0, -4).
    scene = {
        "camera": {"eye": list(EYE), "look_at": [0, 0, 0]},
        "objects": [
            {
                "type": "group",
                "transform": [{"rotate": {"axis": [0, 0, 1], "angle": 90}}],
                "children": [{"type": "sphere", "transform": [{"scale": [3, 1, 1]}]}],
            },
            {
                "type": "group",
                "transform": [{"translate": [0, 0, -4]}],
                "children": [
                    {
                        "type": "box",
                        "min": [-2, -0.5, -0.5],
                        "max": [2, 0.5, 0.5],
                        "transform": [{"rotate": {"axis": [0, 0, 1], "angle": 90}}],
                    }
                ],
            },
        ],
    }
    cs = compile_scene(parse_scene(scene), options=GENERIC)
    check_cases(
        cl_device,
        cs,
        [
            Case("ellipsoid top", (0, 6, 0), (0, -1, 0), 3.0, (0, 1, 0)),
            Case("ellipsoid side", (6, 0, 0), (-1, 0, 0), 5.0, (1, 0, 0)),
            Case("ellipsoid, x = 1.5 is outside", (1.5, 6, 0), (0, -1, 0), None),
            Case("box end", (0, 6, -4), (0, -1, 0), 4.0, (0, 1, 0)),
            Case("box side", (6, 1.5, -4), (-1, 0, 0), 5.5, (1, 0, 0)),
            Case("box front", (0, 1.5, -2), (0, 0, -1), 1.5, (0, 0, 1)),
            Case("box, x = 1 is outside", (1, 6, -4), (0, -1, 0), None),
        ],
    )


def test_elliptic_cylinder_normal(cl_device):
    # Cylinder r = 1 scaled by (2, 1, 0.5): x^2/4 + 4 z^2 = 1.  Along +z at x = 1, y = 0:
    # z = -0.5 sqrt(3/4) = -sqrt(3)/4, t = 6 - sqrt(3)/4; gradient (x/2, 0, 8z) ~
    # (0.5, 0, -2 sqrt(3)).  Top cap y = 1 unchanged by the scale: normal +y.
    cs = one_shape_scene({"type": "cylinder", "transform": [{"scale": [2, 1, 0.5]}]})
    check_cases(
        cl_device,
        cs,
        [
            Case(
                "side", (1, 0, -6), (0, 0, 1), 6 - math.sqrt(3) / 4, unit(0.5, 0, -2 * math.sqrt(3))
            ),
            Case("long axis", (6, 0, 0), (-1, 0, 0), 4.0, (1, 0, 0)),
            Case("cap", (1.5, 5, 0), (0, -1, 0), 4.0, (0, 1, 0)),
            Case("beyond the short axis", (0, 5, 0.5 + 1e-3), (0, -1, 0), None),
        ],
    )


# --------------------------------------------------------------------------- random rays


def rotation(axis, degrees) -> np.ndarray:
    """Rodrigues' rotation matrix (right-handed), written here independently of the model."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    th = math.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * (k @ k)


def affine(ops) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of x -> A x + b for a list of ("s", v) / ("r", axis, deg) / ("t", v) /
    ("m", 3x4), applied in list order."""
    a, b = np.eye(3), np.zeros(3)
    for op in ops:
        if op[0] == "s":
            m, c = np.diag(np.broadcast_to(np.asarray(op[1], dtype=np.float64), (3,))), np.zeros(3)
        elif op[0] == "r":
            m, c = rotation(op[1], op[2]), np.zeros(3)
        elif op[0] == "t":
            m, c = np.eye(3), np.asarray(op[1], dtype=np.float64)
        else:
            mm = np.asarray(op[1], dtype=np.float64)
            m, c = mm[:, :3], mm[:, 3]
        a, b = m @ a, m @ b + c
    return a, b


def to_json(ops) -> list[dict]:
    out = []
    for op in ops:
        if op[0] == "s":
            out.append({"scale": op[1]})
        elif op[0] == "r":
            out.append({"rotate": {"axis": list(op[1]), "angle": op[2]}})
        elif op[0] == "t":
            out.append({"translate": list(op[1])})
        else:
            out.append({"matrix": [list(r) for r in op[1]] + [[0, 0, 0, 1]]})
    return out


def oracle(kind: str, params: dict, ops, o: np.ndarray, d: np.ndarray):
    """float64 nearest hit of world rays with the transformed shape: the ray mapped into
    object space by the inverse affine map (t is preserved), the normal carried back by
    the inverse transpose."""
    a, b = affine(ops)
    ai = np.linalg.inv(a)
    t, n = intersect_shape(kind, params, (o - b) @ ai.T, d @ ai.T)
    nw = n @ ai  # (A^-T n) as rows
    nn = np.linalg.norm(nw, axis=1, keepdims=True)
    return t, np.divide(nw, nn, out=np.zeros_like(nw), where=nn > 0)


def ellipsoid_closed_form(ops, o: np.ndarray, d: np.ndarray):
    """Nearest t > 0 of |A^-1 (o + t d - b)| = 1 (the transformed unit sphere) and the
    normal grad |A^-1 (x - b)|^2 ~ A^-T A^-1 (x - b), in float64."""
    a, b = affine(ops)
    ai = np.linalg.inv(a)
    p, q = (o - b) @ ai.T, d @ ai.T
    qa, qb, qc = (q * q).sum(1), (p * q).sum(1), (p * p).sum(1) - 1
    disc = qb * qb - qa * qc
    s = np.sqrt(np.maximum(disc, 0))
    t0, t1 = (-qb - s) / qa, (-qb + s) / qa
    t = np.where(t0 > 0, t0, t1)
    t = np.where((disc >= 0) & (t > 0), t, np.inf)
    x = p + np.where(np.isfinite(t), t, 0)[:, None] * q
    g = x @ ai  # (A^-T A^-1 (x - b)) as rows
    return t, g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)


def random_rays(n: int, centre, spread: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Origins in a cube of half-size ``spread`` about ``centre`` (some inside the shape,
    most outside), aimed at random points near the centre so most rays hit."""
    rng = np.random.default_rng(seed)
    c = np.asarray(centre, dtype=np.float64)
    o = c + rng.uniform(-spread, spread, (n, 3))
    target = c + rng.uniform(-1.5, 1.5, (n, 3))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # A few rays exactly parallel to each axis (zero direction components).
    k = n // 8
    axes = np.repeat(np.vstack([np.eye(3), -np.eye(3)]), k // 6 + 1, axis=0)[:k]
    d[:k] = axes
    return o, d


def _spread(fn, o: np.ndarray, d: np.ndarray, t_ref: np.ndarray, n_ref: np.ndarray):
    """The float64 answers for the rays moved by the input error the kernel may have
    (origin by EPS_IN along each axis, direction by EPS_IN / L): whether the hit/miss
    class changes (silhouettes, rims, edges: either answer is right), and how far t and
    the normal move (the condition of the problem at that ray, added to the tolerance)."""
    flip = np.zeros(len(o), dtype=bool)
    dt = np.zeros(len(o))
    dn = np.zeros(len(o))
    hit = np.isfinite(t_ref)
    for sign in (1, -1):
        for e in np.eye(3):
            for oo, dd in ((o + sign * EPS_IN * e, d), (o, d + sign * (EPS_IN / L) * e)):
                t2, n2 = fn(oo, dd)
                both = hit & np.isfinite(t2)
                flip |= np.isfinite(t2) != hit
                dt = np.maximum(dt, np.abs(np.where(both, t2 - np.where(hit, t_ref, 0), 0)))
                dn = np.maximum(dn, np.where(both, np.abs(n2 - n_ref).max(axis=1), 0))
    return flip, dt, dn


RANDOM_SHAPES = {
    "sphere": ("sphere", {"center": [0.2, -0.1, 0.3], "radius": 1.3}, []),
    "ellipsoid": (
        "sphere",
        {},
        [("s", (2, 0.5, 1)), ("r", (0, 0, 1), 30), ("r", (1, 1, 0), 20), ("t", (0.5, 0.2, -0.3))],
    ),
    "box": ("box", {"min": [-1, -0.5, -2], "max": [2, 1.5, 1]}, []),
    "box-rotated": (
        "box",
        {"min": [-1, -0.5, -0.7], "max": [0.8, 1.2, 1]},
        [("r", (1, 2, 3), 40), ("t", (0.2, 0, 0))],
    ),
    "box-scaled": ("box", {}, [("s", (1.5, 0.3, 0.8)), ("t", (0.1, -0.2, 0.3))]),
    "cylinder": ("cylinder", {"radius": 0.8, "y0": -1, "y1": 1.5}, []),
    "cylinder-open-sheared": (
        "cylinder",
        {"radius": 0.6, "y0": -1.2, "y1": 1, "capped": False},
        [("m", [[1, 0.4, 0, 0.1], [0, 1, 0, -0.2], [0.2, 0, 1, 0]]), ("r", (1, 0, 0), 60)],
    ),
    "cone": ("cone", {"radius": 1.2, "y0": -0.5, "y1": 1.9}, []),
    "cone-open-flipped": (
        "cone",
        {"radius": 0.9, "y0": -0.8, "y1": 1.0, "capped": False},
        [("r", (0, 0, 1), 180), ("s", (1, 1.5, 0.7)), ("t", (0, 0.3, 0))],
    ),
    "plane": ("plane", {"point": [0, -0.5, 0], "normal": [0.3, 1, -0.2]}, []),
}


@pytest.mark.parametrize("name", RANDOM_SHAPES)
def test_random_rays_against_float64(cl_device, name):
    kind, params, ops = RANDOM_SHAPES[name]
    obj = {"type": kind, **params}
    if ops:
        obj["transform"] = to_json(ops)
    cs = one_shape_scene(obj)
    o, d = random_rays(4000, (0.3, 0.2, 0.0), 4.0, seed=zlib.crc32(name.encode()))
    t, n = cl_device.probe_rays(cs, o, d)

    if name == "ellipsoid":

        def fn(oo, dd):
            return ellipsoid_closed_form(ops, oo, dd)
    elif name == "sphere":

        def fn(oo, dd):
            return ellipsoid_closed_form([("s", params["radius"]), ("t", params["center"])], oo, dd)
    else:

        def fn(oo, dd):
            return oracle(kind, params, ops, oo, dd)

    t_ref, n_ref = fn(o, d)
    # The kernel must give float64's answer for some ray within EPS_IN of the given one
    # (backward error 1e-5 L), up to T_RTOL / N_TOL more.
    amb, dt, dn = _spread(fn, o, d, t_ref, n_ref)
    assert amb.mean() < 0.02, f"{amb.mean():.1%} of the random rays are near an edge"
    hit_ref, hit = np.isfinite(t_ref), np.isfinite(t)
    assert 0.2 < hit_ref.mean() < 0.95, "the rays should mix hits and misses"
    both = hit & hit_ref
    wrong_class = (hit != hit_ref) & ~amb
    terr = np.abs(np.where(both, t - np.where(hit_ref, t_ref, 0), 0))
    wrong_t = both & (terr > T_RTOL * np.maximum(L, np.abs(np.where(hit_ref, t_ref, 0))) + dt)
    nerr = np.abs(n - n_ref).max(axis=1)
    if kind == "plane":
        nerr = np.minimum(nerr, np.abs(n + n_ref).max(axis=1))
    nerr = np.where(both, nerr, 0)
    wrong_n = both & (nerr > N_TOL + dn) & ~wrong_t
    msgs = []
    for label, mask in (("hit/miss", wrong_class), ("t", wrong_t), ("normal", wrong_n)):
        for i in np.flatnonzero(mask)[:5]:
            msgs.append(
                f"{label}: o={o[i].tolist()} d={d[i].tolist()} t={t[i]:.9g} (float64 {t_ref[i]:.9g}, "
                f"moves {dt[i]:.2g}) n={np.round(n[i], 6).tolist()} (float64 "
                f"{np.round(n_ref[i], 6).tolist()}, moves {dn[i]:.2g})"
            )
    assert not msgs, (
        f"{name}: {wrong_class.sum()} hit/miss, {wrong_t.sum()} t, {wrong_n.sum()} normal "
        "errors beyond the float32 tolerance\n" + "\n".join(msgs)
    )
    # The measured accuracy (shown with -s): the worst error relative to its tolerance.
    ok = both & ~amb
    print(
        f"{name}: max |dt| {terr[ok].max():.2e}, max |dn| {nerr[ok].max():.2e}, "
        f"{amb.mean():.2%} near an edge"
    )
