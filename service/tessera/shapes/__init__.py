"""The registry of primitives: one module per shape, in kernel-code order.

Each module (``sphere.py``, ``box.py``, ...) holds one :class:`~.spec.Shape`: its row in
the flat scene, bounds and packing into the kernel's ``Object`` record, the ``case`` it adds
to the kernel's dispatch, its float64 reference intersection and (u, v), its POV-Ray
export and the CS1230 primitive it imports from; its kernel code sits beside it in
``kernels/shapes/<name>.cl``. Everything that lists shapes reads :data:`SHAPES`: the
kinds of ``scene/flat.py`` (the kernel codes are indices into it), ``SHAPE_TYPES``,
``device/layout.SHAPE_CODES`` and the ``SHAPE_*`` constants generated for the kernels,
the ``has_<shape>`` feature flags, the kernel source list and the dispatch switch.

Adding a shape: a module here and its ``.cl`` file (see
docs/architecture.md, "Adding a shape"), appended to ``_registry.SHAPES``;
appending keeps the existing codes.
"""

from __future__ import annotations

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
    return "".join(f"#define SHAPE_{s.cl_name} {i}u\n" for i, s in enumerate(SHAPES))


def cl_flags_check() -> str:
    """``defined(TESSERA_HAS_<SHAPE>) && ...``: every shape flag must be set by the host."""
    return " && ".join(f"defined(TESSERA_HAS_{s.cl_name})" for s in SHAPES)


def _indent(code: str, pad: str) -> str:
    return "".join(pad + line + "\n" if line else "\n" for line in code.splitlines())


def cl_cases(which: str) -> str:
    """The ``case`` lines of object_intersect (``which="intersect"``), object_occluded
    (``"occluded"``) or texture_uv (``"uv"``), or (``"normals"``) the normals set once a hit
    is accepted."""
    out = []
    if which == "uv":  # shapes with the same call share one case
        calls: dict[str, list[str]] = {}
        for s in SHAPES:
            if s.cl_uv:
                calls.setdefault(s.cl_uv, []).append(s.cl_name)
        for call, names in calls.items():
            out += [f"        case SHAPE_{n}:\n" for n in names]
            out.append(f"            {call}\n            break;\n")
        return "".join(out)
    if which == "normals":
        for s in SHAPES:
            if s.cl_normal:
                out.append(f"#if TESSERA_HAS_{s.cl_name}\n    if (ob->type == SHAPE_{s.cl_name}) {s.cl_normal}\n#endif\n")
        return "".join(out)
    for s in SHAPES:
        body = s.cl_intersect if which == "intersect" else s.cl_occluded
        out.append(f"#if TESSERA_HAS_{s.cl_name}\n        case SHAPE_{s.cl_name}:\n")
        out.append(_indent(body, " " * 12) + " " * 12 + "break;\n#endif\n")
    return "".join(out)


__all__ = ["BY_NAME", "CODES", "NAMES", "SHAPES", "Shape", "cl_cases", "cl_codes", "get", "kernel_sources"]
