"""Render passes (image.passes, issue 22) on every OpenCL device, against the float64
reference's own passes (tessera.reference.passes): depth and normals on analytic shapes to
float32 accuracy, ids equal to the reference's first hits, albedo and alpha as the
reference averages them; and the colour image of a scene is the same, bit for bit, with
and without passes (TESSERA_PASSES only adds the passes buffer)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from tessera.reference import render_reference_passes
from tessera.scene.parse import parse_scene

ALL = ["color", "alpha", "depth", "normal", "albedo", "position", "object_id", "material_id"]

SCENE = {
    "camera": {"eye": [0.5, 2.0, 7.0], "look_at": [0, 0.6, 0], "fov_y": 50},
    "image": {"width": 48, "height": 36, "max_depth": 3},
    "lights": [{"type": "point", "position": [4, 6, 5], "color": [0.9, 0.9, 0.9]}],
    "materials": {
        "floor": {"diffuse": [0.5, 0.55, 0.6], "reflective": [0.2, 0.2, 0.2]},
        "red": {"diffuse": [0.8, 0.1, 0.1], "specular": [0.5, 0.5, 0.5]},
    },
    "objects": [
        {"type": "plane", "material": "floor"},
        {"type": "sphere", "name": "ball", "center": [-1, 1, 0], "radius": 1, "material": "red"},
        {
            "type": "sphere",
            "center": [1.4, 0.7, 0.8],
            "radius": 0.7,
            "material": {"diffuse": [0.2, 0.3, 0.9], "transparent": [0.5, 0.5, 0.5], "ior": 1.4},
        },
        {"type": "box", "transform": [{"translate": [1.5, 0.5, -2]}], "material": "red"},
    ],
}


def scene(**image):
    s = copy.deepcopy(SCENE)
    s["image"].update(image)
    return parse_scene(s)


def render(engine, sc):
    cs = engine.compile(sc)
    for r in engine.scheduler.runners:  # the variant under test, not a stand-in
        r.program(cs.features)
    return engine.render_compiled(cs)


@pytest.mark.parametrize("samples", [1, 4])
def test_colour_is_bit_identical_with_passes(cl_engine, samples):
    plain = render(cl_engine, scene(samples=samples))
    assert plain.passes == {}
    asked_colour = render(cl_engine, scene(samples=samples, passes=["color"]))
    with_passes = render(cl_engine, scene(samples=samples, passes=ALL))
    assert "passes" not in plain.stats.features and "passes" in with_passes.stats.features
    assert np.ptp(plain.image) > 0.1, "the image is nearly flat: the comparison proves little"
    assert np.array_equal(asked_colour.image, plain.image)
    assert np.array_equal(with_passes.image, plain.image), "passes changed the colour image"
    assert set(with_passes.passes) == set(ALL) - {"color"}


def test_passes_match_reference_first_hits(cl_engine):
    sc = scene(passes=ALL)
    got = render(cl_engine, sc).passes
    ref = render_reference_passes(sc)
    oid, rid = got["object_id"], ref["object_id"]
    assert set(np.unique(rid).tolist()) == {-1, 0, 1, 2, 3}, "every object should be seen"
    same = oid == rid
    # Only silhouette pixels may differ (float32 vs float64 hit/miss on a grazing ray).
    assert same.mean() >= 0.995, f"{(~same).sum()} object ids differ from the reference's"
    np.testing.assert_array_equal(got["material_id"][same], ref["material_id"][same])
    hit = same & (rid >= 0)
    assert np.isinf(got["depth"][same & (rid < 0)]).all()
    np.testing.assert_allclose(got["depth"][hit], ref["depth"][hit], rtol=2e-5)
    np.testing.assert_allclose(got["normal"][hit], ref["normal"][hit], atol=2e-5)
    err = np.abs(got["position"][hit] - ref["position"][hit]).max(axis=1)
    assert (err <= 2e-5 * np.maximum(ref["depth"][hit], 1.0)).all(), float(err.max())
    np.testing.assert_allclose(got["albedo"][hit], ref["albedo"][hit], atol=1e-6)
    np.testing.assert_array_equal(got["alpha"][same], ref["alpha"][same])


def test_antialiased_passes_match_reference(cl_engine):
    """4 samples: alpha, normal and albedo are means over the samples; depth and ids come
    from the first sample (not the pixel centre)."""
    sc = scene(samples=4, passes=ALL)
    got = render(cl_engine, sc).passes
    ref = render_reference_passes(sc)
    assert ((ref["alpha"] > 0) & (ref["alpha"] < 1)).any(), "no edge pixel to average over"
    same = got["object_id"] == ref["object_id"]
    assert same.mean() >= 0.99
    close = np.abs(got["alpha"] - ref["alpha"]) <= 1e-6
    assert close.mean() >= 0.99, "alpha is not the mean coverage of the samples"
    ok = close & same
    np.testing.assert_allclose(got["normal"][ok], ref["normal"][ok], atol=3e-5)
    np.testing.assert_allclose(got["albedo"][ok], ref["albedo"][ok], atol=1e-6)
    hit = ok & (ref["object_id"] >= 0)
    np.testing.assert_allclose(got["depth"][hit], ref["depth"][hit], rtol=2e-5)
    # the first sample is not the pixel centre: its depth differs from a 1-sample render's
    centre = render_reference_passes(sc, samples=1)["depth"]
    both = hit & np.isfinite(centre)
    assert not np.allclose(ref["depth"][both], centre[both], rtol=1e-4)


def test_cli_writes_every_pass_to_one_exr(cl_device_index, tmp_path):
    """``tessera render scene.json -o out.exr``: one file, every pass asked, values as the
    engine's (the reference's depth where both see the same object)."""
    import json

    from tessera.cli import main
    from tessera.imageio import read_channels, read_metadata

    src = copy.deepcopy(SCENE)
    src["image"]["passes"] = ["depth", "object_id", "normal"]
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(src))
    out = tmp_path / "out.exr"
    assert main(["render", str(path), "-o", str(out), "--quiet"]) == 0
    chans, types = read_channels(str(out))
    assert sorted(chans) == sorted(["R", "G", "B", "Z", "N.X", "N.Y", "N.Z", "object_id"])
    assert types["Z"] == "float" and types["object_id"] == "float" and types["R"] == "half"
    ref = render_reference_passes(parse_scene(src))
    same = chans["object_id"] == ref["object_id"]
    assert same.mean() >= 0.995
    hit = same & (ref["object_id"] >= 0)
    np.testing.assert_allclose(chans["Z"][hit], ref["depth"][hit], rtol=2e-5)
    assert np.isinf(chans["Z"][same & (ref["object_id"] < 0)]).all()
    meta = read_metadata(str(out))
    assert meta["tessera:render_passes"] == "color,depth,normal,object_id"
    assert json.loads(meta["tessera:object_ids"])[1] == {"path": "objects[1]", "name": "ball"}


CHECKER_PNG = (  # a 4 x 4 red/blue checker (tests/render/test_images_reference.py)
    "iVBORw0KGgoAAAANSUhEUgAAAAQAAAAECAIAAAAmkwkpAAAAAXNSR0IDN8dNUwAAAARnQU1BAACxjwv8YQUAAAAgY0hSTQAAeiYAAICE"
    "AAD6AAAAgOgAAHUwAADqYAAAOpgAABdwnLpRPAAAAA5lWElmTU0AKgAAAAgAAAAAAAAA0lOTAAAACW9GRnMAAAAAAAAAAADaKrbOAAAA"
    "GElEQVQImWN4pqEhZ3MHQjLAWUCSAacMAPgDE2HzQ5IRAAAAAElFTkSuQmCC"
)


def test_textured_albedo_bvh_and_transforms_match_reference(cl_engine):
    """Albedo with textures blended in (nearest and bilinear), ids through the BVH (slots
    are not document order: planes come first in the kernel), normals of a non-uniformly
    scaled, rotated sphere."""
    from tessera.scene.compile import RenderOptions

    s = copy.deepcopy(SCENE)
    s["image"]["passes"] = ALL
    s["coefficients"] = {"kd": 0.8}
    s["textures"] = {"checker": {"data": CHECKER_PNG}}
    s["materials"]["floor"]["texture"] = {"image": "checker", "repeat": [3, 3], "blend": 0.6}
    s["materials"]["red"]["texture"] = {"image": "checker", "filter": "bilinear"}
    s["objects"].insert(
        1,
        {
            "type": "sphere",
            "transform": [
                {"scale": [1.6, 0.5, 0.8]},
                {"rotate": {"axis": [0, 0, 1], "angle": 30}},
                {"translate": [0.2, 2.4, -1]},
            ],
            "material": {"diffuse": [0.3, 0.9, 0.3]},
        },
    )
    sc = parse_scene(s)
    cs = cl_engine.compile(sc, options=RenderOptions(use_bvh=True))
    assert cs.features.use_bvh and cs.features.textures and cs.features.transforms
    for r in cl_engine.scheduler.runners:
        r.program(cs.features)
    got = cl_engine.render_compiled(cs).passes
    ref = render_reference_passes(sc)
    rid = ref["object_id"]
    assert set(np.unique(rid).tolist()) == {-1, 0, 1, 2, 3, 4}
    same = got["object_id"] == rid
    assert same.mean() >= 0.995
    hit = same & (rid >= 0)
    np.testing.assert_array_equal(got["material_id"][same], ref["material_id"][same])
    np.testing.assert_allclose(got["depth"][hit], ref["depth"][hit], rtol=2e-5)
    np.testing.assert_allclose(got["normal"][hit], ref["normal"][hit], atol=5e-5)
    floor = hit & (rid == 0)
    assert np.ptp(ref["albedo"][floor][:, 0]) > 0.1, "the texture does not show in the albedo"
    err = np.abs(got["albedo"][hit] - ref["albedo"][hit]).max(axis=1)
    # a texel edge may fall either side of a float32 (u, v): a few nearest-filter pixels
    assert (err <= 1e-5).mean() >= 0.98, f"{(err > 1e-5).sum()} albedo pixels differ"


def test_adaptive_refinement_keeps_colour_and_refines_passes(cl_engine):
    """image.adaptive: the colour is the same bit for bit with passes; refined pixels'
    alpha is their max_samples coverage (the reference's at that count)."""
    adaptive = {"threshold": 0.05, "max_samples": 16}
    plain = render(cl_engine, scene(samples=1, adaptive=adaptive))
    res = render(cl_engine, scene(samples=1, adaptive=adaptive, passes=ALL))
    assert res.stats.refined_pixels > 0
    assert np.array_equal(res.image, plain.image)
    alpha = res.passes["alpha"]
    fractional = (alpha > 0) & (alpha < 1)
    assert fractional.any(), "no refined edge pixel shows a partial coverage"
    ref16 = render_reference_passes(scene(samples=16, passes=ALL))["alpha"]
    close = np.abs(alpha[fractional] - ref16[fractional]) <= 1e-6
    assert close.mean() >= 0.95
    # 1 sample elsewhere: coverage 0 or 1 only where the pixel was not refined
    assert set(np.unique(alpha[~fractional]).tolist()) <= {0.0, 1.0}


def test_generic_stand_in_writes_the_same_passes(cl_engine):
    """The all-features variant that stands in while a specialised one builds keeps
    ``passes`` (KernelFeatures.generic) and writes the same passes, bit for bit."""
    import dataclasses

    cs = cl_engine.compile(scene(samples=4, passes=ALL))
    generic = dataclasses.replace(cs, features=cs.features.generic())
    assert generic.features.passes and generic.features != cs.features
    out = []
    for c in (cs, generic):
        for r in cl_engine.scheduler.runners:
            r.program(c.features)
        out.append(cl_engine.render_compiled(c))
    assert np.array_equal(out[0].image, out[1].image)
    for name in ALL[1:]:
        np.testing.assert_array_equal(out[0].passes[name], out[1].passes[name], err_msg=name)


def test_isolated_render_worker_carries_the_passes(cl_device_index):
    """Tiles rendered in a render worker process come back through shared memory with
    their passes (a larger buffer per pixel), the same as in process (both on the CPU)."""
    from tessera.engine import Engine
    from tessera.schedule.isolated import IsolatedScheduler
    from tessera.schedule.tiles import TilePolicy

    sc = scene(samples=4, passes=ALL)
    local = Engine("cpu", stand_in=False)
    engine = Engine(scheduler=IsolatedScheduler("cpu", policy=TilePolicy(base=16)), stand_in=False)
    try:
        here = local.render(sc)
        there = engine.render(sc)
    finally:
        engine.close()
        local.close()
    assert there.stats.tiles > 1
    assert np.array_equal(there.image, here.image)
    for name in ALL[1:]:
        np.testing.assert_array_equal(there.passes[name], here.passes[name], err_msg=name)


def test_an_empty_scene_is_all_background(cl_engine):
    sc = parse_scene(
        {
            "camera": SCENE["camera"],
            "image": {"width": 8, "height": 6, "passes": ALL, "background": [0.2, 0.3, 0.4]},
        }
    )
    p = render(cl_engine, sc).passes
    assert np.isinf(p["depth"]).all() and (p["alpha"] == 0).all()
    assert (p["object_id"] == -1).all() and (p["material_id"] == -1).all()
    assert (p["normal"] == 0).all() and (p["albedo"] == 0).all() and (p["position"] == 0).all()
    ref = render_reference_passes(sc)
    assert (ref["object_id"] == -1).all() and np.isinf(ref["depth"]).all()
