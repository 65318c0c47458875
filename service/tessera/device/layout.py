"""The kernel structs' host mirror under its old name, for code outside the package (tests,
other branches): the package itself imports :mod:`tessera.abi` and the registries' ``CODES``
(``tests/unit/test_import_graph.py`` checks that nothing in it imports this module)."""

from __future__ import annotations

from .. import lights, materials, shapes
from ..abi import *  # noqa: F403
from ..abi import __all__ as _abi_all

SHAPE_CODES = dict(shapes.CODES)  # the registry's order; the kernels' SHAPE_* are generated from it
LIGHT_CODES = dict(lights.CODES)  # the light registry's order; the kernels' LIGHT_* are generated
MATERIAL_CODES = dict(materials.CODES)  # the material registry's order; MATERIAL_* generated

__all__ = [*_abi_all, "LIGHT_CODES", "MATERIAL_CODES", "SHAPE_CODES"]
