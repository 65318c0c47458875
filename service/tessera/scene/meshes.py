"""Loading the triangle meshes of a scene: ``file`` meshes resolved like texture paths
(the scene file's folder on the command line, the server's asset folder over HTTP; never
outside it), inline ``vertices``/``faces`` validated as arrays. One entry per distinct
mesh source of the flat scene (``FlatScene.meshes``): a file used by many objects is read
once and instanced.

A file that carries its own structure is expanded first (:func:`expand_mesh_files`, where
the scene is prepared: ``tessera render``, the API): a glTF 2.0 file into a group of its
primitives with their node matrices and materials (formats/gltf.py), an OBJ whose
``usemtl`` faces name several MTL materials into one part per material (formats/mtl.py).
Each part is a mesh object with ``file`` and ``part``, so it is shared and instanced like
any file mesh.

Files are cached per process by (resolved path, size, modification time), so a service
rendering the same asset again does not read it again.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import FieldError, SceneError
from . import model as M
from .flat import FlatScene, flatten

CACHE_ENTRIES = 16  # distinct mesh files kept decoded per process
_cache: OrderedDict[tuple, object] = OrderedDict()
_cache_lock = threading.Lock()


def _where(flat: FlatScene, k: int) -> str:
    """The JSON path of the first object using mesh ``k``."""
    idx = np.flatnonzero(flat.mesh == k)
    return flat.path(int(idx[0])) if len(idx) else "objects"


def resolve_mesh_file(rel: str, base: str | os.PathLike | None, where: str) -> Path:
    """``base / rel``, refusing what is absent or resolves outside ``base``; an uploaded
    asset (``asset:sha256:<hex>``) from the server's asset store (tessera/assets.py)."""
    from .. import assets

    if assets.is_asset(rel):
        return assets.resolve(rel, where)
    if base is None:
        raise SceneError(
            [
                FieldError(
                    where,
                    "mesh files need a folder to be read from: the scene "
                    "file's folder, or the server's asset folder",
                )
            ]
        )
    root = Path(base).resolve()
    try:
        path = (root / rel).resolve()
    except (OSError, ValueError):
        raise SceneError([FieldError(where, "mesh file path cannot be resolved")]) from None
    if root != path and root not in path.parents:
        raise SceneError([FieldError(where, "mesh file resolves outside the allowed folder")])
    try:
        found = path.is_file()
    except OSError:
        found = False
    if not found:
        raise SceneError([FieldError(where, f"mesh file {rel!r} not found")])
    return path


def _file_key(path: Path) -> tuple:
    st = path.stat()
    return (str(path), st.st_size, st.st_mtime_ns)


def _cached(key: tuple, make):
    """``make()`` once per ``key`` while it stays among the last CACHE_ENTRIES used."""
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit
    data = make()
    with _cache_lock:
        _cache[key] = data
        while len(_cache) > CACHE_ENTRIES:
            _cache.popitem(last=False)
    return data


def gltf_file(path: Path, where: str):
    """The parsed glTF at ``path`` (cached; an uploaded asset's uris may not name files)."""
    from .. import assets
    from ..formats import gltf

    root = assets.store_root()
    external = root is None or root.resolve() not in path.resolve().parents
    return _cached(
        ("gltf", *_file_key(path)), lambda: gltf.read_gltf(path, where, external=external)
    )


def _obj_materials(path: Path, where: str, base: Path):
    """The OBJ's mtllib/usemtl lines and materials (formats/mtl.py), None without."""
    from ..formats import mtl

    def stamps(info) -> list:
        out = []
        for lib in [] if info is None else info.libraries:
            try:
                st = (path.parent / lib).stat()
                out.append((lib, st.st_size, st.st_mtime_ns))
            except OSError:
                out.append((lib, None, None))
        return out

    def scan() -> tuple:
        info = mtl.scan_obj(path, where, base)
        return info, stamps(info)

    key = ("mtl", *_file_key(path), str(base))
    info, seen = _cached(key, scan)
    if stamps(info) != seen:  # an .mtl file changed since: read again
        with _cache_lock:
            _cache.pop(key, None)
        info, seen = _cached(key, scan)
    return info


def _whole_file(path: Path, where: str):
    from . import meshio

    return _cached(("file", *_file_key(path)), lambda: meshio.load_mesh_file(path, where))


def _obj_part(path: Path, part: str, where: str, base: Path):
    from ..formats import mtl

    def make():
        data = _whole_file(path, where)
        info = _obj_materials(path, where, base)
        if info is None or data.face_lines is None:
            raise SceneError([FieldError(where, f"{path.name} has no usemtl parts")])
        tri = mtl.part_faces(info.groups(data.face_lines), part, where)
        return _sub_mesh(data, tri, f"{data.name} {part}")

    return _cached(("part", *_file_key(path), part), make)


def _sub_mesh(data, tri: np.ndarray, name: str):
    """The triangles ``tri`` of ``data`` with only the vertices they use."""
    from .meshio import MeshData

    faces = data.faces[tri]
    used, inv = np.unique(faces, return_inverse=True)

    def pick(a):
        return None if a is None else a[used]

    return MeshData(
        data.vertices[used], inv.reshape(-1, 3), pick(data.normals), pick(data.uvs), name
    )


def load_mesh(mesh: M.Mesh, where: str, base: str | os.PathLike | None):
    """The MeshData of one mesh object (``scene/meshio.py``; a ``part`` of a glTF from
    formats/gltf.py, of an OBJ by its usemtl faces)."""
    from . import meshio

    if mesh.file is None:
        return meshio.mesh_from_arrays(
            mesh.vertices, mesh.faces, mesh.normals, mesh.uvs, where=where
        )
    path = resolve_mesh_file(mesh.file, base, f"{where}.file")
    w = f"{where}.file"
    if _is_gltf(path.name):
        from ..formats import gltf

        if mesh.part is None:
            raise SceneError(
                [
                    FieldError(
                        w,
                        f"{path.name} is a glTF scene: it renders once expanded into its parts "
                        "(tessera.scene.meshes.expand_mesh_files, done by tessera render and "
                        "the API)",
                    )
                ]
            )
        return gltf.part_mesh(gltf_file(path, w), mesh.part, f"{where}.part")
    if mesh.part is not None:
        if base is None:
            raise SceneError([FieldError(w, "an OBJ part needs the scene's folder")])
        return _obj_part(path, mesh.part, f"{where}.part", Path(base).resolve())
    return _whole_file(path, w)


def _is_gltf(file: str) -> bool:
    return file.lower().endswith((".gltf", ".glb"))


def load_meshes(
    flat: FlatScene,
    *,
    scene_dir: str | os.PathLike | None = None,
    asset_dir: str | os.PathLike | None = None,
) -> list:
    """MeshData for every ``flat.meshes`` entry (files from ``scene_dir``, else from
    ``asset_dir``)."""
    base = scene_dir if scene_dir is not None else asset_dir
    return [load_mesh(m, _where(flat, k), base) for k, m in enumerate(flat.meshes)]


def meshes_for(
    flat: FlatScene, meshes: list | None = None, *, scene_dir: str | os.PathLike | None = None
) -> list:
    """The MeshData of ``flat.meshes``: ``meshes`` when given (checked to match), else
    loaded (files relative to ``scene_dir``). What the exporter and the reference take."""
    if not flat.meshes:
        return []
    if meshes is None:
        return load_meshes(flat, scene_dir=scene_dir)
    if len(meshes) != len(flat.meshes):
        raise ValueError(f"the scene has {len(flat.meshes)} distinct meshes, {len(meshes)} given")
    return list(meshes)


def mesh_files(flat: FlatScene, base: str | os.PathLike | None) -> list[Path]:
    """The resolved files of the scene's file meshes, each once (the parts of one glTF
    share it; their bytes belong in a cache key)."""
    files: dict[Path, None] = {}
    for k, m in enumerate(flat.meshes):
        if m.file is not None:
            files.setdefault(resolve_mesh_file(m.file, base, f"{_where(flat, k)}.file"))
    return list(files)


# --------------------------------------------------------------------------- expansion


def _needs_expansion(m: M.Mesh, base: str | os.PathLike | None, where: str) -> bool:
    """Whether a mesh model's file is a glTF or an OBJ with MTL materials (a file that is
    not there is left for the loader to report; a bad .mtl is refused here)."""
    if m.file is None or m.part is not None:
        return False
    if _is_gltf(m.file):
        return True
    try:
        path = resolve_mesh_file(m.file, base, where)
    except SceneError:
        return False
    if m.file.startswith("asset:"):
        return _is_gltf(path.name)
    if m.file.lower().endswith(".obj") and base is not None:
        return _obj_materials(path, where, Path(base).resolve()) is not None
    return False


def expand_mesh_files(
    scene: M.Scene,
    base: str | os.PathLike | None,
    *,
    notes: list[str] | None = None,
    max_objects: int | None = None,
) -> M.Scene:
    """``scene`` with every glTF mesh object, and every OBJ mesh object with MTL materials
    and no ``material`` of its own, replaced by the group of parts its file describes
    (the module docstring); the scene itself when there is none. ``notes`` receives what
    the mapping could not carry over (docs/scene-format-notes.md). The result is
    validated again, so its limits are checked like any scene's; ``max_objects`` bounds
    the parts one glTF may add before they are made (LimitError)."""
    flat = flatten(scene)
    if not any(
        _needs_expansion(m, base, f"{_where(flat, k)}.file") for k, m in enumerate(flat.meshes)
    ):
        return scene
    from .parse import parse_scene

    data = scene.model_dump(mode="json")
    materials: dict = dict(data.get("materials") or {})
    textures: dict = dict(data.get("textures") or {})
    said: list[str] = [] if notes is None else notes
    changed: list[str] = []

    def add(table: dict, key: str, value: dict, what: str, where: str) -> None:
        old = table.setdefault(key, value)
        if old != value:
            raise SceneError([FieldError(where, f"{what} {key!r} already names another one")])

    def expand(o: dict, where: str) -> list[dict]:
        if o.get("type") == "group":
            kids: list[dict] = []
            for i, c in enumerate(o.get("children") or []):
                kids.extend(expand(c, f"{where}.children[{i}]"))
            return [{**o, "children": kids}]
        if o.get("type") != "mesh" or o.get("file") is None or o.get("part") is not None:
            return [o]
        w = f"{where}.file"
        path = resolve_mesh_file(o["file"], base, w)
        if _is_gltf(path.name):
            from ..formats import gltf

            ex = gltf.expand(gltf_file(path, w), o, o["file"], max_parts=max_objects)
        elif o.get("material") is None and o["file"].lower().endswith(".obj"):
            ex = _expand_obj(path, o, w, Path(base).resolve())
            if ex is None:
                return [o]
        else:
            return [o]
        changed.append(o["file"])
        for k, v in ex.materials.items():
            add(materials, k, v, "material", w)
        for k, v in ex.textures.items():
            add(textures, k, v, "texture", w)
        said.extend(n for n in ex.notes if n not in said)
        return ex.objects

    objects: list[dict] = []
    for i, o in enumerate(data.get("objects") or []):
        objects.extend(expand(o, f"objects[{i}]"))
    if not changed:
        return scene
    data["objects"] = objects
    data["materials"] = materials
    data["textures"] = textures
    return parse_scene(data)


def _expand_obj(path: Path, o: dict, where: str, base: Path):
    """An OBJ with MTL materials: one part per usemtl material that has faces (the whole
    file with its one material when there is only one); None without materials."""
    from ..formats.gltf import Expansion

    info = _obj_materials(path, where, base)
    if info is None:
        return None
    data = _whole_file(path, where)
    groups = info.groups(data.face_lines) if data.face_lines is not None else {None: None}
    file = o["file"]
    materials: dict[str, dict] = {}
    textures: dict[str, dict] = {}
    parts: list[tuple[str | None, str | None]] = []
    for name in groups:
        m = info.materials.get(name) if name is not None else None
        key = None
        if m is not None:
            tex = None
            if m.map_kd is not None:
                p = base / m.map_kd
                if not p.is_file():
                    raise SceneError(
                        [FieldError(where, f"{m.map_line}: map_Kd {m.map_kd!r} not found")]
                    )
                tex = f"{file}#{m.map_kd}"
                textures[tex] = {"path": m.map_kd}
            key = f"{file}#{name}"
            materials[key] = m.to_tessera(tex)
        parts.append((name, key))
    one = len(parts) == 1
    kids = []
    for name, key in parts:
        kid = {k: v for k, v in o.items() if k != "transform"}
        if not one:
            kid["part"] = f"material/{name or ''}"
        if key is not None:
            kid["material"] = key
        kids.append(kid)
    group = {"type": "group", "transform": o.get("transform") or [], "children": kids}
    return Expansion([group], materials, textures, list(info.notes))
