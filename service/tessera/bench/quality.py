"""``tessera bench --quality``: do quality targets and time budgets deliver what they say?

For each shipped bench scene (:data:`tessera.bench.SCENES`):

* the *truth* is the float64 reference renderer at the scene's truth samples (64, 16 for
  ``many`` and ``glass_tir``, as ``tessera bench``; fewer in ``--quick``), cached on disk;
* **targets**: 3 per metric, relative to the scene's own 1-sample error against the truth
  (rmse and flip: 1/2, 1/3 and 1/4 of it; psnr: +3, +6 and +9 dB), so every target is
  above the truth's own noise and reachable on every scene. Each is one progressive
  render (``image.quality``) on the OpenCL engine: its true error against the truth, the
  estimate it stopped on, the mean samples per pixel it used, its wall time (PNG
  encoding included) and why it stopped;
* **the sweep**: the same nested R2 samples, uniformly over the whole frame, 1, 2, ...
  (every count up to 16, then steps of about 25%) up to :data:`SWEEP_MAX`; the fewest
  uniform samples whose true error meets each target, to compare with what the
  progressive render used;
* **budgets** of 50, 200 and 1000 ms (``image.budget_ms``, no target): the error reached
  in each metric and the wall time used (from the call to the encoded PNG);
* **determinism**: the first target's request rendered twice, compared bit for bit;
* **the cost model**: every pass after the first of every run above, the launch time
  :class:`tessera.progressive.CostModel` predicted for it (what the budget's stop rule
  and the pass sizing act on) against the measured time of its launches: measured /
  predicted (min, median, 90th percentile, max) and how many ran over 1.25x the
  prediction (the direction that overruns a budget).

The goals are the issue's: achieved error within the target in at least 90% of (scene,
target) pairs, samples within 1.5x of the sweep's fewest, wall time within budget + 10%
in at least 95% of budget requests. Never asserted here (CI runs ``--quick`` to see that
it works); the Markdown table states them with what was measured.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["QualityConfig", "markdown", "run_quality_bench"]

BUDGETS_MS = (50.0, 200.0, 1000.0)
RELATIVE_TARGETS = {"rmse": (1 / 2, 1 / 3, 1 / 4), "flip": (1 / 2, 1 / 3, 1 / 4)}
PSNR_GAINS_DB = (3.0, 6.0, 9.0)
SWEEP_MAX = 1024
GOALS = {"met_fraction": 0.90, "samples_ratio": 1.5, "budget_slack": 0.10, "budget_fraction": 0.95}
COST_OVER = 1.25  # a pass measured above this times its prediction counts as under-predicted


@dataclass(frozen=True)
class QualityConfig:
    """What to run; :meth:`preset` gives the full and quick presets."""

    out: Path
    quick: bool = False
    scenes: tuple[str, ...] | None = None
    width: int = 256
    height: int = 144
    truth_samples: int = 64  # scenes with their own truth samples (SceneSpec) keep theirs
    sweep_max: int = SWEEP_MAX
    budgets_ms: tuple[float, ...] = BUDGETS_MS
    jobs: int = 0
    log: Callable[[str], None] | None = None

    @classmethod
    def preset(cls, out: str | Path, *, quick: bool, **overrides: Any) -> QualityConfig:
        """Full (the lead's quiet machine) or quick (small images, to see that it works)."""
        base = (
            cls(Path(out), quick=True, width=64, height=36, truth_samples=16, sweep_max=256)
            if quick
            else cls(Path(out))
        )
        return replace(base, **{k: v for k, v in overrides.items() if v is not None})


def _met(metric: str, value: float | None, target: float) -> bool:
    if value is None:  # psnr of identical images: infinitely good
        return metric == "psnr"
    return value >= target if metric == "psnr" else value <= target


def targets_for(first: dict[str, Any]) -> dict[str, list[float]]:
    """The 3 targets per metric from the scene's 1-sample errors ``first`` (rmse, psnr,
    flip against the truth)."""
    out: dict[str, list[float]] = {}
    for metric, scales in RELATIVE_TARGETS.items():
        if first[metric]:  # a scene exact at 1 sample has nothing to refine in this metric
            out[metric] = [float(f"{first[metric] * s:.3g}") for s in scales]
    if first["psnr"] is not None:
        out["psnr"] = [min(100.0, round(first["psnr"] + g, 1)) for g in PSNR_GAINS_DB]
    return out


def sweep_counts(limit: int) -> list[int]:
    """Uniform sample counts the sweep measures: 1..16, then steps of about 25%."""
    counts = list(range(1, min(16, limit) + 1))
    n = 16
    while n < limit:
        n = min(limit, int(n * 1.25))
        counts.append(n)
    return counts


def uniform_errors(
    engine,
    cs,
    truth: np.ndarray,
    encoding: str,
    counts: list[int],
    stop: Callable[[dict[str, Any]], bool],
) -> list[dict[str, Any]]:
    """True errors of the mean of samples 0..N-1 (the progressive sequence, every pixel)
    at each N of ``counts``; stops early once ``stop(errors)`` says every target is met."""
    import dataclasses

    from ..progressive import sample_offsets, shifted_params
    from .metrics import error_metrics

    acc = np.zeros((cs.height, cs.width, 3))
    rows: list[dict[str, Any]] = []
    want = set(counts)
    for n in range(max(counts)):
        dx, dy = sample_offsets(n, n + 1)[0]
        sub = dataclasses.replace(
            cs,
            params=shifted_params(cs.params, dx, dy),
            samples=1,
            adaptive_threshold=None,
            key=f"{cs.key}/sweep/{n}",
        )
        acc += engine.render_compiled(sub).image
        if n + 1 in want:
            e = error_metrics((acc / (n + 1)).astype(np.float32), truth, encoding)
            rows.append({"samples": n + 1, "rmse": e["rmse"], "psnr": e["psnr"], "flip": e["flip"]})
            if stop(rows[-1]):
                break
    return rows


def _fewest(rows: list[dict[str, Any]], metric: str, target: float) -> int | None:
    for r in rows:
        if _met(metric, r[metric], target):
            return r["samples"]
    return None


def _timed(engine, scene, scene_dir: str | None, encoding: str) -> tuple[Any, float]:
    """A progressive render and its PNG; (result, wall seconds from the call to the bytes)."""
    from ..jobs.results import encode_result
    from ..progressive import render_progressive

    t0 = time.perf_counter()
    r = render_progressive(engine, scene, scene_dir=scene_dir, t_start=t0)
    encode_result(r.image, "png", encoding, r.stats, scene=scene)
    return r, time.perf_counter() - t0


def run_quality_bench(cfg: QualityConfig) -> dict[str, Any]:
    """Run it; write ``quality.json`` and ``quality.md`` under ``cfg.out``; the report."""
    from ..engine import default_engine
    from ..scene.model import Quality
    from .config import chosen_specs, example_scene, sized_scene
    from .metrics import error_metrics
    from .refcache import ReferenceCache

    log = cfg.log or (lambda s: None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    specs = chosen_specs(cfg.scenes)
    engine = default_engine()
    refs = ReferenceCache(out / "reference-cache")
    prepared = []
    for spec in specs:
        scene, scene_dir = example_scene(spec.name)
        w = max(8, int(round(cfg.width * spec.size_scale)))
        h = max(8, int(round(cfg.height * spec.size_scale)))
        scene = sized_scene(scene, w, h, samples=1)
        ts = spec.truth_samples if spec.truth_samples is not None else cfg.truth_samples
        if cfg.quick:
            ts = min(ts, cfg.truth_samples)
        prepared.append((spec, scene, scene_dir, ts, refs.want(scene, ts, scene_dir)))
    log(f"quality bench: {len(prepared)} scene(s); truth references")
    refs.render_missing(cfg.jobs, log)

    def with_image(scene, **upd):
        return scene.model_copy(update={"image": scene.image.model_copy(update=upd)})

    scenes_out = []
    for spec, scene, scene_dir, ts, ref_path in prepared:
        truth = refs.load(ref_path)
        enc = scene.image.encoding
        cs = engine.compile(scene, scene_dir=scene_dir)
        engine.render_compiled(cs)  # builds (or loads) the kernel variant: not timed below
        first = error_metrics(engine.render_compiled(cs).image, truth, enc)
        tg = targets_for(first)
        log(
            f"{spec.name} {scene.image.width}x{scene.image.height}, truth {ts} spp: 1-sample "
            f"rmse {first['rmse']:.4g}, psnr {first['psnr']:.1f}, flip {first['flip']:.4g}"
        )

        def all_met(row: dict[str, Any], tg=tg) -> bool:
            return all(_met(m, row[m], t) for m, ts_ in tg.items() for t in ts_)

        sweep = uniform_errors(engine, cs, truth, enc, sweep_counts(cfg.sweep_max), all_met)
        runs = []
        for metric, ts_ in tg.items():
            for target in ts_:
                sc = with_image(scene, quality=Quality(metric=metric, target=target))
                r, wall = _timed(engine, sc, scene_dir, enc)
                e = error_metrics(r.image, truth, enc)
                fewest = _fewest(sweep, metric, target)
                used = r.stats["samples_used"]
                runs.append(
                    {
                        "metric": metric,
                        "target": target,
                        "achieved": e[metric],
                        "met": _met(metric, e[metric], target),
                        "estimate": r.stats["error_estimate"],
                        "samples_used": used,
                        "samples_max": r.stats["samples_max"],
                        "fewest_uniform": fewest,
                        "samples_ratio": None if fewest is None else used / fewest,
                        "passes": r.stats["passes"],
                        "stop_reason": r.stats["stop_reason"],
                        "wall_ms": wall * 1000.0,
                        "pass_times": pass_times(r),
                    }
                )
                log(
                    f"  {metric}={target:g}: achieved {e[metric]:.4g} "
                    f"({'met' if runs[-1]['met'] else 'MISSED'}), estimate "
                    f"{r.stats['error_estimate']}, {used:.2f} spp (sweep: {fewest}), "
                    f"{wall * 1000:.0f} ms, {r.stats['stop_reason']}"
                )
        m0, t0_ = next(iter(tg.items()))
        sc = with_image(scene, quality=Quality(metric=m0, target=t0_[0]))
        a, _ = _timed(engine, sc, scene_dir, enc)
        b, _ = _timed(engine, sc, scene_dir, enc)
        identical = bool(np.array_equal(a.image, b.image))
        budgets = []
        for ms in cfg.budgets_ms:
            r, wall = _timed(engine, with_image(scene, budget_ms=ms), scene_dir, enc)
            e = error_metrics(r.image, truth, enc)
            budgets.append(
                {
                    "budget_ms": ms,
                    "wall_ms": wall * 1000.0,
                    "within": wall * 1000.0 <= ms * (1 + GOALS["budget_slack"]),
                    "rmse": e["rmse"],
                    "psnr": e["psnr"],
                    "flip": e["flip"],
                    "samples_used": r.stats["samples_used"],
                    "passes": r.stats["passes"],
                    "stop_reason": r.stats["stop_reason"],
                    "first_pass_over_budget": r.stats["first_pass_over_budget"],
                    "pass_times": pass_times(r),
                }
            )
            log(
                f"  budget {ms:g} ms: {wall * 1000:.0f} ms, rmse {e['rmse']:.4g}, "
                f"{r.stats['samples_used']:.2f} spp, {r.stats['stop_reason']}"
            )
        scenes_out.append(
            {
                "scene": spec.name,
                "width": scene.image.width,
                "height": scene.image.height,
                "truth_samples": ts,
                "first_pass": first,
                "targets": tg,
                "runs": runs,
                "sweep": sweep,
                "budgets": budgets,
                "deterministic": identical,
            }
        )
    runs = [r for s in scenes_out for r in s["runs"]]
    budgets = [b for s in scenes_out for b in s["budgets"]]
    ratios = [r["samples_ratio"] for r in runs if r["samples_ratio"] is not None]
    summary = {
        "pairs": len(runs),
        "met": sum(r["met"] for r in runs),
        "met_fraction": sum(r["met"] for r in runs) / len(runs) if runs else None,
        "samples_within": sum(x <= GOALS["samples_ratio"] for x in ratios),
        "samples_compared": len(ratios),
        "budget_requests": len(budgets),
        "budget_within": sum(b["within"] for b in budgets),
        "budget_fraction": sum(b["within"] for b in budgets) / len(budgets) if budgets else None,
        "deterministic": all(s["deterministic"] for s in scenes_out),
        "estimate_over_true": _ratios(runs),
        "cost_model": cost_check(runs + budgets),
    }
    report = {
        "config": {
            "quick": cfg.quick,
            "width": cfg.width,
            "height": cfg.height,
            "truth_samples": cfg.truth_samples,
            "sweep_max": cfg.sweep_max,
            "budgets_ms": list(cfg.budgets_ms),
        },
        "goals": GOALS,
        "summary": summary,
        "scenes": scenes_out,
    }
    (out / "quality.json").write_text(json.dumps(report, indent=2, default=float))
    (out / "quality.md").write_text(markdown(report))
    return report


def pass_times(result: Any) -> list[dict[str, Any]]:
    """Each pass after the first of a progressive result: launches, pixel-samples, the
    predicted and the measured launch time (ms)."""
    return [
        {
            "pass": p["pass"],
            "launches": p["launches"],
            "pixel_samples": p["pixel_samples"],
            "predicted_ms": 1000.0 * p["predicted_s"],
            "measured_ms": 1000.0 * p["measured_s"],
        }
        for p in getattr(result, "pass_log", [])
        if p["predicted_s"] is not None
    ]


def cost_check(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Measured / predicted pass time over every pass of ``rows`` (target and budget runs):
    count, min, median, 90th percentile, max, and the passes over :data:`COST_OVER`."""
    ratios = [
        p["measured_ms"] / p["predicted_ms"]
        for r in rows
        for p in r.get("pass_times", [])
        if p["predicted_ms"] > 0
    ]
    if not ratios:
        return {"passes": 0}
    q = np.quantile(ratios, [0.0, 0.5, 0.9, 1.0])
    return {
        "passes": len(ratios),
        "min": float(q[0]),
        "median": float(q[1]),
        "p90": float(q[2]),
        "max": float(q[3]),
        "over": sum(x > COST_OVER for x in ratios),
        "over_limit": COST_OVER,
    }


def _ratios(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Estimate / achieved (rmse, flip) or achieved - estimate in dB (psnr) where both exist:
    how far the estimate the render stopped on is from the true error."""
    out: dict[str, Any] = {}
    for metric in ("rmse", "flip", "psnr"):
        vals = []
        for r in runs:
            if r["metric"] != metric or r["estimate"] is None or r["achieved"] is None:
                continue
            if metric == "psnr":
                vals.append(r["achieved"] - r["estimate"])
            elif r["achieved"] > 0:
                vals.append(r["estimate"] / r["achieved"])
        if vals:
            out[metric] = {"min": min(vals), "median": float(np.median(vals)), "max": max(vals)}
    return out


def _g(x: Any, fmt: str = ".3g") -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "**no**"
    return format(x, fmt)


def _pm(row: dict[str, Any]) -> str:
    """A run's passes after the first: predicted / measured launch ms, summed."""
    pt = row.get("pass_times") or []
    if not pt:
        return "–"
    return f"{sum(p['predicted_ms'] for p in pt):.1f} / {sum(p['measured_ms'] for p in pt):.1f}"


def _cost_line(c: dict[str, Any]) -> str:
    if not c["passes"]:
        return "Cost model: no pass after the first to compare."
    return (
        f"Cost model, measured / predicted launch time of {c['passes']} passes after the "
        f"first: {c['min']:.2f} / {c['median']:.2f} / {c['p90']:.2f} / {c['max']:.2f} "
        f"(min/median/p90/max); {c['over']} over {c['over_limit']}x the prediction."
    )


def markdown(report: dict[str, Any]) -> str:
    """The report as Markdown: the goals against the measurements, then one table of the
    target runs and one of the budget runs."""
    s, g, c = report["summary"], report["goals"], report["config"]
    lines = [
        f"# Quality targets and time budgets ({'quick' if c['quick'] else 'full'}: "
        f"{c['width']}x{c['height']}, truth {c['truth_samples']} spp where the scene has no own)",
        "",
        "| goal | measured | goal | met |",
        "|---|---|---|---|",
        f"| (scene, target) pairs meeting the target | {s['met']}/{s['pairs']} "
        f"({_g(s['met_fraction'] and 100 * s['met_fraction'], '.0f')}%) | >= "
        f"{100 * g['met_fraction']:.0f}% | {_g((s['met_fraction'] or 0) >= g['met_fraction'])} |",
        f"| samples within {g['samples_ratio']}x of the sweep's fewest | {s['samples_within']}/"
        f"{s['samples_compared']} | all | {_g(s['samples_within'] == s['samples_compared'])} |",
        f"| budget requests within budget + {100 * g['budget_slack']:.0f}% | {s['budget_within']}/"
        f"{s['budget_requests']} | >= {100 * g['budget_fraction']:.0f}% | "
        f"{_g((s['budget_fraction'] or 0) >= g['budget_fraction'])} |",
        f"| identical requests, identical images | {_g(s['deterministic'])} | yes | "
        f"{_g(s['deterministic'])} |",
        "",
        "Estimate against the true error where it stopped (estimate / true; psnr: true - "
        "estimate in dB): "
        + ", ".join(
            f"{m} {v['min']:.2f} / {v['median']:.2f} / {v['max']:.2f} (min/median/max)"
            for m, v in s["estimate_over_true"].items()
        ),
        "",
        _cost_line(s.get("cost_model") or {"passes": 0}),
        "",
        "| scene | metric | target | achieved | met | estimate | spp used (max) | sweep fewest "
        "| used / fewest | passes | stop | wall ms | passes 2+ ms predicted / measured |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in report["scenes"]:
        for r in sc["runs"]:
            lines.append(
                f"| {sc['scene']} | {r['metric']} | {r['target']:g} | {_g(r['achieved'], '.4g')} | "
                f"{_g(r['met'])} | {_g(r['estimate'], '.4g')} | {r['samples_used']:.2f} "
                f"({r['samples_max']}) | {_g(r['fewest_uniform'])} | {_g(r['samples_ratio'], '.2f')} "
                f"| {r['passes']} | {r['stop_reason']} | {r['wall_ms']:.1f} | {_pm(r)} |"
            )
    lines += [
        "",
        "| scene | budget ms | wall ms | within +10% | rmse | psnr | flip | spp used | passes "
        "| stop | passes 2+ ms predicted / measured |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in report["scenes"]:
        for b in sc["budgets"]:
            over = " (first pass over)" if b["first_pass_over_budget"] else ""
            lines.append(
                f"| {sc['scene']} | {b['budget_ms']:g} | {b['wall_ms']:.1f} | {_g(b['within'])} | "
                f"{_g(b['rmse'], '.4g')} | {_g(b['psnr'], '.1f')} | {_g(b['flip'], '.4g')} | "
                f"{b['samples_used']:.2f} | {b['passes']} | {b['stop_reason']}{over} | {_pm(b)} |"
            )
    return "\n".join(lines) + "\n"
