"""OBJ materials (formats/mtl.py): usemtl groups become parts with their MTL materials
(Ka, Kd, Ks, Ns, d/Tr, Ni, illum, map_Kd relative to the .mtl, names with spaces), checked
against the float64 reference renderer on the same scene written inline, and refusals
naming the file and line."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from gltf_build import png
from tessera.errors import SceneError
from tessera.reference import render_reference
from tessera.scene.flat import flatten
from tessera.scene.meshes import expand_mesh_files, load_meshes
from tessera.scene.parse import parse_scene

OBJ = """# two quads, two materials
mtllib my mats.mtl
v -1 -1 0
v 0 -1 0
v 0 1 0
v -1 1 0
v 0 -1 0.2
v 1 -1 0.2
v 1 1 0.2
v 0 1 0.2
v -1 0 0.5
v -0.2 0 0.5
v -0.6 0.9 0.5
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 2/2 3/3 4/4
usemtl red one
f 5/1 6/2 7/3 8/4
usemtl textured
f 9/1 10/3 11/4
"""

MTL = """newmtl red one
Ka 0.1 0.0 0.0
Kd 0.8 0.1 0.1
Ks 0.5 0.5 0.5
Ns 50
Tr 0.25
illum 3

newmtl textured
Kd 1 1 1
illum 1
map_Kd -s 1 1 1 tex dir/check er.png

newmtl glass
Kd 0.1 0.1 0.1
Ni 1.5
d 0.2
illum 7
"""

W, H = 48, 36


def scene_with(objects: list, **extra) -> dict:
    return {
        "camera": {"eye": [0.0, 0.0, 4.0], "look_at": [0, 0, 0], "fov_y": 50},
        "image": {"width": W, "height": H, "max_depth": 2},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [2, 3, 5], "color": [0.9, 0.9, 0.9]}],
        "objects": objects,
        **extra,
    }


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "m.obj").write_text(OBJ)
    (tmp_path / "my mats.mtl").write_text(MTL)
    (tmp_path / "tex dir").mkdir()
    (tmp_path / "tex dir" / "check er.png").write_bytes(png(np.asarray([[[0, 255, 0]]], np.uint8)))
    return tmp_path


def test_usemtl_groups_become_parts_with_their_materials(folder) -> None:
    got = expand_mesh_files(parse_scene(scene_with([{"type": "mesh", "file": "m.obj"}])), folder)
    flat = flatten(got)
    assert len(flat) == 3  # faces before any usemtl, "red one", "textured"
    parts = [m.part for m in flat.meshes]
    assert parts == ["material/", "material/red one", "material/textured"]
    meshes = load_meshes(flat, scene_dir=folder)
    assert [len(m.faces) for m in meshes] == [2, 2, 1]

    red = got.materials["m.obj#red one"]
    a = 0.75  # Tr 0.25 is d 0.75
    np.testing.assert_allclose(red.diffuse, np.array([0.8, 0.1, 0.1]) * a)
    np.testing.assert_allclose(red.ambient, np.array([0.1, 0, 0]) * a)
    np.testing.assert_allclose(red.specular, np.array([0.5] * 3) * a)
    np.testing.assert_allclose(red.reflective, np.array([0.5] * 3) * a)  # illum 3: mirror
    np.testing.assert_allclose(red.transparent, [0.25] * 3)
    assert red.shininess == 50
    tex = got.materials["m.obj#textured"]
    assert tex.specular == (0, 0, 0)  # illum 1: no highlight
    assert got.textures[tex.texture.image].path == "tex dir/check er.png"
    assert flat.materials[0] == red.__class__()  # faces before any usemtl: the default

    # The same scene written inline renders the same in the reference renderer.
    verts = [[-1, -1, 0], [0, -1, 0], [0, 1, 0], [-1, 1, 0]]
    verts2 = [[0, -1, 0.2], [1, -1, 0.2], [1, 1, 0.2], [0, 1, 0.2]]
    uvs = [[0, 0], [1, 0], [1, 1], [0, 1]]
    tex_data = base64.b64encode((folder / "tex dir" / "check er.png").read_bytes()).decode()
    want = parse_scene(
        scene_with(
            [
                {"type": "mesh", "vertices": verts, "faces": [[0, 1, 2, 3]], "uvs": uvs},
                {
                    "type": "mesh",
                    "vertices": verts2,
                    "faces": [[0, 1, 2, 3]],
                    "uvs": uvs,
                    "material": red.model_dump(),
                },
                {
                    "type": "mesh",
                    "vertices": [[-1, 0, 0.5], [-0.2, 0, 0.5], [-0.6, 0.9, 0.5]],
                    "faces": [[0, 1, 2]],
                    "uvs": [uvs[0], uvs[2], uvs[3]],
                    "material": {**tex.model_dump(), "texture": {"image": "t"}},
                },
            ],
            textures={"t": {"data": tex_data}},
        )
    )
    img = render_reference(got, scene_dir=str(folder))
    expect = render_reference(want)
    assert np.abs(img - expect).max() < 1e-6
    assert np.count_nonzero(expect[:, :, 1] > 2 * expect[:, :, 0] + 0.05) > 20  # green texel


def test_glass_illum_and_dissolve(folder) -> None:
    from tessera.formats.mtl import read_mtl

    mats = read_mtl(folder / "my mats.mtl", "w", folder)
    g = mats["glass"].to_tessera(None)
    np.testing.assert_allclose(g["transparent"], [0.8] * 3)
    assert g["ior"] == 1.5
    np.testing.assert_allclose(g["diffuse"], [0.02] * 3)


def test_one_material_keeps_the_whole_file(tmp_path) -> None:
    (tmp_path / "one.obj").write_text(
        "mtllib a.mtl\nusemtl A\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    )
    (tmp_path / "a.mtl").write_text("newmtl A\nKd 0.1 0.2 0.3\n")
    got = expand_mesh_files(
        parse_scene(scene_with([{"type": "mesh", "file": "one.obj"}])), tmp_path
    )
    flat = flatten(got)
    assert len(flat) == 1 and flat.meshes[0].part is None
    assert flat.materials[0].diffuse == (0.1, 0.2, 0.3)


def test_an_object_material_or_a_missing_library_leaves_the_obj_as_before(folder) -> None:
    obj = {"type": "mesh", "file": "m.obj", "material": {"diffuse": [1, 0, 0]}}
    s = parse_scene(scene_with([obj]))
    assert expand_mesh_files(s, folder) is s
    (folder / "my mats.mtl").unlink()
    notes: list[str] = []
    got = expand_mesh_files(
        parse_scene(scene_with([{"type": "mesh", "file": "m.obj"}])), folder, notes=notes
    )
    assert any("not found" in n for n in notes)
    assert all(m.diffuse == (0.8, 0.8, 0.8) for m in flatten(got).materials)


def test_bad_mtl_values_name_file_and_line(folder) -> None:
    (folder / "my mats.mtl").write_text("newmtl a\nKd 1 1\n")
    with pytest.raises(SceneError) as e:
        expand_mesh_files(parse_scene(scene_with([{"type": "mesh", "file": "m.obj"}])), folder)
    msg = str(e.value.errors[0])
    assert "my mats.mtl line 2" in msg and "Kd" not in msg.split("line 2")[0]
    (folder / "my mats.mtl").write_text("newmtl a\nmap_Kd ../../etc/passwd\n")
    with pytest.raises(SceneError) as e:
        expand_mesh_files(parse_scene(scene_with([{"type": "mesh", "file": "m.obj"}])), folder)
    assert "outside the allowed folder" in str(e.value.errors[0])
    (folder / "my mats.mtl").write_text("newmtl textured\nmap_Kd missing.png\n")
    with pytest.raises(SceneError) as e:
        expand_mesh_files(parse_scene(scene_with([{"type": "mesh", "file": "m.obj"}])), folder)
    msg = str(e.value.errors[0])
    assert "my mats.mtl line 2" in msg and "missing.png" in msg and "not found" in msg
