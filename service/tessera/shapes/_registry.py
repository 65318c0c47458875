"""The ordered list of shapes (see ``shapes/__init__.py``); apart so that scene/model.py
can read it while the package is still loading."""

from __future__ import annotations

from . import box, cone, cylinder, mesh, plane, sphere
from .spec import Shape

# The order is the kernel's shape codes: append new shapes at the end.
SHAPES: tuple[Shape, ...] = (
    sphere.SHAPE,
    box.SHAPE,
    cylinder.SHAPE,
    cone.SHAPE,
    plane.SHAPE,
    mesh.SHAPE,
)
