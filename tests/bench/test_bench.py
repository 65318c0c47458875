"""``tessera bench``: its metrics, Pareto front, POV-Ray statistics parsing, reference cache
and sweep plan; and one real ``tessera bench --quick`` run (what CI runs; times are
reported, never asserted)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from tessera import bench as B
from tessera.examples import load_example

POV_STDERR = """
Render Time:
  Photon Time:      No photons
  Radiosity Time:   No radiosity
  Trace Time:       0 hours  0 minutes  1 seconds (1.651 seconds)
              using 2 thread(s) with 1.413 CPU-seconds total
POV-Ray finished
"""


def test_parse_trace_time() -> None:
    assert B.parse_trace_time(POV_STDERR) == pytest.approx(1.651)
    assert B.parse_trace_time("no statistics") is None


def test_error_metrics_known_values() -> None:
    ref = np.full((4, 4, 3), 0.5)
    same = B.error_metrics(ref, ref, "linear")
    assert same["rmse"] == 0 and same["psnr"] is None and same["frac_off"] == 0 and same["flip"] == 0
    test = ref.copy()
    test[0, 0, 0] += 0.1  # one pixel off by 0.1 in one channel (linear encoding)
    m = B.error_metrics(test, ref, "linear")
    assert m["max_abs"] == pytest.approx(0.1)
    assert m["frac_off"] == pytest.approx(1 / 16)
    assert m["rmse"] == pytest.approx(math.sqrt(0.01 / 48))
    assert m["psnr"] == pytest.approx(10 * math.log10(48 / 0.01))
    assert m["flip"] > 0
    # Values beyond [0, 1] are clamped first (the 8-bit output), and sRGB encodes.
    assert B.error_metrics(ref * 4, ref * 3, "srgb")["max_abs"] == 0
    assert B.encode_output(np.array([0.0031308, 1.0]), "srgb") == pytest.approx([0.04045, 1.0], abs=1e-5)


def test_pareto_front() -> None:
    pts = [(1.0, 0.5), (2.0, 0.4), (1.5, 0.6), (3.0, 0.1), (4.0, 0.1), (0.5, math.nan)]
    assert B.pareto_front(pts) == [0, 1, 3]


def test_sweep_points_cover_every_setting() -> None:
    from tessera.scene.compile import BVH_MIN_OBJECTS

    scene = load_example("bench")
    pts = B.sweep_points(scene, B.GROUPS, n_bounded=5)
    labels = [p.label for p in pts]
    assert labels[0] == "base"
    flip = "bvh=off" if 5 >= BVH_MIN_OBJECTS else "bvh=on"  # the opposite of the default
    for want in ("samples=4", "samples=9", "samples=16", "adaptive t=0.01", "max_depth=0", "cutoff=0",
                 "double", "tile=16", "tile=256", "all-features", flip):
        assert want in labels, labels
    many = B.sweep_points(load_example("many"), ["bvh"], n_bounded=400)
    assert many[-1].label == "bvh=off" and many[-1].use_bvh is False
    ad = next(p for p in pts if p.group == "adaptive")
    assert ad.scene(scene).image.adaptive.max_samples == 16 and ad.exact_samples(scene) == 16


def test_reference_cache_keys_and_reuse(tmp_path) -> None:
    cache = B.ReferenceCache(tmp_path)
    s = B._sized(load_example("spec"), 16, 9)
    p1 = cache.want(s, 1)
    assert cache.want(s, 1) == p1 and len(cache.pending) == 1
    assert cache.path(s, 4) != p1 and cache.path(B._sized(load_example("spec"), 16, 10), 1) != p1
    cache.render_missing(jobs=1)
    img = cache.load(p1)
    assert img.shape == (9, 16, 3) and np.isfinite(img).all()
    again = B.ReferenceCache(tmp_path)
    again.want(s, 1)
    assert not again.pending  # on disk: not rendered again


def test_markdown_of_a_minimal_report() -> None:
    pt = {"label": "base", "group": "base", "wall": {"median": 0.01, "min": 0.009, "max": 0.02},
          "kernel": {"median": 0.005, "min": 0.004, "max": 0.006}, "mrays_per_second": 12.0,
          "compile_seconds": 0.5, "compile_cache": "miss",
          "exact": {"rmse": 0.0, "max_abs": 0.0, "frac_off": 0.0, "flip": 0.0, "psnr": None},
          "truth": {"rmse": 0.01, "max_abs": 0.1, "frac_off": 0.02, "flip": 0.01, "psnr": 40.0}}
    report = {"command": "tessera bench", "machine": {"processor": "cpu", "cpus": 2}, "devices": [],
              "scenes": {"spec": {"width": 16, "height": 9, "truth_samples": 16, "encoding": "srgb",
                                  "points": [pt]}}}
    md = B.markdown_report(report)
    assert "## spec (16x9" in md and "| base | 10.00 [9.00–20.00] |" in md


def _bench_command() -> list[str]:
    from tessera.cli import COMMANDS

    if "bench" in COMMANDS:
        return [sys.executable, "-m", "tessera", "bench"]
    # Not yet listed in tessera.cli.COMMANDS: drive the module's own parser.
    return [sys.executable, "-c", "import sys, argparse; from tessera.cli import bench; "
            "p = argparse.ArgumentParser(prog='tessera'); bench.register(p.add_subparsers()); "
            "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))", "bench"]


@pytest.mark.slow
def test_bench_quick_end_to_end(tmp_path) -> None:
    """``tessera bench --quick``: every output is written and well formed (CI runs this;
    the run's times are printed in the table, not asserted)."""
    out = tmp_path / "bench"
    res = subprocess.run(_bench_command() + ["--quick", "--out", str(out)], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "# Tessera bench" in res.stdout
    report = json.loads((out / "bench.json").read_text())
    assert (out / "bench.md").is_file() and (out / "time_vs_error.png").stat().st_size > 1000
    assert set(report["scenes"]) == {"showcase", "bench", "far"}
    for name, s in report["scenes"].items():
        assert (out / "heatmaps" / f"{name}.png").is_file()
        for p in s["points"]:
            assert p["nonfinite_pixels"] == 0, (name, p["label"])
            assert p["wall"]["median"] > 0 and p["rays"] > 0
            for k in ("rmse", "max_abs", "frac_off", "flip"):
                assert p["exact"][k] is not None and p["truth"][k] is not None
    sp = report["speed"]
    for k in ("bench", "bench_all_features", "many", "many_brute_force"):
        assert sp["runs"][k]["kernel"]["median"] > 0
    assert sp["compile"]["cold"]["compile_cache"] == "miss"
    assert sp["compile"]["disk"]["compile_cache"] == "disk"
    assert {t["target"] for t in sp["targets"]} >= {"Mrays/s", "render time (kernel, all tiles)"}
    if B.povray_executable():
        assert "povray_trace" in sp and "povray_wall" in sp["process"]
        assert report["scenes"]["bench"]["povray"]["vs_reference"]["frac_off"] <= 0.005
