"""The triangle mesh (OBJ/PLY or inline): its rows carry no parameters (``flat.mesh[i]``
indexes the scene's distinct meshes) and its geometry lives in the compiled mesh arrays
(scene/compile/mesh*.py, a BVH of its own walked by kernels/shapes/mesh.cl); the float64
reference is reference/mesh.py and the POV export a ``mesh2`` (formats/pov.py)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import (
    Field,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)

from ..abi import OBJ_CAPPED, OBJ_SMOOTH
from ..scene.model_base import (
    MeshFace,
    Vec3,
    _drop_extension_defaults,
    _Object,
    check_relative_path,
)
from .spec import Shape


class Mesh(_Object):
    """A triangle mesh in object space: from an OBJ/PLY/glTF ``file`` or inline ``vertices``
    and ``faces`` (zero-based; polygons with more than 3 vertices are split into a fan).
    ``normals`` and ``uvs`` (one per vertex) are an inline extension of the spec. A file
    that carries its own structure (a glTF scene, an OBJ with ``usemtl`` materials) is
    expanded when the scene is prepared into a group of meshes, each naming its ``part``
    (scene/meshes.py ``expand_mesh_files``; docs/scene-format-notes.md)."""

    type: Literal["mesh"] = "mesh"
    file: str | None = Field(
        None,
        description="OBJ, PLY, glTF 2.0 (.gltf, .glb) file, resolved like a texture path, or "
        "an uploaded asset 'asset:sha256:<hex>'",
    )
    part: str | None = Field(
        None,
        description="Tessera extension: one part of a file mesh: 'mesh/M/primitive/P' of a "
        "glTF, 'material/NAME' of an OBJ's usemtl faces (written by the expansion of such files)",
        max_length=512,
    )
    vertices: list[Vec3] | None = Field(None, description="object-space vertex positions")
    faces: list[MeshFace] | None = Field(None, description="vertex indices per face (zero-based)")
    normals: list[Vec3] | None = Field(None, description="per-vertex normals (inline meshes)")
    uvs: list[tuple[float, float]] | None = Field(
        None, description="per-vertex (u, v) (inline meshes)"
    )
    smooth: bool = Field(False, description="interpolate vertex normals where the mesh has them")
    closed: bool = Field(False, description="the mesh encloses a volume (refraction bends)")

    @field_validator("file")
    @classmethod
    def _relative(cls, v: str | None) -> str | None:
        return None if v is None else check_relative_path(v)

    @model_validator(mode="after")
    def _one_source(self) -> Mesh:
        inline = self.vertices is not None or self.faces is not None
        if (self.file is None) == (not inline):
            raise ValueError("a mesh has exactly one of file or vertices + faces")
        if self.part is not None and self.file is None:
            raise ValueError("part selects a piece of a file mesh; it needs file")
        if self.file is not None:
            if self.normals is not None or self.uvs is not None:
                raise ValueError("normals and uvs come from the file for a file mesh")
            return self
        if not self.vertices or not self.faces:
            raise ValueError("an inline mesh needs non-empty vertices and faces")
        n = len(self.vertices)
        for i, f in enumerate(self.faces):
            bad = [k for k in f if k >= n]
            if bad:
                raise ValueError(
                    f"faces[{i}]: vertex index {bad[0]} is out of range (the mesh has {n} vertices)"
                )
        for key in ("normals", "uvs"):
            got = getattr(self, key)
            if got is not None and len(got) != n:
                raise ValueError(f"{key} must have one entry per vertex ({n}), got {len(got)}")
        return self

    @model_serializer(mode="wrap")
    def _serialize(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _drop_extension_defaults(handler(self), {"part": None})


def _row(o) -> tuple[list[float], int]:
    return [0.0] * 6, (OBJ_CAPPED if o.closed else 0) | (OBJ_SMOOTH if o.smooth else 0)


SHAPE = Shape(
    name="mesh",
    model_class=Mesh,
    kernel="shapes/mesh.cl",
    kernel_deps=("shapes/bvh.cl",),  # its own BVH walk
    to_row=_row,
    from_row=None,  # the shared mesh model: FlatScene.meshes[flat.mesh[i]]
    capped_flag=True,  # OBJ_CAPPED: closed
    closed=lambda p: bool(p["closed"]),
)
