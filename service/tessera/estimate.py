"""What a render will cost before it runs: ``POST /v1/estimate``, ``tessera estimate``.

A scene is compiled as it would be for its render (that host time is measured, not
predicted) and a probe renders part of its frame on the engine's devices:

* small frames (at most :data:`EXACT_PIXEL_SAMPLES` pixel-samples) are rendered whole, so
  the estimate is a measurement (``method`` "measured");
* larger ones render :data:`PROBE_BLOCK`-pixel blocks spread over the frame (cells of the
  tile grid picked by a low-discrepancy sequence, as many as make about
  :data:`PROBE_SHARE` of the frame's work and at least :data:`EXACT_PIXEL_SAMPLES`),
  each a launch of its own with the
  scene's samples and adaptive refinement, plus one tiny launch that measures the fixed
  cost of a frame (scheduling, upload). The frame's render time is that fixed cost, the
  budgets' per-launch prior (``progressive.LAUNCH_S_PRIOR``) for each further tile, and
  the probe's seconds per pixel times the frame's pixels (``method`` "probe"): the cost
  model of the budgets (``progressive.CostModel``: seconds per launch and per pixel),
  fitted on this scene's own content instead of the launches so far;
* ``image.budget_ms`` scenes cost their budget; ``image.quality`` scenes without one are
  refined progressively at a quarter of the width and height and the time scaled by the
  pixels (``method`` "progressive-probe"; per-pixel noise is higher at the smaller size, so
  this errs long).

Encoding is predicted per output pixel (``progressive.ENCODE_S_PER_PIXEL``). Animated
scenes are probed at their first, middle and last frame of the selection and the mean is
taken per frame. The measured error of the estimates (``tessera.bench.estimate``) is in
docs/service.md.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

from .engine import Engine
from .progressive import (
    ENCODE_S_PER_PIXEL,
    LAUNCH_S_PRIOR,
    is_progressive,
    render_progressive,
    sample_offsets,
    shifted_params,
)
from .scene.animation import scene_at
from .scene.compile import CompiledScene
from .scene.model import Scene
from .scene.prepared import PreparedScene

EXACT_PIXEL_SAMPLES = 1 << 17  # frames with at most this much work are rendered whole
PROBE_BLOCK = 128  # pixels per side of a probe block (the CPU tile)
PROBE_SHARE = 0.05  # a probe renders about this share of the frame's pixel-samples
FIXED_RECT = 8  # pixels per side of the launch that measures a frame's fixed cost


@dataclass
class FrameEstimate:
    """One frame's predicted seconds on this server, by part."""

    compile_seconds: float  # host compile (measured)
    render_seconds: float  # the devices' part, tiles and assembly (predicted)
    encode_seconds: float  # the output image (predicted)
    method: str
    probe_fraction: float  # share of the frame's pixels the probe rendered

    @property
    def seconds(self) -> float:
        return self.compile_seconds + self.render_seconds + self.encode_seconds


@dataclass
class Estimate:
    """The prediction for a scene (or a sequence, or a batch)."""

    seconds: float  # per frame (mean over the probed frames)
    total_seconds: float
    frames: int
    scenes: int = 1
    probe_seconds: float = 0.0  # what estimating took
    parts: list[dict[str, Any]] = field(default_factory=list)  # per probed frame

    def as_dict(self) -> dict[str, Any]:
        return {
            "seconds": round(self.seconds, 6),
            "total_seconds": round(self.total_seconds, 6),
            "frames": self.frames,
            "scenes": self.scenes,
            "probe_seconds": round(self.probe_seconds, 6),
            "parts": self.parts,
        }


def _rect_scene(cs: CompiledScene, rect: tuple[int, int, int, int], tag: str) -> CompiledScene:
    """``cs`` restricted to ``rect`` = (x0, y0, w, h) of its image, samples kept."""
    params = shifted_params(cs.params, 0.0, 0.0, rect)
    for name in ("samples", "grid_n"):
        if name in params.dtype.names:
            params[0][name] = cs.params[0][name]
    return dataclasses.replace(
        cs, params=params, width=rect[2], height=rect[3], key=f"{cs.key}/{tag}/{rect}"
    )


def probe_blocks(width: int, height: int, work: int) -> list[tuple[int, int, int, int]]:
    """The probe's blocks of the frame's PROBE_BLOCK grid: as many as make about
    PROBE_SHARE of ``work`` pixel-samples of the whole frame (at least
    EXACT_PIXEL_SAMPLES), chosen by the R2 low-discrepancy sequence over the grid (the
    one the progressive passes sample pixels with), so they spread over rows and columns
    alike; in row-major order."""
    b = PROBE_BLOCK
    nx, ny = -(-width // b), -(-height // b)
    per_pixel = work / (width * height)
    want = max(PROBE_SHARE * work, EXACT_PIXEL_SAMPLES) / per_pixel  # pixels to probe
    count = min(nx * ny, max(1, round(want / (b * b))))
    chosen: set[tuple[int, int]] = set()
    for p in sample_offsets(0, 64 * nx * ny) + 0.5:  # points of [0, 1)^2
        chosen.add((min(nx - 1, int(p[0] * nx)), min(ny - 1, int(p[1] * ny))))
        if len(chosen) == count:
            break
    cells = sorted(chosen, key=lambda c: (c[1], c[0]))
    return [(i * b, j * b, min(b, width - i * b), min(b, height - j * b)) for i, j in cells]


def estimate_frame(
    engine: Engine,
    scene: Scene,
    *,
    scene_dir: str | None = None,
    texture_dir: str | None = None,
    priority: int = -10,
) -> FrameEstimate:
    """Predict one frame of a static scene (see the module docstring)."""
    img = scene.image
    pixels = img.width * img.height
    encode = ENCODE_S_PER_PIXEL * pixels
    t0 = time.perf_counter()
    if is_progressive(scene):
        if img.budget_ms is not None:
            cs = engine.compile(scene, scene_dir=scene_dir, texture_dir=texture_dir)
            host = time.perf_counter() - t0
            return FrameEstimate(host, img.budget_ms / 1000.0, 0.0, "budget", 0.0)
        w, h = max(16, img.width // 4), max(16, img.height // 4)
        small = scene.model_copy(update={"image": img.model_copy(update={"width": w, "height": h})})
        t1 = time.perf_counter()
        render_progressive(engine, small, scene_dir=scene_dir)
        took = time.perf_counter() - t1
        return FrameEstimate(
            0.0, took * pixels / (w * h), encode, "progressive-probe", w * h / pixels
        )
    cs = engine.compile(scene, scene_dir=scene_dir, texture_dir=texture_dir)
    host = time.perf_counter() - t0
    work = pixels * (cs.adaptive_samples if cs.adaptive_threshold is not None else cs.samples)

    def timed(rect, tag: str) -> float:
        t1 = time.perf_counter()
        engine.render_compiled(_rect_scene(cs, rect, tag), priority=priority)
        return time.perf_counter() - t1

    tiny = (0, 0, min(FIXED_RECT, img.width), min(FIXED_RECT, img.height))
    timed(tiny, "fixed")  # warm: the variant built, the scene's buffers uploaded
    if work <= EXACT_PIXEL_SAMPLES:
        t1 = time.perf_counter()
        engine.render_compiled(cs, priority=priority)
        return FrameEstimate(host, time.perf_counter() - t1, encode, "measured", 1.0)
    blocks = probe_blocks(img.width, img.height, work)
    # t = F + c p for a launch of p pixels: F (the fixed cost of a frame of one launch) and
    # c (seconds per pixel) from the tiny launch and the blocks.
    t_tiny = timed(tiny, "fixed")
    p_tiny = tiny[2] * tiny[3]
    spent, probed = 0.0, 0
    for r in blocks:
        spent += timed(r, "probe") - t_tiny
        probed += r[2] * r[3] - p_tiny
    per_pixel = max(0.0, spent / max(probed, 1))
    fixed = max(0.0, t_tiny - per_pixel * p_tiny)
    probed = sum(r[2] * r[3] for r in blocks)
    tiles = -(-img.width // PROBE_BLOCK) * -(-img.height // PROBE_BLOCK)
    render = fixed + (tiles - 1) * LAUNCH_S_PRIOR + per_pixel * pixels
    return FrameEstimate(host, render, encode, "probe", probed / pixels)


def estimate(
    engine: Engine,
    scene: Scene | PreparedScene,
    *,
    frames: list[int] | None = None,
    scene_dir: str | None = None,
    texture_dir: str | None = None,
) -> Estimate:
    """Predict the render of ``scene`` (its ``frames`` where it is animated and they are
    given; else one frame)."""
    t0 = time.perf_counter()
    model = scene.model() if isinstance(scene, PreparedScene) else scene
    if model.animation is not None and frames:
        picks = sorted({frames[0], frames[len(frames) // 2], frames[-1]})
        count = len(frames)
    else:
        picks, count = [None], 1
    parts = []
    for f in picks:
        s = scene_at(model, f) if f is not None else model
        fe = estimate_frame(engine, s, scene_dir=scene_dir, texture_dir=texture_dir)
        parts.append(
            {"frame": f, "seconds": round(fe.seconds, 6), **_round(dataclasses.asdict(fe))}
        )
    per_frame = sum(p["seconds"] for p in parts) / len(parts)
    return Estimate(
        seconds=per_frame,
        total_seconds=per_frame * count,
        frames=count,
        probe_seconds=time.perf_counter() - t0,
        parts=parts,
    )


def combine(estimates: list[Estimate]) -> Estimate:
    """A batch: every scene's frames one after another."""
    total = sum(e.total_seconds for e in estimates)
    frames = sum(e.frames for e in estimates)
    return Estimate(
        seconds=total / max(frames, 1),
        total_seconds=total,
        frames=frames,
        scenes=len(estimates),
        probe_seconds=sum(e.probe_seconds for e in estimates),
        parts=[p for e in estimates for p in e.parts],
    )


def _round(d: dict[str, Any]) -> dict[str, Any]:
    return {k: round(v, 6) if isinstance(v, float) else v for k, v in d.items()}
