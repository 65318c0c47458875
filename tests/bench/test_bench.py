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
from tessera.bench.config import GROUPS, sized_scene, sweep_points
from tessera.bench.metrics import encode_output, error_metrics, pareto_front
from tessera.bench.plot import HEAT_MAP_TITLES, heat_map_figure, plot_time_vs_error
from tessera.bench.povray import parse_trace_time, povray_executable
from tessera.bench.refcache import ReferenceCache
from tessera.bench.report import markdown_report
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
    assert parse_trace_time(POV_STDERR) == pytest.approx(1.651)
    assert parse_trace_time("no statistics") is None


def test_error_metrics_known_values() -> None:
    ref = np.full((4, 4, 3), 0.5)
    same = error_metrics(ref, ref, "linear")
    assert (
        same["rmse"] == 0 and same["psnr"] is None and same["frac_off"] == 0 and same["flip"] == 0
    )
    test = ref.copy()
    test[0, 0, 0] += 0.1  # one pixel off by 0.1 in one channel (linear encoding)
    m = error_metrics(test, ref, "linear")
    assert m["max_abs"] == pytest.approx(0.1)
    assert m["frac_off"] == pytest.approx(1 / 16)
    assert m["rmse"] == pytest.approx(math.sqrt(0.01 / 48))
    assert m["psnr"] == pytest.approx(10 * math.log10(48 / 0.01))
    assert m["flip"] > 0
    # Values beyond [0, 1] are clamped first (the 8-bit output), and sRGB encodes.
    assert error_metrics(ref * 4, ref * 3, "srgb")["max_abs"] == 0
    assert encode_output(np.array([0.0031308, 1.0]), "srgb") == pytest.approx(
        [0.04045, 1.0], abs=1e-5
    )


def test_pareto_front() -> None:
    pts = [(1.0, 0.5), (2.0, 0.4), (1.5, 0.6), (3.0, 0.1), (4.0, 0.1), (0.5, math.nan)]
    assert pareto_front(pts) == [0, 1, 3]


def test_sweep_points_cover_every_setting() -> None:
    from tessera.scene.compile import BVH_MIN_OBJECTS

    scene = load_example("bench")
    pts = sweep_points(scene, GROUPS, n_bounded=5)
    labels = [p.label for p in pts]
    assert labels[0] == "base"
    flip = "bvh=off" if 5 >= BVH_MIN_OBJECTS else "bvh=on"  # the opposite of the default
    for want in (
        "samples=4",
        "samples=9",
        "samples=16",
        "adaptive t=0.01",
        "max_depth=0",
        "cutoff=0",
        "double",
        "tile=16",
        "tile=256",
        "all-features",
        flip,
    ):
        assert want in labels, labels
    many = sweep_points(load_example("many"), ["bvh"], n_bounded=400)
    assert many[-1].label == "bvh=off" and many[-1].use_bvh is False
    ad = next(p for p in pts if p.group == "adaptive")
    assert ad.scene(scene).image.adaptive.max_samples == 16 and ad.exact_samples(scene) == 16


def test_reference_cache_keys_and_reuse(tmp_path) -> None:
    cache = ReferenceCache(tmp_path)
    s = sized_scene(load_example("spec"), 16, 9)
    p1 = cache.want(s, 1)
    assert cache.want(s, 1) == p1 and len(cache.pending) == 1
    assert cache.path(s, 4) != p1 and cache.path(sized_scene(load_example("spec"), 16, 10), 1) != p1
    cache.render_missing(jobs=1)
    img = cache.load(p1)
    assert img.shape == (9, 16, 3) and np.isfinite(img).all()
    again = ReferenceCache(tmp_path)
    again.want(s, 1)
    assert not again.pending  # on disk: not rendered again


def test_reference_workers_render_what_the_caller_would(tmp_path) -> None:
    """With jobs > 1 the references render in ``python -m tessera.bench.ref_worker``
    processes: the files they write are the in-process render's, bit for bit."""
    scenes = [sized_scene(load_example(name), 16, 9) for name in ("spec", "bench")]
    workers = ReferenceCache(tmp_path / "workers")
    paths = [workers.want(s, 1) for s in scenes]
    workers.render_missing(jobs=2)
    assert set(workers.seconds) == {str(p) for p in paths}
    here = ReferenceCache(tmp_path / "here")
    for s, p in zip(scenes, paths, strict=True):
        q = here.want(s, 1)
        here.render_missing(jobs=1)
        assert np.array_equal(workers.load(p), here.load(q))


def test_markdown_of_a_minimal_report() -> None:
    pt = {
        "label": "base",
        "group": "base",
        "wall": {"median": 0.01, "min": 0.009, "max": 0.02},
        "kernel": {"median": 0.005, "min": 0.004, "max": 0.006},
        "mrays_per_second": 12.0,
        "compile_seconds": 0.5,
        "compile_cache": "miss",
        "exact": {"rmse": 0.0, "max_abs": 0.0, "frac_off": 0.0, "flip": 0.0, "psnr": None},
        "truth": {"rmse": 0.01, "max_abs": 0.1, "frac_off": 0.02, "flip": 0.01, "psnr": 40.0},
    }
    report = {
        "command": "tessera bench",
        "machine": {"processor": "cpu", "cpus": 2},
        "devices": [],
        "scenes": {
            "spec": {
                "width": 16,
                "height": 9,
                "truth_samples": 16,
                "encoding": "srgb",
                "points": [pt],
            }
        },
    }
    md = markdown_report(report)
    assert "## spec (16x9" in md and "| base | 10.00 [9.00–20.00] |" in md


def _speed_md(width: int, height: int) -> str:
    goal = {
        "target": "render time (kernel, all tiles)",
        "value": 0.05,
        "goal": 0.1,
        "unit": "s",
        "lower_is_better": True,
        "met": True,
        "at_target_size": (width, height) == (1280, 720),
    }
    report = {
        "command": "tessera bench",
        "machine": {"processor": "cpu", "cpus": 2},
        "devices": [],
        "scenes": {},
        "speed": {"width": width, "height": height, "runs": {}, "targets": [goal]},
    }
    return markdown_report(report)


def test_speed_goals_are_judged_only_at_their_size() -> None:
    """The "met" column says yes/no only at 1280x720, where the goals are set; elsewhere it
    is empty, with one sentence why (it said "yes (not at 1280x720)"), and no internal
    words ("renderer issue")."""
    full = _speed_md(1280, 720)
    assert "| render time (kernel, all tiles) | 0.05 s | ≤ 0.1 s | yes |" in full
    small = _speed_md(640, 360)
    assert "| render time (kernel, all tiles) | 0.05 s | ≤ 0.1 s | – |" in small
    assert "Measured at 640x360: the goals are set for 1280x720, so none is judged" in small
    for md in (full, small):
        assert "renderer issue" not in md and "not at 1280x720" not in md
        assert "| speed goal (for 1280x720) | measured | goal | met |" in md


def test_plots_and_heat_maps_are_labelled(tmp_path, monkeypatch) -> None:
    """Every panel of the time-vs-error plot names its axes; every heat map panel has a
    title, and both error maps have a labelled colour scale."""
    import matplotlib.pyplot as plt

    truth = np.linspace(0, 1, 24 * 16 * 3).reshape(16, 24, 3)
    fig, _, _ = heat_map_figure("spec", (truth * 0.9).astype(np.float32), truth, "srgb")
    images = [ax for ax in fig.axes if ax.get_images() and ax.get_title()]
    assert [ax.get_title() for ax in images] == list(HEAT_MAP_TITLES)
    bars = [ax for ax in fig.axes if not ax.get_title()]  # the colour bars
    assert len(bars) == 2 and all(ax.get_ylabel() for ax in bars), [a.get_ylabel() for a in bars]
    assert "spec (24x16)" in fig._suptitle.get_text()
    plt.close(fig)

    pt = {
        "label": "base",
        "group": "base",
        "wall": {"median": 0.01},
        "truth": {"flip": 0.01, "rmse": 0.02},
    }
    report = {
        "command": "tessera bench",
        "scenes": {"spec": {"width": 16, "height": 9, "points": [pt]}},
    }
    seen = []
    real_savefig = plt.Figure.savefig

    def keep(self, *a, **kw):
        seen.append([(ax.get_xlabel(), ax.get_ylabel()) for ax in self.axes if ax.axison])
        return real_savefig(self, *a, **kw)

    monkeypatch.setattr(plt.Figure, "savefig", keep)
    plot_time_vs_error(report, tmp_path / "plot.png")
    (labels,) = seen
    assert len(labels) == 2 and all(x and y for x, y in labels), labels
    assert "ms" in labels[0][0] and "FLIP" in labels[0][1] and "RMSE" in labels[1][1]


def _bench_command() -> list[str]:
    from tessera.cli import COMMANDS

    if "bench" in COMMANDS:
        return [sys.executable, "-m", "tessera", "bench"]
    # Not yet listed in tessera.cli.COMMANDS: drive the module's own parser.
    return [
        sys.executable,
        "-c",
        "import sys, argparse; from tessera.cli import bench; "
        "p = argparse.ArgumentParser(prog='tessera'); bench.register(p.add_subparsers()); "
        "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))",
        "bench",
    ]


@pytest.mark.slow
def test_bench_quick_end_to_end(tmp_path) -> None:
    """``tessera bench --quick``: every output is written and well formed (CI runs this;
    the run's times are printed in the table, not asserted)."""
    out = tmp_path / "bench"
    res = subprocess.run(
        _bench_command() + ["--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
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
    if povray_executable():
        assert "povray_trace" in sp and "povray_wall" in sp["process"]
        assert report["scenes"]["bench"]["povray"]["vs_reference"]["frac_off"] <= 0.005
