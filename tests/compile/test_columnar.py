"""The columnar pipeline against the per-object one it replaced, and the bulk fast path
against the pydantic model path.

``legacy_compile.py`` is the compiler as it was before the columnar rewrite (one Python
loop per primitive over pydantic models), kept here as the oracle: on every shipped example
and on generated scenes the new compiler must give the same kernel inputs (the BVH aside:
its builder changed on purpose, which only changes the order objects are tested in, and the
images must still be bit-identical).
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import legacy_compile as LC  # noqa: E402
from tessera.errors import SceneError  # noqa: E402
from tessera.examples import example_path, list_examples  # noqa: E402
from tessera.scene.bulk import BULK_MIN  # noqa: E402
from tessera.scene.compile import CompiledScene, compile_scene  # noqa: E402
from tessera.scene.flat import flatten  # noqa: E402
from tessera.scene.model import Scene  # noqa: E402
from tessera.scene.parse import load_scene, parse_scene  # noqa: E402
from tessera.scene.textures import load_textures  # noqa: E402


def _textures(scene, folder):
    return load_textures(scene, scene_dir=str(folder)) if scene.textures else None


def _same_inputs(new: CompiledScene, old) -> None:
    """Everything but the BVH bit for bit; materials compared per object (the table may
    number them differently, never differently per object)."""
    assert new.scale == old.scale
    for name in ("lights", "texels", "texture_info"):
        assert getattr(new, name).tobytes() == getattr(old, name).tobytes(), name
    for f in new.params.dtype.names:
        if f != "n_nodes":
            assert new.params[f].tobytes() == old.params[f].tobytes(), f"params.{f}"
    assert (new.params["n_nodes"] > 0) == (old.params["n_nodes"] > 0)
    for f in new.objects.dtype.names:
        if f != "material":
            assert new.objects[f].tobytes() == old.objects[f].tobytes(), f"objects.{f}"
    got = new.materials[new.objects["material"]].tobytes()
    want = old.materials[old.objects["material"]].tobytes()
    assert got == want, "materials per object"
    # Defines newer than the legacy compiler: the traversal's (`old` may also be the new
    # compiler's model path, which has them: compared without them on both sides), meshes
    # (it had none), image.passes (off in both) and the material models' (issue 25): its
    # every material was Phong, so Phong's is on where there is an object.
    assert new.features.defines()["TESSERA_PASSES"] == 0
    traversal = ("TESSERA_BVH_WIDTH", "TESSERA_RAY_LANES")

    def defines(cs) -> dict:
        d = {k: v for k, v in cs.features.defines().items() if k not in traversal}
        return d | {"TESSERA_HAS_MESH": 0, "TESSERA_PASSES": 0}

    want = defines(old)
    if "TESSERA_HAS_PHONG" not in want:
        shapes = ("sphere", "box", "cylinder", "cone", "plane")
        want["TESSERA_HAS_PHONG"] = int(any(getattr(old.features, f"has_{s}") for s in shapes))
    assert defines(new) == want


@pytest.mark.parametrize("name", list_examples())
def test_examples_compile_as_before(name: str) -> None:
    path = example_path(name)
    scene = load_scene(path)
    tex = _textures(scene, path.parent)
    _same_inputs(compile_scene(scene, textures=tex), LC.compile_scene(scene, textures=tex))


def _kind_mix(n: int, seed: int = 3) -> dict:
    """n primitives of every analytic kind (groups with transforms, named, default and
    inline materials, primitives with their own transform), on a plane."""
    rng = np.random.default_rng(seed)
    objs: list = []
    group: list = []
    for i in range(n):
        x, y, z = rng.uniform(-6, 6), rng.uniform(-2, 2), rng.uniform(-12, -2)
        k = i % 5
        mat = ["red", None, {"diffuse": [0.2, 0.4, 0.9], "reflective": [0.2, 0.2, 0.2]}][i % 3]
        if k == 0:
            o = {"type": "sphere", "center": [x, y, z], "radius": float(rng.uniform(0.05, 0.3))}
        elif k == 1:
            o = {"type": "box", "min": [x, y, z], "max": [x + 0.2, y + 0.3, z + 0.1]}
        elif k == 2:
            o = {
                "type": "cylinder",
                "radius": 0.1,
                "y0": -0.2,
                "y1": 0.2,
                "capped": bool(i % 2),
                "transform": [{"translate": [x, y, z]}],
            }
        elif k == 3:
            o = {
                "type": "cone",
                "radius": 0.15,
                "y0": 0.0,
                "y1": 0.3,
                "transform": [
                    {"rotate": {"axis": [1, 0, 0], "angle": 30}},
                    {"translate": [x, y, z]},
                ],
            }
        else:
            o = {"type": "sphere", "center": [0, 0, 0], "radius": 0.1}
            group.append(o | ({"material": mat} if mat is not None else {}))
            continue
        if mat is not None:
            o["material"] = mat
        objs.append(o)
    objs.insert(
        len(objs) // 2,
        {
            "type": "group",
            "transform": [{"scale": [1.5, 0.5, 1.0]}, {"translate": [0, 1, -5]}],
            "children": [
                {
                    "type": "group",
                    "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 45}}],
                    "children": group,
                }
            ],
        },
    )
    objs.append({"type": "plane", "point": [0, -2.5, 0], "material": "red"})
    return {
        "camera": {"eye": [0, 1, 6], "look_at": [0, 0, -6]},
        "image": {"width": 64, "height": 48, "max_depth": 2},
        "lights": [{"type": "point", "position": [3, 6, 4], "color": [1, 1, 1]}],
        "materials": {"red": {"diffuse": [0.9, 0.2, 0.1], "specular": [0.4, 0.4, 0.4]}},
        "objects": objs,
    }


def _model_path(data: dict) -> Scene:
    return Scene.model_validate_json(json.dumps(data), strict=True)


def test_bulk_path_is_taken_for_big_scenes() -> None:
    data = _kind_mix(2 * BULK_MIN)
    assert parse_scene(data).is_bulk
    assert not parse_scene(_kind_mix(BULK_MIN // 4)).is_bulk


def test_bulk_flat_matches_model_flat() -> None:
    data = _kind_mix(2 * BULK_MIN)
    a, b = flatten(parse_scene(data)), flatten(_model_path(data))
    assert len(a) == len(b) == 2 * BULK_MIN + 1
    for name in ("kind", "params", "flags", "matrix", "mesh"):  # matrix: per primitive
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    ma = [a.materials[i].model_dump_json() for i in a.material]
    mb = [b.materials[i].model_dump_json() for i in b.material]
    assert ma == mb
    assert [a.path(i) for i in range(len(a))] == b.paths


def test_bulk_compiles_like_model_path_and_like_before() -> None:
    data = _kind_mix(2 * BULK_MIN)
    bulk, model = parse_scene(data), _model_path(data)
    a, b = compile_scene(bulk), compile_scene(model)
    for name in ("params", "lights", "nodes", "order", "geometry"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    # The bulk path shares equal inline materials (one table entry per distinct value);
    # the model path keeps one per inline object. Per object they are the same.
    assert len(a.materials) < len(b.materials)
    _same_inputs(a, b)
    assert a.features.defines() == b.features.defines()  # the traversal ones too
    _same_inputs(a, LC.compile_scene(model))


def test_bulk_scene_dumps_to_an_equivalent_scene() -> None:
    data = _kind_mix(2 * BULK_MIN)
    bulk = parse_scene(data)
    again = parse_scene(bulk.model_dump(mode="json"))
    assert again.is_bulk
    a, b = compile_scene(bulk), compile_scene(again)
    for name in ("params", "objects", "nodes", "order"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert bulk.model_dump_json() == again.model_dump_json()


def _broken(mutate) -> dict:
    data = _kind_mix(2 * BULK_MIN)
    d = copy.deepcopy(data)
    mutate(d["objects"])
    return d


# Documents each breaking one rule: (edit of the object list, error path, words of the message).
REFUSALS = [
    (lambda o: o[0].update(radius=-1.0), "objects[0].radius", "greater than 0"),
    (lambda o: o[0].update(radius="1"), "objects[0].radius", "number"),
    (lambda o: o[0].update(radius=10**400), "objects[0].radius", ""),
    (lambda o: o[0].update(center=[0, 0]), "objects[0].center", ""),
    (lambda o: o[0].update(center=[0, True, 0]), "objects[0].center", ""),
    (lambda o: o[0].update(colour=[1, 0, 0]), "objects[0].colour", "unknown key"),
    (lambda o: o[1].update(min=[1, 1, 1], max=[0, 2, 2]), "objects[1]", "min must be < max"),
    (lambda o: o[0].update(material="nope"), "objects[0].material", "unknown material"),
    (lambda o: o[0].update(material={"diffuse": [1, 1]}), "objects[0].material", ""),
    (lambda o: o[0].update(material=3), "objects[0].material", ""),
    (lambda o: o[2].update(transform=[{"scale": 0}]), "objects[2].transform", "zero"),
    (lambda o: o[2].update(transform=None), "objects[2].transform", ""),
    (lambda o: o[2].update(capped="yes"), "objects[2].capped", ""),
    (lambda o: o[2].update(capped=1), "objects[2].capped", ""),
    (lambda o: o[-1].update(normal=[0, 0, 0]), "objects[", "non-zero"),
    (lambda o: o.insert(0, {"type": "torus"}), "objects[0]", ""),
    (lambda o: o.insert(0, {"radius": 1}), "objects[0]", ""),
    (
        lambda o: o.insert(0, {"type": "group", "children": [{"type": "sphere", "radius": 0}]}),
        "objects[0].children[0].radius",
        "greater than 0",
    ),
]


@pytest.mark.parametrize(("mutate", "path", "needle"), REFUSALS)
def test_bulk_refuses_what_the_model_refuses(mutate, path: str, needle: str) -> None:
    data = _broken(mutate)
    with pytest.raises(SceneError) as e:
        parse_scene(data)
    with pytest.raises(ValueError):  # pydantic's ValidationError is a ValueError
        _model_path(data)
    msgs = [(f.path, f.message) for f in e.value.errors]
    assert any(p.startswith(path) and needle in m for p, m in msgs), msgs


def test_bulk_refuses_non_finite_numbers_by_path() -> None:
    data = _kind_mix(2 * BULK_MIN)
    text = json.dumps(data).replace('"radius": ', '"radius": NaN, "x": ', 1)
    with pytest.raises(SceneError) as e:
        parse_scene(text)
    assert "NaN" in e.value.errors[0].message


# --------------------------------------------------------------------------- images


def _as_new(old) -> CompiledScene:
    """A legacy compiled scene in the current container (no meshes: an empty geometry)."""
    fields = {
        k: getattr(old, k)
        for k in (
            "width",
            "height",
            "samples",
            "adaptive_threshold",
            "adaptive_samples",
            "features",
            "params",
            "objects",
            "materials",
            "lights",
            "nodes",
            "order",
            "texels",
            "texture_info",
            "scale",
            "eye",
            "key",
            "stats",
        )
    }
    from tessera.scene.compile import KernelFeatures

    feats = KernelFeatures(
        **{k: v for k, v in vars(old.features).items()}, has_mesh=False, has_phong=True
    )
    fields["features"] = feats
    fields["key"] = "legacy-" + old.key
    return CompiledScene(**fields)


@pytest.mark.parametrize("name", ["bench", "showcase", "many", "glass_tir", "far"])
def test_images_bit_identical_to_the_old_compiler(cl_engine, name: str) -> None:
    """Exact ties in t (``many`` and ``glass_tir`` have coincident faces) go to the object a
    brute-force loop meets first, whatever order a BVH visits them in; so the new compiler's
    image (new BVH) equals the old compiler's without its BVH, bit for bit."""
    path = example_path(name)
    scene = load_scene(path)
    scene = scene.model_copy(
        update={"image": scene.image.model_copy(update={"width": 96, "height": 64})}
    )
    tex = _textures(scene, path.parent)
    new = cl_engine.render_compiled(compile_scene(scene, textures=tex)).image
    opts = LC.RenderOptions(use_bvh=False)
    old = cl_engine.render_compiled(
        _as_new(LC.compile_scene(scene, textures=tex, options=opts))
    ).image
    assert np.array_equal(new, old), f"{np.count_nonzero(np.any(new != old, axis=2))} pixels differ"


# --------------------------------------------------------------------------- typed decoding


@pytest.fixture
def typed_always(monkeypatch):
    """Send every JSON text through scene/fastjson.py, whatever its size."""
    from tessera.scene import fastjson

    monkeypatch.setattr(fastjson, "FAST_MIN_BYTES", 0)
    return fastjson


def test_typed_decoding_flattens_like_the_dict_path(typed_always) -> None:
    data = _kind_mix(2 * BULK_MIN)
    a = flatten(parse_scene(json.dumps(data)))
    assert parse_scene(json.dumps(data)).is_bulk
    b = flatten(parse_scene(data))
    for name in ("kind", "params", "flags", "matrix", "mesh", "material"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert [m.model_dump_json() for m in a.materials] == [m.model_dump_json() for m in b.materials]
    assert [a.path(i) for i in range(len(a))] == [b.path(i) for i in range(len(b))]


def test_typed_decoding_is_taken(typed_always, monkeypatch) -> None:
    from tessera.scene import bulk

    seen = []
    real = bulk.attach_flat

    def spy(rest, objects):
        seen.append(type(objects[0]).__name__)
        return real(rest, objects)

    monkeypatch.setattr(bulk, "attach_flat", spy)
    assert parse_scene(json.dumps(_kind_mix(2 * BULK_MIN))).is_bulk
    assert seen and seen[0] != "dict", seen


@pytest.mark.parametrize(("mutate", "path", "needle"), REFUSALS)
def test_typed_decoding_refuses_what_the_model_refuses(
    typed_always, mutate, path: str, needle: str
) -> None:
    data = _broken(mutate)
    with pytest.raises(SceneError) as e:
        parse_scene(json.dumps(data))
    msgs = [(f.path, f.message) for f in e.value.errors]
    assert any(p.startswith(path) and needle in m for p, m in msgs), msgs


def test_typed_decoding_leaves_unknown_top_level_keys_to_the_model(typed_always) -> None:
    data = _kind_mix(2 * BULK_MIN)
    data["lightz"] = []
    with pytest.raises(SceneError) as e:
        parse_scene(json.dumps(data))
    assert [f.path for f in e.value.errors] == ["lightz"]


def test_bulk_dump_keeps_each_mesh_objects_own_settings(tmp_path) -> None:
    data = _kind_mix(2 * BULK_MIN)
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    data["objects"] += [
        {"type": "mesh", "vertices": v, "faces": [[0, 1, 2]], "smooth": False},
        {"type": "mesh", "vertices": v, "faces": [[0, 1, 2]], "closed": True},
    ]
    scene = parse_scene(data)
    assert scene.is_bulk and len(flatten(scene).meshes) == 1  # shared by content
    meshes = [o for o in scene.model_dump(mode="json")["objects"] if o["type"] == "mesh"]
    assert [(m["smooth"], m["closed"]) for m in meshes] == [(False, False), (False, True)]


@pytest.mark.parametrize("depth", [300, 3000])
def test_deep_nesting_in_a_big_file_is_a_scene_error(typed_always, depth: int) -> None:
    """Nesting past a parser's limit is the model path's clear error, not a crash (msgspec
    raised RecursionError past its own limit)."""
    import sys

    o: dict = {"type": "sphere"}
    for _ in range(depth):
        o = {"type": "group", "children": [o]}
    data = _kind_mix(2 * BULK_MIN)
    data["objects"].insert(0, o)
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 4 * depth + 1000))
    try:
        text = json.dumps(data)
    finally:
        sys.setrecursionlimit(old)
    with pytest.raises(SceneError) as e:
        parse_scene(text)
    assert "deep" in str(e.value) or "recursion" in str(e.value), e.value
