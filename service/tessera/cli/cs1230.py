"""``tessera cs1230 report``: the conformance table of the CS1230 course's images.

    tessera cs1230 report [--renderer reference|kernels] [--size WxH] [--row-step N]
                          [--scene SUBSTRING] [--out DIR] [--data DIR]

Renders every image of ``../shared/conformance/cs1230`` with the stage and course
settings it was made with (:data:`tessera.formats.cs1230.conformance.EXTRA` and the required
scenes), compares it with the course's image and prints the Markdown table of
docs/cs1230.md (exit status 1 when an image is over its bound).
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "cs1230",
        help="the CS1230 course's images: conformance report",
        description="Brown CSCI 1230 scenefiles: compare renders with the course's images.",
    )
    sub = p.add_subparsers(dest="cs1230_command", metavar="COMMAND", required=True)
    r = sub.add_parser(
        "report",
        help="print the conformance table (Markdown)",
        description=__doc__.split("\n\n")[2] if __doc__ else None,
    )
    from ..formats.cs1230.conformance import add_report_arguments

    add_report_arguments(r)
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..formats.cs1230.conformance import report

    return report(args)
