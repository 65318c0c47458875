"""``tessera get ID -o FILE``: download a job's image (the format follows FILE's suffix
unless ``--format`` says otherwise; ``--partial`` takes the tiles done so far)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..imageio import EXTENSIONS as SUFFIXES
from ..imageio import FORMATS as _IMAGE_FORMATS
from . import EXIT_OK, EXIT_USAGE
from ._remote import add_connection_args, client, report

FORMATS = tuple(_IMAGE_FORMATS)  # the service's table (GET /v1/formats)


def format_for_suffix(path: Path) -> str | None:
    """``out.exr`` -> ``exr``; an unknown or missing suffix -> None."""
    return SUFFIXES.get(path.suffix.lower())


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "get",
        help="download a job's image",
        description="Write a finished job's image to FILE ('-' for stdout). The format is "
        "--format, else FILE's suffix (.png .jpg .tif .exr .hdr), else the job's.",
    )
    p.add_argument("id", metavar="ID", help="a job id (j_...)")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="where to write")
    p.add_argument("--format", choices=FORMATS, help="image format")
    p.add_argument(
        "--partial", action="store_true", help="the tiles finished so far (a running job)"
    )
    add_connection_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    to_stdout = args.output == "-"
    out = None if to_stdout else Path(args.output)
    fmt = args.format or (format_for_suffix(out) if out is not None else None)
    if out is not None and out.is_dir():
        print(f"tessera get: {out} is a folder: name the file", file=sys.stderr)
        return EXIT_USAGE
    if fmt is None and out is not None and out.suffix:
        # the server writes none of these: refuse rather than put PNG bytes in x.gif
        known = " ".join(sorted(SUFFIXES))
        print(
            f"tessera get: the server writes no {out.suffix} images; name a file ending "
            f"{known}, or pass --format ({', '.join(FORMATS)})",
            file=sys.stderr,
        )
        return EXIT_USAGE
    with client(args) as tc:
        try:
            data = tc.job_image(args.id, partial=args.partial, format=fmt)
            if out is None:
                sys.stdout.buffer.write(data)
                sys.stdout.flush()
            else:
                out.write_bytes(data)
                print(f"wrote {out} ({len(data)} bytes)", file=sys.stderr)
        except Exception as e:  # report() prints the known kinds, re-raises the rest
            return report(args, _with_flag(e))
    return EXIT_OK


def _with_flag(exc: Exception) -> Exception:
    """The server's 409 says "add ?partial=1" (its query parameter); here that is
    ``--partial``."""
    import tessera_client as tc

    if isinstance(exc, tc.APIError) and "?partial=1" in exc.message:
        exc.message = exc.message.replace("?partial=1", "--partial")
    return exc
