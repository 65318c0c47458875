"""Crash recovery with real server processes on one data directory: SIGKILL with jobs
queued and running; on restart the interrupted job is re-queued and every job finishes,
and results finished before the crash are intact. Also SIGTERM (graceful) and the
attempt limit for a job that keeps getting interrupted."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import httpx
from conftest import CLEAN_EXIT, start_server
from helpers import (
    compare_with_reference,
    decode,
    medium_scene,
    spec_scene,
    submit,
    variant,
    wait_job,
)


def _statuses(data_dir: Path) -> dict[str, tuple[str, int]]:
    """Job id -> (status, attempts), read straight from SQLite as an operator would."""
    con = sqlite3.connect(data_dir / "jobs.sqlite3")
    try:
        return {i: (s, a) for i, s, a in con.execute("SELECT id, status, attempts FROM jobs")}
    finally:
        con.close()


def _image(client: httpx.Client, job_id: str) -> bytes:
    r = client.get(f"/v1/jobs/{job_id}/image")
    assert r.status_code == 200, r.text
    return r.content


def test_sigkill_with_jobs_queued_and_running_then_restart(tmp_path: Path) -> None:
    data = tmp_path / "data"
    small = {k: variant(spec_scene(64, 48), 100 + k) for k in range(5)}
    first = start_server(data)
    try:
        with first.client() as c:
            finished = submit(c, {"scene": small[0], "format": "exr"})
            finished = wait_job(c, finished["id"])
            finished_bytes = _image(c, finished["id"])
            running = submit(c, {"scene": medium_scene(1), "name": "interrupted"})
            queued = [submit(c, {"scene": small[k]}) for k in (1, 2)]
            batch = c.post("/v1/jobs", json={"scenes": [small[3], small[4]], "priority": -1})
            assert batch.status_code == 202
            queued += batch.json()["jobs"]
            wait_job(c, running["id"], ("running",), min_tiles=3)
    finally:
        first.kill()  # SIGKILL: no shutdown code runs

    left = _statuses(data)
    assert left[finished["id"]] == ("done", 1)
    assert left[running["id"]] == ("running", 1)
    assert all(left[j["id"]] == ("queued", 0) for j in queued)

    second = start_server(data)
    try:
        with second.client() as c:
            again = wait_job(c, running["id"], timeout=300)
            assert again["attempts"] == 2 and again["error"] is None
            assert again["progress"]["tiles_done"] == again["progress"]["tiles_total"] == 2040
            img = decode(_image(c, running["id"]), "png")
            assert img.shape == (1080, 1920, 3) and img.any()
            for job, k in zip(queued, (1, 2, 3, 4), strict=True):
                done = wait_job(c, job["id"], timeout=120)
                assert done["attempts"] == 1
                compare_with_reference(_image(c, job["id"]), "png", small[k])
            # the result finished before the crash is untouched
            before = c.get(f"/v1/jobs/{finished['id']}").json()
            assert before["status"] == "done" and before["finished_at"] == finished["finished_at"]
            now = _image(c, finished["id"])
            assert hashlib.sha256(now).digest() == hashlib.sha256(finished_bytes).digest()
            compare_with_reference(now, "exr", small[0])
            page = c.get("/v1/jobs").json()
            assert page["total"] == 6 and {j["status"] for j in page["jobs"]} == {"done"}
    finally:
        assert second.stop() in CLEAN_EXIT
    assert "re-queued" in second.log()


def test_sigterm_requeues_the_running_job(tmp_path: Path) -> None:
    data = tmp_path / "data"
    first = start_server(data)
    try:
        with first.client() as c:
            running = submit(c, {"scene": medium_scene(2)})
            wait_job(c, running["id"], ("running",), min_tiles=3)
    finally:
        assert first.stop() in CLEAN_EXIT  # graceful: stopped between tiles, put back
    assert _statuses(data)[running["id"]] == ("queued", 1)
    second = start_server(data)
    try:
        with second.client() as c:
            done = wait_job(c, running["id"], timeout=300)
            assert done["attempts"] == 2
    finally:
        assert second.stop() in CLEAN_EXIT


def test_a_job_interrupted_too_often_fails(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = {"TESSERA_JOBS__MAX_ATTEMPTS": "1"}
    first = start_server(data, env=env)
    try:
        with first.client() as c:
            poison = submit(c, {"scene": medium_scene(3)})
            wait_job(c, poison["id"], ("running",), min_tiles=1)
    finally:
        first.kill()
    second = start_server(data, env=env)
    try:
        with second.client() as c:
            job = c.get(f"/v1/jobs/{poison['id']}").json()
            assert job["status"] == "failed" and "interrupted" in job["error"]
            ok = submit(c, {"scene": variant(spec_scene(16, 16), 200)})
            wait_job(c, ok["id"])  # the server itself is fine
    finally:
        assert second.stop() in CLEAN_EXIT
