"""Loading texture images for a scene (OpenImageIO), from embedded base64 data, from a
path relative to the scene file's folder (command line) or from the server's texture
folder (HTTP; never outside it). Images become float32 (h, w, 3) arrays in [0, 1]:
8-bit texels are divided by 255, no transfer curve is undone (the course convention)."""

from __future__ import annotations

import base64
import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import FieldError, SceneError
from .model import Scene


def decode_image_bytes(data: bytes, where: str) -> np.ndarray:

    with tempfile.NamedTemporaryFile(suffix=_sniff(data)) as f:
        f.write(data)
        f.flush()
        return read_texture_file(f.name, where)


def _sniff(data: bytes) -> str:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return ".png"
    if data[:3] == b"\xff\xd8\xff":
        return ".jpg"
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return ".tif"
    if data[:4] == b"\x76\x2f\x31\x01":
        return ".exr"
    if data[:6] in (b"GIF87a", b"GIF89a"):
        return ".gif"
    return ".bin"


def read_texture_file(path: str | os.PathLike, where: str) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise SceneError([FieldError(where, f"cannot read texture image: {oiio.geterror() or path}")])
    try:
        px = inp.read_image(oiio.FLOAT)  # every channel, as float (8-bit: v / 255)
    finally:
        inp.close()
    if px is None:
        raise SceneError([FieldError(where, "cannot decode texture image")])
    px = np.asarray(px, dtype=np.float32)
    if px.ndim == 2:
        px = px[:, :, None]
    if px.shape[2] == 1:
        px = np.repeat(px, 3, axis=2)
    elif px.shape[2] == 2:
        px = np.repeat(px[:, :, :1], 3, axis=2)
    return np.ascontiguousarray(px[:, :, :3])


def resolve_inside(base: str | os.PathLike, rel: str, where: str) -> Path:
    """``base / rel``, refusing anything that resolves outside ``base``."""
    root = Path(base).resolve()
    p = (root / rel).resolve()
    if root != p and root not in p.parents:
        raise SceneError([FieldError(where, "texture path resolves outside the texture folder")])
    if not p.is_file():
        raise SceneError([FieldError(where, f"texture file not found: {rel}")])
    return p


def load_textures(scene: Scene, *, scene_dir: str | None = None,
                  texture_dir: str | None = None) -> dict[str, np.ndarray]:
    """Every texture of the scene as float32 (h, w, 3). Paths resolve against
    ``texture_dir`` when given (server), else ``scene_dir`` (command line)."""
    out: dict[str, np.ndarray] = {}
    for name, tex in scene.textures.items():
        where = f"textures.{name}"
        if tex.data is not None:
            try:
                raw = base64.b64decode(tex.data, validate=True)
            except ValueError:
                raise SceneError([FieldError(where + ".data", "not valid base64")]) from None
            out[name] = decode_image_bytes(raw, where + ".data")
        else:
            base = texture_dir or scene_dir
            if base is None:
                raise SceneError([FieldError(where + ".path", "texture paths need a texture folder (none configured)")])
            out[name] = read_texture_file(resolve_inside(base, tex.path, where + ".path"), where + ".path")
    return out
