"""Several real ``tessera serve`` processes on one real PostgreSQL (and one shared results
folder): a job submitted on A streams its events to a client of B and is canceled from B;
A killed (SIGKILL) mid-job, B takes the job over once its lease runs out and finishes it;
a finished result is served and is a cache hit on the other server; a store with a newer
schema is refused with a clear message (PostgreSQL and SQLite)."""

from __future__ import annotations

import json
import sqlite3
import sys
import time
from pathlib import Path

import httpx
import pytest
from real_servers import helpers, servers
from tessera.jobs.store import SQLiteJobStore

KNOWN = len(SQLiteJobStore.migrations)  # the schema version this server knows

LEASE_S = 2.0


def _cluster_env(url: str, shared: Path) -> dict[str, str]:
    return {
        "TESSERA_DATABASE__URL": url,
        "TESSERA_DATABASE__LEASE_S": str(LEASE_S),
        "TESSERA_SHARED_DIR": str(shared),
    }


def _events(client: httpx.Client, job_id: str, until, timeout: float = 120.0):
    """(name, data) of the job's SSE events, read until ``until(name, data)`` is true."""
    seen = []
    with client.stream("GET", f"/v1/jobs/{job_id}/events", timeout=timeout) as r:
        assert r.status_code == 200
        name = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                name = line[len("event: ") :]
            elif line.startswith("data: ") and name:
                data = json.loads(line[len("data: ") :])
                seen.append((name, data))
                if until(name, data, seen):
                    return seen
    return seen


def test_events_and_cancel_across_servers_and_shared_results(pg_server, tmp_path: Path) -> None:
    env = _cluster_env(pg_server.create_database(), tmp_path / "shared")
    a = servers.start_server(tmp_path / "a", env=env)
    b = None
    try:
        with a.client() as ca:
            small = helpers.spec_scene(64, 48)
            done = helpers.wait_job(ca, helpers.submit(ca, {"scene": small})["id"])
            long_job = helpers.submit(ca, {"scene": helpers.long_scene(7)})
            helpers.wait_job(ca, long_job["id"], ("running",), min_tiles=1)
            b = servers.start_server(tmp_path / "b", env=env)  # A holds the only job
            with b.client() as cb:
                ready = cb.get("/readyz").json()
                assert ready["database"]["backend"] == "postgresql"
                assert ready["database"]["schema_version"] >= 2
                # the result A stored is B's too: served, and a cache hit for a new submit
                img = cb.get(f"/v1/jobs/{done['id']}/image")
                assert img.status_code == 200
                helpers.compare_with_reference(img.content, "png", small)
                again = cb.post("/v1/jobs", json={"scene": small})
                assert again.status_code == 202 and again.json()["jobs"][0]["cache_hit"]
                assert cb.get(f"/v1/jobs/{long_job['id']}").json()["status"] == "running"

                canceled = {}

                def until(name, data, seen):
                    tiles = [d for n, d in seen if n == "tile"]
                    if name == "tile" and len(tiles) == 3 and not canceled:
                        r = cb.delete(f"/v1/jobs/{long_job['id']}")  # cancel from B
                        assert r.status_code == 200 and r.json()["status"] == "canceled"
                        canceled["at"] = time.monotonic()
                    return name == "done"

                seen = _events(cb, long_job["id"], until)
            names = [n for n, _ in seen]
            assert names[0] == "status" and names[-1] == "done", names
            assert names.count("tile") >= 3  # rendered on A, streamed by B
            assert seen[-1][1]["status"] == "canceled"
            # A stopped rendering it: its progress stops short of the whole image
            time.sleep(1.5)
            job = ca.get(f"/v1/jobs/{long_job['id']}").json()
            assert job["status"] == "canceled" and job["attempts"] == 1
            t0 = job["progress"]["tiles_done"]
            time.sleep(1.0)
            assert ca.get(f"/v1/jobs/{long_job['id']}").json()["progress"]["tiles_done"] == t0
            assert t0 < 2040
            assert "canceled" in a.log() or a.proc.poll() is None
    finally:
        if b is not None:
            assert b.stop() in servers.CLEAN_EXIT, b.log()[-3000:]
        assert a.stop() in servers.CLEAN_EXIT, a.log()[-3000:]


def test_server_killed_mid_job_another_finishes_it(pg_server, tmp_path: Path) -> None:
    env = _cluster_env(pg_server.create_database(), tmp_path / "shared")
    a = servers.start_server(tmp_path / "a", env=env)
    b = None
    try:
        with a.client() as ca:
            running = helpers.submit(ca, {"scene": helpers.medium_scene(3)})
            queued = helpers.submit(ca, {"scene": helpers.variant(helpers.spec_scene(64, 48), 9)})
            helpers.wait_job(ca, running["id"], ("running",), min_tiles=3)
        # SIGKILL while it renders (before B starts, which takes longer than the render:
        # A must not finish it first): A's lease is not renewed any more
        a.kill()
        b = servers.start_server(tmp_path / "b", env=env)
        with b.client() as cb:
            again = helpers.wait_job(cb, running["id"], timeout=300)
            assert again["attempts"] == 2 and again["error"] is None
            assert again["progress"]["tiles_done"] == again["progress"]["tiles_total"] == 2040
            img = helpers.decode(cb.get(f"/v1/jobs/{running['id']}/image").content, "png")
            assert img.shape == (1080, 1920, 3) and img.any()
            small = helpers.wait_job(cb, queued["id"], timeout=120)
            assert small["attempts"] == 1  # never started on A: it just ran on B
            data = cb.get(f"/v1/jobs/{queued['id']}/image").content
            helpers.compare_with_reference(
                data, "png", helpers.variant(helpers.spec_scene(64, 48), 9)
            )
        # B took the orphan back because A's lease ran out: at its start-up when that came
        # first (only expired leases are taken on a shared store), else at a renewal
        taken = [
            line
            for line in b.log().splitlines()
            if "leases ran out" in line or "recovered after an unclean stop" in line
        ]
        assert taken, "B never reaped A's lease"
    finally:
        a.kill()
        if b is not None:
            assert b.stop() in servers.CLEAN_EXIT, b.log()[-3000:]


def _refused(srv, timeout: float = 60.0) -> str:
    try:
        srv.proc.wait(timeout)
    except Exception:  # noqa: BLE001
        srv.kill()
        raise
    assert srv.proc.returncode not in (0, None)
    return srv.log()


def test_newer_schema_is_refused_postgresql(pg_server, tmp_path: Path) -> None:
    import psycopg
    from tessera.jobs.store import open_url

    url = pg_server.create_database()
    open_url(url, sqlite_path=tmp_path / "unused").close()
    with psycopg.connect(url, autocommit=True) as conn:
        conn.execute("INSERT INTO tessera_schema VALUES (99, 'from the future', 0)")
    srv = servers.start_server(tmp_path / "a", env={"TESSERA_DATABASE__URL": url}, wait=False)
    log = _refused(srv)
    assert "tessera serve: database: the job store (postgresql://postgres@127.0.0.1:" in log
    assert f"has schema version 99, newer than this server knows ({KNOWN}" in log
    assert "Traceback" not in log


def test_newer_schema_is_refused_sqlite(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    con = sqlite3.connect(data / "jobs.sqlite3")
    con.execute(
        "CREATE TABLE tessera_schema (version INTEGER PRIMARY KEY, name TEXT, applied_at REAL)"
    )
    con.execute("INSERT INTO tessera_schema VALUES (7, 'from the future', 0)")
    con.commit()
    con.close()
    log = _refused(servers.start_server(data, wait=False))
    assert f"has schema version 7, newer than this server knows ({KNOWN}" in log
    assert "Traceback" not in log


def test_postgres_url_without_the_driver_says_what_to_install(tmp_path: Path) -> None:
    """A plain install (no psycopg) asked for PostgreSQL: the message names the extra."""
    import subprocess

    code = (
        "import sys; sys.modules['psycopg'] = None; sys.modules['psycopg_pool'] = None\n"
        "from tessera.cli import main; sys.exit(main(['serve', '--database', "
        "'postgresql://u@127.0.0.1:1/x', '--data-dir', sys.argv[1]]))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "d")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0
    assert "pip install 'tessera[postgres]'" in r.stderr, r.stderr


@pytest.mark.parametrize("url", ["mysql://x/y", "postgresql:/x"])
def test_unknown_database_url_is_a_usage_error(url: str, tmp_path: Path) -> None:
    import subprocess

    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tessera.cli",
            "serve",
            "--database",
            url,
            "--data-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0 and "database.url" in r.stderr, r.stderr
