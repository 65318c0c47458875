"""Service parts without OpenCL: the app with a fake engine in-process (engine failures,
device-error retries), the job store, the result cache, settings, format negotiation.

The real-server tests cover the behaviour end to end; these pin down the cases a real
device will not produce on demand.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fake_engine import FakeEngine
from helpers import spec_scene
from store_checks import check_owner_and_client_token
from tessera.api import create_app
from tessera.api.errors import BadFormat
from tessera.api.scenes import negotiate_format
from tessera.errors import DeviceError
from tessera.jobs import JobStore, NewJob, QueueFull, ResultStore
from tessera.settings import Settings


def run_app(settings: Settings, engine_factory: Callable[[Settings], Any], script) -> Any:
    """Run the app's lifespan and ``await script(client)`` against it in-process."""

    async def main() -> Any:
        app = create_app(settings, engine_factory=engine_factory)
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://app") as client:
                return await script(client)

    return asyncio.run(main())


async def until(
    client: httpx.AsyncClient, job_id: str, statuses: tuple[str, ...], timeout=20.0
) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = (await client.get(f"/v1/jobs/{job_id}")).json()
        if job["status"] in statuses:
            return job
        await asyncio.sleep(0.02)
    raise AssertionError(f"job {job_id} never reached {statuses}: {job}")


def _settings(tmp_path: Path, **kw: Any) -> Settings:
    return Settings(data_dir=tmp_path / "data", **kw)


def test_engine_that_cannot_open(tmp_path: Path) -> None:
    def broken(settings: Settings) -> Any:
        raise RuntimeError("no OpenCL platform")

    async def script(c: httpx.AsyncClient) -> None:
        await asyncio.sleep(0.1)
        assert (await c.get("/healthz")).status_code == 200
        r = await c.get("/readyz")
        assert r.status_code == 503 and r.json()["status"] == "error"
        assert "no OpenCL platform" in r.json()["error"]["message"]
        r = await c.post("/v1/render", json=spec_scene(8, 8))
        assert r.status_code == 503 and r.json()["error"]["code"] == "unavailable"
        assert r.headers["retry-after"]
        assert (await c.get("/v1/devices")).status_code == 503
        r = await c.post("/v1/jobs", json={"scene": spec_scene(8, 8)})
        assert r.status_code == 202  # accepted and kept: it runs once an engine opens
        await asyncio.sleep(0.2)
        assert (await c.get(r.json()["jobs"][0]["links"]["self"])).json()["status"] == "queued"

    run_app(_settings(tmp_path), broken, script)


def test_readyz_while_the_engine_opens(tmp_path: Path) -> None:
    gate = threading.Event()

    def slow(settings: Settings) -> Any:
        gate.wait(10)
        return FakeEngine()

    async def script(c: httpx.AsyncClient) -> None:
        r = await c.get("/readyz")
        assert r.status_code == 503 and r.json()["status"] == "starting"
        gate.set()
        for _ in range(100):
            if (await c.get("/readyz")).status_code == 200:
                return
            await asyncio.sleep(0.02)
        raise AssertionError("never ready")

    run_app(_settings(tmp_path), slow, script)


class FlakyEngine(FakeEngine):
    """Raises DeviceError on the first ``failures`` renders."""

    def __init__(self, failures: int):
        super().__init__()
        self.failures = failures

    def render(self, scene, **kw):
        with self.lock:
            self.failures -= 1
            fail = self.failures >= 0
        if fail:
            raise DeviceError("CL_OUT_OF_RESOURCES")
        return super().render(scene, **kw)


def test_device_error_is_retried(tmp_path: Path) -> None:
    async def script(c: httpx.AsyncClient) -> None:
        r = await c.post("/v1/jobs", json={"scene": spec_scene(16, 16)})
        job = await until(c, r.json()["ids"][0], ("done", "failed"))
        assert job["status"] == "done" and job["attempts"] == 2

    run_app(_settings(tmp_path), lambda s: FlakyEngine(1), script)


def test_device_error_fails_after_max_attempts(tmp_path: Path) -> None:
    async def script(c: httpx.AsyncClient) -> None:
        r = await c.post("/v1/jobs", json={"scene": spec_scene(16, 16)})
        job = await until(c, r.json()["ids"][0], ("done", "failed"))
        assert job["status"] == "failed" and job["attempts"] == 2
        assert "CL_OUT_OF_RESOURCES" in job["error"]
        r = await c.get(f"/v1/jobs/{job['id']}/image")
        assert r.status_code == 409

    settings = _settings(tmp_path, jobs={"max_attempts": 2})
    run_app(settings, lambda s: FlakyEngine(10), script)


class BuggyEngine(FakeEngine):
    def render(self, scene, **kw):
        raise ZeroDivisionError("oops")


def test_engine_bug_fails_the_job_not_the_server(tmp_path: Path) -> None:
    async def script(c: httpx.AsyncClient) -> None:
        r = await c.post("/v1/jobs", json={"scene": spec_scene(16, 16)})
        job = await until(c, r.json()["ids"][0], ("failed",))
        assert "ZeroDivisionError" in job["error"]
        r = await c.post("/v1/render", json=spec_scene(8, 8))
        assert r.status_code == 500 and r.json()["error"]["code"] == "internal"
        assert "oops" not in r.text  # internals stay in the log
        assert (await c.get("/healthz")).status_code == 200

    run_app(_settings(tmp_path), lambda s: BuggyEngine(), script)


def test_shutdown_requeues_running_jobs(tmp_path: Path) -> None:
    engine = FakeEngine(delay_s=0.05)
    settings = _settings(tmp_path)

    async def script(c: httpx.AsyncClient) -> str:
        r = await c.post("/v1/jobs", json={"scene": spec_scene(160, 160)})  # 25 tiles x 50 ms
        job = await until(c, r.json()["ids"][0], ("running",))
        return job["id"]

    job_id = run_app(settings, lambda s: engine, script)
    store = JobStore(settings.db_path)
    try:
        rec = store.get(job_id)
        assert rec is not None and rec.status == "queued" and rec.attempts == 1
    finally:
        store.close()


# --------------------------------------------------------------------------- store


def _new(k: int = 0, priority: int = 0) -> NewJob:
    return NewJob(
        scene_json="{}", scene_hash=f"h{k}", width=8, height=8, format="png", priority=priority
    )


def test_store_claims_by_priority_then_age(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "j.sqlite3")
    a, _ = store.submit([_new(1, 0)], max_queued=10)
    b, _ = store.submit([_new(2, 5)], max_queued=10)
    c, _ = store.submit([_new(3, 0)], max_queued=10)
    d, _ = store.submit([_new(4, 5)], max_queued=10)
    order = [store.claim_next().id for _ in range(4)]
    assert order == [b[0].id, d[0].id, a[0].id, c[0].id]
    assert store.claim_next() is None
    store.close()


def test_store_queue_bound_counts_whole_batches(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "j.sqlite3")
    store.submit([_new(1), _new(2)], max_queued=3)
    with pytest.raises(QueueFull):
        store.submit([_new(3), _new(4)], max_queued=3)
    assert store.counts()["queued"] == 2
    done = NewJob(**{**_new(5).__dict__, "cached_result": "ab/x.png"})
    recs, _ = store.submit([done, done], max_queued=2)  # cache hits take no slot
    assert [r.status for r in recs] == ["done", "done"]
    store.close()


def test_store_recover_and_cancel(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "j.sqlite3")
    (a, b, c), _ = store.submit([_new(1), _new(2), _new(3)], max_queued=10)
    assert store.claim_next().id == a.id
    assert store.claim_next().id == b.id
    store.finish(b.id, "done", result_path="x")
    store.close()
    store = JobStore(tmp_path / "j.sqlite3")  # "after a crash"
    requeued, failed = store.recover(max_attempts=3)
    assert requeued == [a.id] and failed == []
    assert store.get(a.id).status == "queued"
    rec, before = store.cancel(c.id)
    assert before == "queued" and rec.status == "canceled"
    rec, before = store.cancel(b.id)
    assert before == "done" and rec.status == "done"
    assert store.cancel("j_nope") == (None, None)
    assert not store.finish(c.id, "done")  # a canceled job stays canceled
    store.close()


def test_store_owner_and_client_token(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "j.sqlite3")
    a, b = check_owner_and_client_token(store, _new)
    assert store.get(a.id, "bob") is None and store.get(a.id, "alice") is not None
    assert [r.id for r in store.page(owner="bob")[0]] == [b.id]
    store.close()


def test_result_cache_prunes_oldest(tmp_path: Path) -> None:
    rs = ResultStore(tmp_path / "results", tmp_path / "cache", cache_max_bytes=2500)
    for k in range(4):
        rs.write_cache(f"{k:064x}", "png", bytes(1000), {"rays": k})
        time.sleep(0.01)
    assert rs.find(f"{0:064x}", "png") is None and rs.find(f"{1:064x}", "png") is None
    hit = rs.find(f"{3:064x}", "png")
    assert hit is not None and hit.stats == {"rays": 3}
    rel, digest = rs.write_job_result("f" * 64, "png", b"img", np.ones((2, 2, 3), np.float32), {})
    assert rs.read_job_result(rel, digest) == b"img"
    assert rs.read_job_result(rel) == b"img"  # the checksum beside it
    assert rs.linear_image("f" * 64).shape == (2, 2, 3)


# --------------------------------------------------------------------------- settings


def test_settings_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TESSERA_PORT", "9001")
    monkeypatch.setenv("TESSERA_DATA_DIR", "/tmp/x")
    monkeypatch.setenv("TESSERA_API_KEYS", "a, b,")
    monkeypatch.setenv("TESSERA_MAX_RUNNING", "3")
    monkeypatch.setenv("TESSERA_LIMITS__MAX_PIXELS", "123")
    monkeypatch.setenv("TESSERA_JOBS__MAX_QUEUED", "9")
    s = Settings()
    assert s.port == 9001 and s.data_dir == Path("/tmp/x")
    assert s.auth.api_keys == ["a", "b"]
    assert s.jobs.max_running == 3 and s.jobs.max_queued == 9
    assert s.limits.max_pixels == 123
    monkeypatch.setenv("TESSERA_JOBS__MAX_RUNNING", "4")  # the full name wins over the shortcut
    assert Settings().jobs.max_running == 4
    assert Settings(jobs={"max_running": 5}).jobs.max_running == 5  # and flags win over both


def test_serve_flags_map_onto_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    from tessera.cli import build_parser
    from tessera.cli.serve import overrides

    monkeypatch.setenv("TESSERA_JOBS__MAX_QUEUED", "7")
    args = build_parser().parse_args(
        [
            "serve",
            "--port",
            "9",
            "--data-dir",
            "d",
            "--devices",
            "cpu",
            "--api-key",
            "k1",
            "--api-key",
            "k2",
            "--max-running",
            "2",
            "--sync-timeout",
            "3",
            "--tile-size",
            "16",
        ]
    )
    s = Settings(**overrides(args))
    assert (s.port, s.data_dir, s.devices, s.tile_size) == (9, Path("d"), "cpu", 16)
    assert s.auth.api_keys == ["k1", "k2"]
    assert s.jobs.max_running == 2 and s.jobs.max_queued == 7
    assert s.limits.sync_timeout_s == 3


@pytest.mark.parametrize(
    ("query", "accept", "want"),
    [
        (None, None, "png"),
        ("EXR", None, "exr"),
        (".jpg", "image/png", "jpeg"),
        (None, "image/webp, image/tiff;q=0.5, */*;q=0.1", "tiff"),
        (None, "text/html,application/xhtml+xml,*/*;q=0.8", "png"),
        (None, "image/jpeg;q=0.2, image/x-exr;q=0.9", "exr"),
    ],
)
def test_format_negotiation(query: str | None, accept: str | None, want: str) -> None:
    assert negotiate_format(query, accept) == want


def test_format_negotiation_errors() -> None:
    with pytest.raises(BadFormat) as e:
        negotiate_format("bmp", None)
    assert e.value.status == 400
    with pytest.raises(BadFormat) as e:
        negotiate_format(None, "text/html, image/png;q=0")
    assert e.value.status == 406
