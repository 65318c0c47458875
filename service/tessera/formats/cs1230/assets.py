"""The files a CS1230 scenefile names (``textureFile``, ``meshFile``), found as the course
finds them: relative to the scene file's *grandparent* folder (the course's parser
resolves them against ``parent_path().parent_path()``), with the fallbacks its own
scenefiles need (see :func:`texture_resolver`).

A resolver takes (the path as written, the JSON path of its field) and returns what the
Tessera scene gets (a ``textures`` entry; a mesh's ``file`` or inline data), or None
after adding a :class:`~tessera.errors.FieldError` to the list it was made with.
"""

from __future__ import annotations

import base64
import posixpath
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...errors import FieldError, SceneError

Resolver = Callable[[str, str], dict | None]

FILE_PREFIX = "file:"
#: The fallback folder of a texture, under the texture root (the scene's grandparent).
FALLBACK_FOLDER = "textures"


def texture_root(scene_file: str | Path) -> Path:
    """The folder the course resolves a scene file's ``textureFile`` paths against: its grandparent."""
    return Path(scene_file).resolve().parent.parent


def _strip_file_prefix(file: str) -> str:
    """``file:x`` (and ``file://x``) is ``x``: the course writes some paths as file URLs."""
    p = file.replace("\\", "/")
    if p.lower().startswith(FILE_PREFIX):
        p = p[len(FILE_PREFIX) :]
        if p.startswith("//"):
            p = p[2:]
    return p


def _escapes(p: str) -> bool:
    return p.startswith("/") or (len(p) > 1 and p[1] == ":") or ".." in p.split("/")


def mesh_resolver(base_dir: str | Path | None, errors: list[FieldError]) -> Resolver:
    """How a ``meshFile`` becomes Tessera mesh keys. Like ``textureFile`` it is relative to
    the scene file's grandparent folder; with the scene file's folder known the mesh is read
    (``scene/meshio.py``) and embedded inline (vertices, faces, and normals and uvs where the
    file has them), so the converted scene renders from anywhere, as embedded textures do;
    without it the path is passed on as written (a server resolves it in its asset folder)."""
    root = Path(base_dir).resolve().parent if base_dir is not None else None

    def resolve(file: str, path: str) -> dict | None:
        p = file.replace("\\", "/")
        if root is None:
            if _escapes(p):
                errors.append(
                    FieldError(path, "an absolute path or one with '..' cannot be passed on")
                )
                return None
            return {"file": posixpath.normpath(p)}
        from ...scene.meshio import load_mesh_file

        src = (root / p).resolve()
        if not src.is_file():
            errors.append(
                FieldError(
                    path,
                    f"mesh file not found: {p} (meshFile is relative to the scene file's grandparent folder)",
                )
            )
            return None
        try:
            md = load_mesh_file(src, path)
        except SceneError as e:
            errors.extend(e.errors)
            return None
        out: dict[str, Any] = {"vertices": md.vertices.tolist(), "faces": md.faces.tolist()}
        if md.normals is not None:
            out["normals"] = md.normals.tolist()
        if md.uvs is not None:
            out["uvs"] = md.uvs.tolist()
        return out

    return resolve


def texture_resolver(
    base_dir: str | Path | None,
    embed: bool,
    relative_to: str | Path | None,
    errors: list[FieldError],
) -> Resolver:
    """How a ``textureFile`` becomes a Tessera ``textures`` entry (see ``convert_cs1230``).

    A ``file:`` prefix is dropped. When the path does not name a file (or, passed on without
    the scene's folder, is a ``file:`` path that is absolute or has '..'), the fallback is the
    file of the same name in the stage's ``textures/`` folder: ``<texture root>/textures/``,
    else ``textures/`` of a folder just below the texture root (sorted; without the scene's
    folder: ``textures/<name>`` as written). Only the last component of the path is used
    and symbolic links are not followed, so the fallback never leaves the texture root. The course's
    ``file:src/../../../image_source/marsTexture.png`` names a folder its repository does
    not have; the file is ``<stage>/optional/textures/marsTexture.png``."""
    root = Path(base_dir).resolve().parent if base_dir is not None else None
    rel_base = Path(relative_to).resolve() if relative_to is not None else root

    def fallback_name(p: str) -> str | None:
        name = posixpath.basename(p)
        return name if name and name not in (".", "..") and "\x00" not in name else None

    def fallback(name: str | None) -> Path | None:
        """``<root>/textures/<name>``, else ``<root>/<folder>/textures/<name>`` for the
        folders just below the root in sorted order (the extra-credit scenes' root is the
        stage folder, whose textures are in ``optional/textures/``); never outside root."""
        if name is None or root is None:
            return None
        folders = [root / FALLBACK_FOLDER] + sorted(
            d / FALLBACK_FOLDER for d in root.iterdir() if d.is_dir() and not d.is_symlink()
        )
        for folder in folders:
            cand = folder / name
            if cand.is_file() and not cand.is_symlink():
                return cand.resolve()
        return None

    def as_written(file: str, path: str) -> dict | None:
        p = _strip_file_prefix(file)
        if _escapes(p):
            name = fallback_name(p)
            if name is not None and p != file.replace("\\", "/"):  # file: paths fall back
                return {"path": f"{FALLBACK_FOLDER}/{name}"}
            errors.append(
                FieldError(
                    path,
                    "an absolute path or one with '..' cannot be passed on; embed the texture instead (--embed-textures)",
                )
            )
            return None
        return {"path": posixpath.normpath(p)}

    def resolve(file: str, path: str) -> dict | None:
        if root is None:
            return as_written(file, path)
        p = _strip_file_prefix(file)
        src = (root / p).resolve()
        if not src.is_file():
            alt = fallback(fallback_name(p))
            if alt is None:
                errors.append(
                    FieldError(
                        path,
                        f"texture file not found: {src} (textureFile is relative to the scene file's "
                        f"grandparent folder {root}; nor is a file of that name in {root}/textures/ "
                        f"or {root}/*/textures/)",
                    )
                )
                return None
            src = alt
        if embed:
            return {"data": base64.b64encode(src.read_bytes()).decode("ascii")}
        assert rel_base is not None
        try:
            rel = src.relative_to(rel_base)
        except ValueError:
            errors.append(
                FieldError(
                    path,
                    f"texture {src} is outside {rel_base}, the folder the Tessera scene's paths are relative to; embed the texture instead (--embed-textures)",
                )
            )
            return None
        return {"path": rel.as_posix()}

    return resolve
