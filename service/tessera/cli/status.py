"""``tessera status [ID]``: one job's state, or a table of the server's jobs."""

from __future__ import annotations

import argparse
import json
from datetime import datetime
from typing import TYPE_CHECKING

from . import EXIT_OK
from ._remote import add_connection_args, client, report, tiles_text

if TYPE_CHECKING:
    import tessera_client

STATUSES = ("waiting", "queued", "running", "done", "failed", "canceled")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "status",
        help="show a job, or list the jobs of a server",
        description="With an ID: that job's state, progress and timings. Without: the "
        "newest jobs (optionally of one --status), one per line.",
    )
    p.add_argument("id", nargs="?", metavar="ID", help="a job id (j_...)")
    p.add_argument("--status", choices=STATUSES, help="list only jobs in this state")
    p.add_argument("--limit", type=int, default=50, help="jobs to list (default 50)")
    p.add_argument("--json", action="store_true", help="print the server's JSON")
    add_connection_args(p)
    p.set_defaults(func=run)


def _when(value: datetime | None) -> str:
    return value.strftime("%Y-%m-%d %H:%M:%S") if value is not None else "-"


def describe(job: tessera_client.Job) -> list[str]:
    """The lines ``tessera status ID`` prints for a job."""
    p = job.progress
    lines = [
        f"job       {job.id}" + (f"  ({job.name})" if job.name else ""),
        f"status    {job.status}",
        f"progress  {tiles_text(p.tiles_done, p.tiles_total, bool(job.raw.get('cache_hit')))}",
        f"image     {job.width}x{job.height} {job.format}",
        f"priority  {job.priority}",
        f"created   {_when(job.created_at)}",
        f"started   {_when(job.started_at)}",
        f"finished  {_when(job.finished_at)}",
    ]
    if job.batch:
        lines.append(f"batch     {job.batch} #{job.index}")
    if job.error:
        lines.append(f"error     {job.error}")
    s = job.stats
    if s is not None:
        lines.append(
            f"render    {s.render_seconds:.3f} s, {s.rays} rays "
            f"({s.rays_per_second / 1e6:.2f} Mrays/s), {s.tiles} tiles on {', '.join(s.devices)}"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    with client(args) as tc:
        try:
            if args.id:
                job = tc.get_job(args.id)
                print(json.dumps(job.raw, indent=2) if args.json else "\n".join(describe(job)))
                return EXIT_OK
            page = tc.list_jobs(status=args.status, limit=args.limit)
        except Exception as e:  # report() prints the known kinds, re-raises the rest
            return report(args, e)
    if args.json:
        print(json.dumps({"jobs": [j.raw for j in page.jobs], "total": page.total}, indent=2))
        return EXIT_OK
    if not page.jobs:
        print("no jobs")
        return EXIT_OK
    print(f"{'ID':<20} {'STATUS':<9} {'TILES':>11} {'PRI':>4} {'SIZE':>11}  {'CREATED':<19}  NAME")
    for j in page.jobs:
        cached = bool(j.raw.get("cache_hit")) and not j.progress.tiles_total
        tiles = "cached" if cached else f"{j.progress.tiles_done}/{j.progress.tiles_total}"
        size = f"{j.width}x{j.height}"
        print(
            f"{j.id:<20} {j.status:<9} {tiles:>11} {j.priority:>4} {size:>11}  "
            f"{_when(j.created_at):<19}  {j.name or ''}"
        )
    if page.total > len(page.jobs):
        print(f"({len(page.jobs)} of {page.total}; --limit for more)")
    return EXIT_OK
