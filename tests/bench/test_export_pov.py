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
from tessera.export_pov import export_pov, povray_command, write_pov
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
    sdl = export_pov(parse_scene(_scene(camera={"eye": [0, 5, 0], "look_at": [0, 0, 0], "up": [0, 0, 1],
                                                "fov_y": 30}))).text
    hfov = math.degrees(2 * math.atan(math.tan(math.radians(15)) * 160 / 90))
    angle = float(re.search(r"angle (\S+)", sdl).group(1))
    assert angle == pytest.approx(hfov, rel=1e-12)
    assert re.search(r"right -x\*1\.777", sdl)
    assert "sky <0, 0, 1>" in sdl
    assert "max_trace_level 4" in sdl and "adc_bailout 0" in sdl and "assumed_gamma 1.0" in sdl


def test_transform_is_written_transposed_for_row_vectors() -> None:
    obj = {"type": "box", "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 30}},
                                         {"translate": [2.5, 0.5, -2]}]}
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
    mats = {"glass": {"diffuse": [0.1, 0.1, 0.1], "specular": [0.5, 0.5, 0.5], "shininess": 50,
                      "transparent": [0.9, 0.9, 0.9], "ior": 1.5},
            "red": {"diffuse": [0.8, 0.1, 0.1], "ambient": [0.4, 0.05, 0.05], "reflective": [0.2, 0.2, 0.2]}}
    data = _scene(ambient=[0.1, 0.1, 0.1], materials=mats, objects=[
        {"type": "sphere", "material": "glass"}, {"type": "sphere", "material": "red"},
        {"type": "plane", "material": "glass"}])
    sdl = export_pov(parse_scene(data)).text
    # glass: pigment O_d / (1 - O_t), transmit O_t, ior, no_shadow, and an opaque twin.
    assert re.search(r"rgbt <1\.0000000000000002, 1\.0000000000000002, 1\.0000000000000002, 0\.9>", sdl)
    assert sdl.count("interior { ior 1.5 }") == 1  # the plane is a thin sheet: no interior
    assert sdl.count("no_image no_reflection") == 2 and sdl.count("no_shadow") == 2
    assert "phong 0.5 phong_size 50" in sdl
    # red: ambient = ka I_a O_a / (kd O_d) per channel, reflection colour.
    amb = _nums(re.findall(r"ambient rgb <([^>]*)>", sdl)[1])
    assert amb == pytest.approx([0.1 * 0.4 / 0.8, 0.1 * 0.05 / 0.1, 0.1 * 0.05 / 0.1])
    assert "reflection { rgb <0.2, 0.2, 0.2> }" in sdl


def test_shadows_off_writes_no_shadow_everywhere() -> None:
    data = _scene(image={"width": 16, "height": 9, "shadows": False},
                  objects=[{"type": "sphere"}, {"type": "box"}])
    sdl = export_pov(parse_scene(data)).text
    assert sdl.count("no_shadow") == 2 and "no_image" not in sdl


@pytest.mark.parametrize("att,exact,expect", [
    ((1, 0, 0.005), True, ["color rgb <0.4, 0.4, 0.4>", "fade_distance 14.142135623730951", "fade_power 2"]),
    ((1, 0.2, 0), True, ["color rgb <0.4, 0.4, 0.4>", "fade_distance 5", "fade_power 1"]),
    ((2, 0, 0), True, ["color rgb <0.4, 0.4, 0.4> }"]),
    ((1, 0.1, 0.01), False, ["fade_power 2"]),
    ((0, 0, 1), False, ["fade_power 2"]),
])
def test_light_attenuation_mapping(att, exact: bool, expect: list[str]) -> None:
    data = _scene(lights=[{"type": "point", "position": [0, 5, 0], "color": [0.8, 0.8, 0.8], "attenuation": list(att)}])
    exp = export_pov(parse_scene(data))
    for e in expect:
        assert e in exp.text, exp.text
    assert (not exp.approximations) == exact, exp.approximations


def test_directional_and_spot_lights() -> None:
    data = _scene(lights=[{"type": "directional", "direction": [0, -1, 0], "color": [1, 1, 1]},
                          {"type": "spot", "position": [0, 4, 0], "direction": [0, -1, 0], "color": [1, 1, 1],
                           "angle": 30, "penumbra": 10}],
                  objects=[{"type": "sphere"}])
    exp = export_pov(parse_scene(data))
    assert "parallel point_at" in exp.text
    assert "spotlight point_at <0, 3, 0> radius 20 falloff 30 tightness 0" in exp.text
    assert any("penumbra" in a for a in exp.approximations)


def test_cli_export_writes_a_file_and_lists_approximations(tmp_path) -> None:
    out = tmp_path / "showcase.pov"
    cmd = [sys.executable, "-c", "import sys, argparse; from tessera.cli import export; "
           "p = argparse.ArgumentParser(); export.register(p.add_subparsers()); "
           "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))",
           "export", "--pov", "--example", "showcase", "-o", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert out.read_text().startswith("// Exported by tessera export --pov")
    assert "approximation" in res.stderr
    bad = subprocess.run(cmd[:3] + ["export", "--pov", str(tmp_path / "missing.json")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and "cannot read" in bad.stderr


def _pov_image(scene, tmp_path, w: int, h: int) -> np.ndarray:
    from tessera.imageio import read_image

    write_pov(scene, tmp_path / "s.pov", width=w, height=h)
    res = subprocess.run(povray_command("s.pov", "s.png", w, h), cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return np.asarray(read_image(str(tmp_path / "s.png")), dtype=np.float64)[..., :3]


@pytest.mark.skipif(POVRAY is None, reason="povray is not installed (apt-get install -y povray)")
@pytest.mark.parametrize("name,tol,bound", [("spec", 1, 0.005), ("bench", 1, 0.005), ("thin", 1, 0.005),
                                            ("showcase", 5, 0.05)])
def test_povray_renders_the_export_like_the_reference(tmp_path, name: str, tol: int, bound: float) -> None:
    w, h = 96, 54
    scene = load_example(name)
    pov = _pov_image(scene, tmp_path, w, h)
    ref = np.clip(render_reference(scene, width=w, height=h), 0, 1)
    # POV's PNG holds round(255 v) (File_Gamma 1): compare on the same 8-bit codes.
    d = np.abs(np.round(pov * 255) - np.round(ref * 255)).max(axis=2)
    frac = float(np.mean(d > tol))
    assert frac <= bound, f"{name}: {frac:.2%} of pixels differ by > {tol}/255 (bound {bound:.1%})"


@pytest.mark.skipif(POVRAY is None, reason="povray is not installed (apt-get install -y povray)")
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
    d["objects"] = [{"type": "group", "transform": [{"rotate": {"axis": [1, 0, 0], "angle": 90}}],
                     "children": d["objects"]}]
    scene = parse_scene(d)
    pov = _pov_image(scene, tmp_path, 96, 54)
    ref = np.clip(render_reference(scene, width=96, height=54), 0, 1)
    d8 = np.abs(np.round(pov * 255) - np.round(ref * 255)).max(axis=2)
    assert float(np.mean(d8 > 1)) <= 0.005
