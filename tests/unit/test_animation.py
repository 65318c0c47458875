"""Animation: interpolation against hand-computed values, frame lists, the rules of the
``animation`` block, and the static scene a frame gives (docs/scene-format.md, Animation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tessera.errors import SceneError
from tessera.scene.animation import (
    interpolate_rotation,
    interpolate_vector,
    parse_frames,
    quat_from_value,
    quat_matrix,
    scene_at,
    still,
)
from tessera.scene.model import Rotate, compose
from tessera.scene.parse import parse_scene


def _scene(tracks, objects=None, lights=None, **anim) -> dict:
    return {
        "camera": {"eye": [0, 1, 6], "look_at": [0, 1, 0]},
        "image": {"width": 16, "height": 16},
        "lights": lights
        if lights is not None
        else [{"type": "point", "name": "key", "position": [5, 8, 5], "color": [1, 1, 1]}],
        "objects": objects
        if objects is not None
        else [
            {"type": "sphere", "name": "ball", "radius": 0.5},
            {
                "type": "group",
                "name": "rig",
                "transform": [{"translate": [1, 0, 0]}],
                "children": [{"type": "box", "name": "crate"}],
            },
        ],
        "animation": {"tracks": tracks, **anim},
    }


def _errors(doc: dict) -> list[str]:
    with pytest.raises(SceneError) as e:
        parse_scene(doc)
    return [str(x) for x in e.value.errors]


# ------------------------------------------------------------------ interpolation


def test_linear_and_step_and_holding_ends() -> None:
    frames, vals = [0, 10], [[0, 0, 0], [10, 20, 30]]
    assert interpolate_vector(frames, vals, 2.5, "linear").tolist() == [2.5, 5.0, 7.5]
    assert interpolate_vector(frames, vals, -5, "linear").tolist() == [0, 0, 0]
    assert interpolate_vector(frames, vals, 99, "linear").tolist() == [10, 20, 30]
    assert interpolate_vector([1, 5], [[1], [2]], 4.99, "step").tolist() == [1]
    assert interpolate_vector([1, 5], [[1], [2]], 5, "step").tolist() == [2]
    assert interpolate_vector([1, 5], [[1], [2]], 0, "step").tolist() == [1]


def test_smooth_is_catmull_rom_hermite() -> None:
    # Keys on y = x^2 at x = 0..3: tangents (4 - 0)/2 = 2 and (9 - 1)/2 = 4 at x = 1, 2;
    # at s = 1/2: 1/2*1 + 1/8*2 + 1/2*4 - 1/8*4 = 2.25.
    v = interpolate_vector([0, 1, 2, 3], [[0], [1], [4], [9]], 1.5, "smooth")
    assert v.tolist() == [2.25]
    # One-sided end tangent: (1 - 0)/1 at x = 0, (4 - 0)/2 at x = 1:
    # 1/2*0 + 1/8*1 + 1/2*1 - 1/8*2 = 0.375.
    assert interpolate_vector([0, 1, 2, 3], [[0], [1], [4], [9]], 0.5, "smooth").tolist() == [0.375]
    # Through the keys exactly, and non-uniform spacing uses the frame distances.
    assert interpolate_vector([0, 2, 3], [[0], [2], [3]], 2, "smooth").tolist() == [2.0]
    mid = interpolate_vector([0, 2, 3], [[0], [2], [3]], 1, "smooth")
    assert mid.tolist() == [1.0]  # a straight line stays straight


def _rotated(q, v) -> np.ndarray:
    return quat_matrix(q)[:3, :3] @ np.asarray(v, dtype=float)


def test_slerp_across_180_degrees() -> None:
    q0 = quat_from_value(Rotate(axis=(0, 1, 0), angle=0))
    q180 = quat_from_value(Rotate(axis=(0, 1, 0), angle=180))
    half = interpolate_rotation([0, 10], [q0, q180], 5, "linear")
    h = math.sqrt(0.5)
    assert np.allclose(half, [0, h, 0, h], atol=1e-15)
    assert np.allclose(_rotated(half, [1, 0, 0]), [0, 0, -1], atol=1e-15)
    # 0 -> 270 degrees: the shorter arc is -90, so halfway is -45 degrees about y.
    q270 = quat_from_value(Rotate(axis=(0, 1, 0), angle=270))
    mid = interpolate_rotation([0, 10], [q0, q270], 5, "linear")
    want = [0, -math.sin(math.radians(22.5)), 0, math.cos(math.radians(22.5))]
    assert np.allclose(mid, want, atol=1e-15)
    # Quaternion keys, 180 degrees about z: halfway is 90 degrees.
    from tessera.scene.animation import Quaternion

    qa = quat_from_value(Quaternion(quaternion=(0, 0, 0, 2)))  # normalised when read
    qb = quat_from_value(Quaternion(quaternion=(0, 0, 1, 0)))
    r = interpolate_rotation([0, 1], [qa, qb], 0.5, "linear")
    assert np.allclose(_rotated(r, [1, 0, 0]), [0, 1, 0], atol=1e-15)


def test_squad_of_a_steady_turn_is_the_steady_turn() -> None:
    qs = [quat_from_value(Rotate(axis=(0, 0, 1), angle=a)) for a in (0, 90, 180)]
    for f, angle in ((0.5, 45), (1.25, 112.5), (1.75, 157.5)):
        got = interpolate_rotation([0, 1, 2], qs, f, "smooth")
        want = quat_from_value(Rotate(axis=(0, 0, 1), angle=angle))
        assert np.allclose(got, want, atol=1e-12), (f, got, want)
    assert np.array_equal(interpolate_rotation([0, 1, 2], qs, 1.5, "step"), qs[1])


# ------------------------------------------------------------------ frame lists


@pytest.mark.parametrize(
    "spec, frames",
    [
        ("1-48", list(range(1, 49))),
        ("1-10x3", [1, 4, 7, 10]),
        ("1,5,10-12", [1, 5, 10, 11, 12]),
        ("7", [7]),
        ("1,1-3", [1, 2, 3]),
        (" 2 - 4 ", [2, 3, 4]),
    ],
)
def test_frame_lists(spec: str, frames: list[int]) -> None:
    assert parse_frames(spec) == frames


@pytest.mark.parametrize(
    "spec, says",
    [
        ("1-0", "ends before it starts"),
        ("a-b", "is not N, N-M or N-MxS"),
        ("1-1000000", "more than 10000 frames"),
        ("5x2", "a step needs a range"),
        ("1-9x0", "step after x must be >= 1"),
        ("", "got nothing"),
        ("-3", "is not N, N-M"),
        ("1.5", "is not N, N-M"),
    ],
)
def test_frame_lists_refused(spec: str, says: str) -> None:
    with pytest.raises(ValueError) as e:
        parse_frames(spec)
    assert says in str(e.value)


# ------------------------------------------------------------------ the block's rules


def test_a_scene_without_names_or_animation_dumps_as_before() -> None:
    doc = {"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "objects": [{"type": "sphere"}]}
    dumped = parse_scene(doc).model_dump(mode="json")
    assert "animation" not in dumped and "name" not in dumped["camera"]
    assert "name" not in dumped["objects"][0]


def test_targets_and_properties_are_checked_with_suggestions() -> None:
    errs = _errors(
        _scene(
            [
                {
                    "target": "object:bal",
                    "property": "translate",
                    "keys": [{"frame": 1, "value": [0, 0, 0]}],
                }
            ]
        )
    )
    assert errs == [
        "animation.tracks[0].target: no object or group is named 'bal' (did you mean 'ball'?)"
    ]
    errs = _errors(
        _scene(
            [{"target": "camera", "property": "eyes", "keys": [{"frame": 1, "value": [0, 0, 0]}]}]
        )
    )
    assert (
        "animation.tracks[0].property: camera has no animatable property 'eyes' (did you mean 'eye'?)"
        in errs[0]
    )
    errs = _errors(
        _scene(
            [
                {
                    "target": "light:kye",
                    "property": "color",
                    "keys": [{"frame": 1, "value": [1, 1, 1]}],
                }
            ]
        )
    )
    assert "no light is named 'kye' (did you mean 'key'?)" in errs[0]
    errs = _errors(
        _scene([{"target": "scene", "property": "x", "keys": [{"frame": 1, "value": 1}]}])
    )
    assert "must be 'camera', 'light:NAME' or 'object:NAME'" in errs[0]


def test_values_must_suit_the_property() -> None:
    errs = _errors(
        _scene(
            [
                {
                    "target": "object:ball",
                    "property": "rotate",
                    "keys": [{"frame": 1, "value": [0, 1, 0]}],
                }
            ]
        )
    )
    assert errs == [
        "animation.tracks[0].keys[0].value: rotate takes {axis, angle} or {quaternion: [x, y, z, w]}"
    ]
    errs = _errors(
        _scene(
            [{"target": "camera", "property": "fov_y", "keys": [{"frame": 1, "value": [1, 2, 3]}]}]
        )
    )
    assert errs == ["animation.tracks[0].keys[0].value: fov_y takes a number"]
    errs = _errors(
        _scene([{"target": "object:ball", "property": "scale", "keys": [{"frame": 1, "value": 0}]}])
    )
    assert "scale must have no zero factor" in errs[0]


def test_key_frames_increase_and_the_range_is_ordered() -> None:
    keys = [{"frame": 5, "value": [0, 0, 0]}, {"frame": 5, "value": [1, 1, 1]}]
    errs = _errors(_scene([{"target": "object:ball", "property": "translate", "keys": keys}]))
    assert "key frames must increase (5 after 5)" in " ".join(errs)
    errs = _errors(_scene([], frame_start=10, frame_end=3))
    assert "frame_end (3) must be at least frame_start (10)" in " ".join(errs)
    doc = _scene(
        [{"target": "camera", "property": "eye", "keys": [{"frame": 1, "value": [0, 1, 6]}]}] * 2
    )
    assert "a second track for camera eye" in " ".join(_errors(doc))


def test_names_are_unique() -> None:
    objs = [
        {"type": "sphere", "name": "a"},
        {"type": "group", "children": [{"type": "box", "name": "a"}]},
    ]
    errs = _errors(_scene([], objects=objs))
    assert errs == ["objects[1].children[0].name: 'a' is already the name of objects[0]"]
    lights = [{"type": "point", "name": "k", "position": [0, 1, 0], "color": [1, 1, 1]}] * 2
    assert _errors(_scene([], lights=lights)) == [
        "lights[1].name: 'k' is already the name of lights[0]"
    ]


# ------------------------------------------------------------------ a frame's scene


def test_an_object_s_placement_applies_after_its_own_transform() -> None:
    objs = [
        {
            "type": "group",
            "children": [
                {"type": "sphere", "name": "s", "transform": [{"translate": [1, 0, 0]}]},
                {"type": "box"},
            ],
        }
    ]
    tracks = [
        {"target": "object:s", "property": "translate", "keys": [{"frame": 0, "value": [0, 2, 0]}]},
        {
            "target": "object:s",
            "property": "rotate",
            "keys": [{"frame": 0, "value": {"axis": [0, 0, 1], "angle": 90}}],
        },
        {"target": "object:s", "property": "scale", "keys": [{"frame": 0, "value": 2}]},
    ]
    scene = parse_scene(_scene(tracks, objects=objs, frame_start=0))
    s = scene_at(scene, 0).objects[0].children[0]
    p = compose(s.transform) @ np.array([1.0, 0.0, 0.0, 1.0])
    # own: (2, 0, 0); scale 2: (4, 0, 0); 90 degrees about z: (0, 4, 0); then + (0, 2, 0).
    assert np.allclose(p[:3], [0, 6, 0], atol=1e-12)
    assert scene_at(scene, 0).objects[0].children[1] is scene.objects[0].children[1]


def test_camera_and_light_tracks_and_the_first_frame_for_still_renders() -> None:
    tracks = [
        {
            "target": "camera",
            "property": "eye",
            "keys": [{"frame": 1, "value": [0, 1, 6]}, {"frame": 11, "value": [0, 1, 16]}],
        },
        {
            "target": "light:key",
            "property": "color",
            "interpolation": "step",
            "keys": [{"frame": 1, "value": [1, 1, 1]}, {"frame": 6, "value": [0.5, 0, 0]}],
        },
    ]
    scene = parse_scene(_scene(tracks, frame_start=3))
    f = scene_at(scene, 6)
    assert f.camera.eye == (0.0, 1.0, 11.0) and f.lights[0].color == (0.5, 0.0, 0.0)
    assert f.animation is None and f.objects is scene.objects
    assert still(scene).camera.eye == (0.0, 1.0, 8.0)  # frame_start = 3
    assert scene.animation.frames() == list(range(3, 12))  # frame_end: the last key's


def test_a_smooth_overshoot_is_refused_naming_the_frame() -> None:
    keys = [
        {"frame": 0, "value": [0, 0, 0]},
        {"frame": 10, "value": [0, 0, 0]},
        {"frame": 20, "value": [1, 1, 1]},
    ]
    tracks = [{"target": "light:key", "property": "color", "interpolation": "smooth", "keys": keys}]
    scene = parse_scene(_scene(tracks, frame_start=0))
    scene_at(scene, 15)  # between the last two keys the curve stays >= 0
    with pytest.raises(SceneError) as e:
        scene_at(scene, 5)  # -1/8 * 10 * (1/20) = -0.0625 on each channel
    msg = str(e.value.errors[0])
    assert msg.startswith("lights[0].color[0]: at animation frame 5:") and "overshoot" in msg
