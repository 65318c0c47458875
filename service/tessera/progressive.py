"""Progressive refinement: ``image.quality`` (an error target) and ``image.budget_ms`` (a
wall-time budget).

The image is refined in passes of samples taken from one deterministic, nested sequence
per pixel: sample ``n`` of every pixel sits at the sub-pixel offset of the R2 sequence
(Roberts 2018, the generalised golden ratio: ``frac(0.5 + n * (1/g, 1/g^2))``, g the
plastic number), so sample 0 is the pixel centre and a pixel's samples after a pass are
always a superset of those before it (:func:`sample_offsets`). Sample 0 over the whole
frame is the ordinary 1-sample render, bit for bit.

Each sample is one 1-spp launch of :meth:`Engine.render_compiled` over a rectangle of the
image with the camera moved by that sub-pixel offset (:func:`shifted_params`: the image
plane's centre and extent in the compiled camera; no kernel or engine change). The error
estimate comes from the samples themselves: the even- and odd-indexed samples of a pixel
make two interleaved half images A and B whose difference estimates the error of their
mean (``Var(mean) = (A - B)^2 nA nB / n^2`` for independent halves), on the 8-bit
output values as the bench measures error (clamped, sRGB unless ``encoding`` is linear):

* ``rmse``: the square root of the mean estimated squared error over pixels and channels;
* ``psnr``: ``10 log10(1 / mse)`` of the same estimate;
* ``flip``: the mean FLIP of the mean image M against M + D and M - D (averaged), where
  D = (A - B) sqrt(nA nB) / n is an error image whose per-pixel variance is the one
  estimated above for the mean's error: FLIP is not a variance and not linear in the
  error, so it is evaluated on an error of the estimated size.

Pass 1 renders ``image.samples`` samples (1 by default), pass 2 as many again over the
whole frame (the first estimate); every later pass doubles the samples of the blocks
(:data:`BLOCK` pixels square) that hold most of the estimated error
(:data:`REFINE_SHARE`), grouped into at most :data:`MAX_RECTS` rectangles. It stops
when the estimate meets the target (``target``), when the next pass's predicted time
(measured seconds per pixel-sample so far, plus the estimate and the encoding) does not
fit the budget (``budget``), at :data:`~tessera.scene.model.MAX_PROGRESSIVE_SAMPLES` per
pixel (``max_samples``), or when the halves agree exactly (``converged``). The first
pass is always rendered, even past the budget (``first_pass_over_budget``).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import FieldError, SceneError
from .render import RenderStats
from .scene.model import MAX_PROGRESSIVE_SAMPLES, Scene

__all__ = [
    "BLOCK",
    "Progress",
    "estimate_error",
    "is_progressive",
    "render_progressive",
    "sample_offsets",
    "shifted_params",
]

_G = 1.32471795724474602596  # plastic number: x^3 = x + 1
_ALPHA = np.array([1.0 / _G, 1.0 / (_G * _G)])

BLOCK = 32  # pixels per side of a refinement block
REFINE_SHARE = 0.9  # later passes refine the blocks holding this share of the error
MAX_RECTS = 4  # rectangles (launches per sample) a refinement pass uses at most
ENCODE_S_PER_PIXEL = 12e-9  # PNG encoding cost the budget keeps back (imageio.encode_png)


def is_progressive(scene: Scene) -> bool:
    """Whether the scene asks for a quality or a budget."""
    return scene.image.quality is not None or scene.image.budget_ms is not None


def sample_offsets(s0: int, s1: int) -> np.ndarray:
    """Sub-pixel offsets from the pixel centre, in [-0.5, 0.5)^2, of samples s0..s1-1: the
    R2 sequence shifted so that sample 0 is the centre. A prefix of the sequence for every
    s1, so the samples of a pass contain those of the passes before it."""
    n = np.arange(s0, s1, dtype=np.float64)[:, None]
    return np.mod(0.5 + n * _ALPHA, 1.0) - 0.5


def shifted_params(params: np.ndarray, dx: float, dy: float,
                   rect: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Camera constants that render the rectangle ``rect`` = (x0, y0, w, h) of the image
    (all of it when None) with every primary ray moved by (dx, dy) pixels: the same rays
    the kernel's ``(x + 0.5 + dx, y + 0.5 + dy)`` would trace, the image plane's centre
    and extent recomputed in float64. One sample per pixel (``samples = grid_n = 1``)."""
    p = params.copy()
    q = p[0]
    u = q["u"][:3].astype(np.float64)
    v = q["v"][:3].astype(np.float64)
    w = q["w"][:3].astype(np.float64)
    h, a = float(q["h"]), float(q["aspect"])
    W, H = int(q["width"]), int(q["height"])
    x0, y0, cw, ch = rect if rect is not None else (0, 0, W, H)
    hp = h * ch / H  # half height of the rectangle's image plane
    hap = h * a * cw / W  # its half width
    shift = u * ((2.0 * x0 / W - 1.0) * h * a + hap + 2.0 * dx / W * h * a)
    shift += v * ((1.0 - 2.0 * y0 / H) * h - hp - 2.0 * dy / H * h)
    q["w"][:3] = w + shift
    q["h"], q["aspect"] = hp, hap / hp
    q["width"], q["height"] = cw, ch
    for name in ("samples", "grid_n"):
        if name in p.dtype.names:
            q[name] = 1
    return p


def _encode(x: np.ndarray, encoding: str) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0, dtype=np.float32)
    if encoding == "linear":
        return x
    return np.where(x <= 0.0031308, 12.92 * x,
                    1.055 * np.power(np.maximum(x, np.float32(0.0031308)), 1 / 2.4) - 0.055)


def estimate_error(a: np.ndarray, b: np.ndarray, na: np.ndarray, nb: np.ndarray, metric: str,
                   encoding: str = "srgb") -> tuple[float, np.ndarray]:
    """(image estimate in ``metric``, per-pixel estimated squared error (h, w)) from the
    half images ``a`` (mean of the even samples) and ``b`` (the odd ones) with their
    per-pixel counts. Pixels without both halves count as unknown: infinite."""
    ea, eb = _encode(a, encoding), _encode(b, encoding)
    n = (na + nb).astype(np.float64)
    both = (na > 0) & (nb > 0)
    f = np.where(both, na * nb / np.maximum(n, 1) ** 2, 0.0)[..., None]
    d2 = (ea - eb).astype(np.float64) ** 2 * f
    per_pixel = np.where(both, d2.mean(axis=2), np.inf)
    if not both.all():
        return math.inf, per_pixel
    mse = float(d2.mean())
    if metric == "rmse":
        return math.sqrt(mse), per_pixel
    if metric == "psnr":
        return (math.inf if mse == 0 else 10.0 * math.log10(1.0 / mse)), per_pixel
    from .bench import flip_error

    # FLIP of the mean M against M +- D, D = (A - B) sqrt(nA nB) / n: an error image with
    # the variance the rmse estimate above gives the mean's error, pixel by pixel, so
    # FLIP's non-linearity sees an error of the right size (half of FLIP(A, B), the
    # earlier estimate, assumed FLIP linear in the error and fell 25-35% short)
    w = (na / np.maximum(n, 1))[..., None]
    m = w * a + (1.0 - w) * b
    d = (a - b) * np.sqrt(na * nb)[..., None] / np.maximum(n, 1)[..., None]
    up = flip_error((m + d).astype(np.float32), m.astype(np.float32))[0]
    down = flip_error((m - d).astype(np.float32), m.astype(np.float32))[0]
    return 0.5 * (up + down), per_pixel


def _met(metric: str, value: float, target: float) -> bool:
    return value >= target if metric == "psnr" else value <= target


def refine_rects(per_pixel: np.ndarray, share: float = REFINE_SHARE, block: int = BLOCK,
                 max_rects: int = MAX_RECTS) -> list[tuple[int, int, int, int]]:
    """Rectangles (x0, y0, w, h) covering the blocks that hold ``share`` of the estimated
    error (largest first), grouped by runs of block rows into at most ``max_rects``."""
    H, W = per_pixel.shape
    by, bx = -(-H // block), -(-W // block)
    pad = np.zeros((by * block, bx * block))
    pad[:H, :W] = np.where(np.isfinite(per_pixel), per_pixel, 1e30)
    score = pad.reshape(by, block, bx, block).sum(axis=(1, 3))
    total = score.sum()
    if total <= 0:
        return []
    order = np.argsort(score, axis=None)[::-1]
    cum = np.cumsum(score.flat[order])
    k = int(np.searchsorted(cum, share * total)) + 1
    chosen = np.zeros(score.size, dtype=bool)
    chosen[order[:k]] = True
    chosen = chosen.reshape(by, bx)
    rows = [r for r in range(by) if chosen[r].any()]
    runs: list[list[int]] = []
    for r in rows:
        if runs and r == runs[-1][-1] + 1:
            runs[-1].append(r)
        else:
            runs.append([r])
    while len(runs) > max_rects:  # merge the two runs with the smallest gap
        gaps = [runs[i + 1][0] - runs[i][-1] for i in range(len(runs) - 1)]
        i = int(np.argmin(gaps))
        runs[i] = list(range(runs[i][0], runs[i + 1][-1] + 1))
        del runs[i + 1]
    rects = []
    for run in runs:
        cols = np.flatnonzero(chosen[run].any(axis=0))
        x0, x1 = int(cols[0]) * block, min(W, (int(cols[-1]) + 1) * block)
        y0, y1 = run[0] * block, min(H, (run[-1] + 1) * block)
        rects.append((x0, y0, x1 - x0, y1 - y0))
    return rects


@dataclass
class Progress:
    """One finished pass (what a job's SSE event or a log line reports)."""

    passes: int
    samples: int  # samples of the pixels refined the most
    samples_mean: float
    estimate: float
    seconds: float
    image: np.ndarray | None = field(default=None, repr=False)  # the image after this pass

    def as_event(self, metric: str, target: float | None) -> dict:
        """The data of a job's ``pass`` event (JSON: no estimate is ``None``)."""
        est = self.estimate if math.isfinite(self.estimate) else None
        return {"passes": self.passes, "samples": self.samples,
                "samples_mean": round(self.samples_mean, 4), "estimate": est,
                "seconds": round(self.seconds, 6), "metric": metric, "target": target}  # fmt: skip


@dataclass
class _State:
    width: int
    height: int
    sums: list[np.ndarray] = field(default_factory=list)  # [even, odd] sums (h, w, 3)
    counts: list[np.ndarray] = field(default_factory=list)  # [even, odd] counts (h, w)
    done: np.ndarray | None = None  # per pixel: one past its highest sample index

    def __post_init__(self) -> None:
        shape = (self.height, self.width)
        self.sums = [np.zeros((*shape, 3)), np.zeros((*shape, 3))]
        self.counts = [np.zeros(shape, np.int64), np.zeros(shape, np.int64)]
        self.done = np.zeros(shape, np.int64)

    def add(self, n: int, rect: tuple[int, int, int, int], pixels: np.ndarray) -> None:
        x0, y0, w, h = rect
        self.sums[n & 1][y0 : y0 + h, x0 : x0 + w] += pixels
        self.counts[n & 1][y0 : y0 + h, x0 : x0 + w] += 1

    def halves(self) -> tuple[np.ndarray, np.ndarray]:
        a = self.sums[0] / np.maximum(self.counts[0], 1)[..., None]
        b = self.sums[1] / np.maximum(self.counts[1], 1)[..., None]
        return a, b

    def mean(self) -> np.ndarray:
        n = np.maximum(self.counts[0] + self.counts[1], 1)[..., None]
        return ((self.sums[0] + self.sums[1]) / n).astype(np.float32)


def render_progressive(engine, scene: Scene, *, scene_dir: str | None = None,
                       texture_dir: str | None = None, tile_size: int | None = None,
                       cancel: threading.Event | None = None, priority: int = 0,
                       timeout: float | None = None, t_start: float | None = None,
                       on_pass=None, on_tile=None) -> _Result:
    """Render ``scene`` (with ``image.quality`` and/or ``image.budget_ms``) progressively
    on ``engine`` (its public ``compile`` and ``render_compiled``). ``t_start``: when the
    request arrived (``time.perf_counter``), from which the budget counts; ``on_pass``
    gets a :class:`Progress` after each pass (with the image so far); ``on_tile`` gets the
    tiles of the first pass's sample 0 (the classic image) as the engine's ``on_tile``
    does. The stats carry ``passes``,
    ``samples_used`` (mean per pixel), ``error_metric``/``error_estimate``/``error_target``,
    ``budget_ms`` and ``stop_reason``."""
    t0 = t_start if t_start is not None else time.perf_counter()
    img = scene.image
    lens = getattr(scene.camera, "aperture", 0.0) or 0.0
    if lens > 0:
        raise SceneError([FieldError("image.quality", "progressive refinement does not yet "
                                     "take camera.aperture > 0 (depth of field)")])
    quality = img.quality
    metric = quality.metric if quality is not None else "rmse"
    target = quality.target if quality is not None else None
    budget_s = img.budget_ms / 1000.0 if img.budget_ms is not None else None
    deadline = None if timeout is None else t0 + timeout
    cs = engine.compile(scene, scene_dir=scene_dir, texture_dir=texture_dir)
    W, H = cs.width, cs.height
    st = _State(W, H)
    full = (0, 0, W, H)
    key = cs.key or f"progressive-{id(cs)}"
    stats_acc = {"rays": 0, "render_seconds": 0.0, "compile_seconds": 0.0, "kernel_seconds": 0.0}
    first_stats: RenderStats | None = None
    per_px_s: float | None = None  # measured wall seconds per pixel-sample
    est_s = 0.0  # measured cost of one estimate
    max_n = MAX_PROGRESSIVE_SAMPLES

    def run(n: int, rect: tuple[int, int, int, int]) -> None:
        nonlocal first_stats, per_px_s
        t = time.perf_counter()
        if n == 0 and rect == full:  # the classic 1-sample image, same camera constants
            params = cs.params.copy()
            for name in ("samples", "grid_n"):
                if name in params.dtype.names:
                    params[0][name] = 1
            same = cs.samples == 1 and cs.adaptive_threshold is None
            sub = cs if same else dataclasses.replace(
                cs, params=params, samples=1, adaptive_threshold=None, key=f"{key}/r2/0")
        else:
            dx, dy = sample_offsets(n, n + 1)[0]
            sub = dataclasses.replace(
                cs, params=shifted_params(cs.params, dx, dy, rect), width=rect[2],
                height=rect[3], samples=1, adaptive_threshold=None,
                key=f"{key}/r2/{n}/{rect}")
        left = None if deadline is None else max(0.001, deadline - time.perf_counter())
        tiles = on_tile if n == 0 and rect == full else None
        res = engine.render_compiled(sub, tile_size=tile_size, cancel=cancel, priority=priority,
                                     timeout=left, on_tile=tiles)
        s = res.stats
        if first_stats is None:
            first_stats = s
        stats_acc["rays"] += s.rays
        stats_acc["render_seconds"] += s.render_seconds
        stats_acc["compile_seconds"] += s.compile_seconds
        stats_acc["kernel_seconds"] += s.kernel_seconds
        st.add(n, rect, res.image.astype(np.float64))
        dt = time.perf_counter() - t
        rate = dt / (rect[2] * rect[3])
        per_px_s = rate if per_px_s is None else 0.5 * (per_px_s + rate)

    # Pass 1: samples 0..s-1 over the whole frame (sample 0 is the classic image).
    first = max(1, img.samples)
    for n in range(first):
        run(n, full)
    passes, estimate, stop = 1, math.inf, None  # inf: no estimate yet (one half image)
    per_pixel = np.full((H, W), np.inf)
    st.done[:] = first
    over_first = budget_s is not None and time.perf_counter() - t0 > budget_s

    def fits(pixel_samples: int) -> bool:
        if budget_s is None:
            return True
        predicted = pixel_samples * (per_px_s or 0.0) + est_s + W * H * ENCODE_S_PER_PIXEL
        return time.perf_counter() - t0 + predicted <= budget_s

    def emit() -> None:
        if on_pass is not None:
            n = st.counts[0] + st.counts[1]
            on_pass(Progress(passes, int(n.max()), float(n.mean()), estimate,
                             time.perf_counter() - t0, st.mean()))

    emit()
    if over_first:
        stop = "budget"
    while stop is None:
        known = passes > 1
        if known and target is not None and _met(metric, estimate, target):
            stop = "target"
            break
        if known and target is None and (estimate == 0 or (metric == "psnr"
                                                           and estimate == math.inf)):
            stop = "converged"
            break
        if passes == 1:
            rects = [full]
        else:
            rects = refine_rects(per_pixel)
            if not rects:
                stop = "converged"
                break
        # a rectangle's pixels get the next indices past any of theirs (never one twice),
        # as many as the least sampled of them has: its count doubles
        plan = []
        count = st.counts[0] + st.counts[1]
        for r in rects:
            x0, y0, w, h = r
            start = int(st.done[y0 : y0 + h, x0 : x0 + w].max())
            add = min(int(count[y0 : y0 + h, x0 : x0 + w].min()), max_n - start)
            if add > 0:
                plan.append((r, start, add))
        if not plan:
            stop = "max_samples"
            break
        if not fits(sum(w * h * add for (_, _, w, h), _, add in plan)):
            stop = "budget"
            break
        for r, start, add in plan:
            x0, y0, w, h = r
            for n in range(start, start + add):
                run(n, r)
            st.done[y0 : y0 + h, x0 : x0 + w] = start + add
        passes += 1
        t = time.perf_counter()
        a, b = st.halves()
        estimate, per_pixel = estimate_error(a, b, st.counts[0], st.counts[1], metric,
                                             img.encoding)
        est_s = time.perf_counter() - t
        emit()

    image = st.mean()
    assert first_stats is not None
    stats = dataclasses.replace(
        first_stats, width=W, height=H, samples=first, rays=stats_acc["rays"],
        render_seconds=stats_acc["render_seconds"], compile_seconds=stats_acc["compile_seconds"],
        kernel_seconds=stats_acc["kernel_seconds"], total_seconds=time.perf_counter() - t0,
        tiles=first_stats.tiles,
    ).as_dict()
    total_samples = int((st.counts[0] + st.counts[1]).sum())
    stats.update(
        passes=passes,
        samples_used=round(total_samples / (W * H), 4),
        samples_max=int((st.counts[0] + st.counts[1]).max()),
        error_metric=metric,
        # None: no estimate (one pass), or none finite (psnr of halves that agree exactly)
        error_estimate=None if passes == 1 or not math.isfinite(estimate) else estimate,
        error_target=target,
        budget_ms=img.budget_ms,
        stop_reason=stop,
        first_pass_over_budget=over_first,
        sequence="r2",
    )
    return _Result(image, stats)


@dataclass
class _Result:
    """A progressive render's image and its stats as a dict (RenderStats.as_dict plus the
    progressive keys)."""

    image: np.ndarray
    stats: dict
