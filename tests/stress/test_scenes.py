"""Whole-scene stress: the showcase far from the origin and at extreme scales, objects
touching each other and the ground, grazing views of planes, deep nested non-uniform
transforms, near-singular transforms.

Bounds (fractions of pixels whose 8-bit sRGB value differs by more than 1/255 in a
channel, ``frac_off``), each stated next to its test and met on this machine:

* showcase moved by 1e5 / scaled by 1e-4 / by 1e4 (shipped far/tiny/huge, and more
  placements made here with the same generator) vs the showcase: <= 0.1 %;
  each vs its own float64 reference: <= 0.1 %;
* touching objects (spheres on the plane and on each other, stacked boxes, a cylinder
  and a box standing on the plane, a sphere against a box face) vs reference: <= 0.5 %;
* grazing views of planes (eye 1e-3 above the ground looking at the horizon, a plane
  seen edge-on at 89.9 degrees) vs reference: <= 0.5 %;
* 24 nested groups of rotate + non-uniform scale + translate vs reference: <= 0.5 %,
  and vs the same shapes under their composed matrix: <= 0.1 %;
* no NaN or Inf anywhere.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from stress_helpers import frac_off, matrix_op, sized, worst_pixels
from tessera.errors import SceneError
from tessera.examples import example_text, load_example
from tessera.examples.make_variants import transform_scene
from tessera.reference import render_reference
from tessera.scene import parse_scene
from tessera.scene.compile import compile_scene
from tessera.scene.flat import flatten

W, H = 160, 90
SCALE_BOUND = 0.001
CONTACT_BOUND = 0.005
GRAZING_BOUND = 0.005
NESTED_BOUND = 0.005
COMPOSED_BOUND = 0.001


def _render(engine, scene, **opts) -> np.ndarray:
    img = engine.render(scene, options=opts or None).image
    assert np.isfinite(img).all(), (
        f"{int((~np.isfinite(img)).any(axis=2).sum())} non-finite pixel(s)"
    )
    return img


def _check(img: np.ndarray, ref: np.ndarray, bound: float, what: str) -> float:
    f = frac_off(img, ref)
    assert f <= bound, (
        f"{what}: {f:.3%} of pixels off by > 1/255 (bound {bound:.2%}): {worst_pixels(img, ref)}"
    )
    return f


@pytest.fixture(scope="module")
def showcase(cl_engine) -> np.ndarray:
    return _render(cl_engine, sized(load_example("showcase"), W, H))


@pytest.mark.parametrize("name", ["far", "tiny", "huge"])
def test_shipped_variants_render_like_the_showcase(cl_engine, showcase, name: str) -> None:
    scene = sized(load_example(name), W, H)
    img = _render(cl_engine, scene)
    _check(img, showcase, SCALE_BOUND, f"{name} vs showcase")
    _check(img, render_reference(scene), SCALE_BOUND, f"{name} vs its reference")


PLACEMENTS = {
    "x+1e5": (1.0, (1e5, 0.0, 0.0)),
    "-1e5,3e4,-7e4": (1.0, (-1e5, 3e4, -7e4)),
    "1e6": (1.0, (1e6, 1e6, -1e6)),
    "1e-4 at 3": (1e-4, (3.0, -2.0, 1.0)),
    "1e4 at -1e5": (1e4, (-1e5, 0.0, 2e5)),
    "1e-3 at 1e3": (1e-3, (1e3, 1e3, 1e3)),
}


@pytest.mark.parametrize("label", list(PLACEMENTS))
def test_showcase_anywhere_at_any_scale(cl_engine, showcase, label: str) -> None:
    """Translations to 1e6 and scales 1e-4..1e4 (the kernel works camera-relative and at
    unit scale: the host rebases in float64)."""
    s, t = PLACEMENTS[label]
    data = transform_scene(json.loads(example_text("showcase")), s, t)
    img = _render(cl_engine, sized(parse_scene(data), W, H))
    _check(img, showcase, SCALE_BOUND, f"showcase x{s:g} + {t}")


def _contact_scene() -> dict:
    mats = {
        "floor": {
            "diffuse": [0.6, 0.6, 0.6],
            "specular": [0.3, 0.3, 0.3],
            "shininess": 30,
            "reflective": [0.2, 0.2, 0.2],
        },
        "red": {"diffuse": [0.8, 0.15, 0.1], "specular": [0.4, 0.4, 0.4], "shininess": 60},
        "blue": {"diffuse": [0.1, 0.2, 0.8], "specular": [0.4, 0.4, 0.4], "shininess": 40},
        "green": {"diffuse": [0.1, 0.7, 0.2]},
        "mirror": {"diffuse": [0.05, 0.05, 0.05], "reflective": [0.8, 0.8, 0.8]},
    }
    return {
        "camera": {"eye": [0.5, 2.2, 7], "look_at": [0, 0.7, 0], "fov_y": 45},
        "image": {"width": W, "height": H, "max_depth": 3},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [
            {
                "type": "point",
                "position": [4, 6, 5],
                "color": [0.8, 0.8, 0.8],
                "attenuation": [1, 0, 0.005],
            },
            {"type": "directional", "direction": [-0.5, -1, -0.3], "color": [0.3, 0.3, 0.3]},
        ],
        "materials": mats,
        "objects": [
            {"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "material": "floor"},
            # spheres resting on the plane, and one on top of another
            {"type": "sphere", "center": [-2, 0.7, 0], "radius": 0.7, "material": "red"},
            {"type": "sphere", "center": [-2, 1.9, 0], "radius": 0.5, "material": "mirror"},
            # stacked boxes: bottom face on the plane, faces in contact
            {"type": "box", "min": [-0.5, 0, -0.5], "max": [0.5, 1, 0.5], "material": "blue"},
            {"type": "box", "min": [-0.3, 1, -0.3], "max": [0.3, 1.6, 0.3], "material": "green"},
            # a sphere against the box's +x face
            {"type": "sphere", "center": [0.9, 0.4, 0], "radius": 0.4, "material": "red"},
            # a cylinder standing on the plane, a rotated box leaning on nothing but the floor
            {
                "type": "cylinder",
                "radius": 0.4,
                "y0": 0,
                "y1": 1.2,
                "material": "green",
                "transform": [{"translate": [2, 0, -0.5]}],
            },
            {
                "type": "box",
                "min": [-0.3, 0, -0.3],
                "max": [0.3, 0.6, 0.3],
                "material": "mirror",
                "transform": [
                    {"rotate": {"axis": [0, 1, 0], "angle": 30}},
                    {"translate": [1.3, 0, 1.2]},
                ],
            },
            # two spheres touching each other (tangent at one point)
            {"type": "sphere", "center": [-0.6, 0.3, 1.6], "radius": 0.3, "material": "blue"},
            {"type": "sphere", "center": [0.0, 0.3, 1.6], "radius": 0.3, "material": "red"},
        ],
    }


def test_objects_touching_each_other_and_the_ground(cl_engine) -> None:
    scene = parse_scene(_contact_scene())
    _check(_render(cl_engine, scene), render_reference(scene), CONTACT_BOUND, "touching objects")


@pytest.mark.parametrize(
    "label", ["eye 1e-3 above the ground", "plane at 89.9 degrees", "eye on a huge plane far out"]
)
def test_grazing_views_of_planes(cl_engine, label: str) -> None:
    if label == "eye 1e-3 above the ground":
        cam = {"eye": [0, 1e-3, 5], "look_at": [0, 1e-3, -100], "fov_y": 30}
        objs = [
            {"type": "plane", "normal": [0, 1, 0], "material": "floor"},
            {"type": "sphere", "center": [0.5, 0.5, -10], "radius": 0.5, "material": "ball"},
        ]
    elif label == "plane at 89.9 degrees":
        n = [0, math.sin(math.radians(0.1)), math.cos(math.radians(0.1))]
        cam = {"eye": [0, 0, 0], "look_at": [0, 1, 0], "up": [0, 0, 1], "fov_y": 40}
        objs = [
            {"type": "plane", "point": [0, 0, -0.2], "normal": n, "material": "floor"},
            {"type": "sphere", "center": [0.3, 6, 0.2], "radius": 0.5, "material": "ball"},
        ]
    else:
        cam = {"eye": [1e5, 0.01, 1e5], "look_at": [1e5 - 1, 0.005, 1e5 - 100], "fov_y": 20}
        objs = [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "material": "floor"}]
    scene = parse_scene(
        {
            "camera": cam,
            "image": {"width": W, "height": H, "max_depth": 2, "background": [0.3, 0.4, 0.6]},
            "ambient": [0.1, 0.1, 0.1],
            "lights": [
                {"type": "directional", "direction": [0.3, -1, -0.2], "color": [0.8, 0.8, 0.8]}
            ],
            "materials": {
                "floor": {
                    "diffuse": [0.5, 0.5, 0.4],
                    "specular": [0.5, 0.5, 0.5],
                    "shininess": 20,
                    "reflective": [0.3, 0.3, 0.3],
                },
                "ball": {"diffuse": [0.9, 0.2, 0.1]},
            },
            "objects": objs,
        }
    )
    _check(_render(cl_engine, scene), render_reference(scene), GRAZING_BOUND, label)


def _nested_scene(depth: int = 24) -> dict:
    """``depth`` nested groups, each rotate + non-uniform scale + translate, composing to a
    placement in view; shapes at several levels."""
    rng = np.random.default_rng(5)
    shapes = [
        {
            "type": "sphere",
            "radius": 0.6,
            "material": {"diffuse": [0.8, 0.2, 0.2], "specular": [0.5, 0.5, 0.5]},
        },
        {"type": "box", "material": {"diffuse": [0.2, 0.3, 0.9]}},
        {"type": "cylinder", "radius": 0.5, "material": {"diffuse": [0.2, 0.8, 0.3]}},
        {"type": "cone", "radius": 0.7, "material": {"diffuse": [0.9, 0.8, 0.2]}},
    ]
    node: dict = {
        "type": "group",
        "children": [dict(shapes[0], transform=[{"translate": [0, 0, 0]}])],
    }
    for level in range(depth):
        ops = [
            {"rotate": {"axis": rng.normal(size=3).tolist(), "angle": float(rng.uniform(-60, 60))}},
            {"scale": rng.uniform(0.85, 1.18, size=3).tolist()},
            {"translate": (rng.normal(size=3) * 0.05).tolist()},
        ]
        children = [node]
        if level % 6 == 5:
            shape = shapes[(level // 6) % 4]
            children.append(
                dict(shape, transform=[{"translate": (rng.normal(size=3) * 1.5).tolist()}])
            )
        node = {"type": "group", "transform": ops, "children": children}
    return {
        "camera": {"eye": [0, 1.5, 9], "look_at": [0, 0, 0], "fov_y": 50},
        "image": {"width": W, "height": H, "max_depth": 2},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [
            {"type": "point", "position": [4, 6, 6], "color": [0.9, 0.9, 0.9]},
            {"type": "directional", "direction": [-1, -0.5, -1], "color": [0.3, 0.3, 0.3]},
        ],
        "objects": [
            {
                "type": "plane",
                "point": [0, -3, 0],
                "normal": [0, 1, 0],
                "material": {"diffuse": [0.5, 0.5, 0.5], "reflective": [0.3, 0.3, 0.3]},
            },
            node,
        ],
    }


def test_deep_nested_non_uniform_transforms(cl_engine) -> None:
    data = _nested_scene()
    scene = parse_scene(data)
    img = _render(cl_engine, scene)
    _check(img, render_reference(scene), NESTED_BOUND, "24 nested groups vs reference")
    # The same primitives under their composed float64 matrices, one op each.
    flat = flatten(scene)
    objs = []
    for _i, shape, matrix, mat in flat.items():
        o = shape.model_dump(mode="json", exclude_none=True)
        o["transform"] = [] if np.array_equal(matrix, np.eye(4)) else [matrix_op(matrix)]
        o["material"] = mat.model_dump(mode="json", exclude_none=True)
        objs.append(o)
    data2 = dict(data, objects=objs)
    img2 = _render(cl_engine, parse_scene(data2))
    _check(img, img2, COMPOSED_BOUND, "nested groups vs composed matrices")


# --------------------------------------------------------------------------- near-singular


def _scene_with(objects: list) -> dict:
    return {"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "objects": objects}


@pytest.mark.parametrize(
    "transform,path",
    [
        ([{"scale": [1, 0, 1]}], "objects[0].transform"),
        (
            [{"matrix": [[1, 1, 0, 0], [1, 1 + 1e-14, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}],
            "objects[0].transform",
        ),
        (
            [
                {
                    "matrix": [
                        [1e-8, 0, 0, 0],
                        [0, 1e-8, 1e-8, 0],
                        [0, 1e-8, 1e-8 * (1 + 1e-13), 0],
                        [0, 0, 0, 1],
                    ]
                }
            ],
            "objects[0].transform",
        ),
    ],
)
def test_near_singular_transforms_are_rejected_by_path(transform: list, path: str) -> None:
    with pytest.raises(SceneError) as e:
        parse_scene(_scene_with([{"type": "sphere", "transform": transform}]))
    msg = str(e.value)
    assert path in msg and ("singular" in msg or "zero" in msg), msg


def test_near_singular_composition_of_groups_is_rejected(cl_engine) -> None:
    """Each group alone is fine; their product folds two axes onto one: a clear error
    before any kernel runs."""

    def squash(s: float) -> dict:
        return {"scale": [1, s, 1]}

    # squash y by 1e-13 then rotate 45 degrees about z: orthogonal columns, |det| equal to
    # the product of the column lengths (fine); twice: both x and y land on one line
    # (|det| / product ~ 1e-13 < 1e-12).
    inner = {
        "type": "group",
        "transform": [squash(1e-13), {"rotate": {"axis": [0, 0, 1], "angle": 45}}],
        "children": [{"type": "sphere"}],
    }
    outer = {
        "type": "group",
        "transform": [squash(1e-13), {"rotate": {"axis": [0, 0, 1], "angle": 45}}],
        "children": [inner],
    }
    scene_data = _scene_with([outer])
    try:
        scene = parse_scene(scene_data)
    except SceneError as e:  # rejected at validation: also a clear error
        assert "singular" in str(e)
        return
    with pytest.raises((SceneError, ValueError)) as e:
        compile_scene(scene)
    assert "singular" in str(e.value), str(e.value)
    with pytest.raises((SceneError, ValueError)) as e:
        cl_engine.render(scene)
    assert "singular" in str(e.value), str(e.value)
