"""The pieces every scene object is built from (pydantic v2): the strict base model,
vectors and colours, materials and their references, transforms and ``_Object`` (what a
primitive has whatever its shape). The shapes' own models live in the registry
(``tessera/shapes/<name>.py``) and subclass ``_Object``; ``scene/model.py`` assembles the
scene from both and re-exports every name here, so ``model.X`` works as before.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Union

import numpy as np
from pydantic import (
    Discriminator,
    Field,
    SerializerFunctionWrapHandler,
    Tag,
    TypeAdapter,
    field_validator,
    model_serializer,
    model_validator,
)

# The material models (tessera/materials/, built on model_core) and the shared pieces.
from ..materials._registry import MATERIALS as _MATERIALS
from .model_core import (  # noqa: F401 - the names of the format, re-exported
    _IDENTITY,
    MAX_SAMPLES,
    PARALLEL_TOLERANCE,
    SINGULAR_TOLERANCE,
    Attenuation,
    Color,
    MaterialBase,
    TextureRef,
    Vec3,
    _drop_extension_defaults,
    _nonzero,
    _perfect_square,
    _Strict,
)


def _model_tag(v: Any) -> Any:
    """A material's model: its "type", the first model's (Phong) when it has none."""
    if isinstance(v, dict):
        return v.get("type", _MATERIALS[0].name)
    return getattr(v, "type", None)


_MATERIAL_DOC = "a material; its type is a model of tessera/materials (default phong)"
if len(_MATERIALS) > 1:
    AnyMaterial = Annotated[
        Union[tuple(Annotated[m.model_class, Tag(m.name)] for m in _MATERIALS)],  # noqa: UP007
        Discriminator(_model_tag),
        Field(description=_MATERIAL_DOC),
    ]
else:  # one model: no union to choose in
    AnyMaterial = Annotated[_MATERIALS[0].model_class, Field(description=_MATERIAL_DOC)]
"""A material of any registered model (the pydantic type; ``isinstance`` checks use
:class:`MaterialBase`)."""
MATERIAL_ADAPTER: TypeAdapter = TypeAdapter(AnyMaterial)
Material = _MATERIALS[0].model_class
"""The scene format's material (SCENE_FORMAT.md "Materials"): Phong, the first model."""


def default_material() -> MaterialBase:
    """The material of an object without one: the first model's defaults (Phong's)."""
    return _MATERIALS[0].model_class()


def _material_tag(v: Any) -> str:
    return "name" if isinstance(v, str) else "inline"


MaterialRef = Annotated[
    Union[Annotated[str, Tag("name")], Annotated[AnyMaterial, Tag("inline")]],  # noqa: UP007
    Discriminator(_material_tag),
    Field(description="a name from materials, or an inline material"),
]


class Texture(_Strict):
    data: str | None = Field(None, description="base64 of a PNG, JPEG, TIFF or EXR file")
    path: str | None = Field(None, description="relative path (no '..', not absolute)")

    @model_validator(mode="after")
    def _one_source(self) -> Texture:
        if (self.data is None) == (self.path is None):
            raise ValueError("exactly one of data or path is required")
        if self.path is not None:
            check_relative_path(self.path)
        return self


# --------------------------------------------------------------------------- transforms


class Rotate(_Strict):
    axis: Vec3
    angle: float = Field(description="degrees, right-handed")

    _nz = field_validator("axis")(lambda cls, v: _nonzero(v, "axis"))


class TransformOp(_Strict):
    """One operation: exactly one of translate, scale, rotate, matrix."""

    translate: Vec3 | None = None
    scale: float | Vec3 | None = None
    rotate: Rotate | None = None
    matrix: (
        tuple[
            tuple[float, float, float, float],
            tuple[float, float, float, float],
            tuple[float, float, float, float],
            tuple[float, float, float, float],
        ]
        | None
    ) = Field(None, description="row-major 4x4 acting on column vectors; last row [0,0,0,1]")

    @model_validator(mode="after")
    def _exactly_one(self) -> TransformOp:
        given = [
            k for k in ("translate", "scale", "rotate", "matrix") if getattr(self, k) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                "a transform operation has exactly one of translate, scale, rotate, matrix"
            )
        if self.scale is not None:
            s = (self.scale,) * 3 if isinstance(self.scale, float | int) else self.scale
            if any(c == 0 for c in s):
                raise ValueError("scale must have no zero factor")
        if self.matrix is not None and tuple(self.matrix[3]) != (0.0, 0.0, 0.0, 1.0):
            raise ValueError("matrix must be affine: last row [0, 0, 0, 1]")
        return self

    def to_matrix(self) -> np.ndarray:
        """4x4 float64 matrix of this operation (acts on column vectors)."""
        m = np.eye(4)
        if self.translate is not None:
            m[:3, 3] = self.translate
        elif self.scale is not None:
            s = (self.scale,) * 3 if isinstance(self.scale, float | int) else self.scale
            m[0, 0], m[1, 1], m[2, 2] = s
        elif self.rotate is not None:
            a = np.asarray(self.rotate.axis, dtype=np.float64)
            a = a / np.linalg.norm(a)
            th = math.radians(self.rotate.angle)
            c, s = math.cos(th), math.sin(th)
            x, y, z = a
            m[:3, :3] = [
                [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
                [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
                [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
            ]
        else:
            m[:, :] = self.matrix
        return m


def compose(ops: tuple[TransformOp, ...] | list[TransformOp]) -> np.ndarray:
    """The matrix of a transform list: the first listed is applied first."""
    m = np.eye(4)
    for op in ops:
        m = op.to_matrix() @ m
    return m


def singular_rows(m: np.ndarray, chunk: int = 131072) -> np.ndarray:
    """Indices of the maps among m (n, 4, 4) that :func:`check_invertible` refuses (the
    same rule, vectorised; in blocks so the temporaries stay small)."""
    bad = [np.zeros(0, dtype=np.int64)]
    for lo in range(0, len(m), chunk):
        a = m[lo : lo + chunk, :3, :3]
        det = np.linalg.det(a)
        scale = np.prod(np.sqrt((a * a).sum(axis=1)), axis=1)  # column lengths
        b = ~np.isfinite(det) | (scale == 0.0) | (np.abs(det) < SINGULAR_TOLERANCE * scale)
        bad.append(np.flatnonzero(b) + lo)
    return np.concatenate(bad)


def check_invertible(m: np.ndarray) -> None:
    """Raise ValueError when the linear part of ``m`` is singular or near-singular."""
    a = m[:3, :3]
    det = float(np.linalg.det(a))
    scale = float(np.prod(np.linalg.norm(a, axis=0)))
    if not math.isfinite(det) or scale == 0.0 or abs(det) < SINGULAR_TOLERANCE * scale:
        raise ValueError(
            f"transform is singular or near-singular (|det| = {abs(det):.3g}, "
            f"must be >= {SINGULAR_TOLERANCE:g} x the product of its column lengths)"
        )


Transform = Annotated[
    tuple[TransformOp, ...],
    Field(description="operations applied in list order (first listed first)"),
]


# --------------------------------------------------------------------------- objects


Name = Annotated[
    str,
    Field(
        min_length=1,
        max_length=256,
        pattern=r"^[^\x00-\x1f\x7f]+$",
        description="Tessera extension: a name animation tracks refer to (unique among the "
        "scene's objects, and among its lights)",
    ),
]


class _Named(_Strict):
    """A part of the scene that may carry a ``name`` (objects, groups, lights)."""

    name: Name | None = None

    @model_serializer(mode="wrap")
    def _serialize_named(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _drop_extension_defaults(handler(self), {"name": None})


class _Object(_Named):
    transform: Transform = ()
    material: MaterialRef | None = None

    @field_validator("transform")
    @classmethod
    def _invertible(cls, v: tuple[TransformOp, ...]) -> tuple[TransformOp, ...]:
        if v:
            check_invertible(compose(v))
        return v


def check_relative_path(p: str) -> str:
    """A path inside the allowed folder: relative, no '..' component, no NUL byte."""
    q = p.replace("\\", "/")
    if "\x00" in q:
        raise ValueError("path must not contain a NUL byte")
    if q.startswith("/") or (len(q) > 1 and q[1] == ":") or ".." in q.split("/"):
        raise ValueError("path must be relative and must not contain '..'")
    return p


MeshFace = Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=3)]
