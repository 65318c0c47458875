"""/v1/jobs against a real server: submit, batch, list, priority order, idempotent
submits, the result cache, cancellation (queued and running), partial images, SSE."""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import httpx
import numpy as np
from conftest import Server
from helpers import (
    compare_with_reference,
    decode,
    long_scene,
    settled_tiles,
    spec_scene,
    submit,
    tiles_rendered,
    variant,
    wait_job,
)

JOB_KEYS = {
    "id",
    "name",
    "batch",
    "index",
    "status",
    "priority",
    "format",
    "created_at",
    "started_at",
    "finished_at",
    "progress",
    "error",
    "stats",
    "width",
    "height",
    "links",
}


def test_submit_run_and_fetch(client: httpx.Client) -> None:
    scene = variant(spec_scene(64, 48), 1)
    r = client.post("/v1/jobs", json={"scene": scene, "name": "one", "priority": 3})
    assert r.status_code == 202, r.text
    body = r.json()
    (job,) = body["jobs"]
    assert body["ids"] == [job["id"]]
    assert JOB_KEYS <= set(job)
    assert job["id"].startswith("j_") and job["batch"] is None and job["index"] == 0
    assert job["name"] == "one" and job["priority"] == 3 and job["format"] == "png"
    assert (job["width"], job["height"]) == (64, 48)
    assert job["links"] == {
        "self": f"/v1/jobs/{job['id']}",
        "image": f"/v1/jobs/{job['id']}/image",
        "events": f"/v1/jobs/{job['id']}/events",
    }
    assert r.headers["location"] == job["links"]["self"]
    # committed before the 202: it is there at once
    assert client.get(job["links"]["self"]).status_code == 200

    done = wait_job(client, job["id"])
    assert done["error"] is None
    assert done["progress"]["tiles_done"] == done["progress"]["tiles_total"] == 4  # 64x48, 32 px
    assert done["created_at"] <= done["started_at"] <= done["finished_at"]
    assert done["stats"]["width"] == 64 and done["stats"]["rays"] >= 64 * 48
    img = client.get(done["links"]["image"])
    assert img.status_code == 200 and img.headers["content-type"] == "image/png"
    compare_with_reference(img.content, "png", scene)
    # other formats are encoded from the stored linear image
    for fmt in ("exr", "tiff", "jpeg"):
        other = client.get(done["links"]["image"], params={"format": fmt})
        assert other.status_code == 200, other.text
        compare_with_reference(other.content, fmt, scene)
    via_accept = client.get(done["links"]["image"], headers={"Accept": "image/x-exr"})
    assert via_accept.headers["content-type"] == "image/x-exr"


def test_batch_of_frames(client: httpx.Client) -> None:
    frames = []
    for k in range(3):
        s = spec_scene(48, 32)
        s["objects"][1]["center"] = [0.4 * k - 0.4, 1, 0]  # the mirror sphere moves
        frames.append(s)
    r = client.post("/v1/jobs", json={"scenes": frames, "name": "anim", "format": "exr32"})
    assert r.status_code == 202, r.text
    jobs = r.json()["jobs"]
    assert [j["index"] for j in jobs] == [0, 1, 2]
    assert len({j["batch"] for j in jobs}) == 1 and jobs[0]["batch"].startswith("b_")
    assert all(j["name"] == "anim" and j["format"] == "exr32" for j in jobs)
    for job, scene in zip(jobs, frames, strict=True):
        wait_job(client, job["id"])
        img = client.get(f"/v1/jobs/{job['id']}/image")
        assert img.headers["content-type"] == "image/x-exr"
        compare_with_reference(img.content, "exr32", scene)


def test_list_filter_and_pages(client: httpx.Client) -> None:
    ids = [submit(client, {"scene": variant(spec_scene(16, 16), 10 + k)})["id"] for k in range(3)]
    for i in ids:
        wait_job(client, i)
    page = client.get("/v1/jobs", params={"status": "done", "limit": 2}).json()
    assert page["limit"] == 2 and page["offset"] == 0 and page["total"] >= 3
    assert [j["id"] for j in page["jobs"]] == ids[::-1][:2]  # newest first
    nxt = client.get("/v1/jobs", params={"status": "done", "limit": 2, "offset": 2}).json()
    assert nxt["jobs"][0]["id"] == ids[0]
    assert all(j["status"] == "done" for j in page["jobs"] + nxt["jobs"])
    both = client.get("/v1/jobs", params=[("status", "queued,done"), ("status", "running")]).json()
    assert both["total"] >= page["total"]
    assert client.get("/v1/jobs", params={"status": "failed"}).json()["total"] == 0


def test_priority_then_submission_order(client: httpx.Client, blocker: dict) -> None:
    low1 = submit(client, {"scene": variant(spec_scene(16, 16), 21), "priority": -5})
    low2 = submit(client, {"scene": variant(spec_scene(16, 16), 22), "priority": -5})
    high = submit(client, {"scene": variant(spec_scene(16, 16), 23), "priority": 5})
    mid = submit(client, {"scene": variant(spec_scene(16, 16), 24)})
    for j in (low1, low2, high, mid):
        assert client.get(f"/v1/jobs/{j['id']}").json()["status"] == "queued"
    client.delete(f"/v1/jobs/{blocker['id']}")
    started = {
        name: wait_job(client, j["id"])["started_at"]
        for name, j in {"low1": low1, "low2": low2, "high": high, "mid": mid}.items()
    }
    assert sorted(started, key=started.__getitem__) == ["high", "mid", "low1", "low2"]


def test_cancel_a_running_job_stops_its_tiles(client: httpx.Client) -> None:
    job = submit(client, {"scene": long_scene(1)})
    wait_job(client, job["id"], ("running",), min_tiles=2)
    r = client.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "canceled"
    tiles = settled_tiles(client)  # a tile already on the device may still land
    time.sleep(1.0)
    assert tiles_rendered(client) == tiles, "tiles kept rendering after the cancel"
    final = wait_job(client, job["id"], ("canceled",))
    assert final["progress"]["tiles_done"] < final["progress"]["tiles_total"]
    # finished means finished: no second cancel, no image
    again = client.delete(f"/v1/jobs/{job['id']}")
    assert again.status_code == 409 and again.json()["error"]["code"] == "conflict"
    img = client.get(f"/v1/jobs/{job['id']}/image")
    assert img.status_code == 409 and img.json()["error"]["code"] == "conflict"
    # the next job runs normally
    after = submit(client, {"scene": variant(spec_scene(16, 16), 31)})
    wait_job(client, after["id"])


def test_cancel_a_queued_job_never_starts_it(client: httpx.Client, blocker: dict) -> None:
    queued = submit(client, {"scene": variant(spec_scene(16, 16), 41)})
    r = client.delete(f"/v1/jobs/{queued['id']}")
    assert r.status_code == 200 and r.json()["status"] == "canceled"
    client.delete(f"/v1/jobs/{blocker['id']}")
    later = submit(client, {"scene": variant(spec_scene(16, 16), 42)})
    wait_job(client, later["id"])  # the queue moved on past the canceled job
    job = client.get(f"/v1/jobs/{queued['id']}").json()
    assert job["status"] == "canceled" and job["started_at"] is None and job["attempts"] == 0


def test_partial_image_while_running(client: httpx.Client, blocker: dict) -> None:
    url = f"/v1/jobs/{blocker['id']}/image"
    r = client.get(url)
    assert r.status_code == 409 and r.json()["error"]["code"] == "conflict"
    wait_job(client, blocker["id"], ("running",), min_tiles=20)
    r = client.get(url, params={"partial": 1})
    assert r.status_code == 200, r.text
    assert r.headers["x-partial"] == "1" and r.headers["x-job-status"] == "running"
    done, total = int(r.headers["x-tiles-done"]), int(r.headers["x-tiles-total"])
    assert 20 <= done < total == 2040
    img = decode(r.content, "png")
    assert img.shape == (1080, 1920, 3)
    lit = (img.max(axis=2) > 0).mean()  # rendered tiles show the scene, the rest is black
    assert 0 < lit < 1
    exr = client.get(url, params={"partial": 1, "format": "exr"})
    assert exr.status_code == 200 and exr.headers["content-type"] == "image/x-exr"


def _cells(h: int, w: int, size: int = 32) -> list[tuple[slice, slice]]:
    """The 32-px tile grid of the test server (TESSERA_TILE_SIZE=32)."""
    return [
        (slice(y, min(y + size, h)), slice(x, min(x + size, w)))
        for y in range(0, h, size)
        for x in range(0, w, size)
    ]


def test_partial_image_shows_the_final_pixels_of_its_done_tiles(client: httpx.Client) -> None:
    """What a partial image shows, tile by tile: the final image's pixels (a done tile) or
    black (not yet rendered), as many done tiles as X-Tiles-Done says. The background is
    not black, so every done tile differs from a black one; a tile pasted flipped, shifted
    or at another brightness is neither."""
    scene = long_scene()
    scene["image"]["background"] = [0.02, 0.03, 0.05 + 1e-4 * (int(time.time()) % 997)]
    job = submit(client, {"scene": scene})
    url = f"/v1/jobs/{job['id']}/image"
    try:
        wait_job(client, job["id"], ("running",), min_tiles=20)
        snaps = {}
        for fmt in ("png", "exr"):
            r = client.get(url, params={"partial": 1, "format": fmt})
            assert r.status_code == 200, r.text
            assert r.headers["x-job-status"] == "running"
            snaps[fmt] = decode(r.content, fmt), int(r.headers["x-tiles-done"])
        wait_job(client, job["id"], timeout=300)
    finally:
        client.delete(f"/v1/jobs/{job['id']}")
    for fmt, (partial, done) in snaps.items():
        final = decode(client.get(url, params={"format": fmt}).content, fmt)
        assert partial.shape == final.shape == (1080, 1920, 3)
        shown = 0
        for cell in _cells(1080, 1920):
            if np.array_equal(partial[cell], final[cell]):
                shown += 1
            else:
                assert not partial[cell].any(), (
                    f"{fmt}: tile at y={cell[0].start} x={cell[1].start} shows pixels that "
                    "are not the final image's"
                )
        assert 20 <= shown == done < len(_cells(1080, 1920)), (fmt, shown, done)


def test_partial_image_of_a_queued_job_is_black(client: httpx.Client, blocker: dict) -> None:
    queued = submit(client, {"scene": variant(spec_scene(24, 16), 51)})
    r = client.get(f"/v1/jobs/{queued['id']}/image", params={"partial": "true"})
    assert r.status_code == 200 and r.headers["x-tiles-done"] == "0"
    assert not decode(r.content, "png").any()
    client.delete(f"/v1/jobs/{queued['id']}")


def _read_events(
    client: httpx.Client,
    url: str,
    timeout: float = 60.0,
    after_first: Callable[[], object] | None = None,
) -> list[tuple[str, dict]]:
    """Every SSE event of a stream until the server closes it. ``after_first`` runs once
    the first event arrived: the server subscribes the stream before it sends that one,
    so nothing that ``after_first`` sets off can be missed."""
    events: list[tuple[str, dict]] = []
    name, data = None, []
    with client.stream("GET", url, timeout=timeout) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("event:"):
                name = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                data.append(line.split(":", 1)[1].strip())
            elif line == "" and name is not None:
                events.append((name, json.loads("\n".join(data))))
                name, data = None, []
                if len(events) == 1 and after_first is not None:
                    after_first()
    return events


def test_sse_progress_from_queued_to_done(
    client: httpx.Client, server: Server, blocker: dict
) -> None:
    scene = variant(spec_scene(160, 96), 61)  # 5 x 3 tiles of 32 px
    job = submit(client, {"scene": scene})  # queued behind the blocker
    with server.client() as other:
        got = _read_events(
            other,
            job["links"]["events"],
            after_first=lambda: client.delete(f"/v1/jobs/{blocker['id']}"),
        )
    names = [n for n, _ in got]
    assert names[0] == "status" and got[0][1]["status"] == "queued"
    assert names[-1] == "done" and got[-1][1]["status"] == "done"
    assert got[-1][1]["progress"] == {"tiles_done": 15, "tiles_total": 15}
    assert ("status", "running") in [(n, d["status"]) for n, d in got if n == "status"]
    tiles = [d for n, d in got if n == "tile"]
    assert len(tiles) == 15
    assert [t["tiles_done"] for t in tiles] == list(range(1, 16))
    assert all(t["tiles_total"] == 15 and t["device"] for t in tiles)
    covered = np.zeros((96, 160), dtype=int)
    for t in tiles:
        covered[t["y"] : t["y"] + t["h"], t["x"] : t["x"] + t["w"]] += 1
    assert (covered == 1).all()  # the tiles cover the image exactly once


def test_sse_of_a_finished_job_closes_at_once(client: httpx.Client) -> None:
    job = submit(client, {"scene": variant(spec_scene(16, 16), 71)})
    wait_job(client, job["id"])
    events = _read_events(client, job["links"]["events"], timeout=10)
    assert [n for n, _ in events] == ["status", "done"]
    assert events[-1][1]["status"] == "done"


def test_sse_of_a_canceled_job(client: httpx.Client, server: Server, blocker: dict) -> None:
    queued = submit(client, {"scene": variant(spec_scene(16, 16), 72)})
    with server.client() as other:
        got = _read_events(
            other,
            queued["links"]["events"],
            after_first=lambda: client.delete(f"/v1/jobs/{queued['id']}"),
        )
    assert got[0][1]["status"] == "queued"
    assert got[-1][0] == "done" and got[-1][1]["status"] == "canceled"


def test_idempotent_submit_with_client_token(client: httpx.Client) -> None:
    token = f"tok-{time.time_ns()}"
    body = {"scene": variant(spec_scene(16, 16), 81), "client_token": token}
    first = client.post("/v1/jobs", json=body)
    second = client.post("/v1/jobs", json=body)
    assert first.status_code == second.status_code == 202
    assert first.json()["ids"] == second.json()["ids"]
    assert second.headers["x-idempotent-replay"] == "true"
    other = client.post("/v1/jobs", json={**body, "priority": 9})
    assert other.status_code == 409 and other.json()["error"]["code"] == "conflict"
    assert other.json()["error"]["errors"][0]["path"] == "client_token"


def test_result_cache_serves_repeated_jobs_and_renders(client: httpx.Client) -> None:
    scene = variant(spec_scene(32, 32), 91)
    first = submit(client, {"scene": scene})
    wait_job(client, first["id"])
    r = client.post("/v1/jobs", json={"scene": scene})
    assert r.status_code == 202 and r.headers["x-cache"] == "hit"
    again = r.json()["jobs"][0]
    assert again["status"] == "done" and again["cache_hit"] is True
    assert again["id"] != first["id"]
    a = client.get(f"/v1/jobs/{first['id']}/image").content
    b = client.get(f"/v1/jobs/{again['id']}/image")
    assert b.content == a and b.headers["x-cache"] == "hit"
    sync = client.post("/v1/render", json=scene)
    assert sync.headers["x-cache"] == "hit" and sync.content == a
