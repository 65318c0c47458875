"""The host side of one scene in a fresh process, no kernel: parse and compile times (the BVH
build included), the BVH's node count and SAH cost and the compiled scene's device size,
printed as one JSON object (:mod:`tessera.bench.scale`).

    python -m tessera.bench.host_pipeline SCENE [STAGE]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..engine import compile_with_assets
from ..formats.cs1230 import load_any_scene
from ..scene import bvh


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0])
    stage = args[1] if len(args) > 1 else None
    t0 = time.perf_counter()
    scene = load_any_scene(path.read_bytes(), base_dir=path.parent, stage=stage)
    t1 = time.perf_counter()
    cs = compile_with_assets(scene, scene_dir=str(path.parent))
    t2 = time.perf_counter()
    n = int(cs.params["n_nodes"][0])
    sah = bvh.sah_cost(cs.nodes[:n]) if n else None
    print(
        json.dumps(
            {
                "parse_s": t1 - t0,
                "compile_s": t2 - t1,
                "sah": sah,
                "nodes": n,
                "device_mb": cs.nbytes() / 2**20,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
