"""The point light: ``position``, ``color``, ``attenuation`` [c1, c2, c3]; kernel side:
the positional branch of ``light_sample`` (kernels/shading/lights.cl)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..scene.model_base import Attenuation, Color, Vec3, _Named
from ._num import attenuation, pack_positional, shadow_to, towards
from .spec import LightKind


class PointLight(_Named):
    type: Literal["point"] = "point"
    position: Vec3
    color: Color
    attenuation: Attenuation = (1.0, 0.0, 0.0)


def _illuminate(light, p):
    ldir, dist = towards(light.position, p)
    return ldir, attenuation(light.attenuation, dist)


def _pov(light, pov) -> str:
    pos = np.asarray(light.position, dtype=np.float64)
    return f"light_source {{ {pov.vec(pos)} {pov.fade(light)} }}\n"


KIND = LightKind(
    name="point",
    model_class=PointLight,
    pack=pack_positional,
    illuminate=_illuminate,
    shadow_ray=shadow_to,
    pov=_pov,
)
