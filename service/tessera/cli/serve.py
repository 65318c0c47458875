"""``tessera serve``: run the render service (FastAPI under uvicorn, one worker).

Every flag maps onto a setting of :class:`tessera.settings.Settings` and can be
given as a ``TESSERA_*`` environment variable instead; a flag wins over the
environment.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE

LOG_LEVELS = ("critical", "error", "warning", "info", "debug")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``serve`` to the ``tessera`` parser."""
    p = subparsers.add_parser(
        "serve",
        help="run the render service (HTTP API, job queue, web page)",
        description="Serve the Tessera HTTP API with one uvicorn worker that owns the "
        "OpenCL devices: POST /v1/render, durable jobs under /v1/jobs (SQLite and result "
        "files in the data directory), /docs, /metrics. Each option can also be set in the "
        "environment (names in brackets).",
    )
    p.add_argument("--host", help="address to bind [TESSERA_HOST] (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="port to bind [TESSERA_PORT] (default 8000)")
    p.add_argument(
        "--data-dir",
        type=Path,
        metavar="DIR",
        help="job store and results [TESSERA_DATA_DIR] (default ./data)",
    )
    p.add_argument(
        "--database",
        metavar="URL",
        help="the job store: postgresql://user:password@host:port/dbname, shared by several "
        "servers (pip install 'tessera[postgres]'; docs/cluster.md), or sqlite:///PATH "
        "[TESSERA_DATABASE_URL] (default: SQLite in the data directory)",
    )
    p.add_argument(
        "--shared-dir",
        type=Path,
        metavar="DIR",
        help="results and result cache here, a folder every server mounts "
        "[TESSERA_SHARED_DIR] (default: the data directory)",
    )
    p.add_argument(
        "--devices",
        metavar="SPEC",
        help="OpenCL devices: cpu, gpu, all, or a comma list of indices or name fragments "
        "[TESSERA_DEVICES] (default cpu)",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        help="where tiles render: this machine's devices (local) or every node of a Ray "
        "cluster (ray; pip install 'tessera[cluster]') [TESSERA_BACKEND] (default local)",
    )
    p.add_argument(
        "--ray-address",
        metavar="ADDRESS",
        help="the Ray cluster for --backend ray: auto (one running here), HOST:PORT of a "
        "head started with 'ray start --head', or local (a one-node cluster in the service) "
        "[TESSERA_RAY_ADDRESS] (default auto); the driver presents the cluster's token "
        "(RAY_AUTH_TOKEN or ~/.ray/auth_token)",
    )
    p.add_argument(
        "--api-key",
        action="append",
        dest="api_keys",
        metavar="KEY",
        help="require this bearer token (repeat for several) [TESSERA_API_KEYS=a,b]",
    )
    p.add_argument(
        "--tile-size", type=int, metavar="PX", help="tile edge in pixels [TESSERA_TILE_SIZE]"
    )
    p.add_argument(
        "--texture-dir",
        type=Path,
        metavar="DIR",
        help="folder that scene texture paths resolve in [TESSERA_TEXTURE_DIR]",
    )
    p.add_argument(
        "--max-running",
        type=int,
        metavar="N",
        help="jobs rendering at once [TESSERA_JOBS__MAX_RUNNING] (default 1)",
    )
    p.add_argument(
        "--max-queued",
        type=int,
        metavar="N",
        help="queued jobs before 429 [TESSERA_JOBS__MAX_QUEUED] (default 1000)",
    )
    p.add_argument(
        "--sync-timeout",
        type=float,
        metavar="SECONDS",
        help="time limit of POST /v1/render [TESSERA_LIMITS__SYNC_TIMEOUT_S] (default 120)",
    )
    p.add_argument(
        "--job-time-limit",
        type=float,
        metavar="SECONDS",
        help="longest a job may render; it fails past it [TESSERA_JOBS__TIME_LIMIT_S] "
        "(default 3600)",
    )
    p.add_argument("--log-level", choices=LOG_LEVELS, help="[TESSERA_LOG_LEVEL] (default info)")
    p.set_defaults(func=run)


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The settings the flags give (only those given), in Settings' shape."""
    out: dict[str, Any] = {}
    for flag in (
        "host",
        "port",
        "data_dir",
        "devices",
        "tile_size",
        "texture_dir",
        "log_level",
        "backend",
        "ray_address",
        "shared_dir",
    ):
        value = getattr(args, flag, None)
        if value is not None:
            out[flag] = value
    if args.api_keys:
        out["auth"] = {"api_keys": [k for k in args.api_keys if k]}
    jobs = {
        k: v
        for k, v in (
            ("max_running", args.max_running),
            ("max_queued", args.max_queued),
            ("time_limit_s", getattr(args, "job_time_limit", None)),
        )
        if v is not None
    }
    if jobs:
        out["jobs"] = jobs
    if args.sync_timeout is not None:
        out["limits"] = {"sync_timeout_s": args.sync_timeout}
    if getattr(args, "database", None):
        out["database"] = {"url": args.database}
    return out


def run(args: argparse.Namespace) -> int:
    """Build the settings (flags over environment) and serve until interrupted."""
    from pydantic import ValidationError

    from ..settings import Settings

    try:
        settings = Settings(**overrides(args))
    except ValidationError as e:
        for err in e.errors(include_url=False):
            where = ".".join(str(p) for p in err["loc"])
            print(f"tessera serve: {where}: {err['msg']}", file=sys.stderr)
        return EXIT_USAGE
    from ..api import serve
    from ..jobs.store import StoreUnavailable, open_store

    try:  # a store that cannot be opened (or is newer than this server) stops us here
        open_store(settings).close()
    except StoreUnavailable as e:
        print(f"tessera serve: database: {e}", file=sys.stderr)
        return EXIT_FAILURE

    try:
        serve(settings)
    except SystemExit as e:  # uvicorn exits 1 when it cannot bind
        return EXIT_FAILURE if e.code else EXIT_OK
    return EXIT_OK
