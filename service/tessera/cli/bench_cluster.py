"""``tessera bench-cluster``: the Ray backend against the local one on this machine (see
:mod:`tessera.bench.cluster`).

    tessera bench-cluster [--quick] [--repeats N] [--out DIR]
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench-cluster",
        help="benchmark the backends: render worker process, Ray on 1 and 2 nodes, against in-process",
        description="Start real Ray clusters on this machine (one node over every core; two "
        "nodes pinned to one core each) and render the bench scene at 1280x720 and "
        "3840x2160 on them and on the local backend, interleaved; print medians, the "
        "throughput against local and the overhead per tile. Needs the 'cluster' extra.",
    )
    p.add_argument("--quick", action="store_true", help="one small size, two repeats (a smoke run)")
    p.add_argument(
        "--repeats", type=int, metavar="N", help="frames per configuration and size (default 5)"
    )
    p.add_argument("--out", metavar="DIR", help="write cluster.json and cluster.md here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bench.cluster import main

    return main(args.out, quick=args.quick, repeats=args.repeats)
