"""The registry of primitives: one module per shape, in kernel-code order.

Each module (``sphere.py``, ``box.py``, ...) holds one :class:`~.spec.Shape`: its row in
the flat scene, bounds and packing into the kernel's ``Object`` record, the ``case`` it adds
to the kernel's dispatch, its float64 reference intersection and (u, v), its POV-Ray
export and the CS1230 primitive it imports from; its kernel code sits beside it in
``kernels/shapes/<name>.cl``. Everything that lists shapes reads :data:`SHAPES`: the
kinds of ``scene/flat.py`` (the kernel codes are indices into it), ``SHAPE_TYPES``,
``CODES`` (the ``type`` of ``abi.OBJECT`` records) and the ``SHAPE_*`` constants
generated for the kernels, the ``has_<shape>`` feature flags, the kernel source list and the dispatch switch.

Adding a shape: a module here and its ``.cl`` file (see
docs/architecture.md, "Adding a shape"), appended to ``_registry.SHAPES``;
appending keeps the existing codes.
"""

from __future__ import annotations

from .. import registry

# scene/model.py first: it imports the shape modules (whose models subclass its base) and
# the list in _registry.py, so that both are complete whichever is imported first.
from ..scene import model as _model  # noqa: F401, I001
from ._registry import SHAPES
from .spec import Shape

NAMES: tuple[str, ...] = tuple(s.name for s in SHAPES)
BY_NAME: dict[str, Shape] = {s.name: s for s in SHAPES}
CODES: dict[str, int] = {s.name: i for i, s in enumerate(SHAPES)}


def kernel_sources() -> list[str]:
    """The shapes' .cl files (under kernels/) in registry order, each after its deps."""
    out: list[str] = []
    for s in SHAPES:
        out += [f for f in (*s.kernel_deps, s.kernel) if f not in out]
    return out


def get(name: str) -> Shape:
    """The shape called ``name`` (ValueError for an unknown one)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown shape kind {name!r}") from None


def cl_codes() -> str:
    """The kernels' ``SHAPE_*`` constants (prepended to kernels/common/_types.cl's users)."""
    return registry.cl_codes("SHAPE", SHAPES)


def cl_flags_check() -> str:
    """``defined(TESSERA_HAS_<SHAPE>) && ...``: every shape flag must be set by the host."""
    return registry.cl_flags_check(SHAPES)


HIT_CALL = "ok = shape_{name}_hit(ob, nodes, geom, o, d, active, tmax, &t, &n, &closed, &mu, &mv);"
OCCLUDED_CALL = "ok = shape_{name}_occluded(ob, nodes, geom, o, d, active, tmax);"
"""The calls dispatch.cl's switches make: every shape's ``.cl`` file defines
``shape_<name>_hit`` and ``shape_<name>_occluded`` with these parameters (object_intersect's
and object_occluded's locals), ``shape_<name>_hit_normal`` where its normal waits for the
hit to be accepted (``Shape.cl_hit_normal``) and ``shape_<name>_uv`` where it has texture
coordinates (``Shape.cl_uv``). The ``shape_`` prefix keeps the entry points apart from the
helpers of every file (the cylinder's caps are ``disc_hit``: a disc shape is still free to
be called "disc")."""


def cl_cases(which: str) -> str:
    """The registry's part of the kernels' dispatch, one entry per shape: the ``case``
    lines of object_intersect (``which="intersect"``), object_occluded (``"occluded"``)
    or texture_uv (``"uv"``), or (``"normals"``) the normals set once a hit is accepted.
    The shapes' own code is in their ``.cl`` files; this names their entry points."""
    out = []
    for s in SHAPES:
        n, name = s.cl_name, s.name
        if which == "uv":
            if s.cl_uv:
                out.append(
                    f"        case SHAPE_{n}:\n            shape_{name}_uv(ob, p, n, &u, &v);\n            break;\n"
                )
        elif which == "normals":
            if s.cl_hit_normal:
                out.append(
                    f"#if TESSERA_HAS_{n}\n    if (ob->type == SHAPE_{n}) n = shape_{name}_hit_normal(ob, p_obj);\n#endif\n"
                )
        else:
            call = (HIT_CALL if which == "intersect" else OCCLUDED_CALL).format(name=name)
            out.append(
                f"#if TESSERA_HAS_{n}\n        case SHAPE_{n}:\n            {call}\n            break;\n#endif\n"
            )
    return "".join(out)


__all__ = [
    "BY_NAME",
    "CODES",
    "NAMES",
    "SHAPES",
    "Shape",
    "cl_cases",
    "cl_codes",
    "get",
    "kernel_sources",
]
