"""Fuzzing valid scenes: no NaN or Inf ever reaches an output pixel.

Hypothesis builds random *valid* scenes (every shape kind, nested groups with rotate /
non-uniform scale / translate / matrix transforms, point, directional and spot lights with
any attenuation including all-zero, materials with any shininess (0 included), mirrors,
glass with ior from 0.3 to 3, total internal reflection, shadows on and off, clamped
bounces, supersampling and adaptive refinement, coordinates from 1e-3 to 1e5) and renders
them through the Engine: on the all-features kernel (one variant per depth, so many
examples stay cheap), on the specialised variant the scene compiles to, and on the float64
kernel.  Every pixel of every image must be finite.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st
from stress_helpers import stress_settings
from tessera.errors import SceneError
from tessera.scene import parse_scene

unit = st.floats(0.0, 1.0, allow_nan=False)
colour = st.tuples(unit, unit, unit).map(list)
bright = st.tuples(*(st.floats(0.0, 3.0) for _ in range(3))).map(list)


def _vec(lo: float, hi: float) -> st.SearchStrategy[list[float]]:
    f = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    return st.tuples(f, f, f).map(list)


nonzero_dir = _vec(-1, 1).filter(lambda v: math.sqrt(sum(x * x for x in v)) > 1e-3)


@st.composite
def materials(draw) -> dict:
    m: dict = {"diffuse": draw(colour)}
    if draw(st.booleans()):
        m["ambient"] = draw(colour)
    if draw(st.booleans()):
        m["specular"] = draw(colour)
        m["shininess"] = draw(st.sampled_from([0.0, 0.5, 1.0, 10.0, 50.0, 300.0]))
    kind = draw(st.sampled_from(["plain", "mirror", "glass", "both"]))
    if kind in ("mirror", "both"):
        m["reflective"] = draw(colour)
    if kind in ("glass", "both"):
        m["transparent"] = draw(colour)
        m["ior"] = draw(st.sampled_from([0.3, 0.9, 1.0, 1.33, 1.5, 2.4, 3.0]))
    return m


@st.composite
def transforms(draw, depth_scale: float) -> list:
    ops = []
    for _ in range(draw(st.integers(0, 3))):
        k = draw(st.sampled_from(["translate", "scale", "scale3", "rotate", "matrix"]))
        if k == "translate":
            ops.append({"translate": draw(_vec(-2 * depth_scale, 2 * depth_scale))})
        elif k == "scale":
            ops.append({"scale": draw(st.sampled_from([0.2, 0.5, 2.0, 3.0, -1.0]))})
        elif k == "scale3":
            ops.append(
                {"scale": [draw(st.sampled_from([0.1, 0.3, 1.0, 2.5, -0.7])) for _ in range(3)]}
            )
        elif k == "rotate":
            ops.append({"rotate": {"axis": draw(nonzero_dir), "angle": draw(st.floats(-360, 360))}})
        else:
            a = np.asarray(
                draw(st.tuples(*(st.floats(-2, 2) for _ in range(9)))), dtype=np.float64
            ).reshape(3, 3)
            if abs(np.linalg.det(a)) < 1e-3 * max(
                1e-300, float(np.prod(np.linalg.norm(a, axis=0)))
            ):
                a = a + np.eye(3) * 2.5
            t = draw(_vec(-depth_scale, depth_scale))
            ops.append(
                {
                    "matrix": [
                        list(map(float, a[0])) + [t[0]],
                        list(map(float, a[1])) + [t[1]],
                        list(map(float, a[2])) + [t[2]],
                        [0, 0, 0, 1],
                    ]
                }
            )
    return ops


@st.composite
def shapes(draw, s: float) -> dict:
    kind = draw(st.sampled_from(["sphere", "box", "cylinder", "cone", "plane"]))
    o: dict = {"type": kind, "material": draw(materials())}
    if kind == "sphere":
        o["center"] = draw(_vec(-2 * s, 2 * s))
        o["radius"] = draw(st.floats(0.01, 1.5)) * s
    elif kind == "box":
        lo = draw(_vec(-1.5 * s, 1.0 * s))
        ext = draw(st.tuples(*(st.floats(1e-3, 2.0) for _ in range(3))))
        o["min"], o["max"] = lo, [a + e * s for a, e in zip(lo, ext, strict=True)]
    elif kind in ("cylinder", "cone"):
        y0 = draw(st.floats(-1.5, 0.5)) * s
        o["radius"] = draw(st.floats(0.005, 1.5)) * s
        o["y0"], o["y1"] = y0, y0 + draw(st.floats(1e-3, 2.5)) * s
        o["capped"] = draw(st.booleans())
    else:
        o["point"] = draw(_vec(-2 * s, 2 * s))
        o["normal"] = draw(nonzero_dir)
    if kind != "plane" or draw(st.booleans()):
        o["transform"] = draw(transforms(s))
    return o


@st.composite
def objects(draw, s: float, depth: int = 0) -> dict:
    if depth < 2 and draw(st.integers(0, 4)) == 0:
        return {
            "type": "group",
            "transform": draw(transforms(s)),
            "children": draw(st.lists(objects(s, depth + 1), min_size=0, max_size=3)),
        }
    return draw(shapes(s))


@st.composite
def lights(draw, s: float, centre: list[float]) -> dict:
    kind = draw(st.sampled_from(["point", "directional", "spot"]))
    if kind == "directional":
        return {"type": "directional", "direction": draw(nonzero_dir), "color": draw(bright)}
    pos = [c + v for c, v in zip(centre, draw(_vec(-6 * s, 6 * s)), strict=True)]
    att = draw(
        st.sampled_from(
            [[1, 0, 0], [0, 0, 0], [1, 0.1 / s, 0.01 / s / s], [0, 0, 1 / s / s], [0.2, 0, 0]]
        )
    )
    lt = {"type": kind, "position": pos, "color": draw(bright), "attenuation": att}
    if kind == "spot":
        angle = draw(st.floats(0.5, 90))
        lt.update(direction=draw(nonzero_dir), angle=angle, penumbra=draw(st.floats(0, 1)) * angle)
    return lt


@st.composite
def scenes(draw) -> dict:
    s = draw(st.sampled_from([1e-3, 1.0, 1.0, 1.0, 50.0]))
    centre = draw(st.sampled_from([[0.0, 0.0, 0.0], [1e5, -2e4, 3e4], [0.0, 0.0, 0.0]]))
    eye = [c + v for c, v in zip(centre, draw(_vec(-8 * s, 8 * s)), strict=True)]
    look = [c + v for c, v in zip(centre, draw(_vec(-1 * s, 1 * s)), strict=True)]
    w = np.subtract(look, eye)
    assume(np.linalg.norm(w) > 1e-2 * s)
    up = draw(nonzero_dir)
    assume(np.linalg.norm(np.cross(w / np.linalg.norm(w), up / np.linalg.norm(up))) > 1e-3)
    image: dict = {
        "width": draw(st.sampled_from([8, 13, 17, 20, 33])),
        "height": draw(st.integers(6, 12)),
        "samples": draw(st.sampled_from([1, 1, 4])),
        "max_depth": draw(st.sampled_from([0, 3, 6])),
        "background": draw(colour),
        "shadows": draw(st.booleans()),
        "clamp_bounces": draw(st.booleans()),
        "encoding": draw(st.sampled_from(["srgb", "linear"])),
    }
    if draw(st.integers(0, 3)) == 0:
        image["adaptive"] = {"threshold": draw(st.floats(0, 0.2)), "max_samples": 4}
    # Shapes live around the look-at point, in the scene's units.
    objs = draw(st.lists(objects(s), min_size=1, max_size=6))
    shift = {"translate": [float(c) for c in look]}
    objs = [dict(o, transform=list(o.get("transform", [])) + [shift]) for o in objs]
    return {
        "camera": {"eye": eye, "look_at": look, "up": up, "fov_y": draw(st.floats(5, 120))},
        "image": image,
        "ambient": draw(colour),
        "coefficients": {
            "ka": draw(st.floats(0, 2)),
            "kd": draw(st.floats(0, 2)),
            "ks": draw(st.floats(0, 2)),
        },
        "lights": draw(st.lists(lights(s, look), max_size=4)),
        "objects": objs,
    }


def _parse(data: dict):
    try:
        return parse_scene(data)
    except SceneError as e:  # the strategy aims at valid scenes; a rare invalid one is skipped
        assume(False)
        raise AssertionError from e


def _assert_finite(img: np.ndarray, data: dict, what: str) -> None:
    bad = ~np.isfinite(img).all(axis=2)
    if bad.any():
        y, x = np.argwhere(bad)[0]
        raise AssertionError(
            f"{what}: {int(bad.sum())} non-finite pixel(s), first at (x={x}, y={y}) = "
            f"{img[y, x].tolist()}; scene: {data}"
        )


@stress_settings(60)
@given(data=scenes())
def test_fuzzed_scenes_all_features_kernel_finite(cl_engine, data: dict) -> None:
    scene = _parse(data)
    img = cl_engine.render(scene, options={"specialize": False}).image
    _assert_finite(img, data, "all-features kernel")


@stress_settings(20)
@given(data=scenes())
def test_fuzzed_scenes_specialised_kernel_finite(cl_engine, data: dict) -> None:
    scene = _parse(data)
    img = cl_engine.render(scene).image
    _assert_finite(img, data, "specialised kernel")


@stress_settings(15)
@given(data=scenes())
def test_fuzzed_scenes_double_kernel_finite(cl_engine, data: dict) -> None:
    scene = _parse(data)
    img = cl_engine.render(scene, options={"double": True, "specialize": False}).image
    _assert_finite(img, data, "float64 kernel")
