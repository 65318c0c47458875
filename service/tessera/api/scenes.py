"""From request bytes to an accepted scene: JSON, validation, server limits, assets, format.

A scene is *accepted* only when it parses, validates, fits every limit of
``Settings.limits``, its texture files (if any) are inside the texture folder and decode
within the budget, and its mesh files load; nothing is rendered or queued before that.
What is accepted is a :class:`~tessera.scene.prepared.PreparedScene`: the render uses
its decoded assets instead of reading them again. Errors carry JSON paths
(``scenes[2].objects[0].radius``) prefixed by where the scene sat in the body.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import FieldError, LimitError, SceneError
from ..formats.cs1230 import convert_cs1230, is_cs1230
from ..formats.cs1230.settings import settings_from_mapping
from ..imageio import parse_format
from ..scene import parse_scene
from ..scene.meshes import expand_mesh_files
from ..scene.model import Scene
from ..scene.prepared import PreparedScene, prepare_scene
from ..scene.textures import TextureBudget
from ..settings import Limits
from . import guard
from .errors import BadFormat


def load_json(body: bytes, max_depth: int | None = None) -> Any:
    """Parse a request body as JSON (400 ``malformed_json`` when it is not); see guard.py."""
    return guard.load_json(body, max_depth)


def _prefixed(errors: list[FieldError], prefix: str) -> list[FieldError]:
    if not prefix:
        return errors
    out = []
    for e in errors:
        path = e.path
        if not path:
            path = prefix
        elif path.startswith("["):
            path = prefix + path
        else:
            path = f"{prefix}.{path}"
        out.append(FieldError(path, e.message))
    return out


def check_limits(scene: Scene, limits: Limits, prefix: str = "") -> None:
    """Raise :class:`LimitError` (422 ``limit_exceeded``) naming each limit the scene breaks."""
    errors: list[FieldError] = []
    img = scene.image
    pixels = img.width * img.height
    if pixels > limits.max_pixels:
        errors.append(
            FieldError(
                "image",
                f"{img.width} x {img.height} = {pixels} pixels is above this server's limit "
                f"of {limits.max_pixels}",
            )
        )
    n = scene.object_count()  # a bulk scene's objects live in its flat columns
    if n > limits.max_objects:
        errors.append(
            FieldError(
                "objects", f"{n} objects is above this server's limit of {limits.max_objects}"
            )
        )
    if len(scene.lights) > limits.max_lights:
        errors.append(
            FieldError(
                "lights",
                f"{len(scene.lights)} lights is above this server's limit of {limits.max_lights}",
            )
        )
    samples = img.adaptive.max_samples if img.adaptive is not None else img.samples
    cost = max(1, img.max_depth) * samples
    if cost > limits.max_depth_x_samples:
        errors.append(
            FieldError(
                "image.max_depth",
                f"max(1, max_depth) x samples = {max(1, img.max_depth)} x {samples} = {cost} "
                f"is above this server's limit of {limits.max_depth_x_samples}",
            )
        )
    if errors:
        raise LimitError(_prefixed(errors, prefix))


def texture_budget(limits: Limits) -> TextureBudget:
    """The texture decode budget the limits give."""
    return TextureBudget(limits.max_texture_bytes, limits.max_scene_texture_bytes)


def accept_scene(
    data: Any,
    limits: Limits,
    texture_dir: Path | None,
    prefix: str = "",
    *,
    tree_checked: bool = False,
) -> PreparedScene:
    """Validate ``data`` (a parsed JSON value; a CS1230 scenefile is converted first),
    check limits, decode its textures and load its meshes within the budgets, hash it:
    the :class:`PreparedScene` the render consumes. Counts are checked on the raw
    document first, so a scene far past a limit costs one walk, not a validation."""
    try:
        if not tree_checked:
            guard.check_tree(data, limits)
        if isinstance(data, dict) and "course_settings" in data and not is_cs1230(data):
            raise SceneError(
                [FieldError("course_settings", "course settings apply only to CS1230 scenefiles")]
            )
        if is_cs1230(data):
            # The course's switches travel beside the scenefile's keys (course_settings);
            # a stage named there (or in them) is stated, never inferred over HTTP.
            data = dict(data)
            raw = data.pop("course_settings", None)
            course = settings_from_mapping(raw) if raw is not None else None
            data = convert_cs1230(
                data, max_expanded=limits.max_objects + limits.max_lights, settings=course
            )
        guard.check_counts(data, limits)
        scene = parse_scene(data if isinstance(data, dict | Scene) else _not_object(data))
        scene = expand_mesh_files(scene, texture_dir, max_objects=limits.max_objects)
    except LimitError as e:
        raise type(e)(_prefixed(e.errors, prefix)) from None
    except SceneError as e:
        raise SceneError(_prefixed(e.errors, prefix)) from None
    except RecursionError:
        message = f"nesting too deep (this server's limit is {limits.max_json_depth})"
        raise LimitError([FieldError(prefix, message)]) from None
    check_limits(scene, limits, prefix)
    try:
        prepared = prepare_scene(
            scene,
            asset_dir=texture_dir,
            texture_budget=texture_budget(limits),
            max_scene_bytes=limits.max_scene_bytes,
        )
    except LimitError as e:
        raise type(e)(_prefixed(e.errors, prefix)) from None
    except SceneError as e:
        raise SceneError(_prefixed(e.errors, prefix)) from None
    return prepared


def _not_object(data: Any) -> Any:
    raise SceneError([FieldError("", f"a scene must be a JSON object, got {_json_type(data)}")])


def _json_type(v: Any) -> str:
    if isinstance(v, list):
        return "an array"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int | float):
        return "a number"
    if v is None:
        return "null"
    return type(v).__name__


# --------------------------------------------------------------------------- formats


def _accept_entries(accept: str) -> list[tuple[str, float]]:
    entries = []
    for i, part in enumerate(accept.split(",")):
        media, *params = [p.strip() for p in part.split(";")]
        if not media:
            continue
        q = 1.0
        for p in params:
            k, _, v = p.partition("=")
            if k.strip().lower() == "q":
                try:
                    q = float(v)
                except ValueError:
                    q = 0.0
        entries.append((media.lower(), q, i))
    entries.sort(key=lambda e: (-e[1], e[2]))
    return [(m, q) for m, q, _ in entries]


def negotiate_format(query: str | None, accept: str | None, default: str = "png") -> str:
    """The output format: ``?format=`` first (400 if unknown), then ``Accept`` (406 if none fits)."""
    if query is not None:
        try:
            return parse_format(query)
        except ValueError as e:
            raise BadFormat(str(e), status=400) from None
    if not accept:
        return default
    for media, q in _accept_entries(accept):
        if q <= 0:
            continue
        if media in ("*/*", "image/*"):
            return default
        try:
            return parse_format(media)
        except ValueError:
            continue
    raise BadFormat(
        f"no image format this server writes is acceptable (Accept: {accept}); "
        "use image/png, image/jpeg, image/tiff, image/x-exr or image/vnd.radiance",
        status=406,
    )
