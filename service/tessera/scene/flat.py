"""The one flattening of a scene: every primitive with its composed object->world matrix
and its resolved material, as columns (NumPy arrays), in document order (depth first,
a group's children in list order).

The compiler, the POV-Ray exporter and the reference renderer all read this, so a group's
transform, the material a primitive ends up with and the order of primitives (which
breaks exact ties) are decided in one place. Small scenes are flattened from the
validated pydantic model; big ones arrive already flat from the bulk fast path
(``scene/bulk.py``), which never builds one model per object.

Parameter columns, ``params[i, :6]`` by kind (object space):

========  =========================================
sphere    cx, cy, cz, r
box       min x, y, z, max x, y, z
cylinder  r, y0, y1 (cone the same)
plane     point x, y, z, normal x, y, z
mesh      (none: ``mesh[i]`` indexes ``meshes``)
========  =========================================
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from .. import shapes as _shapes
from ..abi import OBJ_CAPPED, OBJ_SMOOTH
from . import model as M

KINDS = _shapes.NAMES  # the registry's order: the kernel's shape codes
KIND = {k: i for i, k in enumerate(KINDS)}


@dataclass
class FlatScene:
    """Primitives as columns (see the module docstring for ``params``)."""

    kind: np.ndarray  # int8 (n,): index into KINDS
    params: np.ndarray  # float64 (n, 6)
    flags: np.ndarray  # uint8 (n,): the kernel's Object.flags bits a scene states (abi.SCENE_FLAGS)
    matrix_id: np.ndarray  # int32 (n,): index into matrices
    matrices: np.ndarray  # float64 (k, 4, 4): the distinct object -> world maps
    material: np.ndarray  # int32 (n,): index into materials
    materials: list[M.MaterialBase]  # resolved, one per distinct reference
    mesh: np.ndarray  # int32 (n,): index into meshes, -1 for analytic shapes
    meshes: list[M.Mesh] = field(default_factory=list)  # one per distinct mesh source
    paths: list[str] | None = None  # JSON path per primitive (None: from the three below)
    path_prefixes: list[str] | None = None  # bulk: the JSON path of each distinct object list
    path_list: np.ndarray | None = None  # bulk: per primitive, its list
    path_index: np.ndarray | None = None  # bulk: per primitive, its index in that list
    bulk: bool = False  # from the bulk fast path: the scene's ``objects`` list is empty
    material_refs: list | None = None  # bulk: per material, its name, None or the inline model

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def matrix(self) -> np.ndarray:
        """(n, 4, 4) object -> world per primitive (built on first use; big scenes share a
        few matrices, so prefer ``matrices[matrix_id]`` per distinct one)."""
        m = self.__dict__.get("_matrix")
        if m is None:
            m = self.__dict__["_matrix"] = self.matrices[self.matrix_id]
        return m

    def path(self, i: int) -> str:
        """The JSON path of primitive ``i`` (for error messages)."""
        if self.paths is not None:
            return self.paths[i]
        if self.path_prefixes is not None:
            return f"{self.path_prefixes[int(self.path_list[i])]}[{int(self.path_index[i])}]"
        return f"objects[{i}]"

    def count(self, kind: str) -> int:
        return int(np.count_nonzero(self.kind == KIND[kind]))

    def kinds(self) -> set[str]:
        return {KINDS[k] for k in np.unique(self.kind)}

    def primitive(self, i: int) -> M.Primitive:
        """Primitive ``i`` as a model in its object space (no transform, no material: those
        are ``matrix[i]`` and ``materials[material[i]]``); for the exporter and the
        reference renderer, which work per object."""
        shape = _shapes.SHAPES[int(self.kind[i])]
        if shape.from_row is None:  # mesh: the shared model
            return self.meshes[int(self.mesh[i])]
        return shape.from_row([float(x) for x in self.params[i]], bool(self.flags[i] & OBJ_CAPPED))

    def to_objects(self, *, json: bool = True) -> list[dict]:
        """The primitives as scene objects, each with its composed matrix as its transform
        (none when identity) and its material reference: the canonical form of a bulk
        scene (``Scene.model_dump``)."""
        refs = self.material_refs or [None] * len(self.materials)
        mode = "json" if json else "python"
        ref_out = [r.model_dump(mode=mode) if isinstance(r, M.MaterialBase) else r for r in refs]
        out = []
        eye = np.eye(4)
        for i in range(len(self)):
            d = self.primitive(i).model_dump(mode=mode)
            if self.kind[i] == KIND["mesh"]:  # the shared mesh, this object's own settings
                d["smooth"] = bool(self.flags[i] & OBJ_SMOOTH)
                d["closed"] = bool(self.flags[i] & OBJ_CAPPED)
            m = self.matrix[i]
            d["transform"] = [] if np.array_equal(m, eye) else [{"matrix": m.tolist()}]
            d["material"] = ref_out[int(self.material[i])]
            out.append(d)
        return out

    def items(self) -> Iterator[tuple[int, object, np.ndarray, M.MaterialBase]]:
        """(index, primitive model, object->world matrix, material) for every primitive."""
        for i in range(len(self)):
            yield i, self.primitive(i), self.matrix[i], self.materials[int(self.material[i])]


def material_key(ref: M.MaterialRef | None) -> tuple:
    """One material-table entry per named material, one for the default, one per inline
    material object."""
    if isinstance(ref, str):
        return ("name", ref)
    if ref is None:
        return ("default",)
    return ("inline", id(ref))


def resolve_material(scene: M.Scene, ref: M.MaterialRef | None) -> M.MaterialBase:
    if ref is None:
        return M.default_material()
    if isinstance(ref, str):
        return scene.materials[ref]
    return ref


def _row(o) -> tuple[int, list[float], int]:
    """(kind, params, flags) of one primitive model (its shape's ``to_row``)."""
    shape = _shapes.BY_NAME.get(getattr(o, "type", None))
    if shape is None or not isinstance(o, shape.model_class):
        raise TypeError(f"not a primitive: {type(o).__name__}")
    params, flags = shape.to_row(o)
    return KIND[shape.name], params, flags


def mesh_key(o: M.Mesh) -> tuple:
    """Meshes are shared by source: the same ``file`` is loaded once and instanced, and so
    is the same inline data (by content)."""
    if o.file is not None:
        return ("file", o.file, o.part)
    data = json.dumps([o.vertices, o.faces, o.normals, o.uvs], separators=(",", ":"))
    return ("inline", hashlib.sha256(data.encode()).hexdigest())


def flatten_models(scene: M.Scene) -> FlatScene:
    """Flatten the pydantic object tree (a group's transform applies after its children's
    own), depth first in list order."""
    kinds: list[int] = []
    params: list[list[float]] = []
    flags: list[int] = []
    mats: list[np.ndarray] = []  # distinct matrices (a primitive without its own transform
    mat_ids: dict[int, int] = {}  # shares its group's matrix object)
    mid: list[int] = []
    mat_of: list[int] = []
    mesh_of: list[int] = []
    paths: list[str] = []
    mat_index: dict[tuple, int] = {}
    materials: list[M.MaterialBase] = []
    mesh_index: dict[tuple, int] = {}
    meshes: list[M.Mesh] = []

    # An explicit stack (no recursion): (objects, parent matrix, path prefix, next index).
    stack: list[tuple[list, np.ndarray, str, int]] = [(scene.objects, np.eye(4), "objects", 0)]
    while stack:
        objs, parent, prefix, i = stack.pop()
        if i >= len(objs):
            continue
        stack.append((objs, parent, prefix, i + 1))
        o = objs[i]
        path = f"{prefix}[{i}]"
        m = parent @ M.compose(o.transform) if o.transform else parent
        if isinstance(o, M.Group):
            stack.append((o.children, m, f"{path}.children", 0))
            continue
        k, p, f = _row(o)
        kinds.append(k)
        params.append(p)
        flags.append(f)
        k_m = mat_ids.get(id(m))
        if k_m is None:
            k_m = mat_ids[id(m)] = len(mats)
            mats.append(m)
        mid.append(k_m)
        paths.append(path)
        key = material_key(o.material)
        if key not in mat_index:
            mat_index[key] = len(materials)
            materials.append(resolve_material(scene, o.material))
        mat_of.append(mat_index[key])
        if isinstance(o, M.Mesh):
            mk = mesh_key(o)
            if mk not in mesh_index:
                mesh_index[mk] = len(meshes)
                meshes.append(o)
            mesh_of.append(mesh_index[mk])
        else:
            mesh_of.append(-1)

    n = len(kinds)
    return FlatScene(
        kind=np.asarray(kinds, dtype=np.int8),
        params=np.asarray(params, dtype=np.float64).reshape(n, 6),
        flags=np.asarray(flags, dtype=np.uint8),
        matrix_id=np.asarray(mid, dtype=np.int32),
        matrices=np.asarray(mats, dtype=np.float64).reshape(len(mats), 4, 4),
        material=np.asarray(mat_of, dtype=np.int32),
        materials=materials,
        mesh=np.asarray(mesh_of, dtype=np.int32),
        meshes=meshes,
        paths=paths,
    )


def flatten(scene: M.Scene) -> FlatScene:
    """The scene's primitives as columns: from the bulk fast path when the scene came
    through it, else from the model tree (cached on the scene either way)."""
    flat = scene.__pydantic_private__.get("_flat") if scene.__pydantic_private__ else None
    if flat is None:
        flat = flatten_models(scene)
        scene._flat = flat
    return flat
