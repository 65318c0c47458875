"""Brown CSCI 1230 scenefiles: the model of the format (``model.py``), the import
(:func:`convert_cs1230`), one loader for both formats (:func:`load_any_scene`) and the
conformance report (``python -m tessera.formats.cs1230.conformance``).

The names are loaded on first use (PEP 562): :func:`load_any_scene` of a Tessera scene
file does not import the importer and its models."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ...lazy import lazy_exports

if TYPE_CHECKING:
    from .assets import texture_root
    from .detect import is_cs1230
    from .importer import STAGES, Stage, convert_cs1230
    from .load import load_any_scene

_WHERE = {
    "STAGES": "importer",
    "Stage": "importer",
    "convert_cs1230": "importer",
    "is_cs1230": "detect",
    "load_any_scene": "load",
    "texture_root": "assets",
}

__all__ = ["STAGES", "Stage", "convert_cs1230", "is_cs1230", "load_any_scene", "texture_root"]


__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)
