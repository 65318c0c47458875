"""Scenes: the pydantic model of the spec, parsing with path-named errors, and the
pure host-side compiler to flat arrays (``compile_scene``)."""

from .model import Scene
from .parse import load_scene, parse_scene

__all__ = ["Scene", "load_scene", "parse_scene"]
