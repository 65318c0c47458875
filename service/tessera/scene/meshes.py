"""Loading the triangle meshes of a scene: ``file`` meshes resolved like texture paths
(the scene file's folder on the command line, the server's asset folder over HTTP; never
outside it), inline ``vertices``/``faces`` validated as arrays. One entry per distinct
mesh source of the flat scene (``FlatScene.meshes``): a file used by many objects is read
once and instanced.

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
from .flat import FlatScene

CACHE_ENTRIES = 16  # distinct mesh files kept decoded per process
_cache: OrderedDict[tuple, object] = OrderedDict()
_cache_lock = threading.Lock()


def _where(flat: FlatScene, k: int) -> str:
    """The JSON path of the first object using mesh ``k``."""
    idx = np.flatnonzero(flat.mesh == k)
    return flat.path(int(idx[0])) if len(idx) else "objects"


def resolve_mesh_file(rel: str, base: str | os.PathLike | None, where: str) -> Path:
    """``base / rel``, refusing what is absent or resolves outside ``base``."""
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


def load_mesh(mesh: M.Mesh, where: str, base: str | os.PathLike | None):
    """The MeshData of one mesh object (``scene/meshio.py``)."""
    from . import meshio

    if mesh.file is None:
        return meshio.mesh_from_arrays(
            mesh.vertices, mesh.faces, mesh.normals, mesh.uvs, where=where
        )
    path = resolve_mesh_file(mesh.file, base, f"{where}.file")
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit
    data = meshio.load_mesh_file(path, f"{where}.file")
    with _cache_lock:
        _cache[key] = data
        while len(_cache) > CACHE_ENTRIES:
            _cache.popitem(last=False)
    return data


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
    """The resolved files of the scene's file meshes (their bytes belong in a cache key)."""
    return [
        resolve_mesh_file(m.file, base, f"{_where(flat, k)}.file")
        for k, m in enumerate(flat.meshes)
        if m.file is not None
    ]
