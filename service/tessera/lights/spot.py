"""The spot light: a point light whose cone of half-angle ``angle`` around ``direction``
fades over its outer ``penumbra`` degrees (smoothstep); kernel side: the ``LIGHT_SPOT``
branch of ``light_sample`` (kernels/shading/lights.cl)."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from ..scene.model_base import Attenuation, Color, Vec3, _Named, _nonzero
from ._num import attenuation, pack_positional, shadow_to, towards
from .spec import LightKind


class SpotLight(_Named):
    type: Literal["spot"] = "spot"
    position: Vec3
    direction: Vec3 = Field(description="axis of the cone of light; non-zero")
    color: Color
    attenuation: Attenuation = (1.0, 0.0, 0.0)
    angle: float = Field(gt=0, le=90, description="outer half-angle in degrees")
    penumbra: float = Field(0.0, ge=0, description="degrees, 0 <= penumbra <= angle")

    _nz = field_validator("direction")(lambda cls, v: _nonzero(v, "direction"))

    @model_validator(mode="after")
    def _check_penumbra(self) -> SpotLight:
        if self.penumbra > self.angle:
            raise ValueError("penumbra must be <= angle")
        return self


def spot_factor(axis, to_point: np.ndarray, angle: float, penumbra: float) -> np.ndarray:
    """Spot cone factor for unit vectors ``to_point`` from the light (angles in degrees)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    cr = np.cross(to_point, a)
    x = np.degrees(np.arctan2(np.sqrt(np.einsum("ij,ij->i", cr, cr)), to_point @ a))
    inner = angle - penumbra
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (x - inner) / (penumbra if penumbra > 0 else 1.0)
    soft = 1 - (3 * u * u - 2 * u * u * u)
    return np.where(x <= inner, 1.0, np.where(x > angle, 0.0, soft))


def _pack(light, rec: np.void, eye: np.ndarray, S: float) -> None:
    pack_positional(light, rec, eye, S)
    axis = np.asarray(light.direction, dtype=np.float64)
    rec["spot"] = (*(axis / np.linalg.norm(axis)), math.radians(light.angle))
    rec["spot2"][:2] = (math.radians(light.angle - light.penumbra), math.radians(light.penumbra))


def _illuminate(light, p):
    ldir, dist = towards(light.position, p)
    scale = attenuation(light.attenuation, dist)
    return ldir, scale * spot_factor(light.direction, -ldir, light.angle, light.penumbra)


def _pov(light, pov) -> str:
    pos = np.asarray(light.position, dtype=np.float64)
    axis = np.asarray(light.direction, dtype=np.float64)
    fade = pov.fade(light)
    if light.penumbra > 0:
        pov.note("spot penumbra blends in cos(angle) in POV, in angle in the spec")
    return (
        f"light_source {{ {pov.vec(pos)} {fade}\n  spotlight point_at {pov.vec(pos + axis)} "
        f"radius {pov.num(light.angle - light.penumbra)} falloff {pov.num(light.angle)} tightness 0 }}\n"
    )


KIND = LightKind(
    name="spot",
    model_class=SpotLight,
    pack=_pack,
    illuminate=_illuminate,
    shadow_ray=shadow_to,
    pov=_pov,
)
