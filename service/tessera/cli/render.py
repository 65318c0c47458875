"""``tessera render``: render a scene file (or a shipped example) to an image file.

    tessera render SCENE.json -o out.png [--samples N] [--max-depth D] [--tile T]
                   [--width W] [--height H] [--encoding srgb|linear] [--format F]
                   [--reference] [--devices SPEC]
    tessera render --example showcase -o showcase.exr
    tessera render SCENE.json -o out.png --quality flip=0.01 [--budget 200ms]
    tessera render SCENE.json --frames 1-48 -o out/frame_####.png

The scene is validated first (each problem printed as ``path: message``,
exit status 2); the overrides replace fields of ``image`` and are validated
by the same model (``--samples 3`` is rejected like ``"samples": 3``).  The
image is written with :mod:`tessera.imageio`, carrying the render's
statistics as metadata, and a short report goes to stdout (to stderr when
the image itself goes to stdout with ``-o -``). ``--quality`` / ``--budget`` set
``image.quality`` / ``image.budget_ms``: progressive refinement (tessera.progressive), the
budget counted from the start of the render.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from pydantic import ValidationError

from ..errors import FieldError, SceneError, TesseraError
from ..formats.cs1230 import load_any_scene
from ..formats.cs1230.settings import infer_stage, valid_keys
from ..formats.model_file import is_model_file, scene_for_model
from ..imageio import FORMATS, format_for_path, parse_format
from ..jobs.results import encode_result
from ..scene import Scene
from ..scene.meshes import expand_mesh_files
from ..scene.model import Image
from ..scene.parse import errors_from_validation
from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from ._args import add_quality_args, non_negative, positive
from ._report import scene_errors

# (flag, image field) for the overrides, in the order they are reported.
OVERRIDES: tuple[tuple[str, str], ...] = (
    ("width", "width"),
    ("height", "height"),
    ("samples", "samples"),
    ("max_depth", "max_depth"),
    ("encoding", "encoding"),
    ("quality", "quality"),
    ("budget", "budget_ms"),
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a scene file or a shipped example to an image",
        description="Render a Tessera scene (JSON) to an image file. The image size, samples, "
        "depth and encoding come from the scene unless overridden here.",
    )
    p.add_argument(
        "scene",
        nargs="?",
        help="scene file (JSON), or a model file (.glb, .gltf, .obj, .ply) rendered with its "
        "own camera and lights or a default framing; or use --example",
    )
    p.add_argument(
        "--example", metavar="NAME", help="render a shipped example (see 'tessera examples')"
    )
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="FILE",
        help="image file to write; its extension picks the format unless --format; '-' = stdout",
    )
    p.add_argument(
        "--format",
        metavar="F",
        help=f"image format: {', '.join(FORMATS)} (exr = half float, exr32 = 32-bit float)",
    )
    p.add_argument(
        "--samples", type=positive, metavar="N", help="samples per pixel (a perfect square)"
    )
    p.add_argument("--max-depth", type=non_negative, metavar="D", help="recursion depth (0-16)")
    p.add_argument("--width", type=positive, metavar="W", help="image width in pixels")
    p.add_argument("--height", type=positive, metavar="H", help="image height in pixels")
    p.add_argument(
        "--encoding", choices=("srgb", "linear"), help="8-bit encoding (overrides image.encoding)"
    )
    add_quality_args(p)
    p.add_argument(
        "--tile", type=positive, metavar="T", help="tile edge in pixels (engine default)"
    )
    p.add_argument(
        "--devices",
        metavar="SPEC",
        help="OpenCL devices for the engine (e.g. 'cpu', 'all', '0,1'; default TESSERA_DEVICES or cpu)",
    )
    p.add_argument(
        "--reference",
        action="store_true",
        help="render with the float64 NumPy reference renderer instead of OpenCL (slow)",
    )
    p.add_argument(
        "--stage",
        choices=("intersect", "illuminate"),
        help="CS1230 scenefiles: render as that course stage did (default: the stage its "
        "folder names, intersect/ or illuminate/, else illuminate settings)",
    )
    p.add_argument(
        "--course-settings",
        metavar="KEY=VALUE[,KEY=VALUE...]",
        help="CS1230 scenefiles: the course's switches on top of the stage: " + valid_keys(),
    )
    p.add_argument(
        "--frames",
        metavar="LIST",
        help="render these frames of the scene's animation: 1-48, 1-240x2 (every second), "
        "1,5,10-20, or 'all' (its whole range); #### in -o becomes the frame number "
        "(out/frame_####.png), else _#### is put before the suffix",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=run)


def _print_override_errors(
    errors: list[FieldError], args: argparse.Namespace, overrides: dict[str, Any], source: str
) -> None:
    """Errors of the image with the flags applied: each one at an overridden field is the
    flag's ("--max-depth 20: ..."); any other is the scene's, now broken by a flag."""
    flags = {field: flag for flag, field in OVERRIDES}
    for e in errors:
        field = e.path.removeprefix("image.").split(".", 1)[0].split("[", 1)[0]
        if e.path.startswith("image.") and field in overrides:
            flag = "--" + flags[field].replace("_", "-")
            value = getattr(args, flags[field])
            print(f"tessera render: {flag} {value}: {e.message}", file=sys.stderr)
        else:
            given = ", ".join(f"--{flags[f].replace('_', '-')}" for f in overrides)
            print(f"tessera render: {source} with {given}: {e}", file=sys.stderr)


def apply_overrides(scene: Scene, overrides: dict[str, Any]) -> Scene:
    """``scene`` with fields of ``image`` replaced, validated by the model (SceneError on a bad value)."""
    if not overrides:
        return scene
    data = scene.image.model_dump()
    data.update(overrides)
    try:
        image = Image.model_validate(data)
    except ValidationError as e:
        raise SceneError(errors_from_validation(e, prefix="image")) from None
    return scene.model_copy(update={"image": image})


def _load(args: argparse.Namespace) -> tuple[Scene, str, str | None]:
    """(scene, name for messages, directory for relative texture paths)."""
    if args.example is not None:
        from ..examples import example_path, load_example

        try:
            scene = load_example(args.example)
        except KeyError as e:
            raise _UsageError(str(e.args[0])) from None
        return scene, f"example {args.example!r}", str(example_path(args.example).parent)
    path = Path(args.scene)
    if is_model_file(path):  # glTF/OBJ/PLY: the file as a whole scene (formats/model_file.py)
        if not path.is_file():
            raise _UsageError(f"cannot read model {path}: not a file")
        notes: list[str] = []
        scene = scene_for_model(path, width=args.width, height=args.height, notes=notes)
        for n in notes:
            print(f"tessera render: note: {n}", file=sys.stderr)
        return scene, str(path), str(path.resolve().parent)
    inferred, why = (None, None) if args.stage is not None else infer_stage(path)
    info: dict = {}
    try:
        # A Tessera scene or a CS1230 scenefile (detected by its globalData/cameraData keys).
        scene = load_any_scene(
            path.read_bytes(),
            base_dir=path.resolve().parent,
            stage=args.stage,
            course_settings=args.course_settings,
            default_stage=inferred,
            report=info,
        )
    except OSError as e:
        raise _UsageError(f"cannot read scene {path}: {e.strerror or e}") from None
    if "course_settings" in info:
        args.course = info["course_settings"]
        args.course_note = {
            "stated": "stated",
            "inferred": f"inferred: {why}",
            "default": "the default",
        }[info["stage_source"]]
    # glTF and OBJ+MTL mesh objects become their parts (scene/meshes.py).
    scene = expand_mesh_files(scene, path.resolve().parent)
    return scene, str(path), str(path.resolve().parent)


class _UsageError(Exception):
    """Bad input that is not a scene rule (exit status 2)."""


def _output_format(args: argparse.Namespace) -> str:
    if args.format is not None:
        return parse_format(args.format)
    if args.output == "-":
        return "png"
    return format_for_path(args.output)


def _keep_freed_memory() -> None:
    """glibc: keep freed blocks of up to 32 MiB in the heap for the next allocation instead
    of unmapping them (and re-faulting every page when NumPy asks again).

    glibc raises these thresholds itself once a large block is freed, which the CPU probe
    build happened to do before every render; with the probe recorded on disk the tile
    assembly and the PNG bands page-faulted 50,000 times more (25 ms of system time on
    the bench scene, docs/bench/cli-startup.md). A short-lived process, so the memory
    kept is no concern; elsewhere (not glibc) this does nothing."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        libc.mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, 64 << 20)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):  # no mallopt (not glibc): the allocator's defaults
        pass


def run(args: argparse.Namespace) -> int:
    _keep_freed_memory()
    if (args.scene is None) == (args.example is None):
        print("tessera render: give a scene file or --example NAME (not both)", file=sys.stderr)
        return EXIT_USAGE
    if args.reference and (args.quality is not None or args.budget is not None):
        print(
            "tessera render: --quality and --budget refine on the OpenCL engine; "
            "not with --reference",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        fmt = _output_format(args)
        scene, source, scene_dir = _load(args)
    except SceneError as e:
        return scene_errors(
            "render",
            "invalid scene",
            args.scene if args.example is None else f"example {args.example!r}",
            e.errors,
            count=True,
        )
    except (_UsageError, ValueError) as e:
        print(f"tessera render: {e}", file=sys.stderr)
        return EXIT_USAGE
    overrides = {
        field: getattr(args, flag) for flag, field in OVERRIDES if getattr(args, flag) is not None
    }
    try:
        scene = apply_overrides(scene, overrides)
    except SceneError as e:  # a flag's value, not the file: blame the flag
        _print_override_errors(e.errors, args, overrides, source)
        return EXIT_USAGE

    report = sys.stderr if args.output == "-" else sys.stdout
    if args.frames is not None:
        return _run_sequence(args, scene, source, scene_dir, fmt)
    try:
        image, stats, passes = _render(scene, args, scene_dir)
    except SceneError as e:  # rules only the compiler can check (textures, ...)
        return scene_errors("render", "invalid scene", source, e.errors, count=True)
    except TesseraError as e:
        print(f"tessera render: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILURE
    except ImportError as e:
        print(f"tessera render: the renderer is not available: {e}", file=sys.stderr)
        return EXIT_FAILURE

    course = getattr(args, "course", None)
    if course is not None:  # the course's switches, recorded in the image's metadata
        stats["course_settings"] = ",".join(f"{k}={v}" for k, v in course.metadata().items())
    t0 = time.perf_counter()
    data = encode_result(
        image, fmt, scene.image.encoding, stats, scene=scene, source=source, passes=passes
    )
    try:
        if args.output == "-":
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()
        else:
            with open(args.output, "wb") as fh:
                fh.write(data)
    except OSError as e:
        print(f"tessera render: cannot write {args.output}: {e.strerror or e}", file=sys.stderr)
        return EXIT_FAILURE
    encode_seconds = time.perf_counter() - t0
    if not args.quiet:
        _report(report, args, scene, fmt, stats, encode_seconds)
    return EXIT_OK


def frame_path(pattern: str, frame: int) -> str:
    """The file of ``frame``: the last run of '#' in ``pattern`` becomes the frame number
    padded to its length (``frame_####.png`` -> ``frame_0007.png``); without one, ``_####``
    goes before the suffix."""
    import re

    runs = list(re.finditer(r"#+", pattern))
    if not runs:
        p = Path(pattern)
        return str(p.with_name(f"{p.stem}_{frame:04d}{p.suffix}"))
    m = runs[-1]
    return f"{pattern[: m.start()]}{frame:0{len(m.group())}d}{pattern[m.end() :]}"


def _run_sequence(
    args: argparse.Namespace, scene: Scene, source: str, scene_dir: str | None, fmt: str
) -> int:
    """--frames: every frame rendered on one engine and written to its own file."""
    from ..scene.animation import parse_frames

    if scene.animation is None:
        print(
            f"tessera render: --frames needs an animation block in {source} "
            "(docs/scene-format.md, Animation)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if args.reference or args.output == "-":
        print(
            "tessera render: --frames renders on the OpenCL engine to files "
            "(not with --reference or -o -)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        spec = args.frames.strip()
        frames = scene.animation.frames() if spec == "all" else parse_frames(spec)
    except ValueError as e:
        print(f"tessera render: --frames: {e}", file=sys.stderr)
        return EXIT_USAGE
    from ..engine import Engine
    from ..sequence import render_sequence

    # Variants are built before the first frame that needs them (no stand-in): nothing
    # is left compiling in the background when the last frame is written.
    engine = Engine(args.devices, stand_in=False)
    t0 = time.perf_counter()
    rays = 0
    try:
        for fr in render_sequence(engine, scene, frames, scene_dir=scene_dir, tile_size=args.tile):
            stats = fr.result.stats
            stats = dict(stats) if isinstance(stats, dict) else stats.as_dict()
            stats["renderer"] = "opencl"
            stats["frame"] = fr.frame
            stats["fps"] = scene.animation.fps
            rays += int(stats.get("rays", 0))
            path = frame_path(args.output, fr.frame)
            data = encode_result(
                fr.result.image, fmt, fr.scene.image.encoding, stats, scene=fr.scene, source=source
            )
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb") as fh:
                fh.write(data)
            if not args.quiet:
                print(
                    f"frame {fr.frame}: wrote {path} (render {stats['render_seconds']:.3f} s, "
                    f"host {fr.host_seconds:.3f} s)",
                    file=sys.stdout,
                )
    except SceneError as e:
        return scene_errors("render", "invalid scene", source, e.errors, count=True)
    except TesseraError as e:
        print(f"tessera render: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as e:
        print(f"tessera render: cannot write a frame: {e.strerror or e}", file=sys.stderr)
        return EXIT_FAILURE
    finally:
        engine.close()
    if not args.quiet:
        wall = time.perf_counter() - t0
        print(
            f"{len(frames)} frames in {wall:.2f} s ({len(frames) / wall:.1f} frames/s, "
            f"{rays / wall / 1e6:.1f} Mrays/s)",
            file=sys.stdout,
        )
    return EXIT_OK


def _render(
    scene: Scene, args: argparse.Namespace, scene_dir: str | None
) -> tuple[np.ndarray, dict[str, Any], dict[str, np.ndarray]]:
    """The linear image, a stats dict (RenderStats.as_dict() layout where it applies) and
    the render passes (image.passes; the reference computes its own)."""
    if args.reference:
        from ..reference import render_reference

        t0 = time.perf_counter()
        image = render_reference(scene, scene_dir=scene_dir)
        seconds = time.perf_counter() - t0
        stats: dict[str, Any] = {
            "renderer": "reference",
            "width": scene.image.width,
            "height": scene.image.height,
            "samples": scene.image.samples,
            "render_seconds": seconds,
            "total_seconds": seconds,
        }
        passes = {}
        if scene.image.extra_passes():
            from ..passes import asked
            from ..reference import render_reference_passes

            ref = render_reference_passes(scene, scene_dir=scene_dir)
            passes = {k: ref[k].astype(np.float32) for k in asked(scene.image) if k in ref}
        return image, stats, passes
    from ..progressive import is_progressive

    if is_progressive(scene):
        return (*_render_progressive(scene, args, scene_dir), {})
    from ..render import render

    result = render(scene, tile_size=args.tile, scene_dir=scene_dir, devices=args.devices)
    stats = result.stats.as_dict()
    stats["renderer"] = "opencl"
    return result.image, stats, result.passes


def _render_progressive(
    scene: Scene, args: argparse.Namespace, scene_dir: str | None
) -> tuple[np.ndarray, dict[str, Any]]:
    """image.quality / image.budget_ms: passes on the engine, the budget counted from here
    (the engine open)."""
    from ..engine import Engine, default_engine
    from ..progressive import render_progressive

    engine = default_engine() if args.devices is None else Engine(args.devices)
    try:
        result = render_progressive(engine, scene, tile_size=args.tile, scene_dir=scene_dir)
    finally:
        if args.devices is not None:
            engine.close()
    stats = result.stats
    stats["renderer"] = "opencl"
    return result.image, stats


def _report(
    out: TextIO,
    args: argparse.Namespace,
    scene: Scene,
    fmt: str,
    stats: dict[str, Any],
    encode_s: float,
) -> None:
    img = scene.image
    target = "stdout" if args.output == "-" else args.output
    enc = f", {img.encoding}" if FORMATS[fmt].eight_bit else ", linear"
    print(
        f"wrote {target} ({fmt}, {img.width}x{img.height}{enc}; encode {encode_s * 1000:.0f} ms)",
        file=out,
    )
    samples = f"{img.samples} per pixel"
    if img.adaptive is not None:
        samples += f", adaptive up to {img.adaptive.max_samples} ({stats.get('refined_pixels', 0)} pixels refined)"
    if stats["renderer"] == "reference":
        print(f"render   {stats['render_seconds']:.3f} s (float64 reference renderer)", file=out)
        print(f"samples  {samples}, max depth {img.max_depth}", file=out)
        _report_course(out, args)
        return
    print(
        f"render   {stats['render_seconds']:.3f} s  (compile {stats['compile_seconds']:.3f} s, "
        f"cache {stats['compile_cache']}; total {stats['total_seconds']:.3f} s)",
        file=out,
    )
    print(
        f"rays     {stats['rays'] / 1e6:.2f} M  ({stats['rays_per_second'] / 1e6:.1f} Mrays/s, "
        f"{stats['tiles']} tiles)",
        file=out,
    )
    if stats.get("stop_reason") is not None:
        samples = (
            f"{stats['samples_used']:.2f} per pixel on average, up to "
            f"{stats['samples_max']} (first pass {img.samples})"
        )
    print(f"samples  {samples}, max depth {img.max_depth}", file=out)
    if stats.get("stop_reason") is not None:
        _report_progressive(out, stats)
    _report_course(out, args)
    print(f"features {', '.join(stats['features']) or '-'}", file=out)
    print(f"skipped  {', '.join(stats['skipped']) or '-'}", file=out)
    if stats.get("devices"):
        per = stats.get("tiles_per_device") or {}
        devices = ", ".join(f"{d} ({per[d]} tiles)" if d in per else d for d in stats["devices"])
        print(f"devices  {devices}", file=out)


def _report_progressive(out: TextIO, stats: dict[str, Any]) -> None:
    metric, est, target = stats["error_metric"], stats["error_estimate"], stats["error_target"]
    unit = " dB" if metric == "psnr" else ""
    what = "no estimate (one pass)" if est is None else f"{metric} estimate {est:.4g}{unit}"
    if target is not None:
        what += f" (target {target:g}{unit})"
    if stats.get("budget_ms") is not None:
        what += f", budget {stats['budget_ms']:g} ms"
        if stats.get("first_pass_over_budget"):
            what += " (the first pass alone took longer)"
    print(f"passes   {stats['passes']}: {what}; stopped: {stats['stop_reason']}", file=out)


def _report_course(out: TextIO, args: argparse.Namespace) -> None:
    course = getattr(args, "course", None)
    if course is not None:
        print(f"course   {course.describe()} (stage {args.course_note})", file=out)
