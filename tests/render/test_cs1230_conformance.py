"""Conformance with the Brown CSCI 1230 course's reference images.

Every scene in ``../shared/conformance/cs1230`` (next to the repository; never
copied into it) is imported with its stage's settings, rendered, and compared
with the image the course's solution rendered, in 8-bit:

* the OpenCL kernels (``tessera.render.render``) at the full 1024 x 768;
* the float64 reference renderer as a second opinion, at full resolution on
  every 4th row (the compared pixels are exactly the course's pixels, edges
  included, at a quarter of the cost of a full render).

Bounds per scene (the issue's): at most 1% of the compared pixels with a
channel off by more than 2/255; and a mean absolute difference of at most
1/255 (pixels within tolerance differ by 0 to 2 levels, almost all by 0 or 1,
so a mean above 1 means a systematic error even where few pixels pass 2).
On failure the rendering, the reference and a diff image are written to
``artifacts/cs1230/<renderer>/``; the per-scene table to
``artifacts/cs1230/<renderer>/table.md``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from tessera.cs1230.conformance import (
    ENV_DATA_DIR,
    MAX_FRACTION_OFF,
    TABLE_HEADER,
    Case,
    Result,
    discover,
    format_row,
    load_case,
    run_case,
    save_images,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
DATA_DIR = REPO_ROOT.parent / "shared" / "conformance" / "cs1230"
ARTIFACTS = REPO_ROOT / "artifacts" / "cs1230"
MAX_MEAN_ABS = 1.0  # 1/255, see the module docstring
REFERENCE_ROW_STEP = 4  # a quarter of the pixels, each exact (a full render: ~80 s for all 31)

CASES = discover(DATA_DIR) if DATA_DIR.is_dir() else []
IDS = [c.id for c in CASES]


def test_conformance_data_is_there():
    """The suite must not pass by finding nothing: under CI (which lays ../shared beside
    its clone) a missing folder fails; a clone without it skips, saying so."""
    import os

    if not DATA_DIR.is_dir() and os.environ.get("CI", "").lower() not in ("1", "true", "yes"):
        pytest.skip(f"the course's scenes are not at {DATA_DIR} (no ../shared beside this clone)")
    assert DATA_DIR.is_dir(), (
        f"conformance data not found at {DATA_DIR} (the course's scenes live next to the "
        f"repository in ../shared/conformance/cs1230; {ENV_DATA_DIR} points the report script elsewhere)"
    )
    assert len(CASES) >= 31, f"expected the 31 required scenes, found {len(CASES)}"
    stages = {c.stage for c in CASES}
    assert stages == {"intersect", "illuminate"}


@pytest.mark.parametrize("case", CASES, ids=IDS)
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
    ok = c.fraction_off <= MAX_FRACTION_OFF and c.mean_abs <= MAX_MEAN_ABS
    if not ok:
        save_images(r, ARTIFACTS / renderer)
    assert c.fraction_off <= MAX_FRACTION_OFF, (
        f"{r.case.id}: {100 * c.fraction_off:.3f}% of pixels off by more than 2/255 "
        f"(bound {100 * MAX_FRACTION_OFF:g}%); images in {ARTIFACTS / renderer}"
    )
    assert c.mean_abs <= MAX_MEAN_ABS, (
        f"{r.case.id}: mean abs diff {c.mean_abs:.3f}/255 > {MAX_MEAN_ABS}"
    )


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_kernels_match_the_course(case: Case, kernel_table: _Table):
    _check(run_case(case, "kernels"), kernel_table, "kernels")


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_reference_renderer_matches_the_course(case: Case, reference_table: _Table):
    _check(run_case(case, "reference", row_step=REFERENCE_ROW_STEP), reference_table, "reference")


BUNNY = DATA_DIR / "intersect" / "extra_credit" / "bunny_mesh.json"
BUNNY_IMAGE = DATA_DIR / "intersect" / "extra_credit_outputs" / "bunny_mesh.png"


@pytest.mark.skipif(not BUNNY.is_file(), reason=f"the course's bunny_mesh scene is not at {BUNNY} (../shared absent)")
def test_bunny_mesh_matches_the_course_image():
    """The course's mesh primitive (meshFile, relative to the grandparent folder like
    textures): an OBJ of 4968 triangles under nested group transforms, flat normals."""
    import numpy as np
    from tessera.cs1230 import load_any_scene
    from tessera.cs1230.conformance import read_image_u8
    from tessera.render import render

    scene = load_any_scene(BUNNY.read_bytes(), base_dir=BUNNY.parent, stage="intersect")
    img = render(scene).image
    got = np.round(np.clip(img, 0, 1) * 255).astype(np.int16)
    want = read_image_u8(BUNNY_IMAGE).astype(np.int16)
    off = float(np.mean(np.abs(got - want).max(axis=2) > 2))
    print(f"bunny_mesh: {100 * off:.4f}% of pixels off by more than 2/255")
    assert off <= MAX_FRACTION_OFF
