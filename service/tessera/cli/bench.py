"""``tessera bench``: run time against error on the shipped scene set (see :mod:`tessera.bench`).

    tessera bench [--quick] [--out DIR] [--scenes NAME ...] [--repeat N]
                  [--size WxH] [--truth-samples N] [--no-povray] [--no-process]
    tessera bench --quality [--quick] [--out DIR] [--scenes NAME ...] [--size WxH]

``--quick`` runs a small subset (a few scenes and sweep points at 128x72, the
speed section at 640x360) in under a minute on a 2-core machine; CI runs it
without asserting times.  Writes ``bench.json``, ``bench.md``,
``time_vs_error.png`` and ``heatmaps/`` under ``--out`` (default ``artifacts/bench``,
``artifacts/bench-quick`` with ``--quick``, ``artifacts/quality[-quick]`` and
``artifacts/scale`` for those modes: the repository ignores ``artifacts/``) and prints the Markdown table.

``--quality`` measures quality targets and time budgets instead (:mod:`tessera.bench.quality`):
writes ``quality.json`` and ``quality.md``; ``--quick`` there means 64x36 images, 16-spp
truth and a sweep up to 256 samples (a check that it works, not a measurement).
"""

from __future__ import annotations

import argparse
import sys

from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from ._args import positive


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {text!r}") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"size must be at least 8x8, got {text!r}")
    return w, h


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bench`` subcommand."""
    p = subparsers.add_parser(
        "bench",
        help="benchmark run time against error (and against POV-Ray when installed)",
        description="Render the bench scene set over a sweep of time/error settings; report "
        "wall/kernel time, Mrays/s, compile times and the error against the float64 reference "
        "(RMSE, PSNR, max abs, >1/255, FLIP), POV-Ray's time and image difference, the "
        "renderer's speed targets; write JSON, Markdown, a time-vs-error plot and heat maps.",
    )
    p.add_argument("--quick", action="store_true", help="small subset, under a minute (CI)")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="output folder (default artifacts/bench, artifacts/bench-quick with --quick, "
        "artifacts/quality or artifacts/scale for those modes)",
    )
    p.add_argument("--scenes", nargs="+", metavar="NAME", help="bench scenes to run (default: all)")
    p.add_argument("--repeat", type=positive, metavar="N", help="timed runs per point (median)")
    p.add_argument("--size", type=_size, metavar="WxH", help="sweep image size")
    p.add_argument(
        "--truth-samples",
        type=positive,
        metavar="N",
        help="samples of the ground-truth reference (a perfect square)",
    )
    p.add_argument("--speed-size", type=_size, metavar="WxH", help="size of the speed section")
    p.add_argument("--jobs", type=positive, metavar="N", help="reference worker processes")
    p.add_argument("--no-povray", action="store_true", help="do not run POV-Ray")
    p.add_argument("--no-process", action="store_true", help="skip the whole-process comparison")
    p.add_argument("--no-plots", action="store_true", help="tables only")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.add_argument(
        "--quality",
        action="store_true",
        help="quality targets and time budgets instead: per scene 3 targets per metric "
        "(error reached against the truth, samples against a uniform sweep, time) "
        "and budgets of 50/200/1000 ms",
    )
    p.add_argument(
        "--scale",
        action="store_true",
        help="cost against scene size instead: sphere grids (--scale-sizes), a mesh, "
        "the course's recursive spheres; whole process and peak RSS beside POV-Ray",
    )
    p.add_argument(
        "--traversal",
        action="store_true",
        help="BVH traversal rates instead: the bench example, sphere grids, meshes of 1-2 M "
        "triangles, every node width, beside native Embree 3 and Mitsuba 3 where present "
        "(output under artifacts/traversal unless --out)",
    )
    p.add_argument(
        "--scale-sizes",
        default="7,400,10000,100000,1000000",
        metavar="N,N,...",
        help="sphere counts of the grids (7 = the bench scene)",
    )
    p.add_argument(
        "--scale-mesh",
        type=int,
        default=1_000_000,
        metavar="T",
        help="triangles of the generated torus (0: none)",
    )
    p.add_argument(
        "--scale-recursive",
        type=int,
        default=10,
        metavar="D",
        help="depth of the CS1230 recursive-sphere scene (0: none; 10 = 2.9 M spheres)",
    )
    p.set_defaults(func=run)


def default_out(args: argparse.Namespace) -> str:
    """Where a mode writes without ``--out``: under ``artifacts/`` (git-ignored), one
    folder per mode so a quick run does not overwrite a full one."""
    if args.scale:
        return "artifacts/scale"
    if args.quality:
        return "artifacts/quality-quick" if args.quick else "artifacts/quality"
    return "artifacts/bench-quick" if args.quick else "artifacts/bench"


def run_scale(args: argparse.Namespace) -> int:
    from ..bench.scale import markdown, run_scale

    try:
        sizes = tuple(int(v) for v in args.scale_sizes.split(",") if v.strip())
    except ValueError:
        print(
            f"tessera bench: --scale-sizes must be integers, got {args.scale_sizes!r}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    log = (
        (lambda line: None)
        if args.quiet
        else (lambda line: print(line, file=sys.stderr, flush=True))
    )
    report = run_scale(
        args.out,
        sizes=sizes,
        recursive_depth=args.scale_recursive,
        mesh_triangles=args.scale_mesh,
        povray=not args.no_povray,
        log=log,
    )
    print(markdown(report))
    return EXIT_OK


def run_traversal(args: argparse.Namespace) -> int:
    from ..bench.traversal import markdown, run_traversal

    log = (
        (lambda line: None)
        if args.quiet
        else (lambda line: print(line, file=sys.stderr, flush=True))
    )
    out = args.out if args.out != "bench-results" else "artifacts/traversal"
    if args.quick:  # a smoke run: small scenes, peers included
        kw = {"grids": (10_000,), "torus": 50_000, "extra_mesh": 100_000, "repeat": 2}
    else:
        kw = {"repeat": args.repeat or 5}
    report = run_traversal(out, peers=not args.no_povray, log=log, **kw)
    print(markdown(report))
    return EXIT_OK


def run_quality(args: argparse.Namespace) -> int:
    from ..bench.quality import QualityConfig, markdown, run_quality_bench

    overrides: dict = {
        "truth_samples": args.truth_samples,
        "jobs": args.jobs,
        "scenes": tuple(s for v in args.scenes for s in v.split(",") if s) if args.scenes else None,
    }
    if args.size:
        overrides["width"], overrides["height"] = args.size
    if not args.quiet:
        overrides["log"] = lambda line: print(line, file=sys.stderr, flush=True)
    cfg = QualityConfig.preset(args.out, quick=args.quick, **overrides)
    try:
        report = run_quality_bench(cfg)
    except ValueError as e:
        print(f"tessera bench: {e}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:  # a device failure: report, exit 1
        print(f"tessera bench: failed: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILURE
    print(markdown(report))
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    """Run the bench and print the Markdown report; exit 2 on bad arguments."""
    import math

    if args.out is None:
        args.out = default_out(args)

    if args.scale:
        return run_scale(args)
    if args.traversal:
        return run_traversal(args)

    from ..bench import SCENES, BenchConfig, markdown_report, run_bench

    names = {s.name for s in SCENES}
    if args.scenes:
        bad = [s for s in args.scenes for s in s.split(",") if s and s not in names]
        if bad:
            print(
                f"tessera bench: unknown scene(s) {', '.join(bad)}; choose from "
                f"{', '.join(sorted(names))}",
                file=sys.stderr,
            )
            return EXIT_USAGE
    if args.truth_samples and math.isqrt(args.truth_samples) ** 2 != args.truth_samples:
        print("tessera bench: --truth-samples must be a perfect square", file=sys.stderr)
        return EXIT_USAGE
    if args.quality:
        return run_quality(args)
    overrides: dict = {
        "repeat": args.repeat,
        "speed_repeat": args.repeat,
        "truth_samples": args.truth_samples,
        "jobs": args.jobs,
        "scenes": tuple(s for v in args.scenes for s in v.split(",") if s) if args.scenes else None,
    }
    if args.size:
        overrides["width"], overrides["height"] = args.size
    if args.speed_size:
        overrides["speed_width"], overrides["speed_height"] = args.speed_size
    if args.no_povray:
        overrides["povray"] = False
    if args.no_process:
        overrides["process"] = False
    if args.no_plots:
        overrides["plots"] = False
    if not args.quiet:
        overrides["log"] = lambda line: print(line, file=sys.stderr, flush=True)
    cfg = BenchConfig.preset(args.out, quick=args.quick, **overrides)
    try:
        report = run_bench(cfg)
    except ValueError as e:
        print(f"tessera bench: {e}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:  # a device or subprocess failure: report, exit 1
        print(f"tessera bench: failed: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILURE
    print(markdown_report(report))
    return EXIT_OK
