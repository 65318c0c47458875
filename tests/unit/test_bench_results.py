"""What ``python -m tessera.bench.estimate|sequence|passes`` leave behind, with the
measurement itself stood in for (no benchmark runs here): the flags reach ``run``,
OUT/NAME.json holds the result, OUT/NAME.md the table (one newline at its end), and the
table is printed."""

from __future__ import annotations

import importlib
import json

import pytest

ESTIMATE = {
    "rows": [
        {
            "scene": "spec",
            "size": "64x48",
            "predicted_s": 0.5,
            "measured_s": 0.25,
            "ratio": 2.0,
            "method": "probe",
            "probe_fraction": 0.25,
            "estimating_s": 0.125,
        }
    ],
    "within_25pct": 0.0,
    "worst_factor": 2.0,
    "load": [1.0, 0.5, 0.25],
}
SEQUENCE = {
    "frames": 4,
    "repeats": 2,
    "sequence_s": [1.0, 2.0],
    "independent_s": [2.0, 4.0],
    "throughput_ratio": 2.0,
    "load": [1.0, 0.5, 0.25],
}
PASSES = {
    "scene": "bench example, 1280x720",
    "repeats": 2,
    "load_average": [1.0, 0.5, 0.25],
    "median_seconds": {
        "colour": {"total": 0.5, "render": 0.25},
        "all passes": {"total": 0.625, "render": 0.375},
    },
    "ratio_total": 1.25,
    "ratio_render": 1.5,
    "colour_bit_identical": True,
}

CASES = [
    # module, extra flags, the arguments run() must get, its result, a line of the table,
    # what stdout has after the table (estimate and sequence print a blank line after it)
    (
        "estimate",
        ["--quick"],
        (2, True),
        ESTIMATE,
        "within +-25%: 0% of 1; worst factor 2.00",
        "\n",
    ),
    (
        "sequence",
        ["--frames", "4", "--mesh-triangles", "10"],
        (4, 2, 10),
        SEQUENCE,
        "| 1.500 |",
        "\n",
    ),
    ("passes", [], (2,), PASSES, "every pass / colour alone: 1.250x whole call", ""),
]


@pytest.mark.parametrize(("name", "flags", "run_args", "result", "line", "after"), CASES)
def test_main_writes_the_result_and_its_table(
    name, flags, run_args, result, line, after, tmp_path, monkeypatch, capsys
) -> None:
    mod = importlib.import_module(f"tessera.bench.{name}")
    got_args = []

    def fake_run(*args):
        got_args.append(args)
        return result

    monkeypatch.setattr(mod, "run", fake_run)
    out = tmp_path / "deeper" / name
    assert mod.main(["--out", str(out), "--repeats", "2", *flags]) == 0
    assert got_args == [run_args]
    assert json.loads((out / f"{name}.json").read_text()) == result
    md = (out / f"{name}.md").read_text()
    assert line in md
    assert md.endswith("\n") and not md.endswith("\n\n"), repr(md[-20:])
    assert capsys.readouterr().out == md + after
    assert sorted(p.name for p in out.iterdir()) == [f"{name}.json", f"{name}.md"]
