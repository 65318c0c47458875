"""The Tessera scene format, version 1, as pydantic v2 models.

This module is the executable form of ``SCENE_FORMAT.md``: every key, every
default and every rule of the spec is declared here, with a description that
becomes the OpenAPI manual.  Unknown keys, NaN and Infinity are rejected
everywhere (``extra="forbid"``, ``allow_inf_nan=False``).

Where the spec is silent we decided (and document in ``docs/scene-format-notes.md``):

* ``samples`` and ``adaptive.max_samples`` are at most 256 (16x16);
* ``adaptive.max_samples`` must be larger than ``samples``;
* a transform is "near-singular" when |det(A)| < 1e-12 * |a0| |a1| |a2| for
  the columns a_i of its linear part (a scale-free measure);
* ``up`` is "parallel" to the view direction when |w x up| < 1e-9 |w| |up|.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    Tag,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from .. import shapes as _shapes

SINGULAR_TOLERANCE = 1e-12
_IDENTITY = np.eye(4)
PARALLEL_TOLERANCE = 1e-9
MAX_SAMPLES = 256


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def _drop_extension_defaults(data: Any, defaults: dict[str, Any]) -> Any:
    """A dump without Tessera's extension fields where they hold their default, so a scene
    that does not use them dumps (and hashes: jobs/results.canonical_json) as before."""
    if isinstance(data, dict):
        for key, default in defaults.items():
            if key in data and data[key] == default:
                del data[key]
    return data


Vec3 = tuple[float, float, float]
Color = Annotated[
    tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]],
    Field(description="linear RGB, each channel a finite number >= 0"),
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


# --------------------------------------------------------------------------- camera


class Camera(_Strict):
    """Pinhole camera; the primary ray construction is the spec's Camera section."""

    eye: Vec3 = Field(description="camera position (point)")
    look_at: Vec3 = Field(description="point the camera looks at; must differ from eye")
    up: Vec3 = Field((0.0, 1.0, 0.0), description="up vector, not parallel to the view direction")
    fov_y: float = Field(45.0, gt=0, lt=180, description="vertical field of view in degrees")
    aperture: float = Field(
        0.0,
        ge=0,
        description="Tessera extension: thin-lens radius in scene units; 0 (the default) is the "
        "spec's pinhole camera (docs/scene-format-notes.md)",
    )
    focal_distance: float | None = Field(
        None,
        gt=0,
        description="Tessera extension: distance along the view direction to the plane in focus "
        "(with aperture > 0); default |look_at - eye|",
    )

    @model_validator(mode="after")
    def _check_frame(self) -> Camera:
        w = np.subtract(self.look_at, self.eye, dtype=np.float64)
        if not np.any(w):
            raise ValueError("look_at must differ from eye")
        up = np.asarray(self.up, dtype=np.float64)
        if not np.any(up):
            raise ValueError("up must be a non-zero vector")
        cross = np.linalg.norm(np.cross(w, up))
        if cross <= PARALLEL_TOLERANCE * np.linalg.norm(w) * np.linalg.norm(up):
            raise ValueError("up must not be parallel to the view direction (look_at - eye)")
        return self

    @model_serializer(mode="wrap")
    def _serialize(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _drop_extension_defaults(handler(self), {"aperture": 0.0, "focal_distance": None})


# --------------------------------------------------------------------------- image


class Adaptive(_Strict):
    """Adaptive supersampling: more samples only where neighbouring samples differ."""

    threshold: float = Field(ge=0, description="largest per-channel difference left unrefined")
    max_samples: int = Field(ge=4, le=MAX_SAMPLES, description="samples per refined pixel, a perfect square")

    _sq = field_validator("max_samples")(lambda cls, v: _perfect_square(v))


MAX_PROGRESSIVE_SAMPLES = 1024
"""Most samples per pixel a quality or budget request takes (tessera.progressive)."""


class Quality(_Strict):
    """Tessera extension: the error the image must meet against the converged image,
    reached by progressive refinement (tessera.progressive)."""

    metric: Literal["flip", "psnr", "rmse"] = Field(
        description="flip (mean FLIP), psnr (dB) or rmse, on the 8-bit output values"
    )
    target: float = Field(
        gt=0,
        description="flip, rmse: the largest error accepted, in (0, 1]; psnr: the smallest "
        "dB accepted, up to 100",
    )

    @model_validator(mode="after")
    def _check_target(self) -> Quality:
        if self.metric in ("flip", "rmse") and self.target > 1:
            raise ValueError(f"target of {self.metric} must be in (0, 1], got {self.target:g}")
        if self.metric == "psnr" and self.target > 100:
            raise ValueError(f"target of psnr must be at most 100 dB, got {self.target:g}")
        return self


class Image(_Strict):
    """Output size and sampling."""

    width: int = Field(640, ge=1, le=16384, description="pixels")
    height: int = Field(480, ge=1, le=16384, description="pixels")
    sampling: Literal["grid", "stratified"] = Field(
        "grid",
        description="Tessera extension: 'stratified' allows any samples count (rows of "
        "evenly spaced samples; a perfect square is still the n x n grid)",
    )
    samples: int = Field(
        1, ge=1, le=MAX_SAMPLES,
        description="samples per pixel, a perfect square n*n (any count with sampling 'stratified')",
    )
    adaptive: Adaptive | None = Field(None, description="optional adaptive supersampling")
    max_depth: int = Field(5, ge=0, le=16, description="recursion depth; primary rays have depth 0")
    background: Color = Field((0.0, 0.0, 0.0), description="colour of a ray that hits nothing")
    shadows: bool = Field(True, description="false turns off shadow rays (S_m = 1)")
    clamp_bounces: bool = Field(
        False, description="clamp each ray's radiance to [0,1] before it is weighted into its parent"
    )
    encoding: Literal["srgb", "linear"] = Field("srgb", description="8-bit output encoding")
    transmission: Literal["spec", "course"] = Field(
        "spec",
        description="Tessera extension: 'course' weights the refracted ray by O_t once per pass "
        "through a closed object and spawns no reflected ray at its inside surface (CS1230)",
    )
    quality: Quality | None = Field(
        None,
        description="Tessera extension: refine progressively until the estimated error meets "
        "this target (samples is then the first pass's count)",
    )
    budget_ms: float | None = Field(
        None,
        gt=0,
        le=3_600_000,
        description="Tessera extension: the best image within this many milliseconds of server "
        "wall time, encoding included (with quality: whichever bound comes first)",
    )

    @field_validator("samples")
    @classmethod
    def _square_unless_stratified(cls, v: int, info: ValidationInfo) -> int:
        if info.data.get("sampling") == "grid":  # absent: sampling itself was invalid
            r = math.isqrt(v)
            if r * r != v:
                raise ValueError(
                    f"must be a perfect square (1, 4, 9, 16, ...), got {v} (or set "
                    "image.sampling to 'stratified' for any count)"
                )
        return v

    @model_validator(mode="after")
    def _check_adaptive(self) -> Image:
        if self.adaptive is not None and self.adaptive.max_samples <= self.samples:
            raise ValueError("adaptive.max_samples must be larger than samples")
        if self.adaptive is not None and (self.quality is not None or self.budget_ms is not None):
            raise ValueError(
                "adaptive cannot be combined with quality or budget_ms (progressive refinement "
                "picks the samples itself)"
            )
        if (self.quality is not None or self.budget_ms is not None) and (
            self.samples > MAX_PROGRESSIVE_SAMPLES
        ):
            raise ValueError(
                f"samples (the first pass) must be at most {MAX_PROGRESSIVE_SAMPLES} with "
                "quality or budget_ms"
            )
        return self

    @model_serializer(mode="wrap")
    def _serialize(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _drop_extension_defaults(
            handler(self),
            {"sampling": "grid", "transmission": "spec", "quality": None, "budget_ms": None},
        )


# --------------------------------------------------------------------------- lights


Attenuation = Annotated[
    tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]],
    Field(description="[c1, c2, c3]: f_att = min(1, 1/(c1 + c2 d + c3 d^2)), each >= 0"),
]


class PointLight(_Strict):
    type: Literal["point"] = "point"
    position: Vec3
    color: Color
    attenuation: Attenuation = (1.0, 0.0, 0.0)


class DirectionalLight(_Strict):
    type: Literal["directional"] = "directional"
    direction: Vec3 = Field(description="the way the light travels; non-zero")
    color: Color

    _nz = field_validator("direction")(lambda cls, v: _nonzero(v, "direction"))


class SpotLight(_Strict):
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


Light = Annotated[
    Union[PointLight, DirectionalLight, SpotLight],  # noqa: UP007
    Field(discriminator="type"),
]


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


class Material(_Strict):
    diffuse: Color = (0.8, 0.8, 0.8)
    ambient: Color | None = Field(None, description="O_a; defaults to diffuse")
    specular: Color = (0.0, 0.0, 0.0)
    shininess: float = Field(32.0, ge=0, description="Phong exponent n")
    reflective: Color = (0.0, 0.0, 0.0)
    transparent: Color = (0.0, 0.0, 0.0)
    ior: float = Field(1.0, gt=0, description="index of refraction of the inside; outside is 1")
    texture: TextureRef | None = None


def _material_tag(v: Any) -> str:
    return "name" if isinstance(v, str) else "inline"


MaterialRef = Annotated[
    Union[Annotated[str, Tag("name")], Annotated[Material, Tag("inline")]],  # noqa: UP007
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
        given = [k for k in ("translate", "scale", "rotate", "matrix") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("a transform operation has exactly one of translate, scale, rotate, matrix")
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


class _Object(_Strict):
    transform: Transform = ()
    material: MaterialRef | None = None

    @field_validator("transform")
    @classmethod
    def _invertible(cls, v: tuple[TransformOp, ...]) -> tuple[TransformOp, ...]:
        if v:
            check_invertible(compose(v))
        return v


class Sphere(_Object):
    type: Literal["sphere"] = "sphere"
    center: Vec3 = (0.0, 0.0, 0.0)
    radius: float = Field(1.0, gt=0)


class Box(_Object):
    type: Literal["box"] = "box"
    min: Vec3 = (-1.0, -1.0, -1.0)
    max: Vec3 = (1.0, 1.0, 1.0)

    @model_validator(mode="after")
    def _ordered(self) -> Box:
        if not all(a < b for a, b in zip(self.min, self.max, strict=True)):
            raise ValueError("box min must be < max on every axis")
        return self


class Cylinder(_Object):
    type: Literal["cylinder"] = "cylinder"
    radius: float = Field(1.0, gt=0)
    y0: float = -1.0
    y1: float = 1.0
    capped: bool = True

    @model_validator(mode="after")
    def _ordered(self) -> Cylinder:
        if not self.y0 < self.y1:
            raise ValueError("y0 must be < y1")
        return self


class Cone(Cylinder):
    type: Literal["cone"] = "cone"  # type: ignore[assignment]


class Plane(_Object):
    type: Literal["plane"] = "plane"
    point: Vec3 = (0.0, 0.0, 0.0)
    normal: Vec3 = (0.0, 1.0, 0.0)

    _nz = field_validator("normal")(lambda cls, v: _nonzero(v, "normal"))


def check_relative_path(p: str) -> str:
    """A path inside the allowed folder: relative, no '..' component, no NUL byte."""
    q = p.replace("\\", "/")
    if "\x00" in q:
        raise ValueError("path must not contain a NUL byte")
    if q.startswith("/") or (len(q) > 1 and q[1] == ":") or ".." in q.split("/"):
        raise ValueError("path must be relative and must not contain '..'")
    return p


MeshFace = Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=3)]


class Mesh(_Object):
    """A triangle mesh in object space: from an OBJ/PLY ``file`` or inline ``vertices`` and
    ``faces`` (zero-based; polygons with more than 3 vertices are split into a fan).
    ``normals`` and ``uvs`` (one per vertex) are an inline extension of the spec."""

    type: Literal["mesh"] = "mesh"
    file: str | None = Field(None, description="OBJ or PLY file, resolved like a texture path")
    vertices: list[Vec3] | None = Field(None, description="object-space vertex positions")
    faces: list[MeshFace] | None = Field(None, description="vertex indices per face (zero-based)")
    normals: list[Vec3] | None = Field(None, description="per-vertex normals (inline meshes)")
    uvs: list[tuple[float, float]] | None = Field(None, description="per-vertex (u, v) (inline meshes)")
    smooth: bool = Field(False, description="interpolate vertex normals where the mesh has them")
    closed: bool = Field(False, description="the mesh encloses a volume (refraction bends)")

    @field_validator("file")
    @classmethod
    def _relative(cls, v: str | None) -> str | None:
        return None if v is None else check_relative_path(v)

    @model_validator(mode="after")
    def _one_source(self) -> Mesh:
        inline = self.vertices is not None or self.faces is not None
        if (self.file is None) == (not inline):
            raise ValueError("a mesh has exactly one of file or vertices + faces")
        if self.file is not None:
            if self.normals is not None or self.uvs is not None:
                raise ValueError("normals and uvs come from the file for a file mesh")
            return self
        if not self.vertices or not self.faces:
            raise ValueError("an inline mesh needs non-empty vertices and faces")
        n = len(self.vertices)
        for i, f in enumerate(self.faces):
            bad = [k for k in f if k >= n]
            if bad:
                raise ValueError(
                    f"faces[{i}]: vertex index {bad[0]} is out of range (the mesh has {n} vertices)"
                )
        for key in ("normals", "uvs"):
            got = getattr(self, key)
            if got is not None and len(got) != n:
                raise ValueError(f"{key} must have one entry per vertex ({n}), got {len(got)}")
        return self


class Group(_Strict):
    type: Literal["group"] = "group"
    transform: Transform = ()
    children: list[Object] = Field(default_factory=list)

    @field_validator("transform")
    @classmethod
    def _invertible(cls, v: tuple[TransformOp, ...]) -> tuple[TransformOp, ...]:
        if v:
            check_invertible(compose(v))
        return v


Primitive = Union[Sphere, Box, Cylinder, Cone, Plane, Mesh]  # noqa: UP007
Object = Annotated[
    Union[Sphere, Box, Cylinder, Cone, Plane, Mesh, Group],  # noqa: UP007
    Field(discriminator="type"),
]
Group.model_rebuild()

SHAPE_TYPES = _shapes.NAMES  # the registry (tessera/shapes/)
LIGHT_TYPES = ("point", "directional", "spot")


class Coefficients(_Strict):
    ka: float = Field(1.0, ge=0)
    kd: float = Field(1.0, ge=0)
    ks: float = Field(1.0, ge=0)


# --------------------------------------------------------------------------- scene


class Scene(_Strict):
    """A Tessera scene (format version 1)."""

    version: Literal[1] = Field(1, description="format version; other values are an error")
    camera: Camera
    image: Image = Field(default_factory=Image)
    ambient: Color = Field((0.0, 0.0, 0.0), description="ambient light intensity I_a")
    coefficients: Coefficients = Field(default_factory=Coefficients)
    lights: list[Light] = Field(default_factory=list)
    materials: dict[str, Material] = Field(default_factory=dict)
    objects: list[Object] = Field(default_factory=list)
    textures: dict[str, Texture] = Field(default_factory=dict)

    # The flattened primitives (scene/flat.py), cached; a scene read by the bulk fast path
    # (scene/bulk.py) carries its primitives only here and ``objects`` is empty.
    _flat: Any = PrivateAttr(None)

    @property
    def is_bulk(self) -> bool:
        """True when the primitives live only in the flat columns (bulk fast path)."""
        return self._flat is not None and getattr(self._flat, "bulk", False)

    def object_count(self) -> int:
        """Primitives and groups in the scene (groups are not counted for bulk scenes,
        which arrive flattened)."""
        if self.is_bulk:
            return len(self._flat)
        n, stack = 0, list(self.objects)
        while stack:
            o = stack.pop()
            n += 1
            if isinstance(o, Group):
                stack.extend(o.children)
        return n

    @model_serializer(mode="wrap")
    def _serialize(self, handler: SerializerFunctionWrapHandler, info: SerializationInfo) -> Any:
        data = handler(self)
        if self.is_bulk and isinstance(data, dict):
            # The flat primitives, each with its composed matrix (a group's transform folded
            # in), every default spelt out: the same scene, deterministically.
            data["objects"] = self._flat.to_objects(json=info.mode == "json")
        return data

    @model_validator(mode="after")
    def _check_references(self) -> Scene:
        errors: list[str] = []

        def check_material(mat: MaterialRef | None, path: str) -> None:
            if isinstance(mat, str):
                if mat not in self.materials:
                    errors.append(f"{path}.material: unknown material {mat!r} (not a key of materials)")
                return  # a named material's own fields are checked once, under materials
            if isinstance(mat, Material) and mat.texture is not None:
                if mat.texture.image not in self.textures:
                    errors.append(
                        f"{path}.material.texture.image: unknown texture {mat.texture.image!r}"
                    )

        def walk(objs: list, prefix: str, parent: np.ndarray) -> None:
            for i, o in enumerate(objs):
                p = f"{prefix}[{i}]"
                m = parent @ compose(o.transform) if o.transform else parent
                if o.transform and parent is not _IDENTITY:
                    # Each operation was fine on its own; the composition may not be.
                    try:
                        check_invertible(m)
                    except ValueError as e:
                        errors.append(f"{p}.transform: composed with its groups' transforms, {e}")
                if isinstance(o, Group):
                    walk(o.children, f"{p}.children", m)
                else:
                    check_material(o.material, p)

        for name, m in self.materials.items():
            if m.texture is not None and m.texture.image not in self.textures:
                errors.append(f"materials.{name}.texture.image: unknown texture {m.texture.image!r}")
        walk(self.objects, "objects", _IDENTITY)
        if errors:
            raise SceneReferenceError(errors)
        return self


class SceneReferenceError(ValueError):
    """Cross-reference errors found after the structure validated; each names its path."""

    def __init__(self, errors: list[str]):
        self.errors = errors
        super().__init__("; ".join(errors))
