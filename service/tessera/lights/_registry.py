"""The ordered list of light kinds (see ``lights/__init__.py``); apart so that
scene/model.py can read it while the package is still loading."""

from __future__ import annotations

from . import directional, point, spot
from .spec import LightKind

# The order is the kernel's light codes: append new kinds at the end.
LIGHTS: tuple[LightKind, ...] = (point.KIND, directional.KIND, spot.KIND)
