"""What a render will cost before it runs: ``POST /v1/estimate``, ``tessera estimate``.

A scene is compiled as it would be for its render (that host time is measured, not
predicted) and a probe renders part of its frame on the engine's devices:

* small frames (at most :data:`EXACT_PIXEL_SAMPLES` pixel-samples) are rendered whole, so
  the estimate is a measurement (``method`` "measured");
* larger ones are rendered whole at 1/:data:`PROBE_SCALE` of their width and height (the
  same camera and samples, each probe pixel PROBE_SCALE x PROBE_SCALE times larger: every
  part of the picture, a quarter of its pixels, one render), after one tiny launch that
  measures the fixed cost of a frame F (scheduling, upload). The probe's seconds per
  pixel c come from its time less F and its own further launches; the frame's render
  time is F, the budgets' per-launch prior (``progressive.LAUNCH_S_PRIOR``) for each
  further tile, and c times the frame's pixels (``method`` "probe"): the cost model of
  the budgets (``progressive.CostModel``: seconds per launch and per pixel), fitted on
  this scene's own content instead of the launches so far. (Blocks of the frame at full
  size, the earlier probe, missed where the cost is uneven: 9 of 15 within +-25%
  against 11 of 15, docs/bench/estimate.md.) The probe's scenes share the scene's
  device buffers (``CompiledScene.derive``): it uploads camera constants, not geometry;
* ``image.budget_ms`` scenes cost their budget; ``image.quality`` scenes without one are
  refined progressively at a quarter of the width and height and the time scaled by the
  pixels (``method`` "progressive-probe"; per-pixel noise is higher at the smaller size, so
  this errs long).

Encoding is predicted per output pixel (``progressive.ENCODE_S_PER_PIXEL``). Animated
scenes are probed at their first, middle and last frame of the selection and the mean is
taken per frame. The measured error of the estimates (``tessera.bench.estimate``) is in
docs/bench/estimate.md and docs/api-contract.md (Estimate).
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
    shifted_params,
)
from .scene.animation import scene_at
from .scene.compile import CompiledScene
from .scene.model import Scene
from .scene.prepared import PreparedScene

EXACT_PIXEL_SAMPLES = 1 << 17  # frames with at most this much work are rendered whole
PROBE_BLOCK = 128  # pixels per side of a tile (the CPU's): launches per frame
FIXED_RECT = 8  # pixels per side of the launch that measures a frame's fixed cost
PROBE_SCALE = 2  # the probe renders the whole frame at 1/PROBE_SCALE of its width and height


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
    return cs.derive(f"{cs.key}/{tag}/{rect}", params=params, width=rect[2], height=rect[3])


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
    tiles = -(-img.width // PROBE_BLOCK) * -(-img.height // PROBE_BLOCK)
    return _probe_estimate(engine, cs, host, encode, tiles, timed(tiny, "fixed"), priority)


def _downscaled(cs: CompiledScene, k: int) -> CompiledScene:
    """``cs`` rendered at 1/k of its width and height: the same camera and samples, each
    pixel k x k times larger (the camera constants keep the image plane)."""
    w, h = max(FIXED_RECT, -(-cs.width // k)), max(FIXED_RECT, -(-cs.height // k))
    params = cs.params.copy()
    params[0]["width"], params[0]["height"] = w, h
    return cs.derive(f"{cs.key}/down{k}", params=params, width=w, height=h)


def _probe_estimate(
    engine: Engine,
    cs: CompiledScene,
    host: float,
    encode: float,
    tiles: int,
    t_tiny: float,
    priority: int,
) -> FrameEstimate:
    """The frame from its downscaled render: t = F + (tiles - 1) L + c p, with F the tiny
    launch's time and c from the downscaled render's time less its own F and launches."""
    small = _downscaled(cs, PROBE_SCALE)
    t1 = time.perf_counter()
    engine.render_compiled(small, priority=priority)
    took = time.perf_counter() - t1
    p_small = small.width * small.height
    tiles_small = -(-small.width // PROBE_BLOCK) * -(-small.height // PROBE_BLOCK)
    per_pixel = max(0.0, took - t_tiny - (tiles_small - 1) * LAUNCH_S_PRIOR) / p_small
    pixels = cs.width * cs.height
    render = t_tiny + (tiles - 1) * LAUNCH_S_PRIOR + per_pixel * pixels
    return FrameEstimate(host, render, encode, "probe", p_small / pixels)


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
