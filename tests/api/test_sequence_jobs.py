"""Sequence jobs against a real server (issue 22): ``POST /v1/jobs`` with ``frames`` makes
ONE job whose tasks are chunks of frames; each frame's image comes from
``/v1/jobs/{id}/frames/{n}/image`` and is the image an independent render of that frame's
scene gives (the animation evaluated at the frame, rendered on the engine in this process:
bit for bit, as tests/render/test_animation_render.py holds the sequence renderer to), and
the keyed frames match the float64 reference renderer on the scene written out by hand."""

from __future__ import annotations

import copy
import time

import httpx
import numpy as np
import pytest
from helpers import (
    compare_with_reference,
    decode,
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
    assert done["stats"]["total_seconds"] >= done["stats"]["render_seconds"] > 0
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
        (
            {"scene": animated(), "frames": "1-4", "chunk": 10**30},
            "chunk",
            "less than",
            "scene_invalid",
        ),
        (
            {"scene": animated(), "frames": str(10**20)},
            "frames",
            "above the last frame",
            "scene_invalid",
        ),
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
    r = client.get(f"/v1/jobs/{jid}/frames/{10**20}/image")  # no frame, not a server error
    assert r.status_code == 404 and "is not one of" in r.text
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


class FailingFrames:
    """The real engine, whose renders of the frames named in ``fail`` raise a device error
    ``times`` times each (the frames are told apart by their compiled scenes' content keys)."""

    def __init__(self, engine, scene: dict, fail: set[int], times: int):
        self.engine = engine
        self.memory = None  # no admission budget in this test
        self.max_scene_bytes = getattr(engine, "max_scene_bytes", None)
        from tessera.scene.compile import compile_scene

        model = parse_scene(scene)
        self.keys = {compile_scene(scene_at(model, f)).key: f for f in (1, 2, 3, 4)}
        assert len(self.keys) == 4
        self.left = {f: times for f in fail}
        self.calls: list[int] = []

    def render_compiled(self, cs, **kw):
        from tessera.errors import DeviceError

        frame = self.keys[cs.key]
        self.calls.append(frame)
        if self.left.get(frame, 0) > 0:
            self.left[frame] -= 1
            raise DeviceError(f"injected: the device went away rendering frame {frame}")
        return self.engine.render_compiled(cs, **kw)

    def devices(self) -> list[dict]:
        return self.engine.devices()


def _run_sequence(tmp_path, engine: FailingFrames, scene: dict) -> tuple:
    """One sequence job (frames 1-4, chunk 2) through a real runner, store and result store
    in this process, until the runner gives its final word."""
    from tessera.api.scenes import accept_scene
    from tessera.jobs import EngineSlot, EventHub, JobRunner, JobStore, NewJob, ResultStore
    from tessera.jobs.results import encode_result
    from tessera.settings import Limits

    store = JobStore(tmp_path / "jobs.sqlite3")
    results = ResultStore(tmp_path / "results", tmp_path / "cache", cache_max_bytes=1 << 20)
    acc = accept_scene(scene, Limits(), None)
    job = NewJob(acc.canonical, acc.digest, 32, 24, "exr32")
    job.frames = {"spec": "1-4", "list": [1, 2, 3, 4], "chunk": 2}
    (rec,), _ = store.submit([job], max_queued=10)
    observed: list[str] = []
    slot = EngineSlot()
    slot.set(engine)
    runner = JobRunner(
        store=store,
        results=results,
        engines=slot,
        hub=EventHub(),
        encode=encode_result,
        max_running=1,
        max_attempts=3,
        progress_interval_s=0.0,
        tile_size=32,
        observe=lambda kind, status, stats: observed.append(status),
    )
    runner.start()
    try:
        deadline = time.monotonic() + 60
        while not observed and time.monotonic() < deadline:
            time.sleep(0.02)
        assert observed, "the runner never finished the job"
    finally:
        runner.stop()
    return store, results, store.get(rec.id), store.frames(rec.id), observed


def test_a_device_error_retries_its_chunk_and_keeps_the_frames_done(tmp_path, cl_engine) -> None:
    from tessera.jobs.results import frame_digest

    scene = animated(k=4)
    engine = FailingFrames(cl_engine, scene, fail={3}, times=1)
    _, results, job, frames, observed = _run_sequence(tmp_path, engine, scene)
    assert observed == ["done"] and job.status == "done" and job.error is None
    # frames 1 and 2 rendered once; the job went back to the queue and resumed at frame 3
    assert engine.calls == [1, 2, 3, 3, 4]
    assert job.attempts == 2 and (job.tiles_done, job.tiles_total) == (4, 4)
    assert [(f.frame, f.status, f.attempts) for f in frames] == [
        (1, "done", 1), (2, "done", 1), (3, "done", 2), (4, "done", 2),
    ]  # fmt: skip
    model = parse_scene(scene)
    for f in (1, 3):
        stored = results.linear_image(frame_digest(job.scene_hash, f), None, (24, 32))
        alone = cl_engine.render(scene_at(model, f), tile_size=32).image
        assert np.array_equal(stored, alone), f"frame {f}"


def test_a_frame_failing_every_attempt_fails_the_job_naming_it(tmp_path, cl_engine) -> None:
    scene = animated(k=5)
    engine = FailingFrames(cl_engine, scene, fail={3}, times=99)
    _, _, job, frames, observed = _run_sequence(tmp_path, engine, scene)
    assert observed == ["failed"] and job.status == "failed"
    assert job.error.startswith("frame 3: device error (3 attempts of its chunk)"), job.error
    assert engine.calls == [1, 2, 3, 3, 3]  # max_attempts = 3, frame 4 never started
    assert [f.state(job.status) for f in frames] == ["done", "done", "failed", "failed"]
    assert frames[2].attempts == 3 and "injected" in frames[2].error


def test_openapi_documents_sequences(client: httpx.Client) -> None:
    spec = client.get("/openapi.json").json()
    assert "/v1/jobs/{job_id}/frames/{frame}/image" in spec["paths"]
    request = spec["components"]["schemas"]["JobRequestDoc"]["properties"]
    assert "frames" in request and "chunk" in request
    assert "frames" in spec["components"]["schemas"]["Job"]["properties"]


def test_the_python_client_submits_frames_and_fetches_each_frame(server) -> None:
    import tessera_client

    scene = animated(k=6)
    with tessera_client.Client(server.url) as tc:
        job = tc.submit(scene, frames="1,4", chunk=1, format="exr32")
        assert job.frames == [1, 4] and job.raw["frames"]["chunk"] == 1
        with pytest.raises(ValueError, match="one animated scene"):
            tc.submit([scene, scene], frames="1-4")  # a batch cannot be a sequence
        job.wait(timeout=120, raise_on_failure=True)
        assert (job.progress.tiles_done, job.progress.tiles_total) == (2, 2)
        for f in (1, 4):
            data = job.frame_image(f)
            compare_with_reference(data, "exr32", by_hand(scene, f))
            assert tc.frame_image(job.id, f) == data
        with pytest.raises(tessera_client.NotFound):
            job.frame_image(2)


def test_async_client_frame_image(server) -> None:
    import asyncio

    import tessera_client

    scene = animated(k=7)

    async def go() -> bytes:
        async with tessera_client.AsyncClient(server.url) as tc:
            job = await tc.submit(scene, frames="4", format="exr32")
            await job.wait(timeout=120, raise_on_failure=True)
            return await job.frame_image(4)

    compare_with_reference(asyncio.run(go()), "exr32", by_hand(scene, 4))


def test_cli_submit_frames_writes_every_frame(server, tmp_path) -> None:
    import json
    import subprocess
    import sys

    scene = animated(k=8)
    path = tmp_path / "orbit.json"
    path.write_text(json.dumps(scene))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "tessera.cli", "submit", str(path), "--frames", "1-4",
           "--chunk", "2", "--format", "png", "-o", str(out), "--server", server.url]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    (job_id,) = r.stdout.split()
    assert "wrote 4 frames" in r.stderr and "4/4 frames" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == [f"orbit_000{f}.png" for f in (1, 2, 3, 4)]
    with httpx.Client(base_url=server.url) as c:
        for f in (1, 2, 3, 4):
            served = c.get(f"/v1/jobs/{job_id}/frames/{f}/image").content
            assert (out / f"orbit_000{f}.png").read_bytes() == served
    # usage errors before anything is sent
    bad = subprocess.run([*cmd[:5], str(path), "--frames", "1-2"], capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "one animated scene file" in bad.stderr
    bad = subprocess.run([*cmd[:5], "--chunk", "2"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--chunk goes with --frames" in bad.stderr
    refused = subprocess.run([*cmd[:5], "--frames", "9-1", "--server", server.url],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
    assert refused.returncode != 0 and "frames" in refused.stderr
    assert "ends before it starts" in refused.stderr
