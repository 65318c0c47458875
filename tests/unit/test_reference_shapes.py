"""Analytic intersection tests for the reference renderer's shapes (object space).

Every expected number is derived by hand in the comment next to it (geometry of
the spec's shapes), never taken from the renderer.  Tolerances: exact
constructions are compared to 1e-12 (a few float64 ulps of O(1) values).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tessera.reference import intersect_shape, intersect_shape_parts
from tessera.reference.shapes import (
    BOX_XNEG,
    BOX_XPOS,
    BOX_YPOS,
    BOX_ZNEG,
    PART_CAP_BOTTOM,
    PART_CAP_TOP,
    PART_SIDE,
)

TOL = 1e-12


def hit1(kind, params, o, d, t_min=0.0):
    t, n, part = intersect_shape_parts(kind, params, o, d, t_min)
    return float(t[0]), n[0], int(part[0])


# --------------------------------------------------------------------------- sphere


@pytest.mark.parametrize(
    "o, d, t_exp, n_exp",
    [
        # Head-on from z = -5: surface at z = -1, t = 4.
        ((0, 0, -5), (0, 0, 1), 4.0, (0, 0, -1)),
        # Non-unit direction: same point at t = 4 / 2.
        ((0, 0, -5), (0, 0, 2), 2.0, (0, 0, -1)),
        # From the centre: exits at radius 1.
        ((0, 0, 0), (1, 0, 0), 1.0, (1, 0, 0)),
        # Off-centre x = 0.6: z = -sqrt(1 - 0.36) = -0.8, t = 4.2.
        ((0.6, 0, -5), (0, 0, 1), 4.2, (0.6, 0, -0.8)),
        # Tangent at x = 1: the double root z = 0, t = 5.
        ((1, 0, -5), (0, 0, 1), 5.0, (1, 0, 0)),
        # Starting on the surface going in: the root 0 is not > 0, the far side t = 2.
        ((0, 0, -1), (0, 0, 1), 2.0, (0, 0, 1)),
    ],
)
def test_sphere_unit(o, d, t_exp, n_exp):
    t, n, part = hit1("sphere", {}, o, d)
    assert t == pytest.approx(t_exp, abs=TOL)
    np.testing.assert_allclose(n, n_exp, atol=TOL)
    assert part == PART_SIDE


@pytest.mark.parametrize(
    "o, d",
    [
        ((1 + 1e-9, 0, -5), (0, 0, 1)),  # just outside the tangent line
        ((0, 0, 5), (0, 0, 1)),  # sphere behind the ray
        ((0, 3, 0), (1, 0, 0)),  # passes above
    ],
)
def test_sphere_miss(o, d):
    t, n = intersect_shape("sphere", {}, o, d)
    assert np.isinf(t[0]) and not n.any()


def test_sphere_center_radius_and_far_origin():
    # Centre (1, 2, 3), radius 2, ray along +z from z = -10: near surface z = 1, t = 11.
    t, n = intersect_shape("sphere", {"center": (1, 2, 3), "radius": 2}, (1, 2, -10), (0, 0, 1))
    assert t[0] == pytest.approx(11.0, abs=TOL)
    np.testing.assert_allclose(n[0], (0, 0, -1), atol=TOL)
    # Origin 1e8 away, radius 1: t = 1e8 - 1 to float64 relative precision (the
    # naive discriminant b^2 - 4ac cancels here; the stable form does not).
    t, _ = intersect_shape("sphere", {}, (0, 0, -1e8), (0, 0, 1))
    assert t[0] == pytest.approx(1e8 - 1, rel=1e-15)
    # Tiny sphere far away: radius 1e-4 at 1e4: t = 1e4 - 1e-4.
    t, _ = intersect_shape("sphere", {"radius": 1e-4}, (0, 0, -1e4), (0, 0, 1))
    assert t[0] == pytest.approx(1e4 - 1e-4, rel=1e-14)


def test_sphere_vectorised_matches_per_ray():
    rng = np.random.default_rng(1)
    o = rng.normal(size=(50, 3)) * 3
    d = rng.normal(size=(50, 3))
    t_all, n_all = intersect_shape("sphere", {}, o, d)
    for i in range(50):
        # Independent root: |o + t d|^2 = 1, smallest positive.
        a, b, c = d[i] @ d[i], 2 * o[i] @ d[i], o[i] @ o[i] - 1
        disc = b * b - 4 * a * c
        roots = (
            sorted([(-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)])
            if disc >= 0
            else []
        )
        pos = [r for r in roots if r > 0]
        if pos:
            assert t_all[i] == pytest.approx(pos[0], rel=1e-10)
        else:
            assert np.isinf(t_all[i])


# --------------------------------------------------------------------------- box


@pytest.mark.parametrize(
    "o, d, t_exp, n_exp, face",
    [
        ((0, 0, -5), (0, 0, 1), 4.0, (0, 0, -1), BOX_ZNEG),
        ((3, 0.5, 0.2), (-1, 0, 0), 2.0, (1, 0, 0), BOX_XPOS),
        # From inside: leaves through y = 1.
        ((0, 0, 0), (0, 1, 0), 1.0, (0, 1, 0), BOX_YPOS),
        # Oblique: x = -1 at t = 2, y = 0.5 there.
        ((-3, 0, 0.5), (1, 0.25, 0), 2.0, (-1, 0, 0), BOX_XNEG),
        # Along the edge x = y = 1 (bounds are inclusive): meets the -z face at t = 4.
        ((1, 1, -5), (0, 0, 1), 4.0, (0, 0, -1), BOX_ZNEG),
        # In the plane of the face y = 1: enters through x = -1 at t = 4.
        ((-5, 1, 0), (1, 0, 0), 4.0, (-1, 0, 0), BOX_XNEG),
        # Diagonal into the corner (-1,-1,-1) at t = 1: ties go to the x face.
        ((-2, -2, -2), (1, 1, 1), 1.0, (-1, 0, 0), BOX_XNEG),
    ],
)
def test_box_unit(o, d, t_exp, n_exp, face):
    t, n, part = hit1("box", {}, o, d)
    assert t == pytest.approx(t_exp, abs=TOL)
    np.testing.assert_allclose(n, n_exp, atol=TOL)
    assert part == face


@pytest.mark.parametrize(
    "o, d",
    [
        ((1 + 1e-12, 0, -5), (0, 0, 1)),  # grazes just outside the face x = 1
        ((-3, 0, 0), (1, 1, 0)),  # slab x: t in [2, 4], slab y: t in [-1, 1]: disjoint
        ((0, 0, 5), (0, 0, 1)),  # box behind
    ],
)
def test_box_miss(o, d):
    t, _ = intersect_shape("box", {}, o, d)
    assert np.isinf(t[0])


def test_box_min_max():
    # Box [0,1] x [2,4] x [-1,0]; ray down from y = 10 at (0.5, ., -0.5): top y = 4, t = 6.
    t, n = intersect_shape(
        "box", {"min": (0, 2, -1), "max": (1, 4, 0)}, (0.5, 10, -0.5), (0, -1, 0)
    )
    assert t[0] == pytest.approx(6.0, abs=TOL)
    np.testing.assert_allclose(n[0], (0, 1, 0))


# --------------------------------------------------------------------------- cylinder


@pytest.mark.parametrize(
    "params, o, d, t_exp, n_exp, part_exp",
    [
        # Side from x = -5 at y = 0: t = 4.
        ({}, (-5, 0, 0), (1, 0, 0), 4.0, (-1, 0, 0), PART_SIDE),
        # Top cap from above: y = 1 at t = 4.
        ({}, (0.3, 5, 0.4), (0, -1, 0), 4.0, (0, 1, 0), PART_CAP_TOP),
        # Bottom cap from below.
        ({}, (0.3, -5, 0.4), (0, 1, 0), 4.0, (0, -1, 0), PART_CAP_BOTTOM),
        # From inside up the axis: the top cap from inside, t = 1, outward normal +y.
        ({}, (0, 0, 0), (0, 1, 0), 1.0, (0, 1, 0), PART_CAP_TOP),
        # Slanted: cap y = 1 at t = 0.5 (x = 0.5) comes before the side (x = 1 at t = 1).
        ({}, (0, 2, 0), (1, -2, 0), 0.5, (0, 1, 0), PART_CAP_TOP),
        # Rim from above: x^2 + z^2 = r^2 exactly is on the (inclusive) cap.
        ({}, (1, 5, 0), (0, -1, 0), 4.0, (0, 1, 0), PART_CAP_TOP),
        # Rim from the side: y = y1 exactly is on the (inclusive) side.
        ({}, (-5, 1, 0), (1, 0, 0), 4.0, (-1, 0, 0), PART_SIDE),
        # Oblique onto the rim (-1, 1, 0) at t = 1: side and cap tie, the side is reported.
        ({}, (-2, 2, 0), (1, -1, 0), 1.0, (-1, 0, 0), PART_SIDE),
        # Bench cylinder: r 0.5, y in [0, 1.5]; at y = 0.75 from x = -3: t = 2.5.
        ({"radius": 0.5, "y0": 0, "y1": 1.5}, (-3, 0.75, 0), (1, 0, 0), 2.5, (-1, 0, 0), PART_SIDE),
        # Uncapped, from inside: side at z = 1.
        ({"capped": False}, (0, 0, 0), (0, 0, 1), 1.0, (0, 0, 1), PART_SIDE),
        # Uncapped, slanted from above through the open top: meets the inside of the side
        # at x = 1: t = 1, y = 0 (the outward normal is reported).
        ({"capped": False}, (0, 2, 0), (1, -2, 0), 1.0, (1, 0, 0), PART_SIDE),
    ],
)
def test_cylinder(params, o, d, t_exp, n_exp, part_exp):
    t, n, part = hit1("cylinder", params, o, d)
    assert t == pytest.approx(t_exp, abs=TOL)
    np.testing.assert_allclose(n, n_exp, atol=TOL)
    assert part == part_exp


@pytest.mark.parametrize(
    "params, o, d",
    [
        ({}, (-5, 1.5, 0), (1, 0, 0)),  # above y1: the infinite cylinder's hit is cut off
        ({"capped": False}, (0.2, 5, 0), (0, -1, 0)),  # down the open tube, parallel to the side
        ({}, (2, 5, 0), (0, -1, 0)),  # parallel to the axis, outside
        ({}, (-5, 0, 1 + 1e-9), (1, 0, 0)),  # just past the silhouette
    ],
)
def test_cylinder_miss(params, o, d):
    t, _ = intersect_shape("cylinder", params, o, d)
    assert np.isinf(t[0])


# --------------------------------------------------------------------------- cone


SQ5 = math.sqrt(5)


@pytest.mark.parametrize(
    "params, o, d, t_exp, n_exp, part_exp",
    [
        # k = r / (y1 - y0) = 0.5; at y = 0 the radius is 0.5: t = 4.5; the side line
        # (rho, y): (1, -1) -> (0, 1) has outward normal (2, 1)/sqrt5 in (rho, y).
        ({}, (-5, 0, 0), (1, 0, 0), 4.5, (-2 / SQ5, 1 / SQ5, 0), PART_SIDE),
        # Down the axis onto the apex (y = 1) at t = 4: normal +y by convention.
        ({}, (0, 5, 0), (0, -1, 0), 4.0, (0, 1, 0), PART_SIDE),
        # Base disc from below.
        ({}, (0.2, -5, 0.3), (0, 1, 0), 4.0, (0, -1, 0), PART_CAP_BOTTOM),
        # Parallel to a generator (a = 0, one linear root): from (-1,0,0) along (1,-2,0)
        # meets x = -0.5 (1 - y) at t = 0.25, (-0.75, -0.5, 0).
        ({}, (-1, 0, 0), (1, -2, 0), 0.25, (-2 / SQ5, 1 / SQ5, 0), PART_SIDE),
        # Bigger cone, r 2, y in [0, 4] (k = 0.5): at y = 2 the radius is 1, t = 4.
        (
            {"radius": 2, "y0": 0, "y1": 4},
            (-5, 2, 0),
            (1, 0, 0),
            4.0,
            (-2 / SQ5, 1 / SQ5, 0),
            PART_SIDE,
        ),
    ],
)
def test_cone(params, o, d, t_exp, n_exp, part_exp):
    t, n, part = hit1("cone", params, o, d)
    assert t == pytest.approx(t_exp, abs=TOL)
    np.testing.assert_allclose(n, n_exp, atol=TOL)
    assert part == part_exp


def test_cone_uncapped_from_below_hits_inside():
    # Vertical ray at rho0 = sqrt(0.13) enters the open base and meets the side from
    # inside where 0.5 (1 - y) = rho0: y = 1 - 2 rho0, t = y + 5.
    rho0 = math.sqrt(0.13)
    t, n, part = hit1("cone", {"capped": False}, (0.2, -5, 0.3), (0, 1, 0))
    assert t == pytest.approx(6 - 2 * rho0, abs=TOL)
    g = np.array([0.2, 0.25 * 2 * rho0, 0.3])  # gradient (x, k^2 (y1 - y), z)
    np.testing.assert_allclose(n, g / np.linalg.norm(g), atol=1e-12)
    assert part == PART_SIDE


@pytest.mark.parametrize(
    "o, d",
    [
        ((-5, 1.5, 0), (1, 0, 0)),  # above the apex: only the other nappe
        ((-5, 0, 0.5 + 1e-9), (1, 0, 0)),  # just past the silhouette at y = 0
        ((-5, -1.5, 0), (1, 0, 0)),  # below the base
    ],
)
def test_cone_miss(o, d):
    t, _ = intersect_shape("cone", {}, o, d)
    assert np.isinf(t[0])


# --------------------------------------------------------------------------- plane


def test_plane_two_sided_and_parallel():
    t, n = intersect_shape("plane", {}, [(0, 5, 0), (0, -5, 0)], [(0, -1, 0), (0, 1, 0)])
    np.testing.assert_allclose(t, (5, 5))
    # The plane's own normal whatever the side (shading turns it to face V).
    np.testing.assert_allclose(n, [(0, 1, 0), (0, 1, 0)])
    # Parallel above, lying in the plane, and pointing away: all miss.
    t, _ = intersect_shape(
        "plane", {}, [(0, 1, 0), (0, 0, 0), (0, 5, 0)], [(1, 0, 0), (1, 0, 0), (0, 1, 0)]
    )
    assert np.isinf(t).all()


def test_plane_grazing_and_tilted():
    # Grazing: drop 1 over a run with slope 1e-6: t = 1e6.
    t, _ = intersect_shape("plane", {}, (0, 1, 0), (1, -1e-6, 0))
    assert t[0] == pytest.approx(1e6, rel=1e-12)
    # Plane x + y = 1 (normal (1,1,0) not unit, through (1,0,0)): from the origin along x, t = 1.
    t, n = intersect_shape("plane", {"point": (1, 0, 0), "normal": (1, 1, 0)}, (0, 0, 0), (1, 0, 0))
    assert t[0] == pytest.approx(1.0, abs=TOL)
    np.testing.assert_allclose(n[0], np.array([1, 1, 0]) / math.sqrt(2), atol=TOL)


def test_pydantic_params_accepted():
    from tessera.scene.model import Sphere

    t, _ = intersect_shape("sphere", Sphere(center=(0, 0, 3), radius=0.5), (0, 0, 0), (0, 0, 1))
    assert t[0] == pytest.approx(2.5, abs=TOL)


@pytest.mark.parametrize("kind", ["sphere", "cylinder", "cone"])
def test_far_origin_hits_lie_on_the_surface(kind):
    # Origins 1e5 away aimed near the shape: the hit point must satisfy the implicit
    # equation to ~1e-16 of |o| (up to ~1e-14 next to the cone's singular apex), far
    # below the 1e-9 spawn offset. (The cone's b^2 - ac alone is only good to ~1e-10
    # of |o| here.)
    rng = np.random.default_rng(5)
    o = rng.normal(size=(5000, 3))
    o *= 1e5 / np.linalg.norm(o, axis=1)[:, None]
    d = rng.normal(size=(5000, 3)) * 0.5 - o
    t, _, part = intersect_shape_parts(kind, {"radius": 0.9}, o, d)
    side = np.isfinite(t) & (part == PART_SIDE)
    assert side.sum() > 500
    p = o[side] + t[side, None] * d[side]
    if kind == "sphere":
        dist = np.linalg.norm(p, axis=1) - 0.9
    elif kind == "cylinder":
        dist = np.hypot(p[:, 0], p[:, 2]) - 0.9
    else:  # distance to the cone line rho = 0.45 (1 - y), slope factor 2/sqrt5
        dist = (np.hypot(p[:, 0], p[:, 2]) - 0.45 * (1 - p[:, 1])) * 2 / math.sqrt(5)
    assert np.abs(dist).max() < 1e-13 * 1e5
    assert np.median(np.abs(dist)) < 1e-15 * 1e5
