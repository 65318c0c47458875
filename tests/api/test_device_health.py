"""Device health over HTTP (issue 23): a device that fails device_health.max_failures
tasks within the window is shown blocked by ``GET /v1/devices`` (until when, why, its
failures), gets no work during the cooldown, then is back on probation.

The app is served by a real uvicorn server on 127.0.0.1; its engine is a real
``tessera.engine.Engine`` over the scheduler with fault-injecting fake devices (the
``FakeRunner`` of tests/unit/test_scheduler.py, no OpenCL). The settings' plumbing into
the default engine is checked on the real OpenCL engine."""

from __future__ import annotations

import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np
import pytest
import uvicorn
from tessera.api.app import create_app
from tessera.engine import Engine
from tessera.errors import DeviceError
from tessera.schedule.health import HealthPolicy
from tessera.schedule.scheduler import Frame, LocalScheduler
from tessera.settings import Settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
from test_scheduler import FakeRunner, assemble, expected, scene  # noqa: E402


class Flaky(FakeRunner):
    """Fails its next ``fail_next`` tasks."""

    fail_next = 0

    def _step(self) -> None:
        super()._step()
        if self.fail_next > 0:
            self.fail_next -= 1
            raise DeviceError(f"injected fault on fake{self.info.index}")


@pytest.fixture
def served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("TESSERA_DEVICE_HEALTH__MAX_FAILURES", "2")
    monkeypatch.setenv("TESSERA_DEVICE_HEALTH__WINDOW_S", "30")
    monkeypatch.setenv("TESSERA_DEVICE_HEALTH__COOLDOWN_S", "1.5")
    settings = Settings(data_dir=tmp_path / "data", port=0)
    bad, good = Flaky(0, delay=0.002), FakeRunner(1, delay=0.002)
    box: dict = {}

    def factory(s: Settings) -> Engine:
        sched = LocalScheduler([bad, good], health=HealthPolicy(**s.device_health.model_dump()))
        box["scheduler"] = sched
        return Engine(scheduler=sched)

    app = create_app(settings, engine_factory=factory)
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.started
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            yield client, bad, box
    finally:
        server.should_exit = True
        thread.join(15)


def _devices(client: httpx.Client) -> dict:
    r = client.get("/v1/devices")
    assert r.status_code == 200, r.text
    return {d["name"]: d for d in r.json()["devices"]}


def test_blocked_device_is_shown_then_probed_again(served) -> None:
    client, bad, box = served
    d = _devices(client)  # the engine is open: its scheduler is the one built above
    assert not d["fake0"]["blocked"] and d["fake0"]["blocked_until"] is None
    sched = box["scheduler"]
    cs = scene(160, 96)
    bad.fail_next = 2  # two failed tasks within 30 s: blocked for 1.5 s
    t0 = time.time()
    h = sched.submit(Frame(cs, 1, tile_size=16))
    h.wait(10)
    t1 = time.time()
    assert np.array_equal(assemble(h, cs), expected(160, 96))  # nothing lost
    d = _devices(client)["fake0"]
    assert d["healthy"] is False and d["blocked"] is True
    assert d["failures"] == 2 and d["recent_failures"] == 2
    assert d["block_reason"].startswith("2 failure(s) within 30 s; last: launch failed")
    assert "injected fault on fake0" in d["error"]
    until = datetime.fromisoformat(d["blocked_until"].replace("Z", "+00:00")).timestamp()
    assert t0 + 1.5 <= until <= t1 + 1.5
    assert _devices(client)["fake1"]["blocked"] is False

    deadline = time.monotonic() + 10
    while _devices(client)["fake0"]["blocked"] and time.monotonic() < deadline:
        time.sleep(0.05)
    assert time.time() >= until - 0.01
    d = _devices(client)["fake0"]
    assert d["healthy"] and d["probation"] and d["error"] is None and d["block_reason"] is None
    h = sched.submit(Frame(cs, 1, tile_size=16))  # it gets work again; a success clears it
    h.wait(10)
    assert "fake0" in {r.device for r in h.results}
    d = _devices(client)["fake0"]
    assert d["healthy"] and not d["probation"] and d["recent_failures"] == 0


def test_the_default_engine_takes_the_health_settings(monkeypatch, tmp_path: Path) -> None:
    from tessera.api.state import default_engine_factory

    monkeypatch.setenv("TESSERA_DEVICE_HEALTH__MAX_FAILURES", "7")
    monkeypatch.setenv("TESSERA_DEVICE_HEALTH__WINDOW_S", "90")
    monkeypatch.setenv("TESSERA_DEVICE_HEALTH__COOLDOWN_S", "45")
    settings = Settings(data_dir=tmp_path / "data", isolate_renders=False)
    assert Settings(data_dir=tmp_path).device_health.max_failures == 7
    engine = default_engine_factory(settings)
    try:
        assert engine.scheduler.health.policy == HealthPolicy(7, 90.0, 45.0)
        assert all(d["blocked"] is False for d in engine.devices())
    finally:
        engine.close()
    monkeypatch.delenv("TESSERA_DEVICE_HEALTH__MAX_FAILURES")
    assert Settings(data_dir=tmp_path).device_health.max_failures == 3  # the default
