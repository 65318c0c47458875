"""``tessera validate SCENE.json ...``: check scenes as the server would, without rendering.

Each file goes through the API's own acceptance (``api/prepare.py``: JSON, the scene
rules, the limits of ``tessera serve``'s settings from the environment, textures and
meshes read and checked, the compiled-size estimate), so the messages are the API's,
each limit naming its setting. Exit status 0 when every file is accepted, 2 when one is
not (1 when a file cannot be read).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "validate",
        help="check scene files as the server would, without rendering",
        description="Check each scene (Tessera or CS1230 JSON) with the server's rules and "
        "limits (TESSERA_LIMITS__* as for tessera serve) and print what is wrong, by JSON "
        "path. Nothing is rendered. Exit status 0: all valid; 2: some are not.",
    )
    p.add_argument("scenes", nargs="+", metavar="SCENE", help="scene files")
    p.add_argument(
        "--texture-dir",
        metavar="DIR",
        help="where texture and mesh paths resolve, as the server's --texture-dir "
        "(default: each scene's own folder, as tessera render reads them)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print only what is wrong")
    p.set_defaults(func=run)


def check(path: Path, texture_dir: Path | None) -> list[str]:
    """What is wrong with the scene file ``path`` (empty: the server accepts it); the
    lines are the API's error messages, ``path: message`` for each field."""
    from ..api.errors import HTTPError, name_setting
    from ..api.prepare import prepare_render
    from ..errors import LimitError, SceneError
    from ..settings import Settings

    body = path.read_bytes()
    limits = Settings().limits
    try:
        prepare_render(body, limits, texture_dir or path.resolve().parent)
    except (SceneError, LimitError, HTTPError) as e:
        errors = list(e.errors) or []
        if not errors:
            return [name_setting(getattr(e, "message", None) or str(e))]
        return [name_setting(str(err)) for err in errors]
    return []


def run(args: argparse.Namespace) -> int:
    texture_dir = Path(args.texture_dir) if args.texture_dir else None
    status = EXIT_OK
    for name in args.scenes:
        path = Path(name)
        try:
            problems = check(path, texture_dir)
        except OSError as e:
            print(f"tessera validate: cannot read {name}: {e.strerror or e}", file=sys.stderr)
            status = max(status, EXIT_FAILURE) if status != EXIT_USAGE else status
            continue
        if problems:
            n = len(problems)
            print(f"{name}: invalid ({n} error{'s' if n != 1 else ''}):", file=sys.stderr)
            for line in problems:
                print(f"  {line}", file=sys.stderr)
            status = EXIT_USAGE
        elif not args.quiet:
            print(f"{name}: ok")
    return status
