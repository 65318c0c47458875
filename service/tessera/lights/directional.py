"""The directional light: ``direction`` (the way the light travels, non-zero) and
``color``, no falloff; kernel side: the ``LIGHT_DIRECTIONAL`` branch of ``light_sample``
(kernels/shading/lights.cl)."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from ..scene.model_base import Color, Vec3, _Named, _nonzero
from .spec import LightKind


class DirectionalLight(_Named):
    type: Literal["directional"] = "directional"
    direction: Vec3 = Field(description="the way the light travels; non-zero")
    color: Color

    _nz = field_validator("direction")(lambda cls, v: _nonzero(v, "direction"))


def _towards_light(light) -> np.ndarray:
    d = -np.asarray(light.direction, dtype=np.float64)
    return d / np.linalg.norm(d)


def _pack(light, rec: np.void, eye: np.ndarray, S: float) -> None:
    rec["color"][:3] = light.color
    rec["pos"][:3] = _towards_light(light)  # the unit vector to the light


def _illuminate(light, p):
    return np.broadcast_to(_towards_light(light), p.shape), np.ones(len(p))


def _shadow(light, origin, ldir):
    return np.ascontiguousarray(ldir), False  # to infinity


def _pov(light, pov) -> str:
    d = -_towards_light(light)
    loc = pov.centre - d * pov.radius * 100.0  # far outside the scene, as POV-Ray needs
    color = np.asarray(light.color, dtype=np.float64)
    return f"light_source {{ {pov.vec(loc)} color {pov.rgb(color)} parallel point_at {pov.vec(loc + d)} }}\n"


KIND = LightKind(
    name="directional",
    model_class=DirectionalLight,
    pack=_pack,
    illuminate=_illuminate,
    shadow_ray=_shadow,
    pov=_pov,
)
