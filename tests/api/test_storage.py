"""Storage faults (issue 11): a store that cannot write answers 507 (with Retry-After)
and /readyz says 503 while it cannot; a result write that hits a full disk is retried
when space returns, and no accepted job is lost across a disk-full episode and a
kill -9 in the middle of it.

The real episode needs a small filesystem: a tmpfs mounted for the test (root only;
elsewhere those tests skip, saying why). The retry logic itself is also checked in
process with a result store whose writes fail, which runs everywhere."""

from __future__ import annotations

import errno
import os
import subprocess
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import start_server
from fake_engine import FakeEngine
from helpers import medium_scene, spec_scene, submit, wait_job
from tessera.jobs import EngineSlot, EventHub, JobRunner, JobStore, NewJob, ResultStore

MB = 1024 * 1024


# --------------------------------------------------------------------------- in process


class FlakyResults(ResultStore):
    """A result store whose first ``fail`` writes raise ENOSPC."""

    def __init__(self, *a, fail: int, **kw):
        super().__init__(*a, **kw)
        self.fail = fail
        self.tries = 0

    def write_job_result(self, *a, **kw):
        self.tries += 1
        if self.tries <= self.fail:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write_job_result(*a, **kw)


def _runner(tmp_path: Path, fail: int) -> tuple[JobRunner, JobStore, FlakyResults, list]:
    store = JobStore(tmp_path / "jobs.sqlite3")
    results = FlakyResults(tmp_path / "results", tmp_path / "cache", cache_max_bytes=0, fail=fail)
    engines = EngineSlot()
    engines.set(FakeEngine())
    seen: list = []
    runner = JobRunner(
        store=store,
        results=results,
        engines=engines,
        hub=EventHub(),
        encode=lambda img, fmt, enc, stats: b"png:" + np.asarray(img).tobytes()[:16],
        max_running=1,
        max_attempts=3,
        progress_interval_s=0.0,
        storage_retry_s=0.05,
        on_storage=seen.append,
    )
    return runner, store, results, seen


def _job() -> NewJob:
    from tessera.api.scenes import accept_scene
    from tessera.settings import Limits

    acc = accept_scene(spec_scene(8, 8), Limits(), None)
    return NewJob(acc.canonical, acc.digest, 8, 8, "png")


def test_result_write_is_retried_until_the_disk_takes_it(tmp_path: Path) -> None:
    runner, store, results, seen = _runner(tmp_path, fail=5)
    (rec,), _ = store.submit([_job()], max_queued=10)
    runner.start()
    try:
        deadline = time.monotonic() + 30
        while store.get(rec.id).status != "done" and time.monotonic() < deadline:
            time.sleep(0.02)
        done = store.get(rec.id)
        assert done.status == "done", done
        assert results.tries == 6 and done.attempts == 1  # retried, not re-rendered
        assert done.result_sha256 and results.read_job_result(done.result_path, done.result_sha256)
        assert seen[0] is not None and seen[-1] is None  # reported, then cleared
    finally:
        runner.stop()
        store.close()


def test_a_stop_while_the_disk_is_full_requeues(tmp_path: Path) -> None:
    runner, store, results, _ = _runner(tmp_path, fail=10**9)
    (rec,), _ = store.submit([_job()], max_queued=10)
    runner.start()
    deadline = time.monotonic() + 30
    while results.tries < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert store.get(rec.id).status == "running"
    runner.stop(timeout=10)
    assert store.get(rec.id).status == "queued"  # not failed: the next start renders it
    store.close()


# --------------------------------------------------------------------------- a real disk


def _mount(path: Path, size_mb: int) -> None:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a small tmpfs (a full disk on demand)")
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    mnt = tmp_path / "disk"
    _mount(mnt, 96)
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(disk: Path) -> Path:
    """Fill the filesystem to the last byte; returns the filler file."""
    filler = disk / f"filler-{uuid.uuid4().hex}"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        for size in (MB, 4096, 1):
            block = b"\xff" * size
            try:
                while True:
                    os.write(fd, block)
            except OSError:
                pass
    finally:
        os.close(fd)
    return filler


ENV = {
    "TESSERA_MIN_FREE_BYTES": str(4 * MB),
    "TESSERA_JOBS__STORAGE_RETRY_S": "0.2",
    "TESSERA_CACHE__ENABLED": "false",
}


def _ready(c: httpx.Client) -> int:
    return c.get("/readyz").status_code


def _wait_ready(c: httpx.Client, want: int, timeout: float = 20) -> None:
    deadline = time.monotonic() + timeout
    while _ready(c) != want:
        assert time.monotonic() < deadline, f"/readyz never {want}"
        time.sleep(0.1)


def test_full_disk_is_507_and_not_ready_then_recovers(small_disk: Path) -> None:
    srv = start_server(small_disk / "data", env=ENV)
    try:
        with srv.client() as c:
            filler = _fill(small_disk)
            _wait_ready(c, 503)
            body = c.get("/readyz").json()
            assert body["status"] == "storage"
            r = c.post("/v1/jobs", json={"scene": spec_scene(8, 8)})
            assert r.status_code == 507, r.text
            assert r.json()["error"]["code"] == "insufficient_storage"
            assert int(r.headers["retry-after"]) > 0
            filler.unlink()
            _wait_ready(c, 200)
            wait_job(c, submit(c, {"scene": spec_scene(8, 8)})["id"])
    finally:
        srv.stop()


def test_no_job_lost_across_disk_full_and_kill_9(small_disk: Path) -> None:
    data = small_disk / "data"
    srv = start_server(data, env=ENV)
    ids = []
    try:
        with srv.client() as c:
            first = submit(c, {"scene": medium_scene(901)})
            ids.append(first["id"])
            ids += [submit(c, {"scene": spec_scene(16, 8 + k)})["id"] for k in range(5)]
            wait_job(c, first["id"], ("running",), min_tiles=1)
            filler = _fill(small_disk)
            # the first job renders to the end, its result write fails: it stays running
            # (progress in SQLite cannot be written either: the in-memory count says)
            deadline = time.monotonic() + 120
            while True:
                r = c.get(f"/v1/jobs/{first['id']}/image?partial=1&format=jpeg")
                assert r.status_code == 200 and r.headers["x-job-status"] == "running"
                total = int(r.headers["x-tiles-total"])
                if total and int(r.headers["x-tiles-done"]) >= total:
                    break
                assert time.monotonic() < deadline
                time.sleep(0.3)
            time.sleep(1.0)
            assert c.get(f"/v1/jobs/{first['id']}").json()["status"] == "running"
            assert _ready(c) == 503
        srv.kill()  # kill -9 in the middle of the episode
        filler.unlink()
        srv = start_server(data, env=ENV)
        with srv.client() as c:
            for jid in ids:
                job = wait_job(c, jid, timeout=180)
                assert job["status"] == "done"
                assert c.get(f"/v1/jobs/{jid}/image").status_code == 200
    finally:
        srv.stop()


def test_space_returning_finishes_the_stuck_job(small_disk: Path) -> None:
    srv = start_server(small_disk / "data", env=ENV)
    try:
        with srv.client() as c:
            job = submit(c, {"scene": medium_scene(902)})
            wait_job(c, job["id"], ("running",), min_tiles=1)
            filler = _fill(small_disk)
            time.sleep(0.5)
            assert c.get(f"/v1/jobs/{job['id']}").json()["status"] == "running"
            unblock = threading.Timer(3.0, filler.unlink)
            unblock.start()
            done = wait_job(c, job["id"], timeout=180)
            unblock.join()
            assert done["attempts"] == 1  # written on a retry, not rendered again
            assert c.get(f"/v1/jobs/{job['id']}/image").status_code == 200
            _wait_ready(c, 200)
    finally:
        srv.stop()


def test_sqlite_refusing_the_insert_is_507(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the disk had room at the probe but SQLite still cannot write (full between the
    # two, or I/O errors): 507 with Retry-After, nothing queued, never a 500
    import asyncio
    import sqlite3

    from tessera.api import create_app
    from tessera.settings import Settings

    class Full:
        """The store's connection, refusing to insert jobs as a full disk does."""

        def __init__(self, db):
            self.db = db

        def execute(self, sql, *args):
            if sql.startswith("INSERT INTO jobs"):
                raise sqlite3.OperationalError("database or disk is full")
            return self.db.execute(sql, *args)

        def __getattr__(self, name):
            return getattr(self.db, name)

    async def main() -> None:
        app = create_app(
            Settings(data_dir=tmp_path / "data"), engine_factory=lambda s: FakeEngine()
        )
        async with app.router.lifespan_context(app):
            state = app.state.tessera
            monkeypatch.setattr(state.store, "_db", Full(state.store._db))
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://app") as c:
                r = await c.post("/v1/jobs", json={"scene": spec_scene(8, 8)})
                assert r.status_code == 507, r.text
                assert r.json()["error"]["code"] == "insufficient_storage"
                assert int(r.headers["retry-after"]) > 0
                assert "cannot write" in r.json()["error"]["message"]
            monkeypatch.undo()
            assert state.store.counts()["queued"] == 0

    asyncio.run(main())
