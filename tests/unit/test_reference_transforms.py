"""Transformed shapes, group flattening and spawned-ray robustness in the reference renderer.

Oracles: closed-form shapes in world space (a scaled and rotated sphere is an
ellipsoid with known semi-axes), the spec's transform order written out by
hand, and pbrt-v4's ``Reintersect`` invariant (a ray spawned from an offset hit
point on the outside of a convex shape never hits it again).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tessera.reference import flatten_scene, spawn_origin
from tessera.scene import parse_scene


def scene_with(objects, **extra):
    return parse_scene(
        {"camera": {"eye": [0, 0, 10], "look_at": [0, 0, 0]}, "objects": objects, **extra}
    )


def ellipsoid_hits(o, d, center, semi):
    """Smallest t > 0 of sum(((o + t d - c) / s)^2) = 1, and the unit gradient normal."""
    c = np.asarray(center, float)
    s = np.asarray(semi, float)
    f = (o - c) / s
    g = d / s
    a, b, cc = g @ g, 2 * f @ g, f @ f - 1
    disc = b * b - 4 * a * cc
    if disc < 0:
        return math.inf, None
    roots = [
        r
        for r in sorted([(-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)])
        if r > 0
    ]
    if not roots:
        return math.inf, None
    p = o + roots[0] * d
    n = (p - c) / s**2
    return roots[0], n / np.linalg.norm(n)


def test_scaled_rotated_sphere_is_ellipsoid():
    # M = T(1,2,3) R_z(90) S(2,1,0.5): R_z(90) takes x to y and y to -x, so the world
    # semi-axes are 1 along x, 2 along y, 0.5 along z around (1, 2, 3).
    sc = scene_with(
        [
            {
                "type": "sphere",
                "transform": [
                    {"scale": [2, 1, 0.5]},
                    {"rotate": {"axis": [0, 0, 1], "angle": 90}},
                    {"translate": [1, 2, 3]},
                ],
            }
        ]
    )
    (prim,) = flatten_scene(sc)
    # Axis-aligned probes first: along y the surface is at y = 0, along x at x = 0.
    t, n, _ = prim.intersect(
        [(1, -10, 3), (-10, 2, 3), (1, 2, 10)], [(0, 1, 0), (1, 0, 0), (0, 0, -2)]
    )
    np.testing.assert_allclose(t, [10, 10, (10 - 3.5) / 2], atol=1e-12)
    np.testing.assert_allclose(n, [(0, -1, 0), (-1, 0, 0), (0, 0, 1)], atol=1e-12)
    # Random rays against the closed-form ellipsoid.
    rng = np.random.default_rng(7)
    o = rng.normal(size=(200, 3)) * 4 + (1, 2, 3)
    target = rng.normal(size=(200, 3)) * 0.8 + (1, 2, 3)
    d = target - o  # not unit: t must still be the world parameter
    t, n, _ = prim.intersect(o, d)
    hits = 0
    for i in range(200):
        te, ne = ellipsoid_hits(o[i], d[i], (1, 2, 3), (1, 2, 0.5))
        if math.isinf(te):
            assert np.isinf(t[i])
            continue
        hits += 1
        assert t[i] == pytest.approx(te, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(n[i], ne, atol=1e-9)
    assert hits > 100


def test_transform_list_order_first_listed_first():
    # [translate (1,0,0), scale 2]: translate first, then scale: centre (2,0,0), radius 2.
    sc = scene_with([{"type": "sphere", "transform": [{"translate": [1, 0, 0]}, {"scale": 2}]}])
    (prim,) = flatten_scene(sc)
    t, n, _ = prim.intersect((2, 0, -10), (0, 0, 1))
    assert t[0] == pytest.approx(8.0, abs=1e-12)  # surface z = -2
    t, _, _ = prim.intersect((4.1, 0, -10), (0, 0, 1))  # beyond x = 2 + 2
    assert np.isinf(t[0])


def test_group_transform_applies_after_children():
    # Child scale 2 first, then the group's translate (5,0,0): radius 2 at (5,0,0)
    # (the other order would put the centre at (10,0,0)).
    sc = scene_with(
        [
            {
                "type": "group",
                "transform": [{"translate": [5, 0, 0]}],
                "children": [{"type": "sphere", "transform": [{"scale": 2}]}],
            }
        ]
    )
    (prim,) = flatten_scene(sc)
    t, _, _ = prim.intersect((5, 0, -10), (0, 0, 1))
    assert t[0] == pytest.approx(8.0, abs=1e-12)


def test_nested_groups_and_rotation_handedness():
    # Inner group moves the sphere to (0,0,1); the outer rotates +90 deg about y
    # (right-handed: x' = z, z' = -x), so the centre lands at (1, 0, 0).
    sc = scene_with(
        [
            {
                "type": "group",
                "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 90}}],
                "children": [
                    {
                        "type": "group",
                        "transform": [{"translate": [0, 0, 1]}],
                        "children": [{"type": "sphere", "radius": 0.5}],
                    }
                ],
            }
        ]
    )
    (prim,) = flatten_scene(sc)
    t, n, _ = prim.intersect((1, 10, 0), (0, -1, 0))
    assert t[0] == pytest.approx(9.5, abs=1e-12)
    np.testing.assert_allclose(n[0], (0, 1, 0), atol=1e-12)


def test_matrix_op_and_normals_by_inverse_transpose():
    # Shear x += y on a plane y = 0 with normal +y... the plane x = 0 (normal +x) sheared by
    # x' = x + y becomes x' - y' = 0: world normal (1, -1, 0)/sqrt2 (the inverse transpose),
    # not the transformed vector (1, 0, 0).
    sc = scene_with(
        [
            {
                "type": "plane",
                "normal": [1, 0, 0],
                "transform": [{"matrix": [[1, 1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}],
            }
        ]
    )
    (prim,) = flatten_scene(sc)
    t, n, _ = prim.intersect((-5, 2, 0), (1, 0, 0))
    assert t[0] == pytest.approx(7.0, abs=1e-12)  # x = y = 2
    np.testing.assert_allclose(n[0], np.array([1, -1, 0]) / math.sqrt(2), atol=1e-12)


def test_mirror_transform_keeps_outward_normals():
    # A reflection (scale -1 in x) of a box: outward normals stay outward.
    sc = scene_with(
        [
            {
                "type": "box",
                "min": [0, -1, -1],
                "max": [1, 1, 1],
                "transform": [{"scale": [-1, 1, 1]}],
            }
        ]
    )
    (prim,) = flatten_scene(sc)
    t, n, _ = prim.intersect((-5, 0, 0), (1, 0, 0))  # world box is x in [-1, 0]
    assert t[0] == pytest.approx(4.0, abs=1e-12)
    np.testing.assert_allclose(n[0], (-1, 0, 0), atol=1e-12)


# --------------------------------------------------------------------------- robustness

CONVEX = [
    {"type": "sphere", "radius": 1.3},
    {"type": "box", "min": [-1, -0.5, -2], "max": [1, 0.5, 0.3]},
    {"type": "cylinder", "radius": 0.7, "y0": -1, "y1": 2},
    {"type": "cone", "radius": 0.9, "y0": -1, "y1": 1},
]


def random_transform(rng):
    axis = rng.normal(size=3).tolist()
    scale = np.exp(rng.uniform(-3, 3, size=3)).tolist()
    shift = (rng.normal(size=3) * 10 ** rng.uniform(-2, 5)).tolist()
    return [
        {"scale": scale},
        {"rotate": {"axis": axis, "angle": float(rng.uniform(0, 360))}},
        {"translate": shift},
    ]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("shape", CONVEX, ids=[s["type"] for s in CONVEX])
def test_reintersect_from_offset_points(shape, seed):
    """pbrt-v4 Reintersect: rays spawned from offset hit points never find the surface
    they left. Outside a convex shape: no hit at all. Inside: the next hit is an exit
    (outward normal along the ray), never a re-entry through the starting point."""
    rng = np.random.default_rng(1000 * seed + CONVEX.index(shape))
    for _ in range(20):
        (prim,) = flatten_scene(scene_with([{**shape, "transform": random_transform(rng)}]))
        centre = prim.matrix[:3, 3]
        scale = float(np.abs(prim.matrix[:3, :3]).max())
        o = centre + rng.normal(size=(64, 3)) * 20 * scale
        d = centre + rng.normal(size=(64, 3)) * 0.3 * scale - o
        t, n, _ = prim.intersect(o, d)
        hit = np.isfinite(t)
        if not hit.any():
            continue
        p = o[hit] + t[hit, None] * d[hit]
        nn = n[hit]
        # Outward: random directions in the hemisphere of the normal.
        w = rng.normal(size=nn.shape)
        w = np.where((np.sum(w * nn, axis=1) < 0)[:, None], -w, w)
        t_out, _, _ = prim.intersect(spawn_origin(p, nn, 1.0), w)
        assert np.isinf(t_out).all()
        # Inward: some hit, and it leaves the shape.
        t_in, n_in, _ = prim.intersect(spawn_origin(p, nn, -1.0), -w)
        assert np.isfinite(t_in).all()
        assert (np.sum(n_in * -w, axis=1) > 0).all()


def test_bounding_sphere_culling_is_conservative():
    """The tracer's culled nearest hit equals the brute-force minimum over all primitives."""
    from tessera.reference import ReferenceTracer

    rng = np.random.default_rng(3)
    objs = [{**s, "transform": random_transform(rng)} for s in CONVEX for _ in range(3)]
    objs = [
        {**o, "transform": o["transform"][:2] + [{"translate": (rng.normal(size=3) * 3).tolist()}]}
        for o in objs
    ]
    sc = scene_with(objs + [{"type": "plane", "point": [0, -30, 0]}])
    tracer = ReferenceTracer(sc)
    o = rng.normal(size=(4000, 3)) * 8
    d = rng.normal(size=(4000, 3))
    t, k, n, _ = tracer.intersect(o, d)
    brute = np.stack([p.intersect(o, d)[0] for p in tracer.prims], axis=1)
    np.testing.assert_array_equal(t, brute.min(axis=1))
    hit = np.isfinite(t)
    assert hit.sum() > 1000
    np.testing.assert_array_equal(k[hit], brute[hit].argmin(axis=1))
