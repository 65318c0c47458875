"""The Tessera scene format, version 1, as pydantic v2 models.

This module is the executable form of docs/scene-format.md: every key, every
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
    Field,
    PrivateAttr,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

# The shapes' models, from the registry (tessera/shapes/, which imports this module first
# so that the registry is complete whichever of the two is imported first).
from ..lights._registry import LIGHTS as _LIGHTS
from ..lights.directional import DirectionalLight  # noqa: F401
from ..lights.point import PointLight  # noqa: F401
from ..lights.spot import SpotLight  # noqa: F401
from ..shapes._registry import SHAPES as _SHAPES
from ..shapes.box import Box  # noqa: F401
from ..shapes.cone import Cone  # noqa: F401
from ..shapes.cylinder import Cylinder  # noqa: F401
from ..shapes.mesh import Mesh  # noqa: F401
from ..shapes.plane import Plane  # noqa: F401
from ..shapes.sphere import Sphere  # noqa: F401
from .animation import Animation, check_names, check_tracks
from .model_base import (  # noqa: F401 - the names of the format, re-exported
    _IDENTITY,
    MATERIAL_ADAPTER,
    MAX_SAMPLES,
    PARALLEL_TOLERANCE,
    SINGULAR_TOLERANCE,
    AnyMaterial,
    Color,
    Material,
    MaterialBase,
    MaterialRef,
    MeshFace,
    Name,
    Rotate,
    Texture,
    TextureRef,
    Transform,
    TransformOp,
    Vec3,
    _drop_extension_defaults,
    _material_tag,
    _Named,
    _nonzero,
    _Object,
    _perfect_square,
    _Strict,
    check_invertible,
    check_relative_path,
    compose,
    default_material,
    singular_rows,
)

# Every registered shape's model is a name of this module (model.Disc for a new "disc").
for _s in _SHAPES:
    globals().setdefault(_s.model_class.__name__, _s.model_class)

# --------------------------------------------------------------------------- camera


class Camera(_Strict):
    """Pinhole camera; the primary ray construction is the spec's Camera section."""

    name: Name | None = None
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
        return _drop_extension_defaults(
            handler(self), {"aperture": 0.0, "focal_distance": None, "name": None}
        )


# --------------------------------------------------------------------------- image


class Adaptive(_Strict):
    """Adaptive supersampling: more samples only where neighbouring samples differ."""

    threshold: float = Field(ge=0, description="largest per-channel difference left unrefined")
    max_samples: int = Field(
        ge=4, le=MAX_SAMPLES, description="samples per refined pixel, a perfect square"
    )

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


PASS_NAMES = (
    "color",
    "alpha",
    "depth",
    "normal",
    "albedo",
    "position",
    "object_id",
    "material_id",
)
"""The render passes of ``image.passes`` (docs/scene-format.md, Passes)."""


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
        1,
        ge=1,
        le=MAX_SAMPLES,
        description="samples per pixel, a perfect square n*n (any count with sampling 'stratified')",
    )
    adaptive: Adaptive | None = Field(None, description="optional adaptive supersampling")
    max_depth: int = Field(5, ge=0, le=16, description="recursion depth; primary rays have depth 0")
    background: Color = Field((0.0, 0.0, 0.0), description="colour of a ray that hits nothing")
    shadows: bool = Field(True, description="false turns off shadow rays (S_m = 1)")
    clamp_bounces: bool = Field(
        False,
        description="clamp each ray's radiance to [0,1] before it is weighted into its parent",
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
    passes: tuple[str, ...] | None = Field(
        None,
        description="Tessera extension: render passes to write besides colour, any of "
        + ", ".join(PASS_NAMES)
        + " (absent: colour only)",
    )

    @field_validator("passes")
    @classmethod
    def _known_passes(cls, v: tuple[str, ...] | None) -> tuple[str, ...] | None:
        if v is None:
            return v
        for name in v:
            if name not in PASS_NAMES:
                raise ValueError(
                    f"image.passes: unknown pass {name!r}; each entry must be one of "
                    + ", ".join(PASS_NAMES)
                )
        if len(set(v)) != len(v):
            raise ValueError("image.passes: each pass may be named once")
        return v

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
        if self.extra_passes() and (self.quality is not None or self.budget_ms is not None):
            raise ValueError(
                "image.passes: render passes other than color are not written by progressive "
                "refinement (quality or budget_ms); drop them or render with a fixed samples count"
            )
        return self

    def extra_passes(self) -> tuple[str, ...]:
        """The passes asked for besides colour, in the order of PASS_NAMES."""
        asked = set(self.passes or ())
        return tuple(n for n in PASS_NAMES if n != "color" and n in asked)

    @model_serializer(mode="wrap")
    def _serialize(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _drop_extension_defaults(
            handler(self),
            {
                "sampling": "grid",
                "transmission": "spec",
                "quality": None,
                "budget_ms": None,
                "passes": None,
            },
        )


# --------------------------------------------------------------------------- lights


# The light kinds' models, from the registry (tessera/lights/, which imports this module
# first, as tessera/shapes/ does).
Light = Annotated[
    Union[tuple(k.model_class for k in _LIGHTS)],  # noqa: UP007
    Field(discriminator="type"),
]


# --------------------------------------------------------------------------- objects


class Group(_Named):
    type: Literal["group"] = "group"
    transform: Transform = ()
    children: list[Object] = Field(default_factory=list)

    @field_validator("transform")
    @classmethod
    def _invertible(cls, v: tuple[TransformOp, ...]) -> tuple[TransformOp, ...]:
        if v:
            check_invertible(compose(v))
        return v


_SHAPE_MODELS = tuple(s.model_class for s in _SHAPES)  # in registry (kernel-code) order
Primitive = Union[_SHAPE_MODELS]  # noqa: UP007
Object = Annotated[
    Union[(*_SHAPE_MODELS, Group)],  # noqa: UP007
    Field(discriminator="type"),
]
Group.model_rebuild()

SHAPE_TYPES = tuple(s.name for s in _SHAPES)  # the registry (tessera/shapes/)
LIGHT_TYPES = tuple(k.name for k in _LIGHTS)  # the registry (tessera/lights/)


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
    materials: dict[str, AnyMaterial] = Field(default_factory=dict)
    objects: list[Object] = Field(default_factory=list)
    textures: dict[str, Texture] = Field(default_factory=dict)
    animation: Animation | None = Field(
        None,
        description="Tessera extension: keyframed tracks on the camera, named lights and "
        "named objects (docs/scene-format.md, Animation)",
    )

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
        if isinstance(data, dict) and data.get("animation", 0) is None:
            del data["animation"]  # a scene without animation dumps (and hashes) as before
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
                    errors.append(
                        f"{path}.material: unknown material {mat!r} (not a key of materials)"
                        + _did_you_mean(mat, self.materials)
                    )
                return  # a named material's own fields are checked once, under materials
            if isinstance(mat, MaterialBase) and mat.texture is not None:
                if mat.texture.image not in self.textures:
                    errors.append(
                        f"{path}.material.texture.image: unknown texture {mat.texture.image!r}"
                        + _did_you_mean(mat.texture.image, self.textures)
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
                errors.append(
                    f"materials.{name}.texture.image: unknown texture {m.texture.image!r}"
                    + _did_you_mean(m.texture.image, self.textures)
                )
        walk(self.objects, "objects", _IDENTITY)
        errors += check_names(self)
        if not errors:
            errors += check_tracks(self)
        if errors:
            raise SceneReferenceError(errors)
        return self


def _did_you_mean(name: str, names: Any) -> str:
    """ "; did you mean 'red'?" for the closest of ``names``, as unknown keys get (parse.py)."""
    import difflib

    close = difflib.get_close_matches(name, sorted(names), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


class SceneReferenceError(ValueError):
    """Cross-reference errors found after the structure validated; each names its path."""

    def __init__(self, errors: list[str]):
        self.errors = errors
        super().__init__("; ".join(errors))
