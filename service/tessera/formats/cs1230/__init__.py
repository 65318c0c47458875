"""Brown CSCI 1230 scenefiles: the model of the format (``model.py``), the import
(:func:`convert_cs1230`), one loader for both formats (:func:`load_any_scene`) and the
conformance report (``python -m tessera.formats.cs1230.conformance``)."""

from .assets import texture_root
from .importer import STAGES, Stage, convert_cs1230, is_cs1230
from .load import load_any_scene

__all__ = ["STAGES", "Stage", "convert_cs1230", "is_cs1230", "load_any_scene", "texture_root"]
