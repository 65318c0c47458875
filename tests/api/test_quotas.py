"""Per-tenant quotas over HTTP (issue 23), on a real server with two API keys:
max_running holds a tenant's further jobs queued while another tenant's run,
max_queued and pixels_per_day refuse submits with 429, a body naming the quota, its
limit and use, and Retry-After; GET /v1/usage says the same."""

from __future__ import annotations

import math
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import pytest
from conftest import Server, start_server
from helpers import long_scene, spec_scene, wait_job

PIXELS_PER_DAY = 2_100_000  # the long scene (1920 x 1080 = 2,073,600) and a little more
LONG = 1920 * 1080


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    server = start_server(
        tmp_path_factory.mktemp("quotas") / "data",
        env={
            "TESSERA_API_KEYS": "alice,bob",
            "TESSERA_MAX_RUNNING": "2",  # the server runs two jobs; alice may run one
            "TESSERA_QUOTAS__MAX_RUNNING": "1",
            "TESSERA_QUOTAS__MAX_QUEUED": "2",
            "TESSERA_QUOTAS__PIXELS_PER_DAY": str(PIXELS_PER_DAY),
            "TESSERA_CACHE__ENABLED": "false",
        },
    )
    try:
        yield server
    finally:
        server.stop()


def small(k: int) -> dict:
    scene = spec_scene(16, 12)  # 192 pixels
    scene["image"]["background"] = [0.01 * k, 0.0, 0.0]
    return scene


def seconds_to_utc_midnight() -> float:
    now = datetime.now(UTC)
    midnight = datetime(now.year, now.month, now.day, tzinfo=UTC) + timedelta(days=1)
    return (midnight - now).total_seconds()


def test_queued_and_running_quotas(srv: Server) -> None:
    with srv.client("alice") as a, srv.client("bob") as b:
        long_job = a.post("/v1/jobs", json={"scene": long_scene(1)})
        assert long_job.status_code == 202, long_job.text
        long_id = long_job.json()["ids"][0]
        wait_job(a, long_id, ("running",))
        batch = a.post("/v1/jobs", json={"scenes": [small(1), small(2)]})
        assert batch.status_code == 202, batch.text
        queued_ids = batch.json()["ids"]

        refused = a.post("/v1/jobs", json={"scene": small(3)})
        assert refused.status_code == 429, refused.text
        assert refused.headers["retry-after"] == "10"  # quotas.retry_after_s default
        err = refused.json()["error"]
        assert err["code"] == "quota_exceeded"
        assert err["quota"] == {
            "name": "max_queued",
            "limit": 2,
            "used": 2,
            "requested": 1,
            "retry_after_s": 10,
        }
        assert "quotas.max_queued" in err["message"]
        assert "TESSERA_QUOTAS__MAX_QUEUED" in err["message"]
        assert err["errors"][0]["path"] == "quotas.max_queued"

        use = a.get("/v1/usage").json()
        assert use["running"] == {"used": 1, "limit": 1, "setting": "quotas.max_running"}
        assert use["queued"] == {"used": 2, "limit": 2, "setting": "quotas.max_queued"}
        assert use["pixels_per_day"]["used"] == LONG + 2 * 192
        assert use["pixels_per_day"]["limit"] == PIXELS_PER_DAY

        # bob has his own quotas: his job takes the server's second slot and finishes
        # while alice's two wait for her running one (her max_running is 1)
        bob_job = b.post("/v1/jobs", json={"scene": small(4)})
        assert bob_job.status_code == 202, bob_job.text
        wait_job(b, bob_job.json()["ids"][0], timeout=60)
        assert [a.get(f"/v1/jobs/{j}").json()["status"] for j in queued_ids] == ["queued"] * 2
        assert a.get(f"/v1/jobs/{long_id}").json()["status"] == "running"
        bob_use = b.get("/v1/usage").json()
        assert bob_use["queued"]["used"] == 0 and bob_use["pixels_per_day"]["used"] == 192

        assert a.delete(f"/v1/jobs/{long_id}").status_code == 200
        for j in queued_ids:
            wait_job(a, j, timeout=60)
        use = a.get("/v1/usage").json()
        assert use["running"]["used"] == 0 and use["queued"]["used"] == 0


def test_pixels_per_day_refuse_jobs_and_renders_until_the_utc_day_ends(srv: Server) -> None:
    with srv.client("alice") as a, srv.client("bob") as b:
        used = a.get("/v1/usage").json()["pixels_per_day"]
        left = PIXELS_PER_DAY - used["used"]
        assert left == PIXELS_PER_DAY - LONG - 2 * 192  # what the test above accepted
        now = datetime.now(UTC)
        assert used["day"] == now.strftime("%Y-%m-%d")
        assert used["resets_at"] == (
            datetime(now.year, now.month, now.day, tzinfo=UTC) + timedelta(days=1)
        ).strftime("%Y-%m-%dT%H:%M:%SZ")

        big = spec_scene(200, 150)  # 30,000 pixels: more than the 26,016 left
        for path, body in (("/v1/render", big), ("/v1/jobs", {"scene": big})):
            before = seconds_to_utc_midnight()
            r = a.post(path, json=body)
            after = seconds_to_utc_midnight()
            assert r.status_code == 429, (path, r.text)
            retry = int(r.headers["retry-after"])
            assert math.floor(after) <= retry <= math.ceil(before), (path, retry, before)
            q = r.json()["error"]["quota"]
            assert (q["name"], q["limit"], q["used"], q["requested"]) == (
                "pixels_per_day",
                PIXELS_PER_DAY,
                PIXELS_PER_DAY - left,
                30_000,
            )
            assert q["retry_after_s"] == retry
            assert "TESSERA_QUOTAS__PIXELS_PER_DAY" in r.json()["error"]["message"]

        ok = a.post("/v1/render", json=small(5))  # 192 fit
        assert ok.status_code == 200, ok.text
        assert a.get("/v1/usage").json()["pixels_per_day"]["used"] == PIXELS_PER_DAY - left + 192
        assert b.post("/v1/render", json=big).status_code == 200  # bob's day is his own
        assert b.get("/v1/usage").json()["pixels_per_day"]["used"] == 192 + 30_000


def test_usage_needs_a_key_and_limits_lists_the_quotas(srv: Server) -> None:
    with srv.client() as anon:
        assert anon.get("/v1/usage").status_code == 401
    with srv.client("bob") as b:
        limits = b.get("/v1/limits").json()["limits"]
    assert limits["quotas.max_queued"]["value"] == 2
    assert limits["quotas.max_running"]["value"] == 1
    assert limits["quotas.pixels_per_day"]["value"] == PIXELS_PER_DAY
    assert limits["quotas.pixels_per_day"]["env"] == "TESSERA_QUOTAS__PIXELS_PER_DAY"
    assert limits["quotas.retry_after_s"]["value"] == 10


@pytest.mark.parametrize("limit", [None, 10_000])
def test_a_store_that_cannot_count_pixels(tmp_path, monkeypatch, limit) -> None:
    """Without a pixels_per_day quota a render goes on when its pixels cannot be counted
    (the store refuses writes); with one it is 507, not passed over."""
    import asyncio
    import sqlite3

    import httpx
    from fake_engine import FakeEngine
    from tessera.api import create_app
    from tessera.settings import Settings

    class Full:
        def __init__(self, db):
            self.db = db

        def execute(self, sql, *args):
            if "tenant_usage" in sql and not sql.startswith("SELECT"):
                raise sqlite3.OperationalError("database or disk is full")
            return self.db.execute(sql, *args)

        def __getattr__(self, name):
            return getattr(self.db, name)

    settings = Settings(data_dir=tmp_path / "data", quotas={"pixels_per_day": limit})

    async def main() -> None:
        app = create_app(settings, engine_factory=lambda s: FakeEngine())
        async with app.router.lifespan_context(app):
            state = app.state.tessera
            monkeypatch.setattr(state.store, "_db", Full(state.store._db))
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://app") as c:
                r = await c.post("/v1/render", json=small(9))
                if limit is None:
                    assert r.status_code == 200, r.text
                else:
                    assert r.status_code == 507, r.text
                    assert r.json()["error"]["code"] == "insufficient_storage"
            monkeypatch.undo()
            assert state.store.usage(None)["pixels_today"] == 0  # nothing was counted

    asyncio.run(main())
