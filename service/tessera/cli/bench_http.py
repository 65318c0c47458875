"""``tessera bench-http``: POST /v1/render wall time against an in-process render of the
same scene (see :mod:`tessera.bench.http`).

    tessera bench-http [--scene bench] [--sizes 64x64,1280x720] [--n 15] [--server URL]
"""

from __future__ import annotations

import argparse

from . import EXIT_FAILURE


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench-http`` to the ``tessera`` parser."""
    p = subparsers.add_parser(
        "bench-http",
        help="benchmark the HTTP overhead of POST /v1/render",
        description="Median wall time of POST /v1/render (a fresh render each time: the "
        "result cache is bypassed) against tessera.render.render of the same scene in this "
        "process, per image size; prints the overhead in ms and %%.",
    )
    from ..bench.http import add_arguments

    add_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark."""
    from ..bench.http import main_args

    try:
        return main_args(args)
    except RuntimeError as e:  # the server could not start
        print(f"tessera bench-http: {e}")
        return EXIT_FAILURE
