"""What a primitive is, in one record: :class:`Shape` (see ``shapes/__init__.py``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..registry import KernelNamed


@dataclass(frozen=True)
class Shape(KernelNamed):
    """One primitive of the scene format, everything the rest of Tessera asks of it.

    The kernel code of a shape is its index in ``shapes.SHAPES``; the ``-D`` feature flag
    is ``TESSERA_HAS_<NAME>`` and the kernel constant ``SHAPE_<NAME>`` (both generated).
    Flat rows (``scene/flat.py``): ``params[i, :6]`` and ``flags[i]`` (the kernel's ``OBJ_*`` bits,
    ``abi/flags.py``).
    """

    name: str  # the scene JSON "type"
    model_class: type  # its pydantic model (in its module; scene/model.py re-exports it)
    # Its .cl file under kernels/, e.g. "shapes/sphere.cl", which defines the entry points
    # the kernels' dispatch calls: shape_<name>_hit and shape_<name>_occluded (shapes.HIT_CALL).
    kernel: str
    # Host side: the model -> (params row, flags) and back (``FlatScene.primitive``).
    to_row: Callable[[Any], tuple[list[float], int]]
    from_row: Callable[[list[float], bool], Any] | None
    # Vectorised over the rows ``p`` (m, 6) of this kind: object-space boxes (lo, hi) and
    # the kernel record's (p0, p1) (m, 4) each; None: the compiler does it (mesh, plane).
    bounds: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None
    pack: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None
    capped_flag: bool = False  # the row's OBJ_CAPPED bit reaches the kernel's record
    # The float64 reference (reference/): parameter defaults, the row as parameters,
    # closed-ness, intersection (o, d, params, t_min) -> (t, n, part), (u, v) of a hit
    # (p_obj, params, part) and a bounding sphere (centre, radius) or None (unbounded).
    defaults: dict[str, Any] = field(default_factory=dict)
    ref_params: Callable[[list[float], bool], dict] | None = None
    closed: Callable[[dict], bool] = lambda p: False
    intersect: Callable | None = None
    uv: Callable | None = None
    bounding_sphere: Callable[[dict], tuple[np.ndarray, float] | None] | None = None
    # POV-Ray export: (model, number formatter, vector formatter) -> (keyword, body).
    pov: Callable[[Any, Callable, Callable], tuple[str, str]] | None = None
    # The Brown CS1230 scenefile primitive it stands for (its unit shape), if any.
    course_name: str | None = None
    course_unit: dict[str, Any] | None = None
    kernel_deps: tuple[str, ...] = ()  # .cl files its kernel code needs before it (once each)
    # Its .cl file defines shape_<name>_hit_normal(ob, p_obj): the object-space normal, computed
    # once a hit is accepted (the sphere's; the others' <name>_hit sets n).
    cl_hit_normal: bool = False
    # Its .cl file defines shape_<name>_uv(ob, p, n, &u, &v): (u, v) at an accepted hit, in
    # object space (texture_uv in kernels/shading/texture.cl); False for the mesh, whose
    # shape_<name>_hit interpolates its own.
    cl_uv: bool = False
    # The bulk fast path (scene/bulk.py), optional: {field: (json kind "num"/"vec3"/"bool",
    # default)} and the columns -> (params (n, 6), flags (n,)) with the model's value rules
    # checked, or None where a rule is broken (the model then words the error). A shape
    # without them is validated object by object through its model.
    bulk_fields: dict[str, tuple[str, Any]] | None = None
    bulk_rows: (
        Callable[[dict[str, np.ndarray], int], tuple[np.ndarray, np.ndarray] | None] | None
    ) = None
