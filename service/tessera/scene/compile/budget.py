"""What a compiled scene will take, known before it is compiled, and the memory budget a
scene must fit (a limit that follows memory, not a primitive count).

The estimate is the device side (the arrays ``compile_scene`` hands the kernels): per
bounded primitive its object record, about one BVH node (leaves of up to 2) and its entry
in the leaf order; per mesh triangle its three vertices, about one node of its mesh's
BVH and, where the mesh has normals or (u, v), its attribute record; texels at 16 bytes.
Meshes are counted once however many objects use them. Host memory while compiling peaks
at a few times this (temporaries of the columnar pipeline); see docs/robustness.md.
"""

from __future__ import annotations

from ... import abi as L
from ...errors import FieldError, SceneTooLarge

__all__ = ["DEFAULT_MAX_SCENE_BYTES", "SceneTooLarge", "check_budget", "estimate_bytes"]

DEFAULT_MAX_SCENE_BYTES = 4 * 2**30  # 4 GiB: 10 M spheres compile to ~1.3 GiB

BYTES_PER_OBJECT = L.OBJECT.itemsize + L.BVH_NODE.itemsize + 4
BYTES_PER_TRIANGLE = 3 * 16 + L.BVH_NODE.itemsize
BYTES_PER_TRIANGLE_ATTRS = 4 * 16


def estimate_bytes(
    n_objects: int, triangles: int = 0, attr_triangles: int = 0, texels: int = 0
) -> int:
    return (
        n_objects * BYTES_PER_OBJECT
        + triangles * BYTES_PER_TRIANGLE
        + attr_triangles * BYTES_PER_TRIANGLE_ATTRS
        + texels * 16
    )


def _size(n: int) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:,.1f} {unit}"
    return f"{n} bytes"


def check_budget(estimate: int, budget: int | None, what: str = "objects") -> None:
    """Raise :class:`SceneTooLarge` naming the estimate when it exceeds ``budget``."""
    if budget is not None and estimate > budget:
        raise SceneTooLarge(
            [
                FieldError(
                    what,
                    (
                        f"the compiled scene would take about {_size(estimate)} ({estimate} bytes), above "
                        f"the memory budget of {_size(budget)}"
                    ),
                )
            ]
        )
