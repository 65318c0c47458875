"""The host-kernel ABI: the bottom layer that the scene compiler (``scene/``) and the device
code (``device/``) both build on, and that imports nothing of tessera.

``records.py`` holds the numpy mirror of the kernel structs (``Object``, ``Material``,
``Light``, ``BVHNode``, ``TextureInfo``, ``Params``) and the layout probe's expected values;
``flags.py`` the bits of ``Object.flags`` (the kernels' ``OBJ_*`` are generated from them,
and the flat scene's flags are the same bits). The type codes in those records are the
registries' (``shapes.CODES``, ``lights.CODES``, ``materials.CODES``) and the feature flags
``KernelFeatures`` (``scene/compile/features.py``): both are built from the registries,
whose entries carry pydantic models on ``scene/model_base.py``, so they sit above this
layer. ``tests/unit/test_import_graph.py`` keeps this package free of tessera imports.
"""

from __future__ import annotations

from .flags import (
    OBJ_CAPPED,
    OBJ_IDENTITY,
    OBJ_SMOOTH,
    OBJ_UV,
    OBJECT_FLAGS,
    SCENE_FLAGS,
    cl_object_flags,
)
from .records import (
    BVH_NODE,
    LIGHT,
    MATERIAL,
    MATERIAL_PARAMS,
    OBJECT,
    PARAMS,
    PROBE,
    TEXTURE_INFO,
    layout_mismatches,
)

__all__ = [
    "BVH_NODE",
    "LIGHT",
    "MATERIAL",
    "MATERIAL_PARAMS",
    "OBJECT",
    "OBJ_CAPPED",
    "OBJ_IDENTITY",
    "OBJ_SMOOTH",
    "OBJ_UV",
    "OBJECT_FLAGS",
    "SCENE_FLAGS",
    "cl_object_flags",
    "PARAMS",
    "PROBE",
    "TEXTURE_INFO",
    "layout_mismatches",
]
