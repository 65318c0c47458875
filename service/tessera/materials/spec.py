"""What a material model is, in one record: :class:`MaterialModel` (see
``materials/__init__.py``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..registry import KernelNamed


def _no_specular(material: Any) -> bool:
    return False


@dataclass(frozen=True)
class MaterialModel(KernelNamed):
    """One material model of the scene format, everything the rest of Tessera asks of it.

    Its kernel code is its index in ``materials.MATERIALS`` (``MATERIAL_<NAME>``,
    generated); its ``-D`` flag is ``TESSERA_HAS_<NAME>``; its kernel file is
    ``kernels/shading/<name>.cl``, which defines ``material_<name>_shade`` (the local term
    of the lanes whose material is of this model; parameters: ``MATERIAL_SHADE_ARGS`` of
    kernels/shading/material.cl).
    """

    name: str  # the material's JSON "type" (Phong, the scene format's own, has none)
    model_class: type  # its pydantic model, a subclass of scene.model_core.MaterialBase
    # The model's parameter block of the kernel's Material record (``rec["param"]``, 4
    # float4), with the scene's coefficients and ambient light folded in:
    # (material, record, scene) -> None. The common fields (O_r, O_t, ior, texture) are
    # packed by scene/compile/materials.py.
    pack: Callable[[Any, np.void, Any], None]
    # The largest local radiance a hit on it can return, for the ray-weight cutoff:
    # (material, its packed record, scene, sum over lights of max(colour)) -> float.
    local_bound: Callable[[Any, np.void, Any, float], float]
    # The float64 reference's local term (reference/render.py): (renderer, primitive
    # index per hit (n,), hit points, shading normals facing V, geometric normals facing
    # V, unit view vectors, part per hit) -> colour (n, 3).
    shade: Callable[..., np.ndarray]
    # POV-Ray export: (material, exporter context) -> its ``pigment`` and ``finish`` lines.
    pov: Callable[[Any, Any], str]
    # Whether it needs the kernels' TESSERA_SPECULAR code (a specular lobe that is not 0).
    specular: Callable[[Any], bool] = _no_specular
    # The row of its parameter block whose xyz is its diffuse reflectance (before the
    # texture), what the albedo pass writes (kernels/entry/passes.cl, MATERIAL_ALBEDO_ROW).
    albedo_row: int = 1

    @property
    def kernel(self) -> str:
        """Its kernel file under kernels/."""
        return f"shading/{self.name}.cl"
