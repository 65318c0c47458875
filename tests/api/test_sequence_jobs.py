"""Sequence jobs against a real server (issue 22): ``POST /v1/jobs`` with ``frames`` makes
ONE job whose tasks are chunks of frames; each frame's image comes from
``/v1/jobs/{id}/frames/{n}/image`` and is the image an independent render of that frame's
scene gives (the animation evaluated at the frame, rendered on the engine in this process:
bit for bit, as tests/render/test_animation_render.py holds the sequence renderer to), and
the keyed frames match the float64 reference renderer on the scene written out by hand."""

from __future__ import annotations

import copy
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
from helpers import (
    compare_with_reference,
    decode,
    long_scene,
    medium_scene,
    spec_scene,
    srgb_codes,
    submit,
    wait_job,
)
from tessera.scene import parse_scene
from tessera.scene.animation import MAX_FRAMES, scene_at

EYES = {1: [0, 1, 6], 4: [3, 2, 5]}  # the camera's keys: it moves up and to the right


def animated(base: dict | None = None, k: int = 0) -> dict:
    """The spec scene at 32x24 with the camera's eye keyed at frames 1 and 4 (``k`` changes
    only the background: another hash, the same cost)."""
    scene = copy.deepcopy(base) if base is not None else spec_scene(32, 24)
    scene["image"]["background"] = [0.0, 0.0, 0.001 * k]
    scene["animation"] = {
        "tracks": [
            {
                "target": "camera",
                "property": "eye",
                "keys": [{"frame": f, "value": v} for f, v in EYES.items()],
            }
        ]
    }
    return scene


def by_hand(scene: dict, frame: int) -> dict:
    """A keyed frame's static scene written out by hand (no animation block)."""
    out = copy.deepcopy(scene)
    del out["animation"]
    out["camera"]["eye"] = EYES[frame]
    return out


@pytest.fixture
def blocker(client: httpx.Client) -> Iterator[dict]:
    """A long job that occupies the server's one job slot; canceled after."""
    job = submit(client, {"scene": long_scene(int(time.time() * 1000) % 991), "name": "blocker"})
    job = wait_job(client, job["id"], ("running",), min_tiles=1)
    try:
        yield job
    finally:
        client.delete(f"/v1/jobs/{job['id']}")
        wait_job(client, job["id"], ("canceled", "done"))


def test_each_frame_is_the_render_of_that_frames_scene(client: httpx.Client, cl_engine) -> None:
    scene = animated(k=1)
    r = client.post(
        "/v1/jobs", json={"scene": scene, "frames": "1-4", "chunk": 2, "format": "exr32"}
    )
    assert r.status_code == 202, r.text
    (job,) = r.json()["jobs"]  # one job for the whole sequence
    assert r.json()["ids"] == [job["id"]] and job["batch"] is None
    assert job["frames"] == {
        "spec": "1-4",
        "list": [1, 2, 3, 4],
        "chunk": 2,
        "count": 4,
    }
    assert job["progress"]["frames_total"] == 4 and job["progress"]["frames_done"] == 0
    assert job["links"]["image"] == f"/v1/jobs/{job['id']}/frames/{{frame}}/image"

    done = wait_job(client, job["id"])
    assert done["progress"] == {
        "tiles_done": 4,
        "tiles_total": 4,
        "frames_done": 4,
        "frames_total": 4,
    }
    assert done["stats"]["frames"] == 4 and done["stats"]["rays"] >= 4 * 32 * 24
    assert done["frames"]["states"] == [
        {"frame": f, "status": "done", "attempts": 1} for f in (1, 2, 3, 4)
    ]

    model = parse_scene(scene)
    images = {}
    for f in (1, 2, 3, 4):
        img = client.get(f"/v1/jobs/{job['id']}/frames/{f}/image")
        assert img.status_code == 200, img.text
        assert img.headers["content-type"] == "image/x-exr" and img.headers["x-frame"] == str(f)
        got = decode(img.content, "exr32")
        alone = cl_engine.render(scene_at(model, f), tile_size=32).image
        assert got.shape == (24, 32, 3)
        assert np.array_equal(got, np.asarray(alone, dtype=np.float32)), f"frame {f}"
        images[f] = got
        # another format is encoded from the stored linear image, as for a job's image
        png = client.get(f"/v1/jobs/{job['id']}/frames/{f}/image", params={"format": "png"})
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        off = np.abs(decode(png.content, "png") - srgb_codes(alone)).max()
        assert off <= 1.0 / 255 + 1e-6, f"frame {f}: png {off * 255:.1f} codes off"
    # the camera moves: no two frames alike (a server rendering one frame four times fails)
    for a, b in ((1, 2), (2, 3), (3, 4)):
        assert not np.array_equal(images[a], images[b])
    # the keyed frames against the float64 reference on the scene written by hand
    for f in (1, 4):
        img = client.get(f"/v1/jobs/{job['id']}/frames/{f}/image")
        compare_with_reference(img.content, "exr32", by_hand(scene, f))


def _field_error(r: httpx.Response, path: str, says: str, code: str = "scene_invalid") -> None:
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert err["code"] == code, err
    assert any(e["path"] == path and says in e["message"] for e in err["errors"]), err


@pytest.mark.parametrize(
    ("body", "path", "says", "code"),
    [
        (
            {"scene": spec_scene(16, 16), "frames": "1-4"},
            "frames",
            "the scene has no animation block",
            "scene_invalid",
        ),
        (
            {"scene": animated(), "frames": "9-1"},
            "frames",
            "ends before it starts",
            "scene_invalid",
        ),
        ({"scene": animated(), "frames": "1-4x0"}, "frames", "step after x", "scene_invalid"),
        ({"scene": animated(), "frames": "a-b"}, "frames", "is not N, N-M", "scene_invalid"),
        ({"scene": animated(), "frames": 5}, "frames", "valid string", "scene_invalid"),
        (
            {"scene": animated(), "frames": f"1-{MAX_FRAMES + 1}"},
            "frames",
            f"more than {MAX_FRAMES} frames",
            "limit_exceeded",
        ),
        (
            {"scene": animated(), "frames": "1-4", "chunk": 0},
            "chunk",
            "greater than",
            "scene_invalid",
        ),
        ({"scene": animated(), "frames": "1-4", "chunk": "2"}, "chunk", "integer", "scene_invalid"),
        ({"scene": animated(), "frames": "1-4", "chunk": 1.5}, "chunk", "integer", "scene_invalid"),
        ({"scene": animated(), "chunk": 2}, "chunk", "goes with frames", "scene_invalid"),
        ({"scenes": [animated()], "frames": "1-4"}, "frames", "not scenes", "scene_invalid"),
    ],
)
def test_refusals_name_the_field_and_the_rule(
    client: httpx.Client, body: dict, path: str, says: str, code: str
) -> None:
    before = client.get("/v1/jobs").json()["total"]
    _field_error(client.post("/v1/jobs", json=body), path, says, code)
    assert client.get("/v1/jobs").json()["total"] == before  # nothing was queued


def test_unrendered_and_unknown_frames_and_a_queued_cancel(
    client: httpx.Client, blocker: dict
) -> None:
    job = submit(client, {"scene": animated(k=2), "frames": "1,5,10-12"})
    jid = job["id"]
    assert client.get(f"/v1/jobs/{jid}").json()["status"] == "queued"
    r = client.get(f"/v1/jobs/{jid}/frames/5/image")
    assert r.status_code == 409 and r.json()["error"]["code"] == "conflict"
    assert "frame 5" in r.text and "queued: not rendered yet" in r.text
    r = client.get(f"/v1/jobs/{jid}/frames/7/image")
    assert r.status_code == 404 and "frame 7 is not one of" in r.text and "1,5,10-12" in r.text
    r = client.get(f"/v1/jobs/{jid}/image")  # a sequence has no single image
    assert r.status_code == 404 and f"/v1/jobs/{jid}/frames/" in r.text
    r = client.get(f"/v1/jobs/{blocker['id']}/frames/1/image")  # not a sequence
    assert r.status_code == 404 and "not a sequence" in r.text
    # cancel works as for other jobs: a queued sequence never starts
    r = client.delete(f"/v1/jobs/{jid}")
    assert r.status_code == 200 and r.json()["status"] == "canceled"
    got = client.get(f"/v1/jobs/{jid}").json()
    assert got["started_at"] is None and got["attempts"] == 0
    assert [s["status"] for s in got["frames"]["states"]] == ["canceled"] * 5
    r = client.get(f"/v1/jobs/{jid}/frames/1/image")
    assert r.status_code == 409 and "canceled: not rendered" in r.text


def test_cancel_a_running_sequence_between_its_frames(client: httpx.Client) -> None:
    # frames of a couple of seconds each: the first is done well before the last
    job = submit(client, {"scene": animated(medium_scene(7), k=3), "frames": "1-6", "chunk": 2})
    running = wait_job(client, job["id"], ("running",), min_tiles=1)  # a frame is done
    assert running["progress"]["frames_done"] >= 1
    r = client.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code == 200 and r.json()["status"] == "canceled"
    final = wait_job(client, job["id"], ("canceled",))
    time.sleep(1.5)  # a frame on the devices when the cancel came is not recorded after it
    final = client.get(f"/v1/jobs/{job['id']}").json()
    done = final["progress"]["frames_done"]
    assert 1 <= done < 6, final["progress"]
    states = [s["status"] for s in final["frames"]["states"]]
    assert states[:done] == ["done"] * done and set(states[done:]) == {"canceled"}
    first = client.get(f"/v1/jobs/{job['id']}/frames/1/image")  # what was rendered stays
    assert first.status_code == 200 and first.headers["x-job-status"] == "canceled"
    last = client.get(f"/v1/jobs/{job['id']}/frames/6/image")
    assert last.status_code == 409
    assert client.delete(f"/v1/jobs/{job['id']}").status_code == 409  # finished is finished
