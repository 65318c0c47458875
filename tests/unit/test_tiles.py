"""Tile extents, orders and per-device tile sizes (no OpenCL).

The one source of truth for tile rectangles is ``tessera.schedule.tiles``: every image is
covered exactly once, tiles are clipped at the right and bottom edges (widths and heights
that are not multiples of the tile size), and larger tiles are exact unions of smaller
ones, which is what lets devices with different tile sizes share one frame.
"""

from __future__ import annotations

import math

import pytest
from tessera.schedule.tiles import (
    Tile,
    TilePolicy,
    cells,
    check_coverage,
    nested_sizes,
    split_tiles,
    subdivide,
)

SIZES = [(1, 1), (7, 5), (64, 64), (65, 63), (100, 37), (1280, 720), (333, 201)]


@pytest.mark.parametrize("width,height", SIZES)
@pytest.mark.parametrize("tile", [8, 16, 37, 64, 256])
@pytest.mark.parametrize("order", ["centre", "rows"])
def test_split_covers_image_once(width: int, height: int, tile: int, order: str) -> None:
    tiles = split_tiles(width, height, tile, order)
    check_coverage(tiles, width, height)
    assert len(tiles) == math.ceil(width / tile) * math.ceil(height / tile)
    assert [t.index for t in tiles] == list(range(len(tiles)))
    for t in tiles:  # clipped only at the right and bottom edges
        assert t.x % tile == 0 and t.y % tile == 0
        assert t.w == min(tile, width - t.x) and t.h == min(tile, height - t.y)


def test_one_pixel_tiles() -> None:
    tiles = split_tiles(7, 5, 1)
    check_coverage(tiles, 7, 5)
    assert len(tiles) == 35 and {(t.w, t.h) for t in tiles} == {(1, 1)}


def test_edge_tiles_are_clipped() -> None:
    tiles = split_tiles(100, 37, 32, "rows")
    assert [(t.x, t.w) for t in tiles[:4]] == [(0, 32), (32, 32), (64, 32), (96, 4)]
    assert {t.h for t in tiles if t.y == 32} == {5}


def test_centre_order_starts_at_the_centre() -> None:
    tiles = split_tiles(1280, 720, 64, "centre")
    first = tiles[0]
    assert first.x <= 640 <= first.x + first.w and first.y <= 360 <= first.y + first.h
    d = [(t.x + t.w / 2 - 640) ** 2 + (t.y + t.h / 2 - 360) ** 2 for t in tiles]
    assert d == sorted(d)


def test_rows_order_is_reading_order() -> None:
    tiles = split_tiles(200, 100, 64, "rows")
    assert [(t.y, t.x) for t in tiles] == sorted((t.y, t.x) for t in tiles)


def test_unknown_order_and_bad_size() -> None:
    with pytest.raises(ValueError, match="unknown tile order"):
        split_tiles(10, 10, 4, "spiral")
    with pytest.raises(ValueError):
        split_tiles(10, 10, 0)


@pytest.mark.parametrize("width,height", SIZES)
def test_subdivide_matches_the_finer_grid(width: int, height: int) -> None:
    fine = {(t.x, t.y, t.w, t.h) for t in split_tiles(width, height, 32)}
    pieces = [p for b in split_tiles(width, height, 128) for p in subdivide(b, 32, width, height)]
    check_coverage(pieces, width, height)
    assert {(t.x, t.y, t.w, t.h) for t in pieces} == fine


def test_subdivide_rejects_off_grid_tiles() -> None:
    with pytest.raises(ValueError, match="grid"):
        subdivide(Tile(0, 16, 0, 64, 64), 32, 100, 100)


def test_cells_counts_grid_tiles() -> None:
    assert cells(Tile(0, 0, 0, 128, 128), 64) == 4
    assert cells(Tile(0, 128, 0, 10, 70), 64) == 2  # clipped: a partial cell counts once
    total = sum(cells(t, 16) for t in split_tiles(333, 201, 64))
    assert total == math.ceil(333 / 16) * math.ceil(201 / 16)


def test_policy_sizes_nest() -> None:
    p = TilePolicy(base=64, gpu_min=256)
    assert p.size_for("cpu") == 64
    assert p.size_for("gpu") == 256
    assert p.size_for("accelerator") == 256
    q = TilePolicy(base=100, gpu_min=256)
    assert q.size_for("gpu") == 400
    assert nested_sizes([p.size_for("cpu"), p.size_for("gpu")])
    assert nested_sizes([q.size_for("cpu"), q.size_for("gpu")])
    assert TilePolicy(base=512).size_for("gpu") == 512
    assert not nested_sizes([64, 96])
    assert not nested_sizes([64, 192])  # 3x: not a power of two
    with pytest.raises(ValueError):
        TilePolicy(base=0)
