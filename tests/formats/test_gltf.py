"""glTF 2.0 meshes (formats/gltf.py, scene/meshes.py expand_mesh_files): node transforms,
shared meshes, materials, textures, alpha modes, quantised attributes, GPU instancing,
cameras and lights, and every refusal naming the file, the element and the rule.

The oracle is the float64 reference renderer on the same scene written out by hand: the
test composes the node matrices itself, places the vertices in world space and writes the
Phong material the documented mapping gives (docs/scene-format-notes.md, "glTF 2.0")."""

from __future__ import annotations

import base64
import json
import math

import numpy as np
import pytest
from gltf_build import FLOAT, SHORT, Builder, cube, png, quad
from tessera.errors import SceneError
from tessera.reference import render_reference
from tessera.scene.flat import flatten
from tessera.scene.meshes import expand_mesh_files, load_meshes
from tessera.scene.parse import parse_scene

W, H = 48, 36


def scene_with(objects: list, **extra) -> dict:
    return {
        "camera": {"eye": [0.0, 0.0, 4.0], "look_at": [0, 0, 0], "fov_y": 50},
        "image": {"width": W, "height": H, "max_depth": 2},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [2, 3, 5], "color": [0.9, 0.9, 0.9]}],
        "materials": {"m": {"diffuse": [0.7, 0.5, 0.3], "specular": [0.3, 0.3, 0.3]}},
        "objects": objects,
        **extra,
    }


def expanded(tmp_path, obj: dict, **extra):
    return expand_mesh_files(parse_scene(scene_with([obj], **extra)), tmp_path)


def ref(scene, tmp_path) -> np.ndarray:
    return render_reference(scene, scene_dir=str(tmp_path))


def inline(v: np.ndarray, f: np.ndarray, m: np.ndarray, **kw) -> dict:
    w = v @ m[:3, :3].T + m[:3, 3]
    return {"type": "mesh", "vertices": w.tolist(), "faces": f.tolist(), **kw}


def trs(t=(0, 0, 0), angle_z=0.0, s=(1, 1, 1)) -> np.ndarray:
    c, sn = math.cos(angle_z), math.sin(angle_z)
    m = np.eye(4)
    m[:3, :3] = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]]) @ np.diag(s)
    m[:3, 3] = t
    return m


def quat_z(angle: float) -> list[float]:
    return [0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)]


def message(e: pytest.ExceptionInfo) -> str:
    return "; ".join(str(x) for x in e.value.errors)


# --------------------------------------------------------------------------- transforms


def test_node_transforms_compose_like_groups(tmp_path) -> None:
    b = Builder()
    v, f = cube(0.5)
    mesh = b.mesh(v, f)
    child_m = trs(t=(0, 0.3, 0), s=(0.5, 0.5, 0.5))
    child = b.node(root=False, mesh=mesh, matrix=child_m.T.reshape(-1).tolist())  # column-major
    b.node(translation=[0.5, 0, 0], rotation=quat_z(0.5), scale=[1.5, 1, 1], children=[child])
    b.node(mesh=mesh, translation=[-0.9, -0.4, 0.2])
    b.glb(tmp_path / "t.glb")
    obj = {
        "type": "mesh",
        "file": "t.glb",
        "material": "m",
        "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 20}}],
    }
    got = expanded(tmp_path, obj)

    outer = trs()
    a = math.radians(20)
    outer[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    world1 = outer @ trs((0.5, 0, 0), 0.5, (1.5, 1, 1)) @ child_m
    world2 = outer @ trs((-0.9, -0.4, 0.2))
    want = parse_scene(
        scene_with([inline(v, f, world1, material="m"), inline(v, f, world2, material="m")])
    )
    flat = flatten(got)
    assert len(flat) == 2 and len(flat.meshes) == 1  # one mesh, two instances
    np.testing.assert_allclose(flat.matrix[0], world1, atol=1e-12)
    np.testing.assert_allclose(flat.matrix[1], world2, atol=1e-12)
    img, expect = ref(got, tmp_path), ref(want, tmp_path)
    assert np.count_nonzero(expect.max(axis=2) > 0.2) > 100  # the cubes are in view
    assert np.abs(img - expect).max() < 1e-6


def test_shared_meshes_are_instanced_and_loaded_once(tmp_path) -> None:
    b = Builder()
    v, f = cube(0.3)
    mesh = b.mesh(v, f)
    other = b.mesh(*quad(-1.0, 2.0)[:2])
    for x in (-1.0, 0.0, 1.0):
        b.node(mesh=mesh, translation=[x, 0, 0])
    b.node(mesh=other)
    b.glb(tmp_path / "s.glb")
    got = expanded(tmp_path, {"type": "mesh", "file": "s.glb"})
    flat = flatten(got)
    assert len(flat) == 4
    assert len(flat.meshes) == 2  # the cube once, however many nodes use it
    meshes = load_meshes(flat, scene_dir=tmp_path)
    assert [len(m.faces) for m in meshes] == [12, 2]
    assert len({id(m) for m in meshes}) == 2


def test_default_scene_is_the_one_named(tmp_path) -> None:
    b = Builder()
    v, f = cube(0.3)
    mesh = b.mesh(v, f)
    b.node(mesh=mesh)  # in scene 0
    b.doc["nodes"].append({"mesh": mesh, "translation": [1, 0, 0]})
    b.doc["scenes"].append({"nodes": [1]})
    b.doc["scene"] = 1
    b.glb(tmp_path / "d.glb")
    flat = flatten(expanded(tmp_path, {"type": "mesh", "file": "d.glb"}))
    assert len(flat) == 1 and flat.matrix[0][0, 3] == 1.0


# --------------------------------------------------------------------------- materials


def phong(base, metallic, rough) -> dict:
    """The documented mapping, written out again here (docs/scene-format-notes.md)."""
    base = np.asarray(base, float)
    f0 = 0.04 * (1 - metallic) + base * metallic
    a2 = rough**4
    n = min(max((2 / a2 - 2) / 4, 1.0), 1000.0)
    return {
        "diffuse": (base * (1 - metallic)).tolist(),
        "specular": f0.tolist(),
        "shininess": n,
        "reflective": (f0 * (1 - rough)).tolist(),
    }


def test_metallic_roughness_maps_to_phong(tmp_path) -> None:
    b = Builder()
    mat = b.material(
        name="paint",
        pbrMetallicRoughness={
            "baseColorFactor": [0.8, 0.2, 0.1, 1.0],
            "metallicFactor": 0.3,
            "roughnessFactor": 0.5,
        },
    )
    v, f = cube(0.6)
    b.node(mesh=b.mesh(v, f, material=mat), rotation=quat_z(0.4))
    b.glb(tmp_path / "m.glb")
    got = expanded(tmp_path, {"type": "mesh", "file": "m.glb"})
    want_mat = phong([0.8, 0.2, 0.1], 0.3, 0.5)
    (name,) = [k for k in got.materials if k != "m"]
    assert "m.glb" in name and "paint" in name
    m = got.materials[name]
    for k, val in want_mat.items():
        np.testing.assert_allclose(getattr(m, k), val, rtol=1e-12)
    want = parse_scene(
        scene_with(
            [inline(v, f, trs(angle_z=0.4), material=want_mat)],
            image={"width": W, "height": H, "max_depth": 2},
        )
    )
    img, expect = ref(got, tmp_path), ref(want, tmp_path)
    assert np.abs(img - expect).max() < 1e-6
    # The base colour shows: red dominates where the cube is lit.
    lit = expect.max(axis=2) > 0.2
    assert np.mean(img[lit][:, 0] > img[lit][:, 1]) > 0.9


def test_a_primitive_without_material_gets_the_tessera_default(tmp_path) -> None:
    b = Builder()
    v, f = cube(0.5)
    b.node(mesh=b.mesh(v, f))
    b.glb(tmp_path / "n.glb")
    got = expanded(tmp_path, {"type": "mesh", "file": "n.glb"})
    flat = flatten(got)
    assert flat.materials[0] == parse_scene(scene_with([])).materials["m"].__class__()


def test_object_material_overrides_the_files(tmp_path) -> None:
    b = Builder()
    mat = b.material(pbrMetallicRoughness={"baseColorFactor": [0, 1, 0, 1]})
    b.node(mesh=b.mesh(*cube(0.5), material=mat))
    b.glb(tmp_path / "o.glb")
    got = expanded(tmp_path, {"type": "mesh", "file": "o.glb", "material": "m"})
    assert not any("o.glb" in k for k in got.materials)
    assert flatten(got).materials[0] == got.materials["m"]


# --------------------------------------------------------------------------- textures

TEXELS = np.array(
    [[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 0]]], dtype=np.uint8
)  # top row red, green; bottom row blue, yellow


@pytest.mark.parametrize("container", ["glb", "gltf"])
def test_base_color_texture_with_texcoords(tmp_path, container) -> None:
    b = Builder()
    data = png(TEXELS)
    tex = b.image_texture(data, sampler={"magFilter": 9728, "minFilter": 9728})
    mat = b.material(
        pbrMetallicRoughness={
            "baseColorTexture": {"index": tex},
            "metallicFactor": 0.0,
            "roughnessFactor": 1.0,
        }
    )
    v, f, n, uv = quad(0.0, 1.2)
    b.node(mesh=b.mesh(v, f, normals=n, uvs=uv, material=mat))
    if container == "glb":
        b.glb(tmp_path / "x.glb")
    else:  # the image as its own file beside the .gltf, named by uri
        (tmp_path / "sub").mkdir()
        (tmp_path / "sub" / "tex image.png").write_bytes(data)
        b.doc["images"] = [{"uri": "tex%20image.png"}]
        b.gltf(tmp_path / "sub" / "x.gltf")
    file = "x.glb" if container == "glb" else "sub/x.gltf"
    got = expanded(tmp_path, {"type": "mesh", "file": file})
    mat_out = phong([1, 1, 1], 0.0, 1.0)
    mat_out["texture"] = {"image": "t", "filter": "nearest"}
    want = parse_scene(
        scene_with(
            [
                {
                    **inline(v, f, np.eye(4), material=mat_out),
                    "normals": n.tolist(),
                    "uvs": np.stack([uv[:, 0], 1 - uv[:, 1]], 1).tolist(),
                    "smooth": True,
                }
            ],
            textures={"t": {"data": base64.b64encode(data).decode()}},
        )
    )
    img, expect = ref(got, tmp_path), ref(want, tmp_path)
    assert np.abs(img - expect).max() < 1e-6
    # glTF's texcoord (0, 0) is the image's top-left texel: red at the top left.
    q = img[H // 2 - 6, W // 2 - 6], img[H // 2 - 6, W // 2 + 6]
    b_, y_ = img[H // 2 + 6, W // 2 - 6], img[H // 2 + 6, W // 2 + 6]
    assert np.argmax(q[0]) == 0 and np.argmax(q[1]) == 1 and np.argmax(b_) == 2
    assert y_[0] > 3 * y_[2] and y_[1] > 3 * y_[2]


def test_clamp_wrap_outside_unit_texcoords_is_refused(tmp_path) -> None:
    b = Builder()
    tex = b.image_texture(png(TEXELS), sampler={"wrapS": 33071})
    mat = b.material(pbrMetallicRoughness={"baseColorTexture": {"index": tex}})
    v, f, n, uv = quad()
    b.node(mesh=b.mesh(v, f, uvs=uv, material=mat))  # inside [0, 1]: fine
    b.glb(tmp_path / "c.glb")
    assert len(flatten(expanded(tmp_path, {"type": "mesh", "file": "c.glb"}))) == 1
    b.node(mesh=b.mesh(v, f, uvs=uv * 2, material=mat))  # the same material, outside
    b.glb(tmp_path / "c.glb")
    with pytest.raises(SceneError) as e:
        expanded(tmp_path, {"type": "mesh", "file": "c.glb"})
    msg = message(e)
    assert "c.glb" in msg and "samplers[0].wrapS" in msg and "CLAMP_TO_EDGE" in msg


# --------------------------------------------------------------------------- alpha


def _alpha_file(tmp_path, mode: str, alpha: float, cutoff=None, texture=None):
    b = Builder()
    pbr = {"baseColorFactor": [0.2, 0.9, 0.2, alpha], "metallicFactor": 0.0}
    if texture is not None:
        pbr["baseColorTexture"] = {"index": b.image_texture(texture)}
    kw = {"alphaMode": mode, "pbrMetallicRoughness": pbr}
    if cutoff is not None:
        kw["alphaCutoff"] = cutoff
    mat = b.material(**kw)
    v, f, n, uv = quad(0.5, 0.8)
    b.node(mesh=b.mesh(v, f, uvs=uv, material=mat))
    b.node(mesh=b.mesh(*cube(0.3)))  # an opaque default-material cube behind it
    b.doc["nodes"][-1]["translation"] = [0, 0, -0.5]
    return b.glb(tmp_path / "a.glb")


def test_mask_below_cutoff_is_not_drawn_and_above_is_opaque(tmp_path) -> None:
    _alpha_file(tmp_path, "MASK", 0.3, cutoff=0.5)
    notes: list[str] = []
    got = expand_mesh_files(
        parse_scene(scene_with([{"type": "mesh", "file": "a.glb"}])), tmp_path, notes=notes
    )
    assert len(flatten(got)) == 1  # only the cube
    assert any("MASK" in n for n in notes)
    _alpha_file(tmp_path, "MASK", 0.7, cutoff=0.5)
    got = expanded(tmp_path, {"type": "mesh", "file": "a.glb"})
    flat = flatten(got)
    assert len(flat) == 2 and flat.materials[0].transparent == (0.0, 0.0, 0.0)


def test_blend_is_over_compositing(tmp_path) -> None:
    _alpha_file(tmp_path, "BLEND", 0.25)
    got = expanded(tmp_path, {"type": "mesh", "file": "a.glb"})
    m = flatten(got).materials[0]
    want = phong([0.2, 0.9, 0.2], 0.0, 1.0)
    np.testing.assert_allclose(m.transparent, [0.75] * 3)
    np.testing.assert_allclose(m.diffuse, np.asarray(want["diffuse"]) * 0.25)
    np.testing.assert_allclose(m.specular, np.asarray(want["specular"]) * 0.25)
    assert m.ior == 1.0
    # The grey cube shows through the mostly transparent green quad.
    img = ref(got, tmp_path)
    _alpha_file(tmp_path, "OPAQUE", 0.25)
    opaque = ref(expanded(tmp_path, {"type": "mesh", "file": "a.glb"}), tmp_path)
    c = img[H // 2, W // 2]
    o = opaque[H // 2, W // 2]
    assert o[1] > 2 * o[0]  # opaque: green
    assert c[1] / c[0] < 0.6 * o[1] / o[0]  # blended: the grey cube behind dilutes the green


def test_alpha_texture_under_blend_or_mask_is_refused(tmp_path) -> None:
    rgba = np.concatenate([TEXELS, np.full((2, 2, 1), 128, np.uint8)], axis=2)
    for mode in ("BLEND", "MASK"):
        _alpha_file(tmp_path, mode, 1.0, texture=png(rgba))
        with pytest.raises(SceneError) as e:
            expanded(tmp_path, {"type": "mesh", "file": "a.glb"})
        msg = message(e)
        assert "a.glb materials[0].alphaMode" in msg and mode in msg and "per-texel" in msg


# --------------------------------------------------------------------------- attributes


def test_quantised_positions_and_strips(tmp_path) -> None:
    b = Builder()
    v = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0], [1, 1, 0]], dtype=float)
    q = np.round(v * 32767).astype(np.int16)
    acc = b.accessor(q, SHORT, normalized=True)
    b.doc["meshes"].append({"primitives": [{"attributes": {"POSITION": acc}, "mode": 5}]})
    b.node(mesh=0)
    b.doc["extensionsUsed"] = b.doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    b.glb(tmp_path / "q.glb")
    got = expanded(tmp_path, {"type": "mesh", "file": "q.glb"})
    (mesh,) = load_meshes(flatten(got), scene_dir=tmp_path)
    np.testing.assert_allclose(mesh.vertices, v, atol=1e-12)
    # A strip of 4 indices is 2 triangles wound the same way (both face +z).
    assert mesh.faces.tolist() == [[0, 1, 2], [2, 1, 3]]
    e1 = v[mesh.faces[:, 1]] - v[mesh.faces[:, 0]]
    e2 = v[mesh.faces[:, 2]] - v[mesh.faces[:, 0]]
    assert (np.cross(e1, e2)[:, 2] > 0).all()


def test_gpu_instancing(tmp_path) -> None:
    b = Builder()
    mesh = b.mesh(*cube(0.2))
    t = b.accessor(np.array([[-1, 0, 0], [0, 0, 0], [1, 0, 0]], dtype=float), FLOAT)
    b.node(
        mesh=mesh,
        translation=[0, 0.5, 0],
        extensions={"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": t}}},
    )
    b.doc["extensionsUsed"] = ["EXT_mesh_gpu_instancing"]
    b.glb(tmp_path / "i.glb")
    flat = flatten(expanded(tmp_path, {"type": "mesh", "file": "i.glb"}))
    assert len(flat) == 3 and len(flat.meshes) == 1
    assert sorted(flat.matrix[:, 0, 3].tolist()) == [-1, 0, 1]
    assert (flat.matrix[:, 1, 3] == 0.5).all()


def test_camera_and_punctual_lights(tmp_path) -> None:
    from tessera.formats.model_file import scene_for_model

    b = Builder()
    b.node(mesh=b.mesh(*cube(0.5)))
    b.doc["cameras"] = [
        {"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1, "aspectRatio": 2.0}}
    ]
    b.node(camera=0, translation=[0, 0, 5])
    b.doc["extensions"] = {
        "KHR_lights_punctual": {
            "lights": [{"type": "point", "color": [1, 0.5, 0.5], "intensity": math.pi * 2}]
        }
    }
    b.node(translation=[1, 2, 3], extensions={"KHR_lights_punctual": {"light": 0}})
    b.glb(tmp_path / "c.glb")
    s = scene_for_model(tmp_path / "c.glb", width=100)
    assert s.camera.eye == (0, 0, 5) and s.camera.look_at == (0, 0, 4)
    assert abs(s.camera.fov_y - math.degrees(0.8)) < 1e-9
    assert (s.image.width, s.image.height) == (100, 50)
    (light,) = s.lights
    assert light.type == "point" and light.position == (1, 2, 3)
    np.testing.assert_allclose(light.color, [2, 1, 1])
    assert light.attenuation == (0, 0, 1)


def test_default_framing_sees_the_whole_model(tmp_path) -> None:
    from tessera.formats.model_file import scene_for_model

    b = Builder()
    b.node(mesh=b.mesh(*cube(0.5)), translation=[10, 20, 30], scale=[3, 3, 3])
    b.glb(tmp_path / "f.glb")
    s = scene_for_model(tmp_path / "f.glb", width=64, height=48)
    img = render_reference(s, scene_dir=str(tmp_path))
    bg = np.asarray(s.image.background)
    hit = np.abs(img - bg).max(axis=2) > 1e-6
    assert hit.sum() > 0.05 * hit.size  # a sizeable object
    assert not hit[0].any() and not hit[-1].any() and not hit[:, 0].any() and not hit[:, -1].any()


# --------------------------------------------------------------------------- refusals


def _one_cube(tmp_path, name="r.glb", **prim):
    b = Builder()
    b.node(mesh=b.mesh(*cube(0.5)))
    b.doc["meshes"][0]["primitives"][0].update(prim)
    return b


def refused(tmp_path, file: str) -> str:
    with pytest.raises(SceneError) as e:
        expanded(tmp_path, {"type": "mesh", "file": file})
    msg = message(e)
    assert file.split("/")[-1] in msg and msg.startswith("objects[0].file")
    return msg


def test_refusal_non_triangle_mode(tmp_path) -> None:
    _one_cube(tmp_path, mode=1).glb(tmp_path / "r.glb")
    msg = refused(tmp_path, "r.glb")
    assert "meshes[0].primitives[0]" in msg and "LINES" in msg and "not a triangle mode" in msg


def test_refusal_bad_accessor(tmp_path) -> None:
    b = _one_cube(tmp_path)
    b.doc["accessors"][0]["count"] = 10_000  # far more than its bufferView holds
    b.glb(tmp_path / "r.glb")
    msg = refused(tmp_path, "r.glb")
    assert "accessors[0]" in msg and "bufferView 0" in msg


def test_refusal_index_out_of_range(tmp_path) -> None:
    b = Builder()
    b.node(mesh=b.mesh(*cube(0.5)))
    idx = b.doc["meshes"][0]["primitives"][0]["indices"]
    view = b.doc["bufferViews"][b.doc["accessors"][idx]["bufferView"]]
    b.bin[view["byteOffset"] : view["byteOffset"] + 2] = (9).to_bytes(2, "little")
    b.glb(tmp_path / "r.glb")
    msg = refused(tmp_path, "r.glb")
    assert f"accessors[{idx}]" in msg and "index 9 is out of range" in msg


def test_refusal_undecodable_image(tmp_path) -> None:
    b = Builder()
    tex = b.image_texture(b"this is not an image at all")
    mat = b.material(pbrMetallicRoughness={"baseColorTexture": {"index": tex}})
    v, f, n, uv = quad()
    b.node(mesh=b.mesh(v, f, uvs=uv, material=mat))
    b.glb(tmp_path / "r.glb")
    msg = refused(tmp_path, "r.glb")
    assert "images[0]" in msg and "PNG or JPEG" in msg


def test_refusal_uri_outside_the_assets_folder(tmp_path) -> None:
    (tmp_path / "sub").mkdir()
    b = _one_cube(tmp_path)
    (tmp_path / "outside.bin").write_bytes(bytes(b.bin))
    b.gltf(tmp_path / "sub" / "r.gltf", bin_uri="../outside.bin")
    msg = refused(tmp_path, "sub/r.gltf")
    assert "buffers[0].uri" in msg and "outside the asset's folder" in msg


def test_refusal_required_extension_and_broken_file(tmp_path) -> None:
    b = _one_cube(tmp_path)
    b.doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    b.glb(tmp_path / "r.glb")
    msg = refused(tmp_path, "r.glb")
    assert "extensionsRequired" in msg and "KHR_draco_mesh_compression" in msg
    _one_cube(tmp_path).glb(tmp_path / "r.glb")
    data = (tmp_path / "r.glb").read_bytes()
    (tmp_path / "r.glb").write_bytes(data[:40])
    assert "not a readable glTF" in refused(tmp_path, "r.glb")
    (tmp_path / "j.gltf").write_text(json.dumps({"asset": {"version": "1.0"}}))
    assert "asset.version" in refused(tmp_path, "j.gltf")


def test_a_part_names_what_it_renders(tmp_path) -> None:
    """The expanded scene is a plain Tessera scene: it dumps, parses back and renders the
    same (what a job stores and ``tessera convert`` writes)."""
    b = Builder()
    b.node(mesh=b.mesh(*cube(0.5)), rotation=quat_z(0.3))
    b.glb(tmp_path / "p.glb")
    got = expanded(tmp_path, {"type": "mesh", "file": "p.glb"})
    again = parse_scene(got.model_dump(mode="json"))
    kid = again.objects[0].children[0]
    assert kid.file == "p.glb" and kid.part == "mesh/0/primitive/0"
    assert np.abs(ref(got, tmp_path) - ref(again, tmp_path)).max() == 0


def test_parts_past_the_object_limit_are_refused_before_they_are_made(tmp_path) -> None:
    from tessera.errors import LimitError

    b = Builder()
    mesh = b.mesh(*cube(0.2))
    for x in range(5):
        b.node(mesh=mesh, translation=[x, 0, 0])
    b.glb(tmp_path / "many.glb")
    s = parse_scene(scene_with([{"type": "mesh", "file": "many.glb"}]))
    with pytest.raises(LimitError) as e:
        expand_mesh_files(s, tmp_path, max_objects=3)
    assert "many.glb" in str(e.value.errors[0]) and "more than 3" in str(e.value.errors[0])
    assert len(flatten(expand_mesh_files(s, tmp_path, max_objects=5))) == 5
