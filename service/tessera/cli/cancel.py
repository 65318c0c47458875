"""``tessera cancel ID...``: cancel queued or running jobs (exit 1 if any could not be)."""

from __future__ import annotations

import argparse

from . import EXIT_OK
from ._remote import add_connection_args, client, report


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "cancel",
        help="cancel jobs",
        description="Cancel queued or running jobs; a running job stops between tiles. "
        "A job that already finished is an error (exit 1).",
    )
    p.add_argument("ids", nargs="+", metavar="ID", help="job ids (j_...)")
    add_connection_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    status = EXIT_OK
    with client(args) as tc:
        for job_id in args.ids:
            try:
                job = tc.cancel_job(job_id)
                print(f"{job.id} {job.status}")
            except Exception as e:  # report() prints the known kinds, re-raises the rest
                status = max(status, report(args, e))
    return status
