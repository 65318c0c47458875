"""What a light kind is, in one record: :class:`LightKind` (see ``lights/__init__.py``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..registry import KernelNamed


@dataclass(frozen=True)
class LightKind(KernelNamed):
    """One light kind of the scene format, everything the rest of Tessera asks of it.

    Its kernel code is its index in ``lights.LIGHTS`` (``LIGHT_<NAME>``, generated); its
    ``-D`` flag is ``TESSERA_HAS_<NAME>`` and its branch in ``light_sample``
    (kernels/shading/lights.cl) is under that flag.
    """

    name: str  # the scene JSON "type"
    model_class: type  # its pydantic model (in its module; scene/model.py re-exports it)
    # The kernel's Light record (abi.LIGHT) from the model, in the compiled
    # scene's camera-relative space: (light, record, eye, scene scale S) -> None.
    pack: Callable[[Any, np.void, np.ndarray, float], None]
    # The float64 reference (reference/render.py): (light, points (n, 3)) -> (unit
    # directions to the light (n, 3), f_att times the spot factor (n,)), and the shadow
    # ray (light, origins, those directions) -> (directions, bounded): bounded rays end
    # at the light (t < 1 - shorten), the others go on for ever.
    illuminate: Callable[[Any, np.ndarray], tuple[np.ndarray, np.ndarray]]
    shadow_ray: Callable[[Any, np.ndarray, np.ndarray], tuple[np.ndarray, bool]]
    # POV-Ray export: (light, exporter context: scene centre/radius, formatters) -> text.
    pov: Callable[[Any, Any], str] | None = None
