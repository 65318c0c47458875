"""Whole images from the OpenCL kernels against the float64 reference renderer.

``tessera.reference.render_reference`` is an independent NumPy implementation of
docs/scene-format.md (it shares no code with the kernels or the host compiler; it reads the scene
model, its flattening and the shapes' and lights' float64 registry records): it is the ground truth.  Images are small (160 x 120, 128 x 96
for supersampling) so the reference stays fast.

Both images are encoded as the spec's Output section says for 8-bit files (clamp to
[0, 1], then the sRGB curve unless ``image.encoding`` is "linear"; the curve is written
out here, not taken from the project) and compared per pixel:

* ``frac``: the fraction of pixels with a channel off by more than 1/255;
* ``mae``: the mean absolute difference over all channels (in units of full scale).

Where they differ is float32 against float64: silhouettes and shadow edges a ray grazes,
thin wires narrower than a pixel, and chains of refractions at grazing angles (TIR),
which amplify 1e-7 into a different path.  (With double kernels glass_tir drops from
0.18% to 0.016% of pixels: the difference is precision, not logic.)  Each scene's bounds
are ~3x what was measured (numbers in BOUNDS, measured on PoCL's CPU device) with a floor
of 0.05% (10 pixels at 160 x 120) and 2e-5: any real bug (a wrong light term, a lost
bounce, a misplaced object) moves far more pixels.  The measured numbers are printed
(``-s``) and written to artifacts/test-images/table.md; on failure the image, the
reference and an amplified diff are written to artifacts/test-images/<case>/.
"""

from __future__ import annotations

import copy
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from tessera.examples import example_text
from tessera.reference import ReferenceTracer, camera_rays, render_reference, sample_offsets
from tessera.scene.parse import parse_scene

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "artifacts" / "test-images"
STEP = 1.0 / 255.0

# A 4 x 4 red/blue checker PNG (base64) for the textured case.
CHECKER_PNG = (
    "iVBORw0KGgoAAAANSUhEUgAAAAQAAAAECAIAAAAmkwkpAAAAAXNSR0IDN8dNUwAAAARnQU1BAACxjwv8YQUAAAAgY0hSTQAAeiYAAICE"
    "AAD6AAAAgOgAAHUwAADqYAAAOpgAABdwnLpRPAAAAA5lWElmTU0AKgAAAAgAAAAAAAAA0lOTAAAACW9GRnMAAAAAAAAAAADaKrbOAAAA"
    "GElEQVQImWN4pqEhZ3MHQjLAWUCSAacMAPgDE2HzQ5IRAAAAAElFTkSuQmCC"
)


def encode(x: np.ndarray, encoding: str) -> np.ndarray:
    """The spec's 8-bit encoding as a real number in [0, 1] (before rounding): clamp, then
    the sRGB transfer curve (IEC 61966-2-1) or nothing for "linear"."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    if encoding == "linear":
        return x
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


# --------------------------------------------------------------------------- scenes


def example(name: str, w: int = 160, h: int = 120, edit=None, **image) -> dict:
    data = json.loads(example_text(name))
    data["image"].update(width=w, height=h, **image)
    if edit:
        edit(data)
    return data


def _lift_ground(data: dict) -> None:
    # many.json rests its boxes on the ground plane y = 0: their bottom faces and the
    # plane coincide, and which of two coincident surfaces a ray meets first is float
    # noise (glass boxes showed it: 1.9% of pixels).  Lowering the plane by 0.01 keeps
    # the scene and removes the ill-posed ties.
    data["objects"][0]["point"] = [0, -0.01, 0]


def _spots() -> dict:
    """Every light kind with attenuation: a hard-edged spot (penumbra 0), a soft spot with
    quadratic attenuation, a point light with linear attenuation, a directional light;
    shadows on a textured floor (bilinear and nearest) and a nested, non-uniformly
    scaled group."""
    return {
        "camera": {"eye": [0, 4, 9], "look_at": [0, 0.5, 0], "fov_y": 50},
        "image": {"width": 160, "height": 120, "max_depth": 3, "background": [0.02, 0.02, 0.05]},
        "ambient": [0.05, 0.05, 0.05],
        "lights": [
            {
                "type": "spot",
                "position": [-2, 5, 2],
                "direction": [0.4, -1, -0.4],
                "color": [0.9, 0.8, 0.6],
                "angle": 20,
                "penumbra": 0,
            },
            {
                "type": "spot",
                "position": [3, 6, 1],
                "direction": [-0.5, -1, -0.2],
                "color": [0.5, 0.7, 1.0],
                "attenuation": [1, 0, 0.01],
                "angle": 35,
                "penumbra": 15,
            },
            {
                "type": "point",
                "position": [0, 3, 4],
                "color": [0.4, 0.4, 0.4],
                "attenuation": [0.5, 0.1, 0],
            },
            {"type": "directional", "direction": [1, -2, -1], "color": [0.15, 0.15, 0.15]},
        ],
        "textures": {"checker": {"data": CHECKER_PNG}},
        "materials": {
            "floor": {
                "diffuse": [0.7, 0.7, 0.7],
                "specular": [0.3, 0.3, 0.3],
                "shininess": 30,
                "texture": {"image": "checker", "repeat": [3, 3], "blend": 0.6},
            },
            "tile": {
                "diffuse": [0.6, 0.6, 0.6],
                "texture": {"image": "checker", "filter": "bilinear"},
            },
            "white": {"diffuse": [0.8, 0.8, 0.8], "specular": [0.5, 0.5, 0.5], "shininess": 60},
        },
        "objects": [
            {"type": "plane", "material": "floor"},
            {"type": "sphere", "center": [-0.8, 0.7, 0], "radius": 0.7, "material": "white"},
            {"type": "box", "min": [0.4, 0, -0.6], "max": [1.6, 1.0, 0.6], "material": "tile"},
            {
                "type": "group",
                "transform": [
                    {"rotate": {"axis": [0, 1, 0], "angle": 40}},
                    {"translate": [-2.5, 0, -1.5]},
                ],
                "children": [
                    {"type": "cone", "radius": 0.5, "y0": 0, "y1": 1.2, "material": "white"},
                    {
                        "type": "group",
                        "transform": [{"scale": [1.5, 0.4, 0.8]}, {"translate": [1.2, 0.4, 0]}],
                        "children": [
                            {
                                "type": "cylinder",
                                "radius": 0.5,
                                "y0": -1,
                                "y1": 1,
                                "material": {"diffuse": [0.2, 0.7, 0.3]},
                            }
                        ],
                    },
                ],
            },
        ],
    }


@dataclass(frozen=True)
class Case:
    data: object  # a scene dict, or a callable returning one
    frac: float  # bound on the fraction of pixels off by > 1/255 (measured value in the comment)
    mae: float  # bound on the mean absolute difference


CASES = {
    # Every shape (capped and open cylinder and cone), point/directional/spot lights,
    # shadows, mirror and glass, a nested group with rotate and non-uniform scale.
    # Measured: 0.016% (3 pixels), mae 8.1e-6.
    "showcase": Case(lambda: example("showcase"), 0.0005, 3e-5),
    # Measured: 0.000%, 1.4e-6.
    "showcase-no-shadows": Case(lambda: example("showcase", shadows=False), 0.0005, 2e-5),
    # Measured: 0.016%, 8.1e-6.
    "showcase-clamp-bounces": Case(lambda: example("showcase", clamp_bounces=True), 0.0005, 3e-5),
    # Glass at grazing angles, ior 1.5 to 2.4, depth 10: refraction and total internal
    # reflection.  Measured: 0.18%, 2.7e-4 (float32 path divergence, see the docstring).
    "glass_tir": Case(lambda: example("glass_tir"), 0.005, 8e-4),
    # The spec's own example.  Measured: 0.000%, 3.7e-8.
    "spec": Case(lambda: example("spec"), 0.0005, 2e-5),
    # A flat box, a wire thinner than a pixel, a plane at a grazing angle.
    # Measured: 0.000%, 1.9e-6 (0.15%, 1.2e-4 in the wire's column before the kernels'
    # quadrics were solved from the ray's closest approach, cb8211f).
    "thin": Case(lambda: example("thin"), 0.0005, 2e-5),
    # ~400 objects: the BVH path.  Measured: 0.026%, 4.6e-5.
    "many": Case(lambda: example("many", edit=_lift_ground), 0.001, 1.5e-4),
    # The showcase moved 1e5 away from the origin: camera-relative precision.
    # Measured: 0.021%, 4.5e-6.
    "far": Case(lambda: example("far"), 0.0007, 2e-5),
    # Scaled by 1e-4 and 1e4.  Measured: 0.016%, 7.9e-6 / 8.1e-6.
    "tiny": Case(lambda: example("tiny"), 0.0005, 3e-5),
    "huge": Case(lambda: example("huge"), 0.0005, 3e-5),
    # The POV-Ray peer scene.  Measured: 0.005%, 1.4e-6.
    "bench": Case(lambda: example("bench"), 0.0005, 2e-5),
    # Spot lights (hard and soft edge), attenuation, textures, nested non-uniform scale.
    "spots": Case(_spots, 0.0005, 2e-5),
    # Supersampling: 4 and 9 samples per pixel on the spec's grid ((i + 0.5) / n) at
    # 128 x 96 (one pixel = 0.008%).  Measured: 0.024% (3 pixels), 3.5e-6 and 0.049%
    # (6 pixels), 7.1e-6.  (Before cb8211f the kernel traced samples^2 per pixel: 9.9%.)
    "showcase-4spp": Case(lambda: example("showcase", 128, 96, samples=4), 0.0015, 3e-5),
    "showcase-9spp": Case(lambda: example("showcase", 128, 96, samples=9), 0.0015, 3e-5),
}


# --------------------------------------------------------------------------- comparison


@dataclass
class Result:
    name: str
    frac: float
    mae: float
    max: float
    frac_bound: float
    mae_bound: float

    def row(self) -> str:
        ok = self.frac <= self.frac_bound and self.mae <= self.mae_bound
        return (
            f"| {self.name} | {self.frac:.4%} | {self.frac_bound:.2%} | {self.mae:.2e} | "
            f"{self.mae_bound:.0e} | {self.max * 255:.1f}/255 | {'ok' if ok else 'FAIL'} |"
        )


_table: dict[str, str] = {}


def _write_png(path: Path, rgb01: np.ndarray) -> None:
    import OpenImageIO as oiio

    a = np.ascontiguousarray((np.clip(rgb01, 0, 1) * 255 + 0.5).astype(np.uint8))
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    out.open(str(path), oiio.ImageSpec(a.shape[1], a.shape[0], 3, "uint8"))
    out.write_image(a)
    out.close()


def save_failure(name: str, img_enc: np.ndarray, ref_enc: np.ndarray) -> Path:
    """image.png, reference.png (8-bit, encoded) and diff.png (|difference| x 16; pixels
    beyond 1/255 in any channel marked red in diff_mask.png)."""
    folder = ARTIFACTS / name
    folder.mkdir(parents=True, exist_ok=True)
    diff = np.abs(img_enc - ref_enc)
    _write_png(folder / "image.png", img_enc)
    _write_png(folder / "reference.png", ref_enc)
    _write_png(folder / "diff.png", diff * 16)
    mask = np.zeros_like(diff)
    mask[..., 0] = diff.max(axis=2) > STEP
    _write_png(folder / "diff_mask.png", np.maximum(mask, 0.25 * ref_enc))
    return folder


def compare(
    name: str,
    image: np.ndarray,
    reference: np.ndarray,
    encoding: str,
    frac_bound: float,
    mae_bound: float,
) -> Result:
    assert image.shape == reference.shape, (image.shape, reference.shape)
    bad = ~np.isfinite(image).all(axis=2)
    a, b = encode(np.where(np.isfinite(image), image, 0.0), encoding), encode(reference, encoding)
    diff = np.abs(a - b)
    diff[bad] = 1.0  # NaN/inf pixels count as wrong
    res = Result(
        name,
        float((diff.max(axis=2) > STEP).mean()),
        float(diff.mean()),
        float(diff.max()),
        frac_bound,
        mae_bound,
    )
    print(
        f"{name}: {res.frac:.4%} of pixels > 1/255 (bound {frac_bound:.2%}), mean abs {res.mae:.2e} "
        f"(bound {mae_bound:.0e}), max {res.max * 255:.1f}/255"
    )
    _table[name] = res.row()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "table.md").write_text(
        "| case | > 1/255 | bound | mean abs | bound | max | |\n|---|---|---|---|---|---|---|\n"
        + "\n".join(_table[k] for k in sorted(_table))
        + "\n"
    )
    shutil.rmtree(ARTIFACTS / name, ignore_errors=True)  # a stale failure of an earlier run
    if res.frac > frac_bound or res.mae > mae_bound or bad.any():
        folder = save_failure(name, a, b)
        pytest.fail(
            f"{name}: {res.frac:.4%} of pixels differ by more than 1/255 (bound {frac_bound:.2%}), mean "
            f"abs {res.mae:.2e} (bound {mae_bound:.0e}), {int(bad.sum())} NaN/inf pixels; images in {folder}",
            pytrace=False,
        )
    return res


def kernel_image(engine, runner, scene, **render) -> tuple[np.ndarray, object]:
    """Render with the scene's own specialised variant (built first, so the engine does not
    stand the generic variant in for it)."""
    cs = engine.compile(scene)
    runner.program(cs.features)
    res = engine.render_compiled(cs, **render)
    assert res.stats.compile_cache != "generic"
    return res.image, res


@pytest.mark.parametrize("name", CASES)
def test_image_matches_reference(cl_engine, cl_device, name):
    case = CASES[name]
    data = case.data() if callable(case.data) else copy.deepcopy(case.data)
    scene = parse_scene(data)
    image, res = kernel_image(cl_engine, cl_device, scene)
    assert res.stats.samples == scene.image.samples
    reference = render_reference(scene)
    compare(name, image, reference, scene.image.encoding, case.frac, case.mae)


# --------------------------------------------------------------------------- adaptive


def neighbour_mask(base: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels with a 4-neighbour differing by more than ``threshold`` in some channel
    (both pixels of such a pair): where the spec lets an implementation refine."""
    m = np.zeros(base.shape[:2], dtype=bool)
    dx = (np.abs(base[:, 1:] - base[:, :-1]) > threshold).any(axis=2)
    dy = (np.abs(base[1:] - base[:-1]) > threshold).any(axis=2)
    m[:, 1:] |= dx
    m[:, :-1] |= dx
    m[1:] |= dy
    m[:-1] |= dy
    return m


def reference_pixels(scene, ids: np.ndarray, samples: int) -> np.ndarray:
    """The reference renderer's radiance of the pixels ``ids`` (y * width + x) with
    ``samples`` per pixel (its own camera rays, sample grid and tracer)."""
    w, h = scene.image.width, scene.image.height
    sx, sy = sample_offsets(samples)
    tracer = ReferenceTracer(scene)
    x = (ids % w)[:, None] + sx[None, :]
    y = (ids // w)[:, None] + sy[None, :]
    o, d = camera_rays(scene, w, h, x, y)
    return tracer.trace(o, d, 0).reshape(len(ids), samples, 3).mean(axis=1)


@pytest.mark.parametrize("base_samples, max_samples", [(1, 9), (1, 16), (4, 16)])
def test_adaptive_matches_reference(cl_engine, cl_device, base_samples, max_samples):
    """Adaptive supersampling: refined pixels must equal the reference at max_samples,
    the others the reference at the base samples.  Which pixels may be refined is the
    spec's rule (a neighbour differs by more than the threshold), computed here from the
    reference's own base image; borderline pixels, where float32 and float64 fall on
    different sides of the threshold, are few and count against the usual bound.
    Measured: 24% of the pixels refined, exactly the rule's count; 0.049% / 0.024% /
    0.024% of pixels > 1/255 for (1, 9) / (1, 16) / (4, 16), mean abs 7.2e-6 / 4.1e-6 /
    3.8e-6.  Bounds 0.15% and 3e-5."""
    threshold = 0.05
    name = f"adaptive-{base_samples}-{max_samples}"
    scene = parse_scene(
        example(
            "showcase",
            128,
            96,
            samples=base_samples,
            adaptive={"threshold": threshold, "max_samples": max_samples},
        )
    )
    image, res = kernel_image(cl_engine, cl_device, scene)
    base_ref = render_reference(scene)  # image.samples = base
    mask = neighbour_mask(base_ref, threshold)
    assert 0.02 < mask.mean() < 0.5, "the scene should have some, not all, pixels to refine"
    # The engine refines (about) the pixels the rule names.
    refined = res.stats.refined_pixels
    assert abs(refined - mask.sum()) <= 0.02 * mask.sum() + 5, (refined, int(mask.sum()))
    expected = base_ref.copy().reshape(-1, 3)
    ids = np.flatnonzero(mask)
    expected[ids] = reference_pixels(scene, ids, max_samples)
    compare(name, image, expected.reshape(base_ref.shape), scene.image.encoding, 0.0015, 3e-5)
