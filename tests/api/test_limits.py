"""Server limits on a server configured small: oversized scenes (413/422, never started),
body size (Content-Length and chunked), the queue bound (429 + Retry-After) and the
time limit of synchronous renders (504)."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from conftest import CLEAN_EXIT, Server, start_server
from helpers import long_scene, settled_tiles, spec_scene, submit, tiles_rendered, variant, wait_job

LIMITS = {
    "TESSERA_LIMITS__MAX_PIXELS": "4000000",
    "TESSERA_LIMITS__MAX_OBJECTS": "20",
    "TESSERA_LIMITS__MAX_DEPTH_X_SAMPLES": "16",
    "TESSERA_LIMITS__MAX_BODY_BYTES": "65536",
    "TESSERA_LIMITS__MAX_BATCH": "4",
    "TESSERA_LIMITS__SYNC_TIMEOUT_S": "1",
    "TESSERA_JOBS__MAX_QUEUED": "2",
    "TESSERA_JOBS__RETRY_AFTER_S": "7",
}


@pytest.fixture(scope="module")
def limited(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(tmp_path_factory.mktemp("limited") / "data", env=LIMITS)
    try:
        yield srv
    finally:
        assert srv.stop() in CLEAN_EXIT


@pytest.fixture
def lc(limited: Server) -> Iterator[httpx.Client]:
    with limited.client() as c:
        yield c


def _renders(client: httpx.Client) -> float:
    total = 0.0
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("tessera_renders_total{"):
            total += float(line.rsplit(" ", 1)[1])
    return total


def _many_spheres(n: int) -> dict:
    s = spec_scene(16, 16)
    s["objects"] = [{"type": "sphere", "center": [i, 0, 0], "radius": 0.1} for i in range(n)]
    return s


def _nested(n: int) -> dict:
    s = spec_scene(16, 16)
    s["objects"] = [{"type": "group", "children": [{"type": "sphere"}] * (n - 1)}]
    return s


OVER = {
    "pixels": (spec_scene(2001, 2000), "image"),
    "objects": (_many_spheres(21), "objects"),
    "objects in groups": (_nested(21), "objects"),  # the group and its children count
    "depth x samples": (spec_scene(8, 8, samples=4, max_depth=5), "image.max_depth"),
    "adaptive samples": (
        spec_scene(8, 8, max_depth=2, adaptive={"threshold": 0.1, "max_samples": 9}),
        "image.max_depth",
    ),
}


@pytest.mark.parametrize("what", list(OVER))
def test_scene_over_a_limit_is_rejected_and_never_started(lc: httpx.Client, what: str) -> None:
    scene, path = OVER[what]
    renders, tiles, jobs = _renders(lc), tiles_rendered(lc), lc.get("/v1/jobs").json()["total"]
    r = lc.post("/v1/render", json=scene)
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert err["code"] == "limit_exceeded"
    assert path in [e["path"] for e in err["errors"]]
    r = lc.post("/v1/jobs", json={"scenes": [spec_scene(8, 8), scene]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "limit_exceeded"
    assert f"scenes[1].{path}" in [e["path"] for e in r.json()["error"]["errors"]]
    assert (_renders(lc), tiles_rendered(lc), lc.get("/v1/jobs").json()["total"]) == (
        renders,
        tiles,
        jobs,
    )


def test_at_the_limits_is_fine(lc: httpx.Client) -> None:
    # as jobs: a first render of a new kernel variant may compile for longer than the
    # 1 s time limit of synchronous renders on this server
    for scene in (
        spec_scene(500, 400),
        _many_spheres(20),
        spec_scene(8, 8, samples=4, max_depth=4),
    ):
        wait_job(lc, submit(lc, {"scene": scene})["id"])


def test_body_over_the_limit_is_413(lc: httpx.Client) -> None:
    big = spec_scene(8, 8)
    big["materials"]["padding"] = {"diffuse": [0.5, 0.5, 0.5]}
    big["textures"] = {"t": {"data": "A" * 70000}}
    r = lc.post("/v1/render", json=big)
    assert r.status_code == 413
    assert r.json()["error"]["code"] == "limit_exceeded"

    def chunks() -> Iterator[bytes]:  # no Content-Length: the limit is counted as it arrives
        yield b'{"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "textures": {"t": {"data": "'
        for _ in range(20):
            yield b"A" * 8192
        yield b'"}}}'

    r = lc.post("/v1/jobs", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    assert r.json()["error"]["code"] == "limit_exceeded"
    assert lc.get("/healthz").status_code == 200


def test_batch_over_the_limit(lc: httpx.Client) -> None:
    r = lc.post("/v1/jobs", json={"scenes": [spec_scene(8, 8)] * 5})
    assert r.status_code == 422
    assert r.json()["error"]["code"] == "limit_exceeded"
    assert r.json()["error"]["errors"][0]["path"] == "scenes"


def _slow_small(k: int) -> dict:
    """Within this server's limits and still many seconds long: 2000 x 2000, 16 samples,
    depth 1 (the tests that use it cancel it or let it time out)."""
    s = variant(long_scene(), k)
    s["image"].update(width=2000, height=2000, samples=16, max_depth=1)
    return s


def test_queue_full_is_429_with_retry_after(lc: httpx.Client) -> None:
    running = submit(lc, {"scene": _slow_small(1)})
    wait_job(lc, running["id"], ("running",))
    queued = [submit(lc, {"scene": variant(spec_scene(8, 8), k)}) for k in (2, 3)]
    try:
        r = lc.post("/v1/jobs", json={"scene": variant(spec_scene(8, 8), 4)})
        assert r.status_code == 429, r.text
        assert r.headers["retry-after"] == "7"
        assert r.json()["error"]["code"] == "queue_full"
        # a batch that does not fit is refused whole
        r = lc.post("/v1/jobs", json={"scenes": [variant(spec_scene(8, 8), 5)] * 2})
        assert r.status_code == 429
        # a result already stored needs no queue slot: still accepted
        done_scene = variant(spec_scene(8, 8), 6)
    finally:
        for j in [running, *queued]:
            lc.delete(f"/v1/jobs/{j['id']}")
    first = submit(lc, {"scene": done_scene})
    wait_job(lc, first["id"])
    blocker = submit(lc, {"scene": _slow_small(7)})
    fill = [submit(lc, {"scene": variant(spec_scene(8, 8), k)}) for k in (8, 9)]
    try:
        r = lc.post("/v1/jobs", json={"scene": done_scene})
        assert r.status_code == 202 and r.json()["jobs"][0]["cache_hit"] is True
    finally:
        for j in [blocker, *fill]:
            lc.delete(f"/v1/jobs/{j['id']}")
    # freed slots: accepted again
    ok = submit(lc, {"scene": variant(spec_scene(8, 8), 10)})
    wait_job(lc, ok["id"])


def test_sync_render_time_limit_is_504(lc: httpx.Client, limited: Server) -> None:
    # build the kernel variant first (a job has no time limit), so the limit meets the render
    warm = submit(lc, {"scene": _slow_small(12)})
    wait_job(lc, warm["id"], ("running",), min_tiles=1)
    lc.delete(f"/v1/jobs/{warm['id']}")
    wait_job(lc, warm["id"], ("canceled",))
    before = tiles_rendered(lc)
    # a scene that cannot finish within the limit (many seconds of work): the answer is the
    # limit's (no wall-clock bound here: how fast it answers is the bench's business)
    r = lc.post("/v1/render", json=_slow_small(11))
    assert r.status_code == 504, r.text
    assert r.json()["error"]["code"] == "render_timeout"
    assert "limit of 1 s" in r.json()["error"]["message"], r.text
    # the render stops: the tile counter settles well short of the image's 3969 tiles
    assert settled_tiles(lc) - before < 3969, "the timed-out render ran to the end"
    # and the server renders again: the small scene's variant built by a job first (a
    # build on a loaded machine can take longer than the 1 s limit itself; another
    # background, so the render below is not a cache hit)
    wait_job(lc, submit(lc, {"scene": variant(spec_scene(8, 8), 5)})["id"])
    assert lc.post("/v1/render", json=spec_scene(8, 8)).status_code == 200
