"""What a newcomer reads when something is wrong: a JSON syntax error names the line where
the comma is missing, an unknown key suggests the key it resembles, a message says its
subject once, and a client command without a server says how to point at one."""

from __future__ import annotations

import json

import pytest
import tessera.cli as cli
from tessera.errors import SceneError
from tessera.scene import parse_scene

# line 2, '  "look_at": [0, 0, 0]', is 22 characters: its comma is missing at column 23 (the
# parser stops at line 3 column 3)
SCENE_MISSING_COMMA = '{"camera": {"eye": [0, 0, 5],\n  "look_at": [0, 0, 0]\n  "up": [0, 1, 0]}}\n'


def _errors(data) -> list[str]:
    with pytest.raises(SceneError) as info:
        parse_scene(data)
    return [str(e) for e in info.value.errors]


def main(capsys, *args: str) -> tuple[int, str]:
    try:
        status = cli.main(list(args))
    except SystemExit as e:
        status = int(e.code or 0)
    return status, capsys.readouterr().err


def test_a_missing_comma_is_placed_after_the_value_it_should_follow() -> None:
    (msg,) = _errors(SCENE_MISSING_COMMA)
    assert "Expecting ',' delimiter: line 2 column 23" in msg, msg
    # on one line: just after the ']' (column 29), not at the '"' the parser stopped at (30)
    (msg,) = _errors('{"camera": {"eye": [0, 0, 5] "look_at": [0, 0, 0]}}')
    assert "line 1 column 29" in msg, msg


def test_the_api_and_the_client_place_it_the_same_way(tmp_path) -> None:
    from tessera.api.errors import MalformedJSON
    from tessera.api.guard import load_json

    with pytest.raises(MalformedJSON) as info:
        load_json(SCENE_MISSING_COMMA.encode())
    assert "line 2 column 23" in str(info.value), info.value
    import tessera_client

    path = tmp_path / "s.json"
    path.write_text(SCENE_MISSING_COMMA)
    with pytest.raises(tessera_client.SceneRejected, match="line 2 column 23"):
        tessera_client.Client("http://127.0.0.1:9").submit(str(path))


@pytest.mark.parametrize(
    ("where", "typo", "meant"),
    [
        ((), "objets", "objects"),
        (("camera",), "fovy", "fov_y"),
        (("image",), "sample", "samples"),
        (("objects", 0), "raduis", "radius"),
        (("objects", 0, "material"), "shinyness", "shininess"),
        (("lights", 0), "atenuation", "attenuation"),
        (("objects", 1, "children", 0), "mn", "min"),
    ],
)
def test_an_unknown_key_suggests_the_one_it_resembles(where, typo, meant) -> None:
    scene = {
        "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
        "image": {},
        "lights": [{"type": "point", "position": [0, 5, 0], "color": [1, 1, 1]}],
        "objects": [
            {"type": "sphere", "material": {}},
            {"type": "group", "children": [{"type": "box"}]},
        ],
    }
    node = scene
    for k in where:
        node = node[k]
    node[typo] = node.pop(meant, 1) if meant in node else 1
    path = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in (*where, typo))
    (msg,) = _errors(scene)
    assert (
        msg == f"{path.lstrip('.')}: unknown key (not part of the scene format); "
        f"did you mean {meant!r}?"
    ), msg


def test_an_unknown_key_like_no_other_gets_no_suggestion() -> None:
    (msg,) = _errors({"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "zzzz": 1})
    assert msg == "zzzz: unknown key (not part of the scene format)"


def test_submit_says_a_request_wide_error_once(capsys, tmp_path) -> None:
    path = tmp_path / "bad.json"
    path.write_text(SCENE_MISSING_COMMA)
    status, err = main(capsys, "submit", str(path), "--server", "http://127.0.0.1:9")
    assert status == 2
    assert err.count("malformed JSON") == 1, err
    assert f"malformed JSON in {path}: Expecting ',' delimiter: line 2 column 23" in err


def test_a_client_command_without_a_server_says_how_to_point_at_one(capsys, tmp_path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}}))
    status, err = main(capsys, "submit", str(path), "--server", "http://127.0.0.1:9")
    assert status == 1
    assert "cannot reach the server at http://127.0.0.1:9" in err
    assert "--server URL" in err and "TESSERA_SERVER" in err


def test_cannot_write_says_the_path_once(capsys, tmp_path) -> None:
    out = tmp_path / "missing" / "x.pov"
    status, err = main(capsys, "export", "--pov", "--example", "spec", "-o", str(out))
    if status == 2 and "--example" in err:  # export takes a file
        from tessera.examples import example_text

        src = tmp_path / "spec.json"
        src.write_text(example_text("spec"))
        status, err = main(capsys, "export", "--pov", str(src), "-o", str(out))
    assert status == 1, err
    assert err.count(str(out)) == 1, err


@pytest.mark.parametrize("command", [["estimate"], ["export", "--pov"]])
@pytest.mark.parametrize(
    ("scene", "line"),
    [
        (
            {"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 40}},
            "camera.fov: unknown key (not part of the scene format); did you mean 'fov_y'?",
        ),
        (  # read when the scene is used, after it parsed
            {
                "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
                "objects": [{"type": "mesh", "file": "nope.obj"}],
            },
            "objects[0].file: mesh file 'nope.obj' not found",
        ),
    ],
)
def test_an_invalid_scene_is_named_then_each_error_on_a_line(
    capsys, tmp_path, command, scene, line
) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene))
    status, err = main(capsys, *command, str(path))
    assert status == 2, err
    assert err == f"tessera {command[0]}: invalid scene {path}:\n{line}\n"


def test_render_and_convert_count_the_errors_of_a_scene(capsys, tmp_path) -> None:
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps({"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 40}}))
    status, err = main(capsys, "render", str(scene), "-o", str(tmp_path / "x.png"))
    assert status == 2
    assert err == (
        f"tessera render: invalid scene {scene} (1 error):\n"
        "camera.fov: unknown key (not part of the scene format); did you mean 'fov_y'?\n"
    )
    course = tmp_path / "c.json"
    meshes = [{"type": "mesh", "meshFile": "x.obj"}, {"type": "mesh", "meshFile": "y.obj"}]
    course.write_text(
        json.dumps(
            {
                "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.5, "specularCoeff": 0.5},
                "cameraData": {
                    "position": [0, 0, 5],
                    "up": [0, 1, 0],
                    "focus": [0, 0, 0],
                    "heightAngle": 45,
                },
                "groups": [{"primitives": meshes}],
            }
        )
    )
    status, err = main(capsys, "convert", str(course), "-o", "-")
    assert status == 2
    where = "(meshFile is relative to the scene file's grandparent folder)"
    assert err == (
        f"tessera convert: cannot convert {course} (2 errors):\n"
        f"groups[0].primitives[0].meshFile: mesh file not found: x.obj {where}\n"
        f"groups[0].primitives[1].meshFile: mesh file not found: y.obj {where}\n"
    )
