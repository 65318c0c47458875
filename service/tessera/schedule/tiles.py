"""Tiles: the one source of truth for tile extents, tile order, per-device tile sizes and
the record of a finished tile.

Every rectangle of an image that a device renders comes from :func:`split_tiles` (the
whole image) or :func:`subdivide` (a tile cut into smaller tiles for a device that wants
smaller ones): both clip at the right and bottom edges, so widths that are not multiples
of the tile size give narrower last columns and shorter last rows, never pixels outside
the image. Orders: ``"centre"`` (centre-out: the interesting part first) and ``"rows"``.

Per-device tile sizes come from a :class:`TilePolicy`: a CPU device takes the base size,
a GPU a power-of-two multiple of it (large launches keep a GPU busy). Because every size
is the base times a power of two, a larger tile is always an exact union of smaller ones
on the same grid, which is what lets devices with different sizes share one frame.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

ORDERS = ("centre", "rows")


@dataclass(frozen=True)
class Tile:
    """A rectangle of the image: top-left ``(x, y)``, ``w`` x ``h`` pixels."""

    index: int
    x: int
    y: int
    w: int
    h: int

    @property
    def pixels(self) -> int:
        """Pixels covered."""
        return self.w * self.h


def _order(rects: list[tuple[int, int, int, int]], order: str, width: int, height: int) -> None:
    """Sort ``rects`` in place by ``order`` (relative to the centre of the whole image)."""
    if order == "centre":
        cx, cy = width / 2.0, height / 2.0
        rects.sort(
            key=lambda r: ((r[0] + r[2] / 2 - cx) ** 2 + (r[1] + r[3] / 2 - cy) ** 2, r[1], r[0])
        )
    elif order == "rows":
        rects.sort(key=lambda r: (r[1], r[0]))
    else:
        raise ValueError(f"unknown tile order {order!r}; expected one of {', '.join(ORDERS)}")


def split_tiles(width: int, height: int, tile_size: int, order: str = "centre") -> list[Tile]:
    """Cover the image with tiles of ``tile_size`` (clipped at the right and bottom edges).

    ``order`` is "centre" (centre-out: the interesting part first) or "rows". Tile
    indices follow the order.
    """
    if tile_size < 1:
        raise ValueError("tile_size must be >= 1")
    if width < 0 or height < 0:
        raise ValueError("width and height must be >= 0")
    rects = [
        (x, y, min(tile_size, width - x), min(tile_size, height - y))
        for y in range(0, height, tile_size)
        for x in range(0, width, tile_size)
    ]
    _order(rects, order, width, height)
    return [Tile(i, *r) for i, r in enumerate(rects)]


def subdivide(
    tile: Tile, tile_size: int, width: int, height: int, order: str = "centre"
) -> list[Tile]:
    """Cut ``tile`` into tiles of ``tile_size`` on the image's grid of that size.

    ``tile`` must itself lie on a grid whose size is a multiple of ``tile_size`` (as every
    tile of a :class:`TilePolicy` does), so the pieces are exactly the tiles
    ``split_tiles(width, height, tile_size)`` would give inside it. Pieces are ordered
    by ``order`` relative to the whole image; their ``index`` is 0..n-1 (the caller
    numbers tiles of a frame).
    """
    if tile_size < 1:
        raise ValueError("tile_size must be >= 1")
    if tile.x % tile_size or tile.y % tile_size:
        raise ValueError(f"tile at ({tile.x}, {tile.y}) is not on the {tile_size}-pixel grid")
    x1, y1 = tile.x + tile.w, tile.y + tile.h
    rects = [
        (x, y, min(tile_size, x1 - x), min(tile_size, y1 - y))
        for y in range(tile.y, y1, tile_size)
        for x in range(tile.x, x1, tile_size)
    ]
    _order(rects, order, width, height)
    return [Tile(i, *r) for i, r in enumerate(rects)]


def cells(tile: Tile, cell: int) -> int:
    """How many ``cell``-sized grid tiles ``tile`` covers (the unit of frame progress)."""
    return -(-tile.w // cell) * -(-tile.h // cell)


def check_coverage(tiles: Iterable[Tile], width: int, height: int) -> None:
    """Raise ``ValueError`` unless ``tiles`` cover the image exactly once (tests, debugging)."""
    count = np.zeros((height, width), dtype=np.int32)
    for t in tiles:
        if t.w <= 0 or t.h <= 0 or t.x < 0 or t.y < 0 or t.x + t.w > width or t.y + t.h > height:
            raise ValueError(f"tile {t} leaves the {width}x{height} image or is empty")
        count[t.y : t.y + t.h, t.x : t.x + t.w] += 1
    if count.size and (count.min() != 1 or count.max() != 1):
        raise ValueError(f"tiles cover pixels {count.min()}..{count.max()} times, not once")


@dataclass(frozen=True)
class TilePolicy:
    """Tile edge per device type.

    ``base`` is the CPU tile (and the grid unit); a GPU or other accelerator gets the
    smallest ``base * 2**k`` that is at least ``gpu_min`` (a GPU wants large launches:
    a 64 x 64 tile is only 4096 work-items). Sizes that are ``base`` times a power of
    two nest exactly, so devices of different types share one frame.
    """

    base: int = 128  # CPU: ~16 work-groups per launch; smaller tiles pay PoCL launch overhead
    gpu_min: int = 256  # a GPU's tile: the smallest base * 2**k at least this big

    def __post_init__(self) -> None:
        if self.base < 1 or self.gpu_min < 1:
            raise ValueError("tile sizes must be >= 1")

    def size_for(self, device_type: str) -> int:
        """The tile edge for a device of ``device_type`` ("cpu", "gpu", "accelerator", ...)."""
        if device_type == "cpu":
            return self.base
        size = self.base
        while size < self.gpu_min:
            size *= 2
        return size


def nested_sizes(sizes: Iterable[int]) -> bool:
    """True when every size divides the largest by a power of two (so tiles nest)."""
    sizes = sorted(set(sizes))
    if not sizes:
        return True
    top = sizes[-1]
    for s in sizes:
        q, r = divmod(top, s)
        if r or q & (q - 1):
            return False
    return True


@dataclass
class TileResult:
    """A finished tile, reported as it lands (progress events and partial images use it).

    ``tiles_done`` / ``tiles_total`` count the frame's grid tiles (its smallest tile
    size): a device with larger tiles advances progress by the grid tiles it covered, so
    the total is fixed from the start whatever mix of devices renders the frame.
    """

    tile: Tile
    pixels: np.ndarray  # float32 (h, w, 3) linear radiance; (n, 3) for a pixel list
    device: str
    seconds: float
    rays: int
    tiles_done: int
    tiles_total: int
    pixel_ids: np.ndarray | None = None  # a refinement pass: the pixels of ``pixels``
    kernel_seconds: float | None = None  # device time from profiling events, when recorded
    passes: np.ndarray | None = None  # image.passes: (h, w, 13) or (n, 13), passes.cl's layout
