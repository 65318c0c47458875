"""Bounds on a request body checked before any expensive work: JSON syntax, duplicate
keys, nesting depth, string lengths, and the counts of objects, lights, materials and
textures of a raw scene (before pydantic builds a model of each).

Every walk here is iterative (an explicit stack): no Python recursion, whatever the
nesting. Paths are only built for the first offender (a second walk), so the common
case costs one pass without string building.
"""

from __future__ import annotations

import json
from typing import Any

from ..errors import FieldError, LimitError, SceneError
from ..scene.parse import json_error
from ..settings import Limits
from .errors import MalformedJSON


class _DupDict(dict):
    """A JSON object that had repeated keys (``dups``: each repeated key once)."""

    __slots__ = ("dups",)


def _pairs(pairs: list[tuple[str, Any]]) -> dict:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        dups: list[str] = []
        for k, _ in pairs:
            if k in seen and k not in dups:
                dups.append(k)
            seen.add(k)
        out = _DupDict(d)
        out.dups = dups
        return out
    return d


def load_json(body: bytes, max_depth: int | None = None) -> Any:
    """Parse a request body as JSON (400 ``malformed_json`` when it is not; 422 when it
    nests past what the parser can take). Duplicate keys are kept for :func:`check_tree`.

    NaN/Infinity literals are let through here so the scene rules reject them by
    path (422), like every other non-finite number.
    """
    if not body.strip():
        raise MalformedJSON("the request body is empty: send a JSON object")
    # json.loads detects and decodes UTF-16 and UTF-32 by itself; JSON exchanged between
    # systems is UTF-8 (RFC 8259, section 8.1), and every rule here reads that.
    encoding = json.detect_encoding(body)
    if encoding not in ("utf-8", "utf-8-sig"):
        raise MalformedJSON(
            f"the request body is {encoding.upper()}: JSON bodies must be UTF-8 (RFC 8259)"
        )
    try:
        return json.loads(body, object_pairs_hook=_pairs)
    except RecursionError:
        limit = f" (this server's limit is {max_depth})" if max_depth else ""
        raise SceneError([FieldError("", f"JSON nesting is too deep{limit}")]) from None
    except UnicodeDecodeError as e:
        raise MalformedJSON(f"the request body is not UTF-8: {e}") from None
    except ValueError as e:
        raise MalformedJSON(f"malformed JSON: {json_error(e)}") from None


def _join(path: str, key: Any) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _first_offence(data: Any, limits: Limits) -> FieldError | None:
    """Fast pass: depth, duplicate keys, long strings. Returns a path-less hint or None."""
    max_depth, max_chars = limits.max_json_depth, limits.max_string_chars
    stack: list[tuple[Any, int]] = [(data, 1)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, dict):
            if depth > max_depth or isinstance(v, _DupDict):
                return FieldError("", "")
            for k, x in v.items():
                if len(k) > max_chars:
                    return FieldError("", "")
                if isinstance(x, dict | list):
                    stack.append((x, depth + 1))
                elif isinstance(x, str) and len(x) > max_chars and k != "data":
                    return FieldError("", "")
        elif isinstance(v, list):
            if depth > max_depth:
                return FieldError("", "")
            for x in v:
                if isinstance(x, dict | list):
                    stack.append((x, depth + 1))
                elif isinstance(x, str) and len(x) > max_chars:
                    return FieldError("", "")
    return None


def _locate(data: Any, limits: Limits, prefix: str) -> FieldError:
    """Second pass, with paths: the first offender (depth-first, document order)."""
    max_depth, max_chars = limits.max_json_depth, limits.max_string_chars
    stack: list[tuple[Any, int, str]] = [(data, 1, prefix)]
    while stack:
        v, depth, path = stack.pop()
        if isinstance(v, dict | list) and depth > max_depth:
            return FieldError(
                path, f"JSON nesting deeper than this server's limit of {max_depth} levels"
            )
        if isinstance(v, _DupDict):
            keys = ", ".join(repr(k) for k in v.dups)
            return FieldError(path, f"duplicate key {keys} (each key may appear once in an object)")
        if isinstance(v, dict):
            items = list(v.items())
            for k, x in reversed(items):
                p = _join(path, k)
                if len(k) > max_chars:
                    return FieldError(
                        path, f"a key is longer than this server's limit of {max_chars} characters"
                    )
                if isinstance(x, str) and len(x) > max_chars and k != "data":
                    return FieldError(
                        p, f"string longer than this server's limit of {max_chars} characters"
                    )
                stack.append((x, depth + 1, p))
        elif isinstance(v, list):
            for i in range(len(v) - 1, -1, -1):
                x = v[i]
                p = _join(path, i)
                if isinstance(x, str) and len(x) > max_chars:
                    return FieldError(
                        p, f"string longer than this server's limit of {max_chars} characters"
                    )
                stack.append((x, depth + 1, p))
    return FieldError(prefix, "the document breaks a structural limit")


def check_tree(data: Any, limits: Limits, prefix: str = "") -> None:
    """422 naming the path and the rule for duplicate keys, too-deep nesting, long strings."""
    if _first_offence(data, limits) is None:
        return
    err = _locate(data, limits, prefix)
    if "duplicate key" in err.message:
        raise SceneError([err])
    raise LimitError([err])


def _count_objects(objects: Any) -> int:
    n = 0
    stack = [objects]
    while stack:
        lst = stack.pop()
        if not isinstance(lst, list):
            continue
        n += len(lst)
        for o in lst:
            if isinstance(o, dict):
                ch = o.get("children")
                if isinstance(ch, list):
                    stack.append(ch)
    return n


def check_counts(data: Any, limits: Limits, prefix: str = "") -> None:
    """422 ``limit_exceeded`` when a raw scene has too many objects, lights, materials or
    textures, before any of them is validated."""
    if not isinstance(data, dict):
        return
    errors: list[FieldError] = []

    def at(key: str) -> str:
        return _join(prefix, key)

    n = _count_objects(data.get("objects"))
    if n > limits.max_objects:
        errors.append(
            FieldError(
                at("objects"), f"{n} objects is above this server's limit of {limits.max_objects}"
            )
        )
    for key, cap in (
        ("lights", limits.max_lights),
        ("materials", limits.max_materials),
        ("textures", limits.max_textures),
    ):
        v = data.get(key)
        if isinstance(v, list | dict) and len(v) > cap:
            errors.append(
                FieldError(at(key), f"{len(v)} {key} is above this server's limit of {cap}")
            )
    if errors:
        raise LimitError(errors)
