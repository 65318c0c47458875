"""``tessera submit SCENE.json...``: queue scenes on a server as jobs (one batch), print the
job ids (the .glb/.obj/.ply mesh files beside a scene are uploaded first where the
server lacks them, and the scene names them as assets; ``--no-upload`` sends the names as
they are); ``--wait`` follows them with a progress bar and ``-o DIR`` saves the images.
``--quality flip=0.01`` / ``--budget 200ms`` set ``image.quality`` / ``image.budget_ms`` of
every scene (progressive jobs: one ``pass`` event per pass). ``--frames 1-48`` (one animated
scene) queues ONE sequence job of those frames (``--chunk N`` frames per task); ``-o DIR``
then saves each frame as DIR/<scene name>_0001.<ext>."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..imageio import FORMATS as _IMAGE_FORMATS
from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from ._args import add_quality_args
from ._remote import add_connection_args, client, follow, report
from .render import frame_path

FORMATS = tuple(_IMAGE_FORMATS)  # the service's table (GET /v1/formats)
# -o DIR's file names: the table's extensions, but .tif for TIFF as they always were
EXTENSIONS = {name: f.extension for name, f in _IMAGE_FORMATS.items()} | {"tiff": ".tif"}


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "submit",
        help="queue scene files as jobs on a server",
        description="Queue one or more scene files (JSON) on a Tessera server as one batch. "
        "Prints one job id per line. With --wait (or -o), follows each job with a progress "
        "bar on stderr and exits 1 if any failed or was canceled.",
    )
    p.add_argument("scenes", nargs="+", metavar="SCENE.json", help="scene files")
    p.add_argument("--priority", type=int, default=0, help="higher runs first (default 0)")
    p.add_argument("--name", help="a name for the job(s)")
    p.add_argument("--format", choices=FORMATS, help="image format (server default: png)")
    add_quality_args(p)
    p.add_argument(
        "--frames",
        metavar="LIST",
        help="one animated scene: render these frames of its animation as ONE sequence job "
        "(1-48, 1-240x2 for every second, 1,5,10-20)",
    )
    p.add_argument(
        "--chunk",
        type=int,
        metavar="N",
        help="with --frames: frames per task (server default: 8)",
    )
    p.add_argument("--wait", action="store_true", help="wait for the jobs to finish")
    p.add_argument(
        "-o",
        "--output-dir",
        metavar="DIR",
        type=Path,
        help="save each finished image to DIR/<scene name>.<ext> (implies --wait)",
    )
    p.add_argument("--timeout", type=float, metavar="S", help="give up waiting after S seconds")
    p.add_argument("--json", action="store_true", help="print the jobs as JSON")
    p.add_argument(
        "--no-upload",
        action="store_true",
        help="send mesh file names as they are (resolved in the server's asset folder) "
        "instead of uploading the .glb/.obj/.ply files beside each scene the server lacks",
    )
    add_connection_args(p)
    p.set_defaults(func=run)


def _output_names(paths: list[str], formats: list[str]) -> list[str]:
    """File names for the results: the scene file's stem, made unique within the batch."""
    names: list[str] = []
    seen: dict[str, int] = {}
    for p, fmt in zip(paths, formats, strict=True):
        ext = EXTENSIONS.get(fmt, "." + fmt)
        stem = Path(p).stem or "scene"
        n = seen.get(stem, 0)
        seen[stem] = n + 1
        names.append(f"{stem}{ext}" if n == 0 else f"{stem}-{n}{ext}")
    return names


def run(args: argparse.Namespace) -> int:
    wait = args.wait or args.output_dir is not None
    sources = [Path(s).name for s in args.scenes]
    if args.chunk is not None and args.frames is None:
        print("tessera submit: --chunk goes with --frames", file=sys.stderr)
        return EXIT_USAGE
    if args.frames is not None and len(args.scenes) != 1:
        print("tessera submit: --frames takes one animated scene file", file=sys.stderr)
        return EXIT_USAGE
    if args.chunk is not None and args.chunk < 1:
        print("tessera submit: --chunk must be a positive number of frames", file=sys.stderr)
        return EXIT_USAGE
    with client(args) as tc:
        extra = {}
        if args.frames is not None:
            extra = {"frames": args.frames, "chunk": args.chunk}
        try:
            jobs = tc.submit(
                list(args.scenes) if args.frames is None else args.scenes[0],
                priority=args.priority,
                name=args.name,
                format=args.format,
                quality=args.quality,
                budget_ms=args.budget,
                upload_assets=not args.no_upload,
                **extra,
            )
            if args.frames is not None:
                jobs = [jobs]
        except ValueError as e:  # quality/budget on a scene they cannot apply to
            print(f"tessera submit: {e}", file=sys.stderr)
            return EXIT_USAGE
        except Exception as e:  # report() prints the known kinds, re-raises the rest
            return report(args, e, sources=sources)
        if args.json:
            print(json.dumps([j.raw for j in jobs], indent=2))
        else:
            for job in jobs:
                print(job.id)
        sys.stdout.flush()
        if not wait:
            return EXIT_OK
        status = EXIT_OK
        if args.output_dir is not None:
            args.output_dir.mkdir(parents=True, exist_ok=True)
        names = _output_names(args.scenes, [j.format for j in jobs])
        for job, source, out_name in zip(jobs, sources, names, strict=True):
            try:
                follow(job, label=source, timeout=args.timeout)
                if job.status != "done":
                    print(
                        f"tessera submit: {source}: job {job.id} {job.status}"
                        + (f": {job.error}" if job.error else ""),
                        file=sys.stderr,
                    )
                    status = EXIT_FAILURE
                    continue
                if args.output_dir is not None and job.frames is not None:
                    for frame in job.frames:
                        path = job.save_frame(
                            frame, frame_path(str(args.output_dir / out_name), frame)
                        )
                    print(
                        f"{source}: wrote {len(job.frames)} frames to {args.output_dir}",
                        file=sys.stderr,
                    )
                elif args.output_dir is not None:
                    path = job.save(args.output_dir / out_name)
                    print(f"{source}: wrote {path}", file=sys.stderr)
            except Exception as e:
                status = max(status, report(args, e, sources=sources))
        return status
