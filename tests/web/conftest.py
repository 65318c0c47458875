"""Fixtures of the browser tests: a real server, Debian's Chromium driven by Playwright,
and a place for screenshots (``artifacts/screenshots/``, kept by CI as test artifacts).

``playwright install`` cannot download its browser here, so the system ``chromium`` is
launched through ``executable_path``. Without it these tests fail when ``CI`` is set (the
CI script installs Chromium; a missing browser must not pass as a skip) and are skipped,
saying why, on a developer's machine.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from web_helpers import screenshot

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]


def _live_servers() -> Any:
    """``tests/client/live_servers.py`` (the shared server helpers), loaded by path."""
    name = "live_servers"
    if name not in sys.modules:
        path = ROOT / "tests" / "client" / "live_servers.py"
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


live_servers = _live_servers()


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def chromium_path() -> str:
    """The system Chromium; fails (CI) or skips (elsewhere) when there is none."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    reason = "no chromium on PATH (Debian: apt-get install -y chromium)"
    if _in_ci():
        pytest.fail(f"browser tests need Chromium in CI: {reason}", pytrace=False)
    pytest.skip(f"{reason}; set CI=true to make this a failure")


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A real Tessera server for the session (default settings, no API keys)."""
    yield from live_servers.live_server_fixture(tmp_path_factory)


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """Start a server with its own settings (``env``) for one test."""
    yield from live_servers.server_factory_fixture(tmp_path)


# module scope: Playwright's sync API keeps an event loop running in this thread while it
# is open, and a test file after it in the same process (pytest-xdist) may call asyncio.run
@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One Chromium for the session."""
    executable = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        if _in_ci():
            pytest.fail(f"browser tests need the playwright package: {e}", pytrace=False)
        pytest.skip(f"playwright is not installed: {e}")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


class PageErrors(list):
    """Uncaught script errors of a page (a test ends by asserting there were none)."""


@pytest.fixture
def page(browser: Any, request: pytest.FixtureRequest) -> Iterator[Any]:
    """A fresh page (own storage) 1400x900; on failure a screenshot is saved as well."""
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    pg = context.new_page()
    pg.set_default_timeout(30_000)
    errors = PageErrors()
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.page_errors = errors
    try:
        yield pg
    finally:
        report = getattr(request.node, "rep_call", None)
        if report is not None and report.failed:
            screenshot(pg, f"FAILED-{request.node.name}")
        context.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """Remember each phase's report on the item (the page fixture reads ``rep_call``)."""
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)
