"""Tiles: the one source of truth for tile extents and the record of a finished tile."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tile:
    index: int
    x: int
    y: int
    w: int
    h: int


def split_tiles(width: int, height: int, tile_size: int, order: str = "centre") -> list[Tile]:
    """Cover the image with tiles of ``tile_size`` (clipped at the right and bottom edges).

    ``order`` is "centre" (centre-out: the interesting part first) or "rows".
    """
    if tile_size < 1:
        raise ValueError("tile_size must be >= 1")
    rects = [
        (x, y, min(tile_size, width - x), min(tile_size, height - y))
        for y in range(0, height, tile_size)
        for x in range(0, width, tile_size)
    ]
    if order == "centre":
        cx, cy = width / 2.0, height / 2.0
        rects.sort(key=lambda r: ((r[0] + r[2] / 2 - cx) ** 2 + (r[1] + r[3] / 2 - cy) ** 2, r[1], r[0]))
    elif order != "rows":
        raise ValueError(f"unknown tile order {order!r}")
    return [Tile(i, *r) for i, r in enumerate(rects)]


@dataclass
class TileResult:
    """A finished tile, reported as it lands (progress events and partial images use it)."""

    tile: Tile
    pixels: np.ndarray  # float32 (h, w, 3) linear radiance
    device: str
    seconds: float
    rays: int
    tiles_done: int
    tiles_total: int
