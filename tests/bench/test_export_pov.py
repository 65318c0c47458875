"""``tessera export --pov``: the POV-Ray 3.7 SDL mapping, and (where ``povray`` is
installed) POV-Ray's render of exported scenes against the float64 reference.

Bounds with POV-Ray (1 ray per pixel centre, 8-bit linear PNG, 96x54): the exact-mapping
scenes (spec, bench, thin) agree with the reference to 1/255 in all but 0.5 % of the
pixels; the showcase (approximated attenuation, colour-dependent specular, spot penumbra)
within 5/255 in all but 5 %.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from tessera.examples import load_example
from tessera.formats.pov import export_pov, povray_command, write_pov
from tessera.reference import render_reference
from tessera.scene import parse_scene

POVRAY = shutil.which("povray")


def _scene(**over) -> dict:
    data = {
        "camera": {"eye": [0, 1, 6], "look_at": [0, 1, 0], "fov_y": 45},
        "image": {"width": 160, "height": 90, "max_depth": 3},
        "objects": [],
    }
    data.update(over)
    return data


def _nums(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", text)]


def test_camera_uses_horizontal_fov_right_handed_and_sky() -> None:
    sdl = export_pov(
        parse_scene(
            _scene(camera={"eye": [0, 5, 0], "look_at": [0, 0, 0], "up": [0, 0, 1], "fov_y": 30})
        )
    ).text
    hfov = math.degrees(2 * math.atan(math.tan(math.radians(15)) * 160 / 90))
    angle = float(re.search(r"angle (\S+)", sdl).group(1))
    assert angle == pytest.approx(hfov, rel=1e-12)
    assert re.search(r"right -x\*1\.777", sdl)
    assert "sky <0, 0, 1>" in sdl
    assert "max_trace_level 4" in sdl and "adc_bailout 0" in sdl and "assumed_gamma 1.0" in sdl


def test_transform_is_written_transposed_for_row_vectors() -> None:
    obj = {
        "type": "box",
        "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 30}}, {"translate": [2.5, 0.5, -2]}],
    }
    sdl = export_pov(parse_scene(_scene(objects=[obj]))).text
    m = _nums(re.search(r"matrix <([^>]*)>", sdl).group(1))
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    # Row j of POV's matrix is column j of ours: x' = x*m00 + y*m10 + z*m20 + m30.
    assert m == pytest.approx([c, 0, -s, 0, 1, 0, s, 0, c, 2.5, 0.5, -2], abs=1e-15)


def test_nested_groups_compose_into_one_matrix() -> None:
    inner = {"type": "sphere", "transform": [{"scale": [2, 1, 1]}]}
    group = {"type": "group", "transform": [{"translate": [1, 2, 3]}], "children": [inner]}
    sdl = export_pov(parse_scene(_scene(objects=[group]))).text
    m = _nums(re.search(r"matrix <([^>]*)>", sdl).group(1))
    assert m == pytest.approx([2, 0, 0, 0, 1, 0, 0, 0, 1, 1, 2, 3])


def test_shapes_open_caps_and_planes() -> None:
    objs = [
        {"type": "cylinder", "radius": 0.5, "y0": 0, "y1": 2, "capped": False},
        {"type": "cone", "radius": 0.5, "y0": -1, "y1": 1},
        {"type": "plane", "point": [0, 2, 0], "normal": [0, 3, 0]},
    ]
    sdl = export_pov(parse_scene(_scene(objects=objs))).text
    assert re.search(r"cylinder \{ <0, 0, 0>, <0, 2, 0>, 0.5 open", sdl)
    assert re.search(r"cone \{ <0, -1, 0>, 0.5, <0, 1, 0>, 0\n", sdl)
    assert "plane { <0, 1, 0>, 2" in sdl  # unit normal, distance along it


def test_finish_mapping_and_glass_twin() -> None:
    mats = {
        "glass": {
            "diffuse": [0.1, 0.1, 0.1],
            "specular": [0.5, 0.5, 0.5],
            "shininess": 50,
            "transparent": [0.9, 0.9, 0.9],
            "ior": 1.5,
        },
        "red": {
            "diffuse": [0.8, 0.1, 0.1],
            "ambient": [0.4, 0.05, 0.05],
            "reflective": [0.2, 0.2, 0.2],
        },
    }
    data = _scene(
        ambient=[0.1, 0.1, 0.1],
        materials=mats,
        objects=[
            {"type": "sphere", "material": "glass"},
            {"type": "sphere", "material": "red"},
            {"type": "plane", "material": "glass"},
        ],
    )
    sdl = export_pov(parse_scene(data)).text
    # glass: pigment O_d / (1 - O_t), transmit O_t, ior, no_shadow, and an opaque twin.
    assert re.search(
        r"rgbt <1\.0000000000000002, 1\.0000000000000002, 1\.0000000000000002, 0\.9>", sdl
    )
    assert sdl.count("interior { ior 1.5 }") == 1  # the plane is a thin sheet: no interior
    assert sdl.count("no_image no_reflection") == 2 and sdl.count("no_shadow") == 2
    assert "phong 0.5 phong_size 50" in sdl
    # red: ambient = ka I_a O_a / (kd O_d) per channel, reflection colour.
    amb = _nums(re.findall(r"ambient rgb <([^>]*)>", sdl)[1])
    assert amb == pytest.approx([0.1 * 0.4 / 0.8, 0.1 * 0.05 / 0.1, 0.1 * 0.05 / 0.1])
    assert "reflection { rgb <0.2, 0.2, 0.2> }" in sdl


def test_shadows_off_writes_no_shadow_everywhere() -> None:
    data = _scene(
        image={"width": 16, "height": 9, "shadows": False},
        objects=[{"type": "sphere"}, {"type": "box"}],
    )
    sdl = export_pov(parse_scene(data)).text
    assert sdl.count("no_shadow") == 2 and "no_image" not in sdl


@pytest.mark.parametrize(
    "att,exact,expect",
    [
        (
            (1, 0, 0.005),
            True,
            ["color rgb <0.4, 0.4, 0.4>", "fade_distance 14.142135623730951", "fade_power 2"],
        ),
        ((1, 0.2, 0), True, ["color rgb <0.4, 0.4, 0.4>", "fade_distance 5", "fade_power 1"]),
        ((2, 0, 0), True, ["color rgb <0.4, 0.4, 0.4> }"]),
        ((1, 0.1, 0.01), False, ["fade_power 2"]),
        ((0, 0, 1), False, ["fade_power 2"]),
    ],
)
def test_light_attenuation_mapping(att, exact: bool, expect: list[str]) -> None:
    data = _scene(
        lights=[
            {
                "type": "point",
                "position": [0, 5, 0],
                "color": [0.8, 0.8, 0.8],
                "attenuation": list(att),
            }
        ]
    )
    exp = export_pov(parse_scene(data))
    for e in expect:
        assert e in exp.text, exp.text
    assert (not exp.approximations) == exact, exp.approximations


def test_directional_and_spot_lights() -> None:
    data = _scene(
        lights=[
            {"type": "directional", "direction": [0, -1, 0], "color": [1, 1, 1]},
            {
                "type": "spot",
                "position": [0, 4, 0],
                "direction": [0, -1, 0],
                "color": [1, 1, 1],
                "angle": 30,
                "penumbra": 10,
            },
        ],
        objects=[{"type": "sphere"}],
    )
    exp = export_pov(parse_scene(data))
    assert "parallel point_at" in exp.text
    assert "spotlight point_at <0, 3, 0> radius 20 falloff 30 tightness 0" in exp.text
    assert any("penumbra" in a for a in exp.approximations)


def test_approximations_print_numbers_not_reprs() -> None:
    """The notes a user reads print plain numbers, e.g. (0.81, 0.675, 0.315), not
    ``np.float64(0.81)`` nor 0.7200000000000001."""
    from tessera.examples import list_examples

    notes = [n for name in list_examples() for n in export_pov(load_example(name)).approximations]
    notes += export_pov(
        parse_scene(
            _scene(
                lights=[
                    {
                        "type": "point",
                        "position": [0, 5, 0],
                        "color": [1, 1, 1],
                        "attenuation": [1, 0.1, 0.01],
                    }
                ]
            )
        )
    ).approximations
    assert notes
    for note in notes:
        assert "np." not in note and "array(" not in note and "0000000" not in note, note
    assert any("colour-dependent specular (0.72, 0.45, 0.27): phong 0.48" in n for n in notes)
    assert any("attenuation (1, 0.1, 0.01) has no exact POV fade" in n for n in notes), notes


@pytest.mark.parametrize("path", ["model", "bulk"])
def test_sdl_prints_numbers_not_reprs(path: str) -> None:
    """Every number of the SDL (camera, every light kind, every analytic shape, composed
    matrices, finishes) and of the notes is a plain number, on the model path and on the
    bulk path, whose primitives and matrices are NumPy columns (``scene/flat.py``)."""
    import json

    from tessera.scene.model import Scene

    glass = {
        "diffuse": [0.1, 0.2, 0.3],
        "specular": [0.1, 0.2, 0.3],
        "shininess": 12.5,
        "reflective": [0.25, 0, 0],
        "transparent": [0.85, 0.8, 0.85],
        "ior": 1.5,
    }
    shapes = [
        {"type": "sphere", "center": [0.5, 0, 0], "radius": 0.25, "material": "glass"},
        {"type": "box", "min": [-1, -1, -1], "max": [1, 1, 1.5], "material": "glass"},
        {"type": "cylinder", "radius": 0.5, "y0": -0.5, "y1": 0.5, "capped": False},
        {"type": "cone", "radius": 0.5, "y0": -0.5, "y1": 0.5},
        {"type": "plane", "point": [0, -1, 0], "normal": [0, 1, 1]},
    ]
    group = {
        "type": "group",
        "transform": [
            {"scale": [2, 1, 1]},
            {"rotate": {"axis": [0, 1, 0], "angle": 30}},
            {"translate": [1 / 3, 0, 0]},
        ],
        "children": shapes,
    }
    data = _scene(
        materials={"glass": glass},
        lights=[
            {
                "type": "point",
                "position": [0.1, 5, 0],
                "color": [1, 1, 1],
                "attenuation": [1, 0.1, 0.01],
            },
            {
                "type": "spot",
                "position": [0, 3, 0],
                "direction": [0, -1, 0.2],
                "angle": 30,
                "penumbra": 10,
                "color": [0.5, 0.5, 0.5],
            },
            {"type": "directional", "direction": [-1, -2, -0.5], "color": [0.3, 0.3, 0.3]},
        ],
        objects=[group] + [dict(shapes[0], center=[i * 0.1, 2, 0]) for i in range(600)],
    )
    text = json.dumps(data)
    scene = parse_scene(text) if path == "bulk" else Scene.model_validate_json(text, strict=True)
    assert scene.is_bulk == (path == "bulk")
    exp = export_pov(scene)
    for line in exp.text.splitlines() + exp.approximations:
        assert not re.search(r"np\.|float64|int64|array\(|nan|inf\b", line), line
    assert "matrix <" in exp.text and "spotlight" in exp.text and "parallel" in exp.text


def test_cli_export_writes_a_file_and_lists_approximations(tmp_path) -> None:
    out = tmp_path / "showcase.pov"
    cmd = [
        sys.executable,
        "-c",
        "import sys, argparse; from tessera.cli import export; "
        "p = argparse.ArgumentParser(); export.register(p.add_subparsers()); "
        "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))",
        "export",
        "--pov",
        "--example",
        "showcase",
        "-o",
        str(out),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert out.read_text().startswith("// Exported by tessera export --pov")
    assert "approximation" in res.stderr
    bad = subprocess.run(
        cmd[:3] + ["export", "--pov", str(tmp_path / "missing.json")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 1 and "cannot read" in bad.stderr


def _pov_image(scene, tmp_path, w: int, h: int) -> np.ndarray:
    from tessera.imageio import read_image

    write_pov(scene, tmp_path / "s.pov", width=w, height=h)
    res = subprocess.run(
        povray_command("s.pov", "s.png", w, h),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    return np.asarray(read_image(str(tmp_path / "s.png")), dtype=np.float64)[..., :3]


@pytest.mark.oracle(POVRAY is not None, "povray is not installed (apt-get install -y povray)")
@pytest.mark.parametrize(
    "name,tol,bound",
    [("spec", 1, 0.005), ("bench", 1, 0.005), ("thin", 1, 0.005), ("showcase", 5, 0.05)],
)
def test_povray_renders_the_export_like_the_reference(
    tmp_path, name: str, tol: int, bound: float
) -> None:
    w, h = 96, 54
    scene = load_example(name)
    pov = _pov_image(scene, tmp_path, w, h)
    ref = np.clip(render_reference(scene, width=w, height=h), 0, 1)
    # POV's PNG holds round(255 v) (File_Gamma 1): compare on the same 8-bit codes.
    d = np.abs(np.round(pov * 255) - np.round(ref * 255)).max(axis=2)
    frac = float(np.mean(d > tol))
    assert frac <= bound, f"{name}: {frac:.2%} of pixels differ by > {tol}/255 (bound {bound:.1%})"


@pytest.mark.oracle(POVRAY is not None, "povray is not installed (apt-get install -y povray)")
def test_povray_camera_with_another_up_vector(tmp_path) -> None:
    """The bench scene with the whole world rotated +90 degrees about x (up = +z): the
    camera's ``sky`` keeps the image identical to the reference."""
    import json

    from tessera.examples import example_text

    d = json.loads(example_text("bench"))

    def rot(v):
        return [v[0], -v[2], v[1]]

    for k in ("eye", "look_at"):
        d["camera"][k] = rot(d["camera"][k])
    d["camera"]["up"] = rot([0, 1, 0])
    for light in d["lights"]:
        light["position"] = rot(light["position"])
    d["objects"] = [
        {
            "type": "group",
            "transform": [{"rotate": {"axis": [1, 0, 0], "angle": 90}}],
            "children": d["objects"],
        }
    ]
    scene = parse_scene(d)
    pov = _pov_image(scene, tmp_path, 96, 54)
    ref = np.clip(render_reference(scene, width=96, height=54), 0, 1)
    d8 = np.abs(np.round(pov * 255) - np.round(ref * 255)).max(axis=2)
    assert float(np.mean(d8 > 1)) <= 0.005


# --------------------------------------------------------------------------- meshes (mesh2)

_CUBE_V = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
_CUBE_F = np.array(
    [
        t
        for a, b, c, d in [
            (0, 1, 3, 2),
            (4, 6, 7, 5),
            (0, 4, 5, 1),
            (2, 3, 7, 6),
            (0, 2, 6, 4),
            (1, 5, 7, 3),
        ]
        for t in ((a, b, c), (a, c, d))
    ]
)


def _mesh(vertices, faces, normals=None, uvs=None, name="m"):
    """A MeshData-like object (``scene/meshio.py``'s attributes)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        vertices=np.asarray(vertices, dtype=np.float64),
        faces=np.asarray(faces, dtype=np.int64),
        normals=None if normals is None else np.asarray(normals, dtype=np.float64),
        uvs=None if uvs is None else np.asarray(uvs, dtype=np.float64),
        name=name,
    )


def _octa_sphere(levels: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A unit sphere from the octahedron, each triangle split in four ``levels`` times;
    counter-clockwise seen from outside."""
    verts = [
        np.array(p, dtype=np.float64)
        for p in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    ]
    faces = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    mids: dict[tuple[int, int], int] = {}

    def mid(i: int, j: int) -> int:
        key = (min(i, j), max(i, j))
        if key not in mids:
            m = verts[i] + verts[j]
            verts.append(m / np.linalg.norm(m))
            mids[key] = len(verts) - 1
        return mids[key]

    for _ in range(levels):
        faces = [
            t
            for a, b, c in faces
            for ab, bc, ca in [(mid(a, b), mid(b, c), mid(c, a))]
            for t in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))
        ]
    return np.array(verts), np.array(faces, dtype=np.int64)


def _block(sdl: str, name: str, key: str) -> tuple[int, list[list[float]]]:
    """(declared count, rows) of ``key { n, <...>, ... }`` inside ``#declare name``."""
    decl = sdl[sdl.index(f"#declare {name} = mesh2 {{") :]
    decl = decl[: decl.index("\n}\n")]
    body = re.search(key + r" \{ (\d+),\n(.*?)\n  \}", decl, re.S)
    assert body, f"{key} missing in {name}"
    rows = [[float(x) for x in r.split(",")] for r in re.findall(r"<([^>]*)>", body.group(2))]
    return int(body.group(1)), rows


def _mesh_scene(objects: list, **over) -> dict:
    mats = {
        "red": {
            "diffuse": [0.8, 0.2, 0.1],
            "specular": [0.5, 0.5, 0.5],
            "shininess": 20,
            "reflective": [0.3, 0.3, 0.3],
        },
        "matte": {"diffuse": [0.7, 0.7, 0.7], "specular": [0.4, 0.4, 0.4], "shininess": 30},
        "floor": {"diffuse": [0.3, 0.6, 0.3], "reflective": [0.2, 0.2, 0.2]},
        "clear": {"diffuse": [0, 0, 0], "transparent": [1, 1, 1], "ior": 1.5},
        "checker": {"diffuse": [0.5, 0.5, 0.5], "texture": {"image": "t"}},
    }
    data = _scene(
        camera={"eye": [2.5, 3.2, 6], "look_at": [0, 0.8, 0], "fov_y": 40},
        image={"width": 96, "height": 72, "max_depth": 4, "background": [0.1, 0.1, 0.2]},
        ambient=[0.1, 0.1, 0.1],
        lights=[
            {"type": "point", "position": [4, 6, 3], "color": [0.8, 0.8, 0.8]},
            {"type": "directional", "direction": [-1, -2, -0.5], "color": [0.3, 0.3, 0.3]},
        ],
        materials=mats,
        textures={"t": {"path": "t.png"}},
        objects=[{"type": "plane", "material": "floor"}, *objects],
    )
    data.update(over)
    return data


_XF = [{"rotate": {"axis": [0, 1, 0], "angle": 25}}, {"translate": [0, 1.25, 0]}]


def test_mesh2_declared_once_and_instanced_with_matrices() -> None:
    """Two objects with one mesh file: one ``mesh2`` with the vertices (exact round trip)
    and faces, two ``object { NAME ... matrix }`` instances; plain numbers only."""
    v = _CUBE_V * np.array([0.1, 1.0 / 3.0, 2.0])  # numbers that need all 17 digits
    objs = [
        {"type": "mesh", "file": "c.obj", "material": "red", "transform": _XF},
        {
            "type": "mesh",
            "file": "c.obj",
            "material": "matte",
            "transform": [{"translate": [2, 0, 0]}],
        },
    ]
    sdl = export_pov(parse_scene(_mesh_scene(objs)), meshes=[_mesh(v, _CUBE_F)]).text
    assert sdl.count("= mesh2 {") == 1 and "#declare Tessera_mesh_0 = mesh2 {" in sdl
    n, rows = _block(sdl, "Tessera_mesh_0", "vertex_vectors")
    assert n == 8 and np.array_equal(np.array(rows), v)
    n, rows = _block(sdl, "Tessera_mesh_0", "face_indices")
    assert n == 12 and np.array_equal(np.array(rows), _CUBE_F)
    assert "normal_vectors" not in sdl and "uv_vectors" not in sdl and "inside_vector" not in sdl
    inst = re.findall(r"object \{ Tessera_mesh_0\n(.*?)\n\}", sdl, re.S)
    assert len(inst) == 2 and all("pigment" in i and "finish" in i for i in inst)
    m = _nums(re.search(r"matrix <([^>]*)>", inst[1]).group(1))
    assert m == [1, 0, 0, 0, 1, 0, 0, 0, 1, 2, 0, 0]
    assert not re.search(r"np\.|float64|array\(|nan|inf", sdl)


def test_mesh2_normals_uvs_and_closed_follow_the_object() -> None:
    """normal_vectors only for ``smooth`` with vertex normals, uv_vectors only with uvs and
    a textured material, inside_vector and interior only for closed glass; the same mesh
    used smooth and flat is declared once per variant."""
    v, f = _octa_sphere(1)
    uvs = np.stack(
        [0.5 + np.arctan2(v[:, 2], v[:, 0]) / (2 * np.pi), 0.5 + np.arcsin(v[:, 1]) / np.pi], 1
    )
    objs = [
        {"type": "mesh", "file": "s.obj", "smooth": True, "material": "checker"},
        {
            "type": "mesh",
            "file": "s.obj",
            "material": "matte",
            "transform": [{"translate": [2, 0, 0]}],
        },
        {"type": "mesh", "file": "n.obj", "smooth": True, "closed": True, "material": "clear"},
        {
            "type": "mesh",
            "file": "o.obj",
            "material": "clear",
            "transform": [{"translate": [-2, 0, 0]}],
        },
        {
            "type": "mesh",
            "file": "o.obj",
            "material": "checker",
            "transform": [{"translate": [-4, 0, 0]}],
        },
    ]
    meshes = [_mesh(v, f, normals=v, uvs=uvs), _mesh(v, f), _mesh(v, f)]
    exp = export_pov(parse_scene(_mesh_scene(objs)), meshes=meshes)
    sdl = exp.text
    assert sdl.count("= mesh2 {") == 4
    n, rows = _block(sdl, "Tessera_mesh_0_smooth", "normal_vectors")
    assert n == len(v) and np.array_equal(np.array(rows), v)
    n, rows = _block(sdl, "Tessera_mesh_0_smooth", "uv_vectors")
    assert n == len(v) and np.array_equal(np.array(rows), uvs)
    flat0 = sdl[sdl.index("#declare Tessera_mesh_0 = mesh2") :].split("\n}\n")[0]
    assert (
        "normal_vectors" not in flat0 and "uv_vectors" in flat0
    )  # flat instance, same textured mesh
    # Smooth asked, but the mesh has no normals: a flat mesh2; closed: inside_vector.
    closed = sdl[sdl.index("#declare Tessera_mesh_1_closed = mesh2") :].split("\n}\n")[0]
    assert (
        "normal_vectors" not in closed
        and "uv_vectors" not in closed
        and "inside_vector <" in closed
    )
    assert re.search(
        r"object \{ Tessera_mesh_1_closed\n[^}]*\}\n[^}]*\}\n  interior \{ ior 1.5 \}", sdl
    )
    open_inst = sdl[sdl.index("object { Tessera_mesh_2\n") :].split("\n}\n")[0]
    assert "interior" not in open_inst and "no_shadow" in open_inst
    # Transparent meshes get the opaque shadow twin, as shapes do.
    assert sdl.count("object { Tessera_mesh_1_closed  // opaque twin") == 1
    assert sdl.count("object { Tessera_mesh_2  // opaque twin") == 1
    # A texture on a mesh with uvs is an approximation (not exported); without uvs it is not.
    assert [a for a in exp.approximations if "texture" in a] == [
        "objects[1]: texture 't' not exported (untextured diffuse)"
    ]
    assert "uv_vectors" not in sdl[sdl.index("#declare Tessera_mesh_2 = mesh2") :].split("\n}\n")[0]


def test_export_reads_bulk_scenes_through_the_flattening() -> None:
    """A 600-sphere scene from the bulk fast path (no ``objects``) exports the same
    geometry as its model-path twin (path comments aside)."""
    import json

    from tessera.scene.model import Scene

    kids = [
        {
            "type": "sphere",
            "center": [i % 25 * 0.4 - 5, 0.3, -(i // 25) * 0.4],
            "radius": 0.15,
            **({"material": "red"} if i % 3 == 0 else {}),
        }
        for i in range(600)
    ]
    data = _mesh_scene(
        [
            {
                "type": "group",
                "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 10}}],
                "children": kids[:300],
            },
            *kids[300:],
            {"type": "mesh", "file": "c.obj", "closed": True, "material": "clear"},
        ]
    )
    text = json.dumps(data)
    bulk = parse_scene(text)
    model = Scene.model_validate_json(text, strict=True)
    assert bulk.is_bulk and not bulk.objects
    a = export_pov(bulk, meshes=[_mesh(_CUBE_V, _CUBE_F)]).text
    b = export_pov(model, meshes=[_mesh(_CUBE_V, _CUBE_F)]).text

    def strip(s: str) -> str:
        return re.sub(r"^// objects.*$", "", s, flags=re.M)

    assert a.count("sphere {") == 600 and strip(a) == strip(b)


def test_export_mesh_count_must_match() -> None:
    sc = parse_scene(
        _mesh_scene([{"type": "mesh", "file": "a.obj"}, {"type": "mesh", "file": "b.obj"}])
    )
    with pytest.raises(ValueError, match="2 distinct meshes, 1 given"):
        export_pov(sc, meshes=[_mesh(_CUBE_V, _CUBE_F)])


def _pov_vs_reference(
    scene, meshes, tmp_path, w: int = 96, h: int = 72, tag: str = "s"
) -> np.ndarray:
    """8-bit code difference per pixel between POV-Ray's render of the export and the
    reference's."""
    from tessera.imageio import read_image

    write_pov(scene, tmp_path / f"{tag}.pov", width=w, height=h, meshes=meshes)
    res = subprocess.run(
        povray_command(f"{tag}.pov", f"{tag}.png", w, h),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    pov = np.asarray(read_image(str(tmp_path / f"{tag}.png")), dtype=np.float64)[..., :3]
    ref = np.clip(render_reference(scene, width=w, height=h, meshes=meshes), 0, 1)
    return np.abs(np.round(pov * 255) - np.round(ref * 255)).max(axis=2)


@pytest.mark.oracle(POVRAY is not None, "povray is not installed (apt-get install -y povray)")
def test_povray_renders_exported_meshes_like_the_reference(tmp_path) -> None:
    """Closed reflective cube mesh, smooth and flat instances of one sphere mesh (one
    scaled non-uniformly), shadows and reflections: POV-Ray's mesh2 render against the
    reference, within 1/255 in all but 0.5 % of the pixels (measured: 0 pixels off)."""
    v, f = _octa_sphere(3)
    objs = [
        {"type": "mesh", "file": "c.obj", "closed": True, "material": "red", "transform": _XF},
        {
            "type": "mesh",
            "file": "s.obj",
            "smooth": True,
            "material": "matte",
            "transform": [{"scale": [0.7, 0.5, 0.7]}, {"translate": [1.9, 0.5, 0.6]}],
        },
        {
            "type": "mesh",
            "file": "s.obj",
            "material": "matte",
            "transform": [{"scale": 0.6}, {"translate": [-1.9, 0.6, 0.2]}],
        },
    ]
    d = _pov_vs_reference(
        parse_scene(_mesh_scene(objs)), [_mesh(_CUBE_V, _CUBE_F), _mesh(v, f, normals=v)], tmp_path
    )
    assert float(np.mean(d > 1)) <= 0.005


@pytest.mark.oracle(POVRAY is not None, "povray is not installed (apt-get install -y povray)")
def test_povray_refracts_closed_meshes_and_not_open_ones(tmp_path) -> None:
    """A clear cube mesh, closed (refracts: interior) and open (thin sheet: no interior),
    shadows off: POV-Ray agrees with the reference on both within 1/255 in all but 0.5 %
    (measured: 0 pixels off), and the two images differ."""
    image = {
        "width": 96,
        "height": 72,
        "max_depth": 6,
        "background": [0.1, 0.1, 0.2],
        "shadows": False,
    }
    obj = {"type": "mesh", "file": "c.obj", "material": "clear", "transform": _XF}
    cube = [_mesh(_CUBE_V, _CUBE_F)]
    closed = parse_scene(_mesh_scene([dict(obj, closed=True)], image=image))
    sheet = parse_scene(_mesh_scene([obj], image=image))
    assert float(np.mean(_pov_vs_reference(closed, cube, tmp_path, tag="closed") > 1)) <= 0.005
    assert float(np.mean(_pov_vs_reference(sheet, cube, tmp_path, tag="open") > 1)) <= 0.005
    a = render_reference(closed, width=48, height=36, meshes=cube)
    b = render_reference(sheet, width=48, height=36, meshes=cube)
    assert np.mean(np.abs(a - b).max(axis=2) > 2 / 255) > 0.05


def test_transparent_thin_sheets_are_listed_as_approximations() -> None:
    """POV spends no trace level on a ray passing through a surface without interior (the
    spec spends one depth per crossing: three clear planes at max_depth 2 differ from the
    reference in every pixel, measured), so each transparent open object is listed."""
    objs = [
        {"type": "mesh", "file": "c.obj", "material": "clear"},
        {"type": "mesh", "file": "c.obj", "closed": True, "material": "clear"},
        {"type": "mesh", "file": "c.obj", "material": "matte"},
    ]
    exp = export_pov(parse_scene(_mesh_scene(objs)), meshes=[_mesh(_CUBE_V, _CUBE_F)])
    sheets = [a for a in exp.approximations if "thin sheet" in a]
    assert [a.split(":")[0] for a in sheets] == [
        "objects[1]"
    ]  # not the closed one, not the opaque ones


def test_partial_transparency_with_total_internal_reflection_is_listed() -> None:
    """POV gives a totally internally reflected ray the weight 1, the spec O_t (measured: a
    glass box of O_t = 0.85, ior 1.5 is 8.5 % off POV's image, and none off with weight 1 in
    the reference): listed for closed objects with O_t < 1 and ior != 1 only."""
    mats = {
        "g": {"diffuse": [0, 0, 0], "transparent": [0.85, 0.85, 0.85], "ior": 1.5},
        "one": {"diffuse": [0, 0, 0], "transparent": [1, 1, 1], "ior": 1.5},
        "air": {"diffuse": [0, 0, 0], "transparent": [0.85, 0.85, 0.85], "ior": 1.0},
    }
    objs = [
        {"type": "box", "material": "g"},
        {"type": "mesh", "file": "c.obj", "closed": True, "material": "g"},
        {"type": "box", "material": "one"},
        {"type": "box", "material": "air"},
        {"type": "mesh", "file": "c.obj", "material": "g"},
    ]
    exp = export_pov(
        parse_scene(_scene(materials=mats, objects=objs)), meshes=[_mesh(_CUBE_V, _CUBE_F)]
    )
    tir = [a.split(":")[0] for a in exp.approximations if "totally internally reflected" in a]
    assert tir == ["objects[0]", "objects[1]"]
