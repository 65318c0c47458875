"""Ray-shape intersection in object space, float64, vectorised over rays.

Every function takes ray origins ``o`` and directions ``d`` as ``(n, 3)`` arrays
in the shape's own (untransformed) space and returns, per ray, the nearest hit
parameter ``t > t_min`` (``inf`` on a miss), the unit outward normal at that hit
(zeros on a miss) and an integer ``part`` saying which piece of the surface was
hit (used by texture mapping, see :mod:`.textures`).

Each shape's routine lives in its module of the registry (``tessera/shapes/<name>.py``,
next to the rest of the shape); this module dispatches to them by kind and re-exports
them under their old names.

Directions need not be unit length: ``t`` is the parameter of ``o + t d``, so a
ray carried into object space by the inverse transform keeps the world ``t``.

Conventions (docs/scene-format.md, "Objects"):

* sphere: ``|p - center| = radius``; closed.
* box: axis-aligned ``[min, max]``; closed.  At an edge or corner (ties between
  slabs) the face of the lowest axis (x, then y, then z) is reported.
* cylinder: ``x^2 + z^2 = r^2`` for ``y0 <= y <= y1``; with ``capped`` the discs
  ``x^2 + z^2 <= r^2`` at ``y = y0`` and ``y = y1`` (all bounds inclusive).  On a
  rim the side is reported (it is listed first among equal ``t``).
* cone: base disc of radius ``r`` at ``y0``, apex at ``y1``:
  ``x^2 + z^2 = (k (y1 - y))^2`` with ``k = r / (y1 - y0)``, ``y0 <= y <= y1``;
  with ``capped`` the base disc.  The normal at the apex is ``+y``.
* plane: ``normal . (p - point) = 0``, infinite and two-sided; a ray parallel to
  the plane (also one lying in it) misses.  The reported normal is the plane's
  own normalised ``normal`` whatever side the ray comes from.

Quadrics use the cancellation-free roots of Ray Tracing Gems ch. 7 (Haines and Günther, "Precision Improvements for Ray/Sphere
Intersection"):
the discriminant from the closest-approach vector ``l`` and
``q = -(b + sign(b) sqrt(disc))``, ``t0 = c / q``, ``t1 = q / a``.  A zero
discriminant (tangent ray) counts as a hit.  The cone has no such geometric form
for its discriminant, so its roots are polished by Newton steps on the quadratic
restarted at the root (kept only where they lower the residual); every quadric's
hit points then satisfy the surface equation to ~1e-16 of |origin|.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..shapes import BY_NAME, get
from ..shapes._num import (  # noqa: F401 - re-exported
    BOX_XNEG,
    BOX_XPOS,
    BOX_YNEG,
    BOX_YPOS,
    BOX_ZNEG,
    BOX_ZPOS,
    PART_CAP_BOTTOM,
    PART_CAP_TOP,
    PART_SIDE,
)
from ..shapes.box import box  # noqa: F401 - re-exported
from ..shapes.cone import cone  # noqa: F401 - re-exported
from ..shapes.cylinder import cylinder  # noqa: F401 - re-exported
from ..shapes.plane import plane  # noqa: F401 - re-exported
from ..shapes.sphere import sphere  # noqa: F401 - re-exported

# The analytic shapes' parameter defaults (the mesh has its own module, .mesh).
DEFAULTS: dict[str, dict[str, Any]] = {
    s.name: s.defaults for s in BY_NAME.values() if s.intersect is not None
}


def params_of(kind: str, params: Any) -> dict[str, Any]:
    """Shape parameters as a dict with the spec's defaults filled in.

    ``params`` is a dict, a pydantic primitive (Sphere, Box, ...) or None.
    """
    if kind not in DEFAULTS:
        raise ValueError(f"unknown shape kind {kind!r}")
    out = dict(DEFAULTS[kind])
    if params is None:
        return out
    if hasattr(params, "model_dump"):
        params = params.model_dump()
    for key in DEFAULTS[kind]:
        if key in params and params[key] is not None:
            out[key] = params[key]
    return out


# --------------------------------------------------------------------------- dispatch


def intersect_shape_parts(kind: str, params: Any, origins, dirs, t_min: float = 0.0):
    """Nearest hit ``t > t_min`` of each ray with one shape in object space.

    Returns ``(t, normal, part)``: ``t`` (n,) with ``inf`` on a miss, the unit
    outward normal (n, 3) (zeros on a miss), and the part id (n,) int8.
    ``origins``/``dirs`` may be a single (3,) ray or an (n, 3) array.
    """
    p = params_of(kind, params)
    o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
    d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    o, d = np.broadcast_arrays(o, d)
    o = np.ascontiguousarray(o)
    d = np.ascontiguousarray(d)
    return get(kind).intersect(o, d, p, t_min)


def intersect_shape(kind: str, params: Any, origins, dirs, t_min: float = 0.0):
    """``(t, normal)`` of :func:`intersect_shape_parts` (the analytic-test helper)."""
    t, n, _ = intersect_shape_parts(kind, params, origins, dirs, t_min)
    return t, n


def is_closed(kind: str, params: Any) -> bool:
    """True for shapes with an inside (refraction bends); False for thin sheets."""
    shape = BY_NAME.get(kind)
    if shape is None or shape.intersect is None:  # the mesh says so itself (``closed``)
        return False
    return bool(shape.closed(params_of(kind, params)))
