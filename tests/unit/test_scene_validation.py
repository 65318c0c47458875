"""Scene validation: each rule of docs/scene-format.md broken once gives one clear error.

Every case starts from VALID (a scene that uses every section of the format: all light
kinds, an adaptive image, named and inline materials with a texture, every shape, a
group with children and every transform operation), breaks exactly one rule, and
expects ``parse_scene`` to raise ``SceneError`` whose errors name the JSON path of the
offending value (``objects[3].radius``, ``lights[0].attenuation[1]``) and say which
rule it broke.  No OpenCL here.
"""

from __future__ import annotations

import copy
import json
import math
import re

import pytest
from tessera.errors import SceneError
from tessera.scene.parse import parse_scene

VALID = {
    "version": 1,
    "camera": {"eye": [0, 1, 6], "look_at": [0, 1, 0], "up": [0, 1, 0], "fov_y": 45},
    "image": {
        "width": 64,
        "height": 48,
        "samples": 4,
        "max_depth": 5,
        "background": [0, 0, 0],
        "adaptive": {"threshold": 0.1, "max_samples": 16},
        "shadows": True,
        "clamp_bounces": False,
        "encoding": "srgb",
    },
    "ambient": [0.1, 0.1, 0.1],
    "coefficients": {"ka": 1, "kd": 1, "ks": 1},
    "lights": [
        {
            "type": "point",
            "position": [5, 8, 5],
            "color": [0.8, 0.8, 0.8],
            "attenuation": [1, 0, 0],
        },
        {"type": "directional", "direction": [-1, -1, -1], "color": [0.2, 0.2, 0.2]},
        {
            "type": "spot",
            "position": [0, 5, 0],
            "direction": [0, -1, 0],
            "color": [1, 1, 1],
            "attenuation": [1, 0.1, 0.01],
            "angle": 30,
            "penumbra": 5,
        },
    ],
    "textures": {"wood": {"path": "textures/wood.png"}},
    "materials": {
        "red": {"diffuse": [0.8, 0.1, 0.1], "specular": [0.5, 0.5, 0.5], "shininess": 50},
        "glass": {"diffuse": [0, 0, 0], "transparent": [0.9, 0.9, 0.9], "ior": 1.5},
        "wood": {
            "texture": {"image": "wood", "repeat": [2, 2], "blend": 0.5, "filter": "bilinear"}
        },
    },
    "objects": [
        {"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "material": "wood"},
        {"type": "sphere", "center": [0, 1, 0], "radius": 1, "material": "glass"},
        {
            "type": "box",
            "min": [-0.5, 0, -0.5],
            "max": [0.5, 1, 0.5],
            "material": {"diffuse": [0.1, 0.2, 0.9]},
        },
        {"type": "cylinder", "radius": 0.5, "y0": 0, "y1": 2, "capped": False, "material": "red"},
        {"type": "cone", "radius": 0.5, "y0": 0, "y1": 1, "capped": True},
        {
            "type": "group",
            "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 30}}, {"translate": [2, 0, 0]}],
            "children": [
                {
                    "type": "sphere",
                    "transform": [
                        {"scale": [1, 0.5, 2]},
                        {"scale": 2},
                        {"matrix": [[1, 0.2, 0, 1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
                    ],
                },
            ],
        },
    ],
}


def broken(edit) -> dict:
    data = copy.deepcopy(VALID)
    edit(data)
    return data


def errors_of(data) -> list:
    with pytest.raises(SceneError) as info:
        parse_scene(data)
    errs = info.value.errors
    assert errs, "SceneError without errors"
    return errs


def test_valid_scene_parses():
    """The starting point of every case is valid (so each case breaks exactly one rule)."""
    scene = parse_scene(copy.deepcopy(VALID))
    assert len(scene.objects) == 6 and len(scene.lights) == 3
    parse_scene(json.dumps(VALID))  # and as JSON text


def _set(path: str, value):
    """An edit setting the value at ``path`` (``a.b[2].c``); value DELETE removes the key."""
    parts = [int(p) if p.isdigit() else p for p in re.findall(r"[^.\[\]]+", path)]

    def edit(d):
        for p in parts[:-1]:
            d = d[p]
        if value is DELETE:
            del d[parts[-1]]
        else:
            d[parts[-1]] = value

    return edit


DELETE = object()

# (id, edit, expected path, fragment of the message naming the rule)
CASES = [
    # ------------------------------------------------------------------ top level, version
    ("version 2", _set("version", 2), "version", "1"),
    ("version as text", _set("version", "1"), "version", "1"),
    ("camera missing", _set("camera", DELETE), "camera", "required"),
    # ------------------------------------------------------------------ camera
    ("fov_y 0", _set("camera.fov_y", 0), "camera.fov_y", "greater than 0"),
    ("fov_y negative", _set("camera.fov_y", -10), "camera.fov_y", "greater than 0"),
    ("fov_y 180", _set("camera.fov_y", 180), "camera.fov_y", "less than 180"),
    ("look_at == eye", _set("camera.look_at", [0, 1, 6]), "camera", "look_at must differ from eye"),
    ("up parallel", _set("camera.up", [0, 0, -3]), "camera", "parallel"),
    ("up zero", _set("camera.up", [0, 0, 0]), "camera", "non-zero"),
    ("eye too short", _set("camera.eye", [0, 1]), "camera.eye[2]", "required"),
    (
        "eye not a vector",
        _set("camera.eye", "0,1,6"),
        "camera.eye",
        "array",
    ),  # JSON-mode wording (strict validation)
    # ------------------------------------------------------------------ image
    ("width 0", _set("image.width", 0), "image.width", "greater than or equal to 1"),
    ("width 16385", _set("image.width", 16385), "image.width", "less than or equal to 16384"),
    ("height 0", _set("image.height", 0), "image.height", "greater than or equal to 1"),
    ("height 16385", _set("image.height", 16385), "image.height", "less than or equal to 16384"),
    ("width fractional", _set("image.width", 64.5), "image.width", "integer"),
    ("samples 2", _set("image.samples", 2), "image.samples", "perfect square"),
    ("samples 8", _set("image.samples", 8), "image.samples", "perfect square"),
    ("samples 0", _set("image.samples", 0), "image.samples", "greater than or equal to 1"),
    (
        "adaptive max_samples 12",
        _set("image.adaptive.max_samples", 12),
        "image.adaptive.max_samples",
        "perfect square",
    ),
    (
        "adaptive max_samples <= samples",
        _set("image.adaptive.max_samples", 4),
        "image",
        "larger than samples",
    ),
    (
        "adaptive threshold negative",
        _set("image.adaptive.threshold", -0.1),
        "image.adaptive.threshold",
        "greater than or equal to 0",
    ),
    (
        "adaptive threshold missing",
        _set("image.adaptive.threshold", DELETE),
        "image.adaptive.threshold",
        "required",
    ),
    ("max_depth -1", _set("image.max_depth", -1), "image.max_depth", "greater than or equal to 0"),
    ("max_depth 17", _set("image.max_depth", 17), "image.max_depth", "less than or equal to 16"),
    (
        "background negative",
        _set("image.background", [0, -0.5, 0]),
        "image.background[1]",
        "greater than or equal to 0",
    ),
    ("encoding unknown", _set("image.encoding", "gamma"), "image.encoding", "'srgb' or 'linear'"),
    # ------------------------------------------------------------------ colours, coefficients
    ("ambient negative", _set("ambient", [-0.1, 0, 0]), "ambient[0]", "greater than or equal to 0"),
    (
        "coefficient negative",
        _set("coefficients.ks", -1),
        "coefficients.ks",
        "greater than or equal to 0",
    ),
    (
        "light colour negative",
        _set("lights[0].color", [1, 1, -1]),
        "lights[0].color[2]",
        "greater than or equal to 0",
    ),
    (
        "diffuse negative",
        _set("materials.red.diffuse", [0.8, -0.1, 0.1]),
        "materials.red.diffuse[1]",
        "greater than or equal to 0",
    ),
    (
        "inline specular negative",
        _set("objects[2].material.specular", [-1, 0, 0]),
        "objects[2].material.specular[0]",
        "greater than or equal to 0",
    ),
    # ------------------------------------------------------------------ lights
    (
        "attenuation negative",
        _set("lights[0].attenuation", [1, -0.1, 0]),
        "lights[0].attenuation[1]",
        "greater than or equal to 0",
    ),
    (
        "spot attenuation negative",
        _set("lights[2].attenuation", [1, 0, -1]),
        "lights[2].attenuation[2]",
        "greater than or equal to 0",
    ),
    ("spot angle 0", _set("lights[2].angle", 0), "lights[2].angle", "greater than 0"),
    (
        "spot angle 90.5",
        _set("lights[2].angle", 90.5),
        "lights[2].angle",
        "less than or equal to 90",
    ),
    ("spot angle missing", _set("lights[2].angle", DELETE), "lights[2].angle", "required"),
    (
        "spot penumbra > angle",
        _set("lights[2].penumbra", 31),
        "lights[2]",
        "penumbra must be <= angle",
    ),
    (
        "spot penumbra negative",
        _set("lights[2].penumbra", -1),
        "lights[2].penumbra",
        "greater than or equal to 0",
    ),
    (
        "spot direction zero",
        _set("lights[2].direction", [0, 0, 0]),
        "lights[2].direction",
        "non-zero",
    ),
    (
        "directional direction zero",
        _set("lights[1].direction", [0, 0, 0]),
        "lights[1].direction",
        "non-zero",
    ),
    (
        "point position missing",
        _set("lights[0].position", DELETE),
        "lights[0].position",
        "required",
    ),
    ("light type unknown", _set("lights[0].type", "area"), "lights[0]", "'area'"),
    ("light type missing", _set("lights[1].type", DELETE), "lights[1]", "discriminator 'type'"),
    # ------------------------------------------------------------------ materials, textures
    (
        "shininess negative",
        _set("materials.red.shininess", -1),
        "materials.red.shininess",
        "greater than or equal to 0",
    ),
    ("ior 0", _set("materials.glass.ior", 0), "materials.glass.ior", "greater than 0"),
    (
        "ior negative inline",
        _set("objects[2].material.ior", -1.5),
        "objects[2].material.ior",
        "greater than 0",
    ),
    (
        "transparent negative",
        _set("materials.glass.transparent", [0.9, 0.9, -0.9]),
        "materials.glass.transparent[2]",
        "greater than or equal to 0",
    ),
    (
        "reflective negative",
        _set("materials.red.reflective", [-0.1, 0, 0]),
        "materials.red.reflective[0]",
        "greater than or equal to 0",
    ),
    (
        "texture repeat 0",
        _set("materials.wood.texture.repeat", [0, 1]),
        "materials.wood.texture.repeat[0]",
        "greater than 0",
    ),
    (
        "texture blend > 1",
        _set("materials.wood.texture.blend", 1.5),
        "materials.wood.texture.blend",
        "less than or equal to 1",
    ),
    (
        "texture blend < 0",
        _set("materials.wood.texture.blend", -0.5),
        "materials.wood.texture.blend",
        "greater than or equal to 0",
    ),
    (
        "texture filter unknown",
        _set("materials.wood.texture.filter", "cubic"),
        "materials.wood.texture.filter",
        "'nearest', 'bilinear' or 'bilinear-corner'",
    ),
    (
        "unknown material name",
        _set("objects[1].material", "gold"),
        "objects[1].material",
        "unknown material 'gold'",
    ),
    (
        "unknown material in a group",
        _set("objects[5].children[0].material", "gold"),
        "objects[5].children[0].material",
        "unknown material 'gold'",
    ),
    (
        "unknown texture (named material)",
        _set("materials.wood.texture.image", "oak"),
        "materials.wood.texture.image",
        "unknown texture 'oak'",
    ),
    (
        "unknown texture (inline material)",
        _set("objects[2].material", {"texture": {"image": "oak"}}),
        "objects[2].material.texture.image",
        "unknown texture 'oak'",
    ),
    (
        "texture with data and path",
        _set("textures.wood", {"path": "a.png", "data": "aGk="}),
        "textures.wood",
        "exactly one of data or path",
    ),
    (
        "texture with neither",
        _set("textures.wood", {}),
        "textures.wood",
        "exactly one of data or path",
    ),
    (
        "texture absolute path",
        _set("textures.wood.path", "/etc/passwd"),
        "textures.wood",
        "relative",
    ),
    (
        "texture drive path",
        _set("textures.wood.path", "C:\\tex\\wood.png"),
        "textures.wood",
        "relative",
    ),
    ("texture '..' path", _set("textures.wood.path", "../wood.png"), "textures.wood", ".."),
    (
        "texture inner '..' path",
        _set("textures.wood.path", "textures/../../wood.png"),
        "textures.wood",
        "..",
    ),
    # ------------------------------------------------------------------ shapes
    ("sphere radius 0", _set("objects[1].radius", 0), "objects[1].radius", "greater than 0"),
    (
        "sphere radius negative in a group",
        _set("objects[5].children[0].radius", -1),
        "objects[5].children[0].radius",
        "greater than 0",
    ),
    (
        "box min == max on y",
        _set("objects[2].max", [0.5, 0, 0.5]),
        "objects[2]",
        "min must be < max",
    ),
    (
        "box min > max on x",
        _set("objects[2].min", [0.6, 0, -0.5]),
        "objects[2]",
        "min must be < max",
    ),
    ("cylinder y0 == y1", _set("objects[3].y0", 2), "objects[3]", "y0 must be < y1"),
    ("cone y0 > y1", _set("objects[4].y0", 1.5), "objects[4]", "y0 must be < y1"),
    ("cylinder radius 0", _set("objects[3].radius", 0), "objects[3].radius", "greater than 0"),
    ("plane normal zero", _set("objects[0].normal", [0, 0, 0]), "objects[0].normal", "non-zero"),
    ("object type unknown", _set("objects[1].type", "torus"), "objects[1]", "'torus'"),
    ("object type a number", _set("objects[1].type", 5), "objects[1]", "'5'"),
    ("object type missing", _set("objects[1].type", DELETE), "objects[1]", "discriminator 'type'"),
    (
        "capped not a boolean",
        _set("objects[3].capped", "sometimes"),
        "objects[3].capped",
        "boolean",
    ),
    (
        "group with a material",
        _set("objects[5].material", "red"),
        "objects[5].material",
        "unknown key",
    ),
    # ------------------------------------------------------------------ transforms
    (
        "scale 0",
        _set("objects[1].transform", [{"scale": 0}]),
        "objects[1].transform[0]",
        "no zero factor",
    ),
    (
        "scale vector with a 0",
        _set("objects[5].children[0].transform[0]", {"scale": [1, 0, 1]}),
        "objects[5].children[0].transform[0]",
        "no zero factor",
    ),
    (
        "singular matrix",
        _set(
            "objects[1].transform",
            [{"matrix": [[1, 2, 0, 0], [2, 4, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}],
        ),
        "objects[1].transform",
        "singular",
    ),
    # Columns (1, 0, 0) and (1, 1e-13, 0): |det| = 1e-13 of the column lengths' product.
    (
        "near-singular matrix",
        _set(
            "objects[1].transform",
            [{"matrix": [[1, 1, 0, 0], [0, 1e-13, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}],
        ),
        "objects[1].transform",
        "near-singular",
    ),
    (
        "non-affine matrix",
        _set(
            "objects[1].transform",
            [{"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}],
        ),
        "objects[1].transform[0]",
        "affine",
    ),
    (
        "matrix with 3 rows",
        _set("objects[1].transform", [{"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]}]),
        "objects[1].transform[0].matrix[3]",
        "required",
    ),
    (
        "operation with two keys",
        _set("objects[1].transform", [{"translate": [1, 0, 0], "scale": 2}]),
        "objects[1].transform[0]",
        "exactly one of translate, scale, rotate, matrix",
    ),
    (
        "operation with no key",
        _set("objects[1].transform", [{}]),
        "objects[1].transform[0]",
        "exactly one of",
    ),
    (
        "rotate axis zero",
        _set("objects[5].transform[0].rotate.axis", [0, 0, 0]),
        "objects[5].transform[0].rotate.axis",
        "non-zero",
    ),
    (
        "rotate angle missing",
        _set("objects[5].transform[0].rotate.angle", DELETE),
        "objects[5].transform[0].rotate.angle",
        "required",
    ),
    (
        "singular group transform",
        _set("objects[5].transform", [{"scale": [1, 1, 0]}]),
        "objects[5].transform[0]",
        "no zero factor",
    ),
    # ------------------------------------------------------------------ unknown keys, every level
    *[
        (
            f"unknown key in {where or 'the scene'}",
            _set(f"{where}.bogus" if where else "bogus", 1),
            f"{where}.bogus" if where else "bogus",
            "unknown key",
        )
        for where in [
            "",
            "camera",
            "image",
            "image.adaptive",
            "coefficients",
            "lights[0]",
            "lights[1]",
            "lights[2]",
            "materials.red",
            "materials.wood.texture",
            "textures.wood",
            "objects[0]",
            "objects[1]",
            "objects[2]",
            "objects[3]",
            "objects[4]",
            "objects[5]",
            "objects[5].children[0]",
            "objects[2].material",
            "objects[5].transform[0]",
            "objects[5].transform[0].rotate",
        ]
    ],
    # A key of another shape or light is unknown too (no silent ignoring).
    ("sphere with a box key", _set("objects[1].min", [0, 0, 0]), "objects[1].min", "unknown key"),
    (
        "directional with a position",
        _set("lights[1].position", [0, 0, 0]),
        "lights[1].position",
        "unknown key",
    ),
    # ------------------------------------------------------------------ non-finite numbers
    ("NaN (Python dict)", _set("camera.fov_y", math.nan), "camera.fov_y", "finite"),
    ("Infinity (Python dict)", _set("objects[1].radius", math.inf), "objects[1].radius", "finite"),
    (
        "-Infinity in a vector",
        _set("lights[0].position", [0, -math.inf, 0]),
        "lights[0].position[1]",
        "finite",
    ),
    (
        "NaN in a matrix",
        _set("objects[5].children[0].transform[2].matrix[0][1]", math.nan),
        "objects[5].children[0].transform[2].matrix[0][1]",
        "finite",
    ),
]


@pytest.mark.parametrize("edit, path, fragment", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_rule_broken_once(edit, path, fragment):
    errs = errors_of(broken(edit))
    assert len(errs) == 1, f"one rule broken, {len(errs)} errors: {[str(e) for e in errs]}"
    (err,) = errs
    assert err.path == path, f"error names {err.path!r}, expected {path!r}: {err}"
    assert fragment.lower() in err.message.lower(), (
        f"message {err.message!r} does not say {fragment!r}"
    )
    # The printed form is "path: rule", as a user sees it.
    assert str(err) == f"{path}: {err.message}"


def _json_with(literal: str) -> str:
    """VALID as JSON text with the camera's fov_y replaced by a bare literal."""
    data = copy.deepcopy(VALID)
    data["camera"]["fov_y"] = "__X__"
    return json.dumps(data).replace('"__X__"', literal)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_json_literal(literal):
    """JSON text with NaN/Infinity (Python's json reads them; the format forbids them) is
    rejected, naming the value's path like every other error."""
    errs = errors_of(_json_with(literal))
    assert len(errs) == 1
    assert "finite" in errs[0].message.lower() or literal.strip("-") in errs[0].message
    assert errs[0].path == "camera.fov_y", f"the error names no path: {errs[0]}"


def test_malformed_json():
    errs = errors_of('{"camera": {"eye": [0, 1, 6], ')
    assert len(errs) == 1 and "json" in errs[0].message.lower()


def test_scene_not_an_object():
    (err,) = errors_of("[1, 2, 3]")
    assert "object" in err.message


def test_several_rules_broken_are_all_reported():
    data = broken(_set("objects[1].radius", 0))
    data["lights"][2]["angle"] = 0
    data["image"]["samples"] = 3
    data["materials"]["red"]["bogus"] = 1
    paths = {e.path for e in errors_of(data)}
    assert {"objects[1].radius", "lights[2].angle", "image.samples", "materials.red.bogus"} <= paths


def test_composed_transform_near_singular():
    """Each operation is fine, but the group's shear composed with the child's is
    near-singular (|det| 1e-14 of the column lengths): an error naming the child, caught
    when the scene is read, not a bare ValueError from the compiler later."""
    shear = {"matrix": [[1, 1, 0, 0], [0, 1e-7, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}
    data = broken(
        _set(
            "objects[5]",
            {
                "type": "group",
                "transform": [shear],
                "children": [{"type": "sphere", "transform": [shear]}],
            },
        )
    )
    errs = errors_of(data)
    assert any(
        e.path.startswith("objects[5].children[0]") and "singular" in e.message for e in errs
    ), [str(e) for e in errs]


@pytest.mark.parametrize(
    ("value", "rule"),
    [
        ("640", "valid integer"),
        (True, "valid integer"),
        (640.5, "valid integer"),
        ([640], "valid integer"),
    ],
)
def test_numbers_are_strict(value, rule):
    """A string, a boolean or a fraction is not an integer (no silent coercion)."""
    errs = errors_of(broken(_set("image.width", value)))
    assert [e.path for e in errs] == ["image.width"], [str(e) for e in errs]
    assert rule in errs[0].message.lower()
