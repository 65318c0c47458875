"""The bits of the kernel's ``Object.flags``: one table, from which the kernels' ``OBJ_*``
``#define``s are generated (``device/program.py``, right after ``common/_types.cl``).

The flat scene (``scene/flat.py``) stores the bits a scene states in these same values:
``OBJ_CAPPED`` (a cylinder's or cone's caps, a mesh's ``closed``) and ``OBJ_SMOOTH`` (a
mesh's ``smooth``), its ``SCENE_FLAGS``. The compiler adds ``OBJ_IDENTITY`` (parameters
baked into world space) and ``OBJ_UV`` (a mesh with (u, v)), keeps ``OBJ_CAPPED`` only for
the shapes whose record says ``capped_flag`` and ``OBJ_SMOOTH`` only for meshes with normals.
"""

from __future__ import annotations

OBJ_IDENTITY = 1
OBJ_CAPPED = 2
OBJ_SMOOTH = 4
OBJ_UV = 8

# name -> (bit, what it means); the order of the generated #defines
OBJECT_FLAGS: dict[str, tuple[int, str]] = {
    "OBJ_IDENTITY": (OBJ_IDENTITY, "params are already in world (camera-relative) space"),
    "OBJ_CAPPED": (OBJ_CAPPED, "cylinder/cone: caps present (closed surface); mesh: closed"),
    "OBJ_SMOOTH": (OBJ_SMOOTH, "mesh: interpolate vertex normals"),
    "OBJ_UV": (OBJ_UV, "mesh: per-corner (u, v) in its attribute records"),
}

SCENE_FLAGS = OBJ_CAPPED | OBJ_SMOOTH  # the bits a flat scene row may carry (uint8)


def cl_object_flags() -> str:
    """``#define OBJ_<NAME> <bit>u`` for each flag of :data:`OBJECT_FLAGS`."""
    return "".join(f"#define {n} {bit}u /* {doc} */\n" for n, (bit, doc) in OBJECT_FLAGS.items())
