"""Brown CSCI 1230 JSON scenefiles -> Tessera scenes (format version 1).

The course's ray tracer reads JSON scenefiles (``globalData``, ``cameraData``,
``groups``, ``templateGroups``); ``../shared/conformance/cs1230/README.md``
records how its reference images were rendered.  :func:`convert_cs1230` turns
such a file into a Tessera scene dict with the same image, and refuses, with a
:class:`~tessera.errors.SceneError` naming the field (``groups[0].primitives[2].type``),
everything Tessera cannot reproduce.  ``docs/cs1230.md`` is the user's manual.

How each part of the course format maps:

* ``globalData``: ``ambientCoeff``/``diffuseCoeff``/``specularCoeff`` become
  ``coefficients`` ka/kd/ks.  The course weights the reflected ray by
  ks * O_r and the refracted ray by kt * O_t (kt = ``transparentCoeff``,
  default 0); Tessera weights them by O_r and O_t, so ks is folded into each
  ``reflective`` and kt into each ``transparent``.  I_a = [1, 1, 1].
* ``cameraData``: ``position`` -> eye, ``look`` (a direction) or ``focus``
  (a point) -> look_at, ``up``, ``heightAngle`` (vertical field of view,
  degrees) -> fov_y.  A non-zero ``aperture`` asks for depth of field, which
  Tessera does not have: refused, unless a course stage is stated, because
  the course's own ray tracer ignores ``aperture`` and ``focalLength`` (its
  images are pinhole images, some of its scenefiles still carry them).
* groups: ``translate``, ``rotate`` [x, y, z, degrees], ``scale``, ``matrix``
  (rows) compose as M = T * R * S * Matrix whatever their order in the file
  (the course parser reads them in that fixed order); a group's matrix applies
  after its children's.  A child group whose ``name`` is the name of a
  template group *is* that template (the course parser then ignores the
  group's other keys; so do we).  A template can use the templates listed
  before it (and, like the course, not itself: that would never end).
* ``lights`` sit in groups and are carried to the world by the group's matrix:
  a point or spot light is at M * (0, 0, 0, 1), a direction d becomes M * d.
* primitives are the course's unit shapes: cube [-0.5, 0.5]^3, sphere of
  radius 0.5, cylinder of radius 0.5 for y in [-0.5, 0.5] and a cone with its
  base (radius 0.5) at y = -0.5 and apex at y = 0.5, both capped.  Meshes and
  the other shapes some course versions know (torus, octahedron, capsule, ...)
  are refused.
* materials: the course starts from an all-zero material with diffuse
  [1, 1, 1]: ambient, specular, reflective, transparent, shininess and blend
  default to 0 (Tessera's own defaults differ, so every value is written out).
* textures: ``textureFile`` is relative to the scene file's *grandparent*
  folder (the course parser resolves it against
  ``parent_path().parent_path()``), repeated ``textureU`` x ``textureV`` times,
  mixed into the diffuse colour by ``blend``; nearest-texel lookup.
* the image: 1024 x 768, background black, one sample per pixel, 8-bit output
  as the clamped linear value (``image.encoding = "linear"``), and the stage's
  settings (:data:`STAGES`).
"""

from __future__ import annotations

import base64
import math
import posixpath
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ...errors import FieldError, SceneError
from ...scene.model import PARALLEL_TOLERANCE, SINGULAR_TOLERANCE
from ...shapes import SHAPES
from .settings import PRESETS, CourseSettings

Stage = Literal["intersect", "illuminate"]

#: The render settings of each course stage (README of the conformance data), from the
#: presets of :mod:`.settings`: ``lights`` is the set of light types the stage's ray tracer
#: rendered.
STAGES: dict[str, dict[str, Any]] = {
    name: {
        "lights": p.lights,
        "shadows": p.shadows,
        "max_depth": p.max_depth,
        "clamp_bounces": p.clamp_bounces,
        "textures": p.textures,
    }
    for name, p in PRESETS.items()
}
DEFAULT_STAGE: Stage = "illuminate"
DEFAULT_WIDTH = 1024
DEFAULT_HEIGHT = 768

#: Primitive types of the course format (all versions) that Tessera cannot render.
UNSUPPORTED_PRIMITIVES = {
    "torus": "the torus is not supported",
    "octahedron": "the octahedron is not supported",
    "capsule": "the capsule is not supported",
    "deathstar": "the deathstar is not supported",
    "rectangle": "the rectangle is not supported",
    "mandelbrot": "the mandelbulb is not supported",
}

#: The course's unit primitives as Tessera shapes (object space, before the transform).
#: Each shape of the registry declares the course primitive it stands for (``course_name``,
#: ``course_unit`` in tessera/shapes/<shape>.py).
UNIT_SHAPES: dict[str, dict[str, Any]] = {
    s.course_name: s.course_unit for s in SHAPES if s.course_name is not None and s.course_unit is not None
}

# Keys each object of the format may carry (from the course's parser).
_ROOT_KEYS = {"name", "globalData", "cameraData", "groups", "templateGroups"}
_GLOBAL_KEYS = {"ambientCoeff", "diffuseCoeff", "specularCoeff", "transparentCoeff"}
_CAMERA_KEYS = {"position", "up", "heightAngle", "look", "focus", "aperture", "focalLength"}
_GROUP_KEYS = {"name", "translate", "rotate", "scale", "matrix", "lights", "primitives", "groups"}
_LIGHT_KEYS = {"name", "type", "color", "attenuationCoeff", "direction", "penumbra", "angle"}
_AREA_LIGHT_KEYS = {"width", "height", "intensity"}
_PRIMITIVE_KEYS = {
    "type", "meshFile", "ambient", "diffuse", "specular", "reflective", "transparent",
    "shininess", "ior", "blend", "textureFile", "textureU", "textureV",
    "bumpMapFile", "bumpMapU", "bumpMapV",
}  # fmt: skip

# Guard against exponential template expansion (a template used twice by the
# next one, ten levels deep, is 1024 copies; thirty levels would be a billion). Templates
# without lights expand once and are shared, so the work is that of the distinct
# templates; this bounds the size of the result (groups, lights and primitives counted),
# which the renderer's memory budget bounds again when it compiles.
MAX_PRIMITIVES = 64_000_000


def is_cs1230(data: Any) -> bool:
    """True when ``data`` is a CS1230 scenefile: a dict with ``globalData`` or ``cameraData``.

    A Tessera scene can have neither key (unknown keys are an error there), so
    the test cannot mistake one format for the other.
    """
    return isinstance(data, dict) and ("globalData" in data or "cameraData" in data)


def texture_root(scene_file: str | Path) -> Path:
    """The folder the course resolves a scene file's ``textureFile`` paths against: its grandparent."""
    return Path(scene_file).resolve().parent.parent


# --------------------------------------------------------------------------- errors and values


class _Errors:
    """Collects every problem found, so one SceneError can name them all."""

    def __init__(self) -> None:
        self.items: list[FieldError] = []

    def add(self, path: str, message: str) -> None:
        self.items.append(FieldError(path, message))

    def raise_if_any(self) -> None:
        if self.items:
            raise SceneError(self.items)


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _number(
    obj: dict, key: str, path: str, err: _Errors, check: Callable[[float], str | None] | None = None
) -> float | None:
    """``obj[key]`` as a finite float, or None (with an error) when it is not one."""
    v = obj[key]
    p = _join(path, key)
    if not _is_number(v):
        err.add(p, "must be a finite number")
        return None
    v = float(v)
    if check is not None and (problem := check(v)) is not None:
        err.add(p, problem)
        return None
    return v


def _vector(obj: dict, key: str, path: str, err: _Errors, n: int = 3) -> list[float] | None:
    """``obj[key]`` as a list of ``n`` finite floats, or None (with an error)."""
    v = obj[key]
    p = _join(path, key)
    if not isinstance(v, list) or len(v) != n:
        err.add(p, f"must be an array of {n} numbers")
        return None
    bad = [i for i, c in enumerate(v) if not _is_number(c)]
    if bad:
        err.add(_join(p, bad[0]), "must be a finite number")
        return None
    return [float(c) for c in v]


def _color(obj: dict, key: str, path: str, err: _Errors) -> list[float] | None:
    c = _vector(obj, key, path, err)
    if c is not None and any(x < 0 for x in c):
        err.add(_join(path, key), "colour channels must be >= 0")
        return None
    return c


def _nonzero(v: list[float] | None, path: str, err: _Errors, what: str) -> list[float] | None:
    if v is not None and not any(v):
        err.add(path, f"{what} must be a non-zero vector")
        return None
    return v


def _check_keys(obj: dict, allowed: set[str], path: str, what: str, err: _Errors) -> None:
    for k in obj:
        if k not in allowed:
            err.add(_join(path, k), f"unknown key on a {what} (not part of the CS1230 format)")


def _object(v: Any, path: str, err: _Errors, what: str) -> dict | None:
    if not isinstance(v, dict):
        err.add(path, f"a {what} must be a JSON object")
        return None
    return v


def _array(obj: dict, key: str, path: str, err: _Errors) -> list:
    v = obj.get(key, [])
    if not isinstance(v, list):
        err.add(_join(path, key), "must be an array")
        return []
    return v


# --------------------------------------------------------------------------- transforms


def _rotation(axis: list[float], degrees: float) -> np.ndarray:
    """4x4 right-handed rotation about ``axis`` (normalised) by ``degrees``."""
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


def _group_transform(g: dict, path: str, err: _Errors) -> tuple[list[dict], np.ndarray]:
    """A group's Tessera transform list and matrix: M = T * R * S * Matrix (fixed order)."""
    ops: list[dict] = []  # Tessera order: the first listed is applied first
    m = np.eye(4)
    if "matrix" in g:
        p = _join(path, "matrix")
        rows = g["matrix"]
        if not (
            isinstance(rows, list)
            and len(rows) == 4
            and all(isinstance(r, list) and len(r) == 4 for r in rows)
        ):
            err.add(p, "must be 4 rows of 4 numbers")
        elif not all(_is_number(c) for r in rows for c in r):
            err.add(p, "must contain only finite numbers")
        else:
            mat = np.asarray(rows, dtype=np.float64)
            if tuple(mat[3]) != (0.0, 0.0, 0.0, 1.0):
                err.add(
                    _join(p, 3),
                    "the last row must be [0, 0, 0, 1] (projective matrices are not supported)",
                )
            elif _singular(mat):
                err.add(p, "the matrix is singular or near-singular")
            else:
                ops.append({"matrix": mat.tolist()})
                m = mat @ m
    if "scale" in g:
        s = _vector(g, "scale", path, err)
        if s is not None and any(c == 0 for c in s):
            err.add(_join(path, "scale"), "scale must have no zero factor")
        elif s is not None:
            ops.append({"scale": s})
            m = np.diag([*s, 1.0]) @ m
    if "rotate" in g:
        r = _vector(g, "rotate", path, err, n=4)
        if r is not None and not any(r[:3]):
            err.add(
                _join(path, "rotate"), "the rotation axis (first three numbers) must be non-zero"
            )
        elif r is not None:
            ops.append({"rotate": {"axis": r[:3], "angle": r[3]}})
            m = _rotation(r[:3], r[3]) @ m
    if "translate" in g:
        t = _vector(g, "translate", path, err)
        if t is not None:
            ops.append({"translate": t})
            tm = np.eye(4)
            tm[:3, 3] = t
            m = tm @ m
    if ops and _singular(m):
        err.add(path, "the group's transform is singular or near-singular")
    return ops, m


# --------------------------------------------------------------------------- the tree


@dataclass
class _Node:
    """One parsed course group (or template group), before template expansion."""

    path: str
    ops: list[dict]
    matrix: np.ndarray
    lights: list[tuple[str, dict]] = field(default_factory=list)  # (path, light in group space)
    primitives: list[dict] = field(default_factory=list)  # Tessera shapes with inline materials
    children: list[_Node] = field(default_factory=list)
    template: str | None = None  # set on template groups


@dataclass
class _Context:
    """What primitives and lights need while the tree is parsed."""

    err: _Errors
    kd: float
    ks: float
    kt: float
    stage: dict[str, Any]
    textures: dict[str, dict]  # Tessera top-level textures, by name
    texture_names: dict[str, str]  # resolved source -> name
    # (textureFile, its JSON path) -> the Tessera texture entry, None when invalid
    resolve_texture: Callable[[str, str], dict | None]
    # (meshFile, its JSON path) -> the Tessera mesh keys (file or inline data), None when invalid
    resolve_mesh: Callable[[str, str], dict | None] | None = None
    # Expanded subtrees without lights, by node: (objects, nodes counted). A template used
    # many times expands once and its instances share the same group objects (a DAG), so
    # the converted scene's size is that of the distinct templates, not of the expansion.
    expanded: dict[int, tuple[list[dict], int]] = field(default_factory=dict)
    lit: dict[int, bool] = field(default_factory=dict)  # node -> its subtree has lights
    templates: dict[str, _Node] = field(default_factory=dict)
    settings: CourseSettings | None = None


def _parse_group(g: dict, path: str, ctx: _Context, node: _Node | None = None) -> _Node:
    """Parse one group object (its transform, lights, primitives and child groups)."""
    err = ctx.err
    _check_keys(g, _GROUP_KEYS, path, "template group" if node is not None else "group", err)
    if "name" in g and not isinstance(g["name"], str):
        err.add(_join(path, "name"), "must be a string")
    ops, m = _group_transform(g, path, err)
    if node is None:
        node = _Node(path, ops, m)
    else:
        node.ops, node.matrix = ops, m
    for i, light in enumerate(_array(g, "lights", path, err)):
        lp = _join(_join(path, "lights"), i)
        obj = _object(light, lp, err, "light")
        if obj is not None:
            converted = _parse_light(obj, lp, ctx)
            if converted is not None:
                node.lights.append((lp, converted))
    for i, prim in enumerate(_array(g, "primitives", path, err)):
        pp = _join(_join(path, "primitives"), i)
        obj = _object(prim, pp, err, "primitive")
        if obj is not None:
            shape = _parse_primitive(obj, pp, ctx)
            if shape is not None:
                node.primitives.append(shape)
    for i, child in enumerate(_array(g, "groups", path, err)):
        cp = _join(_join(path, "groups"), i)
        obj = _object(child, cp, err, "group")
        if obj is None:
            continue
        name = obj.get("name")
        if isinstance(name, str) and name in ctx.templates:
            # The course parser: a group named after a template *is* that template
            # (its other keys are not read).
            node.children.append(ctx.templates[name])
            continue
        node.children.append(_parse_group(obj, cp, ctx))
    return node


def _parse_light(light: dict, path: str, ctx: _Context) -> dict | None:
    """A course light as a Tessera light in its group's space (None when invalid)."""
    err = ctx.err
    kind = light.get("type")
    if kind == "area":
        err.add(_join(path, "type"), "area lights are not supported")
        return None
    for k in light:
        if k in _AREA_LIGHT_KEYS:
            err.add(
                _join(path, k), "only area lights have this key, and area lights are not supported"
            )
        elif k not in _LIGHT_KEYS:
            err.add(_join(path, k), "unknown key on a light (not part of the CS1230 format)")
    if "type" not in light:
        err.add(_join(path, "type"), "required: directional, point or spot")
        return None
    if kind not in ("directional", "point", "spot"):
        err.add(_join(path, "type"), f"unknown light type {kind!r} (directional, point or spot)")
        return None
    if "name" in light and not isinstance(light["name"], str):
        err.add(_join(path, "name"), "must be a string")
    required = {
        "directional": ("color", "direction"),
        "point": ("color", "attenuationCoeff"),
        "spot": ("color", "direction", "attenuationCoeff", "angle", "penumbra"),
    }[kind]
    for k in required:
        if k not in light:
            err.add(_join(path, k), f"required on a {kind} light")
    if any(k not in light for k in required):
        return None
    not_applicable = {
        "directional": ("attenuationCoeff", "angle", "penumbra"),
        "point": ("direction", "angle", "penumbra"),
        "spot": (),
    }
    for k in not_applicable[kind]:
        if k in light:
            # The course parser reads only the keys of the light's type: say so rather than ignore.
            err.add(_join(path, k), f"does not apply to a {kind} light")
    out: dict[str, Any] = {"type": kind}
    color = _color(light, "color", path, err)
    ok = color is not None
    out["color"] = color
    if "direction" in required:
        d = _nonzero(
            _vector(light, "direction", path, err), _join(path, "direction"), err, "direction"
        )
        ok = ok and d is not None
        out["direction"] = d
    if "attenuationCoeff" in required:
        a = _vector(light, "attenuationCoeff", path, err)
        if a is not None and any(c < 0 for c in a):
            err.add(_join(path, "attenuationCoeff"), "attenuation coefficients must be >= 0")
            a = None
        ok = ok and a is not None
        out["attenuation"] = a
    if kind == "spot":
        angle = _number(
            light,
            "angle",
            path,
            err,
            lambda v: None if 0 < v <= 90 else "must be in (0, 90] degrees",
        )
        penumbra = _number(
            light, "penumbra", path, err, lambda v: None if v >= 0 else "must be >= 0 degrees"
        )
        if angle is not None and penumbra is not None and penumbra > angle:
            err.add(_join(path, "penumbra"), "must be <= angle")
            penumbra = None
        ok = ok and angle is not None and penumbra is not None
        out["angle"], out["penumbra"] = angle, penumbra
    return out if ok else None


def _parse_primitive(prim: dict, path: str, ctx: _Context) -> dict | None:
    """A course primitive as a Tessera unit shape with an inline material (None when invalid)."""
    err = ctx.err
    _check_keys(prim, _PRIMITIVE_KEYS, path, "primitive", err)
    kind = prim.get("type")
    tp = _join(path, "type")
    if "type" not in prim:
        err.add(tp, "required: cube, sphere, cylinder or cone")
        return None
    if not isinstance(kind, str):
        err.add(tp, "must be a string")
        return None
    if kind in UNSUPPORTED_PRIMITIVES:
        err.add(
            tp, UNSUPPORTED_PRIMITIVES[kind] + " (Tessera renders cube, sphere, cylinder and cone)"
        )
        return None
    if kind not in UNIT_SHAPES and kind != "mesh":
        err.add(tp, f"unknown primitive type {kind!r} (cube, sphere, cylinder, cone or mesh)")
        return None
    mesh_keys: dict | None = None
    if kind == "mesh":
        mp = _join(path, "meshFile")
        file = prim.get("meshFile")
        if not isinstance(file, str) or not file:
            err.add(mp, "required for a mesh: a non-empty path relative to the scene file's grandparent folder")
            return None
        mesh_keys = ctx.resolve_mesh(file, mp) if ctx.resolve_mesh is not None else None
        if mesh_keys is None:
            return None
    if "bumpMapFile" in prim:
        err.add(_join(path, "bumpMapFile"), "bump mapping is not supported")

    # The course's material starts all zero with diffuse [1, 1, 1].
    mat: dict[str, Any] = {
        "diffuse": [ctx.kd, ctx.kd, ctx.kd],
        "ambient": [0.0, 0.0, 0.0],
        "specular": [0.0, 0.0, 0.0],
        "shininess": 0.0,
        "reflective": [0.0, 0.0, 0.0],
        "transparent": [0.0, 0.0, 0.0],
    }
    ok = True
    for key in ("ambient", "specular"):
        if key in prim:
            c = _color(prim, key, path, err)
            ok = ok and c is not None
            mat[key] = c
    # The course weights the untextured diffuse colour by kd, the texel not
    # (kd is folded into O_d and the scene's kd is 1); reflected rays by
    # ks * O_r, refracted ones by kt * O_t.
    for key, k in (("diffuse", ctx.kd), ("reflective", ctx.ks), ("transparent", ctx.kt)):
        if key in prim:
            c = _color(prim, key, path, err)
            ok = ok and c is not None
            mat[key] = [k * x for x in c] if c is not None else None
    if "shininess" in prim:
        n = _number(prim, "shininess", path, err, lambda v: None if v >= 0 else "must be >= 0")
        ok = ok and n is not None
        mat["shininess"] = n
    if "ior" in prim:
        ior = _number(prim, "ior", path, err, lambda v: None if v > 0 else "must be > 0")
        ok = ok and ior is not None
        mat["ior"] = ior
    blend = 0.0
    if "blend" in prim:
        b = _number(
            prim, "blend", path, err, lambda v: None if 0 <= v <= 1 else "must be in [0, 1]"
        )
        ok = ok and b is not None
        blend = b if b is not None else 0.0
    repeat = [1.0, 1.0]
    for i, key in enumerate(("textureU", "textureV")):
        if key in prim:
            r = _number(prim, key, path, err, lambda v: None if v > 0 else "must be > 0")
            ok = ok and r is not None
            repeat[i] = r if r is not None else 1.0
    if "textureFile" in prim and ctx.stage["textures"]:
        fp = _join(path, "textureFile")
        if not isinstance(prim["textureFile"], str) or not prim["textureFile"]:
            err.add(
                fp,
                "must be a non-empty string (a path relative to the scene file's grandparent folder)",
            )
            ok = False
        else:
            name = _texture(prim["textureFile"], fp, ctx)
            ok = ok and name is not None
            filt = ctx.settings.texture_filter if ctx.settings is not None else "nearest"
            mat["texture"] = {"image": name, "repeat": repeat, "blend": blend, "filter": filt}
    if not ok:
        return None
    if ctx.settings is not None:  # the course's reflection / refraction switches
        if not ctx.settings.reflection:
            mat["reflective"] = [0.0, 0.0, 0.0]
        if not ctx.settings.refraction:
            mat["transparent"] = [0.0, 0.0, 0.0]
    shape = {"type": "mesh", **mesh_keys} if mesh_keys is not None else dict(UNIT_SHAPES[kind])
    shape["material"] = mat
    return shape


def _texture(file: str, path: str, ctx: _Context) -> str | None:
    """Register the texture of a ``textureFile`` and return its name in ``textures``."""
    key = file.replace("\\", "/")
    if key in ctx.texture_names:
        return ctx.texture_names[key]
    entry = ctx.resolve_texture(file, path)
    if entry is None:
        return None
    name = posixpath.normpath(key)
    ctx.textures[name] = entry
    ctx.texture_names[key] = name
    return name


# --------------------------------------------------------------------------- expansion


def _expand(
    node: _Node,
    parent: np.ndarray,
    ctx: _Context,
    out_lights: list[dict],
    active: set[int],
    count: list[int],
    limit: int = MAX_PRIMITIVES,
) -> list[dict]:
    """Tessera objects for ``node`` (lights go to ``out_lights`` in world space).

    ``count[0]`` counts every node visited, light and primitive as it expands (so a
    template that holds nothing, used twice per level, is bounded too); past
    ``limit`` the expansion stops."""
    if not _has_lights(node, ctx):
        hit = ctx.expanded.get(id(node))
        if hit is not None:
            count[0] += hit[1]
            return hit[0] if count[0] <= limit else []
    start = count[0]
    out = _expand_node(node, parent, ctx, out_lights, active, count, limit)
    if not _has_lights(node, ctx) and count[0] <= limit:
        ctx.expanded[id(node)] = (out, count[0] - start)
    return out


def _has_lights(node: _Node, ctx: _Context, depth: int = 0) -> bool:
    """Whether ``node``'s subtree holds a light (lights are placed in world space, so such a
    subtree expands per instance). Cycles count as lit (never cached; reported elsewhere)."""
    got = ctx.lit.get(id(node))
    if got is None:
        ctx.lit[id(node)] = True  # while being decided: a cycle is "lit"
        got = bool(node.lights) or depth > 512 or any(
            _has_lights(c, ctx, depth + 1) for c in node.children
        )
        ctx.lit[id(node)] = got
    return got


def _expand_node(
    node: _Node,
    parent: np.ndarray,
    ctx: _Context,
    out_lights: list[dict],
    active: set[int],
    count: list[int],
    limit: int,
) -> list[dict]:
    count[0] += 1
    if count[0] > limit:
        return []
    if id(node) in active:
        ctx.err.add(
            node.path,
            f"template group {node.template!r} uses itself (the course parser would never finish)",
        )
        return []
    active.add(id(node))
    world = parent @ node.matrix
    for lp, light in node.lights:
        count[0] += 1
        if count[0] > limit:
            break
        if light["type"] not in ctx.stage["lights"]:
            continue
        w = dict(light)
        if "direction" in w:
            d = world[:3, :3] @ np.asarray(w["direction"], dtype=np.float64)
            if np.linalg.norm(d) <= PARALLEL_TOLERANCE * np.linalg.norm(w["direction"]):
                ctx.err.add(
                    _join(lp, "direction"), "the group's transform maps the direction to zero"
                )
                continue
            w["direction"] = d.tolist()
        if light["type"] in ("point", "spot"):
            w["position"] = world[:3, 3].tolist()
        out_lights.append(w)
    children: list[dict] = []
    for shape in node.primitives:
        count[0] += 1
        children.append(shape)
    for child in node.children:
        if count[0] > limit:
            break
        children.extend(_expand(child, world, ctx, out_lights, active, count, limit))
    active.discard(id(node))
    if count[0] > limit:
        return []
    if not node.ops:
        return children
    if not children:
        return []
    return [{"type": "group", "transform": node.ops, "children": children}]


# --------------------------------------------------------------------------- entry point


def convert_cs1230(
    data: dict,
    *,
    stage: Stage | None = None,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    base_dir: str | Path | None = None,
    embed_textures: bool = False,
    relative_to: str | Path | None = None,
    max_expanded: int | None = None,
    settings: CourseSettings | None = None,
) -> dict:
    """Convert a CS1230 scenefile (a parsed JSON dict) to a Tessera scene dict.

    ``stage`` picks the render settings of a course stage (:data:`STAGES`):
    ``"intersect"`` renders directional lights only, without shadows or
    reflection; ``"illuminate"`` (the default) every light, with shadows,
    recursion depth 4 and clamped bounces.  Stating a stage also means "render
    as the course's ray tracer did", which ignores the camera's ``aperture``
    and ``focalLength``; without a stage a non-zero aperture is refused.

    ``base_dir`` is the directory holding the scene file: the course resolves
    ``textureFile`` against its parent (:func:`texture_root`).  Without it,
    texture paths are written as they are in the file (for a server that
    resolves them in its texture folder).  ``embed_textures`` reads each
    texture (``base_dir`` required) and embeds its bytes as base64, so the
    scene stands alone.  Otherwise ``relative_to`` (default: the texture root)
    is the folder the written paths are relative to, i.e. the folder the
    Tessera scene will be rendered from; a texture outside it is an error.

    ``settings`` (:class:`~tessera.formats.cs1230.settings.CourseSettings`, which wins over
    ``stage``) are the course's switches: a stage preset with changes (shadows,
    reflection, refraction, textures and their filter, transmission rule, samples, depth
    of field, depth).  Giving settings states the stage as giving ``stage`` does.

    Raises :class:`~tessera.errors.SceneError` listing every problem, each
    with the JSON path of the course field (``groups[0].primitives[2].type``).
    """
    err = _Errors()
    if not isinstance(data, dict):
        raise SceneError([FieldError("", "a CS1230 scenefile must be a JSON object")])
    if stage is not None and stage not in STAGES:
        raise SceneError(
            [FieldError("stage", f"unknown stage {stage!r} (intersect or illuminate)")]
        )
    if embed_textures and base_dir is None:
        raise ValueError("embed_textures needs base_dir (the directory of the scene file)")
    stage_given = stage is not None or settings is not None
    if settings is None:
        settings = PRESETS[stage or DEFAULT_STAGE]
    stage_view = {"lights": settings.lights, "textures": settings.textures}

    _check_keys(data, _ROOT_KEYS, "", "scenefile", err)
    for key in ("globalData", "cameraData"):
        if key not in data:
            err.add(key, "required")
    err.raise_if_any()

    # globalData ----------------------------------------------------------
    gd = _object(data["globalData"], "globalData", err, "globalData")
    ka = kd = ks = kt = 0.0
    if gd is not None:
        _check_keys(gd, _GLOBAL_KEYS, "globalData", "globalData object", err)
        nonneg: Callable[[float], str | None] = lambda v: None if v >= 0 else "must be >= 0"  # noqa: E731
        for key in ("ambientCoeff", "diffuseCoeff", "specularCoeff"):
            if key not in gd:
                err.add(_join("globalData", key), "required")
        vals = {k: _number(gd, k, "globalData", err, nonneg) for k in _GLOBAL_KEYS if k in gd}
        ka = vals.get("ambientCoeff") or 0.0
        kd = vals.get("diffuseCoeff") or 0.0
        ks = vals.get("specularCoeff") or 0.0
        kt = vals.get("transparentCoeff") or 0.0

    # cameraData ----------------------------------------------------------
    camera = _camera(
        data["cameraData"], err, stage_given=stage_given, lens=settings.depth_of_field
    )

    # textures ------------------------------------------------------------
    textures: dict[str, dict] = {}
    resolve = _texture_resolver(base_dir, embed_textures, relative_to, err)

    ctx = _Context(err, kd, ks, kt, stage_view, textures, {}, resolve,
                   _mesh_resolver(base_dir, err), settings=settings)

    # templateGroups: parsed in order; each sees the ones before it -------
    for i, t in enumerate(_array(data, "templateGroups", "", err)):
        tp = _join("templateGroups", i)
        obj = _object(t, tp, err, "template group")
        if obj is None:
            continue
        name = obj.get("name")
        if not isinstance(name, str):
            err.add(
                _join(tp, "name"), "required: a template group is referenced by its name (a string)"
            )
            continue
        if name in ctx.templates:
            err.add(_join(tp, "name"), f"duplicate template name {name!r}")
            continue
        node = _Node(tp, [], np.eye(4), template=name)
        ctx.templates[name] = node  # registered first, as the course does (so it can see itself)
        _parse_group(obj, tp, ctx, node)

    # the root's groups ---------------------------------------------------
    root = _Node("", [], np.eye(4))
    for i, g in enumerate(_array(data, "groups", "", err)):
        gp = _join("groups", i)
        obj = _object(g, gp, err, "group")
        if obj is None:
            continue
        name = obj.get("name")
        if isinstance(name, str) and name in ctx.templates:
            root.children.append(ctx.templates[name])
        else:
            root.children.append(_parse_group(obj, gp, ctx))
    err.raise_if_any()

    lights: list[dict] = []
    count = [0]
    # max_expanded (the server: its object + light limits) bounds nodes, lights and
    # primitives counted together as templates expand.
    limit = MAX_PRIMITIVES if max_expanded is None else min(MAX_PRIMITIVES, max_expanded)
    objects = _expand(root, np.eye(4), ctx, lights, set(), count, limit)
    if count[0] > limit:
        err.add(
            "templateGroups",
            f"the scene expands to more than {limit} groups, lights and primitives",
        )
    err.raise_if_any()

    scene: dict[str, Any] = {
        "version": 1,
        "camera": camera,
        "image": {
            "width": width,
            "height": height,
            "samples": settings.samples,
            "max_depth": settings.max_depth,
            "background": [0.0, 0.0, 0.0],
            "shadows": settings.shadows,
            "clamp_bounces": settings.clamp_bounces,
            "encoding": "linear",
        },
        "ambient": [1.0, 1.0, 1.0],
        "coefficients": {"ka": ka, "kd": 1.0, "ks": ks},  # kd is in each diffuse colour
        "lights": lights,
        "objects": objects,
    }
    if math.isqrt(settings.samples) ** 2 != settings.samples:
        scene["image"]["sampling"] = "stratified"
    if settings.transmission != "spec" and settings.refraction and kt > 0:
        scene["image"]["transmission"] = settings.transmission
    if textures:
        scene["textures"] = textures
    return scene


def _camera(cd: Any, err: _Errors, *, stage_given: bool, lens: bool = False) -> dict:
    """The Tessera camera of a ``cameraData`` object."""
    cam: dict[str, Any] = {}
    obj = _object(cd, "cameraData", err, "cameraData")
    if obj is None:
        return cam
    _check_keys(obj, _CAMERA_KEYS, "cameraData", "cameraData object", err)
    for key in ("position", "up", "heightAngle"):
        if key not in obj:
            err.add(_join("cameraData", key), "required")
    if "look" in obj and "focus" in obj:
        err.add("cameraData", "give either look (a direction) or focus (a point), not both")
    elif "look" not in obj and "focus" not in obj:
        err.add("cameraData", "one of look (a direction) or focus (a point) is required")
    pos = _vector(obj, "position", "cameraData", err) if "position" in obj else None
    up = _vector(obj, "up", "cameraData", err) if "up" in obj else None
    up = _nonzero(up, "cameraData.up", err, "up")
    if "heightAngle" in obj:
        fov = _number(
            obj,
            "heightAngle",
            "cameraData",
            err,
            lambda v: None if 0 < v < 180 else "must be in (0, 180) degrees",
        )
        if fov is not None:
            cam["fov_y"] = fov
    target = None
    if pos is not None:
        cam["eye"] = pos
        if "look" in obj and "focus" not in obj:
            look = _nonzero(_vector(obj, "look", "cameraData", err), "cameraData.look", err, "look")
            if look is not None:
                target = [p + d for p, d in zip(pos, look, strict=True)]
                if target == pos:  # a look vector lost against a huge position
                    err.add(
                        "cameraData.look", "too small to give a view direction at this position"
                    )
                    target = None
        elif "focus" in obj and "look" not in obj:
            target = _vector(obj, "focus", "cameraData", err)
            if target is not None and target == pos:
                err.add("cameraData.focus", "must differ from position")
                target = None
    if target is not None:
        cam["look_at"] = target
        if up is not None:
            w = np.subtract(target, pos)
            if np.linalg.norm(np.cross(w, up)) <= PARALLEL_TOLERANCE * np.linalg.norm(
                w
            ) * np.linalg.norm(up):
                err.add("cameraData.up", "must not be parallel to the view direction")
    if up is not None:
        cam["up"] = up
    for key in ("aperture", "focalLength"):
        if key in obj:
            _number(obj, key, "cameraData", err, lambda v: None if v >= 0 else "must be >= 0")
    aperture = obj.get("aperture", 0)
    if _is_number(aperture) and aperture > 0 and lens:
        # depth of field on: the course's aperture is the thin lens's radius, its
        # focalLength the distance to the plane in focus (default: to the look-at point).
        cam["aperture"] = float(aperture)
        focal = obj.get("focalLength")
        if _is_number(focal) and focal > 0:
            cam["focal_distance"] = float(focal)
    elif _is_number(aperture) and aperture > 0 and not stage_given:
        err.add(
            "cameraData.aperture",
            "a lens (aperture > 0) without a stated course stage: the course's ray tracer "
            "renders it as a pinhole unless its depth-of-field switch is on; state the stage "
            "(e.g. --stage illuminate) for a pinhole, or --course-settings depth-of-field=on "
            "for the thin lens",
        )
    return cam


def _mesh_resolver(base_dir: str | Path | None, err: _Errors) -> Callable[[str, str], dict | None]:
    """How a ``meshFile`` becomes Tessera mesh keys. Like ``textureFile`` it is relative to
    the scene file's grandparent folder; with the scene file's folder known the mesh is read
    (``scene/meshio.py``) and embedded inline (vertices, faces, and normals and uvs where the
    file has them), so the converted scene renders from anywhere, as embedded textures do;
    without it the path is passed on as written (a server resolves it in its asset folder)."""
    root = Path(base_dir).resolve().parent if base_dir is not None else None

    def resolve(file: str, path: str) -> dict | None:
        p = file.replace("\\", "/")
        if root is None:
            if p.startswith("/") or (len(p) > 1 and p[1] == ":") or ".." in p.split("/"):
                err.add(path, "an absolute path or one with '..' cannot be passed on")
                return None
            return {"file": posixpath.normpath(p)}
        from ...errors import SceneError
        from ...scene.meshio import load_mesh_file

        src = (root / p).resolve()
        if not src.is_file():
            err.add(path, f"mesh file not found: {p} (meshFile is relative to the scene file's grandparent folder)")
            return None
        try:
            md = load_mesh_file(src, path)
        except SceneError as e:
            for fe in e.errors:
                err.add(fe.path, fe.message)
            return None
        out: dict[str, Any] = {"vertices": md.vertices.tolist(), "faces": md.faces.tolist()}
        if md.normals is not None:
            out["normals"] = md.normals.tolist()
        if md.uvs is not None:
            out["uvs"] = md.uvs.tolist()
        return out

    return resolve


FILE_PREFIX = "file:"
#: The fallback folder of a texture, under the texture root (the scene's grandparent).
FALLBACK_FOLDER = "textures"


def _strip_file_prefix(file: str) -> str:
    """``file:x`` (and ``file://x``) is ``x``: the course writes some paths as file URLs."""
    p = file.replace("\\", "/")
    if p.lower().startswith(FILE_PREFIX):
        p = p[len(FILE_PREFIX) :]
        if p.startswith("//"):
            p = p[2:]
    return p


def _escapes(p: str) -> bool:
    return p.startswith("/") or (len(p) > 1 and p[1] == ":") or ".." in p.split("/")


def _texture_resolver(
    base_dir: str | Path | None, embed: bool, relative_to: str | Path | None, err: _Errors
) -> Callable[[str, str], dict | None]:
    """How a ``textureFile`` becomes a Tessera ``textures`` entry (see :func:`convert_cs1230`).

    A ``file:`` prefix is dropped. When the path does not name a file (or, passed on without
    the scene's folder, is a ``file:`` path that is absolute or has '..'), the fallback is the
    file of the same name in the stage's ``textures/`` folder: ``<texture root>/textures/``,
    else ``textures/`` of a folder just below the texture root (sorted; without the scene's
    folder: ``textures/<name>`` as written). Only the last component of the path is used
    and symbolic links are not followed, so the fallback never leaves the texture root. The course's
    ``file:src/../../../image_source/marsTexture.png`` names a folder its repository does
    not have; the file is ``<stage>/optional/textures/marsTexture.png``."""
    root = Path(base_dir).resolve().parent if base_dir is not None else None
    rel_base = Path(relative_to).resolve() if relative_to is not None else root

    def fallback_name(p: str) -> str | None:
        name = posixpath.basename(p)
        return name if name and name not in (".", "..") and "\x00" not in name else None

    def fallback(name: str | None) -> Path | None:
        """``<root>/textures/<name>``, else ``<root>/<folder>/textures/<name>`` for the
        folders just below the root in sorted order (the extra-credit scenes' root is the
        stage folder, whose textures are in ``optional/textures/``); never outside root."""
        if name is None or root is None:
            return None
        folders = [root / FALLBACK_FOLDER] + sorted(
            d / FALLBACK_FOLDER for d in root.iterdir() if d.is_dir() and not d.is_symlink()
        )
        for folder in folders:
            cand = folder / name
            if cand.is_file() and not cand.is_symlink():
                return cand.resolve()
        return None

    def as_written(file: str, path: str) -> dict | None:
        p = _strip_file_prefix(file)
        if _escapes(p):
            name = fallback_name(p)
            if name is not None and p != file.replace("\\", "/"):  # file: paths fall back
                return {"path": f"{FALLBACK_FOLDER}/{name}"}
            err.add(
                path,
                "an absolute path or one with '..' cannot be passed on; embed the texture instead (--embed-textures)",
            )
            return None
        return {"path": posixpath.normpath(p)}

    def resolve(file: str, path: str) -> dict | None:
        if root is None:
            return as_written(file, path)
        p = _strip_file_prefix(file)
        src = (root / p).resolve()
        if not src.is_file():
            alt = fallback(fallback_name(p))
            if alt is None:
                err.add(
                    path,
                    f"texture file not found: {src} (textureFile is relative to the scene file's "
                    f"grandparent folder {root}; nor is a file of that name in {root}/textures/ "
                    f"or {root}/*/textures/)",
                )
                return None
            src = alt
        if embed:
            return {"data": base64.b64encode(src.read_bytes()).decode("ascii")}
        assert rel_base is not None
        try:
            rel = src.relative_to(rel_base)
        except ValueError:
            err.add(
                path,
                f"texture {src} is outside {rel_base}, the folder the Tessera scene's paths are relative to; embed the texture instead (--embed-textures)",
            )
            return None
        return {"path": rel.as_posix()}

    return resolve
