"""The registry of material models (tessera/materials/) is the one list of models: the
scene model's union, the kernel codes, the ``has_<model>`` flags, the kernel sources and
the calls of each model's shading are derived from it, not kept equal by hand."""

import dataclasses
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


# --------------------------------------------------------------------------- a new model

# A toy model, "toy": a constant colour whatever the lights (param[0] = its colour). Adding
# it is what the registry asks of a model: its module, its .cl file, one entry appended to
# _registry.MATERIALS. Nothing else of Tessera is edited.
TOY_MODULE = """
from typing import Literal

from pydantic import Field

from ..scene.model_core import Color, MaterialBase
from .spec import MaterialModel


class ToyMaterial(MaterialBase):
    type: Literal["toy"] = Field("toy")
    colour: Color = (0.25, 0.5, 0.75)


def _pack(m, rec, scene):
    rec["param"][0, :3] = m.colour


def _shade(R, k, p, nf, gf, view, part):
    return R.column(ToyMaterial, "toy.colour", lambda m: m.colour)[k]


MODEL = MaterialModel(
    name="toy",
    model_class=ToyMaterial,
    pack=_pack,
    local_bound=lambda m, rec, scene, light_sum: max(m.colour),
    shade=_shade,
    pov=lambda m, pov: f"  pigment {{ rgb {pov.rgb(m.colour)} }}\\n  finish {{ ambient 1 }}\\n",
)
"""

TOY_KERNEL = """
inline v3 material_toy_shade(MATERIAL_SHADE_ARGS) {
    return material_param_xyz(materials, ml, 0);
}
"""

# Run in a copy of the package with the toy model added: what the rest of Tessera makes of
# it. Prints one JSON object of findings; the test judges them.
TOY_CHECK = r"""
import json, sys
import numpy as np
from tessera import materials
from tessera.device import layout as L, program
from tessera.formats.pov import export_pov
from tessera.reference.render import render_reference
from tessera.scene import parse_scene
from tessera.scene.compile import KernelFeatures, compile_scene
from tessera.scene.compile.materials import material_table
import dataclasses
from dataclasses import fields

toy = {"type": "toy", "colour": [0.125, 0.5, 1.0]}
doc = {
    "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
    "image": {"width": 9, "height": 9, "background": [0.0, 0.0, 0.0]},
    "lights": [{"type": "point", "position": [3, 3, 3], "color": [1, 1, 1]}],
    "materials": {"t": toy},
    "objects": [{"type": "sphere", "material": "t"}],
}
scene = parse_scene(doc)
m = scene.materials["t"]
rec = material_table(scene, [m])[0]
cs = compile_scene(scene)
phong_only = compile_scene(parse_scene({**doc, "objects": [{"type": "sphere"}]}))
src = program.kernel_source()
ref = render_reference(scene)
from tessera.render import render
img = render(scene).image  # the OpenCL kernels (PoCL here), built with the toy's code
out = {
    "where": __import__("tessera").__file__,
    "kernel_centre": img[4, 4].tolist(),
    "kernel_max_diff": float(np.abs(img - ref).max()),
    "names": list(materials.NAMES),
    "codes": L.MATERIAL_CODES,
    "class": type(m).__name__,
    "dump": scene.model_dump(mode="json")["materials"]["t"],
    "rec_type": int(rec["type"]),
    "param0": rec["param"][0, :3].tolist(),
    "flags": [f.name for f in fields(KernelFeatures)],
    "features": {"toy": cs.features.has_toy, "phong": cs.features.has_phong},
    "phong_only": {"toy": phong_only.features.has_toy, "phong": phong_only.features.has_phong},
    "kernel_files": list(program.SOURCES),
    "kernel_define": "#define MATERIAL_TOY 1u" in src,
    "kernel_fn": "inline v3 material_toy_shade(MATERIAL_SHADE_ARGS)" in src,
    "kernel_case": "MATERIAL_CASE(MATERIAL_TOY, toy)" in src,
    "kernel_check": "defined(TESSERA_HAS_TOY)" in src,
    "centre": ref[4, 4].tolist(),
    "corner": ref[0, 0].tolist(),
    "pov": export_pov(scene).text,
}
json.dump(out, sys.stdout)
"""


def test_a_new_model_needs_only_its_module_its_kernel_file_and_its_registry_entry(tmp_path):
    """A toy model added to a copy of the package the way the registry says (a module, a
    .cl file, one entry appended to _registry.MATERIALS) is parsed, gets the next kernel
    code, its has_ flag (set when an object uses it), its packed block, its kernel function
    and shade_packet case, its reference shading and its POV export."""
    import json
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import tessera
    import tessera.kernels

    pkg = tmp_path / "tessera"
    shutil.copytree(Path(tessera.__file__).parent, pkg, ignore=shutil.ignore_patterns("*.pyc"))
    shutil.copytree(Path(tessera.kernels.__file__).parent, pkg / "kernels")
    (pkg / "materials" / "toy.py").write_text(TOY_MODULE)
    (pkg / "kernels" / "shading" / "toy.cl").write_text(TOY_KERNEL)
    reg = pkg / "materials" / "_registry.py"
    text = reg.read_text()
    assert text.count("(phong.MODEL,)") == 1 and text.count("from . import phong\n") == 1
    reg.write_text(
        text.replace("from . import phong\n", "from . import phong, toy\n").replace(
            "(phong.MODEL,)", "(phong.MODEL, toy.MODEL)"
        )
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(tmp_path)
    r = subprocess.run(
        [sys.executable, "-c", TOY_CHECK],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout)
    assert Path(got["where"]).is_relative_to(tmp_path)  # the copy, not this tree
    assert got["names"] == ["phong", "toy"] and got["codes"] == {"phong": 0, "toy": 1}
    assert got["class"] == "ToyMaterial" and got["dump"]["type"] == "toy"
    assert got["rec_type"] == 1
    np.testing.assert_array_equal(np.float32(got["param0"]), np.float32([0.125, 0.5, 1.0]))
    i = got["flags"].index("has_phong")
    assert got["flags"][i : i + 2] == ["has_phong", "has_toy"]
    assert got["features"] == {"toy": True, "phong": False}
    assert got["phong_only"] == {"toy": False, "phong": True}
    assert "shading/toy.cl" in got["kernel_files"]
    assert got["kernel_define"] and got["kernel_fn"] and got["kernel_case"] and got["kernel_check"]
    # The reference's local term is the toy's (lights ignored): its colour at the centre.
    np.testing.assert_allclose(got["centre"], [0.125, 0.5, 1.0], atol=1e-12)
    assert got["corner"] == [0.0, 0.0, 0.0]  # the background
    # The kernels built with toy.cl give the same image.
    np.testing.assert_allclose(got["kernel_centre"], [0.125, 0.5, 1.0], atol=1e-6)
    assert got["kernel_max_diff"] < 1e-5
    assert "rgb <0.125, 0.5, 1>" in got["pov"]


def test_albedo_row_holds_each_models_diffuse_reflectance(monkeypatch):
    """The albedo pass reads MATERIAL_ALBEDO_ROW: for Phong that row holds kd O_d as packed,
    the generated header defines it, and models that disagree on the row are refused."""
    scene = parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "coefficients": {"kd": 0.7},
            "objects": [
                {
                    "type": "sphere",
                    "center": [0, 0, 0],
                    "radius": 1,
                    "material": {"diffuse": [0.5, 0.25, 1.0]},
                },
            ],
        }
    )
    rec = material_table(scene, [scene.objects[0].material])[0]
    row = materials.albedo_row()
    np.testing.assert_allclose(rec["param"][row][:3], [0.35, 0.175, 0.7], rtol=1e-6)
    assert f"#define MATERIAL_ALBEDO_ROW {row}\n" in materials.cl_codes()
    other = dataclasses.replace(materials.MATERIALS[0], name="other", albedo_row=row + 1)
    monkeypatch.setattr(materials, "MATERIALS", (*materials.MATERIALS, other))
    with pytest.raises(ValueError, match="albedo_row"):
        materials.albedo_row()
