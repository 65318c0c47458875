"""The settings a local render reads (devices, tile size, kernel build and cache), without
importing pydantic-settings where the environment sets none of them.

:class:`tessera.settings.Settings` is the one source of truth: where any variable it could
read is set (a name starting with ``TESSERA_``, or ``KERNEL_CACHE_DIR``, its one alias
without the prefix; any case, as pydantic-settings matches them), :func:`engine_settings`
is ``Settings()``, validation errors and all. Where none is set, ``Settings()`` is its
defaults, and these are returned as they are declared there, without building it: that
saves a ``tessera render`` about 50 ms of imports (pydantic-settings, python-dotenv, the
service's models). ``tests/unit/test_cli_startup.py`` keeps :data:`DEFAULTS` equal to
the declared defaults.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class EngineSettings:
    """The engine's fields of :class:`tessera.settings.Settings`, with its defaults."""

    devices: str | None = None
    tile_size: int | None = None
    kernel_cache_dir: Path | None = None
    kernel_cache_max_bytes: int = 1024**3
    cl_options: str = "-cl-fp32-correctly-rounded-divide-sqrt -cl-std=CL1.2"
    packet: int | None = None


DEFAULTS = EngineSettings()

_ALIASES = ("KERNEL_CACHE_DIR",)  # Settings' validation aliases that lack the prefix


def environment_sets_any() -> bool:
    """Whether the environment has a variable :class:`~tessera.settings.Settings` reads."""
    for name in os.environ:
        upper = name.upper()
        if upper.startswith("TESSERA_") or upper in _ALIASES:
            return True
    return False


def engine_settings() -> Any:
    """``Settings()`` (read from the environment now, as before), or :data:`DEFAULTS` where
    the environment sets nothing it reads (the same values)."""
    if not environment_sets_any():
        return DEFAULTS
    from .settings import Settings

    return Settings()
