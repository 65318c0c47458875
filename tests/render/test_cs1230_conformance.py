"""Conformance with the Brown CSCI 1230 course's reference images.

Every image in ``../shared/conformance/cs1230`` (next to the repository; never
copied into it) is rendered from its scene with the stage and course settings it
was made with (``TABLE`` below, one row per image: stage, switches, bound) and
compared with the image the course's solution rendered, in 8-bit:

* the OpenCL kernels (``tessera.render.render``) at the full 1024 x 768;
* the float64 reference renderer as a second opinion, at full resolution on
  every 4th row (the compared pixels are exactly the course's pixels, edges
  included, at a quarter of the cost of a full render).

Bounds per image (the issue's): at most 1% of the compared pixels with a
channel off by more than 2/255, except the two rows whose bound was measured
(sub-pixel spheres, random lens grain; their note says why); and, for the
required scenes, a mean absolute difference of at most 1/255 (pixels within
tolerance differ by 0 to 2 levels, almost all by 0 or 1, so a mean above 1 means
a systematic error even where few pixels pass 2). The reference renderer skips
scenes above ``REFERENCE_MAX_PRIMITIVES`` (brute force), saying so.
On failure the rendering, the reference and a diff image are written to
``artifacts/cs1230/<renderer>/``; the per-scene table to
``artifacts/cs1230/<renderer>/table.md``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from tessera.formats.cs1230.conformance import (
    ENV_DATA_DIR,
    MAX_FRACTION_OFF,
    TABLE_HEADER,
    Case,
    Result,
    default_data_dir,
    discover,
    format_row,
    load_case,
    missing_data_message,
    run_case,
    save_images,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
DATA_DIR = default_data_dir()  # $TESSERA_CS1230_DIR, else ../shared/conformance/cs1230
ARTIFACTS = REPO_ROOT / "artifacts" / "cs1230"
MAX_MEAN_ABS = 1.0  # 1/255, see the module docstring
REFERENCE_ROW_STEP = 4  # a quarter of the pixels, each exact (a full render: ~80 s for all 31)

# One row per course image beyond the required scenes (which all render with their
# stage's preset and the 1% bound): stage, course settings, bound (fraction of pixels off).
TABLE: dict[str, tuple[str, str, float]] = {
    "intersect/optional/primitive_salad_1": ("intersect", "", 0.01),
    "intersect/optional/recursiveCones4": ("intersect", "", 0.01),
    "intersect/optional/recursiveCubes4": ("intersect", "", 0.01),
    **{f"intersect/optional/recursive_sphere_{n}": ("intersect", "", 0.01) for n in range(2, 8)},
    # ~2-pixel spheres decided by the course's float32 hit/miss (README: 2.6% measured)
    "intersect/optional/recursive_sphere_8": ("intersect", "", 0.035),
    "intersect/extra_credit/bunny_mesh": ("intersect", "", 0.01),
    "intersect/extra_credit/recursive_sphere_2_supersample": ("intersect", "samples=20", 0.01),
    "illuminate/optional/recursive_spheres/recursive_sphere_2": ("illuminate", "", 0.01),
    "illuminate/optional/texture_tests/directional_light_textured": (
        "illuminate",
        "shadows=off,texture-filter=bilinear-corner",
        0.01,
    ),
    **{
        f"illuminate/optional/required_without_shadows/{n}_no-shadows": (
            "illuminate",
            "shadows=off",
            0.01,
        )
        for n in (
            "point_light_1",
            "point_light_2",
            "reflections_basic",
            "spot_light_1",
            "spot_light_2",
        )
    },
    "illuminate/extra_credit/refract1": (
        "illuminate",
        "transmission=course,texture-filter=bilinear-corner",
        0.01,
    ),
    # random lens grain in the course's image; a deterministic thin lens: 9.2% kernels, 9.9% reference rows
    "illuminate/extra_credit/depth_of_field": ("illuminate", "depth-of-field=on,samples=64", 0.10),
}
N_REQUIRED = 31

_MISSING = missing_data_message(DATA_DIR)
if DATA_DIR.is_dir():
    CASES = discover(DATA_DIR)
    PARAMS = [pytest.param(c, id=c.id) for c in CASES]
else:
    CASES = []
    PARAMS = [pytest.param(None, id="no-data", marks=pytest.mark.skip(reason=_MISSING))]
IDS = [c.id for c in CASES]


def test_conformance_data_is_there():
    """The suite must not pass by finding nothing: under CI (which lays ../shared beside
    its clone) a missing folder fails; a clone without it skips, saying so."""
    import os

    if not DATA_DIR.is_dir() and os.environ.get("CI", "").lower() not in ("1", "true", "yes"):
        pytest.skip(_MISSING)
    assert DATA_DIR.is_dir(), (
        f"conformance data not found at {DATA_DIR} (the course's scenes live next to the "
        f"repository in ../shared/conformance/cs1230; {ENV_DATA_DIR} points the report script elsewhere)"
    )
    assert len(CASES) >= N_REQUIRED + len(TABLE), (
        f"expected the {N_REQUIRED} required scenes and the {len(TABLE)} rows of TABLE, found {len(CASES)}"
    )
    stages = {c.stage for c in CASES}
    assert stages == {"intersect", "illuminate"}


def test_every_image_has_its_row():
    """Every image found is either a required scene (stage preset, 1%) or a row of TABLE
    with the same stage, settings and bound; every row of TABLE has its image; every
    image in the data folder is covered or named as left out."""
    if not DATA_DIR.is_dir():
        pytest.skip(_MISSING)
    from tessera.formats.cs1230.conformance import LEFT_OUT

    extra = {c.id: (c.stage, c.settings, c.bound) for c in CASES if c.id in TABLE}
    assert extra == TABLE
    for c in CASES:
        if c.id not in TABLE:
            assert "/" in c.id and (c.settings, c.bound) == ("", MAX_FRACTION_OFF), c.id
    images = {
        p.resolve()
        for p in DATA_DIR.rglob("*.png")
        if any(part.endswith("_outputs") for part in p.relative_to(DATA_DIR).parts)
    }
    covered = {c.image_path.resolve() for c in CASES}
    left = {
        (
            DATA_DIR / k.split("/")[0] / "extra_credit_outputs" / (k.rsplit("/", 1)[1] + ".png")
        ).resolve()
        for k in LEFT_OUT
    }
    assert images - covered - left == set(), "images with no row"


@pytest.mark.parametrize("case", PARAMS)
def test_course_scene_imports(case: Case):
    scene = load_case(case)
    assert (scene.image.width, scene.image.height) == (1024, 768)
    assert scene.image.encoding == "linear"


class _Table:
    """Collects results and rewrites the markdown table after each one."""

    def __init__(self, renderer: str):
        self.path = ARTIFACTS / renderer / "table.md"
        self.rows: dict[str, str] = {}

    def add(self, r: Result) -> None:
        self.rows[r.case.id] = format_row(r)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(
            TABLE_HEADER + "\n" + "\n".join(self.rows[i] for i in IDS if i in self.rows) + "\n"
        )


@pytest.fixture(scope="module")
def kernel_table() -> _Table:
    return _Table("kernels")


@pytest.fixture(scope="module")
def reference_table() -> _Table:
    return _Table("reference")


def _check(r: Result, table: _Table, renderer: str) -> None:
    table.add(r)
    print(format_row(r))
    if r.comparison is None:
        pytest.fail(f"{r.case.id}: {r.error}")
    c = r.comparison
    required = r.case.id not in TABLE  # the mean bound is the required scenes' (see above)
    ok = c.fraction_off <= r.case.bound and (not required or c.mean_abs <= MAX_MEAN_ABS)
    if not ok:
        save_images(r, ARTIFACTS / renderer)
    assert c.fraction_off <= r.case.bound, (
        f"{r.case.id}: {100 * c.fraction_off:.3f}% of pixels off by more than 2/255 "
        f"(bound {100 * r.case.bound:g}%); images in {ARTIFACTS / renderer}"
    )
    if required:
        assert c.mean_abs <= MAX_MEAN_ABS, (
            f"{r.case.id}: mean abs diff {c.mean_abs:.3f}/255 > {MAX_MEAN_ABS}"
        )


@pytest.mark.slow
@pytest.mark.parametrize("case", PARAMS)
def test_kernels_match_the_course(case: Case, kernel_table: _Table):
    _check(run_case(case, "kernels"), kernel_table, "kernels")


@pytest.mark.slow
@pytest.mark.parametrize("case", PARAMS)
def test_reference_renderer_matches_the_course(case: Case, reference_table: _Table):
    r = run_case(case, "reference", row_step=REFERENCE_ROW_STEP)
    if r.skipped:
        pytest.skip(r.skipped)
    _check(r, reference_table, "reference")
