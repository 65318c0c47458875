"""``tessera devices``: a server's OpenCL devices, their health and their work so far;
``--local``: this machine's OpenCL devices, with no server (the indices ``--devices``
takes, and which CPU devices the type selectors leave out)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from . import EXIT_FAILURE, EXIT_OK
from ._remote import add_connection_args, client, report


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "devices",
        help="list a server's devices (or --local: this machine's)",
        description="The OpenCL devices of a running server: type, platform, health, "
        "tiles rendered, busy time and rays traced, and the node of each on a Ray cluster. "
        "With --local: the OpenCL devices of this machine, no server needed.",
    )
    p.add_argument("--json", action="store_true", help="print the devices as JSON")
    p.add_argument(
        "--local",
        action="store_true",
        help="this machine's OpenCL devices (global indices, as --devices takes them)",
    )
    add_connection_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.local:
        return run_local(args)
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
    nodes = [node_of(d.raw) for d in devices]
    with_node = any(nodes)  # a Ray cluster: the same model on every node reads apart
    print(
        f"{'ID':>2}  {'TYPE':<5} {'HEALTH':<9} {'TILES':>7} {'BUSY':>9} {'RAYS':>14}  "
        + ("NODE  " if with_node else "")
        + "NAME (PLATFORM)"
    )
    for d, node in zip(devices, nodes, strict=True):
        health = "ok" if d.healthy else "unhealthy"
        print(
            f"{d.id:>2}  {d.type:<5} {health:<9} {d.tiles:>7} {d.busy_seconds:>8.2f}s "
            f"{d.rays:>14}  "
            + (f"{node or '-'}  " if with_node else "")
            + f"{d.name} ({d.platform})"
        )
        if d.error:
            print(f"    error: {d.error.splitlines()[0][:200]}")
    return EXIT_OK


def node_of(raw: dict[str, Any]) -> str | None:
    """Where a device of a Ray cluster is (host, else address); None for local devices."""
    if raw.get("backend") != "ray":
        return None
    return raw.get("host") or raw.get("node") or raw.get("node_id")


def local_devices() -> list[dict[str, Any]]:
    """This machine's OpenCL devices: each device's fields and whether ``cpu``/``all``
    choose it (a CPU seen through a second platform is left out, device/select.py)."""
    import dataclasses

    from ..device.select import duplicate_cpus, list_devices

    devices = list_devices()
    left_out = duplicate_cpus(devices)
    out = []
    for info, _ in devices:
        entry = dataclasses.asdict(info)
        entry["left_out"] = info.index in left_out
        out.append(entry)
    return out


def run_local(args: argparse.Namespace) -> int:
    try:
        devices = local_devices()
    except ImportError as e:
        print(f"tessera devices: OpenCL is not available here: {e}", file=sys.stderr)
        return EXIT_FAILURE
    if args.json:
        print(json.dumps({"devices": devices}, indent=2))
        return EXIT_OK
    if not devices:
        print("no OpenCL devices (install an ICD, e.g. apt install pocl-opencl-icd)")
        return EXIT_FAILURE
    print(f"{'ID':>2}  {'TYPE':<11} {'UNITS':>5} {'FP64':<4}  NAME (PLATFORM, DRIVER)")
    for d in devices:
        note = "  [left out by cpu/all: same CPU as another platform's]" if d["left_out"] else ""
        print(
            f"{d['index']:>2}  {d['type']:<11} {d['compute_units']:>5} "
            f"{'yes' if d['fp64'] else 'no':<4}  {d['name']} ({d['platform']}, {d['driver']})"
            + note
        )
    return EXIT_OK
