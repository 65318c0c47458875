"""The result cache is per tenant (issue 11): with API keys, a caller's identical
scene is a hit only for the caller that rendered it; another token gets a miss (it
must not learn what someone else rendered) and its own render."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from conftest import Server, start_server
from helpers import spec_scene, wait_job


@pytest.fixture(scope="module")
def keyed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(
        tmp_path_factory.mktemp("tenants") / "data", env={"TESSERA_API_KEYS": "alice,bob"}
    )
    try:
        yield srv
    finally:
        srv.stop()


def _hit(c, scene: dict, timeout: float = 10.0) -> str:
    import time

    deadline = time.monotonic() + timeout
    while True:  # the cache write is a background task of the first answer
        r = c.post("/v1/render", json=scene)
        assert r.status_code == 200, r.text
        if r.headers["x-cache"] == "hit" or time.monotonic() > deadline:
            return r.headers["x-cache"]
        time.sleep(0.1)


def test_sync_cache_is_per_tenant(keyed: Server) -> None:
    scene = spec_scene(16, 12)
    scene["image"]["background"] = [0.2, 0.4, 0.6]
    with keyed.client("alice") as a, keyed.client("bob") as b:
        assert a.post("/v1/render", json=scene).headers["x-cache"] == "miss"
        assert _hit(a, scene) == "hit"
        first_b = b.post("/v1/render", json=scene)
        assert first_b.status_code == 200 and first_b.headers["x-cache"] == "miss"
        assert _hit(b, scene) == "hit"  # bob's own render, now cached for bob


def test_job_cache_hit_is_per_tenant(keyed: Server) -> None:
    scene = spec_scene(16, 12)
    scene["image"]["background"] = [0.6, 0.4, 0.2]
    with keyed.client("alice") as a, keyed.client("bob") as b:
        job = a.post("/v1/jobs", json={"scene": scene}).json()["jobs"][0]
        wait_job(a, job["id"])
        again = a.post("/v1/jobs", json={"scene": scene})
        assert again.headers["x-cache"] == "hit" and again.json()["jobs"][0]["cache_hit"]
        other = b.post("/v1/jobs", json={"scene": scene})
        assert other.status_code == 202
        assert other.headers["x-cache"] == "miss"
        bob_job = other.json()["jobs"][0]
        assert bob_job["cache_hit"] is False
        wait_job(b, bob_job["id"])
        assert b.get(f"/v1/jobs/{bob_job['id']}/image").status_code == 200
