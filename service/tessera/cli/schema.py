"""``tessera schema``: print the JSON Schema of the scene format (the pydantic model's)."""

from __future__ import annotations

import argparse
import json

from . import EXIT_OK


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "schema",
        help="print the JSON Schema of a scene",
        description="Print the JSON Schema of the Tessera scene format, version 1.",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..scene import Scene

    print(json.dumps(Scene.model_json_schema(), indent=2))
    return EXIT_OK
