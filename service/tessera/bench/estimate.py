"""How good ``tessera.estimate`` is: predicted against measured server time (compile,
render, PNG encoding) on every shipped example and on generated big scenes at three sizes
each (sphere grids, the torus mesh), same engine, same run, warm (variants built).

    python -m tessera.bench.estimate [--out artifacts/estimate] [--repeats 3] [--quick]

The measured time is the median of ``repeats`` renders; the ratio predicted / measured
is reported per scene, with the share within +-25% and the largest factor off.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from ..engine import Engine
from ..estimate import estimate
from ..examples import list_examples, load_example
from ..jobs.results import encode_result
from ..scene.parse import parse_scene
from ._results import bench_parser, write_results
from .scale import sphere_grid, torus_ply, torus_scene


def _measure(engine: Engine, scene, scene_dir: str | None, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = engine.render(scene, scene_dir=scene_dir)
        encode_result(r.image, "png", scene.image.encoding, r.stats.as_dict(), scene=scene)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def cases(tmp: Path, quick: bool) -> list[tuple[str, Any, str | None]]:
    out: list[tuple[str, Any, str | None]] = [(n, load_example(n), None) for n in list_examples()]
    grids = (1_000, 10_000) if quick else (1_000, 10_000, 100_000)
    for n in grids:
        out.append((f"sphere_grid_{n}", parse_scene(sphere_grid(n)), None))
    tori = (10_000, 100_000) if quick else (10_000, 100_000, 1_000_000)
    for t in tori:
        name = f"torus_{t}.ply"
        torus_ply(tmp / name, t)
        out.append((f"torus_{t}", parse_scene(torus_scene(name)), str(tmp)))
    return out


def run(repeats: int, quick: bool) -> dict[str, Any]:
    engine = Engine("cpu", stand_in=False)
    rows = []
    try:
        with tempfile.TemporaryDirectory() as d:
            for name, scene, sdir in cases(Path(d), quick):
                engine.render(scene, scene_dir=sdir)  # warm: the variant built
                est = estimate(engine, scene, scene_dir=sdir)
                measured = _measure(engine, scene, sdir, repeats)
                part = est.parts[0]
                rows.append(
                    {
                        "scene": name,
                        "size": f"{scene.image.width}x{scene.image.height}x{scene.image.samples}",
                        "predicted_s": est.seconds,
                        "measured_s": measured,
                        "ratio": est.seconds / measured,
                        "method": part["method"],
                        "probe_fraction": part["probe_fraction"],
                        "estimating_s": est.probe_seconds,
                    }
                )
                print(json.dumps(rows[-1]), flush=True)
    finally:
        engine.close()
    ratios = [r["ratio"] for r in rows]
    return {
        "rows": rows,
        "within_25pct": sum(0.75 <= x <= 1.25 for x in ratios) / len(ratios),
        "worst_factor": max(max(x, 1 / x) for x in ratios),
        "load": os.getloadavg(),
    }


def markdown(r: dict[str, Any]) -> str:
    lines = [
        "| scene | size | predicted (s) | measured (s) | ratio | method | probe | estimating (s) |",
        "|---|---|---:|---:|---:|---|---:|---:|",
    ]
    for x in r["rows"]:
        lines.append(
            f"| {x['scene']} | {x['size']} | {x['predicted_s']:.4f} | {x['measured_s']:.4f} | "
            f"{x['ratio']:.2f} | {x['method']} | {x['probe_fraction']:.0%} | {x['estimating_s']:.3f} |"
        )
    lines += [
        "",
        f"within +-25%: {r['within_25pct']:.0%} of {len(r['rows'])}; worst factor "
        f"{r['worst_factor']:.2f}; load average {', '.join(f'{v:.2f}' for v in r['load'])}",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = bench_parser(__doc__, out="artifacts/estimate", repeats=3)
    p.add_argument("--quick", action="store_true", help="smaller generated scenes")
    a = p.parse_args(argv)
    print(write_results(a.out, "estimate", run(a.repeats, a.quick), markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
