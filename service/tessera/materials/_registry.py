"""The ordered list of material models (see ``materials/__init__.py``); apart so that
scene/model_base.py can read it while the package is still loading."""

from __future__ import annotations

from . import phong
from .spec import MaterialModel

# The order is the kernel's material codes: append new models at the end. The first is
# the model of a material without a "type" (the scene format's).
MATERIALS: tuple[MaterialModel, ...] = (phong.MODEL,)
