"""One loader for both scene formats: Tessera scenes and CS1230 scenefiles.

Every place that accepts a scene (the CLI's ``render``, ``POST /v1/render``,
``POST /v1/jobs``) calls :func:`load_any_scene`, so a course scenefile is
accepted wherever a Tessera scene is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from ..errors import FieldError, SceneError
from ..scene.model import Scene
from ..scene.parse import loads_json, parse_scene
from .importer import DEFAULT_HEIGHT, DEFAULT_WIDTH, Stage, convert_cs1230, is_cs1230

SceneKind = Literal["auto", "tessera", "cs1230"]


def load_any_scene(
    data: Any,
    *,
    base_dir: str | Path | None = None,
    stage: Stage | None = None,
    kind: SceneKind = "auto",
    width: int | None = None,
    height: int | None = None,
) -> Scene:
    """Validate a Tessera scene or convert and validate a CS1230 scenefile.

    ``data`` is a dict, JSON text/bytes or a :class:`Scene`.  ``kind`` states
    the format; ``"auto"`` (the default) detects a CS1230 scenefile by its
    ``globalData``/``cameraData`` keys (:func:`is_cs1230`).

    ``base_dir`` is the directory of the scene file when there is one (the
    command line).  For a CS1230 scenefile its textures are then read from the
    course's texture root (``base_dir/..``) and embedded, so the returned scene
    renders the same whatever ``scene_dir`` the renderer is given.  Without it
    (HTTP) texture paths stay as written, for the server to resolve in its
    texture folder.  A Tessera scene is not touched by ``base_dir``: its paths
    stay relative to the scene's folder, which the caller passes to the
    renderer as ``scene_dir`` as before.

    ``stage`` (``"intersect"`` or ``"illuminate"``), ``width`` and ``height``
    (default 1024 x 768) apply to CS1230 scenefiles only; a stage stated for a
    Tessera scene is an error (it has no meaning there).

    Raises :class:`~tessera.errors.SceneError` with path-named errors.
    """
    if isinstance(data, Scene):
        if kind == "cs1230" or stage is not None:
            raise SceneError([FieldError("stage", "a stage applies only to CS1230 scenefiles")])
        return data
    if isinstance(data, str | bytes):
        if kind in ("auto", "tessera") and stage is None:
            from ..scene.fastjson import try_fast

            fast = try_fast(data)  # a big Tessera scene, decoded typed (None: not that)
            if fast is not None:
                return fast
        data = loads_json(data)
    if kind not in ("auto", "tessera", "cs1230"):
        raise SceneError(
            [FieldError("format", f"unknown scene format {kind!r} (tessera or cs1230)")]
        )
    course = kind == "cs1230" or (kind == "auto" and is_cs1230(data))
    if not course:
        if stage is not None:
            raise SceneError([FieldError("stage", "a stage applies only to CS1230 scenefiles")])
        return parse_scene(data)
    converted = convert_cs1230(
        data,
        stage=stage,
        width=DEFAULT_WIDTH if width is None else width,
        height=DEFAULT_HEIGHT if height is None else height,
        base_dir=base_dir,
        embed_textures=base_dir is not None,
    )
    try:
        return parse_scene(converted)
    except SceneError as e:  # the importer checks everything first; this names what it missed
        raise SceneError(
            [
                FieldError(
                    x.path, f"{x.message} (in the scene converted from the CS1230 scenefile)"
                )
                for x in e.errors
            ]
        ) from None
