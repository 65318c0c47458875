"""The CS1230 importer: every field of the course format handled or refused by path.

No OpenCL and no conformance data needed: small scenefiles written here.
"""

from __future__ import annotations

import base64
import copy
import json
import math

import numpy as np
import pytest
from tessera.errors import SceneError
from tessera.formats.cs1230 import STAGES, convert_cs1230, is_cs1230, load_any_scene, texture_root
from tessera.scene import Scene, parse_scene
from tessera.scene.model import Group, TransformOp, compose


def course(groups=None, **extra) -> dict:
    """A minimal valid scenefile (camera at +z looking at the origin)."""
    d = {
        "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.5, "specularCoeff": 0.5},
        "cameraData": {
            "position": [0.0, 0.0, 5.0],
            "up": [0.0, 1.0, 0.0],
            "heightAngle": 45.0,
            "focus": [0.0, 0.0, 0.0],
        },
        "groups": groups if groups is not None else [{"primitives": [{"type": "sphere"}]}],
    }
    d.update(extra)
    return d


def paths(exc: pytest.ExceptionInfo) -> list[str]:
    return [e.path for e in exc.value.errors]


def refused(data: dict, **kw) -> list[str]:
    with pytest.raises(SceneError) as exc:
        convert_cs1230(data, **kw)
    return paths(exc)


def world_shapes(scene: dict) -> list[tuple[dict, np.ndarray]]:
    """(shape, world matrix) of every primitive of a converted scene, via the scene model."""
    model = parse_scene(scene)
    out = []

    def walk(objs, parent):
        for o in objs:
            m = parent @ compose(o.transform)
            if isinstance(o, Group):
                walk(o.children, m)
            else:
                out.append((o, m))

    walk(model.objects, np.eye(4))
    return out


# --------------------------------------------------------------------------- detection, defaults


def test_detected_by_global_or_camera_data():
    assert is_cs1230(course())
    assert is_cs1230({"globalData": {}})
    assert is_cs1230({"cameraData": {}})
    assert not is_cs1230({"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]}})
    assert not is_cs1230([1, 2])


def test_scene_settings_and_defaults():
    s = convert_cs1230(course())
    parse_scene(s)
    assert s["image"]["width"] == 1024 and s["image"]["height"] == 768
    assert s["image"]["encoding"] == "linear"
    assert s["image"]["background"] == [0.0, 0.0, 0.0]
    assert s["image"]["samples"] == 1
    assert s["ambient"] == [1.0, 1.0, 1.0]
    assert s["coefficients"] == {"ka": 0.5, "kd": 1.0, "ks": 0.5}  # kd lives in O_d
    assert s["camera"] == {
        "eye": [0.0, 0.0, 5.0],
        "look_at": [0.0, 0.0, 0.0],
        "up": [0.0, 1.0, 0.0],
        "fov_y": 45.0,
    }


def test_default_stage_is_illuminate():
    img = convert_cs1230(course())["image"]
    assert (img["shadows"], img["max_depth"], img["clamp_bounces"]) == (True, 4, True)
    assert STAGES["illuminate"]["max_depth"] == 4


def test_size_override():
    s = convert_cs1230(course(), width=256, height=192)
    assert (s["image"]["width"], s["image"]["height"]) == (256, 192)


def test_default_material_is_the_courses():
    (shape,) = convert_cs1230(course())["objects"]
    m = shape["material"]
    assert m["diffuse"] == [0.5, 0.5, 0.5]  # [1, 1, 1] times kd
    assert m["ambient"] == [0.0, 0.0, 0.0]  # not Tessera's "= diffuse"
    assert m["specular"] == [0.0, 0.0, 0.0]
    assert m["shininess"] == 0.0  # not Tessera's 32
    assert m["reflective"] == [0.0, 0.0, 0.0]
    assert m["transparent"] == [0.0, 0.0, 0.0]
    assert "texture" not in m and "ior" not in m


def test_material_values_and_global_weights():
    prim = {
        "type": "cube",
        "ambient": [0.1, 0.2, 0.3],
        "diffuse": [0.4, 0.6, 0.8],
        "specular": [1.0, 1.0, 1.0],
        "shininess": 25,
        "reflective": [0.5, 0.5, 0.5],
        "transparent": [0.8, 0.8, 0.8],
        "ior": 1.5,
    }
    d = course([{"primitives": [prim]}])
    d["globalData"] = {
        "ambientCoeff": 0.3,
        "diffuseCoeff": 0.5,
        "specularCoeff": 0.4,
        "transparentCoeff": 0.25,
    }
    (shape,) = convert_cs1230(d)["objects"]
    m = shape["material"]
    assert m["ambient"] == [0.1, 0.2, 0.3]
    assert m["diffuse"] == pytest.approx([0.2, 0.3, 0.4])  # kd * O_d
    assert m["specular"] == [1.0, 1.0, 1.0] and m["shininess"] == 25.0
    assert m["reflective"] == pytest.approx([0.2, 0.2, 0.2])  # ks * O_r
    assert m["transparent"] == pytest.approx([0.2, 0.2, 0.2])  # kt * O_t
    assert m["ior"] == 1.5


def test_transparent_coeff_defaults_to_zero():
    d = course([{"primitives": [{"type": "sphere", "transparent": [1, 1, 1]}]}])
    (shape,) = convert_cs1230(d)["objects"]
    assert shape["material"]["transparent"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("kind", "expected"),
    [
        ("cube", {"type": "box", "min": [-0.5, -0.5, -0.5], "max": [0.5, 0.5, 0.5]}),
        ("sphere", {"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 0.5}),
        ("cylinder", {"type": "cylinder", "radius": 0.5, "y0": -0.5, "y1": 0.5, "capped": True}),
        ("cone", {"type": "cone", "radius": 0.5, "y0": -0.5, "y1": 0.5, "capped": True}),
    ],
)
def test_unit_primitives(kind, expected):
    (shape,) = convert_cs1230(course([{"primitives": [{"type": kind}]}]))["objects"]
    shape = dict(shape)
    shape.pop("material")
    assert shape == expected


def test_camera_look_is_a_direction():
    d = course()
    del d["cameraData"]["focus"]
    d["cameraData"]["look"] = [1.0, -1.0, -2.0]
    d["cameraData"]["position"] = [1.0, 2.0, 3.0]
    cam = convert_cs1230(d)["camera"]
    assert cam["eye"] == [1.0, 2.0, 3.0]
    assert cam["look_at"] == [2.0, 1.0, 1.0]


def test_lens_refused_without_a_stage_and_ignored_with_one():
    d = course()
    d["cameraData"].update({"aperture": 0.01, "focalLength": 3.0})
    assert refused(d) == ["cameraData.aperture"]
    for stage in ("intersect", "illuminate"):
        assert convert_cs1230(d, stage=stage)["camera"]["fov_y"] == 45.0
    d["cameraData"]["aperture"] = 0  # a pinhole: nothing to refuse
    convert_cs1230(d)


# --------------------------------------------------------------------------- transforms


def _matrix(translate, rotate, scale, matrix) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = translate
    r = TransformOp(rotate={"axis": rotate[:3], "angle": rotate[3]}).to_matrix()
    s = np.diag([*scale, 1.0])
    return t @ r @ s @ np.asarray(matrix, dtype=np.float64)


MATRIX = [[1.0, 0.2, 0.0, 0.5], [0.0, 1.0, 0.3, -1.0], [0.1, 0.0, 1.0, 2.0], [0.0, 0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "order",
    [
        ("translate", "rotate", "scale", "matrix"),
        ("matrix", "scale", "rotate", "translate"),
        ("scale", "matrix", "translate", "rotate"),
    ],
)
def test_transform_order_is_fixed_whatever_the_key_order(order):
    values = {
        "translate": [1.0, 2.0, 3.0],
        "rotate": [0.0, 1.0, 1.0, 30.0],
        "scale": [2.0, 0.5, 3.0],
        "matrix": MATRIX,
    }
    group = {k: values[k] for k in order}
    group["primitives"] = [{"type": "cube"}]
    ((_, m),) = world_shapes(convert_cs1230(course([group])))
    expected = _matrix(values["translate"], values["rotate"], values["scale"], MATRIX)
    np.testing.assert_allclose(m, expected, atol=1e-12)


def test_nested_groups_apply_the_parent_after_the_child():
    child = {"translate": [1.0, 0.0, 0.0], "primitives": [{"type": "sphere"}]}
    parent = {"rotate": [0.0, 0.0, 1.0, 90.0], "scale": [2.0, 2.0, 2.0], "groups": [child]}
    ((_, m),) = world_shapes(convert_cs1230(course([parent])))
    # the sphere's centre: translated to (1, 0, 0), scaled to (2, 0, 0), rotated to (0, 2, 0)
    np.testing.assert_allclose(m @ [0, 0, 0, 1], [0, 2, 0, 1], atol=1e-12)


def test_matrix_rows_are_rows():
    group = {
        "matrix": [[1, 0, 0, 4], [0, 1, 0, 5], [0, 0, 1, 6], [0, 0, 0, 1]],
        "primitives": [{"type": "cube"}],
    }
    ((_, m),) = world_shapes(convert_cs1230(course([group])))
    np.testing.assert_allclose(m[:3, 3], [4, 5, 6])


@pytest.mark.parametrize(
    ("group", "path"),
    [
        ({"scale": [1.0, 0.0, 1.0]}, "groups[0].scale"),
        ({"rotate": [0.0, 0.0, 0.0, 45.0]}, "groups[0].rotate"),
        ({"rotate": [0.0, 1.0, 0.0]}, "groups[0].rotate"),
        ({"translate": [1.0, "x", 2.0]}, "groups[0].translate[1]"),
        ({"translate": [1.0, 2.0]}, "groups[0].translate"),
        (
            {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]},
            "groups[0].matrix[3]",
        ),
        ({"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]]}, "groups[0].matrix"),
        ({"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "groups[0].matrix"),
    ],
)
def test_bad_transforms_are_refused_by_path(group, path):
    group = dict(group, primitives=[{"type": "cube"}])
    assert path in refused(course([group]))


# --------------------------------------------------------------------------- lights


def test_lights_inside_transformed_groups():
    groups = [
        {
            "translate": [1.0, 2.0, 3.0],
            "lights": [{"type": "point", "color": [1, 1, 1], "attenuationCoeff": [1, 0, 0]}],
        },
        {
            "rotate": [0.0, 0.0, 1.0, 90.0],
            "lights": [
                {"type": "directional", "color": [0.5, 0.5, 0.5], "direction": [1.0, 0.0, 0.0]}
            ],
        },
        {
            "translate": [0.0, 4.0, 0.0],
            "groups": [
                {
                    "rotate": [1.0, 0.0, 0.0, 90.0],
                    "lights": [
                        {
                            "type": "spot",
                            "color": [1, 0, 0],
                            "direction": [0.0, 0.0, 1.0],
                            "angle": 30,
                            "penumbra": 10,
                            "attenuationCoeff": [0.8, 0.05, 0.0],
                        }
                    ],
                }
            ],
        },
        {"primitives": [{"type": "sphere"}]},
    ]
    s = convert_cs1230(course(groups), stage="illuminate")
    point, directional, spot = s["lights"]
    assert point["type"] == "point" and point["position"] == pytest.approx([1, 2, 3])
    assert point["attenuation"] == [1.0, 0.0, 0.0]
    assert directional["direction"] == pytest.approx([0, 1, 0], abs=1e-12)
    assert spot["position"] == pytest.approx([0, 4, 0])
    assert spot["direction"] == pytest.approx([0, -1, 0], abs=1e-12)
    assert (spot["angle"], spot["penumbra"], spot["attenuation"]) == (30.0, 10.0, [0.8, 0.05, 0.0])
    parse_scene(s)


def test_intersect_stage_renders_directional_lights_only():
    groups = [
        {"lights": [{"type": "directional", "color": [1, 1, 1], "direction": [0, -1, 0]}]},
        {
            "translate": [0, 3, 0],
            "lights": [{"type": "point", "color": [1, 1, 1], "attenuationCoeff": [1, 0, 0]}],
        },
        {"primitives": [{"type": "cube"}]},
    ]
    s = convert_cs1230(course(groups), stage="intersect")
    assert [light["type"] for light in s["lights"]] == ["directional"]
    assert (s["image"]["shadows"], s["image"]["max_depth"]) == (False, 0)
    s = convert_cs1230(course(groups), stage="illuminate")
    assert [light["type"] for light in s["lights"]] == ["directional", "point"]


@pytest.mark.parametrize(
    ("light", "path"),
    [
        ({"type": "area", "color": [1, 1, 1], "width": 1, "height": 1}, "groups[0].lights[0].type"),
        ({"type": "laser", "color": [1, 1, 1]}, "groups[0].lights[0].type"),
        ({"color": [1, 1, 1]}, "groups[0].lights[0].type"),
        ({"type": "point", "color": [1, 1, 1]}, "groups[0].lights[0].attenuationCoeff"),
        ({"type": "directional", "color": [1, 1, 1]}, "groups[0].lights[0].direction"),
        (
            {"type": "directional", "color": [1, 1, 1], "direction": [0, 0, 0]},
            "groups[0].lights[0].direction",
        ),
        (
            {"type": "directional", "color": [-1, 1, 1], "direction": [0, -1, 0]},
            "groups[0].lights[0].color",
        ),
        (
            {"type": "directional", "color": [1, 1], "direction": [0, -1, 0]},
            "groups[0].lights[0].color",
        ),
        (
            {
                "type": "point",
                "color": [1, 1, 1],
                "attenuationCoeff": [1, 0, 0],
                "direction": [0, 1, 0],
            },
            "groups[0].lights[0].direction",
        ),
        (
            {"type": "point", "color": [1, 1, 1], "attenuationCoeff": [1, 0, 0], "intensity": 2},
            "groups[0].lights[0].intensity",
        ),
        (
            {"type": "point", "color": [1, 1, 1], "attenuationCoeff": [1, 0, 0], "glow": 1},
            "groups[0].lights[0].glow",
        ),
        (
            {
                "type": "spot",
                "color": [1, 1, 1],
                "direction": [0, -1, 0],
                "angle": 120,
                "penumbra": 0,
                "attenuationCoeff": [1, 0, 0],
            },
            "groups[0].lights[0].angle",
        ),
        (
            {
                "type": "spot",
                "color": [1, 1, 1],
                "direction": [0, -1, 0],
                "angle": 20,
                "penumbra": 30,
                "attenuationCoeff": [1, 0, 0],
            },
            "groups[0].lights[0].penumbra",
        ),
        (
            {
                "type": "spot",
                "color": [1, 1, 1],
                "direction": [0, -1, 0],
                "attenuationCoeff": [1, 0, 0],
            },
            "groups[0].lights[0].angle",
        ),
    ],
)
def test_bad_lights_are_refused_by_path(light, path):
    assert path in refused(course([{"lights": [light]}]))


# --------------------------------------------------------------------------- templates


def test_template_groups_are_instanced_by_name():
    templates = [
        {
            "name": "lamp",
            "translate": [0.0, 1.0, 0.0],
            "lights": [{"type": "point", "color": [1, 1, 1], "attenuationCoeff": [1, 0, 0]}],
            "primitives": [{"type": "cone", "diffuse": [1, 0, 0]}],
        }
    ]
    groups = [
        {"translate": [-2.0, 0.0, 0.0], "groups": [{"name": "lamp"}]},
        {"translate": [2.0, 0.0, 0.0], "groups": [{"name": "lamp"}]},
    ]
    s = convert_cs1230(course(groups, templateGroups=templates))
    shapes = world_shapes(s)
    assert [sh.type for sh, _ in shapes] == ["cone", "cone"]
    centres = sorted(tuple(np.round((m @ [0, 0, 0, 1])[:3], 12)) for _, m in shapes)
    assert centres == [(-2.0, 1.0, 0.0), (2.0, 1.0, 0.0)]
    assert sorted(tuple(light["position"]) for light in s["lights"]) == [
        (-2.0, 1.0, 0.0),
        (2.0, 1.0, 0.0),
    ]


def test_a_template_is_not_rendered_unless_used():
    templates = [{"name": "unused", "primitives": [{"type": "cube"}]}]
    s = convert_cs1230(course([{"primitives": [{"type": "sphere"}]}], templateGroups=templates))
    assert [o["type"] for o in s["objects"]] == ["sphere"]


def test_templates_see_the_templates_before_them():
    templates = [
        {"name": "leaf", "primitives": [{"type": "sphere"}]},
        {
            "name": "pair",
            "groups": [{"name": "leaf"}, {"translate": [1, 0, 0], "groups": [{"name": "leaf"}]}],
        },
    ]
    groups = [
        {"groups": [{"name": "pair"}]},
        {"translate": [0, 5, 0], "groups": [{"name": "pair"}]},
    ]
    s = convert_cs1230(course(groups, templateGroups=templates))
    assert len(world_shapes(s)) == 4


def test_a_reference_ignores_the_groups_other_keys_as_the_course_does():
    templates = [{"name": "ball", "primitives": [{"type": "sphere"}]}]
    groups = [{"name": "ball", "translate": [9, 9, 9]}]
    ((_, m),) = world_shapes(convert_cs1230(course(groups, templateGroups=templates)))
    np.testing.assert_allclose(m, np.eye(4))


def test_a_group_named_like_no_template_is_a_plain_group():
    groups = [{"name": "just a label", "translate": [1, 0, 0], "primitives": [{"type": "cube"}]}]
    ((_, m),) = world_shapes(convert_cs1230(course(groups)))
    np.testing.assert_allclose(m[:3, 3], [1, 0, 0])


def test_a_reference_reads_nothing_but_the_name_and_sees_earlier_templates_only():
    """A group naming a template is not validated beyond its name (the course's parser reads
    nothing else of it); inside a template, a later template's name is a plain group's."""
    templates = [
        {
            "name": "a",
            "groups": [{"name": "b", "translate": [0, 2, 0], "primitives": [{"type": "cube"}]}],
        },
        {"name": "b", "primitives": [{"type": "sphere"}]},
    ]
    groups = [{"name": "a", "bogus": 1, "translate": "not read"}, {"name": "b"}]
    shapes = world_shapes(convert_cs1230(course(groups, templateGroups=templates)))
    assert [(s.type, tuple(m[:3, 3])) for s, m in shapes] == [
        ("box", (0, 2, 0)),
        ("sphere", (0, 0, 0)),
    ]
    templates[0]["groups"][0]["bogus"] = 1  # a plain group: validated
    assert refused(course(groups, templateGroups=templates)) == [
        "templateGroups[0].groups[0].bogus"
    ]


def test_template_errors():
    selfish = [{"name": "loop", "primitives": [{"type": "cube"}], "groups": [{"name": "loop"}]}]
    assert "templateGroups[0]" in refused(
        course([{"groups": [{"name": "loop"}]}], templateGroups=selfish)
    )
    dup = [{"name": "a", "primitives": []}, {"name": "a", "primitives": []}]
    assert "templateGroups[1].name" in refused(course(templateGroups=dup))
    nameless = [{"primitives": [{"type": "cube"}]}]
    assert "templateGroups[0].name" in refused(course(templateGroups=nameless))
    bad_inside = [{"name": "t", "primitives": [{"type": "torus"}]}]
    assert "templateGroups[0].primitives[0].type" in refused(course(templateGroups=bad_inside))


def test_exponential_templates_are_bounded(monkeypatch):
    import tessera.formats.cs1230.importer as importer

    monkeypatch.setattr(importer, "MAX_PRIMITIVES", 100)
    templates = [{"name": "t0", "primitives": [{"type": "sphere"}]}]
    for i in range(1, 10):  # t9 is 2^9 = 512 spheres
        templates.append(
            {
                "name": f"t{i}",
                "groups": [
                    {"name": f"t{i - 1}"},
                    {"translate": [1, 0, 0], "groups": [{"name": f"t{i - 1}"}]},
                ],
            }
        )
    assert refused(course([{"groups": [{"name": "t9"}]}], templateGroups=templates)) == [
        "templateGroups"
    ]


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("kind", ["torus", "octahedron", "capsule", "teapot", 3])
def test_unsupported_primitives_are_refused(kind):
    prim = {"type": kind}
    with pytest.raises(SceneError) as exc:
        convert_cs1230(
            course(
                [{"translate": [0, 0, 0]}, {"groups": [{"primitives": [{"type": "cube"}, prim]}]}]
            )
        )
    (e,) = exc.value.errors
    assert e.path == "groups[1].groups[0].primitives[1].type"


def test_meshes_pass_on_their_file_or_embed_it(tmp_path):
    # Without the scene's folder the path is passed on (a server resolves it).
    out = convert_cs1230(course([{"primitives": [{"type": "mesh", "meshFile": "meshes/m.obj"}]}]))
    (mesh,) = out["objects"]  # an identity group is flattened away
    assert mesh["type"] == "mesh" and mesh["file"] == "meshes/m.obj"
    # With it, meshFile is relative to the grandparent (like textureFile) and embedded.
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3 4\n")
    (tmp_path / "scenes").mkdir()
    d = course([{"primitives": [{"type": "mesh", "meshFile": "meshes/m.obj"}]}])
    out = convert_cs1230(d, base_dir=tmp_path / "scenes")
    (mesh,) = out["objects"]
    assert mesh["vertices"][1] == [1.0, 0.0, 0.0]
    assert mesh["faces"] == [[0, 1, 2], [0, 2, 3]]  # the quad split into a fan
    d = course([{"primitives": [{"type": "mesh", "meshFile": "meshes/nope.obj"}]}])
    with pytest.raises(SceneError) as exc:
        convert_cs1230(d, base_dir=tmp_path / "scenes")
    (e,) = exc.value.errors
    assert e.path == "groups[0].primitives[0].meshFile" and "not found" in e.message
    with pytest.raises(SceneError) as exc:
        convert_cs1230(course([{"primitives": [{"type": "mesh"}]}]))
    assert [e.path for e in exc.value.errors] == ["groups[0].primitives[0].meshFile"]


@pytest.mark.parametrize(
    ("prim", "path"),
    [
        ({"type": "cube", "bumpMapFile": "b.png"}, "groups[0].primitives[0].bumpMapFile"),
        ({"type": "cube", "glossiness": 1}, "groups[0].primitives[0].glossiness"),
        ({"type": "cube", "diffuse": [1, 0]}, "groups[0].primitives[0].diffuse"),
        ({"type": "cube", "diffuse": [1, -1, 0]}, "groups[0].primitives[0].diffuse"),
        ({"type": "cube", "shininess": -1}, "groups[0].primitives[0].shininess"),
        ({"type": "cube", "shininess": True}, "groups[0].primitives[0].shininess"),
        ({"type": "cube", "ior": 0}, "groups[0].primitives[0].ior"),
        ({"type": "cube", "blend": 1.5}, "groups[0].primitives[0].blend"),
        (
            {"type": "cube", "textureFile": "t.png", "textureU": 0},
            "groups[0].primitives[0].textureU",
        ),
        ({"type": "cube", "textureFile": ""}, "groups[0].primitives[0].textureFile"),
        ({"type": "cube", "textureFile": "../t.png"}, "groups[0].primitives[0].textureFile"),
        ({}, "groups[0].primitives[0].type"),
    ],
)
def test_bad_primitives_are_refused_by_path(prim, path):
    assert path in refused(course([{"primitives": [prim]}]))


@pytest.mark.parametrize(
    ("change", "path"),
    [
        (lambda d: d.pop("globalData"), "globalData"),
        (lambda d: d["globalData"].pop("diffuseCoeff"), "globalData.diffuseCoeff"),
        (lambda d: d["globalData"].update(ambientCoeff=-1), "globalData.ambientCoeff"),
        (lambda d: d["globalData"].update(shadowCoeff=1), "globalData.shadowCoeff"),
        (lambda d: d.update(lights=[]), "lights"),
        (lambda d: d["cameraData"].pop("up"), "cameraData.up"),
        (lambda d: d["cameraData"].pop("focus"), "cameraData"),
        (lambda d: d["cameraData"].update(look=[0, 0, -1]), "cameraData"),
        (lambda d: d["cameraData"].update(heightAngle=180), "cameraData.heightAngle"),
        (lambda d: d["cameraData"].update(up=[0, 0, 1]), "cameraData.up"),
        (lambda d: d["cameraData"].update(focus=[0, 0, 5]), "cameraData.focus"),
        (lambda d: d["cameraData"].update(fov=3), "cameraData.fov"),
        (lambda d: d["cameraData"].update(position=[0, float("nan"), 5]), "cameraData.position[1]"),
        (lambda d: d.update(groups={"primitives": []}), "groups"),
        (lambda d: d["groups"][0].update(children=[]), "groups[0].children"),
    ],
)
def test_bad_scenefiles_are_refused_by_path(change, path):
    d = course()
    change(d)
    assert path in refused(d)


def test_every_problem_is_reported_at_once():
    d = course([{"primitives": [{"type": "mesh"}, {"type": "torus"}]}])
    d["cameraData"]["heightAngle"] = -1
    assert sorted(refused(d)) == [
        "cameraData.heightAngle",
        "groups[0].primitives[0].meshFile",
        "groups[0].primitives[1].type",
    ]


def test_errors_name_the_rule_and_the_key_meant():
    d = course([{"translate": None, "primitives": [{"type": "cube", "difuse": [1, 0, 0]}]}])
    with pytest.raises(SceneError) as exc:
        convert_cs1230(d)
    assert [str(e) for e in exc.value.errors] == [
        "groups[0].translate: must not be null (give a value or leave the key out)",
        "groups[0].primitives[0].difuse: unknown key (not part of the CS1230 format); "
        "did you mean 'diffuse'?",
    ]


def test_the_document_is_checked_whatever_the_stage():
    """A malformed textureFile is refused in every stage; a texture file that is not there
    matters only where the stage renders textures."""
    assert refused(_textured(""), stage="intersect") == ["groups[0].primitives[0].textureFile"]
    assert "textures" not in convert_cs1230(_textured("../t.png"), stage="intersect")
    assert refused(_textured("../t.png"), stage="illuminate") == [
        "groups[0].primitives[0].textureFile"
    ]


def test_unknown_stage():
    with pytest.raises(SceneError) as exc:
        convert_cs1230(course(), stage="antialias")
    assert paths(exc) == ["stage"]


# --------------------------------------------------------------------------- textures


def _textured(file="textures/tex.png", **kw) -> dict:
    prim = {"type": "cube", "textureFile": file, "blend": 0.75, "textureU": 2, "textureV": 3, **kw}
    return course([{"primitives": [prim]}])


def test_texture_paths_as_written_without_a_base_dir():
    s = convert_cs1230(_textured())
    assert s["textures"] == {"textures/tex.png": {"path": "textures/tex.png"}}
    tex = s["objects"][0]["material"]["texture"]
    assert tex == {
        "image": "textures/tex.png",
        "repeat": [2.0, 3.0],
        "blend": 0.75,
        "filter": "nearest",
    }


def test_blend_defaults_to_zero_and_repeat_to_one():
    d = course([{"primitives": [{"type": "cube", "textureFile": "textures/tex.png"}]}])
    tex = convert_cs1230(d)["objects"][0]["material"]["texture"]
    assert (tex["blend"], tex["repeat"]) == (0.0, [1.0, 1.0])


@pytest.fixture
def course_tree(tmp_path):
    """<tmp>/illuminate/required/textures/tex.png and a scene in .../required/topic/."""
    root = tmp_path / "illuminate" / "required"
    (root / "textures").mkdir(parents=True)
    (root / "topic").mkdir()
    png = b"\x89PNG\r\n\x1a\n fake bytes"
    (root / "textures" / "tex.png").write_bytes(png)
    scene = root / "topic" / "scene.json"
    scene.write_text(json.dumps(_textured()))
    return scene, png


def test_textures_resolve_against_the_grandparent_folder(course_tree):
    scene, png = course_tree
    assert texture_root(scene) == scene.parent.parent.resolve()
    s = convert_cs1230(json.loads(scene.read_text()), base_dir=scene.parent, embed_textures=True)
    (entry,) = s["textures"].values()
    assert base64.b64decode(entry["data"]) == png
    # not embedded: relative to the texture root, or to another folder above the texture
    s = convert_cs1230(json.loads(scene.read_text()), base_dir=scene.parent)
    assert s["textures"] == {"textures/tex.png": {"path": "textures/tex.png"}}
    s = convert_cs1230(
        json.loads(scene.read_text()), base_dir=scene.parent, relative_to=scene.parents[2]
    )
    assert list(s["textures"].values()) == [{"path": "required/textures/tex.png"}]
    p = "groups[0].primitives[0].textureFile"
    assert refused(
        json.loads(scene.read_text()), base_dir=scene.parent, relative_to=scene.parent
    ) == [p]


def test_missing_texture_file(course_tree):
    scene, _ = course_tree
    d = _textured("textures/nope.png")
    with pytest.raises(SceneError) as exc:
        convert_cs1230(d, base_dir=scene.parent, embed_textures=True)
    assert paths(exc) == ["groups[0].primitives[0].textureFile"]
    assert "not found" in exc.value.errors[0].message


def test_intersect_stage_has_no_textures():
    s = convert_cs1230(_textured(), stage="intersect")
    assert "textures" not in s and "texture" not in s["objects"][0]["material"]


def test_one_texture_entry_per_file():
    prims = [
        {"type": "cube", "textureFile": "textures/a.png"},
        {"type": "sphere", "textureFile": "textures/a.png"},
    ]
    s = convert_cs1230(course([{"primitives": prims}]))
    assert list(s["textures"]) == ["textures/a.png"]


# --------------------------------------------------------------------------- load_any_scene


TESSERA = {"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "objects": [{"type": "sphere"}]}


def test_load_any_scene_takes_both_formats():
    assert isinstance(load_any_scene(copy.deepcopy(TESSERA)), Scene)
    assert load_any_scene(json.dumps(TESSERA)).image.width == 640
    s = load_any_scene(course())
    assert s.image.width == 1024 and s.image.encoding == "linear"
    s = load_any_scene(json.dumps(course()).encode(), stage="intersect", width=320, height=240)
    assert (s.image.width, s.image.max_depth, s.image.shadows) == (320, 0, False)


def test_load_any_scene_stated_format():
    with pytest.raises(SceneError):  # a Tessera scene read as a course scenefile
        load_any_scene(copy.deepcopy(TESSERA), kind="cs1230")
    with pytest.raises(SceneError) as exc:  # a course scenefile read as a Tessera scene
        load_any_scene(course(), kind="tessera")
    assert "globalData" in paths(exc)


def test_stage_is_for_course_scenefiles_only():
    with pytest.raises(SceneError) as exc:
        load_any_scene(copy.deepcopy(TESSERA), stage="intersect")
    assert paths(exc) == ["stage"]


def test_load_any_scene_embeds_textures_with_a_base_dir(course_tree):
    scene, png = course_tree
    s = load_any_scene(scene.read_text(), base_dir=scene.parent)
    (tex,) = s.textures.values()
    assert tex.path is None and base64.b64decode(tex.data) == png
    s = load_any_scene(scene.read_text())  # HTTP: the server resolves the path
    assert [t.path for t in s.textures.values()] == ["textures/tex.png"]


def test_converted_rotation_matches_the_course_convention():
    """glm::rotate(angle, axis) is right-handed: +90 about z takes +x to +y."""
    group = {
        "rotate": [0, 0, 1, 90],
        "groups": [{"translate": [1, 0, 0], "primitives": [{"type": "sphere"}]}],
    }
    ((_, m),) = world_shapes(convert_cs1230(course([group])))
    np.testing.assert_allclose(m @ [0, 0, 0, 1], [0, 1, 0, 1], atol=1e-12)
    assert math.isclose(np.linalg.det(m[:3, :3]), 1.0)


# --------------------------------------------------------------------------- tessera convert


def test_cli_convert_writes_paths_relative_to_the_output(course_tree, capsys):
    from tessera.cli import main

    scene, _ = course_tree
    out = scene.parents[1] / "converted.json"  # in the texture root
    assert main(["convert", str(scene), "-o", str(out), "--stage", "intersect"]) == 0
    s = json.loads(out.read_text())
    assert s["image"]["max_depth"] == 0 and "textures" not in s  # the intersect stage has none
    assert main(["convert", str(scene), "-o", str(out)]) == 0
    s = json.loads(out.read_text())
    assert s["textures"] == {"textures/tex.png": {"path": "textures/tex.png"}}
    parse_scene(s)


def test_cli_convert_refuses_with_paths(course_tree, tmp_path, capsys):
    from tessera.cli import main

    scene, png = course_tree
    elsewhere = tmp_path / "out" / "s.json"
    elsewhere.parent.mkdir()
    assert main(["convert", str(scene), "-o", str(elsewhere)]) == 2
    assert "groups[0].primitives[0].textureFile" in capsys.readouterr().err
    assert not elsewhere.exists()
    assert main(["convert", str(scene), "-o", str(elsewhere), "--embed-textures"]) == 0
    (tex,) = json.loads(elsewhere.read_text())["textures"].values()
    assert base64.b64decode(tex["data"]) == png
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(course([{"primitives": [{"type": "mesh", "meshFile": "x.obj"}]}])))
    assert main(["convert", str(bad), "-o", "-"]) == 2
    assert "groups[0].primitives[0].meshFile: mesh file not found" in capsys.readouterr().err
    tessera = tmp_path / "t.json"
    tessera.write_text(json.dumps(TESSERA))
    assert main(["convert", str(tessera), "-o", "-"]) == 2


def test_cli_convert_to_stdout(tmp_path, capsys):
    from tessera.cli import main

    src = tmp_path / "s.json"
    src.write_text(json.dumps(course()))
    assert main(["convert", str(src), "-o", "-", "--width", "64", "--height", "48"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["image"]["width"], s["image"]["height"]) == (64, 48)
