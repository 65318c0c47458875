"""Scenes: the pydantic model of the spec, parsing with path-named errors, and the
pure host-side compiler to flat arrays (``compile_scene``).

The names below load on first use, so importing one module of this package (the
material models import ``scene.model_core``, the bottom of the model) does not load the
whole model first."""

from __future__ import annotations

from typing import Any

__all__ = ["Scene", "load_scene", "parse_scene"]


def __getattr__(name: str) -> Any:
    if name == "Scene":
        from .model import Scene

        return Scene
    if name in ("load_scene", "parse_scene"):
        from . import parse

        return getattr(parse, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
