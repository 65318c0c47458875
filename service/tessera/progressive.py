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
whole frame (the first estimate). Every later pass is sized from the estimate and the
target (:func:`allocate`): per :data:`BLOCK`-pixel block, the per-sample variance
``s_b^2`` (the estimated squared error of its pixels' means times their counts) gives the
mean squared error at counts ``n_b`` as ``sum(p_b s_b^2 / n_b) / P`` (error ~ 1/sqrt(n));
the pass brings each block to the fewest samples whose predicted error meets the target
divided by :data:`SAMPLE_MARGIN` (``n_b = clip(lambda s_b, current, cap)``, the allocation
that minimises the samples for a given mean squared error, with ``cap`` at most
:data:`GROWTH` times the block's count, so a noisy early estimate cannot overshoot far).
For ``rmse`` and ``psnr`` that target is exact; for ``flip`` the rmse target is the
current rmse times ``(target / estimate)^(1/k)``, ``k`` the slope of log FLIP against log
rmse between the last two passes (1 before there are two). A pass that falls short by
noise is followed by a small top-up pass, never by a doubling. The blocks a sample index
is due for are grouped into at most :data:`MAX_RECTS` rectangles (:func:`cover`); each
rectangle takes the next index past all of its pixels' samples, so pass k+1's samples of
a pixel contain pass k's, and identical requests make identical launches.

Budgets (``budget``): the next pass's time is predicted by :class:`CostModel`, a least
squares fit ``t = a + b * pixels`` over this render's launches (measured seconds per
launch and per pixel-sample), plus the last estimate's time and the encoding. A pass that
would not fit the time left (:data:`BUDGET_SAFETY` of it) is shrunk to the most samples
that fit; it stops when even a pass that lowers the error by 10% cannot fit. Without a
target a budget's passes aim at :data:`GROWTH` times the samples, shrunk the same way.
It also stops at :data:`~tessera.scene.model.MAX_PROGRESSIVE_SAMPLES` per pixel
(``max_samples``) or when the halves agree exactly (``converged``). The first pass is
always rendered, even past the budget (``first_pass_over_budget``). Each pass's
predicted and measured launch time are kept (``_Result.pass_log``) for the bench.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from . import memory
from .errors import FieldError, SceneError
from .render_result import RenderStats
from .scene.model import MAX_PROGRESSIVE_SAMPLES, Scene
from .scene.prepared import PreparedScene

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
MAX_RECTS = 4  # rectangles (launches per sample index) a refinement pass uses at most
SAMPLE_MARGIN = 1.1  # a pass aims at target mse / this: ~5% below an rmse target
GROWTH = 4  # a pass multiplies a block's samples by at most this
# A pass must be predicted to fit this share of the time left: 1 / the p90 of measured /
# predicted pass time (1.43 in `tessera bench --quality`, 256x144, quiet 2-core machine;
# at 0.8, 12 of 24 budget runs ended past budget + 10%).
BUDGET_SAFETY = 0.7
LAUNCH_S_PRIOR = 3e-4  # seconds per launch assumed until launches of two sizes are measured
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


def shifted_params(
    params: np.ndarray, dx: float, dy: float, rect: tuple[int, int, int, int] | None = None
) -> np.ndarray:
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
    return np.where(
        x <= 0.0031308,
        12.92 * x,
        1.055 * np.power(np.maximum(x, np.float32(0.0031308)), 1 / 2.4) - 0.055,
    )


def estimate_error(
    a: np.ndarray,
    b: np.ndarray,
    na: np.ndarray,
    nb: np.ndarray,
    metric: str,
    encoding: str = "srgb",
) -> tuple[float, np.ndarray]:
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


def cover(
    mask: np.ndarray, W: int, H: int, block: int = BLOCK, max_rects: int = MAX_RECTS
) -> list[tuple[int, int, int, int]]:
    """Rectangles (x0, y0, w, h) on the block grid covering the blocks of ``mask``
    (by, bx): runs of block rows, each spanning its chosen columns, the runs with the
    smallest gaps merged until at most ``max_rects`` remain."""
    rows = [r for r in range(mask.shape[0]) if mask[r].any()]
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
        cols = np.flatnonzero(mask[run].any(axis=0))
        x0, x1 = int(cols[0]) * block, min(W, (int(cols[-1]) + 1) * block)
        y0, y1 = run[0] * block, min(H, (run[-1] + 1) * block)
        rects.append((x0, y0, x1 - x0, y1 - y0))
    return rects


def _block_sum(a: np.ndarray, block: int = BLOCK) -> np.ndarray:
    H, W = a.shape
    by, bx = -(-H // block), -(-W // block)
    pad = np.zeros((by * block, bx * block))
    pad[:H, :W] = a
    return pad.reshape(by, block, bx, block).sum(axis=(1, 3))


def allocate(
    var: np.ndarray, count: np.ndarray, area: np.ndarray, mse_goal: float, cap: np.ndarray
) -> np.ndarray:
    """Per-block sample counts (integers, ``count <= n <= cap``) with the fewest samples
    ``sum(area * n)`` whose predicted mean squared error ``sum(area * var / n) / sum(area)``
    is at most ``mse_goal`` (``var``: per-sample variance of each block): ``n = clip(lambda
    * sqrt(var), count, cap)``, lambda by bisection (the Lagrange solution). Where even
    ``cap`` cannot meet it, ``cap``."""
    count = count.astype(np.float64)
    cap = np.maximum(cap.astype(np.float64), count)
    sig = np.sqrt(np.maximum(var, 0.0))
    P = float(area.sum())

    def mse(n: np.ndarray) -> float:
        return float((area * var / n).sum()) / P

    if mse(count) <= mse_goal:
        return count.astype(np.int64)
    if mse(cap) > mse_goal or not (sig > 0).any():  # only blocks with a variance gain
        return np.where(sig > 0, cap, count).astype(np.int64)
    pos = sig > 0
    lo = float((count[pos] / sig[pos]).min())
    hi = float((cap[pos] / sig[pos]).max())
    for _ in range(60):  # geometric bisection: mse(lambda) falls as lambda grows
        mid = math.sqrt(lo * hi)
        if mse(np.clip(mid * sig, count, cap)) > mse_goal:
            lo = mid
        else:
            hi = mid
        if hi <= lo * (1 + 1e-9):
            break
    return np.ceil(np.clip(hi * sig, count, cap) - 1e-9).astype(np.int64)


class CostModel:
    """Seconds per launch ``a`` and per pixel-sample ``b`` of this render, least squares
    over its launches (the first left out once there are others: it may hold the kernel's
    build or the tile callbacks). Until launches of different sizes are measured ``a`` is
    :data:`LAUNCH_S_PRIOR` (at most half a launch's mean time)."""

    def __init__(self) -> None:
        self.samples: list[tuple[int, float]] = []  # (pixels, seconds) per launch

    def add(self, pixels: int, seconds: float) -> None:
        self.samples.append((pixels, seconds))

    def coef(self) -> tuple[float, float]:
        xs = self.samples[1:] if len(self.samples) > 1 else self.samples
        if not xs:
            return 0.0, 0.0
        x = np.array([p for p, _ in xs], np.float64)
        y = np.array([t for _, t in xs], np.float64)
        mx, my = float(x.mean()), float(y.mean())
        var = float(((x - mx) ** 2).mean())
        if var > (0.05 * mx) ** 2:
            b = float(((x - mx) * (y - my)).mean()) / var
            a = my - b * mx
            if b > 0 and a >= 0:
                return a, b
        a = min(LAUNCH_S_PRIOR, 0.5 * my)
        return a, (my - a) / max(mx, 1.0)

    def predict(self, launches: int, pixel_samples: int) -> float:
        a, b = self.coef()
        return launches * a + pixel_samples * b


@dataclass
class _Plan:
    steps: list[list[tuple[int, int, int, int]]]  # per added sample index: its rectangles

    @property
    def launches(self) -> int:
        return sum(len(s) for s in self.steps)

    @property
    def pixel_samples(self) -> int:
        return sum(w * h for s in self.steps for (_, _, w, h) in s)


def plan_pass(
    target_counts: np.ndarray,
    counts: np.ndarray,
    W: int,
    H: int,
    block: int = BLOCK,
    max_rects: int = MAX_RECTS,
) -> _Plan:
    """The launches that bring each block from ``counts`` to ``target_counts`` (per block):
    step j covers the blocks that still need a (j+1)-th sample of this pass."""
    add = np.maximum(target_counts - counts, 0)
    steps: list[list[tuple[int, int, int, int]]] = []
    rects: list[tuple[int, int, int, int]] = []
    for j in range(int(add.max()) if add.size else 0):
        if j == 0 or (add == j).any():  # the set of blocks changes only where some stop
            rects = cover(add > j, W, H, block, max_rects)
        steps.append(rects)
    return _Plan(steps)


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
        return {
            "passes": self.passes,
            "samples": self.samples,
            "samples_mean": round(self.samples_mean, 4),
            "estimate": est,
            "seconds": round(self.seconds, 6),
            "metric": metric,
            "target": target,
        }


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


def render_progressive(
    engine,
    scene: Scene | PreparedScene,
    *,
    scene_dir: str | None = None,
    texture_dir: str | None = None,
    tile_size: int | None = None,
    cancel: threading.Event | None = None,
    priority: int = 0,
    timeout: float | None = None,
    t_start: float | None = None,
    on_pass=None,
    on_tile=None,
) -> _Result:
    """Render ``scene`` (with ``image.quality`` and/or ``image.budget_ms``) progressively
    on ``engine`` (its public ``compile`` and ``render_compiled``). ``t_start``: when the
    request arrived (``time.perf_counter``), from which the budget counts; ``on_pass``
    gets a :class:`Progress` after each pass (with the image so far); ``on_tile`` gets the
    tiles of the first pass's sample 0 (the classic image) as the engine's ``on_tile``
    does. The stats carry ``passes``,
    ``samples_used`` (mean per pixel), ``error_metric``/``error_estimate``/``error_target``,
    ``budget_ms`` and ``stop_reason``. A :class:`PreparedScene` renders with its own
    decoded assets. With a memory budget on the engine the whole render (its half images,
    counts and estimates) is admitted first, unless this thread runs under its caller's
    reservation (``memory.holding``)."""
    t0 = t_start if t_start is not None else time.perf_counter()
    budget = getattr(engine, "memory", None)
    wait = None if timeout is None else max(0.0, t0 + timeout - time.perf_counter())
    with memory.admit(budget, scene, wait_s=wait, cancel=cancel) as res:
        return _render_progressive(
            engine,
            scene,
            res,
            scene_dir=scene_dir,
            texture_dir=texture_dir,
            tile_size=tile_size,
            cancel=cancel,
            priority=priority,
            timeout=timeout,
            t0=t0,
            on_pass=on_pass,
            on_tile=on_tile,
        )


def _render_progressive(
    engine,
    scene: Scene | PreparedScene,
    res: memory.Reservation | None,
    *,
    scene_dir: str | None,
    texture_dir: str | None,
    tile_size: int | None,
    cancel: threading.Event | None,
    priority: int,
    timeout: float | None,
    t0: float,
    on_pass,
    on_tile,
) -> _Result:
    source = scene
    if isinstance(scene, PreparedScene):
        scene = scene.model()
    img = scene.image
    lens = getattr(scene.camera, "aperture", 0.0) or 0.0
    if lens > 0:
        raise SceneError(
            [
                FieldError(
                    "image.quality",
                    "progressive refinement does not yet take camera.aperture > 0 (depth of field)",
                )
            ]
        )
    quality = img.quality
    metric = quality.metric if quality is not None else "rmse"
    target = quality.target if quality is not None else None
    budget_s = img.budget_ms / 1000.0 if img.budget_ms is not None else None
    deadline = None if timeout is None else t0 + timeout
    cs = engine.compile(source, scene_dir=scene_dir, texture_dir=texture_dir)
    memory.scene_compiled(res, source, cs.nbytes())
    W, H = cs.width, cs.height
    st = _State(W, H)
    full = (0, 0, W, H)
    key = cs.key or f"progressive-{id(cs)}"
    stats_acc = {"rays": 0, "render_seconds": 0.0, "compile_seconds": 0.0, "kernel_seconds": 0.0}
    first_stats: RenderStats | None = None
    cost = CostModel()
    est_s = 0.0  # measured cost of one estimate
    max_n = MAX_PROGRESSIVE_SAMPLES
    by, bx = -(-H // BLOCK), -(-W // BLOCK)
    area = _block_sum(np.ones((H, W)))
    pass_log: list[dict] = []

    def run(n: int, rect: tuple[int, int, int, int]) -> None:
        nonlocal first_stats
        t = time.perf_counter()
        if n == 0 and rect == full:  # the classic 1-sample image, same camera constants
            params = cs.params.copy()
            for name in ("samples", "grid_n"):
                if name in params.dtype.names:
                    params[0][name] = 1
            same = cs.samples == 1 and cs.adaptive_threshold is None
            sub = (
                cs
                if same
                else cs.derive(f"{key}/r2/0", params=params, samples=1, adaptive_threshold=None)
            )
        else:
            dx, dy = sample_offsets(n, n + 1)[0]
            sub = cs.derive(
                f"{key}/r2/{n}/{rect}",
                params=shifted_params(cs.params, dx, dy, rect),
                width=rect[2],
                height=rect[3],
                samples=1,
                adaptive_threshold=None,
            )
        left = None if deadline is None else max(0.001, deadline - time.perf_counter())
        tiles = on_tile if n == 0 and rect == full else None
        res = engine.render_compiled(
            sub, tile_size=tile_size, cancel=cancel, priority=priority, timeout=left, on_tile=tiles
        )
        s = res.stats
        if first_stats is None:
            first_stats = s
        stats_acc["rays"] += s.rays
        stats_acc["render_seconds"] += s.render_seconds
        stats_acc["compile_seconds"] += s.compile_seconds
        stats_acc["kernel_seconds"] += s.kernel_seconds
        st.add(n, rect, res.image.astype(np.float64))
        cost.add(rect[2] * rect[3], time.perf_counter() - t)

    def run_plan(plan: _Plan) -> None:
        for rects in plan.steps:
            for r in rects:
                x0, y0, w, h = r
                n = int(st.done[y0 : y0 + h, x0 : x0 + w].max())  # past all of theirs
                if n < max_n:
                    run(n, r)
                    st.done[y0 : y0 + h, x0 : x0 + w] = n + 1

    # Pass 1: samples 0..s-1 over the whole frame (sample 0 is the classic image).
    first = max(1, img.samples)
    t_pass = time.perf_counter()
    for n in range(first):
        run(n, full)
    pass_log.append(
        {
            "pass": 1,
            "launches": first,
            "pixel_samples": first * W * H,
            "predicted_s": None,
            "measured_s": time.perf_counter() - t_pass,
        }
    )
    passes, estimate, stop = 1, math.inf, None  # inf: no estimate yet (one half image)
    per_pixel = np.full((H, W), np.inf)
    st.done[:] = first
    over_first = budget_s is not None and time.perf_counter() - t0 > budget_s
    history: list[tuple[float, float]] = []  # (estimated mse, estimate) per pass, for flip

    # Later passes refine the costly blocks (edges, mirrors, glass): their pixel-samples
    # cost more than the first pass's average. After each pass, how much the model (now
    # including that pass) still under-predicts it scales the next prediction.
    bias = [1.0]

    def predicted(plan: _Plan) -> float:
        return cost.predict(plan.launches, plan.pixel_samples) * bias[0]

    def fits(plan: _Plan) -> bool:
        if budget_s is None:
            return True
        left = budget_s - (time.perf_counter() - t0) - est_s - W * H * ENCODE_S_PER_PIXEL
        return predicted(plan) <= BUDGET_SAFETY * left

    def emit() -> None:
        if on_pass is not None:
            n = st.counts[0] + st.counts[1]
            on_pass(
                Progress(
                    passes,
                    int(n.max()),
                    float(n.mean()),
                    estimate,
                    time.perf_counter() - t0,
                    st.mean(),
                )
            )

    def mse_goal(mse_now: float) -> float:
        """The mean squared error (8-bit values) the next pass aims at."""
        if target is None:  # a budget alone: as far as a pass may grow
            return mse_now / GROWTH
        if metric == "rmse":
            goal = target * target
        elif metric == "psnr":
            goal = 10.0 ** (-target / 10.0)
        else:  # flip ~ rmse^k, k measured between the last two passes (1 before)
            k = 1.0
            if len(history) >= 2:
                (m0, e0), (m1, e1) = history[-2], history[-1]
                if m0 > 0 and m1 > 0 and e0 > 0 and e1 > 0 and abs(math.log(m1 / m0)) > 0.1:
                    k = min(1.5, max(0.5, math.log(e1 / e0) / (0.5 * math.log(m1 / m0))))
            goal = mse_now * (target / estimate) ** (2.0 / k) if estimate > 0 else mse_now
        return min(goal / SAMPLE_MARGIN, mse_now)

    emit()
    if over_first:
        stop = "budget"
    while stop is None:
        known = passes > 1
        if known and target is not None and _met(metric, estimate, target):
            stop = "target"
            break
        if (
            known
            and target is None
            and (estimate == 0 or (metric == "psnr" and estimate == math.inf))
        ):
            stop = "converged"
            break
        count = st.counts[0] + st.counts[1]
        counts_b = count[::BLOCK, ::BLOCK][:by, :bx].astype(np.int64)  # uniform per block
        if passes == 1:  # as many again over the whole frame: the first estimate
            plan = plan_pass(np.minimum(2 * counts_b, max_n), counts_b, W, H)
        else:
            var = _block_sum(per_pixel * count) / area  # per-sample variance per block
            mse_now = float((area * var / counts_b).sum() / area.sum())
            cap = np.minimum(counts_b * GROWTH, max_n)
            goal = mse_goal(mse_now)
            plan = plan_pass(allocate(var, counts_b, area, goal, cap), counts_b, W, H)
            if plan.launches and not fits(plan):
                # the most samples that fit: bisect the goal between it and a 10% gain
                lo, hi = goal, 0.9 * mse_now  # lo: more samples
                small = plan_pass(allocate(var, counts_b, area, hi, cap), counts_b, W, H)
                if not small.launches or not fits(small):
                    stop = "budget"
                    break
                plan = small
                for _ in range(12):
                    mid = math.sqrt(lo * hi)
                    trial = plan_pass(allocate(var, counts_b, area, mid, cap), counts_b, W, H)
                    if fits(trial):
                        plan, hi = trial, mid
                    else:
                        lo = mid
        if not plan.launches:
            stop = "max_samples" if (count >= max_n).any() or passes == 1 else "converged"
            break
        if passes == 1 and not fits(plan):
            stop = "budget"
            break
        guess = predicted(plan)
        t_pass = time.perf_counter()
        before = int(count.sum())
        run_plan(plan)
        count = st.counts[0] + st.counts[1]
        if int(count.sum()) == before:  # every index of the sequence used
            stop = "max_samples"
            break
        measured = time.perf_counter() - t_pass
        pass_log.append(
            {
                "pass": passes + 1,
                "launches": plan.launches,
                "pixel_samples": plan.pixel_samples,
                "predicted_s": guess,
                "measured_s": measured,
            }
        )
        model = cost.predict(plan.launches, plan.pixel_samples)
        if model > 0:
            bias[0] = min(3.0, max(1.0, measured / model))
        passes += 1
        t = time.perf_counter()
        a, b = st.halves()
        estimate, per_pixel = estimate_error(a, b, st.counts[0], st.counts[1], metric, img.encoding)
        est_s = time.perf_counter() - t
        history.append((float(per_pixel.mean()), estimate))
        emit()

    image = st.mean()
    assert first_stats is not None
    stats = dataclasses.replace(
        first_stats,
        width=W,
        height=H,
        samples=first,
        rays=stats_acc["rays"],
        render_seconds=stats_acc["render_seconds"],
        compile_seconds=stats_acc["compile_seconds"],
        kernel_seconds=stats_acc["kernel_seconds"],
        total_seconds=time.perf_counter() - t0,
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
    return _Result(image, stats, pass_log)


@dataclass
class _Result:
    """A progressive render's image and its stats as a dict (RenderStats.as_dict plus the
    progressive keys)."""

    image: np.ndarray
    stats: dict
    # per pass: launches, pixel_samples, predicted_s (the cost model's launch time, None
    # for the first pass) and measured_s (its launches' wall time)
    pass_log: list[dict] = field(default_factory=list)
