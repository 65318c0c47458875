"""The child process of :func:`tessera.bench.timing.compile_times`: in a fresh process, the
time to import the engine and open it ("startup"), then the compile time and cache state of
the scene's variant at its first render and at a second one in the same process (memory),
printed as one JSON line.

    python -m tessera.bench.compile_child SCENE.json OPTIONS_JSON

With ``TESSERA_CACHE_DIR`` an empty folder the first render compiles cold; a second process
on that folder loads the program from the disk cache.
"""

from __future__ import annotations

import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    scene_path, options = sys.argv[1:] if argv is None else argv
    t0 = time.perf_counter()
    # Imported after t0: "startup" is what a new process pays before it can render.
    from ..engine import Engine
    from ..scene import load_scene
    from ..scene.compile import RenderOptions

    engine = Engine(stand_in=False)
    t1 = time.perf_counter()
    scene = load_scene(scene_path)
    opts = RenderOptions(**json.loads(options))
    first = engine.render(scene, options=opts)
    again = engine.render(scene, options=opts)
    print(
        json.dumps(
            {
                "startup": t1 - t0,
                "compile_seconds": first.stats.compile_seconds,
                "compile_cache": first.stats.compile_cache,
                "memory_seconds": again.stats.compile_seconds,
                "memory_cache": again.stats.compile_cache,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
