"""``tessera wait ID``: follow a job with a live progress bar on stderr (tiles done,
rays/s, ETA) until it finishes; exit 0 when it is done, 1 when it failed or was canceled."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import EXIT_FAILURE, EXIT_OK
from ._remote import add_connection_args, client, follow, report


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "wait",
        help="wait for a job, with a progress bar",
        description="Follow a job's progress events until it finishes. Exit status 0 when "
        "it is done, 1 when it failed, was canceled, or --timeout passed.",
    )
    p.add_argument("id", metavar="ID", help="a job id (j_...)")
    p.add_argument("--timeout", type=float, metavar="S", help="give up after S seconds")
    p.add_argument("-o", "--output", type=Path, metavar="FILE", help="then save the image")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_connection_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    with client(args) as tc:
        try:
            job = follow(tc.get_job(args.id), timeout=args.timeout, quiet=args.quiet)
            if job.status != "done":
                reason = f": {job.error}" if job.error else ""
                print(f"tessera wait: job {job.id} {job.status}{reason}", file=sys.stderr)
                return EXIT_FAILURE
            if args.output is not None:
                path = job.save(args.output, format=_format_of(args.output))
                print(f"wrote {path}", file=sys.stderr)
        except Exception as e:  # report() prints the known kinds, re-raises the rest
            return report(args, e)
    return EXIT_OK


def _format_of(path: Path) -> str | None:
    """The image format a file name asks for (None: the job's own)."""
    from .get import format_for_suffix

    return format_for_suffix(path)
