"""``tessera devices``: a server's OpenCL devices, their health and their work so far."""

from __future__ import annotations

import argparse
import json

from . import EXIT_OK
from ._remote import add_connection_args, client, report


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "devices",
        help="list a server's devices",
        description="The OpenCL devices of a running server: type, platform, health, "
        "tiles rendered, busy time and rays traced.",
    )
    p.add_argument("--json", action="store_true", help="print the server's JSON")
    add_connection_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    with client(args) as tc:
        try:
            devices = tc.devices()
        except Exception as e:  # report() prints the known kinds, re-raises the rest
            return report(args, e)
    if args.json:
        print(json.dumps({"devices": [d.raw for d in devices]}, indent=2))
        return EXIT_OK
    if not devices:
        print("no devices")
        return EXIT_OK
    print(
        f"{'ID':>2}  {'TYPE':<5} {'HEALTH':<9} {'TILES':>7} {'BUSY':>9} {'RAYS':>14}  NAME (PLATFORM)"
    )
    for d in devices:
        health = "ok" if d.healthy else "unhealthy"
        print(
            f"{d.id:>2}  {d.type:<5} {health:<9} {d.tiles:>7} {d.busy_seconds:>8.2f}s "
            f"{d.rays:>14}  {d.name} ({d.platform})"
        )
        if d.error:
            print(f"    error: {d.error.splitlines()[0][:200]}")
    return EXIT_OK
