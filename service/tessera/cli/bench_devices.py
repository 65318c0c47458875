"""``tessera bench-devices``: throughput on 1 vs 2 OpenCL devices, tile sizes 16-256, and
the scheduler's overhead at the default tile size (see :mod:`tessera.bench.devices`).

    tessera bench-devices [--scene bench] [--repeats 5] [--tiles 16,32,64,128,256]
                          [--configs one,two,fission] [--quick] [--json results.json]
"""

from __future__ import annotations

import argparse

from . import EXIT_FAILURE


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench-devices",
        help="benchmark multi-device rendering (1 vs 2 devices, tile sizes, overhead)",
        description="Render a scene on one PoCL device, on two PoCL devices and on two "
        "sub-devices of the CPU, at each tile size; print medians of wall and CPU time, "
        "throughput, tiles per device and the scheduler's overhead.",
    )
    from ..bench.devices import add_arguments

    add_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bench.devices import main_args

    try:
        return main_args(args)
    except RuntimeError as e:  # a configuration's child process failed
        print(f"tessera bench-devices: {e}")
        return EXIT_FAILURE
