"""``tessera examples``: list the shipped example scenes (``--json`` for machines,
``--show NAME`` prints one scene's JSON)."""

from __future__ import annotations

import argparse
import json
import sys

from . import EXIT_OK, EXIT_USAGE


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "examples",
        help="list the shipped example scenes",
        description="List the example scenes shipped with Tessera; render one with "
        "'tessera render --example NAME -o out.png'.",
    )
    p.add_argument("--json", action="store_true", help="print {name: description} as JSON")
    p.add_argument("--show", metavar="NAME", help="print the scene JSON of one example")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..examples import DESCRIPTIONS, example_text, list_examples

    if args.show is not None:
        try:
            sys.stdout.write(example_text(args.show))
        except KeyError as e:
            print(f"tessera examples: {e.args[0]}", file=sys.stderr)
            return EXIT_USAGE
        return EXIT_OK
    names = list_examples()
    if args.json:
        print(json.dumps({n: DESCRIPTIONS.get(n, "") for n in names}, indent=2))
        return EXIT_OK
    width = max(len(n) for n in names)
    for n in names:
        print(f"{n:<{width}}  {DESCRIPTIONS.get(n, '')}")
    return EXIT_OK
