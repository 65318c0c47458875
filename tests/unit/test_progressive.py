"""tessera.progressive: the nested sample sequence, the passes, the camera shift, the
error estimate against the float64 reference, and the new scene fields' validation."""

from __future__ import annotations

import ast
import dataclasses
import math

import numpy as np
import pytest
from tessera import progressive as P
from tessera.bench import error_metrics
from tessera.cli.render import apply_overrides
from tessera.engine import compile_with_assets
from tessera.errors import SceneError
from tessera.examples import load_example
from tessera.render_result import RenderResult, RenderStats
from tessera.scene import parse_scene
from tessera.scene.model import Quality


def with_image(scene, **update):
    return scene.model_copy(update={"image": scene.image.model_copy(update=update)})


# --------------------------------------------------------------------------- the sequence


def test_sample_offsets_are_one_nested_sequence():
    all_ = P.sample_offsets(0, 256)
    assert np.array_equal(all_[0], [0.0, 0.0])  # sample 0: the pixel centre
    for n in (1, 2, 5, 64):
        assert np.array_equal(P.sample_offsets(0, n), all_[:n])
        assert np.array_equal(P.sample_offsets(n, 256), all_[n:])
    assert ((all_ >= -0.5) & (all_ < 0.5)).all()
    assert len({tuple(p) for p in all_}) == 256
    # low discrepancy: the first 64 fill every cell of a 4 x 4 grid of the pixel 2-6 times
    cells = np.floor((all_[:64] + 0.5) * 4).astype(int)
    counts = np.bincount(cells[:, 0] * 4 + cells[:, 1], minlength=16)
    assert counts.min() >= 2 and counts.max() <= 6


class FakeEngine:
    """compile() is the real host compile; render_compiled() records which samples of
    which rectangle it was asked for and returns a converging pattern: left half of the
    image the sample's x position, right half a constant (nothing to refine)."""

    def __init__(self):
        self.calls: list[tuple[int, tuple]] = []

    def compile(self, scene, **_):
        return compile_with_assets(scene)

    def render_compiled(self, cs, **_):
        q = cs.params[0]
        if "/r2/" in cs.key:
            n, _, rect = cs.key.split("/r2/")[1].partition("/")
            n, rect = int(n), ast.literal_eval(rect) if rect else (0, 0, cs.width, cs.height)
        else:
            n, rect = 0, (0, 0, cs.width, cs.height)
        self.calls.append((n, rect))
        x0, _, w, h = rect
        assert (int(q["width"]), int(q["height"])) == (w, h)
        full_w = 96
        img = np.full((h, w, 3), 0.25, np.float32)
        left = (np.arange(x0, x0 + w) < full_w // 2)[None, :, None]
        img = np.where(left, np.float32(P.sample_offsets(n, n + 1)[0, 0] + 0.5) * 0.5, img)
        return RenderResult(
            img.astype(np.float32), RenderStats(width=w, height=h, samples=1, rays=w * h)
        )


def _scene():
    return apply_overrides(load_example("bench"), {"width": 96, "height": 64})


def _per_pixel_samples(calls, h, w):
    seen = [[[] for _ in range(w)] for _ in range(h)]
    for n, (x0, y0, cw, ch) in calls:
        for y in range(y0, y0 + ch):
            for x in range(x0, x0 + cw):
                seen[y][x].append(n)
    return seen


def test_passes_refine_without_repeating_a_sample_and_are_deterministic():
    scene = with_image(_scene(), quality=Quality(metric="rmse", target=0.002))
    e1, e2 = FakeEngine(), FakeEngine()
    passes: list[P.Progress] = []
    r1 = P.render_progressive(e1, scene, on_pass=passes.append)
    r2 = P.render_progressive(e2, scene)
    assert e1.calls == e2.calls and np.array_equal(r1.image, r2.image)  # deterministic
    assert r1.stats["stop_reason"] == "target" and r1.stats["error_estimate"] <= 0.002
    seen = _per_pixel_samples(e1.calls, 64, 96)
    for row in seen:
        for idx in row:
            assert len(idx) == len(set(idx))  # no sample position twice
            assert idx[0] == 0  # the centre first
    # the converged right half got only the first two passes (2 samples), the left more
    assert all(len(seen[y][x]) == 2 for y in range(64) for x in range(64, 96))
    assert min(len(seen[y][x]) for y in range(64) for x in range(48)) > 2
    # each pass's per-pixel sample sets contain the previous pass's: counts only grow,
    # and the estimate reported per pass falls
    assert [p.passes for p in passes] == list(range(1, len(passes) + 1))
    assert all(b.samples_mean > a.samples_mean for a, b in zip(passes, passes[1:], strict=False))
    ests = [p.estimate for p in passes[1:]]
    assert ests[-1] < ests[0]


def test_budget_that_cannot_fit_one_pass_returns_the_first_pass_and_says_so():
    scene = with_image(_scene(), budget_ms=1e-6)
    eng = FakeEngine()
    r = P.render_progressive(eng, scene)
    assert eng.calls == [(0, (0, 0, 96, 64))]
    assert r.stats["passes"] == 1 and r.stats["stop_reason"] == "budget"
    assert r.stats["first_pass_over_budget"] is True and r.stats["error_estimate"] is None


def test_max_samples_stops_it():
    scene = with_image(_scene(), quality=Quality(metric="psnr", target=100))
    eng = FakeEngine()
    r = P.render_progressive(eng, scene)
    assert r.stats["stop_reason"] in ("max_samples", "target")
    assert r.stats["samples_max"] <= P.MAX_PROGRESSIVE_SAMPLES


# --------------------------------------------------------------------------- the camera shift


@pytest.fixture(scope="module")
def engine():
    from tessera.engine import default_engine

    return default_engine()


def test_first_pass_is_the_classic_one_sample_image(engine):
    from tessera.render import render

    scene = apply_overrides(load_example("showcase"), {"width": 64, "height": 36})
    r = P.render_progressive(engine, with_image(scene, budget_ms=1e-6))
    assert np.array_equal(r.image, render(scene).image)  # bit for bit


def test_shifted_camera_traces_the_neighbouring_pixels(engine):
    """Moving every ray by exactly one pixel (analytic: the image moves by one pixel), and
    a rectangle of the image, give the full frame's pixels."""
    scene = apply_overrides(load_example("showcase"), {"width": 64, "height": 36})
    cs = engine.compile(scene)
    full = engine.render_compiled(cs).image
    one = dataclasses.replace(cs, params=P.shifted_params(cs.params, 1.0, 1.0), key=cs.key + "/t1")
    moved = engine.render_compiled(one).image
    assert np.abs(moved[:-1, :-1] - full[1:, 1:]).max() < 1e-3
    rect = (16, 8, 40, 20)
    sub = dataclasses.replace(
        cs,
        params=P.shifted_params(cs.params, 0.0, 0.0, rect),
        width=40,
        height=20,
        key=cs.key + "/t2",
    )
    crop = engine.render_compiled(sub).image
    assert np.abs(crop - full[8:28, 16:56]).max() < 1e-3


# --------------------------------------------------------------------------- the estimate


def test_error_estimate_tracks_the_true_error_against_the_reference(engine):
    """Estimated RMSE against the RMSE to the float64 reference at 64 samples, on three
    shipped scenes and three targets each: correlated (log-log) and within a factor 2."""
    from tessera.reference import render_reference

    est, true = [], []
    for name in ("showcase", "bench", "thin"):
        scene = apply_overrides(load_example(name), {"width": 64, "height": 36})
        ref = render_reference(apply_overrides(scene, {"samples": 64}))
        for target in (0.03, 0.01, 0.004):
            r = P.render_progressive(
                engine, with_image(scene, quality=Quality(metric="rmse", target=target))
            )
            est.append(r.stats["error_estimate"])
            true.append(error_metrics(r.image, ref, flip=False)["rmse"])
    le, lt = np.log(est), np.log(true)
    assert np.corrcoef(le, lt)[0, 1] > 0.8
    ratio = np.asarray(true) / np.asarray(est)
    assert ratio.max() < 2.0 and ratio.min() > 0.5, ratio


def test_flip_estimate_tracks_the_true_flip_against_the_reference(engine):
    """Estimated FLIP against the mean FLIP to the float64 reference at 64 samples, on
    three shipped scenes and three targets each: correlated and within a factor 1.5 either
    way. (Half of FLIP(A, B), the earlier estimate, fell to 0.59 of the true FLIP here.)"""
    from tessera.reference import render_reference

    est, true = [], []
    for name in ("showcase", "bench", "thin"):
        scene = apply_overrides(load_example(name), {"width": 64, "height": 36})
        ref = render_reference(apply_overrides(scene, {"samples": 64}))
        for target in (0.04, 0.02, 0.012):
            r = P.render_progressive(
                engine, with_image(scene, quality=Quality(metric="flip", target=target))
            )
            est.append(r.stats["error_estimate"])
            true.append(error_metrics(r.image, ref, scene.image.encoding)["flip"])
    assert np.corrcoef(np.log(est), np.log(true))[0, 1] > 0.9
    ratio = np.asarray(true) / np.asarray(est)
    assert ratio.max() < 1.5 and ratio.min() > 1 / 1.5, ratio


def test_flip_estimate_of_known_halves_is_flip_of_the_mean_against_mean_plus_minus_d():
    """Equal counts: M = (A + B) / 2 and D = (A - B) / 2, so M + D = A and M - D = B: the
    estimate is the mean of FLIP(A, M) and FLIP(B, M) (FLIP itself from flip_evaluator)."""
    from tessera.bench import flip_error

    rng = np.random.default_rng(5)
    a = rng.uniform(0.2, 0.8, (24, 32, 3))
    b = np.clip(a + rng.normal(0, 0.05, a.shape), 0, 1)
    n = np.full((24, 32), 3, np.int64)
    m = ((a + b) / 2).astype(np.float32)
    want = 0.5 * (flip_error(a.astype(np.float32), m)[0] + flip_error(b.astype(np.float32), m)[0])
    assert P.estimate_error(a, b, n, n, "flip")[0] == pytest.approx(want, rel=1e-5)


def test_estimate_of_identical_halves_is_zero_and_of_known_halves_exact():
    a = np.full((4, 4, 3), 0.5)
    n = np.ones((4, 4), np.int64)
    assert P.estimate_error(a, a, n, n, "rmse", "linear")[0] == 0.0
    assert P.estimate_error(a, a, n, n, "psnr", "linear")[0] == math.inf
    b = a + 0.1  # linear encoding: (A - B)^2 * 1 * 1 / 2^2 = 0.0025
    rmse, per = P.estimate_error(a, b, n, n, "rmse", "linear")
    assert rmse == pytest.approx(0.05) and np.allclose(per, 0.0025)
    assert P.estimate_error(a, b, n, n, "psnr", "linear")[0] == pytest.approx(
        10 * math.log10(1 / 0.0025)
    )
    # a pixel with only one half: unknown
    assert P.estimate_error(a, b, n, n * 0, "rmse", "linear")[0] == math.inf


# --------------------------------------------------------------------------- validation

BASE = {"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]}, "image": {"width": 8, "height": 8}}


@pytest.mark.parametrize(
    "image,path,rule",
    [
        (
            {"quality": {"metric": "ssim", "target": 0.1}},
            "image.quality.metric",
            "'flip', 'psnr' or 'rmse'",
        ),
        ({"quality": {"metric": "flip", "target": 0}}, "image.quality.target", "greater than 0"),
        ({"quality": {"metric": "rmse", "target": 1.5}}, "image.quality", "must be in (0, 1]"),
        ({"quality": {"metric": "psnr", "target": 120}}, "image.quality", "at most 100 dB"),
        ({"quality": {"metric": "psnr"}}, "image.quality.target", "required"),
        ({"quality": {"metric": "psnr", "target": 30, "x": 1}}, "image.quality.x", "unknown key"),
        ({"budget_ms": 0}, "image.budget_ms", "greater than 0"),
        ({"budget_ms": "fast"}, "image.budget_ms", "number"),
        (
            {"budget_ms": 100, "adaptive": {"threshold": 0.1, "max_samples": 4}},
            "image",
            "adaptive cannot be combined with quality or budget_ms",
        ),
    ],
)
def test_new_fields_are_validated(image, path, rule):
    data = {**BASE, "image": {**BASE["image"], **image}}
    with pytest.raises(SceneError) as e:
        parse_scene(data)
    assert any(err.path == path and rule in err.message for err in e.value.errors), e.value.errors


def test_new_fields_leave_old_scenes_hash_alone():
    from tessera.scene.prepared import canonical_json

    plain = canonical_json(parse_scene(BASE))
    assert "quality" not in plain and "budget_ms" not in plain
    q = parse_scene(
        {
            **BASE,
            "image": {
                **BASE["image"],
                "quality": {"metric": "flip", "target": 0.01},
                "budget_ms": 50,
            },
        }
    )
    assert q.image.quality.metric == "flip" and q.image.budget_ms == 50
    assert canonical_json(q) != plain


# --------------------------------------------------------------------------- pass sizing


class NoiseEngine(FakeEngine):
    """Independent noise of known variance: sample n of pixel (x, y) is 0.3 + 0.4 u, u the
    (x, y) entry of a uniform field drawn from seed n (deterministic), on the two left
    blocks (x < 64); the right block is a constant 0.25. The per-sample variance on the
    left is 0.16 / 12, the converged image 0.5 / 0.25."""

    W, H, SPLIT = 96, 64, 64

    def render_compiled(self, cs, **kw):
        super().render_compiled(cs, **kw)  # records (n, rect)
        n, (x0, y0, w, h) = self.calls[-1]
        u = np.random.default_rng(n).random((self.H, self.W))[y0 : y0 + h, x0 : x0 + w]
        left = (np.arange(x0, x0 + w) < self.SPLIT)[None, :]
        img = np.where(left, 0.3 + 0.4 * u, 0.25).astype(np.float32)
        return RenderResult(
            np.repeat(img[..., None], 3, axis=2),
            RenderStats(width=w, height=h, samples=1, rays=w * h),
        )


def test_samples_are_sized_from_the_estimate_not_doubled():
    """rmse target 0.0162 on linear values: the fewest samples are n on the left two thirds
    of the frame with (2/3) var / n <= target^2, n = 34 (2 on the right: the first two
    passes), 23.3 per pixel on average. Doubling the refined blocks gives 64 there (43.3
    per pixel, 1.86x); the sized passes stay within 1.5x, meet the estimate and the true
    error is near the target (the converged image is known)."""
    target = 0.0162
    scene = with_image(_scene(), quality=Quality(metric="rmse", target=target), encoding="linear")
    var = 0.16 / 12
    n_left = math.ceil((2 / 3) * var / target**2)
    fewest = (2 * n_left + 2) / 3
    eng = NoiseEngine()
    r = P.render_progressive(eng, scene)
    assert r.stats["stop_reason"] == "target" and r.stats["error_estimate"] <= target
    assert r.stats["samples_used"] <= 1.5 * fewest, (r.stats["samples_used"], fewest)
    assert r.stats["samples_used"] >= 0.8 * fewest  # not met by luck with too few
    truth = np.where(np.arange(96) < 64, 0.5, 0.25)[None, :, None]
    true_rmse = float(np.sqrt(((r.image - truth) ** 2).mean()))
    assert true_rmse <= 1.15 * target, true_rmse
    # the right block (no variance) kept its first two samples
    seen = _per_pixel_samples(eng.calls, 64, 96)
    assert all(len(seen[y][x]) == 2 for y in range(64) for x in range(64, 96))
    # identical requests: identical launches and bits
    eng2 = NoiseEngine()
    r2 = P.render_progressive(eng2, scene)
    assert eng.calls == eng2.calls and np.array_equal(r.image, r2.image)


def test_allocate_is_the_fewest_samples_for_the_goal():
    var = np.array([[4.0, 1.0, 0.0]])
    area = np.array([[10.0, 10.0, 10.0]])
    count = np.array([[2, 2, 2]])
    cap = np.array([[1024, 1024, 1024]])
    n = P.allocate(var, count, area, 0.05, cap)
    mse = float((area * var / n).sum() / area.sum())
    assert mse <= 0.05 and n[0, 2] == 2  # no variance: nothing added
    assert n[0, 0] / n[0, 1] == pytest.approx(2.0, rel=0.1)  # n ~ sigma (Lagrange)
    # one sample fewer anywhere misses the goal: it is the fewest of this form
    for i in (0, 1):
        m = n.copy()
        m[0, i] -= 1
        assert float((area * var / m).sum() / area.sum()) > 0.05 * 0.97
    # met already: unchanged; unreachable: the cap
    assert np.array_equal(P.allocate(var, count, area, 10.0, cap), count)
    capped = P.allocate(var, count, area, 1e-9, np.array([[8, 8, 8]]))
    assert capped.tolist() == [[8, 8, 2]]


def test_plan_launches_cover_each_block_as_often_as_it_needs():
    counts = np.array([[2, 2, 2], [2, 2, 2]])
    want = np.array([[5, 2, 3], [2, 2, 9]])
    plan = P.plan_pass(want, counts, 96, 40)
    got = np.zeros((40, 96), int)
    for rects in plan.steps:
        assert len(rects) <= P.MAX_RECTS
        for x0, y0, w, h in rects:
            got[y0 : y0 + h, x0 : x0 + w] += 1
    blocks = got[::32, ::32]
    assert (blocks >= want - counts).all()  # every block gets what it needs
    assert len(plan.steps) == 7 and plan.pixel_samples == got.sum()


def test_cost_model_separates_launch_and_pixel_cost():
    m = P.CostModel()
    m.add(5000, 1.0)  # the first launch (a build, tile callbacks) is left out
    for px in (1000, 4000, 1000, 8000):
        m.add(px, 2e-4 + px * 1e-7)
    a, b = m.coef()
    assert a == pytest.approx(2e-4) and b == pytest.approx(1e-7)
    assert m.predict(3, 2000) == pytest.approx(3 * 2e-4 + 2000 * 1e-7)
    one = P.CostModel()
    one.add(1000, 1e-3)  # one size only: the prior launch cost, the rest per pixel
    assert one.coef() == pytest.approx((P.LAUNCH_S_PRIOR, (1e-3 - P.LAUNCH_S_PRIOR) / 1000))


def test_pass_log_records_prediction_and_measurement():
    scene = with_image(_scene(), quality=Quality(metric="rmse", target=0.0162), encoding="linear")
    r = P.render_progressive(NoiseEngine(), scene)
    log = r.pass_log
    assert [p["pass"] for p in log] == list(range(1, r.stats["passes"] + 1))
    assert log[0]["predicted_s"] is None
    assert all(p["predicted_s"] > 0 and p["measured_s"] > 0 for p in log[1:])
    total = sum(p["pixel_samples"] for p in log)
    assert total == round(r.stats["samples_used"] * 96 * 64)


def test_budget_passes_fit_the_budget_on_a_known_clock(monkeypatch):
    """A clock that advances only in launches (1 ms + 1 us per pixel): the cost model then
    predicts exactly, so the passes fill the budget without passing it, the last one
    shrunk to what fits (no wall-clock assertion: the clock is the test's)."""
    now = [0.0]
    monkeypatch.setattr(P.time, "perf_counter", lambda: now[0])

    class Clocked(NoiseEngine):
        def render_compiled(self, cs, **kw):
            r = super().render_compiled(cs, **kw)
            now[0] += 1e-3 + r.image.shape[0] * r.image.shape[1] * 1e-6
            return r

    budget_ms = 200.0
    scene = with_image(_scene(), budget_ms=budget_ms, encoding="linear")
    r = P.render_progressive(Clocked(), scene, t_start=0.0)
    assert r.stats["stop_reason"] == "budget" and r.stats["passes"] >= 3
    assert now[0] <= budget_ms / 1000  # never past the budget
    # most of it used, the last passes shrunk to fit (doubling stopped at 0.84 of it here)
    assert now[0] >= 0.9 * budget_ms / 1000
    # passes 2 and 3 are predicted from full-frame launches only (the prior launch cost);
    # from pass 4 on launches of two sizes are measured and the prediction is exact
    assert len(r.pass_log) >= 4
    for p in r.pass_log[3:]:
        assert p["predicted_s"] == pytest.approx(p["measured_s"], rel=1e-6)


def test_budget_keeps_the_safety_share_when_passes_cost_more_than_predicted(monkeypatch):
    """The stop rule fits a pass into BUDGET_SAFETY of the time left, not all of it:
    measured passes run up to 1/BUDGET_SAFETY times their prediction (another process
    takes a core, refined blocks cost more). Here every launch after the first costs 1.3x
    the first one, and the budget leaves the second pass 1/0.85 of its prediction: within
    0.7 of the time left it does not fit, so the render stops inside its budget; a rule
    that fitted it to the whole time left would start it and end past the budget."""
    now = [0.0]
    launches = [0]
    monkeypatch.setattr(P.time, "perf_counter", lambda: now[0])
    first_cost = 1e-3 + 96 * 64 * 1e-6  # the one launch of pass 1 (1 spp, full frame)

    class Slowing(NoiseEngine):
        def render_compiled(self, cs, **kw):
            r = super().render_compiled(cs, **kw)
            pixels = r.image.shape[0] * r.image.shape[1]
            slow = 1.0 if launches[0] == 0 else 1.3
            launches[0] += 1
            now[0] += (1e-3 + pixels * 1e-6) * slow
            return r

    left = first_cost / 0.85  # the second pass is predicted at 0.85 of the time left
    budget_s = first_cost + left + 96 * 64 * P.ENCODE_S_PER_PIXEL
    scene = with_image(_scene(), budget_ms=budget_s * 1000, encoding="linear")
    r = P.render_progressive(Slowing(), scene, t_start=0.0)
    assert now[0] <= budget_s, f"ended {now[0] * 1e3:.2f} ms into a {budget_s * 1e3:.2f} ms budget"
    assert r.stats["stop_reason"] == "budget"
    assert r.stats["passes"] == 1 and launches[0] == 1
    assert P.BUDGET_SAFETY < 0.85  # what the arrangement relies on
