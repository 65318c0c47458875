"""Start-up: a render sent the moment ``tessera serve`` answers ``/healthz`` is rendered,
not refused while the engine is still opening (docs/service.md "Start-up").

The server is a real ``tessera serve`` process with an empty kernel cache of its own, so
the engine's kernel builds keep it opening for a while after the port opens; the test
records that ``/readyz`` still said "starting" when the render went out, so it knows
it raced the start-up rather than arriving after it.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from conftest import CLEAN_EXIT, start_server
from fake_engine import FakeEngine
from helpers import spec_scene
from tessera.api import create_app
from tessera.settings import Settings


def _until_healthy(url: str, proc, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the server exited"
        try:
            if httpx.get(url + "/healthz", timeout=1.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.01)
    pytest.fail("no /healthz answer")


def test_a_render_sent_at_start_up_is_answered(tmp_path: Path) -> None:
    cache = tmp_path / "kernel-cache"  # empty: the engine builds its kernels first
    srv = start_server(tmp_path / "data", env={"TESSERA_CACHE_DIR": str(cache)}, wait=False)
    try:
        _until_healthy(srv.url, srv.proc)
        with srv.client(timeout=120.0) as c:
            ready = c.get("/readyz")
            r = c.post("/v1/render", json=spec_scene(32, 24))
            assert r.status_code == 200, r.text
            assert r.headers["content-type"] == "image/png"
            assert r.content[:8] == b"\x89PNG\r\n\x1a\n"
            assert ready.status_code == 503 and ready.json()["status"] == "starting", (
                "the engine was open before the render was sent: nothing raced"
            )
            assert c.get("/v1/devices").status_code == 200
    finally:
        code = srv.stop()
    assert code in CLEAN_EXIT, srv.log()[-3000:]
    # the worker pool is shut down, not left to the resource tracker at exit
    assert "leaked semaphore" not in srv.log(), srv.log()[-2000:]


def _run(settings: Settings, factory, script) -> Any:
    async def main() -> Any:
        app = create_app(settings, engine_factory=factory)
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://app") as client:
                return await script(client)

    return asyncio.run(main())


def test_the_wait_is_bounded_by_the_request_deadline(tmp_path: Path) -> None:
    gate = threading.Event()

    def slow(settings: Settings) -> Any:
        gate.wait(20)
        return FakeEngine()

    settings = Settings(data_dir=tmp_path / "data", limits={"sync_timeout_s": 0.3})

    async def script(c: httpx.AsyncClient) -> None:
        t0 = time.monotonic()
        r = await c.post("/v1/render", json=spec_scene(8, 8))
        waited = time.monotonic() - t0
        gate.set()
        assert r.status_code == 503, r.text
        assert r.json()["error"]["code"] == "unavailable"
        assert "still starting after 0.3 s" in r.json()["error"]["message"]
        assert r.headers["retry-after"]
        assert waited >= 0.3  # it waited its deadline out, not refused at once

    _run(settings, slow, script)


def test_a_waiting_render_goes_on_once_the_engine_opens(tmp_path: Path) -> None:
    gate = threading.Event()

    def slow(settings: Settings) -> Any:
        gate.wait(20)
        return FakeEngine()

    async def script(c: httpx.AsyncClient) -> None:
        pending = asyncio.ensure_future(c.post("/v1/render", json=spec_scene(8, 8)))
        await asyncio.sleep(0.2)
        assert not pending.done()  # waiting, not refused
        gate.set()
        r = await pending
        assert r.status_code == 200, r.text

    _run(Settings(data_dir=tmp_path / "data"), slow, script)
