"""Hostile clients against the server-wide limits of issue 27, on real servers on
127.0.0.1: memory admission (413 / 429 naming memory.budget_bytes, the budget back to
zero after a 504 or a disconnect, the API's RSS back near its start after a storm of
progressive renders). Never a 5xx other than the 504 asked for."""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from conftest import Server, start_server
from helpers import spec_scene, wait_job

MB = 1024 * 1024


def _rss(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("VmRSS")


# ---------------------------------------------------------------- memory admission

BUDGET = 64 * MB


@pytest.fixture(scope="module")
def budgeted(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(
        tmp_path_factory.mktemp("budgeted") / "data",
        env={
            "TESSERA_MEMORY__BUDGET_BYTES": str(BUDGET),
            "TESSERA_MEMORY__WAIT_S": "0.5",
            "TESSERA_MEMORY__RETRY_AFTER_S": "4",
            "TESSERA_LIMITS__SYNC_TIMEOUT_S": "4",
            "TESSERA_CACHE__ENABLED": "false",
        },
    )
    try:
        yield srv
    finally:
        srv.stop()


def _memory(c: httpx.Client) -> dict[str, float]:
    text = c.get("/metrics").text
    return {k: float(v) for k, v in re.findall(r"^tessera_memory_(\w+) ([\d.e+]+)$", text, re.M)}


def _settles_to_zero(c: httpx.Client, timeout: float = 15.0) -> dict[str, float]:
    deadline = time.monotonic() + timeout
    while True:
        m = _memory(c)
        if m["used_bytes"] == 0 and m["renders"] == 0:
            return m
        if time.monotonic() > deadline:
            raise AssertionError(f"the budget still holds {m} {timeout} s later")
        time.sleep(0.1)


def test_a_render_larger_than_the_budget_is_413_naming_it(budgeted: Server) -> None:
    with budgeted.client() as c:
        for image in ({}, {"quality": {"metric": "rmse", "target": 0.01}}):
            r = c.post("/v1/render", json=spec_scene(2048, 2048, **image))
            assert r.status_code == 413, r.text[:300]
            err = r.json()["error"]
            assert err["code"] == "limit_exceeded"
            assert "memory.budget_bytes" in err["message"]
            assert "TESSERA_MEMORY__BUDGET_BYTES" in err["message"]
            assert err["errors"] and err["errors"][0]["path"]
        r = c.post("/v1/jobs", json={"scene": spec_scene(2048, 2048)})
        job = r.json()["jobs"][0]
        failed = wait_job(c, job["id"], ("failed",), timeout=60)
        assert "memory.budget_bytes" in failed["error"], failed["error"]
        assert c.post("/v1/render", json=spec_scene(32, 32)).status_code == 200


def test_a_full_budget_is_429_with_retry_after_and_a_504_gives_it_back(budgeted: Server) -> None:
    # 800x540 at 196 samples: ~31 MB each (two fit in 64 MB, three do not), far more than
    # 4 s of rendering (504)
    big = spec_scene(800, 540, samples=196)
    pid = budgeted.proc.pid
    with budgeted.client() as c:
        _settles_to_zero(c)
        rss0 = _rss(pid)
        results: dict[str, httpx.Response] = {}

        def post(name: str, scene: dict) -> None:
            with budgeted.client() as own:
                results[name] = own.post("/v1/render", json=scene)

        scenes = {
            f"r{k}": dict(big, image=dict(big["image"], background=[0, 0, k / 100]))
            for k in range(3)
        }
        threads = [threading.Thread(target=post, args=item) for item in scenes.items()]
        for t in threads:
            t.start()
            time.sleep(0.15)
        for t in threads:
            t.join(60)
        statuses = sorted(r.status_code for r in results.values())
        assert statuses == [429, 504, 504], [
            (r.status_code, r.text[:200]) for r in results.values()
        ]
        busy = next(r for r in results.values() if r.status_code == 429)
        assert busy.headers["retry-after"] == "4"
        err = busy.json()["error"]
        assert err["code"] == "memory_busy" and "TESSERA_MEMORY__BUDGET_BYTES" in err["message"]
        assert err["errors"][0]["path"] == "memory.budget_bytes"
        m = _settles_to_zero(c)
        assert 0 < m["peak_bytes"] <= BUDGET
        assert _rss(pid) - rss0 <= 64 * MB, (rss0, _rss(pid))


def test_a_client_that_goes_away_frees_its_share_at_once(budgeted: Server) -> None:
    with budgeted.client() as c:
        _settles_to_zero(c)
        with pytest.raises(httpx.ReadTimeout):
            with budgeted.client(timeout=httpx.Timeout(10, read=0.4)) as gone:
                gone.post("/v1/render", json=spec_scene(800, 540, samples=196))
        t0 = time.monotonic()
        _settles_to_zero(c, timeout=2.0)  # well before its 4 s limit would have stopped it
        print(f"[memory] freed {time.monotonic() - t0:.2f} s after the disconnect")


def test_a_progressive_storm_leaves_the_api_where_it_was(budgeted: Server) -> None:
    pid = budgeted.proc.pid
    with budgeted.client() as c:
        _settles_to_zero(c)
        warm = spec_scene(256, 256, quality={"metric": "rmse", "target": 1e-9}, budget_ms=300)
        assert c.post("/v1/render", json=warm).status_code == 200
        rss0 = _rss(pid)

        def one(k: int) -> int:
            scene = spec_scene(320, 240, quality={"metric": "rmse", "target": 1e-9}, budget_ms=400)
            scene["image"]["background"] = [k / 1000, 0, 0]
            with budgeted.client() as own:
                return own.post("/v1/render", json=scene).status_code

        with ThreadPoolExecutor(12) as ex:
            codes = list(ex.map(one, range(36)))
        assert set(codes) <= {200, 429}, codes
        assert codes.count(200) >= 2, codes
        _settles_to_zero(c)
        time.sleep(0.5)
        grown = _rss(pid) - rss0
        print(f"[rss] after the storm: {grown / MB:+.1f} MB ({codes.count(200)} rendered)")
        assert grown <= 64 * MB
        assert c.get("/healthz").status_code == 200
