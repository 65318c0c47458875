"""Conformance with the CS1230 course's reference images: discovery, rendering, comparison.

The course's scenefiles and the images its solution rendered (the public
BrownCSCI1230/scenefiles repository) live in ``../shared/conformance/cs1230/`` next to
the repository, or wherever ``$TESSERA_CS1230_DIR`` points (never copied into it): ``<stage>/required/[<topic>/]<scene>.json`` with the image at
``<stage>/required_outputs/[<topic>/]<scene>.png``.  Each scene is imported
with the settings of its stage (:mod:`tessera.formats.cs1230.importer`), rendered and
compared with its image in 8-bit: a pixel is *off* when one of its channels
differs by more than :data:`TOLERANCE` (2/255); the report gives the fraction
of pixels off and the mean absolute difference (in 1/255) per scene.

Two renderers:

* ``kernels``: ``tessera.render.render`` (OpenCL) at the full 1024 x 768;
* ``reference``: the float64 NumPy renderer (``tessera.reference``), at full
  resolution but only on every ``row_step``-th row of the image, so it costs
  a fraction of a full render while every compared pixel is exactly the pixel
  of the course's image (same film position, same ray; no resampling, edges
  included).

A smaller ``size`` (1024/k x 768/k) renders k x k samples per pixel on the
grid of the k x k full-resolution pixel centres it covers and compares with
the reference image averaged over those pixels: the same rays, so the
comparison stays fair at edges (the reference renderer clamps and quantises
each sample as the course did before averaging; the kernels can only average).

    python -m tessera.formats.cs1230.conformance [--renderer reference|kernels] [--size WxH]
        [--row-step N] [--scene SUBSTRING] [--out DIR] [--data DIR]

prints the per-scene table (and writes ours / reference / diff images to
``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...scene.model import Scene
from .importer import DEFAULT_HEIGHT, DEFAULT_WIDTH
from .load import load_any_scene

TOLERANCE = 2  # 8-bit levels: a pixel is "off" when a channel differs by more than this
MAX_FRACTION_OFF = 0.01  # the bound of the issue: at most 1% of the pixels off, per scene
STAGE_NAMES = ("intersect", "illuminate")
ENV_DATA_DIR = "TESSERA_CS1230_DIR"


DEFAULT_DATA_DIR = Path("..") / "shared" / "conformance" / "cs1230"
"""Where the data is looked for without ``$TESSERA_CS1230_DIR``: beside the repository."""

DATA_WHAT = (
    "the Brown CSCI 1230 course's public scenefiles (the BrownCSCI1230/scenefiles "
    "repository: JSON scenes per stage with the images the course's solution rendered)"
)
DATA_ADDS = (
    "they check the CS1230 importer and both renderers against images nobody here made "
    "(tests/render/test_cs1230_conformance.py, tessera cs1230 report)"
)


def default_data_dir() -> Path:
    """``$TESSERA_CS1230_DIR``, else ``../shared/conformance/cs1230`` beside the repository
    (a checkout: next to its root; an installed package: from the working folder)."""
    env = os.environ.get(ENV_DATA_DIR)
    if env:
        return Path(env)
    repo_root = Path(__file__).resolve().parents[4]  # service/tessera/formats/cs1230/conformance.py
    if (repo_root / "pyproject.toml").is_file():
        return (repo_root / DEFAULT_DATA_DIR).resolve()
    return DEFAULT_DATA_DIR.resolve()


def missing_data_message(path: Path | None = None) -> str:
    """Why there is nothing to compare with, what the data is, how to point at it."""
    where = path if path is not None else default_data_dir()
    return (
        f"no CS1230 conformance data at {where}: it is {DATA_WHAT}; {DATA_ADDS}. Put a copy "
        f"at {DEFAULT_DATA_DIR} beside the repository, or set {ENV_DATA_DIR}=DIR (the folder "
        "holding intersect/ and illuminate/)"
    )


@dataclass(frozen=True)
class Case:
    """One course image, the scene it was rendered from and the settings it was made with.

    ``settings`` is the ``--course-settings`` text on top of ``stage`` (empty: the
    stage's preset); ``bound`` the largest fraction of pixels off allowed (1%, or a
    measured bound where the course's own numerics or randomness decide, ``note`` says
    which)."""

    stage: str
    name: str  # e.g. "texture_tests/texture_cube", "unit_cube", "optional/primitive_salad_1"
    scene_path: Path
    image_path: Path
    settings: str = ""
    bound: float = MAX_FRACTION_OFF
    note: str = ""

    @property
    def id(self) -> str:
        return f"{self.stage}/{self.name}"


#: The images beyond ``<stage>/required`` with the settings each was made with (README of
#: the conformance data): (stage, name, scene relative to the stage, image relative to
#: the stage, course settings, bound, note, reference renderer).
REFERENCE_MAX_PRIMITIVES = 1000  # the reference renderer is brute force: bigger scenes skip it
EXTRA: tuple[tuple[str, str, str, str, str, float, str], ...] = (
    (
        "intersect",
        "optional/primitive_salad_1",
        "optional/primitive_salad_1.json",
        "optional_outputs/primitive_salad_1.png",
        "",
        MAX_FRACTION_OFF,
        "",
    ),
    (
        "intersect",
        "optional/recursiveCones4",
        "optional/recursiveCones4.json",
        "optional_outputs/recursiveCones4.png",
        "",
        MAX_FRACTION_OFF,
        "",
    ),
    (
        "intersect",
        "optional/recursiveCubes4",
        "optional/recursiveCubes4.json",
        "optional_outputs/recursiveCubes4.png",
        "",
        MAX_FRACTION_OFF,
        "",
    ),
    *(
        (
            "intersect",
            f"optional/recursive_sphere_{n}",
            f"optional/recursive_sphere_{n}.json",
            f"optional_outputs/recursive_sphere_{n}.png",
            "",
            MAX_FRACTION_OFF,
            "",
        )
        for n in range(2, 8)
    ),
    (
        "intersect",
        "optional/recursive_sphere_8",
        "optional/recursive_sphere_8.json",
        "optional_outputs/recursive_sphere_8.png",
        "",
        0.035,
        "spheres ~2 pixels wide: the course's single-precision hit/miss decisions (README: "
        "2.6% measured; a 0.01-pixel camera shift moves 1.4%)",
    ),
    (
        "intersect",
        "extra_credit/bunny_mesh",
        "extra_credit/bunny_mesh.json",
        "extra_credit_outputs/bunny_mesh.png",
        "",
        MAX_FRACTION_OFF,
        "",
    ),
    (
        "intersect",
        "extra_credit/recursive_sphere_2_supersample",
        "extra_credit/recursive_sphere_2_supersample.json",
        "extra_credit_outputs/recursive_sphere_2_supersample.png",
        "samples=20",
        MAX_FRACTION_OFF,
        "20 samples per pixel (_output_explanations.txt), stratified 4 rows of 5",
    ),
    (
        "illuminate",
        "optional/recursive_spheres/recursive_sphere_2",
        "optional/recursive_spheres/recursive_sphere_2.json",
        "optional_outputs/recursive_spheres/recursive_sphere_2.png",
        "",
        MAX_FRACTION_OFF,
        "file: texture path, found in optional/textures/",
    ),
    (
        "illuminate",
        "optional/texture_tests/directional_light_textured",
        "optional/texture_tests/directional_light_textured.json",
        "optional_outputs/texture_tests/directional_light_textured.png",
        "shadows=off,texture-filter=bilinear-corner",
        MAX_FRACTION_OFF,
        "",
    ),
    *(
        (
            "illuminate",
            f"optional/required_without_shadows/{name}_no-shadows",
            f"required/{topic}/{name}.json",
            f"optional_outputs/required_without_shadows/{name}_no-shadows.png",
            "shadows=off",
            MAX_FRACTION_OFF,
            "",
        )
        for topic, name in (
            ("point_light", "point_light_1"),
            ("point_light", "point_light_2"),
            ("reflection", "reflections_basic"),
            ("spot_light", "spot_light_1"),
            ("spot_light", "spot_light_2"),
        )
    ),
    (
        "illuminate",
        "extra_credit/refract1",
        "extra_credit/refract1.json",
        "extra_credit_outputs/refract1.png",
        "transmission=course,texture-filter=bilinear-corner",
        MAX_FRACTION_OFF,
        "",
    ),
    (
        "illuminate",
        "extra_credit/depth_of_field",
        "extra_credit/depth_of_field.json",
        "extra_credit_outputs/depth_of_field.png",
        "depth-of-field=on,samples=64",
        0.10,
        "random lens grain in the course's image: a deterministic 64-sample thin lens, "
        "radius = aperture 0.008, focus 3: 9.2% (kernels), 9.9% (reference rows)",
    ),
)
#: The recursive_sphere_2_postproc image ("post-processed with filter techniques") is the
#: one image not in the table: its filter is not known (see docs/cs1230.md).
LEFT_OUT = {
    "intersect/extra_credit/recursive_sphere_2_postproc": "post-processed with an unstated filter (_output_explanations.txt)",
}


def discover(data_dir: str | Path | None = None) -> list[Case]:
    """Every scene under ``<stage>/required`` that has its reference image, then the rows of
    :data:`EXTRA` whose files are there, in a stable order."""
    root = Path(data_dir) if data_dir is not None else default_data_dir()
    cases: list[Case] = []
    for stage in STAGE_NAMES:
        scenes = root / stage / "required"
        outputs = root / stage / "required_outputs"
        for path in sorted(scenes.rglob("*.json")):
            rel = path.relative_to(scenes).with_suffix("")
            image = outputs / rel.with_suffix(".png")
            if not image.is_file():  # the intersect stage keeps its images in one folder
                image = outputs / (rel.name + ".png")
            if image.is_file():
                cases.append(Case(stage, rel.as_posix(), path, image))
    for stage, name, scene, image, settings, bound, note in EXTRA:
        sp, ip = root / stage / scene, root / stage / image
        if sp.is_file() and ip.is_file():
            cases.append(Case(stage, name, sp, ip, settings, bound, note))
    return cases


def load_case(case: Case, *, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT) -> Scene:
    """The case's scene, imported with its stage and settings (textures embedded)."""
    data = json.loads(case.scene_path.read_text())
    return load_any_scene(
        data,
        base_dir=case.scene_path.parent,
        stage=case.stage,
        width=width,
        height=height,
        course_settings=case.settings or None,
    )


def read_image_u8(path: str | Path) -> np.ndarray:
    """An 8-bit image as uint8 (H, W, 3) (OpenImageIO; alpha dropped, grey expanded)."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise OSError(f"cannot read {path}: {buf.geterror()}")
    px = np.asarray(buf.get_pixels(oiio.UINT8))
    if px.ndim == 2:
        px = px[:, :, None]
    if px.shape[2] < 3:
        px = np.repeat(px[:, :, :1], 3, axis=2)
    return np.ascontiguousarray(px[:, :, :3])


def write_image_u8(path: str | Path, pixels: np.ndarray) -> None:
    """Write uint8 (H, W, 3) pixels (PNG by the file's suffix)."""
    import OpenImageIO as oiio

    px = np.ascontiguousarray(pixels, dtype=np.uint8)
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise OSError(f"cannot write {path}: {oiio.geterror()}")
    out.open(str(path), oiio.ImageSpec(px.shape[1], px.shape[0], px.shape[2], "uint8"))
    out.write_image(px)
    out.close()


def to_u8(linear: np.ndarray) -> np.ndarray:
    """Linear radiance -> 8-bit as the course (and Tessera's ``encoding: linear``) stores it."""
    return np.round(np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0) * 255.0).astype(
        np.uint8
    )


@dataclass(frozen=True)
class Comparison:
    """How far one rendering is from its reference image (both 8-bit)."""

    pixels: int
    off: int  # pixels with a channel off by more than TOLERANCE levels
    mean_abs: float  # mean absolute difference over all channels, in 1/255
    max_abs: int

    @property
    def fraction_off(self) -> float:
        return self.off / self.pixels if self.pixels else 0.0


def compare(ours: np.ndarray, reference: np.ndarray, tolerance: float = TOLERANCE) -> Comparison:
    """Compare two (…, 3) images given in 8-bit levels (integer or averaged float)."""
    a = np.asarray(ours, dtype=np.float64)
    b = np.asarray(reference, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"image shapes differ: {a.shape} vs {b.shape}")
    diff = np.abs(a - b)
    per_pixel = diff.reshape(-1, 3).max(axis=1)
    return Comparison(
        pixels=len(per_pixel),
        off=int(np.count_nonzero(per_pixel > tolerance + 1e-9)),
        mean_abs=float(diff.mean()),
        max_abs=int(np.ceil(diff.max() - 1e-9)) if diff.size else 0,
    )


def diff_image(ours: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """A picture of the difference: black where within tolerance, |diff| x 8 elsewhere."""
    d = np.abs(np.asarray(ours, dtype=np.float64) - np.asarray(reference, dtype=np.float64))
    d = np.where(d.max(axis=-1, keepdims=True) > TOLERANCE, d * 8.0, 0.0)
    return np.clip(np.round(d), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- renderers


def _factor(width: int, height: int, full_w: int, full_h: int) -> int:
    """k with (width, height) = (full_w / k, full_h / k); ValueError otherwise."""
    if full_w % width or full_h % height or full_w // width != full_h // height:
        raise ValueError(
            f"size {width}x{height} must be the reference size {full_w}x{full_h} divided by an integer"
        )
    return full_w // width


def downsample(image: np.ndarray, k: int) -> np.ndarray:
    """Average k x k pixel blocks (float)."""
    if k == 1:
        return np.asarray(image, dtype=np.float64)
    h, w, c = image.shape
    return np.asarray(image, dtype=np.float64).reshape(h // k, k, w // k, k, c).mean(axis=(1, 3))


def render_reference_rows(scene: Scene, rows: np.ndarray, k: int = 1) -> np.ndarray:
    """Reference-renderer pixels of the given rows of a (width, height) = scene.image render.

    k = 1: each pixel with the scene's own samples (its sampling pattern and, with an
    aperture, its lens samples; ``tessera.reference.pixel_rays``), averaged, then 8-bit.
    k > 1 (a reduced size): k x k samples on the grid ((i + 0.5)/k, (j + 0.5)/k), each
    clamped and quantised to 8 bits before the average, as if the course's
    full-resolution image had been averaged.  Returns float (len(rows), W, 3) in 8-bit
    levels.
    """
    from ...reference import ReferenceTracer, camera_rays, pixel_rays

    w, h = scene.image.width, scene.image.height
    tracer = ReferenceTracer(scene)
    out = np.zeros((len(rows), w, 3))
    if k == 1:
        s = scene.image.samples
        chunk = max(1, (1 << 17) // (w * s))
        for start in range(0, len(rows), chunk):
            rr = np.asarray(rows[start : start + chunk])
            px = np.broadcast_to(np.arange(w)[None, :], (len(rr), w))
            py = np.broadcast_to(rr[:, None], (len(rr), w))
            o, d = pixel_rays(scene, w, h, px, py)
            rad = tracer.trace(o, d, 0).reshape(len(rr), w, s, 3).mean(axis=2)
            out[start : start + len(rr)] = to_u8(rad).astype(np.float64)
        return out
    g = (np.arange(k) + 0.5) / k
    sx, sy = (a.ravel() for a in np.meshgrid(g, g, indexing="xy"))
    chunk = max(1, (1 << 17) // (w * k * k))
    for start in range(0, len(rows), chunk):
        rr = np.asarray(rows[start : start + chunk])
        x = np.broadcast_to(np.arange(w)[None, :, None], (len(rr), w, k * k)) + sx
        y = np.broadcast_to(rr[:, None, None], (len(rr), w, k * k)) + sy
        o, d = camera_rays(scene, w, h, x, y)
        rad = tracer.trace(o, d, 0).reshape(len(rr), w, k * k, 3)
        out[start : start + len(rr)] = to_u8(rad).astype(np.float64).mean(axis=2)
    return out


@dataclass
class Result:
    """One case rendered and compared (``comparison`` None: ``error`` says why, or
    ``skipped`` says why it was not run)."""

    case: Case
    comparison: Comparison | None
    seconds: float
    error: str | None = None
    ours: np.ndarray | None = None  # 8-bit levels, the compared pixels
    reference: np.ndarray | None = None
    skipped: str | None = None

    @property
    def ok(self) -> bool:
        return self.comparison is not None and self.comparison.fraction_off <= self.case.bound


def reference_row_step(scene: Scene, row_step: int) -> int:
    """The reference renderer's row step for a scene: ``row_step``, times the samples per
    pixel beyond 4 (so a 64-sample row costs what a 4-sample row does)."""
    return max(1, row_step) * max(1, scene.image.samples // 4)


def run_case(
    case: Case,
    renderer: str = "reference",
    *,
    size: tuple[int, int] | None = None,
    row_step: int = 1,
) -> Result:
    """Render one case with ``renderer`` ("reference" or "kernels") and compare it."""
    ref_full = read_image_u8(case.image_path)
    full_h, full_w = ref_full.shape[:2]
    width, height = size if size is not None else (full_w, full_h)
    k = _factor(width, height, full_w, full_h)
    ref = downsample(ref_full, k)
    t0 = time.perf_counter()
    try:
        scene = load_case(case, width=width, height=height)
        if renderer == "reference":
            from ...scene.flat import flatten

            n = len(flatten(scene))
            if n > REFERENCE_MAX_PRIMITIVES:
                return Result(
                    case,
                    None,
                    0.0,
                    skipped=(
                        f"{n} primitives: the reference renderer is brute force (limit "
                        f"{REFERENCE_MAX_PRIMITIVES}); the kernels cover it"
                    ),
                )
            rows = np.arange(0, height, reference_row_step(scene, row_step))
            ours = render_reference_rows(scene, rows, k)
            ref = ref[rows]
        elif renderer == "kernels":
            from ...render import render

            if k > 1:
                scene = scene.model_copy(
                    update={"image": scene.image.model_copy(update={"samples": k * k})}
                )
            image = render(scene).image
            ours = to_u8(image).astype(np.float64)
        else:
            raise ValueError(f"unknown renderer {renderer!r} (reference or kernels)")
    except Exception as e:  # a failed render is a row of the report, not the end of it
        return Result(case, None, time.perf_counter() - t0, f"{type(e).__name__}: {e}")
    seconds = time.perf_counter() - t0
    return Result(case, compare(ours, ref), seconds, ours=ours, reference=ref)


def run(
    cases: Iterable[Case],
    renderer: str = "reference",
    *,
    size: tuple[int, int] | None = None,
    row_step: int = 1,
    on_result: Callable[[Result], None] | None = None,
) -> list[Result]:
    """:func:`run_case` over ``cases``."""
    results = []
    for case in cases:
        r = run_case(case, renderer, size=size, row_step=row_step)
        if on_result is not None:
            on_result(r)
        results.append(r)
    return results


def _switches(case: Case) -> str:
    return f"`{case.settings}`" if case.settings else "-"


def format_row(r: Result) -> str:
    """One line of the table: image, stage, switches, % pixels off, bound, mean abs
    diff, max, seconds, verdict."""
    c, case = r.comparison, r.case
    head = f"| {case.id} | {case.stage} | {_switches(case)} "
    bound = f"{100 * case.bound:g}"
    if c is None:
        what = f"skipped: {r.skipped}" if r.skipped else f"error: {r.error}"
        return head + f"| | {bound} | | | {r.seconds:.1f} | {what} |"
    verdict = "ok" if r.ok else "FAIL"
    if case.note:
        verdict += f" ({case.note})"
    return head + (
        f"| {100 * c.fraction_off:.3f} | {bound} | {c.mean_abs:.3f} | {c.max_abs} "
        f"| {r.seconds:.1f} | {verdict} |"
    )


TABLE_HEADER = (
    "| image | stage | course settings | % pixels > 2/255 | bound % | mean abs diff (1/255) "
    "| max diff | seconds | |\n"
    "|---|---|---|---:|---:|---:|---:|---:|---|"
)


def save_images(r: Result, out_dir: str | Path) -> None:
    """Write ours / reference / diff of one result (8-bit PNGs) under ``out_dir``."""
    if r.ours is None or r.reference is None:
        return
    base = Path(out_dir) / r.case.stage / r.case.name
    base.parent.mkdir(parents=True, exist_ok=True)
    ours = np.clip(np.round(r.ours), 0, 255).astype(np.uint8)
    ref = np.clip(np.round(r.reference), 0, 255).astype(np.uint8)
    write_image_u8(f"{base}.ours.png", ours)
    write_image_u8(f"{base}.reference.png", ref)
    write_image_u8(f"{base}.diff.png", diff_image(r.ours, r.reference))


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {text!r}") from None
    return w, h


def add_report_arguments(ap: argparse.ArgumentParser) -> None:
    """The report's options (``python -m tessera.formats.cs1230.conformance``, ``tessera cs1230 report``)."""
    ap.add_argument("--renderer", choices=("reference", "kernels"), default="reference")
    ap.add_argument("--size", type=_size, default=None, help="WxH: 1024x768 (default) / k")
    ap.add_argument(
        "--row-step", type=int, default=1, help="reference renderer: every Nth row (default 1)"
    )
    ap.add_argument("--scene", action="append", default=[], help="only scenes containing this")
    ap.add_argument("--out", type=Path, default=None, help="write ours/reference/diff PNGs here")
    ap.add_argument(
        "--data",
        type=Path,
        default=None,
        help=f"the conformance folder (default ${ENV_DATA_DIR}, else {DEFAULT_DATA_DIR} "
        "beside the repository)",
    )


def main(argv: list[str] | None = None) -> int:
    """Print the per-scene conformance table; exit 1 when a scene is over its bound."""
    ap = argparse.ArgumentParser(
        prog="python -m tessera.formats.cs1230.conformance", description=__doc__.split("\n\n")[0]
    )
    add_report_arguments(ap)
    return report(ap.parse_args(argv))


def report(args: argparse.Namespace) -> int:
    """The table for parsed :func:`add_report_arguments` options."""
    cases = [c for c in discover(args.data) if not args.scene or any(s in c.id for s in args.scene)]
    if not cases:
        root = args.data or default_data_dir()
        if not Path(root).is_dir():
            print(missing_data_message(Path(root)), file=sys.stderr)
        else:
            print(f"no scenes found under {root}", file=sys.stderr)
        return 2
    size = args.size or (DEFAULT_WIDTH, DEFAULT_HEIGHT)
    print(
        f"renderer: {args.renderer}, size {size[0]}x{size[1]}"
        + (
            f", every {args.row_step}th row"
            if args.renderer == "reference" and args.row_step > 1
            else ""
        )
    )
    print(TABLE_HEADER)

    def show(r: Result) -> None:
        print(format_row(r), flush=True)
        if args.out is not None:
            save_images(r, args.out)

    results = run(cases, args.renderer, size=args.size, row_step=args.row_step, on_result=show)
    done = [r for r in results if r.skipped is None]
    bad = [r for r in done if not r.ok]
    print(
        f"\n{len(done) - len(bad)} of {len(done)} images within their bound"
        + "; left out: "
        + "; ".join(f"{k} ({v})" for k, v in LEFT_OUT.items())
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
