"""The job-store contract: every operation, restart recovery, leases and storage faults,
the same assertions on SQLite and on a real PostgreSQL (tests/jobs/conftest.py)."""

from __future__ import annotations

import json
import threading
import time

import pytest
from store_checks import check_owner_and_client_token
from tessera.jobs.store import (
    NewJob,
    QueueFull,
    QuotaExceeded,
    SchemaTooNew,
    StorageError,
    TenantQuotas,
)


def _new(k: int = 0, priority: int = 0, **kw) -> NewJob:
    return NewJob(
        scene_json="{}",
        scene_hash=f"h{k}",
        width=8,
        height=8,
        format="png",
        priority=priority,
        **kw,
    )


def test_submit_get_and_fields(backend) -> None:
    store = backend.open()
    (rec,), created = store.submit(
        [_new(1, 3, name="one", encoding="linear")], max_queued=10, owner="alice"
    )
    assert created and rec.status == "queued" and rec.id.startswith("j_")
    got = store.get(rec.id)
    assert got == rec
    assert (got.name, got.priority, got.owner, got.encoding) == ("one", 3, "alice", "linear")
    assert (got.attempts, got.crashes, got.lease_owner, got.batch) == (0, 0, None, None)
    assert store.get(rec.id, "bob") is None and store.get(rec.id, "alice") == rec
    assert store.get("j_nope") is None
    api = got.as_api()
    assert api["status"] == "queued" and api["links"]["events"].endswith("/events")
    batch, _ = store.submit([_new(2), _new(3)], max_queued=10)
    assert batch[0].batch is not None and batch[0].batch == batch[1].batch
    assert [r.index for r in batch] == [0, 1]
    assert store.has_queued()


def test_claims_by_priority_then_age_suspects_last(backend) -> None:
    store = backend.open()
    a, b, c, d = (
        store.submit([_new(k, p)], max_queued=10)[0][0] for k, p in enumerate((0, 5, 0, 5))
    )
    # b was running at enough unclean stops to be a suspect (one on SQLite, two shared)
    backend.sql("UPDATE jobs SET crashes = ? WHERE id = ?", store.suspect_crashes, b.id)
    backend.sql("UPDATE jobs SET crashes = ? WHERE id = ?", store.suspect_crashes - 1, c.id)
    assert store.claim_next(allow_suspect=False).id == d.id
    order = [store.claim_next().id for _ in range(3)]
    assert order == [a.id, c.id, b.id]
    assert store.claim_next() is None and not store.has_queued()
    rec = store.get(a.id)
    assert rec.status == "running" and rec.attempts == 1 and rec.started_at is not None
    assert rec.lease_owner == store.server_id and rec.lease_expires > time.time()


def test_queue_bound_counts_whole_batches(backend) -> None:
    store = backend.open()
    store.submit([_new(1), _new(2)], max_queued=3)
    with pytest.raises(QueueFull) as e:
        store.submit([_new(3), _new(4)], max_queued=3)
    assert (e.value.queued, e.value.max_queued) == (2, 3)
    assert store.counts()["queued"] == 2
    done = _new(5, cached_result="ab/x.png", cached_stats={"tiles": 1}, cached_sha256="s")
    recs, _ = store.submit([done, done], max_queued=2)  # cache hits take no slot
    assert [(r.status, r.cache_hit, r.result_path) for r in recs] == [
        ("done", True, "ab/x.png")
    ] * 2
    assert recs[0].stats == {"tiles": 1} and recs[0].result_sha256 == "s"


def test_owner_and_client_token(backend) -> None:
    store = backend.open()
    check_owner_and_client_token(store, _new)
    assert store.counts()["queued"] == 2


def test_page_and_counts(backend) -> None:
    store = backend.open()
    ids = [
        store.submit([_new(k)], max_queued=50, owner="a" if k % 2 else "b")[0][0].id
        for k in range(7)
    ]
    store.claim_next()
    page, total = store.page(limit=3)
    assert total == 7 and [r.id for r in page] == ids[::-1][:3]  # newest first
    page, total = store.page(limit=3, offset=6)
    assert total == 7 and [r.id for r in page] == [ids[0]]
    page, total = store.page(owner="a", statuses=["queued"])
    assert total == 3 and {r.owner for r in page} == {"a"}
    page, total = store.page(statuses=["running", "done"])
    assert total == 1 and page[0].id == ids[0]
    assert store.counts() == {
        "waiting": 0,
        "queued": 6,
        "running": 1,
        "done": 0,
        "failed": 0,
        "canceled": 0,
    }


def test_progress_finish_requeue_rerun(backend) -> None:
    store = backend.open()
    (a, b), _ = store.submit([_new(1), _new(2)], max_queued=10)
    assert store.claim_next().id == a.id
    store.update_progress(a.id, 3, 10)
    assert (store.get(a.id).tiles_done, store.get(a.id).tiles_total) == (3, 10)
    assert store.finish(
        a.id, "done", stats={"rays": 5}, result_path="ab/a.png", tiles_done=10, tiles_total=10,
        result_sha256="abc",
    )  # fmt: skip
    rec = store.get(a.id)
    assert (rec.status, rec.stats, rec.result_path, rec.result_sha256) == (
        "done", {"rays": 5}, "ab/a.png", "abc",
    )  # fmt: skip
    assert rec.finished_at is not None and rec.lease_expires is None
    assert not store.finish(a.id, "failed")  # only a running job finishes
    assert not store.requeue(b.id)  # b is queued, not running
    assert store.claim_next().id == b.id
    assert store.requeue(b.id, error="device went away")
    rec = store.get(b.id)
    assert (rec.status, rec.error, rec.lease_owner, rec.attempts) == (
        "queued", "device went away", None, 1,
    )  # fmt: skip
    assert store.rerun(a.id) and not store.rerun(b.id)
    rec = store.get(a.id)
    assert rec.status == "queued" and rec.result_path is None and "checksum" in rec.error


def test_cancel(backend) -> None:
    store = backend.open()
    (a, b, c), _ = store.submit([_new(1), _new(2), _new(3)], max_queued=10, owner="o")
    store.claim_next()
    rec, before = store.cancel(a.id, "o")
    assert before == "running" and rec.status == "canceled" and rec.error == "canceled by request"
    assert not store.finish(a.id, "done")  # a canceled job stays canceled
    rec, before = store.cancel(b.id)
    assert before == "queued" and rec.status == "canceled"
    assert store.cancel(c.id, "someone else") == (None, None)
    assert store.cancel("j_nope") == (None, None)
    rec, before = store.cancel(b.id)
    assert before == "canceled" and rec.status == "canceled"
    assert store.renew([a.id]) == set()  # its runner learns it stopped


def test_restart_recovery(backend) -> None:
    first = backend.open(lease_s=1.0)
    (a, b, c), _ = first.submit([_new(1), _new(2), _new(3)], max_queued=10)
    assert first.claim_next().id == a.id
    assert first.claim_next().id == b.id
    first.finish(b.id, "done", result_path="x")
    first.close()  # the server died with a running

    second = backend.open(lease_s=1.0)
    requeued, failed = second.recover(max_attempts=3)
    if backend.name == "postgresql":
        # another server may be alive and renewing: only an expired lease is taken back
        assert (requeued, failed) == ([], [])
        time.sleep(1.1)
        requeued, failed = second.recover(max_attempts=3)
    assert requeued == [a.id] and failed == []
    rec = second.get(a.id)
    assert (rec.status, rec.crashes, rec.attempts, rec.lease_owner) == ("queued", 1, 1, None)
    assert second.get(b.id).status == "done" and second.get(c.id).status == "queued"
    if second.suspect(rec):  # one server: its crash may be a's doing, a goes last
        assert second.claim_next().id == c.id
        again = second.claim_next()
    else:  # shared: servers die of their own, a resumes in its place in the queue
        again = second.claim_next()
        assert second.claim_next().id == c.id
    assert again.id == a.id and again.attempts == 2
    assert second.suspect(rec) == (backend.name == "sqlite")


def test_attempt_limit_fails_an_interrupted_job(backend) -> None:
    store = backend.open(lease_s=1.0)
    (a,), _ = store.submit([_new(1)], max_queued=10)
    for attempt in (1, 2):
        assert store.claim_next().attempts == attempt
        time.sleep(1.1)
        assert store.reap(max_attempts=2) == (([a.id], []) if attempt == 1 else ([], [a.id]))
    rec = store.get(a.id)
    assert rec.status == "failed" and "interrupted 2 times" in rec.error


def test_lease_renewal_and_takeover(backend) -> None:
    a = backend.open(lease_s=1.0)
    b = backend.open(lease_s=1.0)
    assert a.server_id != b.server_id
    (job,), _ = a.submit([_new(1)], max_queued=10)
    assert a.claim_next().id == job.id
    for _ in range(3):  # renewed in time: never taken
        time.sleep(0.4)
        assert a.renew([job.id, "j_other"]) == {job.id}
        assert b.reap(max_attempts=3) == ([], [])
    assert b.claim_next() is None
    time.sleep(1.1)  # a stops renewing (killed, partitioned)
    assert b.reap(max_attempts=3) == ([job.id], [])
    taken = b.claim_next()
    assert taken.id == job.id and taken.attempts == 2 and taken.lease_owner == b.server_id
    # a comes back: it holds nothing, and can overwrite nothing
    assert a.renew([job.id]) == set()
    a.update_progress(job.id, 9, 9)
    assert not a.finish(job.id, "done", result_path="stale")
    assert not a.requeue(job.id)
    assert b.get(job.id).tiles_done == 0
    assert b.finish(job.id, "done", result_path="fresh")
    assert a.get(job.id).result_path == "fresh"


def test_concurrent_claims_never_share_a_job(backend) -> None:
    stores = [backend.open(), backend.open()]
    ids = {r.id for r in stores[0].submit([_new(k) for k in range(60)], max_queued=100)[0]}
    claimed: list[str] = []
    lock = threading.Lock()

    def worker(store) -> None:
        while (rec := store.claim_next()) is not None:
            with lock:
                claimed.append(rec.id)
            assert store.finish(rec.id, "done")

    threads = [threading.Thread(target=worker, args=(s,)) for s in stores for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(claimed) == sorted(ids)  # every job once, none twice
    assert stores[1].counts()["done"] == 60


def test_schema_versions(backend) -> None:
    store = backend.open()
    known = store.known_version
    assert known >= 2 and store.schema_version() == known
    assert store.migrate() == known  # idempotent
    rows = backend.sql("SELECT version, name FROM tessera_schema ORDER BY version")
    assert [r[0] for r in rows] == list(range(1, known + 1)) and rows[1][1] == "leases"
    assert rows[2][1] == "dependencies"
    assert store.health()["schema_version"] == known
    store.close()
    backend.sql(
        "INSERT INTO tessera_schema (version, name, applied_at) VALUES (?, ?, ?)", 99, "future", 0.0
    )
    with pytest.raises(SchemaTooNew) as e:
        backend.open()
    msg = str(e.value)
    assert "schema version 99" in msg and f"this server knows ({known}" in msg and "newer" in msg


def test_storage_fault_refuses_writes_and_recovers(backend) -> None:
    store = backend.open()
    (a,), _ = store.submit([_new(1)], max_queued=10)
    assert store.writable() is None
    with backend.refusing_writes(store):
        problem = store.writable()
        assert problem is not None and "cannot write" in problem
        with pytest.raises(StorageError) as e:
            store.submit([_new(2)], max_queued=10)
        assert "cannot write" in str(e.value)
        with pytest.raises(StorageError):
            store.claim_next()
        assert store.get(a.id).status == "queued"  # reads go on
        assert store.counts()["queued"] == 1  # nothing half-written
    assert store.writable() is None
    (b,), _ = store.submit([_new(2)], max_queued=10)
    assert store.claim_next().id == a.id and store.counts()["queued"] == 1


def test_connections_dropped_by_the_database(backend) -> None:
    if backend.name != "postgresql":
        pytest.skip("SQLite has no server to drop connections")
    store = backend.open()
    (a,), _ = store.submit([_new(1)], max_queued=10)
    backend.drop_connections()  # as a database restart or failover does
    assert store.get(a.id).status == "queued"  # the pool replaces a dropped connection
    assert store.claim_next().id == a.id
    assert store.health()["backend"] == "postgresql"


def test_transactions_after_dropped_connections(backend) -> None:
    """PostgreSQL pipelines a transaction (BEGIN goes with its first statements): one
    that finds its connection dropped before any answer runs again on another, for a
    submit (answers read before COMMIT) and for a progress write (COMMIT sent with it)."""
    if backend.name != "postgresql":
        pytest.skip("SQLite has no server to drop connections")
    store = backend.open()
    (a,), _ = store.submit([_new(1)], max_queued=10)
    assert store.claim_next().id == a.id
    backend.drop_connections()
    (b,), created = store.submit([_new(2)], max_queued=10, client_token="t", request_hash="h")
    assert created and store.get(b.id).status == "queued"
    backend.drop_connections()
    store.update_progress(a.id, 3, 4)
    assert backend.sql("SELECT tiles_done, tiles_total FROM jobs WHERE id = ?", a.id) == [(3, 4)]
    backend.drop_connections()
    assert store.finish(a.id, "done", result_path="r")
    assert store.counts()["done"] == 1 and store.counts()["queued"] == 1


def test_legacy_sqlite_file_is_migrated(tmp_path) -> None:
    """A file from before schema versions (no tessera_schema, no lease columns) opens."""
    import sqlite3

    from tessera.jobs.store import JobStore

    path = tmp_path / "jobs.sqlite3"
    con = sqlite3.connect(path)
    con.execute(
        "CREATE TABLE jobs (seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, "
        "batch TEXT, idx INTEGER NOT NULL DEFAULT 0, name TEXT, status TEXT NOT NULL, "
        "priority INTEGER NOT NULL DEFAULT 0, format TEXT NOT NULL, scene TEXT NOT NULL, "
        "scene_hash TEXT NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, "
        "created_at REAL NOT NULL, started_at REAL, finished_at REAL, tiles_done INTEGER NOT "
        "NULL DEFAULT 0, tiles_total INTEGER NOT NULL DEFAULT 0, attempts INTEGER NOT NULL "
        "DEFAULT 0, error TEXT, stats TEXT, result_path TEXT, cache_hit INTEGER NOT NULL "
        "DEFAULT 0, owner TEXT, client_token TEXT, request_hash TEXT)"
    )
    con.execute(
        "INSERT INTO jobs (id, status, format, scene, scene_hash, width, height, created_at, "
        "attempts) VALUES ('j_old', 'running', 'png', '{}', 'h', 8, 8, 1.0, 1)"
    )
    con.commit()
    con.close()
    store = JobStore(path)
    try:
        assert store.schema_version() == store.known_version
        assert store.recover(max_attempts=3) == (["j_old"], [])
        rec = store.get("j_old")
        assert rec.status == "queued" and rec.crashes == 1 and rec.encoding is None
    finally:
        store.close()


# ------------------------------------------------------------ dependencies (issue 23)


def _after(*refs, any_outcome: bool = False) -> dict:
    return {
        "after": [(f"after[{i}]", r) for i, r in enumerate(refs)],
        "after_any_outcome": any_outcome,
    }


def _run(store, job_id: str, status: str = "done") -> None:
    """Claim ``job_id`` (it must be the next in the queue) and finish it."""
    got = store.claim_next()
    assert got is not None and got.id == job_id, (got, job_id)
    assert store.finish(job_id, status, error=None if status == "done" else "it broke")


def test_dependencies_wait_until_every_job_is_done(backend) -> None:
    store = backend.open()
    seen: list[tuple[list[str], list[str]]] = []
    store.on_settle = lambda released, failed: seen.append((released, failed))
    (a,), _ = store.submit([_new(1)], max_queued=10, owner="o")
    (b,), _ = store.submit([_new(2)], max_queued=10, owner="o")
    (c,), _ = store.submit([_new(3, priority=9, **_after(a.id, b.id))], max_queued=10, owner="o")
    assert c.status == "waiting" and c.after == [a.id, b.id] and not c.after_any_outcome
    assert c.as_api()["after"] == [a.id, b.id] and c.as_api()["status"] == "waiting"
    assert store.counts()["waiting"] == 1
    assert [r.id for r in store.page(statuses=["waiting"])[0]] == [c.id]
    assert store.waiting_for(a.id) == [c.id]
    _run(store, a.id)  # c has the higher priority, but it waits: a, then b
    assert store.get(c.id).status == "waiting" and seen == []
    assert store.claim_next().id == b.id
    assert store.finish(b.id, "done")
    assert store.get(c.id).status == "queued" and seen == [([c.id], [])]
    assert store.claim_next().id == c.id


def test_a_failed_or_canceled_dependency_fails_its_dependents(backend) -> None:
    store = backend.open()
    (a,), _ = store.submit([_new(1)], max_queued=10)
    # a batch: b after a; c after b (an index of the batch); d after a, whatever happens
    b, c, d = store.submit(
        [
            _new(2, **_after(a.id)),
            _new(3, after=[("after.1[0]", 0)]),
            _new(4, **_after(a.id, any_outcome=True)),
        ],
        max_queued=10,
    )[0]
    assert (b.status, c.status, d.status) == ("waiting",) * 3 and c.after == [b.id]
    _run(store, a.id, "failed")
    b, c, d = (store.get(j.id) for j in (b, c, d))
    assert b.status == "failed" and a.id in b.error and "failed" in b.error
    assert c.status == "failed" and b.id in c.error  # the reason names its own dependency
    assert d.status == "queued" and d.error is None
    assert b.finished_at is not None
    (e,), _ = store.submit([_new(5)], max_queued=10)
    (f,), _ = store.submit([_new(6, **_after(e.id))], max_queued=10)
    store.cancel(e.id)
    f = store.get(f.id)
    assert f.status == "failed" and e.id in f.error and "canceled" in f.error
    # a waiting job canceled: nothing else changes, its dependents fail
    (g,), _ = store.submit([_new(7, **_after(d.id))], max_queued=10)
    (h,), _ = store.submit([_new(8, **_after(g.id))], max_queued=10)
    rec, before = store.cancel(g.id)
    assert before == "waiting" and rec.status == "canceled"
    assert store.get(h.id).status == "failed" and g.id in store.get(h.id).error


def test_dependencies_finished_before_the_submit(backend) -> None:
    store = backend.open()
    (a, b), _ = store.submit([_new(1), _new(2)], max_queued=10)
    _run(store, a.id, "done")
    _run(store, b.id, "failed")
    (c,), _ = store.submit([_new(3, **_after(a.id))], max_queued=10)
    assert c.status == "queued"
    (d,), _ = store.submit([_new(4, **_after(a.id, b.id))], max_queued=10)
    assert d.status == "failed" and b.id in d.error
    (e,), _ = store.submit([_new(5, **_after(a.id, b.id, any_outcome=True))], max_queued=10)
    assert e.status == "queued"
    # a job with dependencies is not served from the result cache at submit: it waits
    hit = _new(6, cached_result="ab/x.png", cached_sha256="s", **_after(c.id))
    (f,), _ = store.submit([hit], max_queued=10)
    assert (f.status, f.cache_hit, f.result_path) == ("waiting", False, None)


def test_unknown_or_foreign_dependencies_are_refused(backend) -> None:
    from tessera.jobs.store import DependencyError

    store = backend.open()
    (mine,), _ = store.submit([_new(1)], max_queued=10, owner="alice")
    (theirs,), _ = store.submit([_new(2)], max_queued=10, owner="bob")
    for bad in ("j_0000000000000000", theirs.id):
        with pytest.raises(DependencyError) as e:
            store.submit([_new(3, **_after(mine.id, bad))], max_queued=10, owner="alice")
        assert e.value.path == "after[1]" and bad in str(e.value)
    assert store.counts()["queued"] == 2 and store.counts()["waiting"] == 0  # nothing stored
    # waiting jobs count against the queue bound
    store.submit([_new(4, **_after(mine.id))], max_queued=10, owner="alice")
    with pytest.raises(QueueFull):
        store.submit([_new(5)], max_queued=3, owner="alice")


def test_dependencies_survive_a_restart(backend) -> None:
    first = backend.open(lease_s=1.0)
    (a,), _ = first.submit([_new(1)], max_queued=10)
    (b,), _ = first.submit([_new(2, **_after(a.id))], max_queued=10)
    assert first.claim_next().id == a.id
    first.close()  # the server died while a ran
    time.sleep(1.1)  # PostgreSQL: a's lease must run out before another server takes it
    second = backend.open(lease_s=1.0)
    assert second.recover(max_attempts=3) == ([a.id], [])
    rec = second.get(b.id)
    assert rec.status == "waiting" and rec.after == [a.id]
    assert second.claim_next().id == a.id and second.claim_next() is None
    assert second.finish(a.id, "done")
    assert second.get(b.id).status == "queued"
    # a dependency left finished with its dependent still waiting (a store written by
    # hand, or before the fix): the start-up recovery settles it
    (c,), _ = second.submit([_new(3, **_after(b.id))], max_queued=10)
    backend.sql("UPDATE jobs SET status = 'done' WHERE id = ?", b.id)
    second.recover(max_attempts=3)
    assert second.get(c.id).status == "queued"


def test_two_dependencies_finishing_at_once_release_their_job(backend) -> None:
    """Two servers finish the two jobs one job waits for at the same moment: the job is
    queued once, whatever the order of the commits."""
    one, two = backend.open(), backend.open()
    for _ in range(5):
        (a, b), _ = one.submit([_new(1), _new(2)], max_queued=100)
        (c,), _ = one.submit([_new(3, **_after(a.id, b.id))], max_queued=100)
        assert one.claim_next().id == a.id and two.claim_next().id == b.id
        barrier = threading.Barrier(2)

        def finish(store, job_id, barrier=barrier):
            barrier.wait()
            store.finish(job_id, "done")

        threads = [
            threading.Thread(target=finish, args=(s, j)) for s, j in ((one, a.id), (two, b.id))
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert one.get(c.id).status == "queued"
        assert one.claim_next().id == c.id
        one.finish(c.id, "done")


# ------------------------------------------------------------ webhook outbox (issue 23)

HOOK = {"url": "https://hooks.example.com/t", "events": ["done", "failed", "canceled"]}


def test_outbox_events_are_written_with_the_change(backend) -> None:
    store = backend.open()
    (a, b, plain), _ = store.submit(
        [_new(1, notify=HOOK), _new(2, notify={**HOOK, "events": ["failed"]}), _new(3)],
        max_queued=10,
        owner="o",
    )
    assert a.notify == HOOK and store.get(a.id).notify == HOOK and plain.notify is None
    _run(store, a.id, "done")
    _run(store, b.id, "done")  # b asked for failures only
    _run(store, plain.id, "done")  # no notify: no event
    (ev,) = [e for e, _ in store.deliveries(a.id)]
    assert store.deliveries(b.id) == [] and store.deliveries(plain.id) == []
    body = json.loads(ev.payload)
    assert (ev.kind, ev.url, ev.owner, ev.status, ev.attempts) == (
        "done",
        HOOK["url"],
        "o",
        "pending",
        0,
    )
    assert body["id"] == ev.id and body["type"] == "job.done"
    assert body["job"]["id"] == a.id and body["job"]["status"] == "done"
    # canceled, a failed dependency, and a cache hit done at submit
    (c,), _ = store.submit([_new(4, notify=HOOK)], max_queued=10)
    (d,), _ = store.submit([_new(5, notify=HOOK, **_after(c.id))], max_queued=10)
    store.cancel(c.id)
    assert [e.kind for e, _ in store.deliveries(c.id)] == ["canceled"]
    (dev,) = [e for e, _ in store.deliveries(d.id)]
    assert dev.kind == "failed" and c.id in json.loads(dev.payload)["job"]["error"]
    hit = _new(6, notify=HOOK, cached_result="ab/x.png", cached_sha256="s")
    (e,), _ = store.submit([hit], max_queued=10)
    assert [x.kind for x, _ in store.deliveries(e.id)] == ["done"]
    # progress: only while the job runs
    (f,), _ = store.submit([_new(7, notify={**HOOK, "events": ["progress"]})], max_queued=10)
    assert store.add_progress_event(f.id, 1, 4) is None  # queued, not running
    assert store.claim_next().id == f.id
    pid = store.add_progress_event(f.id, 2, 4)
    (pev,) = [x for x, _ in store.deliveries(f.id)]
    assert pev.id == pid and json.loads(pev.payload)["job"]["progress"] == {
        "tiles_done": 2,
        "tiles_total": 4,
    }


def test_outbox_leases_attempts_and_at_least_once(backend) -> None:
    store = backend.open()
    other = backend.open()  # another server on the same store
    (a,), _ = store.submit([_new(1, notify=HOOK)], max_queued=10)
    _run(store, a.id, "done")
    (ev,) = store.claim_events(10, lease_s=0.5)
    assert other.claim_events(10, lease_s=0.5) == []  # leased to the first
    time.sleep(0.6)  # the first died mid-delivery: the lease runs out, the event is due again
    (again,) = other.claim_events(10, lease_s=30)
    assert again.id == ev.id and again.payload == ev.payload
    later = time.time() + 60
    other.record_attempt(
        ev.id, status_code=500, error="the receiver answered 500", duration_ms=3.0,
        delivered=False, next_at=later,
    )  # fmt: skip
    (rec, attempts) = store.deliveries(a.id)[0]
    assert (rec.status, rec.attempts, rec.last_error) == ("pending", 1, "the receiver answered 500")
    assert abs(rec.next_at - later) < 1e-3 and attempts[0]["status_code"] == 500
    assert store.claim_events(10, lease_s=30) == []  # not due before next_at
    backend.sql("UPDATE webhook_events SET next_at = 0 WHERE id = ?", ev.id)
    (due,) = store.claim_events(10, lease_s=30)
    store.record_attempt(
        due.id, status_code=200, error=None, duration_ms=2.0, delivered=True, next_at=None
    )
    rec, attempts = store.deliveries(a.id)[0]
    assert (rec.status, rec.attempts, rec.last_error) == ("delivered", 2, None)
    assert [x["attempt"] for x in attempts] == [1, 2] and rec.delivered_at is not None
    assert store.claim_events(10, lease_s=30) == []  # delivered: never again
    (b,), _ = store.submit([_new(2, notify=HOOK)], max_queued=10)
    _run(store, b.id, "failed")
    (ev,) = store.claim_events(10, lease_s=30)
    store.record_attempt(
        ev.id, status_code=None, error="timeout", duration_ms=1.0, delivered=False, next_at=None
    )
    assert store.deliveries(b.id)[0][0].status == "gave_up"
    assert store.claim_events(10, lease_s=30) == []


def test_outbox_leases_are_released_at_a_single_servers_restart(backend) -> None:
    first = backend.open(lease_s=1.0)
    (a,), _ = first.submit([_new(1, notify=HOOK)], max_queued=10)
    _run(first, a.id, "done")
    assert len(first.claim_events(10, lease_s=600)) == 1
    first.close()  # killed while it delivered
    second = backend.open(lease_s=1.0)
    second.recover(max_attempts=3)
    got = second.claim_events(10, lease_s=600)
    # one server per SQLite file: its restart takes the leases back at once; a shared
    # store waits for the lease (another server may be delivering it)
    assert len(got) == (1 if backend.name == "sqlite" else 0)


def test_a_version_2_sqlite_file_keeps_its_jobs_through_the_rebuild(tmp_path) -> None:
    """Schema version 3 rebuilds SQLite's jobs table (a CHECK constraint cannot be
    altered): every row, its order (seq) and the AUTOINCREMENT counter survive."""
    import sqlite3

    from tessera.jobs.store import SQLiteJobStore
    from tessera.jobs.store import sqlite as sqlite_backend

    class Version2(SQLiteJobStore):
        migrations = sqlite_backend.MIGRATIONS[:2]

    path = tmp_path / "jobs.sqlite3"
    Version2(path).close()  # a file as the server before dependencies left it
    con = sqlite3.connect(path)
    for jid, status, lease in (("j_a", "running", "old-server"), ("j_b", "queued", None)):
        con.execute(
            "INSERT INTO jobs (id, status, format, scene, scene_hash, width, height, "
            "created_at, attempts, owner, lease_owner) VALUES (?, ?, 'png', '{}', 'h', 8, 8, "
            "1.0, ?, 'o', ?)",
            (jid, status, 1 if lease else 0, lease),
        )
    con.execute(
        "INSERT INTO jobs (id, status, format, scene, scene_hash, width, height, created_at) "
        "VALUES ('j_c', 'done', 'png', '{}', 'h', 8, 8, 1.0)"
    )
    con.execute("DELETE FROM jobs WHERE id = 'j_c'")  # the counter is past every row
    con.commit()
    top = con.execute("SELECT seq FROM sqlite_sequence WHERE name = 'jobs'").fetchone()[0]
    con.close()
    store = SQLiteJobStore(path)
    try:
        assert store.schema_version() == store.known_version >= 3
        got = store.get("j_a")
        assert (got.status, got.owner, got.attempts) == ("running", "o", 1)
        assert got.lease_owner == "old-server" and got.after == [] and got.notify is None
        assert store.get("j_b").status == "queued" and store.get("j_c") is None
        (d,), _ = store.submit([_new(4, **_after("j_b"))], max_queued=10, owner="o")
        assert d.seq > top and d.status == "waiting"  # no seq is handed out twice
        assert [r.id for r in store.page()[0]] == [d.id, "j_b", "j_a"]
    finally:
        store.close()


def _sequence(k: int = 0, frames=(1, 2, 3, 4), chunk: int = 2, **kw) -> NewJob:
    spec = ",".join(str(f) for f in frames)
    return _new(k, frames={"spec": spec, "list": list(frames), "chunk": chunk}, **kw)


def test_a_sequence_is_one_job_with_a_row_per_frame(backend) -> None:
    store = backend.open()
    (rec,), _ = store.submit([_sequence(1, (5, 1, 9))], max_queued=10, owner="o")
    assert rec.frames == {"spec": "5,1,9", "list": [5, 1, 9], "chunk": 2}
    assert (rec.status, rec.batch, rec.tiles_done, rec.tiles_total) == ("queued", None, 0, 3)
    api = rec.as_api()
    assert api["frames"]["list"] == [5, 1, 9] and api["frames"]["count"] == 3
    assert api["progress"] == {"tiles_done": 0, "tiles_total": 3, "frames_done": 0,
                               "frames_total": 3}  # fmt: skip
    assert [(f.pos, f.frame, f.status, f.attempts) for f in store.frames(rec.id)] == [
        (0, 5, "queued", 0), (1, 1, "queued", 0), (2, 9, "queued", 0),
    ]  # fmt: skip
    assert store.frame(rec.id, 9).pos == 2 and store.frame(rec.id, 2) is None
    assert store.counts()["queued"] == 1  # one job, however many frames
    (plain,), _ = store.submit([_new(2)], max_queued=10)
    assert plain.frames is None and store.frames(plain.id) == []
    assert plain.as_api()["frames"] is None and "frames_done" not in plain.as_api()["progress"]


def test_sequence_frames_progress_retry_and_finish(backend) -> None:
    store = backend.open()
    (rec,), _ = store.submit([_sequence(1)], max_queued=10)
    assert store.start_frames(rec.id, [1, 2]) is None  # not running here: nothing recorded
    assert store.frames(rec.id)[0].attempts == 0
    assert store.claim_next().id == rec.id
    assert store.start_frames(rec.id, [1, 2]) == 1
    assert store.finish_frame(rec.id, 1, "done", stats={"rays": 7}, result_path="a/1.png",
                              result_sha256="s1")  # fmt: skip
    one = store.frame(rec.id, 1)
    assert (one.status, one.stats, one.result_path, one.result_sha256) == (
        "done", {"rays": 7}, "a/1.png", "s1",
    )  # fmt: skip
    assert one.finished_at is not None
    assert store.get(rec.id).tiles_done == 1  # progress counts frames
    # a device error on frame 2: the job is queued again, frame 1 stays done
    assert store.requeue(rec.id, error="retrying frames 2: device went away")
    again = store.get(rec.id)
    assert (again.status, again.tiles_done) == ("queued", 1)
    assert store.frame(rec.id, 2).state(again.status) == "queued"  # left running: queued
    assert store.claim_next().id == rec.id and store.get(rec.id).tiles_done == 1
    assert store.start_frames(rec.id, [1, 2]) == 2  # frame 2's second attempt; 1 is done
    assert store.frame(rec.id, 1).attempts == 1
    assert store.finish_frame(rec.id, 2, "done", result_path="a/2.png")
    assert store.start_frames(rec.id, [3, 4]) == 1
    assert store.finish_frame(rec.id, 3, "done") and store.finish_frame(rec.id, 4, "done")
    assert store.finish(rec.id, "done", stats={"frames": 4}, tiles_done=4, tiles_total=4)
    done = store.get(rec.id)
    assert (done.status, done.tiles_done, done.tiles_total) == ("done", 4, 4)
    assert [f.state("done") for f in store.frames(rec.id)] == ["done"] * 4
    assert not store.finish_frame(rec.id, 4, "failed")  # the job is not running any more
    # a frame whose stored result fails its checksum renders again: the job is queued
    assert store.rerun_frame(rec.id, 2) and not store.rerun_frame(rec.id, 2)
    back = store.get(rec.id)
    assert (back.status, back.tiles_done) == ("queued", 3)
    assert store.frame(rec.id, 2).status == "queued" and store.frame(rec.id, 2).result_path is None


def test_a_canceled_sequence_records_no_more_frames(backend) -> None:
    store = backend.open()
    (rec,), _ = store.submit([_sequence(1)], max_queued=10, owner="o")
    store.claim_next()
    store.start_frames(rec.id, [1, 2])
    store.finish_frame(rec.id, 1, "done")
    canceled, before = store.cancel(rec.id, "o")
    assert before == "running" and canceled.status == "canceled"
    assert not store.finish_frame(rec.id, 2, "done")
    assert store.start_frames(rec.id, [3, 4]) is None
    states = [f.state(canceled.status) for f in store.frames(rec.id)]
    assert states == ["done", "canceled", "canceled", "canceled"]
    assert store.get(rec.id).tiles_done == 1


def test_a_sequence_survives_a_restart(backend) -> None:
    first = backend.open(lease_s=1.0)
    (rec,), _ = first.submit([_sequence(1, (1, 2, 3))], max_queued=10)
    first.claim_next()
    first.start_frames(rec.id, [1, 2])
    first.finish_frame(rec.id, 1, "done", result_path="r/1.png", result_sha256="x")
    first.close()  # the server died rendering frame 2

    second = backend.open(lease_s=1.0)
    if backend.name == "postgresql":
        time.sleep(1.1)  # the dead server's lease runs out
    requeued, _ = second.recover(max_attempts=3)
    assert requeued == [rec.id]
    back = second.get(rec.id)
    assert (back.status, back.tiles_done, back.tiles_total) == ("queued", 1, 3)
    assert back.frames == {"spec": "1,2,3", "list": [1, 2, 3], "chunk": 2}
    frames = second.frames(rec.id)
    assert [(f.frame, f.state(back.status)) for f in frames] == [
        (1, "done"), (2, "queued"), (3, "queued"),
    ]  # fmt: skip
    assert frames[0].result_path == "r/1.png" and frames[1].attempts == 1


def test_outbox_prune_deletes_only_finished_events_past_the_retention(backend) -> None:
    store = backend.open()
    jobs, _ = store.submit([_new(k, notify=HOOK) for k in range(5)], max_queued=10)
    for j in jobs:
        _run(store, j.id, "done")
    evs = [store.deliveries(j.id)[0][0] for j in jobs]
    old_ok, old_gone, new_ok, old_pending, retrying = (e.id for e in evs)
    now = time.time()
    for eid, delivered, next_at in (
        (old_ok, True, None),
        (old_gone, False, None),
        (new_ok, True, None),
        (retrying, False, now + 60),
    ):
        store.record_attempt(
            eid,
            status_code=200 if delivered else 500,
            error=None if delivered else "no",
            duration_ms=1.0,
            delivered=delivered,
            next_at=next_at,
        )
    # two finished ones 10 days ago; the pending one never tried, made 10 days ago
    for eid in (old_ok, old_gone, old_pending):
        backend.sql(
            "UPDATE webhook_events SET next_at = ?, created_at = ? WHERE id = ?",
            now - 10 * 86400,
            now - 10 * 86400,
            eid,
        )
    assert store.prune_events(now - 7 * 86400, batch=1) == 2  # batches of one: three rounds
    left = {e.id: e.status for j in jobs for e, _ in store.deliveries(j.id)}
    assert left == {new_ok: "delivered", old_pending: "pending", retrying: "pending"}
    attempts = backend.sql("SELECT event_id FROM webhook_attempts ORDER BY event_id")
    assert sorted(r[0] for r in attempts) == sorted([new_ok, retrying])
    assert store.prune_events(now - 7 * 86400) == 0
    assert store.prune_events(time.time() + 1) == 1  # new_ok, once its retention is over
    assert {e.id for j in jobs for e, _ in store.deliveries(j.id)} == {old_pending, retrying}


# ------------------------------------------------------------------ quotas (issue 23)


def test_queued_quota_is_per_tenant_and_counts_whole_batches(backend) -> None:
    store = backend.open()
    store.quotas = TenantQuotas(max_queued=3)
    store.quota_retry_s = 7
    store.submit([_new(1), _new(2)], max_queued=100, owner="alice")
    with pytest.raises(QuotaExceeded) as e:
        store.submit([_new(3), _new(4)], max_queued=100, owner="alice")
    q = e.value
    assert (q.quota, q.limit, q.used, q.requested, q.retry_after_s) == ("max_queued", 3, 2, 2, 7)
    assert store.counts()["queued"] == 2  # nothing of the refused batch was written
    store.submit([_new(5), _new(6), _new(7)], max_queued=100, owner="bob")  # bob's own 3
    store.submit([_new(8)], max_queued=100, owner="alice")  # alice's third
    done = _new(9, cached_result="ab/x.png", cached_stats={"tiles": 1}, cached_sha256="s")
    (hit,), _ = store.submit([done], max_queued=100, owner="alice")  # a cache hit waits not
    assert hit.status == "done"
    with pytest.raises(QuotaExceeded):
        store.submit([_new(10)], max_queued=100, owner="alice")
    claimed = store.claim_next()  # a running job is no longer queued
    assert claimed.owner == "alice"
    store.submit([_new(10)], max_queued=100, owner="alice")
    assert store.usage("alice")["queued"] == 3 and store.usage("alice")["running"] == 1
    assert store.usage("bob")["queued"] == 3 and store.usage(None)["queued"] == 0


def test_running_quota_is_kept_at_claim_over_every_server(backend) -> None:
    a_srv, b_srv = backend.open(), backend.open()
    for s in (a_srv, b_srv):
        s.quotas = TenantQuotas(max_running=1)
    (a1, a2), _ = a_srv.submit([_new(1, 5), _new(2, 5)], max_queued=10, owner="alice")
    (b1,), _ = a_srv.submit([_new(3)], max_queued=10, owner="bob")
    assert a_srv.claim_next().id == a1.id
    # alice is at her limit on server A: server B passes over a2 (higher priority) to bob's
    assert b_srv.claim_next().id == b1.id
    assert b_srv.claim_next() is None and a_srv.claim_next() is None
    assert a_srv.has_queued() and a_srv.get(a2.id).status == "queued"
    assert b_srv.usage("alice")["running"] == 1 and b_srv.usage("alice")["queued"] == 1
    assert a_srv.finish(a1.id, "done")
    assert b_srv.claim_next().id == a2.id
    unlimited = backend.open()  # a store without quotas claims as before
    (c,), _ = unlimited.submit([_new(4)], max_queued=10, owner="alice")
    assert unlimited.claim_next().id == c.id


def test_pixels_per_day_are_counted_in_the_store_per_utc_day(backend) -> None:
    from tessera.jobs.store.quotas import seconds_to_day_end, utc_day

    a_srv, b_srv = backend.open(), backend.open()
    for s in (a_srv, b_srv):
        s.quotas = TenantQuotas(pixels_per_day=300)
    # yesterday's count is another day's: it is not today's
    backend.sql(
        "INSERT INTO tenant_usage (owner, day, pixels) VALUES (?, ?, ?)",
        "alice",
        utc_day(time.time() - 86400),
        10**6,
    )
    a_srv.submit([_new(1), _new(2)], max_queued=10, owner="alice")  # 2 x 8 x 8 = 128
    assert b_srv.charge_pixels("alice", 100) == 228  # a synchronous render on server B
    t0 = time.time()
    with pytest.raises(QuotaExceeded) as e:
        a_srv.submit([_new(3), _new(4)], max_queued=10, owner="alice")  # 128 more: 356 > 300
    q = e.value
    assert (q.quota, q.limit, q.used, q.requested) == ("pixels_per_day", 300, 228, 128)
    left = seconds_to_day_end(t0)
    assert left - 2 <= q.retry_after_s <= left and 1 <= q.retry_after_s <= 86400
    with pytest.raises(QuotaExceeded):
        b_srv.charge_pixels("alice", 73)  # 301
    assert a_srv.charge_pixels("alice", 72) == 300  # exactly the limit is allowed
    assert a_srv.charge_pixels("bob", 300) == 300  # bob has his own day
    u = b_srv.usage("alice")
    assert (u["pixels_today"], u["day"], u["queued"]) == (300, utc_day(), 2)
    assert u["day_ends_at"] > time.time() and u["day_ends_at"] % 86400 == 0
    assert backend.sql(
        "SELECT pixels FROM tenant_usage WHERE owner = ? AND day = ?", "alice", utc_day()
    ) == [(300,)]
    # an idempotent replay adds nothing; without a limit pixels are still counted
    free = backend.open()
    free.submit([_new(5)], max_queued=10, owner="carol", client_token="t", request_hash="r")
    free.submit([_new(5)], max_queued=10, owner="carol", client_token="t", request_hash="r")
    assert free.usage("carol")["pixels_today"] == 64
    free.submit([_new(6)], max_queued=10)  # no auth: the empty tenant
    assert free.usage(None)["pixels_today"] == 64


def test_a_sequence_job_counts_every_frame_against_pixels_per_day(backend) -> None:
    store = backend.open()
    store.quotas = TenantQuotas(pixels_per_day=8 * 8 * 5)
    store.submit([_sequence(1, (1, 2, 3, 4))], max_queued=10, owner="dora")  # 4 frames of 8x8
    assert store.usage("dora")["pixels_today"] == 4 * 64
    with pytest.raises(QuotaExceeded) as e:  # two more frames would pass 5 frames' pixels
        store.submit([_sequence(2, (1, 2))], max_queued=10, owner="dora")
    assert (e.value.quota, e.value.used, e.value.requested) == ("pixels_per_day", 256, 128)
