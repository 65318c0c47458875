"""The course's settings object (tessera.formats.cs1230.settings): presets, the KEY=VALUE contract
of --course-settings, the API mapping, stage inference, and how the importer applies each
switch (no renderer here; tests/render/test_course_features.py renders them)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tessera.errors import SceneError
from tessera.formats.cs1230 import convert_cs1230, load_any_scene
from tessera.formats.cs1230.settings import (
    KEYS,
    PRESETS,
    CourseSettingsError,
    infer_stage,
    parse_course_settings,
    settings_from_mapping,
)

PNG_2x2 = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000002000000020802000000fdd49a73"
    "0000001649444154789c63f8cfc0f09f81e1ff7f0606860c0c00220006fd4a2d7c820000000049454e44ae426082"
)


def course(prims=None, camera=None, kt=0.0) -> dict:
    cam = {"position": [0, 0, 5], "up": [0, 1, 0], "heightAngle": 45, "look": [0, 0, -1]}
    cam.update(camera or {})
    return {
        "globalData": {
            "ambientCoeff": 0.5,
            "diffuseCoeff": 0.5,
            "specularCoeff": 0.5,
            "transparentCoeff": kt,
        },
        "cameraData": cam,
        "groups": [
            {
                "lights": [
                    {"type": "point", "color": [1, 1, 1], "attenuationCoeff": [1, 0, 0]},
                    {"type": "directional", "color": [1, 1, 1], "direction": [0, -1, -1]},
                ],
                "primitives": prims
                or [
                    {
                        "type": "sphere",
                        "reflective": [1, 1, 1],
                        "transparent": [1, 1, 1],
                        "ior": 1.5,
                    }
                ],
            }
        ],
    }


def test_presets_are_the_stages():
    i, il = PRESETS["intersect"], PRESETS["illuminate"]
    assert (i.shadows, i.reflection, i.refraction, i.textures, i.max_depth) == (
        False,
        False,
        False,
        False,
        0,
    )
    assert i.lights == ("directional",)
    assert (il.shadows, il.reflection, il.refraction, il.textures, il.max_depth) == (
        True,
        True,
        True,
        True,
        4,
    )
    assert il.lights == ("directional", "point", "spot")
    for p in (i, il):
        assert (p.texture_filter, p.samples, p.depth_of_field, p.transmission) == (
            "nearest",
            1,
            False,
            "course",
        )


def test_parse_every_key():
    s = parse_course_settings(
        "shadows=off,reflection=off,refraction=off,textures=off,texture-filter=bilinear-corner,"
        "transmission=spec,samples=20,depth-of-field=on,max-depth=2",
        "illuminate",
    )
    assert (s.shadows, s.reflection, s.refraction, s.textures) == (False, False, False, False)
    assert (s.texture_filter, s.transmission, s.samples, s.depth_of_field, s.max_depth) == (
        "bilinear-corner",
        "spec",
        20,
        True,
        2,
    )
    assert s.changed() == {k: v for k, v in s.public().items() if k != "max-depth"} | {
        "max-depth": "2"
    }
    assert set(KEYS) >= {
        "shadows",
        "reflection",
        "refraction",
        "textures",
        "texture-filter",
        "transmission",
        "samples",
        "depth-of-field",
    }


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("shadow=off", "unknown course setting 'shadow'"),
        ("shadows=maybe", "shadows must be one of on|off"),
        ("texture-filter=cubic", "nearest|bilinear|bilinear-corner"),
        ("samples=0", "from 1 to 256"),
        ("samples=many", "from 1 to 256"),
        ("shadows", "expected KEY=VALUE"),
    ],
)
def test_bad_settings_name_the_valid_ones(text, fragment):
    with pytest.raises(CourseSettingsError) as exc:
        parse_course_settings(text)
    msg = str(exc.value)
    assert fragment in msg
    if "unknown" in fragment or "KEY=VALUE" in fragment:
        assert "shadows=on|off" in msg and "texture-filter=nearest|bilinear|bilinear-corner" in msg


def test_api_mapping_same_keys():
    s = settings_from_mapping(
        {
            "stage": "intersect",
            "shadows": True,
            "texture_filter": "bilinear",
            "samples": 4,
            "depth-of-field": "on",
        }
    )
    assert (s.stage, s.shadows, s.texture_filter, s.samples, s.depth_of_field) == (
        "intersect",
        True,
        "bilinear",
        4,
        True,
    )
    with pytest.raises(CourseSettingsError):
        settings_from_mapping({"samples": True})
    with pytest.raises(CourseSettingsError):
        settings_from_mapping(["shadows=off"])


def test_infer_stage(tmp_path: Path):
    a = tmp_path / "course" / "intersect" / "optional" / "x.json"
    assert infer_stage(a)[0] == "intersect" and "intersect/" in infer_stage(a)[1]
    assert infer_stage(tmp_path / "illuminate" / "required" / "x.json")[0] == "illuminate"
    assert infer_stage(tmp_path / "other" / "x.json") == (None, None)
    assert infer_stage(tmp_path / "intersect" / "illuminate" / "x.json") == (
        None,
        None,
    )  # ambiguous


def test_switches_reach_the_scene():
    d = course(kt=0.5)
    s = convert_cs1230(d, settings=parse_course_settings("shadows=off,samples=20"))
    assert s["image"]["shadows"] is False
    assert (s["image"]["samples"], s["image"]["sampling"]) == (20, "stratified")
    assert (
        s["image"]["transmission"] == "course"
    )  # the preset's rule, where something is transparent
    m = s["objects"][0]["material"]
    assert m["reflective"] == [0.5] * 3 and m["transparent"] == [0.5] * 3
    s = convert_cs1230(
        d, settings=parse_course_settings("reflection=off,refraction=off,samples=16")
    )
    m = s["objects"][0]["material"]
    assert m["reflective"] == [0.0] * 3 and m["transparent"] == [0.0] * 3
    assert s["image"]["samples"] == 16 and "sampling" not in s["image"]
    s = convert_cs1230(d, settings=parse_course_settings("transmission=spec"))
    assert "transmission" not in s["image"]
    s = convert_cs1230(d, settings=parse_course_settings("", "intersect"))
    assert [lt["type"] for lt in s["lights"]] == ["directional"]


def test_depth_of_field_maps_the_course_lens():
    d = course(camera={"aperture": 0.008, "focalLength": 3.0})
    with pytest.raises(SceneError) as exc:
        convert_cs1230(d)  # no stage: refused, and the message names the switch
    assert "depth-of-field=on" in str(exc.value)
    cam = convert_cs1230(d, stage="illuminate")["camera"]
    assert "aperture" not in cam  # a stage alone: the course's pinhole
    cam = convert_cs1230(d, settings=parse_course_settings("depth-of-field=on"))["camera"]
    assert (cam["aperture"], cam["focal_distance"]) == (0.008, 3.0)
    scene = load_any_scene(d, course_settings="depth-of-field=on,samples=4")
    assert scene.camera.aperture == 0.008 and scene.image.samples == 4


def _textured(tmp_path: Path, file: str, where: str) -> tuple[dict, Path]:
    stage = tmp_path / "illuminate"
    (stage / where).mkdir(parents=True)
    (stage / where / "mars.png").write_bytes(PNG_2x2)
    scene_dir = stage / "extra_credit"
    scene_dir.mkdir(exist_ok=True)
    prims = [{"type": "cube", "textureFile": file, "blend": 1}]
    return course(prims), scene_dir


@pytest.mark.parametrize(
    "file",
    ["file:src/../../../image_source/mars.png", "textures/mars.png", "file:textures/mars.png"],
)
def test_texture_fallback_to_the_stage_textures_folder(tmp_path: Path, file: str):
    """file: paths, and paths that name no file, fall back to the file of that name in the
    stage's textures/ folder (here illuminate/optional/textures/, as the course's repository
    has it), never outside the texture root."""
    d, scene_dir = _textured(tmp_path, file, "optional/textures")
    s = convert_cs1230(d, base_dir=scene_dir, embed_textures=True, settings=PRESETS["illuminate"])
    (entry,) = s["textures"].values()
    assert "data" in entry
    # without the scene's folder (HTTP) a file: path that escapes falls back as written
    s = convert_cs1230(d, settings=PRESETS["illuminate"])
    (entry,) = s["textures"].values()
    assert entry["path"] in ("textures/mars.png",)


def test_texture_fallback_stays_inside(tmp_path: Path):
    d, scene_dir = _textured(tmp_path, "file:../../elsewhere/secret.png", "optional/textures")
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "secret.png").write_bytes(PNG_2x2)  # outside the texture root
    d["groups"][0]["primitives"][0]["textureFile"] = "file:nothere/secret.png"
    with pytest.raises(SceneError) as exc:
        convert_cs1230(d, base_dir=scene_dir, embed_textures=True, settings=PRESETS["illuminate"])
    assert "texture file not found" in str(exc.value)


def test_texture_filter_setting(tmp_path: Path):
    d, scene_dir = _textured(tmp_path, "textures/mars.png", "optional/textures")
    s = convert_cs1230(
        d,
        base_dir=scene_dir,
        embed_textures=True,
        settings=parse_course_settings("texture-filter=bilinear-corner"),
    )
    assert s["objects"][0]["material"]["texture"]["filter"] == "bilinear-corner"
    s = convert_cs1230(
        d, base_dir=scene_dir, embed_textures=True, settings=parse_course_settings("textures=off")
    )
    assert "textures" not in s and "texture" not in s["objects"][0]["material"]


def test_cli_course_settings(tmp_path: Path, capsys):
    from tessera.cli import main

    folder = tmp_path / "intersect" / "required"
    folder.mkdir(parents=True)
    src = folder / "scene.json"
    src.write_text(json.dumps(course()))
    out = tmp_path / "out.json"
    assert main(["convert", str(src), "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert "stage intersect" in said and "inferred" in said and "intersect/ folder" in said
    assert json.loads(out.read_text())["image"]["max_depth"] == 0
    # an explicit stage wins over the folder
    assert (
        main(
            [
                "convert",
                str(src),
                "-o",
                str(out),
                "--stage",
                "illuminate",
                "--course-settings",
                "shadows=off",
            ]
        )
        == 0
    )
    s = json.loads(out.read_text())
    assert s["image"]["max_depth"] == 4 and s["image"]["shadows"] is False
    assert "inferred" not in capsys.readouterr().out
    assert main(["convert", str(src), "-o", str(out), "--course-settings", "shadow=off"]) == 2
    err = capsys.readouterr().err
    assert "unknown course setting 'shadow'" in err and "depth-of-field=on|off" in err


def test_api_course_settings_beside_the_scene():
    """POST /v1/render and the scenes of POST /v1/jobs: a CS1230 scenefile may carry a
    course_settings object beside its keys (accept_scene, the one place both go through)."""
    from tessera.api.scenes import accept_scene
    from tessera.settings import Limits

    d = course(camera={"aperture": 0.008, "focalLength": 3.0})
    d["course_settings"] = {
        "stage": "illuminate",
        "depth-of-field": "on",
        "samples": 20,
        "shadows": "off",
    }
    acc = accept_scene(d, Limits(), None)
    assert acc.scene.camera.aperture == 0.008 and acc.scene.image.samples == 20
    assert acc.scene.image.shadows is False and acc.scene.image.sampling == "stratified"
    d["course_settings"] = {"shadow": "off"}
    with pytest.raises(SceneError) as exc:
        accept_scene(d, Limits(), None, "scene")
    assert exc.value.errors[0].path == "scene.course_settings.shadow"
    t = {"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]}, "course_settings": {}}
    with pytest.raises(SceneError) as exc:
        accept_scene(t, Limits(), None)
    assert "only to CS1230" in str(exc.value)


def test_the_conformance_data_is_found_where_the_variable_says(tmp_path, monkeypatch) -> None:
    from tessera.formats.cs1230 import conformance

    monkeypatch.setenv(conformance.ENV_DATA_DIR, str(tmp_path / "course"))
    assert conformance.default_data_dir() == tmp_path / "course"
    monkeypatch.delenv(conformance.ENV_DATA_DIR)
    default = conformance.default_data_dir()
    assert default.parts[-3:] == ("shared", "conformance", "cs1230")
    text = conformance.missing_data_message(tmp_path / "nowhere")
    assert "Brown CSCI 1230" in text and "BrownCSCI1230/scenefiles" in text
    assert str(tmp_path / "nowhere") in text and conformance.ENV_DATA_DIR in text


def test_report_without_data_says_what_the_data_is(tmp_path, capsys, monkeypatch) -> None:
    import tessera.cli as cli
    from tessera.formats.cs1230 import conformance

    monkeypatch.setenv(conformance.ENV_DATA_DIR, str(tmp_path / "absent"))
    assert cli.main(["cs1230", "report"]) == 2
    err = capsys.readouterr().err
    assert "Brown CSCI 1230" in err and "TESSERA_CS1230_DIR" in err
