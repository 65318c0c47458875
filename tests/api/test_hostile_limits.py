"""Hostile clients against the server-wide limits of issue 27, on real servers on
127.0.0.1: connection limits per client address and per tenant (a JSON 429 with
Retry-After naming the setting, health and readiness still answered), the API
description behind a token, per-tenant /metrics, memory admission (413 / 429 naming
memory.budget_bytes, the budget back to zero after a 504 or a disconnect, the API's RSS
back near its start after a storm of progressive renders) and partial images shared by
concurrent pollers. Never a 5xx other than the 504 asked for."""

from __future__ import annotations

import base64
import contextlib
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from conftest import Server, start_server
from helpers import long_scene, spec_scene, submit, tiles_rendered, wait_job

MB = 1024 * 1024
KEYS = {"alice": "alice-key-0123456789", "bob": "bob-key-0123456789"}
ADMIN = "admin-key-0123456789"


def _rss(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("VmRSS")


def _limit_error(r: httpx.Response, setting: str) -> dict:
    assert r.status_code == 429, (r.status_code, r.text[:300])
    assert r.headers["content-type"].startswith("application/json")
    assert int(r.headers["retry-after"]) >= 1
    body = r.json()["error"]
    assert body["code"] == "too_many_requests", body
    assert f"connections.{setting}" in body["message"], body
    assert f"TESSERA_CONNECTIONS__{setting.upper()}" in body["message"], body
    assert [e["path"] for e in body["errors"]] == [f"connections.{setting}"], body
    return body


# ---------------------------------------------------------------- connection limits


@pytest.fixture(scope="module")
def limited(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(
        tmp_path_factory.mktemp("limited") / "data",
        env={
            "TESSERA_API_KEYS": ",".join(KEYS.values()),
            "TESSERA_AUTH__ADMIN_KEYS": ADMIN,
            "TESSERA_CONNECTIONS__MAX_STREAMS_PER_TENANT": "2",
            "TESSERA_CONNECTIONS__MAX_STREAMS_PER_CLIENT": "3",
            "TESSERA_CONNECTIONS__MAX_REQUESTS_PER_CLIENT": "5",
            "TESSERA_CONNECTIONS__RETRY_AFTER_S": "3",
        },
    )
    try:
        yield srv
    finally:
        srv.stop()


def _open_stream(stack: contextlib.ExitStack, srv: Server, token: str, job_id: str):
    c = stack.enter_context(srv.client(token, timeout=30))
    r = stack.enter_context(c.stream("GET", f"/v1/jobs/{job_id}/events"))
    return r


def _slow_request(srv: Server, token: str) -> socket.socket:
    """A request whose body never finishes arriving (in progress until closed)."""
    s = socket.create_connection(("127.0.0.1", srv.port))
    s.sendall(
        b"POST /v1/render HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        + f"Authorization: Bearer {token}\r\nContent-Length: 1000\r\n\r\n{{".encode()
    )
    return s


def test_streams_and_requests_per_tenant_and_client_are_429_health_still_answers(
    limited: Server,
) -> None:
    alice, bob = KEYS["alice"], KEYS["bob"]
    with limited.client(alice) as a, limited.client(bob) as b:
        ja = submit(a, {"scene": long_scene(1)})["id"]
        jb = submit(b, {"scene": long_scene(2)})["id"]
        try:
            with contextlib.ExitStack() as stack:
                for _ in range(2):
                    assert _open_stream(stack, limited, alice, ja).status_code == 200
                # alice's third stream: her tenant's limit (2)
                _limit_error(a.get(f"/v1/jobs/{ja}/events"), "max_streams_per_tenant")
                # bob's first is fine; his second is past this address's limit (3)
                assert _open_stream(stack, limited, bob, jb).status_code == 200
                _limit_error(b.get(f"/v1/jobs/{jb}/events"), "max_streams_per_client")
                # plain requests still pass (3 streams + this one < 5) ...
                assert a.get(f"/v1/jobs/{ja}").status_code == 200
                # ... until two slow bodies fill the address's 5 requests in progress
                socks = [_slow_request(limited, alice), _slow_request(limited, bob)]
                try:
                    time.sleep(0.5)
                    _limit_error(a.get(f"/v1/jobs/{ja}"), "max_requests_per_client")
                    for path in ("/healthz", "/readyz"):
                        assert httpx.get(limited.url + path, timeout=10).status_code == 200
                finally:
                    for s in socks:
                        s.close()
            # everything closed: the counts are back (streams end with their clients)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                r = a.get(f"/v1/jobs/{ja}/events", timeout=httpx.Timeout(5, read=0.5))
                if r.status_code != 429:
                    break
                time.sleep(0.2)
        except httpx.ReadTimeout:
            pass  # the stream opened (200) and keeps going: the limit no longer refuses it
        finally:
            a.delete(f"/v1/jobs/{ja}")
            b.delete(f"/v1/jobs/{jb}")
        with limited.client(alice) as again:
            with again.stream("GET", f"/v1/jobs/{ja}/events") as r:
                assert r.status_code == 200
    assert limited.proc.poll() is None


# ---------------------------------------------------------------- API description


@pytest.mark.parametrize("path", ["/openapi.json", "/docs", "/redoc"])
def test_the_api_description_needs_a_token_when_keys_are_set(limited: Server, path: str) -> None:
    r = httpx.get(limited.url + path, timeout=10)
    assert r.status_code == 401, (r.status_code, r.text[:200])
    assert r.json()["error"]["code"] == "unauthorized"
    r = httpx.get(limited.url + path, headers={"Authorization": "Bearer wrong"}, timeout=10)
    assert r.status_code == 401
    with limited.client(KEYS["bob"]) as c:
        assert c.get(path).status_code == 200


@pytest.fixture(scope="module")
def crowded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """Keys with a public API description, 2 requests per tenant, 4 on the server."""
    srv = start_server(
        tmp_path_factory.mktemp("crowded") / "data",
        env={
            "TESSERA_API_KEYS": ",".join(KEYS.values()),
            "TESSERA_AUTH__PUBLIC_DOCS": "true",
            "TESSERA_CONNECTIONS__MAX_REQUESTS_PER_TENANT": "2",
            "TESSERA_HTTP__MAX_CONNECTIONS": "4",
        },
    )
    try:
        yield srv
    finally:
        srv.stop()


def test_requests_per_tenant_then_per_server_health_still_answers(crowded: Server) -> None:
    assert httpx.get(crowded.url + "/openapi.json", timeout=10).status_code == 200  # public
    alice, bob = KEYS["alice"], KEYS["bob"]
    socks = [_slow_request(crowded, alice), _slow_request(crowded, alice)]
    try:
        time.sleep(0.5)
        with crowded.client(alice) as a, crowded.client(bob) as b:
            _limit_error(a.get("/v1/devices"), "max_requests_per_tenant")
            assert b.get("/v1/devices").status_code == 200  # another tenant is not refused
            socks += [_slow_request(crowded, bob), _slow_request(crowded, bob)]
            time.sleep(0.5)
            r = b.get("/v1/devices")  # 4 in progress: the server's limit
            assert r.status_code == 503, (r.status_code, r.text[:300])
            assert r.headers["content-type"].startswith("application/json")
            assert "retry-after" in r.headers
            err = r.json()["error"]
            assert "http.max_connections" in err["message"]
            assert "TESSERA_HTTP__MAX_CONNECTIONS" in err["message"]
            assert [e["path"] for e in err["errors"]] == ["http.max_connections"]
            for path in ("/healthz", "/readyz"):
                assert httpx.get(crowded.url + path, timeout=10).status_code == 200
    finally:
        for s in socks:
            s.close()
    time.sleep(0.5)
    with crowded.client(alice) as a:
        assert a.get("/v1/devices").status_code == 200  # counts freed with the connections


# ---------------------------------------------------------------- per-tenant metrics


def _count(text: str, route: str, method: str = "GET", status: str = "200") -> float:
    total = 0.0
    for line in text.splitlines():
        if not line.startswith("tessera_http_requests_total{"):
            continue
        labels = dict(re.findall(r'(\w+)="([^"]*)"', line))
        if labels == {"method": method, "route": route, "status": status}:
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_a_tenant_sees_its_own_counts_an_admin_the_server_s(limited: Server) -> None:
    with (
        limited.client(KEYS["alice"]) as a,
        limited.client(KEYS["bob"]) as b,
        limited.client(ADMIN) as admin,
    ):
        before_a = _count(a.get("/metrics").text, "/v1/devices")
        before_all = _count(admin.get("/metrics").text, "/v1/devices")
        for _ in range(3):
            assert a.get("/v1/devices").status_code == 200
        for _ in range(5):
            assert b.get("/v1/devices").status_code == 200
        mine = a.get("/metrics")
        assert mine.status_code == 200
        assert _count(mine.text, "/v1/devices") - before_a == 3  # not bob's 5
        assert "tessera_memory_budget_bytes" not in mine.text  # server-wide: admins only
        server = admin.get("/metrics").text
        assert _count(server, "/v1/devices") - before_all == 8
        assert "tessera_memory_budget_bytes" in server
        # alice's jobs gauge counts her jobs only: bob's canceled job is not in it
        jobs = dict(re.findall(r'tessera_jobs\{state="(\w+)"\} ([\d.e+]+)', mine.text))
        everyone = dict(re.findall(r'tessera_jobs\{state="(\w+)"\} ([\d.e+]+)', server))
        assert sum(map(float, jobs.values())) < sum(map(float, everyone.values()))
    assert httpx.get(limited.url + "/metrics", timeout=10).status_code == 401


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


# ---------------------------------------------------------------- partial images


def test_concurrent_partial_polls_share_one_snapshot_per_step(budgeted: Server) -> None:
    with budgeted.client() as c:
        job = submit(c, {"scene": spec_scene(640, 480, samples=196)})
        try:
            wait_job(c, job["id"], ("running",), timeout=60, min_tiles=1)

            def poll(_: int) -> httpx.Response:
                with budgeted.client() as own:
                    return own.get(f"/v1/jobs/{job['id']}/image", params={"partial": 1})

            with ThreadPoolExecutor(8) as ex:
                got = list(ex.map(poll, range(8)))
            assert all(r.status_code == 200 for r in got), [r.status_code for r in got]
            # one snapshot shared: the same bytes and the same progress for all of them,
            # while tiles keep landing between the requests
            assert len({r.content for r in got}) == 1
            assert len({r.headers.get("x-tiles-done") for r in got}) == 1
            # the running job holds its share of the memory budget ...
            m = _memory(c)
            assert m["renders"] == 1 and m["used_bytes"] >= 640 * 480 * 32, m
        finally:
            c.delete(f"/v1/jobs/{job['id']}")
        _settles_to_zero(c)  # ... and a cancel gives it back


# ---------------------------------------------------------------- render worker deaths


def _vm_peak(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmPeak:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("VmPeak")


def _worker_pid(c: httpx.Client) -> int:
    return c.get("/v1/devices").json()["devices"][0]["worker_pid"]


def _renders_again_within(c: httpx.Client, seconds: float) -> float:
    """Seconds until a small render is 200 again (and the device healthy)."""
    t0 = time.monotonic()
    while True:
        r = c.post("/v1/render", json=spec_scene(24, 16))
        if r.status_code == 200:
            break
        assert r.status_code < 500 or r.status_code == 503, (r.status_code, r.text[:300])
        assert time.monotonic() - t0 < seconds, (r.status_code, r.text[:300])
        time.sleep(0.1)
    took = time.monotonic() - t0
    assert took < seconds
    assert all(d["healthy"] for d in c.get("/v1/devices").json()["devices"])
    return took


@pytest.fixture(scope="module")
def worker_limited(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A server whose render worker may use 48 MiB more address space than one that has
    opened its devices and rendered a small scene (measured on a first server)."""
    root = tmp_path_factory.mktemp("worker_limited")
    probe = start_server(root / "probe")
    try:
        with probe.client() as c:
            assert c.post("/v1/render", json=spec_scene(64, 64)).status_code == 200
            peak = _vm_peak(_worker_pid(c))
    finally:
        probe.stop()
    srv = start_server(
        root / "data",
        env={
            "TESSERA_LIMITS__RENDER_WORKER_MEMORY_BYTES": str(peak + 48 * MB),
            "TESSERA_LIMITS__MAX_TEXTURE_BYTES": str(256 * MB),
            "TESSERA_LIMITS__MAX_SCENE_TEXTURE_BYTES": str(256 * MB),
            "TESSERA_CACHE__ENABLED": "false",
        },
    )
    try:
        yield srv
    finally:
        srv.stop()


def test_a_scene_too_large_for_the_render_worker_is_413_and_the_device_stays(
    worker_limited: Server,
) -> None:
    from test_hostile import png  # the hand-written PNG (no big image in this process)

    scene = spec_scene(32, 32)
    # 4096 x 2048 texels: ~100 MiB as float32, twice the worker's 48 MiB of room
    scene["textures"] = {"big": {"data": base64.b64encode(png(4096, 2048, 128)).decode()}}
    scene["materials"]["red"]["texture"] = {"image": "big"}
    with worker_limited.client(timeout=120) as c:
        pid = _worker_pid(c)
        r = c.post("/v1/render", json=scene)
        assert r.status_code == 413, (r.status_code, r.text[:400])
        err = r.json()["error"]
        assert err["code"] == "limit_exceeded"
        assert err["errors"][0]["path"] == "limits.render_worker_memory_bytes"
        assert "TESSERA_LIMITS__RENDER_WORKER_MEMORY_BYTES" in err["message"]
        took = _renders_again_within(c, 10.0)
        print(f"[recovery] rendering again {took:.2f} s after the 413")
        assert _worker_pid(c) != pid


def test_a_killed_render_worker_is_that_render_s_422_and_rendering_resumes(
    worker_limited: Server,
) -> None:
    with worker_limited.client(timeout=120) as c:
        pid = _worker_pid(c)
        before = tiles_rendered(c)
        out: list[httpx.Response] = []

        def render() -> None:
            with worker_limited.client(timeout=120) as own:
                out.append(own.post("/v1/render", json=spec_scene(640, 480, samples=16)))

        t = threading.Thread(target=render)
        t.start()
        deadline = time.monotonic() + 30
        while tiles_rendered(c) == before:  # its tiles are landing: the next are in flight
            assert time.monotonic() < deadline and t.is_alive(), "the render never started"
            time.sleep(0.02)
        os.kill(pid, signal.SIGKILL)
        t.join(60)
        r = out[0]
        assert r.status_code == 422, (r.status_code, r.text[:400])
        err = r.json()["error"]
        assert err["code"] == "render_crashed" and "SIGKILL" in err["message"]
        took = _renders_again_within(c, 10.0)
        print(f"[recovery] rendering again {took:.2f} s after the kill")
