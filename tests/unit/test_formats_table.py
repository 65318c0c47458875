"""The table of file formats (tessera.formats.table, served at GET /v1/formats) says only
what the readers and writers do: every mesh and texture format it lists loads from a file
of that format written here (under each listed extension), each scene format reads or
writes as it says, and a format it does not list is refused."""

from __future__ import annotations

import json

import numpy as np
import OpenImageIO as oiio
import pytest
from tessera.errors import SceneError
from tessera.formats.cs1230 import load_any_scene
from tessera.formats.pov import export_pov
from tessera.formats.table import KINDS, MESHES, SCENES, TABLE, TEXTURES
from tessera.scene.meshio import load_mesh_file
from tessera.scene.textures import decode_image_bytes

TRIANGLE_FILES = {
    "obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "ply": (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    ),
}


def test_every_kind_is_listed_and_extensions_have_the_dot():
    assert tuple(TABLE) == KINDS
    for kind in KINDS:
        assert TABLE[kind], kind
        names = [f.name for f in TABLE[kind]]
        assert len(names) == len(set(names)), kind
        for f in TABLE[kind]:
            assert f.extensions and all(e.startswith(".") for e in f.extensions)
            assert f.reads or f.writes
    assert all(f.reads and not f.writes for f in MESHES + TEXTURES)


# glTF files carry their own structure and are expanded into part meshes (formats/gltf.py),
# not read by load_mesh_file: tests/formats/test_gltf.py reads them against trimesh
@pytest.mark.parametrize("fmt", [f for f in MESHES if f.name != "gltf"], ids=lambda f: f.name)
def test_every_listed_mesh_format_loads(tmp_path, fmt):
    for ext in fmt.extensions:
        p = tmp_path / f"tri{ext}"
        p.write_text(TRIANGLE_FILES[fmt.name])
        mesh = load_mesh_file(p, "objects[0].file")
        np.testing.assert_array_equal(mesh.faces, [[0, 1, 2]])
        np.testing.assert_array_equal(mesh.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def test_a_mesh_format_not_listed_is_refused(tmp_path):
    p = tmp_path / "tri.stl"
    p.write_text("solid t\nendsolid t\n")
    assert ".stl" not in {e for f in MESHES for e in f.extensions}
    with pytest.raises(SceneError, match="unknown mesh format"):
        load_mesh_file(p, "objects[0].file")


@pytest.mark.parametrize("fmt", TEXTURES, ids=lambda f: f.name)
def test_every_listed_texture_format_decodes(tmp_path, fmt):
    pixels = np.zeros((8, 16, 3), np.float32)  # 16x8: red left half, blue right half
    pixels[:, :8, 0] = pixels[:, 8:, 2] = 1.0
    for ext in fmt.extensions:
        path = str(tmp_path / f"t{ext}")
        out = oiio.ImageOutput.create(path)
        assert out is not None, oiio.geterror()
        kind = oiio.HALF if fmt.name == "exr" else oiio.UINT8
        assert out.open(path, oiio.ImageSpec(16, 8, 3, kind)), out.geterror()
        assert out.write_image(pixels), out.geterror()
        out.close()
        with open(path, "rb") as f:
            got = decode_image_bytes(f.read(), "textures.t.data")  # embedded: sniffed
        got = got.reshape(8, 16, -1)[..., :3]
        if fmt.name == "jpeg":  # lossy, chroma blurred across the edge: the block middles
            np.testing.assert_allclose(got[2:6, [2, 13]], pixels[2:6, [2, 13]], atol=0.1)
        else:
            np.testing.assert_allclose(got, pixels, atol=1e-3)


def test_the_scene_formats_read_and_write_as_listed():
    by_name = {f.name: f for f in SCENES}
    assert {n for n, f in by_name.items() if f.reads} == {"tessera", "cs1230"}
    tessera = {"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "objects": [{"type": "sphere"}]}
    course = {
        "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.5, "specularCoeff": 0.5},
        "cameraData": {
            "position": [0.0, 0.0, 5.0],
            "up": [0.0, 1.0, 0.0],
            "heightAngle": 45.0,
            "focus": [0.0, 0.0, 0.0],
        },
        "groups": [{"primitives": [{"type": "sphere"}]}],
    }
    a = load_any_scene(json.dumps(tessera).encode())
    b = load_any_scene(json.dumps(course).encode())
    assert [o.type for o in a.objects] == ["sphere"] and len(list(b.objects)) >= 1
    # Tessera JSON is written (tessera convert) and reads back as the same scene.
    assert by_name["tessera"].writes
    assert load_any_scene(json.dumps(b.model_dump(mode="json")).encode()) == b
    assert by_name["pov"].writes and not by_name["pov"].reads
    assert "sphere" in export_pov(a).text


def test_every_model_file_suffix_is_in_the_meshes_table() -> None:
    # what `tessera render model.X` and a mesh object's `file` read (formats/model_file.py)
    from tessera.formats import model_file, table

    listed = {ext for f in table.MESHES for ext in f.extensions}
    assert set(model_file.SUFFIXES) <= listed, set(model_file.SUFFIXES) - listed


def test_the_client_library_lists_the_tables_image_formats() -> None:
    # tessera_client keeps its own copy (it must not import the service, and its names are
    # known without a server): this is what keeps the copy right
    import tessera_client
    from tessera.formats.table import IMAGES
    from tessera_client._formats import IMAGE_EXTENSIONS

    served = [(f.name, f.extensions[0]) for f in IMAGES]
    assert list(IMAGE_EXTENSIONS.items()) == served
    assert tessera_client.IMAGE_FORMATS == tuple(name for name, _ in served)
