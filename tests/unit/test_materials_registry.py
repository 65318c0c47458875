"""The registry of material models (tessera/materials/) is the one list of models: the
scene model's union, the kernel codes, the ``has_<model>`` flags, the kernel sources and
the calls of each model's shading are derived from it, not kept equal by hand."""

import re
import typing
from dataclasses import fields
from importlib import resources

import numpy as np
import pytest
from tessera import materials
from tessera.device import layout as L
from tessera.device import program
from tessera.errors import SceneError
from tessera.scene import model as M
from tessera.scene import parse_scene
from tessera.scene.compile import KernelFeatures, compile_scene
from tessera.scene.compile.materials import material_table
from tessera.scene.prepared import canonical_json

CAMERA = {"eye": [0, 0, 5], "look_at": [0, 0, 0]}


def test_names_codes_and_models_come_from_the_registry():
    # Codes are indices: Phong, the scene format's material, is first and the default.
    assert materials.NAMES[0] == "phong" and materials.DEFAULT.name == "phong"
    assert L.MATERIAL_CODES == {n: i for i, n in enumerate(materials.NAMES)}
    assert M.Material is materials.DEFAULT.model_class  # the spec's "Materials" section
    for m in materials.MATERIALS:
        assert issubclass(m.model_class, M.MaterialBase)
        assert m.model_class.model_fields["type"].default == m.name
        assert materials.of(m.model_class()) is m
    inline = typing.get_args(M.MaterialRef)[0]  # (name, inline material)
    assert len(typing.get_args(inline)) == 2
    assert isinstance(M.default_material(), materials.DEFAULT.model_class)


def test_kernel_codes_are_generated_equal_to_the_host():
    src = program.kernel_source()
    got = {
        m[0].lower(): int(m[1]) for m in re.findall(r"#define MATERIAL_([A-Z0-9_]+) (\d+)u", src)
    }
    assert got == L.MATERIAL_CODES
    text = resources.files("tessera.kernels").joinpath("common/_types.cl").read_text()
    assert not re.search(r"#define MATERIAL_(?!PARAMS)", text)  # only the generated block


def test_every_model_has_its_kernel_file_flag_and_case():
    src = program.kernel_source()
    names = [f.name for f in fields(KernelFeatures)]
    root = resources.files("tessera.kernels")
    body = src[src.index("inline v3 shade_packet(") :]
    body = body[: body.index("\n}\n")]
    for m in materials.MATERIALS:
        assert m.kernel in program.SOURCES and root.joinpath(m.kernel).is_file()
        own = root.joinpath(m.kernel).read_text()
        assert f"inline v3 material_{m.name}_shade(MATERIAL_SHADE_ARGS)" in own
        assert m.flag in names
        assert f"defined(TESSERA_HAS_{m.cl_name})" in src
        assert f"MATERIAL_CASE(MATERIAL_{m.cl_name}, {m.name})" in body  # shade_packet calls it
    assert "@material-cases" not in src  # the marker of render.cl was replaced
    # The flags follow the lights' (each registry's in its order).
    i = names.index(materials.MATERIALS[0].flag)
    assert names[i : i + len(materials.MATERIALS)] == [m.flag for m in materials.MATERIALS]
    assert L.MATERIAL.fields["param"][0].shape == (L.MATERIAL_PARAMS, 4)
    assert f"#define MATERIAL_PARAMS {L.MATERIAL_PARAMS}\n" in src


def test_a_material_without_type_is_phong_and_dumps_as_before():
    plain = {"diffuse": [0.5, 0.25, 1.0], "shininess": 8}
    tagged = {"type": "phong", **plain}
    a = parse_scene({"camera": CAMERA, "materials": {"m": plain}})
    b = parse_scene({"camera": CAMERA, "materials": {"m": tagged}})
    assert isinstance(a.materials["m"], M.Material) and a.materials["m"].type == "phong"
    assert "type" not in a.model_dump()["materials"]["m"]  # the format's JSON: no type key
    assert canonical_json(a) == canonical_json(b)  # one identity for one meaning
    inline = parse_scene({"camera": CAMERA, "objects": [{"type": "sphere", "material": tagged}]})
    assert "type" not in inline.model_dump()["objects"][0]["material"]


@pytest.mark.parametrize(
    "where, doc",
    [
        ("materials.m.type", {"materials": {"m": {"type": "no-such-model"}}}),
        ("objects[0].material.type", {"objects": [{"type": "sphere", "material": {"type": 3}}]}),
    ],
)
def test_an_unknown_model_is_named_with_its_path(where, doc):
    with pytest.raises(SceneError, match=re.escape(where)):
        parse_scene({"camera": CAMERA, **doc})


def test_phong_packs_its_block_and_the_common_fields():
    scene = parse_scene(
        {
            "camera": CAMERA,
            "ambient": [0.5, 0.5, 0.25],
            "coefficients": {"ka": 0.5, "kd": 0.75, "ks": 0.25},
            "materials": {
                "m": {
                    "diffuse": [0.5, 0.25, 1.0],
                    "ambient": [1.0, 0.5, 0.5],
                    "specular": [1.0, 1.0, 0.5],
                    "shininess": 12,
                    "reflective": [0.125, 0.25, 0.5],
                    "transparent": [0.5, 0.5, 0.25],
                    "ior": 1.5,
                }
            },
        }
    )
    mat = scene.materials["m"]
    rec = material_table(scene, [mat, M.default_material()])
    p = rec[0]["param"]
    np.testing.assert_array_equal(
        p[0, :3], np.float32([0.5 * 1.0 * 0.5, 0.5 * 0.5 * 0.5, 0.5 * 0.5 * 0.25])
    )
    np.testing.assert_array_equal(p[1, :3], np.float32([0.75 * 0.5, 0.75 * 0.25, 0.75 * 1.0]))
    np.testing.assert_array_equal(p[2, :3], np.float32([0.25, 0.25, 0.125]))
    assert p[3, 0] == 12
    assert rec[0]["type"] == L.MATERIAL_CODES["phong"]
    np.testing.assert_array_equal(rec[0]["reflective"][:3], np.float32([0.125, 0.25, 0.5]))
    np.testing.assert_array_equal(rec[0]["transparent"], np.float32([0.5, 0.5, 0.25, 1.5]))
    assert rec[0]["texture"] == -1
    # The default material: O_a defaults to the diffuse colour, 0.8 grey.
    np.testing.assert_array_equal(
        rec[1]["param"][0, :3], np.float32([0.5 * 0.8 * 0.5] * 2 + [0.5 * 0.8 * 0.25])
    )


def test_compile_sets_the_flag_of_each_model_used():
    empty = compile_scene(parse_scene({"camera": CAMERA}))
    one = compile_scene(parse_scene({"camera": CAMERA, "objects": [{"type": "sphere"}]}))
    for m in materials.MATERIALS:
        assert getattr(empty.features, m.flag) is False
        assert getattr(one.features, m.flag) is (m is materials.DEFAULT)
