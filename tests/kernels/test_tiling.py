"""Tiles: the image is bit-identical whatever the tile size, on one device.

A pixel is a pure function of (scene, pixel, sample): the tile it falls in, the tile's
position in the launch and the padding of partial tiles at the right and bottom edges
must not change a single bit.  Images are 150 x 101 (a multiple of none of the tile
sizes, so every size leaves partial tiles on both edges); the sizes include 16, an odd
37, 64, 128 and the whole image in one tile.  Every render uses the same, already built
variant (the engine would otherwise render a first one with the generic stand-in).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from tessera.examples import example_text
from tessera.scene.parse import parse_scene

W, H = 150, 101
TILES = [16, 37, 64, 128, max(W, H)]


def scene_at(name: str, **image):
    data = json.loads(example_text(name))
    data["image"].update(width=W, height=H, **image)
    return parse_scene(data)


CASES = {
    # Every shape and light kind, reflection and refraction, one sample per pixel.
    "showcase": lambda: scene_at("showcase"),
    # Supersampling: 4 samples per pixel in every tile.
    "showcase-4spp": lambda: scene_at("showcase", samples=4),
    # Adaptive refinement: its pixel list is chosen from the whole assembled base image.
    "spec-adaptive": lambda: scene_at("spec", adaptive={"threshold": 0.05, "max_samples": 9}),
    # The BVH scene.
    "many": lambda: scene_at("many"),
}


@pytest.mark.parametrize("name", CASES)
def test_bit_identical_across_tile_sizes(cl_engine, cl_device, name):
    cs = cl_engine.compile(CASES[name]())
    cl_device.program(cs.features)  # built now: every render below runs this variant
    images = {}
    for tile in TILES:
        res = cl_engine.render_compiled(cs, tile_size=tile)
        assert res.stats.compile_cache != "generic"
        assert res.stats.tile_size == tile
        assert res.stats.tiles == math.ceil(W / tile) * math.ceil(H / tile)
        images[tile] = res.image
    ref = images[TILES[-1]]
    assert ref.shape == (H, W, 3) and np.isfinite(ref).all() and np.ptp(ref) > 0.1
    for tile, img in images.items():
        diff = img != ref
        where = np.argwhere(diff.any(axis=2))
        assert not diff.any(), (
            f"tile {tile}: {len(where)} pixels differ from the one-tile image, first at (y, x) = "
            f"{where[0].tolist()}, max |diff| {np.abs(img - ref).max():.3g}"
        )


def test_adaptive_refines_something(cl_engine, cl_device):
    """The adaptive case above must really refine pixels (else it tests nothing new)."""
    cs = cl_engine.compile(CASES["spec-adaptive"]())
    cl_device.program(cs.features)
    res = cl_engine.render_compiled(cs, tile_size=37)
    assert 0 < res.stats.refined_pixels < W * H // 2
