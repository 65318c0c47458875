"""Fixtures of the client tests: a real server (see ``live_servers.py``) and clients of it."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import tessera_client
from live_servers import live_server_fixture, server_factory_fixture


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A real Tessera server for the session (default settings, no API keys)."""
    yield from live_server_fixture(tmp_path_factory)


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """Start a server with its own settings (``env``) for one test."""
    yield from server_factory_fixture(tmp_path)


@pytest.fixture
def tc(live_server: Any) -> Iterator[tessera_client.Client]:
    """A client of the live server."""
    with tessera_client.Client(live_server.url) as client:
        yield client
