"""The bulk fast path: a scene of many primitives validated as columns, without one
pydantic model per object.

Validating 100k spheres through the pydantic model costs ~4.5 us and ~1 KB each (the
model objects, their tuples, the reference walk); a million of them is seconds and
gigabytes. Here each distinct object list is analysed once (a list shared by several
groups, as the CS1230 importer's templates are, is instanced, not copied): its plain
primitives are gathered per kind and checked with the same rules as ``scene/model.py`` as
array operations, and its groups' matrices composed. Then the lists are visited parents
first, each carrying its instances as arrays (world matrices, and where in the document
each instance's primitives start), with the model path's own 4x4 products, so the columns
are bit-identical to the model path's. The result is a :class:`FlatScene` attached to a
``Scene`` whose ``objects`` list is empty. The objects may be JSON dicts or the typed
structs of ``scene/fastjson.py``.

The fast path only ever *accepts*: anything it does not recognise exactly (an unknown
key, a value of another JSON type, a rule broken, a NaN literal) makes it give up, and the
caller validates the whole document through the pydantic model, which words the error
with its JSON path. So both paths accept the same documents, and errors read the same.
Rare objects (meshes, primitives with their own transform) are validated one by one with
the model and flattened like the model path does.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from itertools import chain
from operator import attrgetter
from typing import Any

import msgspec
import numpy as np
from pydantic import TypeAdapter, ValidationError

from ..shapes import BY_NAME, SHAPES
from . import model as M
from .flat import KIND, FlatScene, _row, mesh_key

BULK_MIN = 512  # primitives: below this the model path costs under ~3 ms
MAX_DEPTH = 256  # group nesting the walk follows (deeper: the model path decides)

_NUM = {int, float}
_COMMON = {"type", "material", "transform"}
# kind -> {field: (json kind, default)}: the shapes that declare a bulk form (tessera/shapes/)
_FIELDS: dict[str, dict[str, tuple[str, Any]]] = {
    s.name: s.bulk_fields for s in SHAPES if s.bulk_fields
}
_ALLOWED = {k: frozenset(_COMMON | set(f)) for k, f in _FIELDS.items()}
_PLAIN = frozenset(_FIELDS)
_object_adapter: TypeAdapter | None = None


class _GiveUp(Exception):
    """The document is not one the fast path accepts exactly: use the model path."""


def _adapter() -> TypeAdapter:
    global _object_adapter
    if _object_adapter is None:
        _object_adapter = TypeAdapter(M.Object)
    return _object_adapter


def _strict_model(cls, data: Any):
    """Validate like parse_scene does (strict JSON mode) one small piece of the document."""
    try:
        return cls.model_validate_json(json.dumps(data, allow_nan=False), strict=True)
    except (ValidationError, ValueError, TypeError):
        raise _GiveUp from None


def _strict_material(data: Any):
    """A material of any model, validated like parse_scene does."""
    try:
        return M.MATERIAL_ADAPTER.validate_json(json.dumps(data, allow_nan=False), strict=True)
    except (ValidationError, ValueError, TypeError):
        raise _GiveUp from None


_transform_cache: dict[str, np.ndarray | None] = {}


def _transform(ops: Any) -> np.ndarray | None:
    """The matrix of a transform list, or None for no transform (the same list text is
    validated once: nested scenes repeat a few transforms many times)."""
    if ops is None:
        raise _GiveUp  # null is not a list: the model words it
    if not isinstance(ops, list):
        raise _GiveUp
    if not ops:
        return None
    try:
        key = json.dumps(ops, allow_nan=False)
    except (ValueError, TypeError):
        raise _GiveUp from None
    if key in _transform_cache:
        return _transform_cache[key]
    m = M.compose([_strict_model(M.TransformOp, op) for op in ops])
    try:
        M.check_invertible(m)
    except ValueError:
        raise _GiveUp from None
    if len(_transform_cache) > 4096:
        _transform_cache.clear()
    _transform_cache[key] = m
    return m


@dataclass
class _List:
    """One distinct JSON list of objects (a group's children may be shared by several
    groups when a scene was built in memory, e.g. by the CS1230 importer's templates)."""

    objs: list
    prefix: str  # JSON path of its first occurrence
    plain: dict[str, np.ndarray]  # kind -> item indices of plain primitives of that kind
    groups: list[tuple[int, np.ndarray | None, int]]  # (item index, matrix or None, child list)
    singles: list[tuple[int, Any]]  # (item index, validated model)
    before: np.ndarray  # (len(objs) + 1,) primitives (expanded) before each item
    count: int = 0  # primitives in the expanded list


class _Tree:
    """The object tree as its distinct lists, analysed once each."""

    def __init__(self) -> None:
        self.lists: list[_List] = []
        self.by_id: dict[int, int] = {}

    def analyse(self, objs: Any, prefix: str, depth: int) -> int:
        key = id(objs)
        if key in self.by_id:
            return self.by_id[key]
        if not isinstance(objs, list) or depth > MAX_DEPTH:
            raise _GiveUp
        typed = bool(objs) and type(objs[0]) is not dict  # decoded by scene/fastjson.py
        plain_kinds = _PLAIN
        if typed:  # scene/fastjson.py's structs (each has KIND and transform)
            if not all(isinstance(o, msgspec.Struct) for o in objs):
                raise _GiveUp
            kinds = [o.KIND for o in objs]
            special = [
                i
                for i, (o, t) in enumerate(zip(objs, kinds, strict=True))
                if t not in plain_kinds or o.transform
            ]
        else:
            try:
                kinds = [o.get("type") for o in objs]
            except AttributeError:  # an item that is not a JSON object
                raise _GiveUp from None
            special = [
                i
                for i, (o, t) in enumerate(zip(objs, kinds, strict=True))
                if t not in plain_kinds or ("transform" in o and o["transform"] != [])
            ]
        lid = len(self.lists)
        self.by_id[key] = lid
        entry = _List(objs, prefix, {}, [], [], np.zeros(len(objs) + 1, dtype=np.int64))
        self.lists.append(entry)
        sizes = np.ones(len(objs), dtype=np.int64)
        is_plain = np.ones(len(objs), dtype=bool)
        for i in special:
            o, t = objs[i], kinds[i]
            is_plain[i] = False
            if t == "group":
                if typed:
                    ops, children = o.transform, o.children
                else:
                    if not {"type", "transform", "children"}.issuperset(o):
                        raise _GiveUp
                    ops, children = o.get("transform", []), o.get("children", [])
                m = _transform(ops)
                child = self.analyse(children, f"{prefix}[{i}].children", depth + 1)
                entry.groups.append((i, m, child))
                sizes[i] = self.lists[child].count
            else:
                entry.singles.append((i, _strict_model_object(o)))
        if len(special) < len(objs):
            plain_idx = np.flatnonzero(is_plain)
            if not special and kinds.count(kinds[0]) == len(kinds):
                entry.plain[kinds[0]] = plain_idx
            else:
                codes = np.fromiter(
                    (KIND.get(t, -1) for t in kinds), dtype=np.int16, count=len(kinds)
                )
                for k in _FIELDS:
                    idx = plain_idx[codes[plain_idx] == KIND[k]]
                    if len(idx):
                        entry.plain[k] = idx
        entry.before[1:] = np.cumsum(sizes)
        entry.count = int(entry.before[-1])
        return lid


def _instances_matmul(worlds: np.ndarray, m: np.ndarray) -> np.ndarray:
    """worlds[i] @ m for every instance (one 4x4 product each, as the model path does)."""
    return np.matmul(worlds, m[None])


def _parents_first(tree: _Tree) -> list[int]:
    """List ids in an order where every list comes after all lists that contain it."""
    children: list[list[int]] = [[c for _, _, c in lst.groups] for lst in tree.lists]
    indeg = np.zeros(len(tree.lists), dtype=np.int64)
    for cs in children:
        for c in cs:
            indeg[c] += 1
    ready = [0]
    out = []
    while ready:
        lid = ready.pop()
        out.append(lid)
        for c in children[lid]:
            indeg[c] -= 1
            if indeg[c] == 0:
                ready.append(c)
    if len(out) != len(tree.lists):
        raise _GiveUp  # a list that contains itself (only possible in memory)
    return out


def _check_pending(pending: list[np.ndarray], rows: list[int]) -> None:
    """Check the compositions of groups that hold only groups (then forget them)."""
    if pending and len(M.singular_rows(np.concatenate(pending))):
        raise _GiveUp
    pending.clear()
    rows[0] = 0


def _strict_model_object(o: Any):
    try:
        # a dict, or a typed struct of scene/fastjson.py
        text = json.dumps(o, allow_nan=False) if type(o) is dict else msgspec.json.encode(o)
        return _adapter().validate_json(text, strict=True)
    except (ValidationError, ValueError, TypeError):
        raise _GiveUp from None


def _types(values: Iterable) -> set:
    return set(map(type, values))


def _column(objs: list, name: str, kind: str, default: Any) -> np.ndarray:
    if type(objs[0]) is not dict:  # typed: msgspec checked the JSON types and lengths
        values = list(map(attrgetter(name), objs))
        try:
            a = np.array(values, dtype=bool if kind == "bool" else np.float64)
        except OverflowError:
            raise _GiveUp from None
        if kind != "bool" and not np.all(np.isfinite(a)):
            raise _GiveUp  # 1e999 decodes to inf
        return a
    values = [o.get(name, default) for o in objs]
    if kind == "vec3":
        if _types(values) - {list, tuple}:
            raise _GiveUp
        if _types(chain.from_iterable(values)) - _NUM:
            raise _GiveUp  # a string, a bool, null, a NaN literal: the model words it
        try:
            a = np.array(values, dtype=np.float64)
        except (ValueError, OverflowError):  # ragged (not of length 3), or an int past float
            raise _GiveUp from None
        if a.shape != (len(objs), 3):
            raise _GiveUp
    elif kind == "num":
        if _types(values) - _NUM:
            raise _GiveUp
        try:
            a = np.array(values, dtype=np.float64)
        except OverflowError:  # an integer past the float range: the model words it
            raise _GiveUp from None
    else:
        if _types(values) - {bool}:
            raise _GiveUp
        return np.array(values, dtype=bool)
    if not np.all(np.isfinite(a)):
        raise _GiveUp
    return a


def _check_kind(kind: str, objs: list) -> tuple[np.ndarray, np.ndarray]:
    """(params (n, 6), flags (n,)) of one kind's objects, every model rule checked."""
    allowed = _ALLOWED[kind]
    if type(objs[0]) is dict and not all(map(allowed.issuperset, objs)):
        raise _GiveUp
    spec = _FIELDS[kind]
    cols = {name: _column(objs, name, k, d) for name, (k, d) in spec.items()}
    rows = BY_NAME[kind].bulk_rows(cols, len(objs))  # its value rules, as arrays
    if rows is None:
        raise _GiveUp
    return rows


class _Materials:
    """Material references -> table indices (named, default, inline deduplicated by value)."""

    def __init__(self, scene: M.Scene) -> None:
        self.scene = scene
        self.keys: dict[tuple, int] = {}
        self.refs: list[Any] = []  # per entry: a name, None, or the inline Material
        self.materials: list[M.MaterialBase] = []
        self.by_text: dict[str, int] = {}  # inline JSON text -> entry (validated once)

    def _entry(self, key: tuple, ref: Any, mat: M.MaterialBase) -> int:
        k = self.keys.get(key)
        if k is None:
            k = self.keys[key] = len(self.materials)
            self.refs.append(ref)
            self.materials.append(mat)
        return k

    def index(self, ref: Any) -> int:
        if ref is None:
            return self._entry(("default",), None, M.default_material())
        if type(ref) is str:
            mat = self.scene.materials.get(ref)
            if mat is None:
                raise _GiveUp  # unknown material: the model words it
            return self._entry(("name", ref), ref, mat)
        if type(ref) is dict:
            text = json.dumps(ref, sort_keys=True, allow_nan=False)
            k = self.by_text.get(text)
            if k is None:
                k = self.by_text[text] = self.index(_strict_material(ref))
            return k
        if isinstance(ref, M.MaterialBase):  # inline: one entry per distinct value
            if ref.texture is not None and ref.texture.image not in self.scene.textures:
                raise _GiveUp
            return self._entry(("inline", ref.model_dump_json()), ref, ref)
        raise _GiveUp

    def column(self, refs: list) -> np.ndarray:
        # Most scenes use a few names: map the distinct references, not each object.
        if all(type(r) is str for r in refs):
            uniq = {r: self.index(r) for r in set(refs)}
            return np.array(list(map(uniq.__getitem__, refs)), dtype=np.int32)
        return np.fromiter((self.index(r) for r in refs), dtype=np.int32, count=len(refs))


def try_bulk(data: dict) -> M.Scene | None:
    """The scene through the fast path, or None when the model path must decide (a small
    scene, or anything the fast path does not accept exactly)."""
    objects = data.get("objects")
    if not isinstance(objects, list) or (
        len(objects) < BULK_MIN
        and not any(isinstance(o, dict) and o.get("type") == "group" for o in objects)
    ):
        return None
    try:
        rest = json.dumps({k: v for k, v in data.items() if k != "objects"}, allow_nan=False)
    except (ValueError, TypeError):
        return None
    return attach_flat(rest, objects)


def attach_flat(rest: str | bytes, objects: list) -> M.Scene | None:
    """The scene of ``rest`` (the document without its objects, as JSON text) with
    ``objects`` flattened as columns, or None when the model path must decide."""
    try:
        scene = M.Scene.model_validate_json(rest, strict=True)
    except (ValidationError, ValueError, TypeError):
        return None
    try:
        flat = _flatten(scene, objects)
    except (_GiveUp, RecursionError, OverflowError):
        return None
    scene._flat = flat
    return scene


def _flatten(scene: M.Scene, objects: list) -> FlatScene:
    tree = _Tree()
    tree.analyse(objects, "objects", 0)
    top = tree.lists[0]
    n = top.count
    if n < BULK_MIN:
        raise _GiveUp  # a small scene: the model path is as fast and keeps its models
    mats = _Materials(scene)
    kind = np.zeros(n, dtype=np.int8)
    params = np.zeros((n, 6))
    flags = np.zeros(n, dtype=np.uint8)
    mid = np.zeros(n, dtype=np.int64)
    material = np.zeros(n, dtype=np.int32)
    mesh = np.full(n, -1, dtype=np.int32)
    list_id = np.zeros(n, dtype=np.int32)
    index = np.zeros(n, dtype=np.int32)
    meshes: list[M.Mesh] = []
    mesh_index: dict[tuple, int] = {}

    # Top-down over the distinct lists, every list after all the lists that contain it (a
    # topological order: a shared list waits for all its parents). Each list carries its
    # instances: world matrices and the document position (sequence number) where each
    # instance's primitives start.
    order = _parents_first(tree)
    inst_world: dict[int, list[np.ndarray]] = {0: [np.eye(4)[None]]}
    inst_start: dict[int, list[np.ndarray]] = {0: [np.zeros(1, dtype=np.int64)]}
    matrices: list[np.ndarray] = []  # blocks of world matrices; primitives index into them
    n_mats = 0
    pending: list[np.ndarray] = []  # worlds of lists without primitives, not yet checked
    pending_rows = [0]
    for lid in order:
        lst = tree.lists[lid]
        worlds = np.concatenate(inst_world.pop(lid))
        starts = np.concatenate(inst_start.pop(lid))
        k = len(worlds)
        base = n_mats  # the instances' world matrices, as a block (lists that hold only
        if lst.plain:  # groups keep none: their compositions are checked below)
            matrices.append(worlds)
            n_mats += k
        else:
            pending.append(worlds)
            pending_rows[0] += len(worlds)
            if pending_rows[0] > 1 << 20:
                _check_pending(pending, pending_rows)
        for kname, idx in lst.plain.items():
            objs = [lst.objs[i] for i in idx] if len(idx) != len(lst.objs) else lst.objs
            p, f = _check_kind(kname, objs)
            refs = (
                list(map(attrgetter("material"), objs))
                if type(objs[0]) is not dict
                else [o.get("material") for o in objs]
            )
            mcol = mats.column(refs)
            seq = (starts[:, None] + lst.before[idx][None, :]).ravel()
            kind[seq] = KIND[kname]
            params[seq] = np.tile(p, (k, 1))
            flags[seq] = np.tile(f, k)
            material[seq] = np.tile(mcol, k)
            mid[seq] = np.repeat(np.arange(base, base + k), len(idx))
            list_id[seq] = lid
            index[seq] = np.tile(idx.astype(np.int32), k)
        for i, model in lst.singles:
            kk, p, f = _row(model)
            seq = starts + lst.before[i]
            kind[seq], params[seq], flags[seq] = kk, p, f
            list_id[seq], index[seq] = lid, i
            material[seq] = mats.index(model.material)
            own = worlds
            if model.transform:
                own = _instances_matmul(worlds, M.compose(model.transform))
                if len(M.singular_rows(own)):
                    raise _GiveUp
            mid[seq] = n_mats + np.arange(k)
            matrices.append(own)
            n_mats += k
            if isinstance(model, M.Mesh):
                key = mesh_key(model)
                if key not in mesh_index:
                    mesh_index[key] = len(meshes)
                    meshes.append(model)
                mesh[seq] = mesh_index[key]
        for i, m, child in lst.groups:
            w = worlds if m is None else _instances_matmul(worlds, m)
            inst_world.setdefault(child, []).append(w)
            inst_start.setdefault(child, []).append(starts + lst.before[i])
    _check_pending(pending, pending_rows)
    matrices_all = np.concatenate(matrices) if matrices else np.zeros((0, 4, 4))
    del matrices
    if len(M.singular_rows(matrices_all)):
        raise _GiveUp  # a composition of groups is singular: the model words it
    gid = mid.astype(np.int32)  # every stored block is used by the primitives it was stored for

    # Table order = first use in document order, as the model path numbers them.
    first = np.full(len(mats.materials), n, dtype=np.int64)
    np.minimum.at(first, material, np.arange(n))
    rank = np.empty(len(first), dtype=np.int32)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first), dtype=np.int32)
    material = rank[material]
    order = np.argsort(rank, kind="stable")
    materials = [mats.materials[j] for j in order]
    refs = [mats.refs[j] for j in order]

    flat = FlatScene(
        kind=kind,
        params=params,
        flags=flags,
        matrix_id=gid,
        matrices=matrices_all,
        material=material,
        materials=materials,
        mesh=mesh,
        meshes=meshes,
        bulk=True,
        path_prefixes=[lst.prefix for lst in tree.lists],
        path_list=list_id,
        path_index=index,
        material_refs=refs,
    )
    return flat
