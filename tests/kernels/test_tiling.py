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


# (x, y, w, h, launch size): tiles whose edges are multiples of neither the packet's block
# (4 pixels wide, 2 or 4 rows: kernels/entry/render.cl) nor the launch's padding, a one-pixel
# tile, a one-row and a one-column tile, and a tile wider and taller than its launch size.
TILE_SHAPES = [(5, 3, 13, 7, 16), (0, 0, 1, 1, 16), (17, 40, 37, 1, 37), (149, 0, 1, 101, 37)]
TILE_SHAPES += [(10, 20, 70, 45, 64), (3, 9, 41, 33, 16)]


@pytest.mark.parametrize("shape", TILE_SHAPES, ids=lambda s: "x".join(map(str, s)))
def test_tile_mode_matches_pixel_list(cl_engine, cl_device, shape):
    """A tile launch (blocks of pixels per work-item) writes every pixel of the tile with
    the value the pixel-list launch (pixels in id order) gives it: a pixel skipped, written
    twice with another's value, or written by a padding lane shows up as a difference."""
    x, y, w, h, size = shape
    cs = cl_engine.compile(CASES["showcase-4spp"]())
    cl_device.program(cs.features)
    # Leave other values in the reused output buffer first: a pixel the tile launch never
    # writes keeps one of them.
    cl_device.render_tile(cs, 0, 0, W, H, max(W, H), cs.samples)
    tile, rays = cl_device.render_tile(cs, x, y, w, h, size, cs.samples)
    ys, xs = np.mgrid[y : y + h, x : x + w]
    ids = (ys * W + xs).ravel().astype(np.uint32)
    listed, list_rays = cl_device.render_pixels(cs, ids, cs.samples)
    assert tile.shape == (h, w, 3) and np.isfinite(tile).all()
    diff = np.argwhere((tile.reshape(-1, 3) != listed).any(axis=1)).ravel()
    assert diff.size == 0, (
        f"{diff.size} of {w * h} pixels differ, first at (y, x) = "
        f"{[int(y + diff[0] // w), int(x + diff[0] % w)]}"
    )
    assert rays == list_rays > 0
