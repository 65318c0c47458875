"""``tessera bench``: run time against error, on a shipped scene set, with POV-Ray as a peer.

For every bench scene and every *sweep point* (a setting that trades time for error:
samples 1/4/9/16, adaptive thresholds, max depth, the ray-weight cutoff "auto" vs 0,
float vs double kernels, tile size, specialisation on/off, BVH on/off) the bench
records

* **time**: the wall time of ``Engine.render`` (host compile + upload + kernel +
  assembly, the program already built) and the kernel time (all tiles), each as the
  median, min and max of ``--repeat`` runs after one warm-up run; Mrays/s (primary,
  shadow and secondary rays over kernel time); the compile time of the warm-up run
  and its cache state (``miss``/``disk``/``memory``);
* **error** against the float64 reference renderer (:mod:`tessera.reference`):

  - *exact*: the reference with the same sample pattern, depth and size (for
    adaptive points the reference at ``max_samples``, the limit of a zero
    threshold): how far the kernel is from what it should compute;
  - *truth*: the reference at a high sample count (``truth_samples``) and the
    scene's own depth: what the setting costs in image quality;

  each as RMSE, PSNR, max abs error, the fraction of pixels off by more than 1/255
  in any channel (all on the 8-bit-equivalent output values: clamped to [0, 1] and
  encoded by the scene's ``image.encoding``, not quantised) and the mean FLIP
  (``flip_evaluator.evaluate(reference, test, "LDR")`` on sRGB-encoded,
  8-bit-quantised floats).

A *speed* section renders the POV-Ray peer scene (``shared/peers/bench_scene.json``,
the shipped ``bench`` example) at 1280x720 (640x360 with ``--quick``): kernel time,
Mrays/s, the specialised over the all-features variant, the BVH over brute force
(on the 400-object ``many`` scene), ``many`` against ``bench`` (BVH), the compile time
of a new variant cold (a subprocess with a fresh ``TESSERA_CACHE_DIR``), cached on
disk (a second subprocess) and in memory, and ``tessera render`` as a whole process
against ``povray`` as a whole process.

When ``povray`` is on the PATH each bench scene is also exported with
:mod:`tessera.formats.pov` and rendered by POV-Ray (one ray per pixel centre,
``-A``), with its trace time parsed from the statistics on stderr; the report gives
the time ratio and the image difference (against the reference and against
Tessera's base render).

Output (under ``--out``): ``bench.json``, ``bench.md`` (the tables),
``time_vs_error.png`` (wall time against truth FLIP and RMSE, Pareto front
marked, one panel per scene), ``heatmaps/SCENE.png`` (base render, truth, FLIP and
abs-error maps) and ``refcache/`` (reference images keyed by a hash of the scene,
the size, the samples and the reference renderer's own source, reused by the next
run).  Timings on a shared machine are noisy: the tables give medians with min/max.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from ..scene import Scene
from .config import (
    DEFAULT_TILE,
    QUICK_SAMPLES,
    SAMPLES,
    BenchConfig,
    Point,
    chosen_specs,
    example_scene,
    sized_scene,
    sweep_points,
)
from .metrics import error_metrics
from .plot import heat_map, plot_time_vs_error
from .povray import povray_executable, run_povray
from .refcache import ReferenceCache
from .report import markdown_report, speed_targets
from .timing import compile_times, merge_timings, process_times, time_render

PEER_SCENE = Path(__file__).resolve().parents[3].parent / "shared" / "peers" / "bench_scene.json"
"""The shared POV-Ray peer scene when this is a source checkout beside ``shared/``."""


def _machine() -> dict[str, Any]:
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
    }
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["processor"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        info["loadavg"] = os.getloadavg()
    except OSError:
        pass
    return info


def _n_bounded(scene: Scene) -> int:
    from ..scene.flat import KIND, flatten

    return int(np.count_nonzero(flatten(scene).kind != KIND["plane"]))


def run_bench(cfg: BenchConfig) -> dict[str, Any]:
    """Run the bench; write ``bench.json``, ``bench.md``, the plot and the heat maps under
    ``cfg.out``; return the report (the JSON's content)."""
    log = cfg.log or (lambda s: None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    specs = chosen_specs(cfg.scenes)
    if cfg.quick and cfg.scenes is None:
        specs = [s for s in specs if s.quick_groups]
    pov = povray_executable() if cfg.povray else None
    refs = ReferenceCache(out / "refcache")

    # 1. Plan every scene's points and the references they need.
    plans = []
    for spec in specs:
        scene, scene_dir = example_scene(spec.name)
        w = max(8, int(round(cfg.width * spec.size_scale)))
        h = max(8, int(round(cfg.height * spec.size_scale)))
        sized = sized_scene(scene, w, h)
        groups = spec.quick_groups if cfg.quick else spec.groups
        if cfg.quick and not groups:
            groups = ("base",)
        points = sweep_points(
            sized,
            groups,
            n_bounded=_n_bounded(scene),
            samples=QUICK_SAMPLES if cfg.quick else SAMPLES,
        )
        truth_n = spec.truth_samples or cfg.truth_samples
        if cfg.quick:
            truth_n = min(truth_n, cfg.truth_samples)
        truth_scene = sized_scene(scene, w, h, samples=truth_n)
        truth_path = refs.want(truth_scene, truth_n, scene_dir)
        exact_paths = []
        for p in points:
            ref_scene = sized_scene(
                scene, w, h, samples=p.exact_samples(sized), max_depth=p.depth(sized)
            )
            exact_paths.append(refs.want(ref_scene, p.exact_samples(sized), scene_dir))
        plans.append((spec, sized, scene_dir, points, truth_path, truth_n, exact_paths))
    log(
        f"bench: {len(plans)} scene(s), {sum(len(p[3]) for p in plans)} point(s); "
        f"{len(refs.pending)} reference image(s) to render"
    )
    ref_wall = refs.render_missing(cfg.jobs, log)

    # 2. Kernels, scene by scene.
    from ..engine import Engine

    engine = Engine(tile_size=DEFAULT_TILE, stand_in=False)  # no background builds while timing
    report: dict[str, Any] = {
        "version": 1,
        "command": "tessera bench" + (" --quick" if cfg.quick else ""),
        "machine": _machine(),
        "devices": engine.devices(),
        "config": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items() if k != "log"
        },
        "reference_seconds": ref_wall,
        "scenes": {},
        "notes": [
            "timings are medians of repeated runs on a machine shared with other work: noisy",
            "errors on the 8-bit output values (clamped, scene encoding, unquantised); "
            "FLIP on sRGB 8-bit-quantised floats",
        ],
    }
    heat_inputs: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
    phases = report["phases"] = {"references": ref_wall}
    t_phase = time.perf_counter()
    try:
        for spec, sized, _scene_dir, points, truth_path, truth_n, exact_paths in plans:
            log(f"scene {spec.name} ({sized.image.width}x{sized.image.height})")
            truth = refs.load(truth_path)
            enc = sized.image.encoding
            recs = []
            base_img = None
            for p, ep in zip(points, exact_paths, strict=True):
                rec, img = time_render(engine, sized, p, cfg.repeat)
                exact = refs.load(ep)
                rec.update(
                    {
                        "group": p.group,
                        "label": p.label,
                        "tile": p.tile,
                        "exact": error_metrics(img, exact, enc),
                        "truth": error_metrics(img, truth, enc),
                    }
                )
                recs.append(rec)
                if p.group == "base":
                    base_img = img
                log(
                    f"  {p.label:18s} wall {rec['wall']['median'] * 1e3:8.2f} ms  "
                    f"{(rec['mrays_per_second'] or 0):7.2f} Mrays/s  exact>1/255 "
                    f"{rec['exact']['frac_off']:.4%}  truth FLIP {rec['truth']['flip']:.4f}"
                )
            srec: dict[str, Any] = {
                "width": sized.image.width,
                "height": sized.image.height,
                "encoding": enc,
                "truth_samples": truth_n,
                "points": recs,
            }
            if pov and base_img is not None:
                try:
                    pr = run_povray(
                        sized,
                        sized.image.width,
                        sized.image.height,
                        out / "povray",
                        spec.name,
                        repeat=cfg.peer_repeat,
                    )
                    exact1 = refs.load(exact_paths[0])
                    base_kernel = recs[0]["kernel"]["median"]
                    trace = pr["trace"]["median"]
                    srec["povray"] = {
                        "trace": pr["trace"],
                        "process_wall": pr["process_wall"],
                        "tessera_over_povray": (base_kernel / trace) if trace else None,
                        "vs_reference": error_metrics(pr["image"], exact1, "linear", flip=False),
                        "vs_tessera": error_metrics(pr["image"], base_img, "linear", flip=False),
                        "approximations": pr["approximations"],
                    }
                except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
                    srec["povray"] = {"error": str(e)}
            report["scenes"][spec.name] = srec
            if base_img is not None:
                heat_inputs[spec.name] = (base_img, truth, enc)

        phases["sweep"] = time.perf_counter() - t_phase
        # 3. The speed section on the peer scene.
        t_phase = time.perf_counter()
        report["speed"] = _speed_section(engine, cfg, out, pov, log)
        phases["speed"] = time.perf_counter() - t_phase
    finally:
        engine.close()

    t_phase = time.perf_counter()
    if cfg.plots:  # matplotlib is a main dependency: a plot is never skipped quietly
        plot_time_vs_error(report, out / "time_vs_error.png")
        for name, (img, truth, enc) in heat_inputs.items():
            report["scenes"][name]["heatmap"] = heat_map(
                name, img, truth, enc, out / "heatmaps" / f"{name}.png"
            )
    phases["plots"] = time.perf_counter() - t_phase
    report["total_seconds"] = time.perf_counter() - t_start
    (out / "bench.json").write_text(
        json.dumps(report, indent=1, default=_json_default), encoding="utf-8"
    )
    (out / "bench.md").write_text(markdown_report(report), encoding="utf-8")
    log(f"bench: done in {report['total_seconds']:.1f} s; wrote {out / 'bench.md'}")
    return report


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _speed_section(
    engine, cfg: BenchConfig, out: Path, pov: str | None, log: Callable[[str], None]
) -> dict[str, Any]:
    """Kernel time, Mrays/s and the speedups on the peer scene; compile and process times."""
    from ..examples import example_path

    peer_path = PEER_SCENE if PEER_SCENE.is_file() else example_path("bench")
    from ..scene import load_scene

    peer = load_scene(peer_path)
    many, _ = example_scene("many")
    W, H = cfg.speed_width, cfg.speed_height
    bench_s = sized_scene(peer, W, H)
    many_s = sized_scene(many, W, H)
    log(f"speed: {peer_path.name} and many at {W}x{H}")
    t0 = time.perf_counter()
    rec: dict[str, Any] = {"width": W, "height": H, "scene": str(peer_path)}
    runs = {
        "bench": (bench_s, Point("speed", "bench")),
        "bench_all_features": (bench_s, Point("speed", "bench all-features", specialize=False)),
        "bench_bvh": (bench_s, Point("speed", "bench bvh=on", use_bvh=True)),
        "bench_brute_force": (bench_s, Point("speed", "bench bvh=off", use_bvh=False)),
        "many": (many_s, Point("speed", "many")),
        "many_brute_force": (many_s, Point("speed", "many bvh=off", use_bvh=False)),
    }
    rows: dict[str, Any] = {}
    images: dict[str, np.ndarray] = {}
    # Interleaved: one timed render of each configuration per round, so a change in the
    # machine's load falls on every configuration alike (the ratios are what we report).
    rounds: dict[str, list[tuple[dict[str, Any], np.ndarray]]] = {k: [] for k in runs}
    for i in range(max(1, cfg.speed_repeat)):
        for key, (sc, p) in runs.items():
            if key.endswith("brute_force") and key.startswith("many") and i > 0:
                continue  # ~3 s each: one timed run is plenty for a 17x ratio
            rounds[key].append(time_render(engine, sc, p, 1))
    for key in runs:
        r = merge_timings([x[0] for x in rounds[key]])
        images[key] = rounds[key][-1][1]
        rows[key] = r
        log(
            f"  {key:20s} kernel {r['kernel']['median'] * 1e3:8.2f} ms  "
            f"{(r['mrays_per_second'] or 0):7.2f} Mrays/s  compile {r['compile_seconds']:.3f} s "
            f"({r['compile_cache']})"
        )
    rec["runs"] = rows
    sub = rec["phases"] = {"runs": time.perf_counter() - t0}

    def ratio(a: str, b: str) -> float | None:
        x, y = rows[a]["kernel"]["median"], rows[b]["kernel"]["median"]
        return x / y if x and y else None

    rec["specialized_speedup"] = ratio("bench_all_features", "bench")
    rec["bvh_speedup_many"] = ratio("many_brute_force", "many")
    rec["bvh_speedup_bench"] = ratio("bench_brute_force", "bench_bvh")
    rec["many_over_bench"] = ratio("many", "bench")
    if pov:
        t0 = time.perf_counter()
        try:
            pr = run_povray(bench_s, W, H, out / "povray", "speed_bench", repeat=cfg.peer_repeat)
            rec["povray_trace"] = pr["trace"]
            rec["povray_process_wall"] = pr["process_wall"]
            t = pr["trace"]["median"]
            rec["povray_speedup"] = (t / rows["bench"]["kernel"]["median"]) if t else None
            rec["povray_vs_tessera"] = error_metrics(
                pr["image"], images["bench"], "linear", flip=False
            )
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            rec["povray_error"] = str(e)
        sub["povray"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if cfg.compile_subprocess:
        log("  compile: cold and disk-cached in fresh processes")
        try:
            rec["compile"] = compile_times(peer, {}, out / "compile")
        except (RuntimeError, OSError, subprocess.TimeoutExpired, ValueError) as e:
            rec["compile_error"] = str(e)
    sub["compile"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if cfg.process:
        log("  whole process: tessera render vs povray")
        try:
            rec["process"] = process_times(peer_path, out / "process", cfg.peer_repeat, pov)
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            rec["process_error"] = str(e)
    sub["process"] = time.perf_counter() - t0
    rec["targets"] = speed_targets(rec)
    return rec
