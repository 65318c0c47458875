"""Turn JSON (text, bytes or dicts) into a validated :class:`Scene`, with errors that
name the JSON path and the rule (``objects[3].radius: Input should be greater than 0``)."""

from __future__ import annotations

import difflib
import json
import math
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from ..errors import FieldError, SceneError
from .gcpause import gc_paused
from .model import LIGHT_TYPES, SHAPE_TYPES, Scene, SceneReferenceError

# Tags pydantic puts into error locations for our tagged unions: dropped from paths.
_TYPE_TAGS = set(SHAPE_TYPES) | set(LIGHT_TYPES) | {"group"}
_MATERIAL_TAGS = {"name", "inline"}


def format_loc(loc: tuple[Any, ...]) -> str:
    """('objects', 3, 'sphere', 'radius') -> 'objects[3].radius'."""
    parts: list[str] = []
    prev: Any = None
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif (isinstance(prev, int) and item in _TYPE_TAGS) or (
            prev == "material" and item in _MATERIAL_TAGS
        ):
            pass  # union tag, not a key of the document
        elif item in ("function-after", "function-before", "function-plain"):
            pass
        else:
            parts.append(("." if parts else "") + str(item))
        prev = item
    return "".join(parts)


def _models_of(tp: Any) -> list[type[BaseModel]]:
    """The models an annotation holds (through Annotated, unions, lists, tuples, dicts)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    args = typing.get_args(tp)
    if typing.get_origin(tp) is dict:
        args = args[1:]  # the values
    elif typing.get_origin(tp) is typing.Annotated:
        args = args[:1]
    return [m for a in args for m in _models_of(a)]


def _keys(model: type[BaseModel]) -> dict[str, FieldInfo]:
    """A model's fields by the key a document writes (its alias where it has one)."""
    return {f.alias or name: f for name, f in model.model_fields.items()}


def _keys_at(loc: tuple[Any, ...], root: type[BaseModel]) -> set[str]:
    """The keys the format allows where ``loc`` (a pydantic error location) points."""
    models: list[type[BaseModel]] = [root]
    for item in loc[:-1]:
        if not isinstance(item, str):
            continue  # a list index
        owners = [m for m in models if item in _keys(m)]
        if owners:
            models = [x for m in owners for x in _models_of(_keys(m)[item].annotation)]
            continue
        tagged = [  # a union's tag: the member whose ``type`` is it
            m for m in models if "type" in m.model_fields and m.model_fields["type"].default == item
        ]
        if tagged:
            models = tagged
        # else a name (materials, textures) or the "inline" tag: the same models go on
    return {k for m in models for k in _keys(m)}


def _message(err: dict[str, Any], root: type[BaseModel], format_name: str) -> str:
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if err["type"] == "extra_forbidden":
        msg = f"unknown key (not part of {format_name})"
        key = err["loc"][-1] if err["loc"] else None
        if isinstance(key, str):
            close = difflib.get_close_matches(key, sorted(_keys_at(tuple(err["loc"]), root)), n=1)
            if close:
                msg += f"; did you mean {close[0]!r}?"
    return msg


def errors_from_validation(
    exc: ValidationError,
    prefix: str = "",
    *,
    root: type[BaseModel] = Scene,
    format_name: str = "the scene format",
) -> list[FieldError]:
    """Pydantic's errors as path-named FieldErrors. ``root`` is the model that was validated
    (the keys an unknown key is matched against) and ``format_name`` the document format an
    unknown key is not part of: a Tessera scene by default, the CS1230 scenefile's model
    for the course's importer (``formats/cs1230/model.py``)."""
    out: list[FieldError] = []
    for err in exc.errors(include_url=False):
        ctx_err = (err.get("ctx") or {}).get("error")
        if isinstance(ctx_err, SceneReferenceError):
            for text in ctx_err.errors:
                path, _, message = text.partition(": ")
                out.append(FieldError(prefix + path, message))
            continue
        path = format_loc(tuple(err["loc"]))
        if prefix:
            path = prefix + ("." + path if path and not path.startswith("[") else path)
        out.append(FieldError(path, _message(err, root, format_name)))
    return out


class NonFinite(float):
    """A NaN/Infinity literal read from JSON, kept so its path can be named."""

    def __new__(cls, literal: str) -> NonFinite:
        obj = super().__new__(cls, float(literal.replace("Infinity", "inf")))
        obj.literal = literal
        return obj


def json_error(e: ValueError) -> str:
    """Python's JSON error, but a missing ',' (or ':') is placed where it is missing: the
    parser stops at the next token, often on the next line; the position is moved back
    over the whitespace to just after the value that should have been followed by it."""
    if not isinstance(e, json.JSONDecodeError) or e.msg not in _DELIMITERS:
        return str(e)
    p = e.pos
    while p > 0 and e.doc[p - 1] in " \t\r\n":
        p -= 1
    line = e.doc.count("\n", 0, p) + 1
    column = p - (e.doc.rfind("\n", 0, p) + 1) + 1
    return f"{e.msg}: line {line} column {column} (char {p})"


_DELIMITERS = ("Expecting ',' delimiter", "Expecting ':' delimiter")


def loads_json(text: str | bytes) -> Any:
    """Parse JSON with a clear error on bad syntax. NaN/Infinity literals (which Python's
    json accepts) come back as :class:`NonFinite` so validation names their path."""
    try:
        with gc_paused():
            return json.loads(text, parse_constant=NonFinite)
    except RecursionError:  # nesting deeper than the parser's recursion limit
        raise SceneError([FieldError("", "JSON nesting is too deep")]) from None
    except ValueError as e:  # JSONDecodeError is a ValueError
        raise SceneError([FieldError("", f"malformed JSON: {json_error(e)}")]) from None


def parse_scene(data: Any) -> Scene:
    """Validate a scene given as a dict (or JSON text/bytes)."""
    if isinstance(data, str | bytes):
        from .fastjson import try_fast

        fast = try_fast(data)  # a big scene, decoded typed (None: the path below decides)
        if fast is not None:
            return fast
        data = loads_json(data)
    if isinstance(data, Scene):
        return data
    if not isinstance(data, dict):
        raise SceneError([FieldError("", "a scene must be a JSON object")])
    from .bulk import try_bulk

    with gc_paused():
        bulk = try_bulk(data)
    if bulk is not None:
        return bulk
    try:
        _check_finite(data, "")
    except RecursionError:  # a dict nested past Python's recursion limit
        raise SceneError([FieldError("", "the scene is nested too deeply")]) from None
    try:
        # Strict JSON-mode validation: "640" or true is not a number, 1.5 not an integer.
        return Scene.model_validate_json(json.dumps(data), strict=True)
    except (TypeError, ValueError) as e:
        if isinstance(e, ValidationError):
            raise SceneError(errors_from_validation(e)) from None
        raise SceneError([FieldError("", f"not JSON data: {e}")]) from None
    except ValidationError as e:
        raise SceneError(errors_from_validation(e)) from None


def _check_finite(value: Any, path: str) -> None:
    """Python's json accepts NaN; dicts built in code may carry inf: reject both by path."""
    if isinstance(value, float) and not math.isfinite(value):
        literal = getattr(value, "literal", repr(value))
        raise SceneError([FieldError(path, f"must be a finite number ({literal} is rejected)")])
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_finite(v, f"{path}[{i}]")


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file."""
    return parse_scene(Path(path).read_bytes())
