"""A scene prepared once: the validated model, its identity and its decoded assets.

Everything that renders a scene goes through one :class:`PreparedScene`, built once where
the scene enters (the API when it accepts a request, ``tessera render`` when it reads a
file) and consumed by the compiler (``engine.compile_with_assets``):

* ``canonical``: the model dumped with every default, keys sorted, no whitespace, so two
  documents that mean the same scene are the same text (what a job stores);
* ``digest``: sha256 of the canonical JSON and of the bytes of every texture and mesh
  file it reads (the result cache's key and a job's ``scene_hash``);
* ``textures`` and ``meshes``: the used textures decoded within the budget and the meshes
  loaded, so the render does not read or decode them again.

A job's scene travels as canonical JSON (SQLite, worker processes); :meth:`model`
rebuilds the model from it the first time it is asked for.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .compile.budget import DEFAULT_MAX_SCENE_BYTES, check_budget, estimate_bytes
from .flat import flatten
from .model import Scene


def canonical_json(scene: Scene) -> str:
    """The scene as canonical JSON: every default spelt out, keys sorted, compact."""
    return json.dumps(
        scene.model_dump(mode="json"), sort_keys=True, separators=(",", ":"), allow_nan=False
    )


def scene_digest(canonical: str, files: list[Path] | None = None) -> str:
    """sha256 of the canonical JSON and of the bytes of the (texture, mesh) files it reads."""
    from ..assets import known_digest

    h = hashlib.sha256(canonical.encode())
    for path in files or []:
        h.update(b"\0texture\0" + str(path).encode() + b"\0")
        known = known_digest(path)  # an uploaded asset: its name is its verified sha256
        if known is not None:
            h.update(bytes.fromhex(known))
            continue
        try:
            fh = hashlib.sha256()
            with open(path, "rb") as f:  # in pieces: a large file is never held whole
                for block in iter(lambda: f.read(1 << 20), b""):
                    fh.update(block)
            h.update(fh.digest())
        except OSError:
            h.update(b"missing")
    return h.hexdigest()


@dataclass(eq=False)
class PreparedScene:
    """A scene checked and ready to compile (see the module docstring). ``scene`` is None
    where only the canonical form travelled; ``textures``/``meshes`` are None where the
    assets were not loaded (the compiler then loads them)."""

    canonical: str
    digest: str
    width: int
    height: int
    encoding: str
    scene: Scene | None = None
    textures: dict[str, np.ndarray] | None = None
    meshes: list | None = None

    def model(self) -> Scene:
        """The validated model (rebuilt from the canonical JSON once, if it travelled
        without it)."""
        if self.scene is None:
            from .parse import parse_scene

            self.scene = parse_scene(self.canonical)
        return self.scene

    @property
    def assets_loaded(self) -> bool:
        return self.textures is not None and self.meshes is not None

    def bare(self) -> PreparedScene:
        """The identity alone (canonical JSON, digest, size): what travels and is stored."""
        return replace(self, scene=None, textures=None, meshes=None)

    def asset_bytes(self) -> int:
        """Bytes the decoded assets hold (what keeping this object in memory costs beyond
        its model)."""
        n = sum(int(t.nbytes) for t in (self.textures or {}).values())
        for m in self.meshes or ():
            n += sum(int(a.nbytes) for a in vars(m).values() if isinstance(a, np.ndarray))
        return n


def load_assets(
    scene: Scene,
    *,
    scene_dir: str | os.PathLike | None = None,
    asset_dir: str | os.PathLike | None = None,
    texture_budget: Any = None,
    max_scene_bytes: int | None = DEFAULT_MAX_SCENE_BYTES,
) -> tuple[dict[str, np.ndarray], list]:
    """(textures, meshes) of ``scene``: the used textures decoded within ``texture_budget``
    (files from ``scene_dir``, else the server's ``asset_dir``), the meshes loaded. The
    compiled-size budget is checked before anything is decoded (objects and inline mesh
    triangles), then with the mesh files' triangles; :class:`SceneTooLarge` names the
    estimate."""
    flat = flatten(scene)
    inline_tris = sum(len(m.faces) for m in flat.meshes if m.file is None)
    check_budget(estimate_bytes(len(flat), inline_tris), max_scene_bytes)  # before the work
    textures: dict[str, np.ndarray] = {}
    if scene.textures:
        from .textures import load_textures

        textures = load_textures(
            scene,
            scene_dir=None if scene_dir is None else str(scene_dir),
            texture_dir=None if asset_dir is None else str(asset_dir),
            budget=texture_budget,
        )
    meshes: list = []
    if flat.meshes:
        from .meshes import load_meshes

        meshes = load_meshes(flat, scene_dir=scene_dir, asset_dir=asset_dir)
        tris = sum(len(m.faces) for m in meshes)
        attrs = sum(len(m.faces) for m in meshes if m.normals is not None or m.uvs is not None)
        check_budget(estimate_bytes(len(flat), tris, attrs), max_scene_bytes)
    return textures, meshes


def asset_files(scene: Scene, asset_dir: str | os.PathLike | None) -> list[Path]:
    """The files a scene reads from the server's asset folder (its ``path`` textures and
    ``file`` meshes), each checked to lie inside it: their bytes are part of the digest."""
    from .meshes import mesh_files
    from .textures import resolve_inside

    files: list[Path] = []
    for name, tex in scene.textures.items():
        if tex.path is not None and asset_dir is not None:
            files.append(resolve_inside(asset_dir, tex.path, f"textures.{name}.path"))
    flat = flatten(scene)
    if any(m.file is not None for m in flat.meshes):
        files += mesh_files(flat, asset_dir)
    return files


def prepare_scene(
    scene: Scene,
    *,
    asset_dir: str | os.PathLike | None = None,
    texture_budget: Any = None,
    max_scene_bytes: int | None = DEFAULT_MAX_SCENE_BYTES,
) -> PreparedScene:
    """``scene`` as the server accepts it: its textures decoded and meshes loaded from
    ``asset_dir`` (:func:`load_assets`), its canonical JSON and its digest (with the bytes
    of the asset files it reads)."""
    textures, meshes = load_assets(
        scene, asset_dir=asset_dir, texture_budget=texture_budget, max_scene_bytes=max_scene_bytes
    )
    canonical = canonical_json(scene)
    return PreparedScene(
        canonical=canonical,
        digest=scene_digest(canonical, asset_files(scene, asset_dir)),
        width=scene.image.width,
        height=scene.image.height,
        encoding=scene.image.encoding,
        scene=scene,
        textures=textures,
        meshes=meshes,
    )
