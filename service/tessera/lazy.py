"""Names of a package loaded on first use (PEP 562), so importing the package costs only
what is used: ``__getattr__, __dir__ = lazy_exports(__name__, WHERE, __all__)``."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def lazy_exports(
    package: str, where: Mapping[str, str], names: Iterable[str], submodules: bool = False
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module ``__getattr__`` and ``__dir__`` of ``package``: ``where[name]`` is the
    submodule a name comes from, imported (and the name kept in the package) at its first
    use. With ``submodules``, those submodules are also reachable as attributes of the
    package before anything imported them (``pkg.runner`` after ``import pkg``)."""
    subs = frozenset(where.values()) if submodules else frozenset()
    names = tuple(names)

    def __getattr__(name: str) -> Any:
        if name in subs:
            return importlib.import_module(f"{package}.{name}")
        mod = where.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{mod}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *names})

    return __getattr__, __dir__
