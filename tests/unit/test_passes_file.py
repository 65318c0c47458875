"""Render passes without a device (issue 22): image.passes validation, the id tables, and
the multi-channel EXR read back through OpenImageIO (channel names and stored types)."""

from __future__ import annotations

import numpy as np
import pytest
from tessera.errors import SceneError
from tessera.imageio import read_channels, read_image, read_metadata
from tessera.jobs.results import encode_result
from tessera.passes import CHANNELS, id_tables
from tessera.scene.parse import parse_scene

ALL = ["color", "alpha", "depth", "normal", "albedo", "position", "object_id", "material_id"]


def scene(passes=None, **image):
    img = {"width": 4, "height": 3, **image}
    if passes is not None:
        img["passes"] = passes
    return parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "image": img,
            "materials": {"red": {"diffuse": [1, 0, 0]}},
            "objects": [
                {"type": "plane", "material": "red"},
                {
                    "type": "group",
                    "children": [
                        {"type": "sphere", "name": "ball"},
                        {"type": "box", "material": {"diffuse": [0, 1, 0]}},
                    ],
                },
            ],
        }
    )


def _errors(passes, **image) -> list:
    with pytest.raises(SceneError) as e:
        scene(passes, **image)
    return e.value.errors


def test_unknown_pass_names_the_field_and_the_rule():
    (err,) = _errors(["color", "zdepth"])
    text = f"{err.path} {err.message}"
    assert "image.passes" in text and "'zdepth'" in err.message
    assert "one of color, alpha, depth" in err.message


def test_a_pass_named_twice_is_refused():
    (err,) = _errors(["depth", "depth"])
    assert "image.passes" in err.message and "once" in err.message


def test_progressive_refuses_passes_naming_the_field():
    for image in ({"budget_ms": 100}, {"quality": {"metric": "rmse", "target": 0.01}}):
        (err,) = _errors(["depth"], **image)
        assert "image.passes" in err.message and "progressive" in err.message
    scene(["color"], budget_ms=100)  # colour alone is what progressive writes anyway


def test_absent_passes_dump_as_before():
    assert "passes" not in scene().model_dump()["image"]
    assert scene(["depth", "color"]).image.extra_passes() == ("depth",)


def test_id_tables_follow_document_order():
    t = id_tables(scene(ALL))
    assert t["objects"] == [
        {"path": "objects[0]", "name": None},
        {"path": "objects[1].children[0]", "name": "ball"},
        {"path": "objects[1].children[1]", "name": None},
    ]
    assert t["materials"] == [
        {"name": "red"},
        {"name": "default"},
        {"name": "inline", "path": "objects[1].children[1]"},
    ]


def _fake(h=3, w=4):
    rng = np.random.default_rng(1)
    color = rng.uniform(0, 1, (h, w, 3)).astype(np.float32)
    depth = rng.uniform(1, 1000, (h, w)).astype(np.float32)
    depth[0, 0] = np.inf
    passes = {
        "alpha": rng.uniform(0, 1, (h, w)).astype(np.float32),
        "depth": depth,
        "normal": rng.uniform(-1, 1, (h, w, 3)).astype(np.float32),
        "albedo": rng.uniform(0, 1, (h, w, 3)).astype(np.float32),
        "position": rng.uniform(-1e4, 1e4, (h, w, 3)).astype(np.float32),
        "object_id": rng.integers(-1, 70000, (h, w)).astype(np.float32),
        "material_id": rng.integers(-1, 3, (h, w)).astype(np.float32),
    }
    return color, passes


@pytest.mark.parametrize("fmt", ["exr", "exr32"])
def test_exr_holds_every_pass_with_compositor_names(fmt):
    sc = scene(ALL)
    color, passes = _fake()
    data = encode_result(color, fmt, "srgb", {}, scene=sc, passes=passes)
    chans, types = read_channels(data)
    want = [c for n in ALL for c in CHANNELS[n]]
    assert sorted(chans) == sorted(want)
    assert {"R", "G", "B", "A", "Z", "N.X", "albedo.R", "P.Z", "object_id"} <= set(chans)
    wide = {"Z", "P.X", "P.Y", "P.Z", "object_id", "material_id"}
    for c in want:  # distances and ids are never rounded to half
        assert types[c] == ("float" if fmt == "exr32" or c in wide else "half"), c
    np.testing.assert_array_equal(chans["Z"], passes["depth"])  # +inf background kept
    np.testing.assert_array_equal(chans["object_id"], passes["object_id"])
    np.testing.assert_array_equal(chans["P.Y"], passes["position"][..., 1])
    tol = 1e-3 if fmt == "exr" else 0
    np.testing.assert_allclose(chans["N.Z"], passes["normal"][..., 2], atol=tol)
    np.testing.assert_allclose(chans["albedo.G"], passes["albedo"][..., 1], atol=tol)
    np.testing.assert_allclose(chans["A"], passes["alpha"], atol=tol)
    meta = read_metadata(data)
    assert meta["tessera:render_passes"] == ",".join(ALL)
    assert "primary ray" in meta["tessera:depth_pass"]
    assert '"name": "ball"' in meta["tessera:object_ids"]


def test_one_pass_as_float_and_as_png():
    sc = scene(ALL)
    color, passes = _fake()
    chans, types = read_channels(
        encode_result(color, "exr", "srgb", {}, scene=sc, passes=passes, only="depth")
    )
    assert list(chans) == ["Z"] and types == {"Z": "float"}
    np.testing.assert_array_equal(chans["Z"], passes["depth"])
    png = read_image(encode_result(color, "png", "srgb", {}, scene=sc, passes=passes, only="depth"))
    assert png.shape == (3, 4, 1)
    d = passes["depth"]
    fin = np.isfinite(d)
    near = np.unravel_index(np.where(fin, d, np.inf).argmin(), d.shape)
    far = np.unravel_index(np.where(fin, d, -np.inf).argmax(), d.shape)
    assert png[near] == 0 and png[far] == 1 and png[0, 0] == 1  # background: far
    with pytest.raises(KeyError):
        encode_result(color, "exr", "srgb", {}, scene=scene(["depth"]), passes={}, only="normal")


def test_png_of_all_passes_is_the_colour_image():
    sc = scene(ALL)
    color, passes = _fake()
    a = read_image(encode_result(color, "png", "srgb", {}, scene=sc, passes=passes))
    b = read_image(encode_result(color, "png", "srgb", {}, scene=sc))
    np.testing.assert_array_equal(a, b)


def test_tiff_keeps_every_pass_with_the_names_recorded():
    """TIFF has no channel names of its own: the file records them (ImageDescription's
    ``channels``), and both readers (tessera.imageio, the client) use that record."""
    from tessera_client._image import decode_passes

    sc = scene(ALL)
    color, passes = _fake()
    data = encode_result(color, "tiff", "srgb", {}, scene=sc, passes=passes)
    chans, types = read_channels(data)
    assert list(chans) == [c for n in ALL for c in CHANNELS[n]]
    assert set(types.values()) == {"float"}
    np.testing.assert_array_equal(chans["object_id"], passes["object_id"])
    np.testing.assert_array_equal(chans["N.Y"], passes["normal"][..., 1])
    got = decode_passes(data, "tiff")
    assert set(got) == set(ALL)
    np.testing.assert_array_equal(got["color"], color)
    for name, a in passes.items():
        np.testing.assert_array_equal(got[name], a, err_msg=name)


def test_the_host_reads_the_kernels_passes_layout():
    """tessera/passes.py's RAW_FIELDS is kernels/entry/passes.cl's PASS_FLOATS."""
    import re
    from importlib import resources

    from tessera.passes import RAW_FIELDS

    src = resources.files("tessera.kernels").joinpath("entry/passes.cl").read_text()
    (n,) = re.findall(r"#define PASS_FLOATS (\d+)", src)
    assert int(n) == RAW_FIELDS
