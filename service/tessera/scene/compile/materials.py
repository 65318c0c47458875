"""Materials: one table entry per distinct material reference, its model's parameter block
with the global coefficients and the ambient light folded in (tessera/materials/); and the
ray-weight cutoff they imply."""

from __future__ import annotations

import numpy as np

from ... import abi as L
from ...materials import BY_NAME, CODES
from .. import model as M

#: The kernel's codes of the texel filters (texture.cl: texture_lookup).
TEXTURE_FILTERS = {"nearest": 0, "bilinear": 1, "bilinear-corner": 2}
SRGB_MAX_SLOPE = 12.92  # steepest part of the sRGB curve (linear segment near black)


def material_table(scene: M.Scene, used: list[M.MaterialBase]) -> np.ndarray:
    """The MATERIAL records of ``used`` (the flat scene's materials, in table order): the
    model's code and parameter block (its ``pack``, tessera/materials/<model>.py), then
    what every model has: O_r, O_t and ior, the texture."""
    co = scene.coefficients
    tex_names = sorted(scene.textures)
    materials = np.zeros(max(1, len(used)), dtype=L.MATERIAL)
    for i, m in enumerate(used):
        rec = materials[i]
        rec["type"] = CODES[m.type]
        BY_NAME[m.type].pack(m, rec, scene)
        rec["reflective"][:3] = m.reflective
        rec["transparent"][:3] = m.transparent
        rec["transparent"][3] = m.ior
        rec["texture"] = -1
        if m.texture is not None:
            rec["texture"] = tex_names.index(m.texture.image)
            rec["tex"] = (m.texture.repeat[0], m.texture.repeat[1], m.texture.blend, co.kd)
            rec["tex_filter"] = TEXTURE_FILTERS[m.texture.filter]
    return materials


def weight_cutoff(
    scene: M.Scene,
    used: list[M.MaterialBase],
    materials: np.ndarray,
    max_depth: int,
    setting: float | str,
) -> float:
    """Ray-weight cutoff: a subtree under weight w adds at most w * B to the pixel, with B
    the largest radiance any ray can return; below half an 8-bit step it cannot matter."""
    if setting != "auto":
        return float(setting) if isinstance(setting, int | float) else 0.0
    img = scene.image
    step = 0.5 / 255.0 / (SRGB_MAX_SLOPE if img.encoding == "srgb" else 1.0)
    if img.clamp_bounces:
        bound = 1.0
    else:
        light_sum = sum(max(lt.color) for lt in scene.lights)
        local = max(
            [
                BY_NAME[m.type].local_bound(m, materials[i], scene, light_sum)
                for i, m in enumerate(used)
            ]
            + [max(img.background)]
            + [0.0]
        )
        rmax = max([max(np.add(m.reflective, m.transparent)) for m in used] + [0.0])
        if img.transmission == "course" and any(max(m.transparent) > 0 for m in used):
            rmax = max(rmax, 1.0)  # the ray leaving a closed object is weighted by 1
        bound = local * sum(rmax**k for k in range(max_depth + 1))
    return step / bound if bound > 0 else 0.0
