"""CPU and wall ms of each phase of a warm ``tessera render`` of a scene file, in the order
``tessera.cli.main`` runs them (docs/bench/cli-startup.md).

    python docs/bench/cli_startup_phases.py service/tessera/examples/bench.json [--all]

``--all`` builds the parser of every command, as ``tessera render`` did before issue 26.
CPU time is ``time.process_time()``: every thread of the process (PoCL's, OpenBLAS's, the
PNG bands').
"""

from __future__ import annotations

import resource
import sys
import time

T = [("start", time.process_time(), time.perf_counter())]


def mark(name: str) -> None:
    T.append((name, time.process_time(), time.perf_counter()))


def main() -> None:
    import tessera.cli as cli

    mark("import tessera.cli")
    getattr(cli, "_one_blas_thread", lambda: None)()  # as cli.main does for render
    import numpy  # noqa: F401

    mark("import numpy")
    import tessera.scene.model  # noqa: F401

    mark("import pydantic + scene model")
    argv = ["render", sys.argv[1], "-o", "/tmp/cli-startup-phases.png", "-q"]
    parser = cli.build_parser(None if "--all" in sys.argv else ["render"])
    args = parser.parse_args(argv)
    mark("parser (the command modules' imports)")
    from tessera.cli import render as R

    getattr(R, "_keep_freed_memory", lambda: None)()  # as render's run() does
    fmt = R._output_format(args)
    scene, source, scene_dir = R._load(args)
    mark("load + validate scene")
    from tessera.engine import default_engine

    default_engine()
    mark("open engine (pyopencl, platforms, probe)")
    image, stats, passes = R._render(scene, args, scene_dir)
    mark("render (compile, program, tiles)")
    from tessera.jobs.results import encode_result

    data = encode_result(
        image, fmt, scene.image.encoding, stats, scene=scene, source=source, passes=passes
    )
    with open(args.output, "wb") as fh:
        fh.write(data)
    mark("encode + write")
    for (_, c0, w0), (n1, c1, w1) in zip(T, T[1:], strict=False):
        print(f"{n1:42s} cpu {1e3 * (c1 - c0):7.1f} ms  wall {1e3 * (w1 - w0):7.1f} ms")
    r = resource.getrusage(resource.RUSAGE_SELF)
    print(f"{'process total (rusage)':42s} cpu {1e3 * (r.ru_utime + r.ru_stime):7.1f} ms")


if __name__ == "__main__":
    main()
