"""Where ``tessera convert`` puts its scene, for a CS1230 scenefile and a model file alike:
``-o -`` the JSON alone on stdout, ``-o FILE`` the file and a ``wrote`` line on stdout, and
a file that cannot be written exit status 1 with the path on stderr."""

from __future__ import annotations

import json

import pytest
from tessera.cli import main

COURSE = {
    "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.5, "specularCoeff": 0.5},
    "cameraData": {"position": [0, 0, 5], "up": [0, 1, 0], "focus": [0, 0, 0], "heightAngle": 45},
    "groups": [],
}
TRIANGLE_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


@pytest.fixture(params=["course", "model"])
def source(request, tmp_path):
    if request.param == "course":
        path = tmp_path / "c.json"
        path.write_text(json.dumps(COURSE))
        wrote = "(0 shapes, 0 light(s), 0 texture(s), stage illuminate)"
        mark = ("camera", "eye"), [0, 0, 5]
    else:
        path = tmp_path / "tri.obj"
        path.write_text(TRIANGLE_OBJ)
        wrote = "(1 mesh part, 0 material(s), 2 light(s), 0 texture(s))"
        mark = ("objects", 0, "file"), "tri.obj"
    return path, wrote, mark


def _at(scene: dict, keys: tuple) -> object:
    for k in keys:
        scene = scene[k]
    return scene


def test_to_stdout_the_scene_alone(source, capsys, monkeypatch) -> None:
    path, _, (keys, value) = source
    monkeypatch.chdir(path.parent)  # the paths are relative to the current folder
    assert main(["convert", str(path), "-o", "-"]) == 0
    captured = capsys.readouterr()
    assert _at(json.loads(captured.out), keys) == value
    assert captured.out.endswith("}\n")
    assert "wrote" not in captured.err


def test_to_a_file_and_a_line_that_says_so(source, capsys) -> None:
    path, wrote, (keys, value) = source
    out = path.parent / "out.json"
    assert main(["convert", str(path), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out == f"tessera convert: wrote {out} {wrote}\n"
    assert _at(json.loads(out.read_text()), keys) == value
    assert out.read_text().endswith("}\n")


def test_a_file_that_cannot_be_written(source, capsys) -> None:
    path, _, _ = source
    out = path.parent / "a-folder"
    out.mkdir()
    assert main(["convert", str(path), "-o", str(out)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(f"tessera convert: cannot write {out}: ")
    assert captured.err.count("\n") == 1
