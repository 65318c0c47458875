"""Brown CSCI 1230 JSON scenefiles -> Tessera scenes (format version 1).

The course's ray tracer reads JSON scenefiles (``globalData``, ``cameraData``,
``groups``, ``templateGroups``); ``../shared/conformance/cs1230/README.md``
records how its reference images were rendered.  :func:`convert_cs1230` turns
such a file into a Tessera scene dict with the same image, and refuses, with a
:class:`~tessera.errors.SceneError` naming the field (``groups[0].primitives[2].type``),
everything Tessera cannot reproduce.  The file is validated first, by the model of the
format (:mod:`.model`: its keys, types and rules); the conversion below works on that
model and finds the files it names through :mod:`.assets`.  ``docs/cs1230.md`` is the
user's manual.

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

import math
import posixpath
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ...errors import FieldError, SceneError
from ...scene.model import PARALLEL_TOLERANCE
from ...shapes import SHAPES
from .assets import Resolver, mesh_resolver, texture_resolver
from .detect import is_cs1230  # noqa: F401  (re-exported: importer.is_cs1230 as before)
from .model import MESH, CameraData, Group, Light, Primitive, Scenefile, validate_scenefile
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

#: The course's unit primitives as Tessera shapes (object space, before the transform).
#: Each shape of the registry declares the course primitive it stands for (``course_name``,
#: ``course_unit`` in tessera/shapes/<shape>.py).
UNIT_SHAPES: dict[str, dict[str, Any]] = {
    s.course_name: s.course_unit
    for s in SHAPES
    if s.course_name is not None and s.course_unit is not None
}

# Guard against exponential template expansion (a template used twice by the
# next one, ten levels deep, is 1024 copies; thirty levels would be a billion). Templates
# without lights expand once and are shared, so the work is that of the distinct
# templates; this bounds the size of the result (groups, lights and primitives counted),
# which the renderer's memory budget bounds again when it compiles.
MAX_PRIMITIVES = 64_000_000


# --------------------------------------------------------------------------- the tree


@dataclass
class _Node:
    """One course group (or template group) converted, before template expansion."""

    path: str
    ops: list[dict] = field(default_factory=list)
    matrix: np.ndarray = field(default_factory=lambda: np.eye(4))
    lights: list[tuple[str, dict]] = field(default_factory=list)  # (path, light in group space)
    primitives: list[dict] = field(default_factory=list)  # Tessera shapes with inline materials
    children: list[_Node] = field(default_factory=list)
    template: str | None = None  # set on template groups


@dataclass
class _Context:
    """What primitives and lights need while the tree is converted."""

    errors: list[FieldError]
    kd: float
    ks: float
    kt: float
    settings: CourseSettings
    textures: dict[str, dict]  # Tessera top-level textures, by name
    texture_names: dict[str, str]  # resolved source -> name
    # (textureFile, its JSON path) -> the Tessera texture entry, None when refused
    resolve_texture: Resolver
    # (meshFile, its JSON path) -> the Tessera mesh keys (file or inline data), None when refused
    resolve_mesh: Resolver
    # Expanded subtrees without lights, by node: (objects, nodes counted). A template used
    # many times expands once and its instances share the same group objects (a DAG), so
    # the converted scene's size is that of the distinct templates, not of the expansion.
    expanded: dict[int, tuple[list[dict], int]] = field(default_factory=dict)
    lit: dict[int, bool] = field(default_factory=dict)  # node -> its subtree has lights
    templates: dict[str, _Node] = field(default_factory=dict)  # registered so far, by name


def _tree(sf: Scenefile, ctx: _Context) -> _Node:
    """The root of the converted tree. ``templateGroups`` are converted in order, each
    registered before its body so that it sees the ones before it (and itself, which
    :func:`_expand_node` refuses), as the course's parser (and the model) read them."""
    for i, t in enumerate(sf.template_groups):
        path = f"templateGroups[{i}]"
        node = ctx.templates[t.name] = _Node(path, template=t.name)
        _convert_group(t, path, ctx, node)
    root = _Node("")
    for i, g in enumerate(sf.groups):
        root.children.append(_child(g, f"groups[{i}]", ctx))
    return root


def _child(g: Group, path: str, ctx: _Context) -> _Node:
    """A child group: the template it names (the course parser then reads nothing else of
    it; nor did validation), else a group of its own."""
    if g.name is not None and g.name in ctx.templates:
        return ctx.templates[g.name]
    return _convert_group(g, path, ctx, _Node(path))


def _convert_group(g: Group, path: str, ctx: _Context, node: _Node) -> _Node:
    """Fill ``node`` from one group (its transform, lights, primitives and child groups)."""
    node.ops, node.matrix = g.transform()
    for i, light in enumerate(g.lights):
        node.lights.append((f"{path}.lights[{i}]", _light(light)))
    for i, prim in enumerate(g.primitives):
        shape = _primitive(prim, f"{path}.primitives[{i}]", ctx)
        if shape is not None:
            node.primitives.append(shape)
    for i, child in enumerate(g.groups):
        node.children.append(_child(child, f"{path}.groups[{i}]", ctx))
    return node


def _light(light: Light) -> dict:
    """A course light as a Tessera light in its group's space."""
    out: dict[str, Any] = {"type": light.type, "color": light.color}
    if light.direction is not None:
        out["direction"] = light.direction
    if light.attenuation_coeff is not None:
        out["attenuation"] = light.attenuation_coeff
    if light.type == "spot":
        out["angle"], out["penumbra"] = light.angle, light.penumbra
    return out


def _weighted(color: list[float] | None, k: float, default: float) -> list[float]:
    """k times a course colour, or ``default`` per channel where the primitive has none."""
    return [k * x for x in color] if color is not None else [default] * 3


def _primitive(prim: Primitive, path: str, ctx: _Context) -> dict | None:
    """A course primitive as a Tessera unit shape with an inline material (None when a file
    it names cannot be found)."""
    mesh_keys: dict | None = None
    if prim.type == MESH:
        assert prim.mesh_file is not None  # the model requires it
        mesh_keys = ctx.resolve_mesh(prim.mesh_file, f"{path}.meshFile")
        if mesh_keys is None:
            return None
    # The course's material starts all zero with diffuse [1, 1, 1]. It weights the
    # untextured diffuse colour by kd, the texel not (kd is folded into O_d and the scene's
    # kd is 1); reflected rays by ks * O_r, refracted ones by kt * O_t.
    mat: dict[str, Any] = {
        "diffuse": _weighted(prim.diffuse, ctx.kd, ctx.kd),
        "ambient": prim.ambient if prim.ambient is not None else [0.0, 0.0, 0.0],
        "specular": prim.specular if prim.specular is not None else [0.0, 0.0, 0.0],
        "shininess": prim.shininess,
        "reflective": _weighted(prim.reflective, ctx.ks, 0.0),
        "transparent": _weighted(prim.transparent, ctx.kt, 0.0),
    }
    if prim.ior is not None:
        mat["ior"] = prim.ior
    if prim.texture_file is not None and ctx.settings.textures:
        name = _texture(prim.texture_file, f"{path}.textureFile", ctx)
        if name is None:
            return None
        mat["texture"] = {
            "image": name,
            "repeat": [prim.texture_u, prim.texture_v],
            "blend": prim.blend,
            "filter": ctx.settings.texture_filter,
        }
    if not ctx.settings.reflection:  # the course's reflection / refraction switches
        mat["reflective"] = [0.0, 0.0, 0.0]
    if not ctx.settings.refraction:
        mat["transparent"] = [0.0, 0.0, 0.0]
    shape = {"type": "mesh", **mesh_keys} if mesh_keys is not None else dict(UNIT_SHAPES[prim.type])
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
        got = (
            bool(node.lights)
            or depth > 512
            or any(_has_lights(c, ctx, depth + 1) for c in node.children)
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
        ctx.errors.append(
            FieldError(
                node.path,
                f"template group {node.template!r} uses itself (the course parser would never finish)",
            )
        )
        return []
    active.add(id(node))
    world = parent @ node.matrix
    for lp, light in node.lights:
        count[0] += 1
        if count[0] > limit:
            break
        if light["type"] not in ctx.settings.lights:
            continue
        w = dict(light)
        if "direction" in w:
            d = world[:3, :3] @ np.asarray(w["direction"], dtype=np.float64)
            if np.linalg.norm(d) <= PARALLEL_TOLERANCE * np.linalg.norm(w["direction"]):
                ctx.errors.append(
                    FieldError(
                        f"{lp}.direction", "the group's transform maps the direction to zero"
                    )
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
    ``textureFile`` against its parent (:func:`.assets.texture_root`).  Without it,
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
    if stage is not None and stage not in STAGES:
        raise SceneError(
            [FieldError("stage", f"unknown stage {stage!r} (intersect or illuminate)")]
        )
    if embed_textures and base_dir is None:
        raise ValueError("embed_textures needs base_dir (the directory of the scene file)")
    stage_given = stage is not None or settings is not None
    if settings is None:
        settings = PRESETS[stage or DEFAULT_STAGE]

    sf = validate_scenefile(data)
    gd = sf.global_data
    errors: list[FieldError] = []
    camera = _camera(sf.camera_data, errors, stage_given=stage_given, lens=settings.depth_of_field)
    textures: dict[str, dict] = {}
    ctx = _Context(
        errors,
        gd.diffuse_coeff,
        gd.specular_coeff,
        gd.transparent_coeff,
        settings,
        textures,
        {},
        texture_resolver(base_dir, embed_textures, relative_to, errors),
        mesh_resolver(base_dir, errors),
    )
    root = _tree(sf, ctx)
    if errors:
        raise SceneError(errors)

    lights: list[dict] = []
    count = [0]
    # max_expanded (the server: its object + light limits) bounds nodes, lights and
    # primitives counted together as templates expand.
    limit = MAX_PRIMITIVES if max_expanded is None else min(MAX_PRIMITIVES, max_expanded)
    objects = _expand(root, np.eye(4), ctx, lights, set(), count, limit)
    if count[0] > limit:
        errors.append(
            FieldError(
                "templateGroups",
                f"the scene expands to more than {limit} groups, lights and primitives",
            )
        )
    if errors:
        raise SceneError(errors)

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
        # kd is in each diffuse colour
        "coefficients": {"ka": gd.ambient_coeff, "kd": 1.0, "ks": gd.specular_coeff},
        "lights": lights,
        "objects": objects,
    }
    if math.isqrt(settings.samples) ** 2 != settings.samples:
        scene["image"]["sampling"] = "stratified"
    if settings.transmission != "spec" and settings.refraction and gd.transparent_coeff > 0:
        scene["image"]["transmission"] = settings.transmission
    if textures:
        scene["textures"] = textures
    return scene


def _camera(cd: CameraData, errors: list[FieldError], *, stage_given: bool, lens: bool) -> dict:
    """The Tessera camera of a validated ``cameraData``, with its lens where the settings
    turn depth of field on; a lens is refused when no course stage was stated (the course's
    ray tracer renders it as a pinhole unless its depth-of-field switch is on)."""
    cam: dict[str, Any] = {
        "fov_y": cd.height_angle,
        "eye": cd.position,
        "look_at": cd.look_at(),
        "up": cd.up,
    }
    if cd.aperture > 0 and lens:
        # depth of field on: the course's aperture is the thin lens's radius, its
        # focalLength the distance to the plane in focus (default: to the look-at point).
        cam["aperture"] = cd.aperture
        if cd.focal_length > 0:
            cam["focal_distance"] = cd.focal_length
    elif cd.aperture > 0 and not stage_given:
        errors.append(
            FieldError(
                "cameraData.aperture",
                "a lens (aperture > 0) without a stated course stage: the course's ray tracer "
                "renders it as a pinhole unless its depth-of-field switch is on; state the stage "
                "(e.g. --stage illuminate) for a pinhole, or --course-settings depth-of-field=on "
                "for the thin lens",
            )
        )
    return cam
