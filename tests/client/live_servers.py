"""Real servers for the client and browser tests (``tests/client/``, ``tests/web/``).

The server itself is the service tests' (``tests/api/conftest.py``: ``tessera serve`` in a
child process on 127.0.0.1, a free port, a temporary data directory, SIGTERM at teardown),
reused rather than copied: that module is loaded here by path, because the fixtures of a
``conftest.py`` are visible only below its own folder.

``TESSERA_TEST_SERVER=http://host:port`` points the shared ``live_server`` at a server that
is already running (tests that need a server with their own settings still start one).

Scenes are built here too: small, and made unique per call where a test must not be
answered from the server's result cache.
"""

from __future__ import annotations

import copy
import importlib.util
import itertools
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from importlib.resources import files
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load_api_servers() -> ModuleType:
    name = "_tessera_api_servers"
    if name not in sys.modules:
        path = ROOT / "tests" / "api" / "conftest.py"
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None, path
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


servers = _load_api_servers()
Server = servers.Server
start_server = servers.start_server


class ExternalServer:
    """A server this run did not start (``TESSERA_TEST_SERVER``): just its ``url``."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")

    def log(self) -> str:
        return f"(external server {self.url}: its log is not here)"


def live_server_fixture(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """Body of the session fixture ``live_server``: default settings, no API keys."""
    external = os.environ.get("TESSERA_TEST_SERVER")
    if external:
        yield ExternalServer(external)
        return
    srv = start_server(tmp_path_factory.mktemp("live") / "data")
    try:
        yield srv
    finally:
        code = srv.stop()
        assert code in servers.CLEAN_EXIT, f"server exit status {code}:\n{srv.log()[-3000:]}"


def server_factory_fixture(tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """Body of ``server_factory``: ``server_factory(env={...})`` starts a server for one test."""
    started: list[Any] = []

    def start(env: dict[str, str] | None = None, args: list[str] | None = None) -> Any:
        srv = start_server(tmp_path / f"data{len(started)}", env=env, args=args)
        started.append(srv)
        return srv

    try:
        yield start
    finally:
        for srv in started:
            srv.stop()


def decode(data: bytes, suffix: str = ".png") -> Any:
    """Pixels of an encoded image (OpenImageIO, the file's own pixel type)."""
    import tempfile

    import OpenImageIO as oiio

    with tempfile.NamedTemporaryFile(suffix=suffix) as f:
        f.write(data)
        f.flush()
        inp = oiio.ImageInput.open(f.name)
        assert inp is not None, oiio.geterror()
        try:
            return inp.read_image(oiio.UNKNOWN)
        finally:
            inp.close()


# --------------------------------------------------------------------------- scenes

_unique = itertools.count(1)
RUN = int(time.time() * 1000) % 1_000_000  # distinct across runs against one external server


def example(name: str = "spec") -> dict[str, Any]:
    """A shipped example scene, read from the package (not from the server)."""
    return json.loads((files("tessera") / "examples" / f"{name}.json").read_text())


def unique(scene: dict[str, Any]) -> dict[str, Any]:
    """The same scene with an invisible change (a background of ~1e-7): a new hash, so the
    server's result cache cannot answer it and the job really renders."""
    out = copy.deepcopy(scene)
    n = next(_unique)
    image = out.setdefault("image", {})
    base = list(image.get("background", [0.0, 0.0, 0.0]))
    base[2] = float(base[2]) + (RUN * 1000 + n) * 1e-12
    image["background"] = base
    return out


def small_scene(width: int = 64, height: int = 48, **image: Any) -> dict[str, Any]:
    """The spec example at a small size: renders in well under a second once compiled."""
    scene = example("spec")
    scene.setdefault("image", {}).update(width=width, height=height, **image)
    return unique(scene)


def slow_scene() -> dict[str, Any]:
    """A scene that renders for a minute or more on two CPU cores (196 samples per pixel, depth
    5: 980 <= the default depth x samples limit of 1024): tests that use it cancel it, so it
    must not finish before they do, however fast the kernels get."""
    return small_scene(1280, 720, samples=196)


def invalid_scene() -> tuple[dict[str, Any], str]:
    """``(scene, path)``: the small scene with a negative sphere radius at ``path``."""
    scene = small_scene()
    for i, obj in enumerate(scene["objects"]):
        if obj.get("type") == "sphere":
            obj["radius"] = -1.0
            return scene, f"objects[{i}].radius"
    scene["objects"].append({"type": "sphere", "radius": -1.0})
    return scene, f"objects[{len(scene['objects']) - 1}].radius"
