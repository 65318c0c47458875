"""Sequence throughput: a 48-frame camera move over the bench example rendered by the
sequence renderer (``tessera.sequence``) against 48 independent warm renders of the same
frames (each frame's scene compiled and rendered on its own), interleaved, on one engine;
and a 1M-triangle static mesh under a moving camera (read and BVH built once).

    python -m tessera.bench.sequence [--frames 48] [--repeats 3] [--mesh-triangles 1000000]
                                     [--out artifacts/sequence]

Prints a markdown table and writes sequence.json beside it.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from ..engine import Engine
from ..examples import load_example
from ..scene.animation import scene_at
from ..scene.parse import parse_scene
from ..sequence import render_sequence
from ._results import bench_parser, write_results
from .scale import torus_ply, torus_scene


def orbit(doc: dict, frames: int) -> dict:
    """``doc`` with a camera that circles the look-at point over ``frames`` frames."""
    import math

    cam = doc["camera"]
    ex, ey, ez = cam["eye"]
    lx, _, lz = cam["look_at"]
    r = math.hypot(ex - lx, ez - lz)
    keys = []
    for k in range(5):
        a = k / 4 * math.pi / 2
        keys.append(
            {
                "frame": 1 + k * (frames - 1) / 4,
                "value": [lx + r * math.sin(a), ey, lz + r * math.cos(a)],
            }
        )
    doc = dict(doc)
    doc["animation"] = {
        "frame_start": 1,
        "frame_end": frames,
        "tracks": [
            {"target": "camera", "property": "eye", "interpolation": "smooth", "keys": keys}
        ],
    }
    return doc


def _sequence(engine: Engine, scene, frames: list[int], scene_dir=None) -> float:
    t0 = time.perf_counter()
    for _ in render_sequence(engine, scene, frames, scene_dir=scene_dir):
        pass
    return time.perf_counter() - t0


def _independent(engine: Engine, scene, frames: list[int], scene_dir=None) -> float:
    t0 = time.perf_counter()
    for f in frames:
        engine.render(scene_at(scene, f), scene_dir=scene_dir)
    return time.perf_counter() - t0


def run(frames: int, repeats: int, mesh_triangles: int) -> dict[str, Any]:
    engine = Engine("cpu", stand_in=False)
    try:
        doc = load_example("bench").model_dump(mode="json")
        scene = parse_scene(orbit(doc, frames))
        fl = scene.animation.frames()
        _independent(engine, scene, fl[:2])  # warm: variants built, caches loaded
        seq, ind = [], []
        for _ in range(repeats):
            seq.append(_sequence(engine, scene, fl))
            ind.append(_independent(engine, scene, fl))
        out: dict[str, Any] = {
            "frames": frames,
            "repeats": repeats,
            "sequence_s": seq,
            "independent_s": ind,
            "throughput_ratio": statistics.median(ind) / statistics.median(seq),
        }
        if mesh_triangles:
            with tempfile.TemporaryDirectory() as d:
                torus_ply(Path(d) / "torus.ply", mesh_triangles)
                mdoc = orbit(torus_scene("torus.ply"), 8)
                mscene = parse_scene(mdoc)
                mf = mscene.animation.frames()
                times = []
                t0 = time.perf_counter()
                for _fr in render_sequence(engine, mscene, mf, scene_dir=d):
                    times.append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                t_ind = _independent(engine, mscene, mf[:2], scene_dir=d)
                out["mesh"] = {
                    "triangles": mesh_triangles,
                    "frames": len(mf),
                    "first_frame_s": times[0],
                    "later_frames_median_s": statistics.median(times[1:]),
                    "independent_two_frames_s": t_ind,
                }
        out["load"] = os.getloadavg()
        return out
    finally:
        engine.close()


def markdown(r: dict[str, Any]) -> str:
    lines = [
        f"Sequence of {r['frames']} frames (bench example, camera orbit), median of {r['repeats']}:",
        "",
        "| mode | wall (s) | frames/s |",
        "|---|---:|---:|",
    ]
    for name, key in (
        ("sequence renderer", "sequence_s"),
        ("independent warm renders", "independent_s"),
    ):
        m = statistics.median(r[key])
        lines.append(f"| {name} | {m:.3f} | {r['frames'] / m:.1f} |")
    lines += ["", f"throughput, sequence / independent: {r['throughput_ratio']:.2f}x", ""]
    if "mesh" in r:
        m = r["mesh"]
        lines.append(
            f"{m['triangles']:,}-triangle static mesh, {m['frames']} frames: first frame "
            f"{m['first_frame_s']:.2f} s (read + BVH), later frames {m['later_frames_median_s']:.3f} s "
            f"median; two independent renders of it {m['independent_two_frames_s']:.2f} s"
        )
    lines.append(f"load average {', '.join(f'{x:.2f}' for x in r['load'])}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = bench_parser(__doc__, out="artifacts/sequence", repeats=3)
    p.add_argument("--frames", type=int, default=48)
    p.add_argument("--mesh-triangles", type=int, default=1_000_000)
    a = p.parse_args(argv)
    print(write_results(a.out, "sequence", run(a.frames, a.repeats, a.mesh_triangles), markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
