"""Isolation (issue 11): decoding runs in worker processes under a memory limit, so a
texture that needs more memory than a worker may use kills (or fails) that worker,
never the API process or another job; a job past the per-job time limit fails with
that cause while the next job renders."""

from __future__ import annotations

import base64
import threading
import time
from collections.abc import Iterator

import pytest
from conftest import Server, start_server
from helpers import long_scene, spec_scene, submit, wait_job
from test_hostile import Bounded, png, textured

MB = 1024 * 1024


@pytest.fixture(scope="module")
def isolated(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(
        tmp_path_factory.mktemp("isolated") / "data",
        env={
            # budgets far above what a worker may hold: the memory limit is what stops it
            "TESSERA_LIMITS__MAX_TEXTURE_BYTES": str(4096 * MB),
            "TESSERA_LIMITS__MAX_SCENE_TEXTURE_BYTES": str(4096 * MB),
            "TESSERA_LIMITS__WORKER_MEMORY_BYTES": str(512 * MB),
            "TESSERA_JOBS__TIME_LIMIT_S": "1.5",
        },
    )
    try:
        yield srv
    finally:
        srv.stop()


def test_decode_past_the_worker_memory_limit_is_refused(isolated: Server) -> None:
    bomb = base64.b64encode(png(8192, 8192)).decode()  # 805 MB of float texels
    with isolated.client() as c:
        other = submit(c, {"scene": spec_scene(32, 24)})
        errors: list = []

        def hostile() -> None:
            with isolated.client() as cc:
                for _ in range(2):
                    errors.append(
                        cc.post("/v1/jobs", json={"scene": textured({"t": {"data": bomb}}, "t")})
                    )

        with Bounded(isolated):
            t = threading.Thread(target=hostile)
            t.start()
            t.join(300)
        for r in errors:
            assert r.status_code == 422, r.text[:300]
            body = r.json()["error"]
            assert body["code"] == "limit_exceeded"
            assert "memory" in body["message"]
        # the job beside it is untouched, and the service goes on
        assert wait_job(c, other["id"])["status"] == "done"
        r = c.post(
            "/v1/render",
            json=textured({"t": {"data": base64.b64encode(png(8, 8, 200)).decode()}}, "t"),
        )
        assert r.status_code == 200


def test_job_past_the_time_limit_fails_with_its_cause(isolated: Server) -> None:
    with isolated.client() as c:
        slow = submit(c, {"scene": long_scene(5)})  # many seconds: cannot finish in 1.5 s
        after = submit(c, {"scene": spec_scene(16, 16)})
        failed = wait_job(c, slow["id"], ("failed",), timeout=120)
        assert "time limit" in failed["error"] and "jobs.time_limit_s" in failed["error"]
        assert wait_job(c, after["id"])["status"] == "done"


def test_a_job_running_at_a_crash_runs_alone_after_the_others(tmp_path) -> None:
    # A job found running after an unclean stop may be what killed the server (a
    # render in the API process): it is re-queued (a kill -9 loses nothing) but runs
    # only when nothing else runs, after every other queued job; so if it kills the
    # server again, no other job dies with it.
    data = tmp_path / "data"
    first = start_server(data)
    try:
        with first.client() as c:
            suspect = submit(c, {"scene": long_scene(11)})
            others = [submit(c, {"scene": spec_scene(16, 8 + k)}) for k in range(3)]
            wait_job(c, suspect["id"], ("running",), min_tiles=1)
    finally:
        first.kill()
    second = start_server(data, env={"TESSERA_JOBS__MAX_RUNNING": "2"})
    try:
        with second.client() as c:
            done = [wait_job(c, j["id"]) for j in others]
            job = wait_job(c, suspect["id"], ("running",), min_tiles=1, timeout=120)
            assert job["attempts"] == 2
            assert job["started_at"] >= max(d["finished_at"] for d in done)
            # alone: a new job waits while the suspect renders (2 may run at once)
            late = submit(c, {"scene": spec_scene(8, 8)})
            time.sleep(1.0)
            assert c.get(f"/v1/jobs/{late['id']}").json()["status"] == "queued"
            c.delete(f"/v1/jobs/{suspect['id']}")
            wait_job(c, late["id"])
    finally:
        second.stop()
    assert "runs alone" in second.log()


def _descendants(pid: int) -> set[int]:
    from pathlib import Path

    parent: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            parent[int(stat.parent.name)] = int(fields[1])
        except (OSError, ValueError, IndexError):
            continue
    out: set[int] = set()
    frontier = {pid}
    while frontier:
        kids = {p for p, pp in parent.items() if pp in frontier} - out
        out |= kids
        frontier = kids
    return out


def _alive(pid: int) -> bool:
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def test_worker_processes_go_with_a_killed_server(tmp_path) -> None:
    srv = start_server(tmp_path / "data")
    kids = _descendants(srv.proc.pid)
    assert len(kids) >= 3, kids  # the forkserver and limits.workers (2) workers at least
    srv.kill()
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in kids if _alive(p)], "worker processes outlived the server"


def test_a_job_that_kills_its_render_worker_fails_and_the_others_go_on(tmp_path) -> None:
    """Rendering runs in a worker process (isolate_renders, the default): when it dies
    while a job renders (here: SIGKILL, as the kernel's OOM killer sends), that job fails
    at once with the cause, the API process lives on, a new worker renders the next jobs."""
    import os
    import signal

    srv = start_server(tmp_path / "data")
    try:
        with srv.client() as c:
            devices = c.get("/v1/devices").json()["devices"]
            assert devices[0]["isolated"] is True
            pid = devices[0]["worker_pid"]
            assert pid in _descendants(srv.proc.pid) and pid != srv.proc.pid
            victim = submit(c, {"scene": long_scene(21)})
            queued = [submit(c, {"scene": spec_scene(16, 8 + k)}) for k in range(3)]
            wait_job(c, victim["id"], ("running",), min_tiles=1)
            os.kill(pid, signal.SIGKILL)
            failed = wait_job(c, victim["id"], ("failed",), timeout=60)
            assert "render crashed" in failed["error"] and "SIGKILL" in failed["error"], failed
            assert failed["attempts"] == 1, "a job that killed its worker is not retried"
            for j in queued:
                wait_job(c, j["id"])
            assert c.get("/healthz").status_code == 200
            new_pid = c.get("/v1/devices").json()["devices"][0]["worker_pid"]
            assert new_pid != pid and _alive(new_pid)
    finally:
        code = srv.stop()
    assert code in (0, -signal.SIGTERM), srv.log()[-3000:]
