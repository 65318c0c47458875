"""``tessera export``: write a scene in another renderer's format.

    tessera export --pov SCENE.json [-o OUT.pov] [--width W --height H]
    tessera export --pov --example bench -o bench.pov

POV-Ray 3.7 SDL (see :mod:`tessera.formats.pov` for the mapping and its
approximations, which are also written as comments at the end of the file and
listed on stderr).  Without ``-o`` (or with ``-o -``) the SDL goes to stdout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import SceneError
from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from ._report import scene_errors


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``export`` subcommand."""
    p = subparsers.add_parser(
        "export",
        help="export a scene to another renderer's format (POV-Ray 3.7)",
        description="Export a Tessera scene as POV-Ray 3.7 SDL, for rendering the same scene "
        "with POV-Ray (see tessera.formats.pov for the mapping and its approximations).",
    )
    p.add_argument("scene", nargs="?", help="scene file (JSON); or use --example")
    p.add_argument("--example", metavar="NAME", help="export a shipped example")
    p.add_argument(
        "--pov", action="store_true", required=True, help="POV-Ray 3.7 SDL (the only format)"
    )
    p.add_argument("-o", "--output", metavar="FILE", help="output file (default: stdout)")
    p.add_argument("--width", type=int, metavar="W", help="image width (camera aspect ratio)")
    p.add_argument("--height", type=int, metavar="H", help="image height (camera aspect ratio)")
    p.add_argument("-q", "--quiet", action="store_true", help="do not list the approximations")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export the scene; exit status 2 on an invalid scene or usage, 1 on I/O errors."""
    from ..formats.pov import export_pov
    from ..scene import load_scene

    if (args.scene is None) == (args.example is None):
        print("tessera export: give a scene file or --example NAME (one of them)", file=sys.stderr)
        return EXIT_USAGE
    for name in ("width", "height"):
        v = getattr(args, name)
        if v is not None and v < 1:
            print(f"tessera export: --{name} must be >= 1", file=sys.stderr)
            return EXIT_USAGE
    try:
        if args.example is not None:
            from ..examples import example_path, load_example

            scene = load_example(args.example)
            source = f"example {args.example}"
            scene_dir = str(example_path(args.example).parent)
        else:
            scene = load_scene(args.scene)
            source = str(args.scene)
            scene_dir = str(Path(args.scene).resolve().parent)  # mesh files are relative to it
    except KeyError as e:
        print(f"tessera export: {e.args[0]}", file=sys.stderr)
        return EXIT_USAGE
    except SceneError as e:
        return scene_errors("export", "invalid scene", args.scene or args.example, e.errors)
    except OSError as e:
        print(f"tessera export: cannot read {args.scene}: {e}", file=sys.stderr)
        return EXIT_FAILURE
    try:
        exp = export_pov(
            scene, width=args.width, height=args.height, source=source, scene_dir=scene_dir
        )
    except SceneError as e:  # a mesh file that cannot be read
        return scene_errors("export", "invalid scene", args.scene or args.example, e.errors)
    if args.output in (None, "-"):
        sys.stdout.write(exp.text)
    else:
        try:
            Path(args.output).write_text(exp.text, encoding="utf-8")
        except OSError as e:
            print(f"tessera export: cannot write {args.output}: {e.strerror or e}", file=sys.stderr)
            return EXIT_FAILURE
    if not args.quiet:
        for note in exp.approximations:
            print(f"tessera export: approximation: {note}", file=sys.stderr)
    return EXIT_OK
