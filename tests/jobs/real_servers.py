"""The service tests' real servers (tests/api/conftest.py: ``tessera serve`` in a child
process) and scene helpers (tests/api/helpers.py), loaded by path as
tests/client/live_servers.py does: a ``conftest.py``'s contents are visible only below it."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

TESTS = Path(__file__).resolve().parents[1]


def _load(name: str, path: Path) -> ModuleType:
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None, path
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


servers = _load("_tessera_api_servers", TESTS / "api" / "conftest.py")
helpers = _load("_tessera_api_helpers", TESTS / "api" / "helpers.py")
