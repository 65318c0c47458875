"""Uploaded assets on the client side: a mesh file's sha256, the scene's local mesh files
found and rewritten to ``asset:sha256:<hex>`` names, so a scene travels without them once
the server has them (``PUT``/``HEAD /v1/assets/{sha256}``, docs/api-contract.md)."""

from __future__ import annotations

import copy
import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

PREFIX = "asset:sha256:"
UPLOADABLE = (".glb", ".obj", ".ply")  # what the server stores (an OBJ's .mtl does not travel)


def file_digest(path: str | os.PathLike) -> str:
    """The sha256 of a file, read in pieces."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def local_mesh_files(scene: dict[str, Any], base: Path) -> list[Path]:
    """The mesh files the scene names that exist under ``base`` and that the server can
    store (.glb, .obj, .ply), each once."""
    out: dict[Path, None] = {}
    for o in _meshes(scene.get("objects") or []):
        f = o.get("file")
        if isinstance(f, str) and not f.startswith(PREFIX) and f.lower().endswith(UPLOADABLE):
            p = base / f
            if p.is_file():
                out[p] = None
    return list(out)


def with_assets(scene: dict[str, Any], base: Path, upload: Callable[[Path], str]) -> dict[str, Any]:
    """``scene`` with each local mesh file replaced by the asset name ``upload(path)``
    returns (the caller uploads what the server lacks)."""
    files = local_mesh_files(scene, base)
    if not files:
        return scene
    names = {p: upload(p) for p in files}
    out = copy.deepcopy(scene)
    for o in _meshes(out.get("objects") or []):
        f = o.get("file")
        if isinstance(f, str) and (base / f) in names:
            o["file"] = names[base / f]
    return out


def _meshes(objects: list) -> list[dict]:
    found, stack = [], list(objects)
    while stack:
        o = stack.pop()
        if not isinstance(o, dict):
            continue
        if o.get("type") == "group":
            stack.extend(o.get("children") or [])
        elif o.get("type") == "mesh":
            found.append(o)
    return found
