"""One loader for both scene formats: Tessera scenes and CS1230 scenefiles.

Every place that accepts a scene (the CLI's ``render``, ``POST /v1/render``,
``POST /v1/jobs``) calls :func:`load_any_scene`, so a course scenefile is
accepted wherever a Tessera scene is.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from ...errors import FieldError, SceneError
from ...scene.model import Scene
from ...scene.parse import loads_json, parse_scene
from .detect import is_cs1230

if TYPE_CHECKING:
    from .importer import Stage
from .settings import CourseSettings, parse_course_settings, settings_from_mapping

SceneKind = Literal["auto", "tessera", "cs1230"]


def load_any_scene(
    data: Any,
    *,
    base_dir: str | Path | None = None,
    stage: Stage | None = None,
    kind: SceneKind = "auto",
    width: int | None = None,
    height: int | None = None,
    course_settings: CourseSettings | str | dict | None = None,
    default_stage: Stage | None = None,
    report: dict | None = None,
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

    ``course_settings`` (course scenefiles only): the course's switches on top of the
    stage, as a :class:`CourseSettings`, the ``KEY=VALUE,...`` text of
    ``--course-settings`` or the API's mapping.  ``default_stage`` is a stage inferred
    from where the file lies (:func:`~tessera.formats.cs1230.settings.infer_stage`): used for a
    course scenefile when no ``stage`` is stated, ignored for a Tessera scene.  ``report``,
    when given, receives ``course_settings`` (the settings the course scenefile was
    converted with) and ``stage_source`` ("stated", "inferred" or "default").

    Raises :class:`~tessera.errors.SceneError` with path-named errors.
    """
    if isinstance(data, Scene):
        if course_settings is not None:
            raise SceneError(
                [FieldError("course_settings", "course settings apply only to CS1230 scenefiles")]
            )
        if kind == "cs1230" or stage is not None:
            raise SceneError([FieldError("stage", "a stage applies only to CS1230 scenefiles")])
        return data
    if isinstance(data, str | bytes):
        if kind in ("auto", "tessera") and stage is None and course_settings is None:
            from ...scene.fastjson import try_fast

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
        if course_settings is not None:
            raise SceneError(
                [FieldError("course_settings", "course settings apply only to CS1230 scenefiles")]
            )
        return parse_scene(data)
    from .importer import DEFAULT_HEIGHT, DEFAULT_WIDTH, convert_cs1230  # a course scenefile

    chosen = stage if stage is not None else default_stage
    if isinstance(course_settings, CourseSettings):
        settings = course_settings
    elif isinstance(course_settings, dict):
        settings = settings_from_mapping(course_settings, chosen)
    else:
        settings = parse_course_settings(course_settings, chosen)
    if report is not None:
        report["course_settings"] = settings
        report["stage_source"] = (
            "stated"
            if stage is not None
            or (isinstance(course_settings, dict) and "stage" in course_settings)
            else "inferred"
            if default_stage is not None
            else "default"
        )
    # No stage stated, inferred or implied by settings: the importer refuses a lens (the
    # course renders it only with its depth-of-field switch).
    implied = stage is not None or default_stage is not None or course_settings is not None
    converted = convert_cs1230(
        data,
        stage=stage,
        settings=settings if implied else None,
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
