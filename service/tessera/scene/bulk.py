"""The bulk fast path: a scene of many primitives validated as columns, without one
pydantic model per object.

Validating 100k spheres through the pydantic model costs ~4.5 us and ~1 KB each (the
model objects, their tuples, the reference walk); a million of them is seconds and
gigabytes. Here the JSON object tree is walked once: groups are composed as they are met
(one matrix per group), plain primitives are gathered per kind and checked with the same
rules as ``scene/model.py`` as array operations, and the result is a :class:`FlatScene`
attached to a ``Scene`` whose ``objects`` list is empty.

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
from itertools import chain
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from . import model as M
from .flat import FLAG_CAPPED, KIND, FlatScene, _row, mesh_key

BULK_MIN = 512  # primitives: below this the model path costs under ~3 ms
MAX_DEPTH = 256  # group nesting the walk follows (deeper: the model path decides)

_NUM = {int, float}
_COMMON = {"type", "material", "transform"}
# kind -> {field: (json kind, default)}
_FIELDS: dict[str, dict[str, tuple[str, Any]]] = {
    "sphere": {"center": ("vec3", (0.0, 0.0, 0.0)), "radius": ("num", 1.0)},
    "box": {"min": ("vec3", (-1.0, -1.0, -1.0)), "max": ("vec3", (1.0, 1.0, 1.0))},
    "cylinder": {"radius": ("num", 1.0), "y0": ("num", -1.0), "y1": ("num", 1.0), "capped": ("bool", True)},
    "cone": {"radius": ("num", 1.0), "y0": ("num", -1.0), "y1": ("num", 1.0), "capped": ("bool", True)},
    "plane": {"point": ("vec3", (0.0, 0.0, 0.0)), "normal": ("vec3", (0.0, 1.0, 0.0))},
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


def _transform(ops: Any) -> np.ndarray | None:
    """The matrix of a transform list, or None for no transform."""
    if ops is None:
        raise _GiveUp  # null is not a list: the model words it
    if not isinstance(ops, list):
        raise _GiveUp
    if not ops:
        return None
    m = M.compose([_strict_model(M.TransformOp, op) for op in ops])
    try:
        M.check_invertible(m)
    except ValueError:
        raise _GiveUp from None
    return m


class _Walk:
    """Gathers primitives per kind in document (depth-first) order."""

    def __init__(self) -> None:
        self.seq = 0
        self.group_mats: list[np.ndarray] = [np.eye(4)]
        self.prefixes: list[str] = []
        # Per kind: the dicts, their sequence numbers, group matrix ids, list ids, indices.
        self.buckets: dict[str, tuple[list, list, list, list, list]] = {
            k: ([], [], [], [], []) for k in _FIELDS
        }
        # Objects validated one by one: (seq, model, world matrix, list id, index).
        self.singles: list[tuple[int, Any, np.ndarray, int, int]] = []
        # Whole lists of plain primitives: (dicts, their types, first seq, group, list id).
        self.runs: list[tuple[list, list, int, int, int]] = []

    def walk(self, objs: Any, gid: int, prefix: str, depth: int) -> None:
        if not isinstance(objs, list) or depth > MAX_DEPTH:
            raise _GiveUp
        lid = len(self.prefixes)
        self.prefixes.append(prefix)
        try:
            kinds = [o.get("type") for o in objs]
        except AttributeError:  # an item that is not a JSON object
            raise _GiveUp from None
        plain = _PLAIN
        special = [i for i, (o, t) in enumerate(zip(objs, kinds, strict=True))
                   if t not in plain or ("transform" in o and o["transform"] != [])]  # fmt: skip
        if not special:
            # The common case: a list of plain primitives, one contiguous run of sequence
            # numbers, split per kind later as arrays.
            self.runs.append((objs, kinds, self.seq, gid, lid))
            self.seq += len(objs)
            return
        buckets = self.buckets
        special_set = set(special)
        for i, o in enumerate(objs):
            t = kinds[i]
            if i not in special_set:
                b = buckets[t]
                b[0].append(o)
                b[1].append(self.seq)
                b[2].append(gid)
                b[3].append(lid)
                b[4].append(i)
                self.seq += 1
            elif t == "group":
                if not {"type", "transform", "children"}.issuperset(o):
                    raise _GiveUp
                m = _transform(o.get("transform", []))
                sub = gid
                if m is not None:
                    world = self.group_mats[gid] @ m
                    try:
                        M.check_invertible(world)
                    except ValueError:
                        raise _GiveUp from None
                    sub = len(self.group_mats)
                    self.group_mats.append(world)
                self.walk(o.get("children", []), sub, f"{prefix}[{i}].children", depth + 1)
            else:
                model = _strict_model_object(o)
                world = self.group_mats[gid]
                if model.transform:
                    world = world @ M.compose(model.transform)
                    try:
                        M.check_invertible(world)
                    except ValueError:
                        raise _GiveUp from None
                self.singles.append((self.seq, model, world, lid, i))
                self.seq += 1

    def per_kind(self):
        """(kind, dicts, seqs, gids, list ids, indices) per kind, runs and buckets together."""
        for k in _FIELDS:
            objs, seqs, gids, lids, idx = (list(x) for x in self.buckets[k])
            parts = [(objs, np.asarray(seqs, dtype=np.int64), np.asarray(gids, dtype=np.int32),
                      np.asarray(lids, dtype=np.int32), np.asarray(idx, dtype=np.int32))]  # fmt: skip
            for run_objs, kinds, start, gid, lid in self.runs:
                if k not in kinds:
                    continue
                if kinds.count(k) == len(kinds):
                    sel = np.arange(len(kinds), dtype=np.int32)
                    chosen = run_objs
                else:
                    sel = np.flatnonzero(np.fromiter((t == k for t in kinds), dtype=bool,
                                                     count=len(kinds))).astype(np.int32)  # fmt: skip
                    chosen = [run_objs[i] for i in sel]
                n = len(sel)
                parts.append((chosen, start + sel.astype(np.int64), np.full(n, gid, np.int32),
                              np.full(n, lid, np.int32), sel))  # fmt: skip
            parts = [p for p in parts if len(p[0])]
            if not parts:
                continue
            if len(parts) == 1:
                yield (k, *parts[0])
            else:
                yield (k, [o for p in parts for o in p[0]], *(np.concatenate([p[j] for p in parts])
                                                                for j in range(1, 5)))


def _strict_model_object(o: dict):
    try:
        return _adapter().validate_json(json.dumps(o, allow_nan=False), strict=True)
    except (ValidationError, ValueError, TypeError):
        raise _GiveUp from None


def _types(values: Iterable) -> set:
    return set(map(type, values))


def _column(objs: list, name: str, kind: str, default: Any) -> np.ndarray:
    values = [o.get(name, default) for o in objs]
    if kind == "vec3":
        if _types(values) - {list, tuple} or any(len(v) != 3 for v in values):
            raise _GiveUp
        if _types(chain.from_iterable(values)) - _NUM:
            raise _GiveUp  # a string, a bool, null, a NaN literal: the model words it
        a = np.array(values, dtype=np.float64).reshape(len(objs), 3)
    elif kind == "num":
        if _types(values) - _NUM:
            raise _GiveUp
        a = np.array(values, dtype=np.float64)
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
    if not all(allowed.issuperset(o) for o in objs):
        raise _GiveUp
    spec = _FIELDS[kind]
    cols = {name: _column(objs, name, k, d) for name, (k, d) in spec.items()}
    n = len(objs)
    params = np.zeros((n, 6))
    flags = np.zeros(n, dtype=np.uint8)
    if kind == "sphere":
        if not np.all(cols["radius"] > 0):
            raise _GiveUp
        params[:, :3], params[:, 3] = cols["center"], cols["radius"]
    elif kind == "box":
        if not np.all(cols["min"] < cols["max"]):
            raise _GiveUp
        params[:, :3], params[:, 3:6] = cols["min"], cols["max"]
    elif kind in ("cylinder", "cone"):
        if not (np.all(cols["radius"] > 0) and np.all(cols["y0"] < cols["y1"])):
            raise _GiveUp
        params[:, 0], params[:, 1], params[:, 2] = cols["radius"], cols["y0"], cols["y1"]
        flags[cols["capped"]] = FLAG_CAPPED
    else:  # plane
        if not np.all(np.any(cols["normal"] != 0.0, axis=1)):
            raise _GiveUp
        params[:, :3], params[:, 3:6] = cols["point"], cols["normal"]
    return params, flags


class _Materials:
    """Material references -> table indices (named, default, inline deduplicated by value)."""

    def __init__(self, scene: M.Scene) -> None:
        self.scene = scene
        self.keys: dict[tuple, int] = {}
        self.refs: list[Any] = []  # per entry: a name, None, or the inline Material
        self.materials: list[M.Material] = []
        self.by_text: dict[str, int] = {}  # inline JSON text -> entry (validated once)

    def _entry(self, key: tuple, ref: Any, mat: M.Material) -> int:
        k = self.keys.get(key)
        if k is None:
            k = self.keys[key] = len(self.materials)
            self.refs.append(ref)
            self.materials.append(mat)
        return k

    def index(self, ref: Any) -> int:
        if ref is None:
            return self._entry(("default",), None, M.Material())
        if type(ref) is str:
            mat = self.scene.materials.get(ref)
            if mat is None:
                raise _GiveUp  # unknown material: the model words it
            return self._entry(("name", ref), ref, mat)
        if type(ref) is dict:
            text = json.dumps(ref, sort_keys=True, allow_nan=False)
            k = self.by_text.get(text)
            if k is None:
                k = self.by_text[text] = self.index(_strict_model(M.Material, ref))
            return k
        if isinstance(ref, M.Material):  # inline: one entry per distinct value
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
    if not isinstance(objects, list) or (len(objects) < BULK_MIN and not any(
            isinstance(o, dict) and o.get("type") == "group" for o in objects)):
        return None
    try:
        rest = {k: v for k, v in data.items() if k != "objects"}
        scene = M.Scene.model_validate_json(json.dumps(rest, allow_nan=False), strict=True)
    except (ValidationError, ValueError, TypeError):
        return None
    try:
        flat = _flatten(scene, objects)
    except (_GiveUp, RecursionError):
        return None
    scene._flat = flat
    return scene


def _flatten(scene: M.Scene, objects: list) -> FlatScene:
    w = _Walk()
    w.walk(objects, 0, "objects", 0)
    if w.seq < BULK_MIN:
        raise _GiveUp  # a small scene: the model path is as fast and keeps its models
    mats = _Materials(scene)
    n = w.seq
    kind = np.zeros(n, dtype=np.int8)
    params = np.zeros((n, 6))
    flags = np.zeros(n, dtype=np.uint8)
    gid = np.zeros(n, dtype=np.int32)
    material = np.zeros(n, dtype=np.int32)
    mesh = np.full(n, -1, dtype=np.int32)
    list_id = np.zeros(n, dtype=np.int32)
    index = np.zeros(n, dtype=np.int32)
    own: dict[int, np.ndarray] = {}
    for k, objs, s, gids, lids, idx in w.per_kind():
        p, f = _check_kind(k, objs)
        kind[s], params[s], flags[s] = KIND[k], p, f
        gid[s], list_id[s], index[s] = gids, lids, idx
        material[s] = mats.column([o.get("material") for o in objs])
    meshes: list[M.Mesh] = []
    mesh_index: dict[tuple, int] = {}
    for seq, model, world, lid, i in w.singles:
        k, p, f = _row(model)
        kind[seq], params[seq], flags[seq] = k, p, f
        list_id[seq], index[seq] = lid, i
        own[seq] = world
        material[seq] = mats.index(model.material)
        if isinstance(model, M.Mesh):
            mk = mesh_key(model)
            if mk not in mesh_index:
                mesh_index[mk] = len(meshes)
                meshes.append(model)
            mesh[seq] = mesh_index[mk]

    # Table order = first use in document order, as the model path numbers them.
    first = np.full(len(mats.materials), n, dtype=np.int64)
    np.minimum.at(first, material, np.arange(n))
    rank = np.empty(len(first), dtype=np.int32)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first), dtype=np.int32)
    material = rank[material]
    order = np.argsort(rank, kind="stable")
    materials = [mats.materials[j] for j in order]
    refs = [mats.refs[j] for j in order]

    matrices = list(w.group_mats)
    for seq, m in own.items():
        gid[seq] = len(matrices)
        matrices.append(m)
    prefixes = w.prefixes

    def path(i: int) -> str:
        return f"{prefixes[int(list_id[i])]}[{int(index[i])}]"

    flat = FlatScene(kind=kind, params=params, flags=flags, matrix_id=gid,
                     matrices=np.asarray(matrices).reshape(len(matrices), 4, 4), material=material,
                     materials=materials, mesh=mesh, meshes=meshes, _path_fn=path, bulk=True,
                     material_refs=refs)  # fmt: skip
    return flat
