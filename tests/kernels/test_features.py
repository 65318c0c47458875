"""Kernel variants: every KernelFeatures corner builds, renders, and gives the right image.

Oracles (none is the output under test):

* **each flag off, one at a time**: for flag F, a scene that does not need F (the base
  scene with F's feature taken out: its spheres, its spot light, its shadows, ...) is
  rendered by the all-features kernel and by the all-features kernel with F off; the
  two must agree.  So the variant builds, renders, and skipping F's code changes
  nothing where F is not needed.  Every field of KernelFeatures must be covered here
  (``test_every_flag_is_covered``), so a new flag cannot go untested.
* **all off**: an empty scene through the kernel with every flag off is the background.
* **specialised vs all-features** (``RenderOptions(specialize=False)``) on the shipped
  examples, and **BVH on vs off**, must give the same image.
* **float vs double** kernels agree within float32 error (where the device has fp64).

"The same image" is asserted as max |difference| <= SAME_TOL = 1e-6 (linear radiance),
not bit-identity: each variant is a different program, and the OpenCL compiler may
contract a*b+c into an FMA (the -cl-fp-contract default) in one variant and not in
another, which moves results by an ulp (~6e-8 at radiance 1).  1e-6 is ~16 ulps and
4000x below an 8-bit step, so any real divergence (a missed object, a wrong light, a
lost bounce) fails.  The measured differences are printed (-s): on PoCL's CPU device
they are bit-identical (0.0) for the flag corners.

Images are 48 x 36 (a few ms each): the cost is the ~20 kernel builds.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from tessera import materials
from tessera.lights import LIGHTS
from tessera.scene import bvh
from tessera.scene.compile import KernelFeatures, RenderOptions
from tessera.scene.parse import parse_scene
from tessera.shapes import SHAPES

SAME_TOL = 1e-6
W, H = 48, 36

# A 4 x 4 red/blue checker PNG (base64), for the texture path.
CHECKER_PNG = (
    "iVBORw0KGgoAAAANSUhEUgAAAAQAAAAECAIAAAAmkwkpAAAAAXNSR0IDN8dNUwAAAARnQU1BAACxjwv8YQUAAAAgY0hSTQAAeiYAAICE"
    "AAD6AAAAgOgAAHUwAADqYAAAOpgAABdwnLpRPAAAAA5lWElmTU0AKgAAAAgAAAAAAAAA0lOTAAAACW9GRnMAAAAAAAAAAADaKrbOAAAA"
    "GElEQVQImWN4pqEhZ3MHQjLAWUCSAacMAPgDE2HzQ5IRAAAAAElFTkSuQmCC"
)

# Every shape, every light kind, shadows, reflection, refraction, a texture, transforms
# (a rotated box and a non-uniformly scaled sphere: not baked into world space),
# specular highlights.
BASE = {
    "camera": {"eye": [0, 2.5, 9], "look_at": [0, 0.8, 0], "fov_y": 45},
    "image": {"width": W, "height": H, "max_depth": 4, "background": [0.05, 0.06, 0.1]},
    "ambient": [0.1, 0.1, 0.1],
    "lights": [
        {
            "type": "point",
            "position": [4, 6, 5],
            "color": [0.7, 0.7, 0.7],
            "attenuation": [1, 0.01, 0.002],
        },
        {"type": "directional", "direction": [-0.5, -1, -0.3], "color": [0.25, 0.25, 0.3]},
        {
            "type": "spot",
            "position": [-3, 6, 3],
            "direction": [1.2, -6, -3],
            "color": [0.8, 0.7, 0.5],
            "angle": 30,
            "penumbra": 8,
        },
    ],
    "textures": {"checker": {"data": CHECKER_PNG}},
    "materials": {
        "floor": {
            "diffuse": [0.6, 0.6, 0.6],
            "specular": [0.2, 0.2, 0.2],
            "shininess": 20,
            "reflective": [0.2, 0.2, 0.2],
            "texture": {"image": "checker", "repeat": [4, 4], "blend": 0.5},
        },
        "glass": {
            "diffuse": [0.02, 0.02, 0.02],
            "specular": [0.8, 0.8, 0.8],
            "shininess": 200,
            "transparent": [0.85, 0.85, 0.85],
            "ior": 1.5,
        },
        "mirror": {
            "diffuse": [0.05, 0.05, 0.05],
            "specular": [0.5, 0.5, 0.5],
            "reflective": [0.8, 0.8, 0.8],
        },
        "red": {"diffuse": [0.8, 0.1, 0.1], "specular": [0.5, 0.5, 0.5], "shininess": 40},
        "blue": {"diffuse": [0.1, 0.2, 0.8]},
        "green": {"diffuse": [0.1, 0.7, 0.2], "specular": [0.3, 0.3, 0.3]},
        "yellow": {"diffuse": [0.9, 0.8, 0.1]},
    },
    "objects": [
        {"type": "plane", "material": "floor"},
        {"type": "sphere", "center": [1.2, 0.8, 1], "radius": 0.8, "material": "glass"},
        {"type": "sphere", "center": [-1.3, 1, -1], "radius": 1, "material": "mirror"},
        {
            "type": "sphere",
            "material": "red",
            "transform": [{"scale": [0.6, 0.3, 0.4]}, {"translate": [-0.2, 0.4, 2]}],
        },
        {
            "type": "box",
            "min": [-0.5, 0, -0.5],
            "max": [0.5, 1, 0.5],
            "material": "blue",
            "transform": [
                {"rotate": {"axis": [0, 1, 0], "angle": 30}},
                {"translate": [2.6, 0, -1.5]},
            ],
        },
        {
            "type": "cylinder",
            "radius": 0.5,
            "y0": 0,
            "y1": 1.4,
            "material": "green",
            "transform": [{"translate": [-2.8, 0, 0.8]}],
        },
        {
            "type": "cone",
            "radius": 0.6,
            "y0": 0,
            "y1": 1.5,
            "material": "yellow",
            "capped": False,
            "transform": [{"translate": [0.2, 0, -2.5]}],
        },
        # An octahedron: smooth normals, its own (u, v) under the checker, closed.
        {
            "type": "mesh",
            "material": "floor",
            "smooth": True,
            "closed": True,
            "vertices": [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
            "faces": [
                [0, 2, 4],
                [2, 1, 4],
                [1, 3, 4],
                [3, 0, 4],
                [2, 0, 5],
                [1, 2, 5],
                [3, 1, 5],
                [0, 3, 5],
            ],
            "normals": [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
            "uvs": [[0, 0.5], [0.5, 0.5], [0.25, 1], [0.25, 0], [0.75, 0.5], [1, 0.5]],
            "transform": [{"scale": 0.45}, {"translate": [-0.6, 2.2, 0.8]}],
        },
    ],
}


def _without_objects(kinds: set[str]):
    def edit(s: dict) -> None:
        s["objects"] = [o for o in s["objects"] if o["type"] not in kinds]

    return edit


def _without_lights(kind: str):
    def edit(s: dict) -> None:
        s["lights"] = [lt for lt in s["lights"] if lt["type"] != kind]

    return edit


def _zero_materials(key: str):
    def edit(s: dict) -> None:
        for m in s["materials"].values():
            m.pop(key, None)

    return edit


def _no_shadows(s: dict) -> None:
    s["image"]["shadows"] = False


def _no_secondary(s: dict) -> None:
    _zero_materials("reflective")(s)
    _zero_materials("transparent")(s)


def _no_texture(s: dict) -> None:
    _zero_materials("texture")(s)


def _no_transforms(s: dict) -> None:
    # Cylinders and cones always go through the object-space path, as do boxes under a
    # rotation and spheres under a non-uniform scale; what is left is baked (translated
    # spheres, the plane).
    s["objects"] = [
        o for o in s["objects"] if o["type"] in ("plane", "sphere") and "transform" not in o
    ]


def _nothing(s: dict) -> None:
    pass


# flag -> (edit making a scene that does not need the flag, the flag's "off" value)
# (A shape's flag: the scene without it; BASE should hold every shape for this to bite.)
FLAG_OFF = {
    **{s.flag: (_without_objects({s.name}), False) for s in SHAPES},
    **{k.flag: (_without_lights(k.name), False) for k in LIGHTS},
    "shadows": (_no_shadows, False),
    "reflection": (_zero_materials("reflective"), False),
    "refraction": (_zero_materials("transparent"), False),
    "max_depth": (_no_secondary, 0),  # no reflective/transparent material: depth 0 suffices
    "supersample": (_nothing, False),  # the base scene has samples = 1
    "use_bvh": (_nothing, False),  # brute force over the same objects
    "textures": (_no_texture, False),
    "transforms": (_no_transforms, False),
    "specular": (_zero_materials("specular"), False),
    "thin_lens": (_nothing, False),  # the base camera is a pinhole (aperture 0)
    "course_transmission": (_nothing, False),  # the base scene keeps the spec's rule
}
# Flags that change the result rather than skip code: tested on their own below.
# bvh_width and ray_lanes pick how the BVH is walked, not what is drawn: every width and
# mode gives the same hits and images (test_traversal.py); passes: tests/kernels/test_passes.py
SEMANTIC = {"clamp_bounces", "double", "bvh_width", "ray_lanes", "passes"}


def scene_of(edit=_nothing, **image):
    s = copy.deepcopy(BASE)
    edit(s)
    s["image"].update(image)
    return parse_scene(s)


def all_on() -> KernelFeatures:
    return KernelFeatures.everything()


def build(engine, features: KernelFeatures) -> None:
    """Build ``features`` on every device now: the engine renders a variant that is not
    built yet with the generic one as a stand-in, which would make these tests compare
    the generic variant with itself."""
    for r in engine.scheduler.runners:
        r.program(features)


def render(engine, cs, features: KernelFeatures | None = None, finite: bool = True) -> np.ndarray:
    if features is not None:
        cs = dataclasses.replace(cs, features=features)
    build(engine, cs.features)
    res = engine.render_compiled(cs)
    assert res.stats.compile_cache != "generic" and res.stats.features == cs.features.compiled(), (
        "the engine rendered another variant than the one under test"
    )
    img = res.image
    assert img.shape == (cs.height, cs.width, 3)
    if finite:
        bad = ~np.isfinite(img).all(axis=2)
        assert not bad.any(), (
            f"{bad.sum()} pixels are NaN or inf, the first at (y, x) = {np.argwhere(bad)[0].tolist()}"
        )
    return img


def assert_same(a: np.ndarray, b: np.ndarray, what: str) -> float:
    diff = float(np.abs(a.astype(np.float64) - b).max())
    print(f"{what}: max |diff| {diff:.3g}{' (bit-identical)' if diff == 0 else ''}")
    assert diff <= SAME_TOL, f"{what}: max |diff| {diff:.3g} > {SAME_TOL:g}"
    return diff


def test_every_flag_is_covered():
    names = {f.name for f in dataclasses.fields(KernelFeatures)}
    assert names == set(FLAG_OFF) | SEMANTIC | {m.flag for m in materials.MATERIALS}, (
        "a KernelFeatures flag has no corner test here"
    )
    kinds = {o["type"] for o in BASE["objects"]}
    assert kinds >= {s.name for s in SHAPES}, (
        "a registered shape is missing from BASE (its has_ flag is untested)"
    )
    assert {lt["type"] for lt in BASE["lights"]} >= {k.name for k in LIGHTS}, (
        "a light kind is missing from BASE"
    )
    assert set(map(_model_of, BASE["materials"].values())) >= set(materials.NAMES), (
        "a material model is missing from BASE (its has_ flag is untested)"
    )


def _model_of(material: dict) -> str:
    return material.get("type", materials.DEFAULT.name)


def _object_model(s: dict, o: dict) -> str:
    m = o.get("material")
    if m is None:
        return materials.DEFAULT.name
    return _model_of(s["materials"][m] if isinstance(m, str) else m)


@pytest.mark.parametrize("model", materials.NAMES)
def test_material_flag_off(cl_engine, model):
    """A material model's flag off: the scene without its objects renders the same with the
    flag on or off, and its specialised variant has it off. (With one model registered
    nothing is left but the background, which the variant must still give exactly.)"""
    flag = materials.BY_NAME[model].flag

    def edit(s: dict) -> None:
        s["objects"] = [o for o in s["objects"] if _object_model(s, o) != model]

    scene = scene_of(edit)
    cs = cl_engine.compile(scene, options=BVH)
    assert getattr(cs.features, flag) is False
    base = render(cl_engine, cs, all_on())
    variant = render(cl_engine, cs, dataclasses.replace(all_on(), **{flag: False}))
    assert_same(variant, base, f"{flag}=False vs all on")
    if scene.objects:
        assert np.ptp(base) > 0.05, "the image is (nearly) flat: the comparison proves little"
    else:
        bg = np.float32(scene.image.background)
        np.testing.assert_array_equal(base, np.broadcast_to(bg, base.shape))


# BVH nodes are built for every scene of this module (use_bvh=True), so the
# all-features kernel (which walks the BVH) sees the bounded objects; BVH off is its own
# corner.
BVH = RenderOptions(use_bvh=True)


@pytest.mark.parametrize("flag", sorted(FLAG_OFF))
def test_flag_off_one_at_a_time(cl_engine, flag):
    edit, off = FLAG_OFF[flag]
    scene = scene_of(edit)
    cs = cl_engine.compile(scene, options=BVH)
    base = render(cl_engine, cs, all_on())
    variant = render(cl_engine, cs, dataclasses.replace(all_on(), **{flag: off}))
    assert_same(variant, base, f"{flag}={off} vs all on")
    # The scene really does not need the flag: its own specialised variant has it off
    # too (supersampling and the BVH aside, which the scene could use).
    if flag not in ("supersample", "use_bvh"):
        assert getattr(cs.features, flag) == off, (
            f"the specialised variant of this scene has {flag} on"
        )
    assert np.ptp(base) > 0.05, "the image is (nearly) flat: the comparison proves little"


def test_all_on_equals_specialised(cl_engine):
    scene = scene_of()
    cs = cl_engine.compile(scene, options=BVH)
    spec = cs.features
    used = [f for f in FLAG_OFF if isinstance(getattr(spec, f), bool) and getattr(spec, f)]
    # The base scene needs every capability flag but supersampling, the thin lens and the
    # course's transmission rule (its camera is a pinhole, its image the spec's rule).
    assert set(used) == set(FLAG_OFF) - {
        "max_depth",
        "supersample",
        "thin_lens",
        "course_transmission",
    }, used
    assert_same(render(cl_engine, cs), render(cl_engine, cs, all_on()), "all on vs specialised")


def test_all_off(cl_engine):
    """Every flag off (max_depth 0): an empty scene renders as its background."""
    scene = parse_scene(
        {
            "camera": BASE["camera"],
            "image": {"width": W, "height": H, "background": [0.25, 0.5, 0.75]},
        }
    )
    cs = cl_engine.compile(scene)
    walk = {"max_depth": 0, "bvh_width": bvh.DEFAULT_WIDTH, "ray_lanes": -1}  # not on/off
    off = KernelFeatures(
        **{f.name: walk.get(f.name, False) for f in dataclasses.fields(KernelFeatures)}
    )
    assert cs.features == off, "an empty scene should compile to the all-off variant"
    img = render(cl_engine, cs, off)
    np.testing.assert_array_equal(img, np.broadcast_to(np.float32([0.25, 0.5, 0.75]), img.shape))


def test_features_are_reported(cl_engine):
    """RenderStats names what a render compiled in and what it skipped."""
    scene = parse_scene(
        {
            "camera": BASE["camera"],
            "image": {"width": 16, "height": 12},
            "lights": [{"type": "point", "position": [0, 5, 5], "color": [1, 1, 1]}],
            "objects": [{"type": "sphere", "center": [0, 1, 0]}],
        }
    )
    cs = cl_engine.compile(scene)
    build(cl_engine, cs.features)
    stats = cl_engine.render_compiled(cs).stats
    assert {"has_sphere", "has_point", "shadows"} <= set(stats.features)
    skipped = set(stats.skipped)
    assert {
        "has_box",
        "has_cylinder",
        "has_cone",
        "has_plane",
        "has_spot",
        "has_directional",
        "reflection",
        "refraction",
        "textures",
        "transforms",
        "supersample",
    } <= skipped
    assert not skipped & set(stats.features)


# --------------------------------------------------------------------------- specialised vs all


def small(name: str, w: int = 64, h: int = 36, **image):
    from tessera.examples import load_example

    scene = load_example(name)
    return scene.model_copy(
        update={"image": scene.image.model_copy(update={"width": w, "height": h, **image})}
    )


@pytest.mark.parametrize("name", ["spec", "showcase", "glass_tir", "thin", "showcase-no-shadows"])
def test_specialised_equals_all_features(cl_engine, name):
    """RenderOptions(specialize=False) compiles the all-features kernel for the same
    arrays; the image must not change.  (The spec example has 2 bounded objects: no BVH
    is built for it; the all-features kernel walks the BVH where there is one.  Shadows
    off is the scene's, not the kernel's.)"""
    if name == "showcase-no-shadows":
        scene = small("showcase", shadows=False)
    else:
        scene = small(name)
    spec = cl_engine.compile(scene)
    allf = cl_engine.compile(scene, options=RenderOptions(specialize=False))
    assert allf.features == KernelFeatures.everything() != spec.features
    assert_same(
        render(cl_engine, allf), render(cl_engine, spec), f"{name}: all-features vs specialised"
    )


@pytest.mark.parametrize("name", ["many", "showcase"])
def test_bvh_on_equals_off(cl_engine, cl_device, name):
    scene = small(name, 96, 54)
    on = cl_engine.compile(scene, options=RenderOptions(use_bvh=True))
    off = cl_engine.compile(scene, options=RenderOptions(use_bvh=False))
    assert on.features.use_bvh and on.stats["bvh_nodes"] > 1
    assert not off.features.use_bvh
    assert_same(render(cl_engine, on), render(cl_engine, off), f"{name}: BVH vs brute force")
    # The nearest hit of every camera ray is the same object at the same t.
    rng = np.random.default_rng(1)
    eye = np.asarray(scene.camera.eye, dtype=np.float64)
    target = np.asarray(scene.camera.look_at, dtype=np.float64) + rng.uniform(-6, 6, (2000, 3))
    d = target - eye
    t_on, n_on = cl_device.probe_rays(on, np.broadcast_to(eye, d.shape), d)
    t_off, n_off = cl_device.probe_rays(off, np.broadcast_to(eye, d.shape), d)
    np.testing.assert_array_equal(t_on, t_off)
    np.testing.assert_array_equal(n_on, n_off)


# --------------------------------------------------------------------------- semantic flags


def test_clamp_bounces_variant(cl_engine):
    """clamp_bounces changes the result (bright reflections are clipped before weighting);
    the specialised clamp variant equals the all-features one with clamping on."""
    scene = scene_of(clamp_bounces=True)
    bright = scene.model_copy(
        update={"lights": [lt.model_copy(update={"color": (3.0, 3.0, 3.0)}) for lt in scene.lights]}
    )
    cs = cl_engine.compile(bright, options=BVH)
    assert cs.features.clamp_bounces
    clamped = render(cl_engine, cs, KernelFeatures.everything(clamp_bounces=True))
    assert_same(render(cl_engine, cs), clamped, "clamp: specialised vs all features")
    unclamped = render(cl_engine, cs, all_on())
    assert np.abs(unclamped - clamped).max() > 0.05, "clamp_bounces made no difference"


def test_float_equals_double(cl_engine, cl_device):
    """float32 and float64 kernels agree within float32 error: positions good to ~1e-6 of
    the scene's size move shading by ~1e-5 (radiance ~1), silhouettes and shadow edges
    can flip a pixel.  Bounds: <= 0.5% of pixels differ by more than 1e-3 and the mean
    |difference| <= 1e-5 (measured: see the printed numbers)."""
    if not cl_device.info.fp64:
        pytest.skip(f"{cl_device.info.name} has no cl_khr_fp64: no double kernels to compare")
    scene = small("showcase", 128, 72)
    f = render(cl_engine, cl_engine.compile(scene)).astype(np.float64)
    cs = cl_engine.compile(scene, options=RenderOptions(double=True))
    assert cs.features.double
    d = render(cl_engine, cs, finite=False)
    bad = ~np.isfinite(d).all(axis=2)
    assert not bad.any(), (
        f"double kernel: {bad.sum()} of {bad.size} pixels NaN or inf (float: "
        f"{int((~np.isfinite(f)).any(axis=2).sum())}), e.g. (y, x) = {np.argwhere(bad)[:3].tolist()}"
    )
    diff = np.abs(f - d).max(axis=2)
    frac, mean = float((diff > 1e-3).mean()), float(np.abs(f - d).mean())
    print(
        f"float vs double: {frac:.3%} of pixels > 1e-3, mean |diff| {mean:.2e}, max {diff.max():.2e}"
    )
    assert frac <= 0.005 and mean <= 1e-5
