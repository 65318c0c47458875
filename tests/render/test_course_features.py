"""The course's features in the kernels against the float64 reference renderer: the thin
lens, stratified (non-square) sample counts, the course's transmission rule and the
corner-aligned bilinear texture filter; a perfect square under stratified sampling is the
grid bit for bit; ``tessera render`` records the course settings in the image."""

from __future__ import annotations

import base64
import copy
import json
from pathlib import Path

import numpy as np
import pytest
from tessera.reference import pattern, render_reference, sample_offsets
from tessera.render import render
from tessera.scene.parse import parse_scene

W, H = 64, 48
# 4 x 4 texels, each a different colour (so every filter and offset shows)
_TEX = (np.arange(48).reshape(4, 4, 3) * 5).astype(np.uint8)


def _png_b64() -> str:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(oiio.ImageSpec(4, 4, 3, "uint8"))
    buf.set_pixels(oiio.ROI(0, 4, 0, 4), _TEX)
    path = Path(__file__).parent / "_tmp_tex.png"
    try:
        buf.write(str(path))
        return base64.b64encode(path.read_bytes()).decode()
    finally:
        path.unlink(missing_ok=True)


BASE = {
    "camera": {"eye": [0, 1.2, 5], "look_at": [0, 0.4, 0], "fov_y": 45},
    "image": {"width": W, "height": H, "max_depth": 4, "clamp_bounces": True, "encoding": "linear"},
    "ambient": [0.1, 0.1, 0.1],
    "lights": [{"type": "point", "position": [2, 4, 3], "color": [1, 1, 1]}],
    "materials": {
        "glass": {
            "diffuse": [0.1, 0.1, 0.1],
            "transparent": [0.6, 0.6, 0.6],
            "reflective": [0.3, 0.3, 0.3],
            "ior": 1.3,
        },
        "floor": {"diffuse": [0.8, 0.8, 0.8], "texture": {"image": "t", "repeat": [3, 3]}},
    },
    "objects": [
        {"type": "sphere", "center": [0, 0.5, 0], "radius": 0.6, "material": "glass"},
        {"type": "plane", "point": [0, -0.2, 0], "normal": [0, 1, 0], "material": "floor"},
        {"type": "box", "min": [-2, 0, -3], "max": [-1, 1, -2], "material": "floor"},
    ],
}


def scene(**edits):
    s = copy.deepcopy(BASE)
    s["textures"] = {"t": {"data": _png_b64()}}
    for path, value in edits.items():
        obj = s
        *head, last = path.split(".")
        for k in head:
            obj = obj[k]
        obj[last] = value
    return parse_scene(s)


def _off(a: np.ndarray, b: np.ndarray) -> float:
    d = np.abs(np.clip(a, 0, 1) - np.clip(b, 0, 1)).max(axis=2)
    return float(np.mean(d > 2 / 255))


CASES = {
    "thin lens": {"camera.aperture": 0.2, "camera.focal_distance": 4.0, "image.samples": 9},
    "thin lens, 1 sample": {"camera.aperture": 0.2},
    "stratified 7": {"image.sampling": "stratified", "image.samples": 7},
    "stratified 20 + lens": {
        "image.sampling": "stratified",
        "image.samples": 20,
        "camera.aperture": 0.1,
    },
    "course transmission": {"image.transmission": "course"},
    "bilinear-corner": {"materials.floor.texture.filter": "bilinear-corner"},
    "bilinear": {"materials.floor.texture.filter": "bilinear"},
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_kernels_match_the_reference(name):
    s = scene(**CASES[name])
    got = render(s).image
    want = render_reference(s)
    off = _off(got, want)
    print(f"{name}: {100 * off:.3f}% of pixels off by more than 2/255")
    assert off <= 0.005


@pytest.mark.parametrize(
    "name", ["thin lens", "course transmission", "bilinear-corner", "stratified 7"]
)
def test_each_feature_changes_the_image(name):
    """Each setting makes a difference the reference also sees (so the match above is not
    two renderers ignoring it)."""
    plain = render_reference(scene())
    assert _off(render_reference(scene(**CASES[name])), plain) > 0.01


def test_square_count_is_the_grid_bit_for_bit():
    grid = render(scene(**{"image.samples": 9})).image
    strat = render(scene(**{"image.samples": 9, "image.sampling": "stratified"})).image
    assert np.array_equal(grid, strat)
    sx, sy = sample_offsets(9)
    g = (np.arange(3) + 0.5) / 3
    assert np.array_equal(sx, np.tile(g, 3)) and np.array_equal(sy, np.repeat(g, 3))


def test_pattern_is_stratified():
    for n in (2, 3, 5, 7, 20, 33, 256):
        i, j, nj, rows = pattern(n)
        assert len(i) == n and rows * rows <= n < (rows + 1) ** 2
        assert set(np.bincount(j)) <= {n // rows, n // rows + 1}
        sx, sy = sample_offsets(n, stratified=True)
        assert np.all((sx > 0) & (sx < 1) & (sy > 0) & (sy < 1))
    i, j, nj, rows = pattern(20)
    assert rows == 4 and set(nj) == {5}


def test_render_records_course_settings(tmp_path: Path):
    import OpenImageIO as oiio
    from tessera.cli import main

    folder = tmp_path / "intersect" / "required"
    folder.mkdir(parents=True)
    src = folder / "s.json"
    src.write_text(
        json.dumps(
            {
                "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.5, "specularCoeff": 0.5},
                "cameraData": {
                    "position": [0, 0, 5],
                    "up": [0, 1, 0],
                    "heightAngle": 45,
                    "look": [0, 0, -1],
                },
                "groups": [
                    {
                        "lights": [
                            {"type": "directional", "color": [1, 1, 1], "direction": [0, 0, -1]}
                        ],
                        "primitives": [{"type": "sphere", "diffuse": [1, 0, 0]}],
                    }
                ],
            }
        )
    )
    out = tmp_path / "o.png"
    assert (
        main(
            [
                "render",
                str(src),
                "-o",
                str(out),
                "--width",
                "32",
                "--height",
                "24",
                "--course-settings",
                "samples=5",
            ]
        )
        == 0
    )
    spec = oiio.ImageInput.open(str(out)).spec()
    meta = {a.name: a.value for a in spec.extra_attribs}
    text = " ".join(str(v) for v in meta.values())
    assert "stage=intersect" in text and "samples=5" in text, meta
