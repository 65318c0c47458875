"""Accept a scene as a dict, a JSON file path, JSON text/bytes, or the pydantic ``Scene``.

The renderer package (``tessera``) is never imported here: a pydantic model is
recognised by its ``model_dump`` method, so this client works where only httpx is
installed, and a ``tessera.scene.Scene`` works where it is.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

from ._exceptions import FieldError, SceneRejected

if TYPE_CHECKING:
    from tessera.scene import Scene

    SceneLike = Union[Mapping[str, Any], str, bytes, os.PathLike[str], Scene]  # noqa: UP007
else:
    SceneLike = Union[Mapping[str, Any], str, bytes, os.PathLike]  # noqa: UP007


def is_single_scene(value: Any) -> bool:
    """True for one scene, False for a sequence of scenes (a batch)."""
    return isinstance(value, Mapping | str | bytes | os.PathLike) or hasattr(value, "model_dump")


def _json_error(e: Exception) -> str:
    """The parser's message, with a missing ',' or ':' placed after the value it should
    follow (the parser stops at the next token, often on the next line)."""
    if not isinstance(e, json.JSONDecodeError) or e.msg not in (
        "Expecting ',' delimiter",
        "Expecting ':' delimiter",
    ):
        return str(e)
    p = e.pos
    while p > 0 and e.doc[p - 1] in " \t\r\n":
        p -= 1
    line = e.doc.count("\n", 0, p) + 1
    column = p - (e.doc.rfind("\n", 0, p) + 1) + 1
    return f"{e.msg}: line {line} column {column} (char {p})"


def _malformed(where: str, err: Exception) -> SceneRejected:
    message = f"malformed JSON{where}: {_json_error(err)}"
    return SceneRejected(message, code="malformed_json", errors=[FieldError("", message)])


def scene_json(scene: SceneLike) -> dict[str, Any]:
    """The scene as a JSON-ready dict (the server validates it; this only reads it).

    * a ``Mapping``: used as is (copied);
    * ``str`` starting with ``{`` or ``bytes``: JSON text;
    * any other ``str`` or ``os.PathLike``: a JSON file;
    * an object with ``model_dump`` (``tessera.scene.Scene``): dumped in JSON mode.
    """
    if isinstance(scene, Mapping):
        return dict(scene)
    if hasattr(scene, "model_dump"):
        return scene.model_dump(mode="json")  # type: ignore[union-attr]
    if isinstance(scene, bytes):
        return _loads(scene, "")
    if isinstance(scene, str) and scene.lstrip().startswith("{"):
        return _loads(scene, "")
    if isinstance(scene, str | os.PathLike):
        path = Path(scene)
        try:
            text = path.read_bytes()
        except OSError as e:
            raise FileNotFoundError(f"cannot read scene file {path}: {e.strerror or e}") from None
        return _loads(text, f" in {path}")
    raise TypeError(
        "a scene is a dict, a JSON file path, JSON text or a tessera.scene.Scene, "
        f"not {type(scene).__name__}"
    )


def _loads(text: str | bytes, where: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError as e:  # JSONDecodeError and UnicodeDecodeError
        raise _malformed(where, e) from None
    if not isinstance(value, dict):
        raise SceneRejected(
            f"a scene must be a JSON object{where}",
            code="malformed_json",
            errors=[FieldError("", "a scene must be a JSON object")],
        )
    return value


def scenes_json(scenes: SceneLike | Sequence[SceneLike]) -> tuple[list[dict[str, Any]], bool]:
    """``(scenes as dicts, single)``: ``single`` is True when one scene (not a list) was given."""
    if is_single_scene(scenes):
        return [scene_json(scenes)], True  # type: ignore[arg-type]
    if not isinstance(scenes, Sequence) or isinstance(scenes, str | bytes):
        raise TypeError(f"expected a scene or a list of scenes, not {type(scenes).__name__}")
    items = list(scenes)
    if not items:
        raise ValueError("submit() needs at least one scene")
    return [scene_json(s) for s in items], False
