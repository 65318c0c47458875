"""Shipped example scenes: all validate, carry what their descriptions promise, and the
generated ones match their generators (many.json; far/tiny/huge from showcase.json).

The far/tiny/huge check is independent of the generator: it maps characteristic points
of every primitive to world space with the model's own ``compose`` and checks that the
variant's world points are the showcase's under p -> s p + t.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from tessera.examples import (
    DESCRIPTIONS,
    example_path,
    example_text,
    list_examples,
    load_example,
    make_many,
    make_variants,
)
from tessera.scene import Scene, parse_scene
from tessera.scene.model import Box, Cone, Cylinder, Group, Plane, Sphere, compose

REQUIRED = {"spec", "showcase", "bench", "many", "glass_tir", "far", "tiny", "huge", "thin"}
SHARED = Path(__file__).resolve().parents[2].parent / "shared"  # beside the checkout


def test_every_required_example_is_shipped() -> None:
    assert REQUIRED <= set(list_examples())
    assert set(DESCRIPTIONS) == set(list_examples())


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_example_validates(name: str) -> None:
    scene = load_example(name)
    assert isinstance(scene, Scene)
    assert parse_scene(json.loads(example_path(name).read_text())) == scene
    assert example_text(name) == example_path(name).read_text()


def test_unknown_example() -> None:
    with pytest.raises(KeyError, match="showcase"):
        load_example("nope")
    with pytest.raises(KeyError):
        load_example("../examples/spec")


def _walk(objects, parent=None):
    """(object, world matrix) for every primitive; groups walked, their matrices applied."""
    parent = np.eye(4) if parent is None else parent
    for o in objects:
        m = parent @ compose(o.transform)
        if isinstance(o, Group):
            yield o, m
            yield from _walk(o.children, m)
        else:
            yield o, m


def _primitives(scene: Scene):
    return [(o, m) for o, m in _walk(scene.objects) if not isinstance(o, Group)]


@pytest.mark.parametrize("name", ["far", "tiny", "huge", "showcase", "glass_tir", "thin", "many"])
def test_sizes_as_stated(name: str) -> None:
    image = load_example(name).image
    assert (image.width, image.height, image.samples) == (1280, 720, 1)


def test_showcase_has_everything() -> None:
    scene = load_example("showcase")
    prims = _primitives(scene)
    kinds = {type(o) for o, _ in prims}
    assert {Sphere, Box, Cylinder, Cone, Plane} <= kinds
    for cls in (Cylinder, Cone):
        assert {o.capped for o, _ in prims if type(o) is cls} == {True, False}, cls.__name__
    assert {light.type for light in scene.lights} == {"point", "directional", "spot"}

    def nested(objs, depth=0):
        return any(
            isinstance(o, Group) and (depth >= 1 or nested(o.children, depth + 1)) for o in objs
        )

    assert nested(scene.objects), "a group inside a group"
    ops = [op for o, _ in _walk(scene.objects) if isinstance(o, Group) for op in o.transform]
    assert any(op.rotate is not None for op in ops)
    assert any(
        op.scale is not None and not isinstance(op.scale, float | int) and len(set(op.scale)) > 1
        for op in ops
    ), "a non-uniform scale on a group"
    mats = scene.materials.values()
    assert any(max(m.reflective) > 0.5 for m in mats), "a mirror"
    assert any(max(m.transparent) > 0.5 and m.ior > 1 for m in mats), "glass"
    assert any(max(m.specular) > 0 for m in mats), "specular"
    assert any(max(m.specular) == 0 and max(m.reflective) == 0 for m in mats), "plain diffuse"


REPO_FORMAT = Path(__file__).resolve().parents[2] / "docs" / "scene-format.md"


def test_spec_is_the_format_documents_example() -> None:
    block = re.search(r"```json\n(.*?)```", REPO_FORMAT.read_text(), re.S).group(1)
    assert json.loads(example_text("spec")) == json.loads(block)


EXTENSION_HEADING = "\n## Animation (a Tessera extension of version 1)\n"


def test_the_repositorys_format_text_is_the_shared_one() -> None:
    """docs/scene-format.md is the normative text kept in the repository: the upstream
    ../shared/SCENE_FORMAT.md unchanged (where that folder exists), then Tessera's own
    extension sections after it."""
    doc = SHARED / "SCENE_FORMAT.md"
    if not doc.exists():
        pytest.skip(f"{doc} is not on this machine (no ../shared beside this clone)")
    upstream, sep, _ = REPO_FORMAT.read_text().partition(EXTENSION_HEADING)
    assert sep, "docs/scene-format.md lost its extension heading"
    assert upstream == doc.read_text(), (
        "docs/scene-format.md differs from ../shared/SCENE_FORMAT.md before its extensions"
    )


def test_bench_is_the_peer_scene() -> None:
    peer = SHARED / "peers" / "bench_scene.json"
    if not peer.exists():
        pytest.skip(f"{peer} is not on this machine")
    assert json.loads(example_text("bench")) == json.loads(peer.read_text())


def test_many_matches_its_generator() -> None:
    assert json.loads(example_text("many")) == make_many.build()
    scene = load_example("many")
    kinds = [type(o) for o, _ in _primitives(scene)]
    assert kinds.count(Plane) == 1
    small = kinds.count(Sphere) + kinds.count(Box)
    assert 380 <= small <= 420


@pytest.mark.parametrize("name", sorted(make_variants.VARIANTS))
def test_variant_matches_its_generator(name: str) -> None:
    assert json.loads(example_text(name)) == make_variants.build(name)


def _world_points(obj, m: np.ndarray) -> np.ndarray:
    """Points that pin down the primitive in world space (homogeneous columns)."""
    if isinstance(obj, Sphere):
        c = np.asarray(obj.center)
        pts = [c, c + [obj.radius, 0, 0], c + [0, obj.radius, 0], c + [0, 0, obj.radius]]
    elif isinstance(obj, Box):
        lo, hi = np.asarray(obj.min), np.asarray(obj.max)
        pts = [lo, hi, [lo[0], hi[1], lo[2]], [hi[0], lo[1], hi[2]]]
    elif isinstance(obj, Cylinder):  # and Cone
        r = obj.radius
        pts = [[0, obj.y0, 0], [0, obj.y1, 0], [r, obj.y0, 0], [0, obj.y0, r]]
    else:
        p, n = np.asarray(obj.point), np.asarray(obj.normal, dtype=float)
        a = np.cross(n, [1, 0, 0] if abs(n[0]) < 0.9 else [0, 1, 0])
        pts = [p, p + a, p + np.cross(n, a)]  # the plane: a point and two directions in it
    h = np.vstack([np.asarray(pts, dtype=float).T, np.ones(len(pts))])
    return (m @ h)[:3]


@pytest.mark.parametrize("name", sorted(make_variants.VARIANTS))
def test_variant_is_the_showcase_moved(name: str) -> None:
    s, t = make_variants.VARIANTS[name]
    t = np.asarray(t)
    base, var = load_example("showcase"), load_example(name)
    bp, vp = _primitives(base), _primitives(var)
    assert [type(o) for o, _ in bp] == [type(o) for o, _ in vp]
    for (bo, bm), (vo, vm) in zip(bp, vp, strict=True):
        assert bo.material == vo.material and getattr(bo, "capped", None) == getattr(
            vo, "capped", None
        )
        expected = s * _world_points(bo, bm) + t[:, None]
        got = _world_points(vo, vm)
        if isinstance(bo, Plane):  # same plane: same normal, point on it
            assert np.allclose(np.asarray(vo.normal), np.asarray(bo.normal))
            n = np.asarray(bo.normal) / np.linalg.norm(bo.normal)
            assert abs(n @ (got[:, 0] - expected[:, 0])) <= 1e-9 * max(s, 1) * (1 + np.abs(t).max())
            continue
        scale = s * (1 + np.abs(_world_points(bo, bm)).max()) + np.abs(t).max()
        assert np.allclose(got, expected, rtol=0, atol=1e-9 * scale), type(bo).__name__
    bc, vc = base.camera, var.camera
    assert np.allclose(np.asarray(vc.eye), s * np.asarray(bc.eye) + t)
    assert np.allclose(np.asarray(vc.look_at), s * np.asarray(bc.look_at) + t)
    assert vc.up == bc.up and vc.fov_y == bc.fov_y
    for bl, vl in zip(base.lights, var.lights, strict=True):
        if bl.type == "directional":
            assert vl == bl
            continue
        assert np.allclose(np.asarray(vl.position), s * np.asarray(bl.position) + t)
        c1, c2, c3 = bl.attenuation
        assert np.allclose(vl.attenuation, [c1, c2 / s, c3 / s**2], rtol=1e-12, atol=0)
        if bl.type == "spot":
            assert (vl.direction, vl.angle, vl.penumbra) == (bl.direction, bl.angle, bl.penumbra)
    assert var.materials == base.materials and var.image == base.image


def test_far_uses_large_literal_coordinates() -> None:
    text = example_text("far")
    assert text.count("1000") > 10  # coordinates near 1e5 are in the file itself


def test_glass_tir_has_total_internal_reflection_setups() -> None:
    scene = load_example("glass_tir")
    glass = {n for n, m in scene.materials.items() if max(m.transparent) > 0.5 and m.ior >= 1.5}
    closed_glass = [
        o
        for o, _ in _primitives(scene)
        if isinstance(o, Sphere | Box | Cylinder)
        and isinstance(o.material, str)
        and o.material in glass
    ]
    assert {type(o) for o in closed_glass} >= {Sphere, Box}
    assert scene.image.max_depth >= 6  # room for bounces inside the glass


def test_thin_has_thin_geometry() -> None:
    scene = load_example("thin")
    prims = _primitives(scene)

    def extent(o, m):  # smallest world-space edge of a box
        lo, hi = np.asarray(o.min), np.asarray(o.max)
        edges = m[:3, :3] @ np.diag(hi - lo)
        return np.linalg.norm(edges, axis=0).min()

    assert any(isinstance(o, Box) and extent(o, m) <= 1e-3 for o, m in prims), "a very flat box"
    assert any(type(o) is Cylinder and o.radius <= 0.01 for o, _ in prims), "a thin cylinder"
    eye = np.asarray(scene.camera.eye)
    look = np.asarray(scene.camera.look_at) - eye
    look /= np.linalg.norm(look)
    grazing = [
        o
        for o, _ in prims
        if isinstance(o, Plane)
        and abs(look @ np.asarray(o.normal) / np.linalg.norm(o.normal)) < 0.1
    ]
    assert grazing, "a plane seen at a grazing angle"
