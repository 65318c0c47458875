"""The host-kernel ABI (tessera/abi/) is the one vocabulary of the kernel's Object flags:
the kernels' OBJ_* are generated from its table, and the flat scene's flags are its bits."""

import re
from importlib import resources

import numpy as np
from tessera import abi
from tessera.device import program
from tessera.scene.compile import compile_scene
from tessera.scene.flat import flatten
from tessera.scene.meshes import load_meshes
from tessera.scene.parse import parse_scene

TETRA = {
    "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
    "faces": [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    "normals": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
}


def _scene(objects):
    return parse_scene(
        {
            "version": 1,
            "camera": {"eye": [0, 0, 10], "look_at": [0, 0, 0], "up": [0, 1, 0]},
            "lights": [{"type": "point", "position": [0, 5, 5], "color": [1, 1, 1]}],
            "materials": {"m": {}},
            "objects": [{**o, "material": "m"} for o in objects],
        }
    )


def test_the_kernels_object_flags_are_generated_from_the_table():
    src = program.kernel_source()
    got = re.findall(r"#define (OBJ_[A-Z_]+) (\d+)u", src)
    assert dict((n, int(b)) for n, b in got) == {n: b for n, (b, _) in abi.OBJECT_FLAGS.items()}
    assert len(got) == len(abi.OBJECT_FLAGS)  # each defined once
    text = resources.files("tessera.kernels").joinpath("common/_types.cl").read_text()
    assert "#define OBJ_" not in text  # only the generated block defines them
    bits = [b for b, _ in abi.OBJECT_FLAGS.values()]
    assert all(b & (b - 1) == 0 for b in bits) and len(set(bits)) == len(bits)
    assert abi.SCENE_FLAGS < 256  # the flat scene keeps them in uint8


def test_the_flat_scenes_flags_are_the_kernels_bits():
    objects = [
        {"type": "cylinder", "capped": True},
        {"type": "cone", "capped": False},
        {"type": "mesh", **TETRA, "closed": True, "smooth": True},
        {"type": "mesh", **TETRA, "closed": False, "smooth": True},
        {"type": "sphere"},
    ]
    scene = _scene(objects)
    flat = flatten(scene)
    assert flat.flags.tolist() == [2, 0, 2 | 4, 4, 0]  # OBJ_CAPPED = 2, OBJ_SMOOTH = 4
    assert (abi.OBJ_CAPPED, abi.OBJ_SMOOTH) == (2, 4)
    assert [o["capped"] for o in flat.to_objects()[:2]] == [True, False]
    compiled = compile_scene(scene, meshes=load_meshes(flat))
    # The kernel's records carry the same bits (mesh: OBJ_SMOOTH needs normals, which it has).
    by_type = {}
    for rec in compiled.objects:
        by_type.setdefault(int(rec["type"]), []).append(int(rec["flags"]))
    assert by_type[2] == [abi.OBJ_CAPPED]  # the cylinder
    assert by_type[3] == [0]  # the uncapped cone
    assert sorted(f & abi.SCENE_FLAGS for f in by_type[5]) == [abi.OBJ_SMOOTH, 6]


def test_the_bulk_path_stores_the_same_bits():
    objects = [{"type": "cylinder", "capped": i % 2 == 0} for i in range(600)]
    flat = flatten(_scene(objects))
    assert flat.bulk  # the columns path, not the model's
    assert np.array_equal(flat.flags, np.tile(np.array([2, 0], dtype=np.uint8), 300))
