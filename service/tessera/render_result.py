"""What a render returns: the linear image and :class:`RenderStats` (what it cost and
what it compiled in), the same for the engine, progressive passes and the reference."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass
class RenderStats:
    """What a render cost and what it compiled in."""

    width: int
    height: int
    samples: int  # base samples per pixel (adaptive refinement is counted in ``rays``)
    render_seconds: float = 0.0  # kernel wall time, all tiles (first tile start to last tile end)
    compile_seconds: float = 0.0  # program build or cache load
    total_seconds: float = 0.0  # whole call, host compile + upload + render + assembly
    rays: int = 0  # primary + shadow + secondary rays actually traced
    tiles: int = 0  # grid tiles of ``tile_size`` covering the image (progress total)
    compile_cache: str = "miss"  # "memory", "disk" or "miss"
    features: list[str] = field(default_factory=list)  # compiled in
    skipped: list[str] = field(default_factory=list)  # compiled out
    devices: list[str] = field(default_factory=list)
    tiles_per_device: dict[str, int] = field(default_factory=dict)
    refined_pixels: int = 0  # adaptive: pixels that took max_samples
    tile_size: int = 0  # the grid tile that ``tiles`` counts (the smallest size in use)
    tile_sizes: dict[str, int] = field(default_factory=dict)  # tile edge per device
    tiles_rendered: int = 0  # work items actually launched (larger tiles cover several)
    requeued_tiles: int = 0  # items re-run on another device after a device fault
    device_seconds: dict[str, float] = field(default_factory=dict)  # busy time per device
    kernel_seconds: float = 0.0  # device time from profiling events (0 where not recorded)

    @property
    def rays_per_second(self) -> float:
        return self.rays / self.render_seconds if self.render_seconds > 0 else 0.0

    def as_dict(self) -> dict:
        d = asdict(self)
        d["rays_per_second"] = self.rays_per_second
        return d


@dataclass
class RenderResult:
    image: np.ndarray  # float32 (height, width, 3), linear radiance
    stats: RenderStats
    # image.passes besides colour, by name (tessera/passes.py: assemble), world units
    passes: dict[str, np.ndarray] = field(default_factory=dict)
