"""The Brown CSCI 1230 scenefile format as a pydantic model: every key the course's parser
reads (by its camelCase name), its type and the rules Tessera needs to render it.

:func:`validate_scenefile` turns a parsed JSON document into a :class:`Scenefile` or
raises a :class:`~tessera.errors.SceneError` listing every problem, each named by the
path of the course's field (``groups[0].primitives[2].type``), through the scene
parser's own translation of pydantic's errors (``scene/parse.py``). The importer
(``importer.py``) then converts the validated model.

Beyond the types (finite numbers, arrays of 3 or 4, no unknown keys, no ``null``) the
rules are those of the course's ray tracer: non-negative colours and coefficients, the
camera's view direction, the keys of each light type, unit primitives only, invertible
affine transforms. Refusals that need more than the document (a texture or mesh file
that is not there, a lens without a stated stage, a template that uses itself, the size
of the expansion) are the importer's.

Templates are read as the course's parser reads them: ``templateGroups`` in order, each
registered under its name before its body is read (so a template can use the ones before
it, and itself, which the importer refuses), then ``groups``. A group whose ``name`` is a
template registered so far *is* that template: the course's parser reads nothing else of
it, so nothing else of it is validated (the group is kept with its name only).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, TypeVar

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    WrapValidator,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from ...errors import FieldError, SceneError
from ...scene.model import PARALLEL_TOLERANCE, SINGULAR_TOLERANCE
from ...scene.parse import errors_from_validation
from ...shapes import SHAPES

FORMAT_NAME = "the CS1230 format"

#: Primitive types the course knows that Tessera renders: the unit shapes its registry
#: declares (``course_name`` in tessera/shapes/<shape>.py), and triangle meshes.
UNIT_PRIMITIVES: tuple[str, ...] = tuple(s.course_name for s in SHAPES if s.course_name is not None)
MESH = "mesh"

#: Primitive types of the course format (all versions) that Tessera cannot render.
UNSUPPORTED_PRIMITIVES = {
    "torus": "the torus is not supported",
    "octahedron": "the octahedron is not supported",
    "capsule": "the capsule is not supported",
    "deathstar": "the deathstar is not supported",
    "rectangle": "the rectangle is not supported",
    "mandelbrot": "the mandelbulb is not supported",
}

#: Light types, each with the keys it needs beside ``type`` and ``color``; the course's
#: parser reads only those of the light's type, so another type's key is refused.
LIGHT_KEYS: dict[str, tuple[str, ...]] = {
    "directional": ("direction",),
    "point": ("attenuationCoeff",),
    "spot": ("direction", "attenuationCoeff", "angle", "penumbra"),
}

# The validation context's key for the templates registered so far (names).
_TEMPLATES = "templates"


def _rule(message: str) -> PydanticCustomError:
    """A broken rule of the format (the message is the text, never a template)."""
    return PydanticCustomError("cs1230_rule", "{rule}", {"rule": message})


def _refuse(*problems: tuple[tuple[str | int, ...], str, Any]) -> ValidationError:
    """Problems a validator found below the value it validates, each (location relative to
    that value, message, input). Raised from a validator, pydantic-core merges its errors
    into the document's, each location prefixed with the value's own (pydantic-core #510),
    so a rule that reads several keys still names the one that breaks it."""
    details = [
        InitErrorDetails(type=_rule(msg), loc=loc, input=value) for loc, msg, value in problems
    ]
    return ValidationError.from_exception_data("CS1230 scenefile", details)


# --------------------------------------------------------------------------- values


def _given(value: Any) -> Any:
    if value is None:
        raise _rule("must not be null (give a value or leave the key out)")
    return value


T = TypeVar("T")
#: A key that may be left out (then None) but, as in the course's parser, is never ``null``.
MayOmit = Annotated[T | None, BeforeValidator(_given)]

NonNegative = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]


def _non_negative(message: str):
    def check(v: list[float]) -> list[float]:
        if any(x < 0 for x in v):
            raise _rule(message)
        return v

    return check


def _non_zero(what: str):
    def check(v: list[float]) -> list[float]:
        if not any(v):
            raise _rule(f"{what} must be a non-zero vector")
        return v

    return check


Color = Annotated[Vector3, AfterValidator(_non_negative("colour channels must be >= 0"))]
Attenuation = Annotated[
    Vector3, AfterValidator(_non_negative("attenuation coefficients must be >= 0"))
]


def _refused(message: str):
    """A key of the format that Tessera cannot honour, whatever its value."""

    def check(v: Any) -> Any:
        raise _rule(message)

    return check


_AREA_ONLY = "only area lights have this key, and area lights are not supported"
AreaLightKey = Annotated[Any, AfterValidator(_refused(_AREA_ONLY))]


class _CourseModel(BaseModel):
    """Strict: a number is a JSON number (an integer becomes a float; not a string, not a
    bool) and finite; a string is a string; no unknown keys."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- transforms


def _rotation(axis: list[float], degrees: float) -> np.ndarray:
    """4x4 right-handed rotation about ``axis`` (normalised) by ``degrees`` (glm::rotate)."""
    a = np.asarray(axis, dtype=np.float64)
    x, y, z = a / np.linalg.norm(a)
    th = math.radians(degrees)
    c, s = math.cos(th), math.sin(th)
    m = np.eye(4)
    m[:3, :3] = [
        [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
        [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
        [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
    ]
    return m


def _singular(a: np.ndarray) -> bool:
    """The scene model's test (SINGULAR_TOLERANCE relative to the column lengths)."""
    det = float(np.linalg.det(a[:3, :3]))
    scale = float(np.prod(np.linalg.norm(a[:3, :3], axis=0)))
    return not math.isfinite(det) or scale == 0.0 or abs(det) < SINGULAR_TOLERANCE * scale


def _affine(rows: list[list[float]]) -> list[list[float]]:
    if len(rows) != 4 or any(len(r) != 4 for r in rows):
        raise _rule("must be 4 rows of 4 numbers")
    if tuple(rows[3]) != (0.0, 0.0, 0.0, 1.0):
        last_row = "the last row must be [0, 0, 0, 1] (projective matrices are not supported)"
        raise _refuse(((3,), last_row, rows[3]))
    if _singular(np.asarray(rows, dtype=np.float64)):
        raise _rule("the matrix is singular or near-singular")
    return rows


def _no_zero_factor(v: list[float]) -> list[float]:
    if any(c == 0 for c in v):
        raise _rule("scale must have no zero factor")
    return v


def _rotation_axis(v: list[float]) -> list[float]:
    if not any(v[:3]):
        raise _rule("the rotation axis (first three numbers) must be non-zero")
    return v


Matrix = Annotated[list[list[float]], AfterValidator(_affine)]
Scale = Annotated[Vector3, AfterValidator(_no_zero_factor)]
Rotation = Annotated[list[float], Field(min_length=4, max_length=4), AfterValidator(_rotation_axis)]


# --------------------------------------------------------------------------- objects


class GlobalData(_CourseModel):
    """The scene's weights: ka, kd, ks and kt (kt is optional, 0 by default)."""

    ambient_coeff: NonNegative = Field(alias="ambientCoeff")
    diffuse_coeff: NonNegative = Field(alias="diffuseCoeff")
    specular_coeff: NonNegative = Field(alias="specularCoeff")
    transparent_coeff: NonNegative = Field(0.0, alias="transparentCoeff")


class CameraData(_CourseModel):
    """The pinhole camera: position, up, vertical field of view, and ``look`` (a direction)
    or ``focus`` (a point). ``aperture``/``focalLength`` describe a lens (the importer
    decides what becomes of it)."""

    position: Vector3
    up: Annotated[Vector3, AfterValidator(_non_zero("up"))]
    height_angle: Annotated[float, Field(gt=0, lt=180)] = Field(alias="heightAngle")
    look: MayOmit[Annotated[Vector3, AfterValidator(_non_zero("look"))]] = None
    focus: MayOmit[Vector3] = None
    aperture: NonNegative = 0.0
    focal_length: NonNegative = Field(0.0, alias="focalLength")

    @model_validator(mode="after")
    def _view(self) -> CameraData:
        if self.look is not None and self.focus is not None:
            raise _rule("give either look (a direction) or focus (a point), not both")
        if self.look is None and self.focus is None:
            raise _rule("one of look (a direction) or focus (a point) is required")
        target = self.look_at()
        if target == self.position:
            if self.look is not None:  # a look vector lost against a huge position
                raise _refuse(
                    (("look",), "too small to give a view direction at this position", self.look)
                )
            raise _refuse((("focus",), "must differ from position", self.focus))
        w = np.subtract(target, self.position)
        up = self.up
        if np.linalg.norm(np.cross(w, up)) <= PARALLEL_TOLERANCE * np.linalg.norm(
            w
        ) * np.linalg.norm(up):
            raise _refuse((("up",), "must not be parallel to the view direction", up))
        return self

    def look_at(self) -> list[float]:
        """The point looked at: ``focus``, or ``position + look``."""
        if self.focus is not None:
            return self.focus
        assert self.look is not None
        return [p + d for p, d in zip(self.position, self.look, strict=True)]


# A light's type-dependent keys: the document's key -> the model's field.
_LIGHT_FIELDS = {
    "direction": "direction",
    "attenuationCoeff": "attenuation_coeff",
    "angle": "angle",
    "penumbra": "penumbra",
}


def _light_type(kind: str) -> str:
    if kind == "area":
        raise _rule("area lights are not supported")
    if kind not in LIGHT_KEYS:
        raise _rule(f"unknown light type {kind!r} (directional, point or spot)")
    return kind


class Light(_CourseModel):
    """A light in its group's space; the keys beside ``type`` and ``color`` are those of
    its type (:data:`LIGHT_KEYS`)."""

    type: Annotated[str, AfterValidator(_light_type)]
    name: MayOmit[str] = None
    color: Color
    direction: MayOmit[Annotated[Vector3, AfterValidator(_non_zero("direction"))]] = None
    attenuation_coeff: MayOmit[Attenuation] = Field(None, alias="attenuationCoeff")
    angle: MayOmit[Annotated[float, Field(gt=0, le=90)]] = Field(None, description="degrees")
    penumbra: MayOmit[NonNegative] = Field(None, description="degrees")
    width: AreaLightKey = None
    height: AreaLightKey = None
    intensity: AreaLightKey = None

    @model_validator(mode="after")
    def _keys_of_its_type(self) -> Light:
        needed = LIGHT_KEYS[self.type]
        given = {k: getattr(self, f) for k, f in _LIGHT_FIELDS.items()}
        problems = [
            ((k,), f"required on a {self.type} light", None) for k in needed if given[k] is None
        ]
        problems += [
            ((k,), f"does not apply to a {self.type} light", v)
            for k, v in given.items()
            if k not in needed and v is not None
        ]
        if not problems and self.type == "spot":
            assert self.angle is not None and self.penumbra is not None  # required above
            if self.penumbra > self.angle:
                problems.append((("penumbra",), "must be <= angle", self.penumbra))
        if problems:
            raise _refuse(*problems)
        return self


def _primitive_type(kind: str) -> str:
    if kind in UNSUPPORTED_PRIMITIVES:
        raise _rule(
            UNSUPPORTED_PRIMITIVES[kind] + " (Tessera renders cube, sphere, cylinder and cone)"
        )
    if kind not in UNIT_PRIMITIVES and kind != MESH:
        raise _rule(f"unknown primitive type {kind!r} (cube, sphere, cylinder, cone or mesh)")
    return kind


_GRANDPARENT = "path relative to the scene file's grandparent folder"


def _non_empty_path(v: str) -> str:
    if not v:
        raise _rule(f"must be a non-empty string (a {_GRANDPARENT})")
    return v


class Primitive(_CourseModel):
    """A unit primitive (or a mesh file) and its material. The course's material starts
    all zero with diffuse [1, 1, 1]; absent colours are None here (the importer writes
    the defaults out)."""

    type: Annotated[str, AfterValidator(_primitive_type)]
    mesh_file: MayOmit[str] = Field(None, alias="meshFile", description="mesh primitives only")
    ambient: MayOmit[Color] = None
    diffuse: MayOmit[Color] = None
    specular: MayOmit[Color] = None
    reflective: MayOmit[Color] = None
    transparent: MayOmit[Color] = None
    shininess: NonNegative = 0.0
    ior: MayOmit[Positive] = None
    blend: Annotated[float, Field(ge=0, le=1)] = 0.0
    texture_file: MayOmit[Annotated[str, AfterValidator(_non_empty_path)]] = Field(
        None, alias="textureFile"
    )
    texture_u: Positive = Field(1.0, alias="textureU")
    texture_v: Positive = Field(1.0, alias="textureV")
    bump_map_file: Annotated[Any, AfterValidator(_refused("bump mapping is not supported"))] = (
        Field(None, alias="bumpMapFile")
    )
    bump_map_u: Any = Field(None, alias="bumpMapU", description="read, without effect")
    bump_map_v: Any = Field(None, alias="bumpMapV", description="read, without effect")

    @model_validator(mode="after")
    def _mesh_file(self) -> Primitive:
        if self.type == MESH and not self.mesh_file:
            raise _refuse(
                (("meshFile",), f"required for a mesh: a non-empty {_GRANDPARENT}", self.mesh_file)
            )
        return self


def _templates(info: ValidationInfo) -> set[str]:
    """The names of the templates registered so far (see the module docstring)."""
    if not isinstance(info.context, dict) or _TEMPLATES not in info.context:
        raise TypeError("validate a Scenefile with validate_scenefile (it keeps the templates)")
    return info.context[_TEMPLATES]


def _template_use(value: Any, handler: Any, info: ValidationInfo) -> Group:
    """A group named after a registered template is that template: only its name is read."""
    name = value.get("name") if isinstance(value, dict) else None
    if isinstance(name, str) and name in _templates(info):
        return handler({"name": name})
    return handler(value)


class Group(_CourseModel):
    """A group: its transform (M = T * R * S * Matrix whatever the key order), lights,
    primitives and child groups. A child group that names a template is that template."""

    name: MayOmit[str] = None
    translate: MayOmit[Vector3] = None
    rotate: MayOmit[Rotation] = Field(None, description="[x, y, z, degrees]")
    scale: MayOmit[Scale] = None
    matrix: MayOmit[Matrix] = Field(None, description="rows")
    lights: list[Light] = []
    primitives: list[Primitive] = []
    groups: list[Annotated[Group, WrapValidator(_template_use)]] = []

    @model_validator(mode="after")
    def _invertible(self) -> Group:
        ops, m = self.transform()
        if ops and _singular(m):
            raise _rule("the group's transform is singular or near-singular")
        return self

    def transform(self) -> tuple[list[dict], np.ndarray]:
        """The Tessera transform list (the first listed is applied first) and its matrix
        M = T * R * S * Matrix: the course's parser reads them in that fixed order."""
        ops: list[dict] = []
        m = np.eye(4)
        if self.matrix is not None:
            mat = np.asarray(self.matrix, dtype=np.float64)
            ops.append({"matrix": mat.tolist()})
            m = mat @ m
        if self.scale is not None:
            ops.append({"scale": self.scale})
            m = np.diag([*self.scale, 1.0]) @ m
        if self.rotate is not None:
            r = self.rotate
            ops.append({"rotate": {"axis": r[:3], "angle": r[3]}})
            m = _rotation(r[:3], r[3]) @ m
        if self.translate is not None:
            ops.append({"translate": self.translate})
            tm = np.eye(4)
            tm[:3, 3] = self.translate
            m = tm @ m
        return ops, m


class TemplateGroup(Group):
    """A group used by name (``templateGroups``), registered before its body is read."""

    name: str

    @model_validator(mode="wrap")
    @classmethod
    def _register(cls, value: Any, handler: Any, info: ValidationInfo) -> TemplateGroup:
        name = value.get("name") if isinstance(value, dict) else None
        if isinstance(name, str):
            templates = _templates(info)
            if name in templates:
                raise _refuse((("name",), f"duplicate template name {name!r}", name))
            templates.add(name)  # first, as the course's parser does (so it can see itself)
        return handler(value)


class Scenefile(_CourseModel):
    """A CS1230 scenefile. ``templateGroups`` is declared (so validated) before ``groups``:
    the root's groups see every template."""

    name: Any = Field(None, description="read, without effect")
    global_data: GlobalData = Field(alias="globalData")
    camera_data: CameraData = Field(alias="cameraData")
    template_groups: list[TemplateGroup] = Field([], alias="templateGroups")
    groups: list[Annotated[Group, WrapValidator(_template_use)]] = []


def validate_scenefile(data: Any) -> Scenefile:
    """The validated model of a CS1230 scenefile (a parsed JSON document), or a SceneError
    naming each problem by the course field's path."""
    if not isinstance(data, dict):
        raise SceneError([FieldError("", "a CS1230 scenefile must be a JSON object")])
    try:
        return Scenefile.model_validate(data, context={_TEMPLATES: set()})
    except ValidationError as e:
        raise SceneError(
            errors_from_validation(e, root=Scenefile, format_name=FORMAT_NAME)
        ) from None
