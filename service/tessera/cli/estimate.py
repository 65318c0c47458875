"""``tessera estimate SCENE``: what rendering a scene would take on this machine's devices,
from a compile and a probe render (``tessera.estimate``), without rendering it whole.

    tessera estimate SCENE.json [--frames 1-48] [--devices SPEC] [--json]

A server answers the same question for its own devices at ``POST /v1/estimate``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import SceneError, TesseraError
from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from ._report import scene_errors


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "estimate",
        help="predict a scene's render time on this machine",
        description="Compile the scene and render a probe of its frame on this machine's "
        "devices, then print the predicted seconds per frame (compile, render, encode).",
    )
    p.add_argument("scene", help="scene file (JSON; a CS1230 scenefile too)")
    p.add_argument("--frames", metavar="LIST", help="frames of an animated scene (1-48, ...)")
    p.add_argument("--devices", metavar="SPEC", help="OpenCL devices (default cpu)")
    p.add_argument("--json", action="store_true", help="print the estimate as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..engine import Engine
    from ..estimate import estimate
    from ..formats.cs1230 import load_any_scene
    from ..scene.animation import parse_frames

    path = Path(args.scene)
    try:
        scene = load_any_scene(path.read_bytes(), base_dir=path.resolve().parent)
        frames = None
        if args.frames is not None:
            if scene.animation is None:
                print(
                    f"tessera estimate: --frames needs an animation block in {path}",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            frames = parse_frames(args.frames)
    except OSError as e:
        print(f"tessera estimate: cannot read {path}: {e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE
    except SceneError as e:
        return scene_errors("estimate", "invalid scene", str(path), e.errors)
    except ValueError as e:
        print(f"tessera estimate: --frames: {e}", file=sys.stderr)
        return EXIT_USAGE
    engine = Engine(args.devices, stand_in=False)
    try:
        est = estimate(engine, scene, frames=frames, scene_dir=str(path.resolve().parent))
    except SceneError as e:
        return scene_errors("estimate", "invalid scene", str(path), e.errors)
    except TesseraError as e:
        print(f"tessera estimate: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILURE
    finally:
        engine.close()
    d = est.as_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return EXIT_OK
    print(f"{d['seconds']:.3f} s per frame, {d['total_seconds']:.3f} s for {d['frames']} frame(s)")
    for p in d["parts"]:
        at = f"frame {p['frame']}: " if p["frame"] is not None else ""
        print(
            f"  {at}compile {p['compile_seconds']:.3f} s + render {p['render_seconds']:.3f} s + "
            f"encode {p['encode_seconds']:.3f} s ({p['method']}, probe {p['probe_fraction']:.0%} "
            "of the pixels)"
        )
    print(f"(estimating took {d['probe_seconds']:.2f} s)")
    return EXIT_OK
