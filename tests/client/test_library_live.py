"""The client library against a real server (``tessera serve`` in a child process).

Renders really happen (PoCL): scenes are small, and made unique where a test must not be
answered from the server's result cache (``live_servers.unique``).
"""

from __future__ import annotations

import asyncio
import copy
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tessera_client
from live_servers import decode, example, invalid_scene, slow_scene, small_scene
from tessera_client import Client

MAGIC = {
    "png": b"\x89PNG\r\n\x1a\n",
    "jpeg": b"\xff\xd8\xff",
    "tiff": (b"II*\x00", b"MM\x00*"),
    "exr": b"v/1\x01",
    "hdr": b"#?",
}
WAIT_S = 180.0  # a cold kernel build plus the render, on a slow shared machine


def first_tile(job: tessera_client.Job, timeout: float = WAIT_S) -> tessera_client.TileEvent:
    """Follow ``job`` until its first tile event (it is then running)."""
    for event in job.events(timeout=timeout):
        if isinstance(event, tessera_client.TileEvent):
            return event
        if isinstance(event, tessera_client.DoneEvent):
            pytest.fail(f"job finished without a tile event: {job!r} {job.error}")
    pytest.fail("the event stream ended without a tile")


# --------------------------------------------------------------------------- render


def test_render_returns_png_and_stats(tc: Client) -> None:
    scene = small_scene()
    result = tc.render_result(scene)
    assert result.data.startswith(MAGIC["png"])
    assert result.content_type == "image/png"
    assert result.rays and result.rays >= 64 * 48
    assert result.render_seconds is not None and result.render_seconds >= 0
    assert result.scene_hash and result.cache_hit is False
    assert any("sphere" in f for f in result.features)  # the spec scene has spheres
    # The same scene again: the result cache answers (it is written just after the reply).
    for _ in range(50):
        again = tc.render_result(scene)
        if again.cache_hit:
            break
        time.sleep(0.1)
    assert again.cache_hit is True and again.scene_hash == result.scene_hash
    # The same pixels (the file's metadata may name another render's timings).
    assert (decode(again.data) == decode(result.data)).all()
    assert tc.render(scene) == result.data


@pytest.mark.parametrize("fmt", ["jpeg", "tiff", "exr", "hdr"])
def test_render_formats(tc: Client, fmt: str) -> None:
    data = tc.render(small_scene(32, 24), format=fmt)
    magic = MAGIC[fmt]
    assert data.startswith(magic if isinstance(magic, bytes) else tuple(magic)), data[:8]


def test_render_array(tc: Client) -> None:
    scene = small_scene(40, 30)
    linear = tc.render_array(scene)  # EXR: linear radiance
    assert linear.shape == (30, 40, 3) and linear.dtype.kind == "f"
    assert float(linear.max()) > 0.0
    srgb = tc.render_array(scene, format="png")
    assert srgb.shape == (30, 40, 3) and srgb.dtype.name == "uint8"
    as_float = tc.render_array(scene, format="png", dtype="float")
    assert as_float.dtype.name == "float32" and float(as_float.max()) <= 1.0


def test_render_passes_by_name(tc: Client) -> None:
    """image.passes: the client decodes every pass of the EXR by name (issue 22); the
    values are the server's own reference definitions (tests/api/test_passes_api.py)."""
    import numpy as np
    from tessera.reference import render_reference_passes
    from tessera.scene.parse import parse_scene

    plain = small_scene(40, 30)
    scene = copy.deepcopy(plain)
    scene["image"]["passes"] = ["color", "depth", "normal", "object_id"]
    got = tc.render_passes(scene)
    assert set(got) == {"color", "depth", "normal", "object_id"}
    assert got["color"].shape == (30, 40, 3) and got["depth"].shape == (30, 40)
    # the colour is the same, bit for bit, as the render without passes
    np.testing.assert_array_equal(got["color"], tc.render_array(plain, format="exr32"))
    ref = render_reference_passes(parse_scene(scene))
    same = got["object_id"] == ref["object_id"]
    assert same.mean() >= 0.99 and (ref["object_id"] >= 0).any()
    hit = same & (ref["object_id"] >= 0)
    np.testing.assert_allclose(got["depth"][hit], ref["depth"][hit], rtol=2e-5)
    np.testing.assert_allclose(got["normal"][hit], ref["normal"][hit], atol=2e-5)


def test_scene_as_file_text_and_model(tc: Client, tmp_path: Path) -> None:
    from tessera.scene import parse_scene

    scene = small_scene(32, 24)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    first = tc.render_result(scene)
    pixels = decode(first.data)
    # Each form sends the same scene: the same hash, the same pixels (a file's metadata
    # may differ: it names the timings of the render that made it).
    for same in (path, str(path), json.dumps(scene), parse_scene(scene)):
        result = tc.render_result(same)
        assert result.scene_hash == first.scene_hash, type(same)
        assert (decode(result.data) == pixels).all()


# --------------------------------------------------------------------------- jobs


def test_submit_wait_image(tc: Client) -> None:
    job = tc.submit(small_scene(), name="library-test", priority=1)
    assert isinstance(job, tessera_client.Job)
    assert job.status in ("queued", "running", "done") and job.name == "library-test"
    assert (job.width, job.height, job.priority) == (64, 48, 1)
    assert job.wait(timeout=WAIT_S) is job
    assert job.ok and job.finished_at is not None and job.progress.fraction == 1.0
    assert job.stats is not None and job.stats.rays >= 64 * 48
    png = job.image()
    assert png.startswith(MAGIC["png"])
    pixels = job.image_array(format="png")
    assert pixels.shape == (48, 64, 3)
    assert tc.get_job(job.id).status == "done"
    assert job.id in {j.id for j in tc.list_jobs(status="done", limit=500).jobs}
    assert job.id in {j.id for j in tc.iter_jobs(page_size=2)}


def test_events_cover_the_image_once(tc: Client) -> None:
    # Keep the job queued (one job runs at a time) until its stream is open: events are
    # not replayed, so a stream opened after the first tile would not see it.
    blocker = tc.submit(slow_scene(), priority=100)
    first_tile(blocker)
    job = tc.submit(small_scene(200, 150))
    stream = job.events(timeout=WAIT_S)
    events = [next(stream)]
    assert events[0].type == "status" and job.status == "queued"
    blocker.cancel()
    events += list(stream)
    assert events[-1].type == "done" and job.status == "done"
    tiles = [e for e in events if isinstance(e, tessera_client.TileEvent)]
    assert tiles, "no tile events"
    total = tiles[0].tiles_total
    assert len(tiles) == total == job.progress.tiles_total
    assert sorted(t.tiles_done for t in tiles) == list(range(1, total + 1))
    covered = sum(t.w * t.h for t in tiles)
    assert covered == 200 * 150
    assert len({(t.x, t.y) for t in tiles}) == total
    assert all(0 <= t.x < 200 and 0 <= t.y < 150 and t.device for t in tiles)


def test_partial_image_then_cancel(tc: Client) -> None:
    job = tc.submit(slow_scene())
    tile = first_tile(job)
    assert tile.tiles_total > tile.tiles_done
    partial = job.image(partial=True)
    assert partial.startswith(MAGIC["png"])
    with pytest.raises(tessera_client.Conflict) as info:
        job.image()  # not done, not partial: 409 with the server's message
    assert info.value.status_code == 409 and "partial" in info.value.message
    assert job.cancel() is job
    assert job.status == "canceled"
    assert job.wait(timeout=60).status == "canceled"
    with pytest.raises(tessera_client.JobCanceled):
        job.raise_for_status()
    with pytest.raises(tessera_client.Conflict):
        job.cancel()  # already finished


def test_partial_image_shows_final_pixels_or_black(tc: Client) -> None:
    """Through the library, a partial image shows each pixel either as the final image has
    it (its tile is done) or black (not rendered yet): a tile pasted flipped, shifted or at
    another brightness fails. The background is not black, so no final pixel is."""
    scene = small_scene(1280, 720, samples=144, background=[0.02, 0.03, 0.05])
    job = tc.submit(scene)
    first_tile(job)
    partial = job.image_array(partial=True)  # EXR: the linear values, as half floats
    final = job.wait(timeout=WAIT_S, raise_on_failure=True).image_array()
    assert partial.shape == final.shape == (720, 1280, 3)
    assert final.min(axis=2).min() > 0
    shown = (partial == final).all(axis=2)
    black = (partial == 0).all(axis=2)
    bad = ~shown & ~black
    assert not bad.any(), (
        f"{int(bad.sum())} pixels of the partial image are neither the final image's nor "
        f"black, first at (y, x) = {tuple(int(v) for v in np.argwhere(bad)[0])}"
    )
    assert 0 < shown.mean() < 1, shown.mean()  # some tiles done, not all


def test_batch(tc: Client) -> None:
    jobs = tc.submit([small_scene(32, 24), small_scene(48, 32)], priority=2, name="batch")
    assert [j.index for j in jobs] == [0, 1]
    assert jobs[0].batch is not None and jobs[0].batch == jobs[1].batch
    for job in jobs:
        job.wait(timeout=WAIT_S, raise_on_failure=True)
    assert [(j.width, j.height) for j in jobs] == [(32, 24), (48, 32)]


def test_wait_timeout_reports_the_last_state(tc: Client) -> None:
    job = tc.submit(slow_scene())
    try:
        with pytest.raises(tessera_client.WaitTimeout) as info:
            job.wait(timeout=0.5)
        assert info.value.job.status in ("queued", "running")
    finally:
        job.cancel()


def test_async_client(live_server: Any) -> None:
    async def main() -> None:
        async with tessera_client.AsyncClient(live_server.url) as ac:
            png = await ac.render(small_scene(32, 24))
            assert png.startswith(MAGIC["png"])
            job = await ac.submit(small_scene(640, 480, samples=4))  # 300 tiles, ~1 s
            kinds = [e.type async for e in job.events(timeout=WAIT_S)]
            assert kinds[0] == "status" and kinds[-1] == "done"
            assert job.ok
            assert (await job.image()).startswith(MAGIC["png"])
            assert (await ac.get_job(job.id)).status == "done"
            assert any(d.healthy for d in await ac.devices())

    asyncio.run(main())


# --------------------------------------------------------------------------- errors


def test_invalid_scene_errors_carry_field_paths(tc: Client) -> None:
    scene, path = invalid_scene()
    with pytest.raises(tessera_client.SceneRejected) as info:
        tc.render(scene)
    err = info.value
    assert err.status_code == 422 and err.code == "scene_invalid"
    assert [e.path for e in err.errors] == [path]
    assert "greater than 0" in err.errors[0].message
    assert path in str(err)
    # A submit names the scene inside the body; a batch names its index.
    with pytest.raises(tessera_client.SceneRejected) as info:
        tc.submit(scene)
    assert [e.path for e in info.value.errors] == [f"scene.{path}"]
    with pytest.raises(tessera_client.SceneRejected) as info:
        tc.submit([small_scene(), scene])
    assert [e.path for e in info.value.errors] == [f"scenes[1].{path}"]


def test_other_errors(tc: Client, tmp_path: Path) -> None:
    with pytest.raises(tessera_client.BadFormat):
        tc.render(small_scene(), format="gif")
    with pytest.raises(tessera_client.NotFound) as info:
        tc.get_job("j_does_not_exist")
    assert info.value.status_code == 404 and info.value.code == "not_found"
    with pytest.raises(tessera_client.LimitExceeded) as info:
        tc.render(small_scene(16384, 16384))
    assert info.value.errors and info.value.errors[0].path == "image"
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(tessera_client.SceneRejected, match="malformed JSON"):
        tc.render(bad)
    with pytest.raises(tessera_client.NotFound):
        tc.example("no-such-example")


def test_unreachable_server() -> None:
    with Client("http://127.0.0.1:9", retry=tessera_client.Retry(connect=0)) as c:
        with pytest.raises(tessera_client.TransportError):
            c.devices()
        assert c.health() is False


# --------------------------------------------------------------------------- other routes


def test_devices_and_examples(tc: Client) -> None:
    devices = tc.devices()
    assert devices and all(isinstance(d, tessera_client.Device) for d in devices)
    assert any(d.healthy for d in devices)
    names = tc.examples()
    assert "spec" in names
    assert tc.example("spec") == example("spec")
    assert tc.health() is True


# --------------------------------------------------------------------------- servers of their own


def test_bearer_token(server_factory: Any) -> None:
    srv = server_factory(env={"TESSERA_API_KEYS": "key-one,key-two"})
    with Client(srv.url, retry=0) as anonymous:
        assert anonymous.health() is True  # /healthz needs no token
        with pytest.raises(tessera_client.Unauthorized) as info:
            anonymous.devices()
        assert info.value.status_code == 401
    with Client(srv.url, token="wrong") as wrong, pytest.raises(tessera_client.Unauthorized):
        wrong.list_jobs()
    with Client(srv.url, token="key-one") as one, Client(srv.url, token="key-two") as two:
        job = one.submit(small_scene(16, 16))
        assert one.get_job(job.id).id == job.id
        with pytest.raises(tessera_client.NotFound):
            two.get_job(job.id)  # another token's job does not exist for it
        assert job.id not in {j.id for j in two.list_jobs().jobs}
        assert job.wait(timeout=WAIT_S).ok


def test_retry_on_429_against_a_full_queue(server_factory: Any) -> None:
    srv = server_factory(env={"TESSERA_JOBS__MAX_QUEUED": "1", "TESSERA_JOBS__RETRY_AFTER_S": "1"})
    with Client(srv.url) as c:
        running = c.submit(slow_scene())
        first_tile(running)  # it runs: the queue is empty again
        queued = c.submit(slow_scene())  # the queue is full now
        with Client(srv.url, retry=0) as impatient:
            with pytest.raises(tessera_client.QueueFull) as info:
                impatient.submit(small_scene())
            assert info.value.status_code == 429 and info.value.retry_after == 1.0
        # A patient client retries after each Retry-After until a slot frees up.
        threading.Timer(1.5, queued.cancel).start()
        t0 = time.monotonic()
        job = c.submit(small_scene())
        assert time.monotonic() - t0 >= 1.0
        assert job.status == "queued"
        running.cancel()
        assert job.wait(timeout=WAIT_S).ok
