"""What render passes cost: the bench example at 1280x720, colour alone against every pass
(``image.passes``: color, alpha, depth, normal, albedo, position, object_id, material_id),
rendered interleaved on one engine after a warm-up (both variants compiled), medians of the
renders' whole-call and kernel wall times; and whether colour alone is bit-identical to
the colour of the render with every pass.

    python -m tessera.bench.passes [--repeats 15] [--out artifacts/passes]

Prints a markdown table and writes passes.json beside it (issue 22's target: every pass
together costs at most 15% more than colour alone).
"""

from __future__ import annotations

import os
import statistics
from typing import Any

import numpy as np

from ..engine import Engine
from ..examples import load_example
from ..scene.parse import parse_scene
from ._results import bench_parser, write_results

ALL_PASSES = (
    "color",
    "alpha",
    "depth",
    "normal",
    "albedo",
    "position",
    "object_id",
    "material_id",
)


def _scene(passes: tuple[str, ...] | None):
    doc = load_example("bench").model_dump(mode="json")
    doc["image"] = {**doc["image"], "width": 1280, "height": 720}
    if passes is not None:
        doc["image"]["passes"] = list(passes)
    return parse_scene(doc)


def run(repeats: int) -> dict[str, Any]:
    engine = Engine("cpu", stand_in=False)
    try:
        variants = {"colour": _scene(None), "all passes": _scene(ALL_PASSES)}
        first = {k: engine.render(s) for k, s in variants.items()}  # warm: variants built
        same = bool(
            np.array_equal(np.asarray(first["colour"].image), np.asarray(first["all passes"].image))
        )
        times: dict[str, dict[str, list[float]]] = {
            k: {"total": [], "render": []} for k in variants
        }
        for _ in range(repeats):
            for k, s in variants.items():
                st = engine.render(s).stats
                times[k]["total"].append(st.total_seconds)
                times[k]["render"].append(st.render_seconds)
    finally:
        engine.close()
    med = {k: {m: statistics.median(v) for m, v in t.items()} for k, t in times.items()}
    return {
        "scene": "bench example, 1280x720",
        "repeats": repeats,
        "load_average": os.getloadavg(),
        "median_seconds": med,
        "ratio_total": med["all passes"]["total"] / med["colour"]["total"],
        "ratio_render": med["all passes"]["render"] / med["colour"]["render"],
        "colour_bit_identical": same,
    }


def markdown(r: dict[str, Any]) -> str:
    m = r["median_seconds"]
    rows = [
        f"Render passes, {r['scene']}, medians of {r['repeats']} interleaved renders "
        f"(load average {r['load_average'][0]:.2f}):",
        "",
        "| variant | whole call (ms) | kernel wall (ms) |",
        "|---|---|---|",
    ]
    for k in ("colour", "all passes"):
        rows.append(f"| {k} | {m[k]['total'] * 1e3:.1f} | {m[k]['render'] * 1e3:.1f} |")
    rows += [
        "",
        f"every pass / colour alone: {r['ratio_total']:.3f}x whole call, "
        f"{r['ratio_render']:.3f}x kernel wall; colour bit-identical: "
        f"{r['colour_bit_identical']}",
    ]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = bench_parser(__doc__, out="artifacts/passes", repeats=15)
    a = p.parse_args(argv)
    print(write_results(a.out, "passes", run(a.repeats), markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
