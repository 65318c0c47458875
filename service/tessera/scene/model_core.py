"""The bottom of the scene model: the strict base model, vectors and colours, textures'
references and ``MaterialBase`` (what every material model has). It imports nothing of
Tessera's, so the material models (tessera/materials/) build on it while
``scene/model_base.py`` builds the scene's objects on them: no import cycle."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

SINGULAR_TOLERANCE = 1e-12
_IDENTITY = np.eye(4)
PARALLEL_TOLERANCE = 1e-9
MAX_SAMPLES = 256


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def _drop_extension_defaults(data: Any, defaults: dict[str, Any]) -> Any:
    """A dump without Tessera's extension fields where they hold their default, so a scene
    that does not use them dumps (and hashes: scene/prepared.canonical_json) as before."""
    if isinstance(data, dict):
        for key, default in defaults.items():
            if key in data and data[key] == default:
                del data[key]
    return data


Vec3 = tuple[float, float, float]
Color = Annotated[
    tuple[
        Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]
    ],
    Field(description="linear RGB, each channel a finite number >= 0"),
]


Attenuation = Annotated[
    tuple[
        Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]
    ],
    Field(description="[c1, c2, c3]: f_att = min(1, 1/(c1 + c2 d + c3 d^2)), each >= 0"),
]


def _nonzero(v: Vec3, what: str) -> Vec3:
    if not any(c != 0.0 for c in v):
        raise ValueError(f"{what} must be a non-zero vector")
    return v


def _perfect_square(n: int) -> int:
    r = math.isqrt(n)
    if r * r != n:
        raise ValueError(f"must be a perfect square (1, 4, 9, 16, ...), got {n}")
    return n


# --------------------------------------------------------------------------- materials


class TextureRef(_Strict):
    image: str = Field(description="a key of the top-level textures")
    repeat: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]] = (1.0, 1.0)
    blend: float = Field(1.0, ge=0, le=1)
    filter: Literal["nearest", "bilinear", "bilinear-corner"] = Field(
        "nearest",
        description="texel lookup: nearest, bilinear (texel centres), bilinear-corner (Tessera "
        "extension: texel corners on the lookup grid, the CS1230 course's filter)",
    )


class MaterialBase(_Strict):
    """What every material model has (tessera/materials/<model>.py subclasses it): the
    weights of the reflected and refracted rays, the index of refraction and the texture
    (what the texture modulates is the model's: Phong's diffuse colour)."""

    reflective: Color = (0.0, 0.0, 0.0)
    transparent: Color = (0.0, 0.0, 0.0)
    ior: float = Field(1.0, gt=0, description="index of refraction of the inside; outside is 1")
    texture: TextureRef | None = None
