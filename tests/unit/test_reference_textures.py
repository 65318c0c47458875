"""Texture coordinates, texel lookup and texture loading of the reference renderer.

The (u, v) formulas are the project's reading of the CS1230 convention and are
documented in ``tessera/reference/textures.py``; these tests pin exactly those
formulas (if the formulas are changed after checking the course images, change
the expected numbers here with them).
"""

from __future__ import annotations

import base64
import math

import numpy as np
import OpenImageIO as oiio
import pytest
from tessera.reference import render_reference, sample_texture, surface_uv, trace_rays
from tessera.reference.shapes import (
    BOX_XNEG,
    BOX_XPOS,
    BOX_YNEG,
    BOX_YPOS,
    BOX_ZNEG,
    BOX_ZPOS,
    PART_CAP_BOTTOM,
    PART_CAP_TOP,
    PART_SIDE,
)
from tessera.reference.textures import load_textures
from tessera.scene import parse_scene

TOL = 1e-12


def uv(kind, params, p, part=0):
    u, v = surface_uv(kind, params, np.array([p], dtype=float), np.array([part]))
    return float(u[0]), float(v[0])


@pytest.mark.parametrize(
    "p, u_exp, v_exp",
    [
        ((0, 0, 1), 0.75, 0.5),  # theta = atan2(1, 0) = pi/2 -> 1 - 1/4
        ((0, 0, -1), 0.25, 0.5),  # theta = -pi/2 -> 1/4
        ((-1, 0, 0), 0.5, 0.5),  # theta = pi -> 1 - 1/2
        ((1, 0, 0), 1.0, 0.5),  # theta = 0 -> 1 (the seam; wraps to 0 in the lookup)
        ((0, 1, 0), 1.0, 1.0),  # north pole: v = 1
        ((0, -1, 0), 1.0, 0.0),  # south pole: v = 0
        ((0.5, math.sqrt(0.5), -0.5), 0.125, 0.75),  # latitude 45 deg, theta = -pi/4
    ],
)
def test_sphere_uv(p, u_exp, v_exp):
    assert uv("sphere", {}, p) == pytest.approx((u_exp, v_exp), abs=TOL)


def test_sphere_uv_uses_centre_and_radius():
    assert uv("sphere", {"center": (1, 2, 3), "radius": 2}, (1, 2, 5)) == pytest.approx(
        (0.75, 0.5), abs=TOL
    )


@pytest.mark.parametrize(
    "part, p, u_exp, v_exp",
    [
        # Box [-1, 1]^3: s = (p + 1) / 2.
        (BOX_ZPOS, (0.5, -0.5, 1), 0.75, 0.25),  # +z: u = s_x, v = s_y
        (BOX_ZNEG, (0.5, -0.5, -1), 0.25, 0.25),  # -z: u = 1 - s_x
        (BOX_XPOS, (1, 0.5, 0.5), 0.25, 0.75),  # +x: u = 1 - s_z, v = s_y
        (BOX_XNEG, (-1, 0.5, 0.5), 0.75, 0.75),  # -x: u = s_z
        (BOX_YPOS, (0.5, 1, 0.5), 0.75, 0.25),  # +y: u = s_x, v = 1 - s_z
        (BOX_YNEG, (0.5, -1, 0.5), 0.75, 0.75),  # -y: v = s_z
    ],
)
def test_box_uv(part, p, u_exp, v_exp):
    assert uv("box", {}, p, part) == pytest.approx((u_exp, v_exp), abs=TOL)


@pytest.mark.parametrize("kind", ["cylinder", "cone"])
def test_revolved_uv(kind):
    prm = {"radius": 2, "y0": 0, "y1": 4}
    # Side at height 1 of 4, angle theta = -pi/2 (z = -r): u = 1/4, v = 1/4.
    assert uv(kind, prm, (0, 1, -2), PART_SIDE) == pytest.approx((0.25, 0.25), abs=TOL)
    # Base disc: u = 0.5 + x/(2r), v = 0.5 + z/(2r).
    assert uv(kind, prm, (1, 0, -1), PART_CAP_BOTTOM) == pytest.approx((0.75, 0.25), abs=TOL)
    if kind == "cylinder":  # top disc: v = 0.5 - z/(2r)
        assert uv(kind, prm, (1, 4, -1), PART_CAP_TOP) == pytest.approx((0.75, 0.75), abs=TOL)


def test_plane_uv_frames():
    # n = +y: u = x, v = -z; n = +z: u = x, v = y; n = +x: u = -z, v = y.
    assert uv("plane", {}, (0.3, 0, -0.2)) == pytest.approx((0.3, 0.2), abs=TOL)
    assert uv("plane", {"normal": (0, 0, 1)}, (0.3, 0.4, 0)) == pytest.approx((0.3, 0.4), abs=TOL)
    assert uv("plane", {"normal": (1, 0, 0), "point": (2, 0, 0)}, (2, 0.4, -0.3)) == pytest.approx(
        (0.3, 0.4), abs=TOL
    )


# --------------------------------------------------------------------------- lookup

# 2 rows x 3 columns; row 0 is the top of the image.
IMG = np.array(
    [[[1, 0, 0], [0, 1, 0], [0, 0, 1]], [[1, 1, 0], [0, 1, 1], [1, 0, 1]]],
    dtype=float,
)


@pytest.mark.parametrize(
    "u, v, repeat, texel",
    [
        (0.1, 0.9, (1, 1), (0, 0)),  # top-left
        (0.1, 0.1, (1, 1), (1, 0)),  # v = 0 at the bottom: bottom-left
        (0.9, 0.1, (1, 1), (1, 2)),
        (0.5, 0.75, (1, 1), (0, 1)),  # col floor(1.5) = 1
        (1.0, 1.0, (1, 1), (1, 0)),  # u = v = 1 wrap to col 0 and the bottom row
        (0.6, 0.3, (2, 2), (0, 1)),  # U = 1.2 -> col floor(3.6) mod 3 = 0... see below
    ],
)
def test_nearest_lookup(u, v, repeat, texel):
    if repeat == (2, 2):
        # U = 1.2: floor(1.2 * 3) = 3 -> col 0; V = 0.6: floor(0.6 * 2) = 1 -> top row 0.
        texel = (0, 0)
    got = sample_texture(IMG, np.array([u]), np.array([v]), repeat, "nearest")
    np.testing.assert_array_equal(got[0], IMG[texel])


def test_bilinear_lookup():
    # Texel centres: x = U w - 0.5, y = V h - 0.5 counted from the bottom.
    cx = lambda c: (c + 0.5) / 3  # noqa: E731
    cy = lambda r_from_bottom: (r_from_bottom + 0.5) / 2  # noqa: E731
    # At a centre: the texel itself.
    got = sample_texture(IMG, np.array([cx(1)]), np.array([cy(1)]), (1, 1), "bilinear")
    np.testing.assert_allclose(got[0], IMG[0, 1], atol=TOL)
    # Halfway between columns 1 and 2 of the top row.
    got = sample_texture(
        IMG, np.array([(cx(1) + cx(2)) / 2]), np.array([cy(1)]), (1, 1), "bilinear"
    )
    np.testing.assert_allclose(got[0], (IMG[0, 1] + IMG[0, 2]) / 2, atol=TOL)
    # At u = 0 (left edge) on the bottom row's centre: halfway between col 2 and col 0 (wrap).
    got = sample_texture(IMG, np.array([0.0]), np.array([cy(0)]), (1, 1), "bilinear")
    np.testing.assert_allclose(got[0], (IMG[1, 2] + IMG[1, 0]) / 2, atol=TOL)
    # Quarter of the way up from the bottom-row centre of col 0 to the top-row centre.
    got = sample_texture(IMG, np.array([cx(0)]), np.array([cy(0) + 0.25 / 2]), (1, 1), "bilinear")
    np.testing.assert_allclose(got[0], 0.75 * IMG[1, 0] + 0.25 * IMG[0, 0], atol=TOL)


# --------------------------------------------------------------------------- rendering

CHECKER = np.array([[[0.9, 0.1, 0.1], [0.1, 0.9, 0.1]], [[0.1, 0.1, 0.9], [0.9, 0.9, 0.1]]])


def textured_floor(blend=0.5, repeat=(1, 1), **img):
    return parse_scene(
        {
            "camera": {"eye": [0, 5, 0.01], "look_at": [0, 0, 0]},
            "image": {"width": 4, "height": 4, **img},
            "lights": [{"type": "directional", "direction": [0, -1, 0], "color": [1, 1, 1]}],
            "textures": {"chk": {"path": "chk.png"}},
            "objects": [
                {
                    "type": "plane",
                    "material": {
                        "diffuse": [0.2, 0.2, 0.2],
                        "texture": {"image": "chk", "blend": blend, "repeat": list(repeat)},
                    },
                }
            ],
        }
    )


@pytest.mark.parametrize(
    "x, z, texel",
    [
        (0.25, -0.25, (1, 0)),  # u = 0.25, v = 0.25: bottom-left
        (0.75, -0.75, (0, 1)),  # u = 0.75, v = 0.75: top-right
        (0.25, 0.25, (0, 0)),  # v = -0.25 -> 0.75 after wrapping: top-left
        (-0.25, -0.25, (1, 1)),  # u = -0.25 -> 0.75: bottom-right
    ],
)
def test_textured_plane_blend(x, z, texel):
    # I = kd * O_d' * N.L * I_m with N.L = 1: O_d' = 0.5 * 0.2 + 0.5 * T.
    sc = textured_floor()
    got = trace_rays(sc, [(x, 1, z)], [(0, -1, 0)], textures={"chk": CHECKER})[0]
    np.testing.assert_allclose(got, 0.1 + 0.5 * CHECKER[texel], atol=TOL)


def test_texture_repeat_and_untextured_ambient():
    # repeat (2, 2): (0.3, 0, -0.3) -> U = V = 0.6 -> col 1, top row.
    sc = textured_floor(blend=1.0, repeat=(2, 2))
    got = trace_rays(sc, [(0.3, 1, -0.3)], [(0, -1, 0)], textures={"chk": CHECKER})[0]
    np.testing.assert_allclose(got, CHECKER[0, 1], atol=TOL)
    # The ambient term uses O_a = the material's diffuse key (0.2), not the texture.
    sc = parse_scene(
        {
            "camera": {"eye": [0, 5, 0.01], "look_at": [0, 0, 0]},
            "ambient": [1, 1, 1],
            "textures": {"chk": {"path": "chk.png"}},
            "objects": [
                {
                    "type": "plane",
                    "material": {"diffuse": [0.2, 0.2, 0.2], "texture": {"image": "chk"}},
                }
            ],
        }
    )
    got = trace_rays(sc, [(0.3, 1, -0.3)], [(0, -1, 0)], textures={"chk": CHECKER})[0]
    np.testing.assert_allclose(got, 0.2, atol=TOL)


def test_textured_sphere_front():
    # Camera on +z sees the point (0, 0, 1) of a unit sphere: u = 0.75, v = 0.5; a 4 x 2
    # image: col floor(3) = 3, row from the bottom floor(1) = 1 -> file row 0.
    img = np.arange(24, dtype=float).reshape(2, 4, 3) / 24
    sc = parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "image": {"width": 3, "height": 3},
            "lights": [{"type": "directional", "direction": [0, 0, -1], "color": [1, 1, 1]}],
            "textures": {"t": {"path": "t.png"}},
            "objects": [{"type": "sphere", "material": {"texture": {"image": "t"}}}],
        }
    )
    out = render_reference(sc, textures={"t": img})
    np.testing.assert_allclose(out[1, 1], img[0, 3], atol=TOL)


# --------------------------------------------------------------------------- loading


def write_png(path, pixels_u8):
    h, w, c = pixels_u8.shape
    out = oiio.ImageOutput.create(str(path))
    assert out is not None
    assert out.open(str(path), oiio.ImageSpec(w, h, c, "uint8"))
    assert out.write_image(pixels_u8)
    out.close()


def test_load_textures_path_and_base64(tmp_path):
    px = np.array([[[0, 51, 255], [255, 128, 1]], [[10, 20, 30], [200, 100, 50]]], dtype=np.uint8)
    write_png(tmp_path / "tex.png", px)
    data = base64.b64encode((tmp_path / "tex.png").read_bytes()).decode()
    sc = parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "textures": {"a": {"path": "tex.png"}, "b": {"data": data}},
        }
    )
    tex = load_textures(sc, str(tmp_path))
    for name in ("a", "b"):
        assert tex[name].dtype == np.float64 and tex[name].shape == (2, 2, 3)
        # 8-bit values / 255, no sRGB decoding.
        np.testing.assert_array_equal(tex[name], px.astype(np.float64) / 255.0)


def test_render_loads_textures_from_scene_dir(tmp_path):
    px = np.zeros((2, 2, 3), dtype=np.uint8)
    px[:, :] = (255, 0, 51)
    write_png(tmp_path / "chk.png", px)
    sc = textured_floor(blend=1.0)
    out = render_reference(sc, scene_dir=str(tmp_path))
    # Every pixel sees the floor lit from above with N.L = 1: the texel (1, 0, 0.2).
    np.testing.assert_allclose(out, np.broadcast_to([1.0, 0.0, 0.2], out.shape), atol=TOL)


def test_missing_texture_image_is_a_clear_error():
    with pytest.raises(ValueError, match="chk"):
        render_reference(textured_floor(), textures={"other": CHECKER})
