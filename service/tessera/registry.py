"""What the kernel registries (``tessera/shapes/``, ``tessera/lights/``) share: the names
an entry gives the kernels, and the constants and flag check generated from a list."""

from __future__ import annotations

from collections.abc import Sequence


class KernelNamed:
    """Mixin of a registry entry with a ``name`` (the scene JSON ``type``): its
    KernelFeatures field and the suffix of its kernel constant and ``-D`` flag."""

    @property
    def flag(self) -> str:
        """The KernelFeatures field (``has_<name>``)."""
        return f"has_{self.name}"  # type: ignore[attr-defined]

    @property
    def cl_name(self) -> str:
        """``<NAME>`` of ``SHAPE_<NAME>`` / ``LIGHT_<NAME>`` and ``TESSERA_HAS_<NAME>``."""
        return self.name.upper()  # type: ignore[attr-defined]


def cl_codes(prefix: str, entries: Sequence[KernelNamed]) -> str:
    """``#define <prefix>_<NAME> <index>u`` for each entry: the codes are list indices."""
    return "".join(f"#define {prefix}_{e.cl_name} {i}u\n" for i, e in enumerate(entries))


def cl_flags_check(entries: Sequence[KernelNamed]) -> str:
    """``defined(TESSERA_HAS_<NAME>) && ...``: every entry's flag must be set by the host."""
    return " && ".join(f"defined(TESSERA_HAS_{e.cl_name})" for e in entries)
