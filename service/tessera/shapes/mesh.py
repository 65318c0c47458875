"""The triangle mesh (OBJ/PLY or inline): its rows carry no parameters (``flat.mesh[i]``
indexes the scene's distinct meshes) and its geometry lives in the compiled mesh arrays
(scene/compile/mesh*.py, a BVH of its own walked by kernels/shapes/mesh.cl); the float64
reference is reference/mesh.py and the POV export a ``mesh2`` (export_pov.py)."""

from __future__ import annotations

from .spec import Shape


def _row(o) -> tuple[list[float], int]:
    return [0.0] * 6, (1 if o.closed else 0) | (2 if o.smooth else 0)  # FLAG_CAPPED, FLAG_SMOOTH


SHAPE = Shape(
    name="mesh",
    model="Mesh",
    kernel="shapes/mesh.cl",
    kernel_deps=("shapes/bvh.cl",),  # its own BVH walk
    cl_intersect="""{
    closed = (ob->flags & OBJ_CAPPED) != 0u;
    vreal u_, v_;
    ok = mesh_intersect(ob, nodes, geom, o, d, active, tmax, &t, &n, &u_, &v_);
#if TESSERA_TEXTURES
    mu = u_;
    mv = v_;
#endif
}""",
    cl_occluded="ok = mesh_occluded(ob, nodes, geom, o, d, tmax, active);",
    to_row=_row,
    from_row=None,  # the shared mesh model: FlatScene.meshes[flat.mesh[i]]
    capped_flag=True,  # FLAG_CAPPED: closed
    closed=lambda p: bool(p["closed"]),
)
