"""Textures on a scene of the bulk fast path (512 primitives and more arrive as columns,
``scene.objects`` empty): the kernels see the same decoded textures as for the same
scene validated object by object. A trial shape found the fast path rendering every
texture as the 1 x 1 black stand-in (``used_textures`` walked ``scene.objects``)."""

from __future__ import annotations

import json

import numpy as np
from tessera.scene.model import Scene
from tessera.scene.parse import parse_scene
from tessera.scene.textures import load_textures, used_textures

CHECKER_PNG = (
    "iVBORw0KGgoAAAANSUhEUgAAAAQAAAAECAIAAAAmkwkpAAAAAXNSR0IDN8dNUwAAAARnQU1BAACxjwv8YQUAAAAgY0hSTQAAeiYAAICE"
    "AAD6AAAAgOgAAHUwAADqYAAAOpgAABdwnLpRPAAAAA5lWElmTU0AKgAAAAgAAAAAAAAA0lOTAAAACW9GRnMAAAAAAAAAAADaKrbOAAAA"
    "GElEQVQImWN4pqEhZ3MHQjLAWUCSAacMAPgDE2HzQ5IRAAAAAElFTkSuQmCC"
)


def _scene(n: int = 600) -> dict:
    rng = np.random.default_rng(3)
    tex = {"diffuse": [1, 1, 1], "texture": {"image": "checker", "repeat": [4, 2]}}
    objs = [
        {
            "type": "sphere",
            "center": [float(x), float(y), float(z)],
            "radius": 0.35,
            "material": "checkered" if k % 2 else tex,
        }
        for k, (x, y, z) in enumerate(rng.uniform(-6, 6, size=(n, 3)))
    ]
    return {
        "camera": {"eye": [0, 0, 16], "look_at": [0, 0, 0]},
        "image": {"width": 64, "height": 48},
        "lights": [{"type": "point", "position": [5, 8, 12], "color": [1, 1, 1]}],
        "textures": {"checker": {"data": CHECKER_PNG}},
        "materials": {"checkered": tex},
        "objects": objs,
    }


def test_a_bulk_scene_uses_its_textures() -> None:
    text = json.dumps(_scene())
    bulk = parse_scene(text)
    assert bulk.is_bulk and not bulk.objects  # the fast path took it
    assert used_textures(bulk) == {"checker"}
    assert load_textures(bulk)["checker"].shape == (4, 4, 3)  # decoded, not the stand-in


def test_bulk_and_model_paths_render_the_same_textured_image(cl_engine) -> None:
    text = json.dumps(_scene())
    bulk = parse_scene(text)
    model = Scene.model_validate_json(text)
    assert bulk.is_bulk and not model.is_bulk
    a = cl_engine.render(bulk).image
    b = cl_engine.render(model).image
    assert np.array_equal(a, b)
    plain = json.loads(text)
    del plain["textures"]
    plain["materials"]["checkered"] = {"diffuse": [1, 1, 1]}
    for o in plain["objects"]:
        if isinstance(o["material"], dict):
            o["material"] = {"diffuse": [1, 1, 1]}
    untextured = cl_engine.render(parse_scene(json.dumps(plain))).image
    assert not np.array_equal(a, untextured)  # the checker is on the spheres
