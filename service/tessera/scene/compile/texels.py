"""Textures: one texel buffer (RGBA float32) and an info record per texture, sorted by
name (materials refer to them by that index)."""

from __future__ import annotations

import numpy as np

from ... import abi as L
from .. import model as M


def texel_table(
    scene: M.Scene, textures: dict[str, np.ndarray] | None, used: bool
) -> tuple[np.ndarray, np.ndarray]:
    tex_names = sorted(scene.textures)
    info = np.zeros(max(1, len(tex_names)), dtype=L.TEXTURE_INFO)
    chunks = []
    offset = 0
    if used:
        if textures is None:
            raise ValueError("compile_scene: the scene uses textures; pass the loaded images")
        for i, name in enumerate(tex_names):
            if name not in textures:  # not used by any material: an empty record
                continue
            t = np.asarray(textures[name], dtype=np.float32)
            h, w = t.shape[:2]
            rgba = np.zeros((h * w, 4), dtype=np.float32)
            rgba[:, :3] = t.reshape(h * w, -1)[:, :3]
            chunks.append(rgba)
            info[i] = (offset, w, h, 0)
            offset += h * w
    texels = np.concatenate(chunks) if chunks else np.zeros((1, 4), dtype=np.float32)
    return texels, info
