"""tessera.bench.quality: the targets, the sweep's counts and its "fewest samples", and a
tiny end-to-end run (one scene, 16x9) whose report is checked against its own
measurements' definitions (no times asserted)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tessera.bench import error_metrics
from tessera.bench import quality as BQ


def test_targets_are_relative_to_the_first_pass():
    t = BQ.targets_for({"rmse": 0.04, "flip": 0.09, "psnr": 28.0})
    assert t["rmse"] == [0.02, pytest.approx(0.0133), 0.01]
    assert t["flip"] == [0.045, 0.03, 0.0225]
    assert t["psnr"] == [31.0, 34.0, 37.0]
    # exact at one sample: nothing to ask of that metric
    assert BQ.targets_for({"rmse": 0.0, "flip": 0.0, "psnr": None}) == {}


def test_sweep_counts():
    c = BQ.sweep_counts(256)
    assert c[:16] == list(range(1, 17)) and c[-1] == 256
    assert all(b > a for a, b in zip(c, c[1:], strict=False))
    assert all(b / a <= 1.25 for a, b in zip(c[15:], c[16:], strict=False))
    assert BQ.sweep_counts(5) == [1, 2, 3, 4, 5]


def test_fewest_and_met():
    rows = [{"samples": n, "rmse": 0.1 / n, "psnr": 20 + n, "flip": None} for n in (1, 2, 4, 8)]
    assert BQ._fewest(rows, "rmse", 0.03) == 4
    assert BQ._fewest(rows, "psnr", 23.5) == 4
    assert BQ._fewest(rows, "rmse", 0.001) is None
    assert BQ._met("psnr", None, 50) and not BQ._met("rmse", None, 0.1)


def test_quick_run_on_one_scene(tmp_path):
    from tessera.bench.config import example_scene, sized_scene
    from tessera.bench.refcache import ReferenceCache

    cfg = BQ.QualityConfig.preset(
        tmp_path,
        quick=True,
        scenes=("bench",),
        width=16,
        height=9,
        truth_samples=4,
        sweep_max=32,
        budgets_ms=(50.0,),
    )
    report = BQ.run_quality_bench(cfg)
    (sc,) = report["scenes"]
    assert (sc["width"], sc["height"], sc["truth_samples"]) == (16, 9, 4)
    assert sc["deterministic"] is True
    assert {r["metric"] for r in sc["runs"]} == set(sc["targets"])
    # "achieved" is the error against the truth: recompute the 1-sample one independently
    scene, scene_dir = example_scene("bench")
    scene = sized_scene(scene, 16, 9, samples=1)
    truth = ReferenceCache(tmp_path / "reference-cache").load(
        ReferenceCache(tmp_path / "reference-cache").path(scene, 4)
    )
    from tessera.engine import default_engine

    one = default_engine().render(scene, scene_dir=scene_dir).image
    expected = error_metrics(one, truth, scene.image.encoding)["rmse"]
    assert sc["first_pass"]["rmse"] == pytest.approx(expected)
    for r in sc["runs"]:
        assert r["met"] == BQ._met(r["metric"], r["achieved"], r["target"])
        if r["fewest_uniform"] is not None:
            row = next(x for x in sc["sweep"] if x["samples"] == r["fewest_uniform"])
            assert BQ._met(r["metric"], row[r["metric"]], r["target"])
    s = report["summary"]
    assert s["pairs"] == len(sc["runs"]) and s["met"] == sum(r["met"] for r in sc["runs"])
    assert json.loads((tmp_path / "quality.json").read_text())["summary"]["pairs"] == s["pairs"]
    md = (tmp_path / "quality.md").read_text()
    assert md.count("| bench |") == len(sc["runs"]) + len(sc["budgets"])
    assert np.isfinite(sc["budgets"][0]["wall_ms"])
    # the cost model check: every pass after the first of every run, in the summary
    n = sum(len(r["pass_times"]) for r in sc["runs"] + sc["budgets"])
    assert all(r["passes"] - 1 == len(r["pass_times"]) for r in sc["runs"])
    assert s["cost_model"]["passes"] == n and ("Cost model" in md)


def test_cost_check_compares_prediction_with_measurement():
    rows = [
        {
            "pass_times": [
                {"predicted_ms": 2.0, "measured_ms": 2.0},
                {"predicted_ms": 1.0, "measured_ms": 1.5},
            ]
        },
        {"pass_times": []},
        {"pass_times": [{"predicted_ms": 4.0, "measured_ms": 2.0}]},
    ]
    c = BQ.cost_check(rows)
    assert c["passes"] == 3 and c["min"] == 0.5 and c["median"] == 1.0 and c["max"] == 1.5
    assert c["over"] == 1  # 1.5 > 1.25
    assert BQ.cost_check([{"pass_times": []}]) == {"passes": 0}

    class R:
        pass_log = [
            {"pass": 1, "launches": 1, "pixel_samples": 10, "predicted_s": None, "measured_s": 0.1},
            {
                "pass": 2,
                "launches": 3,
                "pixel_samples": 30,
                "predicted_s": 0.002,
                "measured_s": 0.003,
            },
        ]

    assert BQ.pass_times(R()) == [
        {"pass": 2, "launches": 3, "pixel_samples": 30, "predicted_ms": 2.0, "measured_ms": 3.0}
    ]
