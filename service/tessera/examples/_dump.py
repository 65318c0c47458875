"""Stable, readable JSON for generated example scenes: short values on one line,
longer ones expanded one level at a time (so a diff of a regenerated file is small)."""

from __future__ import annotations

import json
from typing import Any

WIDTH = 100


def clean_number(value: float) -> float | int:
    """Round away float noise (12 significant digits); integral values become ints."""
    v = float(f"{value:.12g}")
    if v.is_integer() and abs(v) < 1e15:
        return int(v)
    return v


def dumps_scene(scene: Any) -> str:
    """JSON text of ``scene`` (dicts, lists, numbers), ending with a newline."""
    return _dump(scene, 0) + "\n"


def _dump(value: Any, indent: int, prefix: int = 0) -> str:
    """``value`` at ``indent`` spaces, after ``prefix`` characters on its first line."""
    flat = json.dumps(value, separators=(", ", ": "))
    if indent + prefix + len(flat) <= WIDTH or not isinstance(value, dict | list) or not value:
        return flat
    pad = " " * (indent + 2)
    if isinstance(value, dict):
        items = []
        for k, v in value.items():
            key = json.dumps(k) + ": "
            items.append(pad + key + _dump(v, indent + 2, len(key)))
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    items = [pad + _dump(v, indent + 2) for v in value]
    return "[\n" + ",\n".join(items) + "\n" + " " * indent + "]"
