"""Every setting the bench sweeps renders what the float64 reference renders with the same
sample pattern: samples 1/4/9/16, adaptive refinement, max depth, the ray-weight cutoff
"auto" vs 0, float vs double kernels, tile sizes, the all-features kernel, BVH on and off.

The bench (``tessera bench``) reports these as its *exact* errors; this test bounds them:
at most ``BOUND`` of the pixels off by more than 1/255 (8-bit sRGB) per scene and setting,
1 % for ``glass_tir``: its stripes lie on the floor and the glass slab on the stripes with
coplanar faces (exact ties between two surfaces, seen through glass: either answer is
right, and which one a renderer picks is rounding).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from stress_helpers import frac_off, sized, srgb8, worst_pixels
from tessera.examples import load_example
from tessera.reference import render_reference

W, H = 64, 36
BOUND = 0.005
BOUNDS = {"glass_tir": 0.01}  # coplanar contact faces: see the module doc
SCENES = ("spec", "bench", "showcase", "thin", "glass_tir")

VARIANTS: dict[str, tuple[dict, dict]] = {  # name: (RenderOptions fields, render kwargs)
    "base": ({}, {}),
    "samples=4": ({"samples": 4}, {}),
    "samples=9": ({"samples": 9}, {}),
    "samples=16": ({"samples": 16}, {}),
    "max_depth=1": ({"max_depth": 1}, {}),
    "cutoff=0": ({"weight_cutoff": 0.0}, {}),
    "double": ({"double": True}, {}),
    "all-features": ({"specialize": False}, {}),
    "bvh=on": ({"use_bvh": True}, {}),
    "bvh=off": ({"use_bvh": False}, {}),
    "tile=16": ({}, {"tile_size": 16}),
    "tile=256": ({}, {"tile_size": 256}),
}


# Pairs that fail today, run and reported (strict: one that passes must leave this list).
KNOWN_FAILURES = {
    ("glass_tir", "samples=16"): "24 of 2304 pixels (1.04%) off by > 1/255 against the bound "
    "of 1%: mostly the contact rows 22-25 as at 1-9 spp (5-14 pixels), a few elsewhere (rows "
    "12-15, 28-30); hidden until now by a skip that said the reference was too slow",
}


@functools.cache
def _reference(
    name: str, samples: int, max_depth: int | None, size: tuple[int, int] = (W, H)
) -> np.ndarray:
    extra = {} if max_depth is None else {"max_depth": max_depth}
    return render_reference(sized(load_example(name), *size, samples=samples, **extra))


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("name", SCENES)
def test_setting_matches_the_reference(
    cl_engine, request: pytest.FixtureRequest, name: str, variant: str
) -> None:
    opts, kwargs = VARIANTS[variant]
    # every pair runs (glass_tir's reference at 16 spp is the slowest, ~5 s here; a smaller
    # image would not do: its tie pixels lie on lines, a larger fraction of fewer pixels)
    w, h = W, H
    if (name, variant) in KNOWN_FAILURES:
        request.applymarker(pytest.mark.xfail(reason=KNOWN_FAILURES[name, variant], strict=True))
    scene = sized(load_example(name), w, h)
    r = cl_engine.render(scene, options=opts, **kwargs)
    img = r.image
    assert np.isfinite(img).all(), f"{name} {variant}: non-finite pixels"
    samples = opts.get("samples", scene.image.samples)
    ref = _reference(name, samples, opts.get("max_depth"), (w, h))
    f = frac_off(img, ref)
    per_px = r.stats.rays / (w * h)
    bound = BOUNDS.get(name, BOUND)
    assert f <= bound, (
        f"{name} at {w}x{h}, {variant}: {f:.2%} of pixels off by > 1/255 from the "
        f"reference at {samples} spp (bound {bound:.1%}); {per_px:.1f} rays/pixel; "
        f"worst: {worst_pixels(img, ref)}"
    )


def _refined_pixels(base: np.ndarray, threshold: float) -> np.ndarray:
    """ "A pixel whose value differs from one of its 4 neighbours by more than threshold in
    any channel" (docs/scene-format-notes.md), pixel by pixel."""
    h, w, _ = base.shape
    mask = np.zeros((h, w), dtype=bool)
    for y in range(h):
        for x in range(w):
            for ny, nx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
                if 0 <= ny < h and 0 <= nx < w:
                    if any(
                        abs(float(base[y, x, c]) - float(base[ny, nx, c])) > threshold
                        for c in range(3)
                    ):
                        mask[y, x] = True
    return mask


def test_adaptive_refines_to_the_max_samples_reference(cl_engine) -> None:
    """Every pixel with a neighbour differing by more than the threshold is refined to
    max_samples; those
    pixels must match the reference at max_samples, the others the base reference. The mask
    is the rule of docs/scene-format-notes.md written out here, on the float64 reference's
    base image (not the engine's own refine_mask on its own image)."""
    # (at threshold 0 every pixel of the float64 base differs from a neighbour somewhere)
    threshold = 0.05
    scene = sized(
        load_example("showcase"), W, H, adaptive={"threshold": threshold, "max_samples": 4}
    )
    r = cl_engine.render(scene)
    base = _reference("showcase", 1, None)
    mask = _refined_pixels(base, threshold)
    assert 0 < mask.mean() < 1  # the test compares both kinds of pixel
    want = np.where(mask[..., None], _reference("showcase", 4, None), base)
    f = frac_off(r.image, want)
    assert f <= BOUND, (
        f"adaptive t={threshold}: {f:.2%} of pixels off (bound {BOUND:.1%}): {worst_pixels(r.image, want)}"
    )


@pytest.mark.parametrize("name", ["thin", "far", "tiny", "huge", "showcase", "many"])
def test_bvh_walk_equals_brute_force(cl_engine, name: str) -> None:
    """The BVH changes the cost, never the image: its float32 boxes are rounded outward
    (``nextafter``) so they contain the float64 bounds even for the 5e-4-thin sheets of
    ``thin`` and the 1e-4-scaled ``tiny``."""
    scene = sized(load_example(name), W, H)
    a = cl_engine.render(scene, options={"use_bvh": True}).image
    b = cl_engine.render(scene, options={"use_bvh": False}).image
    diff = np.abs(a - b).max()
    assert diff <= 1e-6, f"{name}: BVH vs brute force differ by {diff:g}: {worst_pixels(a, b)}"


@pytest.mark.parametrize("name", ["glass_tir", "showcase", "bench", "thin"])
def test_auto_weight_cutoff_is_invisible_in_8_bits(cl_engine, name: str) -> None:
    """The "auto" cutoff drops only subtrees that cannot move the 8-bit result by more than
    half a step: against no cutoff, no pixel moves by more than one 8-bit code."""
    scene = sized(load_example(name), W, H)
    a = cl_engine.render(scene).image
    b = cl_engine.render(scene, options={"weight_cutoff": 0.0}).image
    d = (
        np.abs(np.round(srgb8(a) * 255) - np.round(srgb8(b) * 255)).max()
        if scene.image.encoding == "srgb"
        else np.abs(np.round(np.clip(a, 0, 1) * 255) - np.round(np.clip(b, 0, 1) * 255)).max()
    )
    assert d <= 1, f"{name}: auto cutoff moved a pixel by {d:g} 8-bit codes: {worst_pixels(a, b)}"
