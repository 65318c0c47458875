"""Animated scenes on the kernels: the sequence renderer gives each frame the image an
independent render of that frame's scene gives (bit for bit), a keyed frame matches the
float64 reference renderer on the same scene written out by hand, meshes are read and
their BVHs built once for a whole sequence, and ``tessera render --frames`` writes the
files (docs/scene-format.md, Animation: its complete example is the scene here)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tessera.reference import render_reference
from tessera.scene.animation import scene_at
from tessera.scene.parse import parse_scene
from tessera.sequence import render_sequence

DOC = Path(__file__).resolve().parents[2] / "docs" / "scene-format.md"


def doc_example() -> dict:
    """The complete JSON example of the format's Animation section."""
    section = DOC.read_text().split("## Animation (a Tessera extension of version 1)")[1]
    return json.loads(re.search(r"```json\n(.*?)```", section, re.S).group(1))


def small(doc: dict, w: int = 64, h: int = 36) -> dict:
    doc = json.loads(json.dumps(doc))
    doc["image"].update(width=w, height=h)
    return doc


def encode(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def frac_off(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(encode(a) - encode(b)).max(axis=2) > 1.0 / 255.0))


def test_the_documented_example_renders_each_frame_as_its_own_scene(cl_engine) -> None:
    scene = parse_scene(small(doc_example()))
    frames = [1, 12, 24, 37, 48]
    got = list(render_sequence(cl_engine, scene, frames))
    assert [g.frame for g in got] == frames
    for g in got:
        alone = cl_engine.render(scene_at(scene, g.frame)).image
        assert np.array_equal(g.result.image, alone), g.frame
    # The camera orbits and the ball bounces: no two frames are alike.
    for a, b in zip(got, got[1:], strict=False):
        assert not np.array_equal(a.result.image, b.result.image)


def test_a_keyed_frame_matches_the_reference_on_the_scene_written_by_hand(cl_engine) -> None:
    doc = small(doc_example(), 96, 54)
    scene = parse_scene(doc)
    # Frame 24 is a key of every track but the crate's turn (linear 0 -> 90 over 1..48)
    # and the light's colour (linear over 1..48): written out by hand from the keys.
    s = (24 - 1) / (48 - 1)
    by_hand = json.loads(json.dumps(doc))
    del by_hand["animation"]
    by_hand["camera"]["eye"] = [6, 2, 0]
    by_hand["objects"][1]["transform"] = [{"translate": [0, 0.7, 0]}]
    by_hand["objects"][2]["transform"] += [{"rotate": {"axis": [0, 1, 0], "angle": 90 * s}}]
    by_hand["lights"][0]["color"] = [0.8 + 0.2 * s, 0.8 - 0.1 * s, 0.8 - 0.4 * s]
    kernel = next(iter(render_sequence(cl_engine, scene, [24]))).result.image
    ref = render_reference(parse_scene(by_hand))
    off = frac_off(kernel, ref)
    print(f"frame 24 against the hand-written scene's reference: {off:.4%} of pixels off")
    assert off < 0.01


def test_a_mesh_is_read_and_its_bvh_built_once_for_the_sequence(
    cl_engine, tmp_path, monkeypatch
) -> None:
    from tessera.scene import bvh as bvh_mod
    from tessera.scene import meshio
    from tessera.scene.compile import geometry

    (tmp_path / "tri.obj").write_text(
        "v -1 0 -1\nv 1 0 -1\nv 0 0 1\nv 0 1 0\nf 1 2 4\nf 2 3 4\nf 3 1 4\nf 1 3 2\n"
    )
    doc = {
        "camera": {"eye": [0, 1, 4], "look_at": [0, 0.3, 0]},
        "image": {"width": 32, "height": 32},
        "lights": [{"type": "point", "position": [2, 4, 3], "color": [1, 1, 1]}],
        "objects": [
            {"type": "mesh", "name": "tet", "file": "tri.obj"},
            {"type": "sphere", "radius": 0.2, "center": [1, 0.2, 0]},
        ],
        "animation": {
            "tracks": [
                {
                    "target": "camera",
                    "property": "eye",
                    "keys": [{"frame": 1, "value": [0, 1, 4]}, {"frame": 4, "value": [3, 1, 3]}],
                },
                {
                    "target": "object:tet",
                    "property": "rotate",
                    "keys": [
                        {"frame": 1, "value": {"axis": [0, 1, 0], "angle": 0}},
                        {"frame": 4, "value": {"axis": [0, 1, 0], "angle": 60}},
                    ],
                },
            ]
        },
    }
    reads, builds = [], []
    real_read, real_build = meshio.load_mesh_file, geometry.build_bvh
    monkeypatch.setattr(
        meshio, "load_mesh_file", lambda *a, **k: reads.append(1) or real_read(*a, **k)
    )
    monkeypatch.setattr(
        geometry, "build_bvh", lambda *a, **k: builds.append(len(a[0])) or real_build(*a, **k)
    )
    # A new path and contents: the per-process mesh-file cache has not seen this mesh.
    scene = parse_scene(doc)
    out = list(render_sequence(cl_engine, scene, [1, 2, 3, 4], scene_dir=str(tmp_path)))
    assert len(out) == 4 and len(reads) == 1
    assert builds.count(4) == 1  # the mesh's own BVH (4 triangles); the top level per frame
    assert bvh_mod is not None
    assert not np.array_equal(out[0].result.image, out[3].result.image)


def test_the_command_line_writes_a_numbered_file_per_frame(tmp_path) -> None:
    scene = tmp_path / "orbit.json"
    scene.write_text(json.dumps(small(doc_example(), 32, 18)))
    out = tmp_path / "out" / "frame_##.png"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tessera",
            "render",
            str(scene),
            "--frames",
            "1-5x2",
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "frame_01.png",
        "frame_03.png",
        "frame_05.png",
    ]
    assert "3 frames in" in r.stdout
    for args, says in (
        (["--frames", "5-1"], "--frames: frame list part '5-1': the range ends before it starts"),
        (["--frames", "1-2", "--reference"], "--frames renders on the OpenCL engine"),
    ):
        r = subprocess.run(
            [sys.executable, "-m", "tessera", "render", str(scene), *args, "-o", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 2 and says in r.stderr, r.stderr
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}}))
    r = subprocess.run(
        [sys.executable, "-m", "tessera", "render", str(plain), "--frames", "1-2", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "--frames needs an animation block" in r.stderr


@pytest.mark.parametrize(
    "pattern, frame, name",
    [("f_####.png", 7, "f_0007.png"), ("f.png", 12, "f_0012.png"), ("a#/f_#.exr", 3, "a#/f_3.exr")],
)
def test_frame_file_names(pattern: str, frame: int, name: str) -> None:
    from tessera.cli.render import frame_path

    assert frame_path(pattern, frame) == name


def test_a_still_render_of_an_animated_scene_is_its_first_frame(cl_engine) -> None:
    doc = small(doc_example(), 32, 18)
    doc["animation"]["frame_start"] = 10
    scene = parse_scene(doc)
    assert np.array_equal(
        cl_engine.render(scene).image, cl_engine.render(scene_at(scene, 10)).image
    )
