"""The job store's operations, once, in SQL both backends run (SQLite and PostgreSQL).

One row per job (a batch is several rows sharing ``batch``). A job is committed before
``POST /v1/jobs`` answers 202. Servers claim queued jobs in priority then submission
order (``seq``); a claim is a **lease**: the row names the server (``lease_owner``) and
a deadline (``lease_expires``, ``lease_s`` ahead) that the server's runner renews while
the job renders. Progress, finish and requeue only apply while the lease is the
caller's, so a server that lost its lease (killed, partitioned, stalled) cannot overwrite
what the server that took the job over records. ``reap`` puts the jobs whose lease ran
out back in the queue (or fails those started ``max_attempts`` times), as ``recover``
does at start-up.

**Schema versions.** Each backend lists its migrations in order; version N is the N-th.
The table ``tessera_schema`` has one row per migration applied (version, name, time).
At open, under a lock (SQLite: ``BEGIN IMMEDIATE``; PostgreSQL: an advisory lock), the
migrations past the highest row are applied in one transaction; a store whose highest
version is above what this server knows is refused (:class:`SchemaTooNew`): a newer
server migrated it, and an older one must not write rows it does not understand.

Placeholders are written ``?`` here; the PostgreSQL backend turns them into ``%s``.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from ... import __version__
from .quotas import (
    UNLIMITED,
    TenantQuotas,
    charge,
    check_queued,
    day_end,
    owner_key,
    running_clause,
    utc_day,
)
from .records import (
    COLUMNS,
    EVENT_COLUMNS,
    FINAL_STATUSES,
    FRAME_COLUMNS,
    STATUSES,
    ClientTokenConflict,
    DependencyError,
    FrameRecord,
    JobRecord,
    NewJob,
    QueueFull,
    SchemaTooNew,
    StorageError,
    WebhookEvent,
    event,
    frame_record,
    is_storage_fault,
    iso,
    new_id,
    record,
)

log = logging.getLogger("tessera.jobs")

DEFAULT_LEASE_S = 30.0

SCHEMA_TABLE = (
    "CREATE TABLE IF NOT EXISTS tessera_schema ("
    "version INTEGER PRIMARY KEY, name TEXT NOT NULL, applied_at DOUBLE PRECISION NOT NULL)"
)

Executor = Any  # what a transaction yields: .execute(sql, args) -> a DB-API cursor

# Schema version 4 on both backends (DOUBLE PRECISION is REAL to SQLite): the webhook
# outbox, one row per event, written in the transaction that made the event; and every
# delivery attempt.
WEBHOOK_STEPS = (
    "ALTER TABLE jobs ADD COLUMN notify TEXT",
    "CREATE TABLE IF NOT EXISTS webhook_events ("
    "id TEXT PRIMARY KEY, job_id TEXT NOT NULL, owner TEXT, kind TEXT NOT NULL, "
    "url TEXT NOT NULL, payload TEXT NOT NULL, created_at DOUBLE PRECISION NOT NULL, "
    "next_at DOUBLE PRECISION NOT NULL, attempts INTEGER NOT NULL DEFAULT 0, "
    "status TEXT NOT NULL DEFAULT 'pending', delivered_at DOUBLE PRECISION, last_error TEXT, "
    "lease_owner TEXT, lease_expires DOUBLE PRECISION)",
    "CREATE INDEX IF NOT EXISTS webhook_events_due ON webhook_events (status, next_at)",
    "CREATE INDEX IF NOT EXISTS webhook_events_job ON webhook_events (job_id, created_at)",
    "CREATE TABLE IF NOT EXISTS webhook_attempts ("
    "event_id TEXT NOT NULL, attempt INTEGER NOT NULL, at DOUBLE PRECISION NOT NULL, "
    "status_code INTEGER, error TEXT, duration_ms DOUBLE PRECISION, "
    "PRIMARY KEY (event_id, attempt))",
)

# Schema version 5 on both backends: sequence jobs (an animated scene's frames). The job
# row carries its frame list (``frames``, JSON); each frame has a row of job_frames with
# its state, its chunk's attempts and its result (as a job row holds a single image's).
FRAME_STEPS = (
    "ALTER TABLE jobs ADD COLUMN frames TEXT",
    "CREATE TABLE IF NOT EXISTS job_frames ("
    "job_id TEXT NOT NULL, pos INTEGER NOT NULL, frame INTEGER NOT NULL, "
    "status TEXT NOT NULL DEFAULT 'queued', attempts INTEGER NOT NULL DEFAULT 0, "
    "error TEXT, stats TEXT, result_path TEXT, result_sha256 TEXT, "
    "finished_at DOUBLE PRECISION, PRIMARY KEY (job_id, pos))",
    "CREATE UNIQUE INDEX IF NOT EXISTS job_frames_frame ON job_frames (job_id, frame)",
)

# A sequence job keeps the frames it finished through a re-queue (they are stored): its
# progress (tiles_done counts its frames) stays; a single image starts again from 0.
_KEEP_FRAMES = "tiles_done = CASE WHEN frames IS NULL THEN 0 ELSE tiles_done END"


def job_pixels(job: NewJob) -> int:
    """What a job counts against ``quotas.pixels_per_day``: width x height, times its
    frames when it has several (``frames``: a sequence job's record, a count or a list)."""
    frames = getattr(job, "frames", None)
    if isinstance(frames, dict):  # a sequence job: {"spec", "list", "chunk"}
        frames = frames.get("list") or []
    if isinstance(frames, int):
        n = frames
    elif frames is not None:
        n = len(frames)
    else:
        n = 1
    return int(job.width) * int(job.height) * max(1, n)


@dataclass(frozen=True)
class Migration:
    """One schema version: statements (or callables taking the executor) run in order."""

    name: str
    steps: tuple[str | Callable[[Executor], None], ...]


def server_identity() -> str:
    """This process among the servers sharing a store: host, pid and a random tag."""
    return f"{socket.gethostname()}:{os.getpid()}:{new_id('s')[2:10]}"


class JobStore(ABC):
    """The jobs table and every query the service makes of it (thread-safe)."""

    backend: str = ""  # "sqlite" or "postgresql"
    migrations: Sequence[Migration] = ()
    skip_locked = ""  # appended to the claim's inner SELECT (PostgreSQL: FOR UPDATE SKIP LOCKED)
    for_update = ""  # appended to a SELECT that a transaction then updates
    single_server = False  # True: no other server can hold a lease (one SQLite file)
    # Unclean stops while a job ran after which it is a suspect (perhaps their cause):
    # claimed after every other job, and run alone. One server: the first (its crash is
    # likely the job's). Several: the second, since servers also die of their own (a
    # node lost, a deploy) and an orphan must resume within its lease, not behind the
    # whole queue; a job that kills two servers is isolated, and max_attempts ends it.
    suspect_crashes = 1

    def __init__(self, *, lease_s: float = DEFAULT_LEASE_S, server_id: str | None = None):
        self.lease_s = float(lease_s)
        self.server_id = server_id or server_identity()
        # called after a commit that moved waiting jobs on (released: queued; failed: a
        # dependency failed): the runner publishes their events and wakes its workers
        self.on_settle: Callable[[list[str], list[str]], None] | None = None
        # called when a webhook event was written (the deliverer looks sooner)
        self.on_event: Callable[[], None] | None = None
        # every tenant's limits (quotas.py) and the Retry-After of a count quota's 429
        self.quotas: TenantQuotas = UNLIMITED
        self.quota_retry_s = 10

    # ------------------------------------------------------------ backend hooks

    @abstractmethod
    def _transaction(self, *, lossy: bool = False) -> Any:
        """A context manager: one transaction, yielding an executor; commits on success.
        ``lossy``: its writes may be lost if the database crashes soon after the commit
        (PostgreSQL: ``synchronous_commit = off``, no wait for the WAL flush); only for
        what the next write replaces anyway (progress counts), never for what a client
        was told is accepted or finished."""

    @abstractmethod
    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[tuple]:
        """Rows of one read-only statement."""

    @abstractmethod
    def _lock_schema(self, ex: Executor) -> None:
        """Inside the migration transaction: keep other servers out until it commits."""

    def _lock_submit(self, ex: Executor) -> None:
        """Inside a submit: serialise submits (the queue bound and client tokens)."""
        return None  # one writer at a time already (SQLite)

    def _notify(self, ex: Executor, channel: str, payload: str) -> None:
        """Inside a transaction: tell the other servers (sent when it commits)."""
        return None  # no other servers (SQLite)

    @abstractmethod
    def close(self) -> None:
        """Close connections."""

    @abstractmethod
    def writable(self) -> str | None:
        """None when the store can write now, else why not."""

    def where(self) -> str:
        """The store, for messages (no password)."""
        return self.backend

    def follow(self, hub: Any, *, cancel: Callable[[str], Any], queued: Callable[[], Any]) -> None:
        """Carry events, cancels and new-job wake-ups between the servers sharing this
        store (one server per SQLite file: nothing to carry)."""
        return None

    # ------------------------------------------------------------ transactions

    @contextmanager
    def _faults(self, doing: str) -> Iterator[None]:
        """A store that refuses (full, read-only, gone) is a :class:`StorageError`."""
        try:
            yield
        except Exception as e:
            if is_storage_fault(e) and not isinstance(e, StorageError):
                raise StorageError(f"the job store cannot {doing}: {e}") from None
            raise

    @contextmanager
    def _tx(self, *, lossy: bool = False) -> Iterator[Executor]:
        """A write transaction (``lossy``: see :meth:`_transaction`)."""
        with self._faults("write"), self._transaction(lossy=lossy) as ex:
            yield ex

    def _statement(self, sql: str, args: Sequence[Any]) -> tuple[list[tuple], int]:
        """One write statement on its own (its rows, its row count): a transaction of
        one; a backend may send it without BEGIN/COMMIT."""
        with self._transaction() as ex:
            cur = ex.execute(sql, args)
            rows = cur.fetchall() if cur.description else []
            return rows, cur.rowcount

    def _write(self, sql: str, args: Sequence[Any]) -> tuple[list[tuple], int]:
        with self._faults("write"):
            return self._statement(sql, args)

    def _read(self, sql: str, args: Sequence[Any] = ()) -> list[tuple]:
        with self._faults("be read"):
            return self._query(sql, args)

    # ------------------------------------------------------------ schema

    @property
    def known_version(self) -> int:
        """The newest schema version this server knows."""
        return len(self.migrations)

    def migrate(self) -> int:
        """Apply the migrations the store lacks; the schema version after. Raises
        :class:`SchemaTooNew` for a store newer than this server."""
        with self._tx() as ex:
            self._lock_schema(ex)
            ex.execute(SCHEMA_TABLE, ())
            (found,) = ex.execute(
                "SELECT COALESCE(MAX(version), 0) FROM tessera_schema", ()
            ).fetchone()
            if found > self.known_version:
                raise SchemaTooNew(
                    f"the job store ({self.where()}) has schema version {found}, newer than "
                    f"this server knows ({self.known_version}, tessera {__version__}): a newer "
                    "tessera migrated it. Run that version (or newer) here, or point "
                    "--database at another store."
                )
            for version in range(found + 1, self.known_version + 1):
                m = self.migrations[version - 1]
                for step in m.steps:
                    if callable(step):
                        step(ex)
                    else:
                        ex.execute(step, ())
                ex.execute(
                    "INSERT INTO tessera_schema (version, name, applied_at) VALUES (?, ?, ?)",
                    (version, m.name, time.time()),
                )
                if found:
                    log.info("job store migrated to schema version %d (%s)", version, m.name)
        return max(found, self.known_version)

    def schema_version(self) -> int:
        """The highest migration applied."""
        return self._read("SELECT COALESCE(MAX(version), 0) FROM tessera_schema")[0][0]

    def health(self) -> dict[str, Any]:
        """What ``/readyz`` says of the store: backend, schema version, this server's id,
        the round trip of one query (raises when the store does not answer)."""
        t0 = time.perf_counter()
        version = self.schema_version()
        return {
            "backend": self.backend,
            "schema_version": version,
            "server_id": self.server_id,
            "lease_s": self.lease_s,
            "latency_ms": round((time.perf_counter() - t0) * 1000, 3),
        }

    # ------------------------------------------------------------------ writes

    def submit(
        self,
        jobs: list[NewJob],
        *,
        max_queued: int,
        owner: str | None = None,
        client_token: str | None = None,
        request_hash: str | None = None,
    ) -> tuple[list[JobRecord], bool]:
        """Insert ``jobs`` (one batch when several) in one transaction.

        A job with ``after`` is ``waiting`` until those jobs are done (see
        :meth:`_settle`); they must be this owner's (or, as an index, another job of the
        batch). Returns ``(records, created)``; ``created`` is False when
        ``client_token`` was already used for the same request (the earlier jobs are
        returned). Raises :class:`QueueFull`, :class:`ClientTokenConflict` or
        :class:`DependencyError` (an unknown job, or another owner's).
        """
        now = time.time()
        batch = new_id("b") if len(jobs) > 1 else None
        ids = [new_id("j") for _ in jobs]
        out: list[JobRecord] = []
        with self._tx() as ex:
            self._lock_submit(ex)
            # one statement: the queue's size, the tenant's queued jobs (when limited)
            # and whether client_token was used already
            tenant = (
                "(SELECT COUNT(*) FROM jobs WHERE COALESCE(owner, '') = ? "
                "AND status IN ('queued', 'waiting'))"
                if self.quotas.max_queued is not None
                else "0"
            )
            args: tuple = (owner_key(owner),) if self.quotas.max_queued is not None else ()
            queued, tenant_queued, replay = ex.execute(
                "SELECT (SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'waiting')), "
                f"{tenant}, EXISTS (SELECT 1 FROM jobs WHERE COALESCE(owner, '') = "
                "COALESCE(?, '') AND client_token = ?)",
                (*args, owner, client_token),
            ).fetchone()
            if replay:
                rows = ex.execute(
                    f"SELECT {COLUMNS}, request_hash FROM jobs WHERE COALESCE(owner, '') = "
                    "COALESCE(?, '') AND client_token = ? ORDER BY idx",
                    (owner, client_token),
                ).fetchall()
                if rows[0][-1] != request_hash:
                    raise ClientTokenConflict(
                        "client_token was already used for a different request"
                    )
                return [record(r[:-1]) for r in rows], False
            deps = [self._resolve_after(ex, j, ids, owner) for j in jobs]
            to_queue = sum(
                1 for j, d in zip(jobs, deps, strict=True) if d or j.cached_result is None
            )
            if to_queue and queued + to_queue > max_queued:
                raise QueueFull(queued, max_queued)
            check_queued(tenant_queued, to_queue, self.quotas.max_queued, self.quota_retry_s)
            charge(
                ex,
                owner,
                sum(job_pixels(j) for j in jobs),
                self.quotas.pixels_per_day,
                now=now,
            )
            for i, (j, after) in enumerate(zip(jobs, deps, strict=True)):
                done = j.cached_result is not None and not after
                status = "waiting" if after else "done" if done else "queued"
                row = ex.execute(
                    "INSERT INTO jobs (id, batch, idx, name, status, priority, format, scene, "
                    "scene_hash, width, height, created_at, started_at, finished_at, stats, "
                    "result_path, cache_hit, owner, client_token, request_hash, result_sha256, "
                    "encoding, after_ids, after_any_outcome, notify, frames, tiles_total) "
                    "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?) "
                    f"RETURNING {COLUMNS}",
                    (
                        ids[i],
                        batch,
                        i,
                        j.name,
                        status,
                        j.priority,
                        j.format,
                        j.scene_json,
                        j.scene_hash,
                        j.width,
                        j.height,
                        now,
                        now if done else None,
                        now if done else None,
                        json.dumps(j.cached_stats) if done and j.cached_stats else None,
                        j.cached_result if done else None,
                        1 if done else 0,
                        owner,
                        client_token,
                        request_hash,
                        j.cached_sha256 if done else None,
                        j.encoding,
                        json.dumps(after) if after else None,
                        1 if j.after_any_outcome else 0,
                        json.dumps(j.notify) if j.notify else None,
                        json.dumps(j.frames) if j.frames else None,
                        len(j.frames["list"]) if j.frames else 0,
                    ),
                ).fetchall()[0]
                out.append(record(row))
                for pos, frame in enumerate(j.frames["list"] if j.frames else ()):
                    ex.execute(
                        "INSERT INTO job_frames (job_id, pos, frame) VALUES (?, ?, ?)",
                        (ids[i], pos, frame),
                    )
                if done:
                    self._enqueue(ex, ids[i], "done")
            for i, after in enumerate(deps):
                for pos, dep in enumerate(after):
                    ex.execute(
                        "INSERT INTO job_deps (job_id, pos, dep_id) VALUES (?, ?, ?)",
                        (ids[i], pos, dep),
                    )
            waiting = [ids[i] for i, d in enumerate(deps) if d]
            released, failed = self._settle(ex, waiting) if waiting else ([], [])
            if to_queue:
                self._notify(ex, "tessera_control", "queued")
        if released or failed:  # a dependency had finished already: read them again
            changed = set(released) | set(failed)
            out = [self.get(r.id) or r if r.id in changed else r for r in out]
        return out, True

    def _resolve_after(
        self, ex: Executor, job: NewJob, ids: list[str], owner: str | None
    ) -> list[str]:
        """The ids ``job`` waits for: batch indexes resolved to the new jobs' ids, the
        others checked to be this owner's jobs (:class:`DependencyError` naming the
        request's field when not)."""
        out: list[str] = []
        for path, ref in job.after:
            if isinstance(ref, int):
                dep = ids[ref]
            else:
                found = ex.execute(
                    "SELECT 1 FROM jobs WHERE id = ? AND COALESCE(owner, '') = COALESCE(?, '')",
                    (ref, owner),
                ).fetchall()
                if not found:
                    raise DependencyError(path, f"no job {ref!r} (of this caller) to wait for")
                dep = ref
            if dep not in out:
                out.append(dep)
        return out

    def _settle(self, ex: Executor, job_ids: Iterable[str]) -> tuple[list[str], list[str]]:
        """Inside a transaction: move the waiting jobs among ``job_ids`` on. One whose
        jobs in ``after`` are all done (or all finished, with ``after_any_outcome``) is
        queued; one with a failed or canceled job in ``after`` (without
        ``after_any_outcome``) fails, its error naming that job, and the jobs waiting for
        it are settled in turn. Returns ``(queued ids, failed ids)``.

        The waiting row is locked first (PostgreSQL: ``FOR UPDATE``), so two of its jobs
        finishing at once on two servers settle it one after the other, and the second
        sees the first's commit."""
        todo = list(job_ids)
        released: list[str] = []
        failed: list[str] = []
        now = time.time()
        while todo:
            jid = todo.pop(0)
            row = ex.execute(
                "SELECT status, after_any_outcome FROM jobs WHERE id = ?" + self.for_update,
                (jid,),
            ).fetchall()
            if not row or row[0][0] != "waiting":
                continue
            any_outcome = bool(row[0][1])
            deps = ex.execute(
                "SELECT d.dep_id, j.status FROM job_deps d LEFT JOIN jobs j ON j.id = d.dep_id "
                "WHERE d.job_id = ? ORDER BY d.pos",
                (jid,),
            ).fetchall()
            bad = [(d, st or "failed") for d, st in deps if st in ("failed", "canceled", None)]
            if bad and not any_outcome:
                dep, st = bad[0]
                ex.execute(
                    "UPDATE jobs SET status = 'failed', finished_at = ?, error = ? "
                    "WHERE id = ? AND status = 'waiting'",
                    (now, f"dependency {dep} {st}: this job waited for it (after)", jid),
                )
                failed.append(jid)
                self._enqueue(ex, jid, "failed")
                todo.extend(
                    r[0]
                    for r in ex.execute(
                        "SELECT job_id FROM job_deps WHERE dep_id = ? ORDER BY job_id", (jid,)
                    ).fetchall()
                )
            elif all(st in FINAL_STATUSES for _, st in deps) and (
                any_outcome or all(st == "done" for _, st in deps)
            ):
                ex.execute(
                    "UPDATE jobs SET status = 'queued' WHERE id = ? AND status = 'waiting'", (jid,)
                )
                released.append(jid)
        if released:
            self._notify(ex, "tessera_control", "queued")
        return released, failed

    def _settle_after(self, ex: Executor, job_id: str) -> tuple[list[str], list[str]]:
        """Inside a transaction: ``job_id`` has just finished; settle the jobs waiting for it."""
        rows = ex.execute(
            "SELECT job_id FROM job_deps WHERE dep_id = ? ORDER BY job_id", (job_id,)
        ).fetchall()
        return self._settle(ex, [r[0] for r in rows]) if rows else ([], [])

    def _settled(self, released: list[str], failed: list[str]) -> None:
        """After the commit: tell ``on_settle``."""
        if (released or failed) and self.on_settle is not None:
            try:
                self.on_settle(released, failed)
            except Exception:  # noqa: BLE001 - an observer must not undo a commit
                log.exception("on_settle failed")

    def waiting_for(self, job_id: str) -> list[str]:
        """The jobs waiting for ``job_id`` (those with it in ``after``)."""
        return [
            r[0]
            for r in self._read(
                "SELECT d.job_id FROM job_deps d JOIN jobs j ON j.id = d.job_id "
                "WHERE d.dep_id = ? AND j.status = 'waiting' ORDER BY d.job_id",
                (job_id,),
            )
        ]

    def claim_next(self, *, allow_suspect: bool = True) -> JobRecord | None:
        """Lease the next queued job to this server (running, attempts + 1) and return
        it: suspects (``crashes`` >= ``suspect_crashes``: running at that many unclean
        stops, perhaps their cause) after every other queued job, then highest priority, then
        oldest. ``allow_suspect`` False skips those (the runner starts one only when
        nothing else runs). Servers claiming at once never take the same job."""
        now, n = time.time(), int(self.suspect_crashes)
        rows, _ = self._write(
            "UPDATE jobs SET status = 'running', started_at = ?, attempts = attempts + 1, "
            f"{_KEEP_FRAMES}, error = NULL, lease_owner = ?, lease_expires = ? "
            "WHERE status = 'queued' AND seq = (SELECT q.seq FROM jobs q WHERE q.status = "
            f"'queued' AND (? OR q.crashes < {n}){running_clause(self.quotas.max_running, 'q')} "
            f"ORDER BY q.crashes >= {n}, q.priority DESC, q.seq LIMIT 1"
            f"{self.skip_locked}) RETURNING {COLUMNS}",
            (now, self.server_id, now + self.lease_s, bool(allow_suspect)),
        )
        return record(rows[0]) if rows else None

    # ------------------------------------------------------------------ quotas

    def charge_pixels(self, owner: str | None, pixels: int) -> int:
        """Count a synchronous render's pixels against its tenant's day (raises
        :class:`QuotaExceeded` past ``quotas.pixels_per_day``); the day's count after."""
        with self._tx() as ex:
            return charge(ex, owner, int(pixels), self.quotas.pixels_per_day)

    def usage(self, owner: str | None) -> dict[str, Any]:
        """The tenant's use of every quota now, counted in the store (so every server
        sharing it answers the same): running and queued (or waiting) jobs, and the
        pixels accepted this UTC day."""
        now = time.time()
        day = utc_day(now)
        rows = self._read(
            "SELECT status, COUNT(*) FROM jobs WHERE COALESCE(owner, '') = ? "
            "AND status IN ('queued', 'waiting', 'running') GROUP BY status",
            (owner_key(owner),),
        )
        n = {s: int(c) for s, c in rows}
        px = self._read(
            "SELECT pixels FROM tenant_usage WHERE owner = ? AND day = ?", (owner_key(owner), day)
        )
        return {
            "running": n.get("running", 0),
            "queued": n.get("queued", 0) + n.get("waiting", 0),
            "pixels_today": int(px[0][0]) if px else 0,
            "day": day,
            "day_ends_at": day_end(now),
        }

    def suspect(self, job: JobRecord) -> bool:
        """Whether ``job`` runs alone (see ``suspect_crashes``)."""
        return job.crashes >= self.suspect_crashes

    def renew(self, job_ids: Iterable[str]) -> set[str]:
        """Extend this server's leases of ``job_ids``; the ids whose lease it still
        holds (a job missing was canceled, or its lease ran out and was taken)."""
        ids = list(job_ids)
        if not ids:
            return set()
        rows, _ = self._write(
            "UPDATE jobs SET lease_expires = ? WHERE status = 'running' AND lease_owner = ? "
            f"AND id IN ({','.join('?' * len(ids))}) RETURNING id",
            (time.time() + self.lease_s, self.server_id, *ids),
        )
        return {r[0] for r in rows}

    def update_progress(self, job_id: str, tiles_done: int, tiles_total: int) -> None:
        """Record progress of a job this server runs. A lossy write (see
        :meth:`_transaction`): the next progress write, the finish or a re-queue
        replaces it, and a job's progress is not something a client was promised."""
        with self._tx(lossy=True) as ex:
            ex.execute(
                "UPDATE jobs SET tiles_done = ?, tiles_total = ? "
                "WHERE id = ? AND status = 'running' AND lease_owner = ?",
                (tiles_done, tiles_total, job_id, self.server_id),
            )

    def finish(
        self,
        job_id: str,
        status: str,
        *,
        error: str | None = None,
        stats: dict | None = None,
        result_path: str | None = None,
        tiles_done: int | None = None,
        tiles_total: int | None = None,
        result_sha256: str | None = None,
    ) -> bool:
        """Move a job this server runs to a final state; False when it was not running
        here any more (canceled, or its lease taken over)."""
        assert status in ("done", "failed", "canceled")
        with self._tx() as ex:
            # the row as it is now (its webhook event's body) and whether jobs wait for it
            rows = ex.execute(
                "UPDATE jobs SET status = ?, finished_at = ?, error = ?, stats = ?, "
                "result_path = ?, tiles_done = COALESCE(?, tiles_done), "
                "tiles_total = COALESCE(?, tiles_total), result_sha256 = ?, lease_expires = NULL "
                "WHERE id = ? AND status = 'running' AND lease_owner = ? "
                f"RETURNING {COLUMNS}, EXISTS (SELECT 1 FROM job_deps WHERE dep_id = jobs.id)",
                (
                    status,
                    time.time(),
                    error,
                    json.dumps(stats) if stats is not None else None,
                    result_path,
                    tiles_done,
                    tiles_total,
                    result_sha256,
                    job_id,
                    self.server_id,
                ),
            ).fetchall()
            settled: tuple[list[str], list[str]] = ([], [])
            if rows:
                self._enqueue(ex, job_id, status, rec=record(rows[0][:-1]))
                if rows[0][-1]:
                    settled = self._settle_after(ex, job_id)
        self._settled(*settled)
        return bool(rows)

    def requeue(self, job_id: str, *, error: str | None = None) -> bool:
        """Put a job this server runs back in the queue (shutdown, transient device error)."""
        with self._tx() as ex:
            cur = ex.execute(
                f"UPDATE jobs SET status = 'queued', started_at = NULL, {_KEEP_FRAMES}, "
                "error = ?, lease_owner = NULL, lease_expires = NULL "
                "WHERE id = ? AND status = 'running' AND lease_owner = ?",
                (error, job_id, self.server_id),
            )
            if cur.rowcount == 1:
                self._notify(ex, "tessera_control", "queued")
            return cur.rowcount == 1

    def rerun(self, job_id: str) -> bool:
        """Put a done job back in the queue (its stored result failed its checksum)."""
        with self._tx() as ex:
            cur = ex.execute(
                "UPDATE jobs SET status = 'queued', started_at = NULL, finished_at = NULL, "
                "tiles_done = 0, result_path = NULL, result_sha256 = NULL, cache_hit = 0, "
                "error = 'the stored result failed its checksum; rendering again' "
                "WHERE id = ? AND status = 'done'",
                (job_id,),
            )
            if cur.rowcount == 1:
                self._notify(ex, "tessera_control", "queued")
            return cur.rowcount == 1

    def cancel(self, job_id: str, owner: str | None = None) -> tuple[JobRecord | None, str | None]:
        """Cancel a queued or running job (on whichever server runs it): ``(record
        after, status before)``. Returns ``(None, None)`` for an unknown (or someone
        else's) job; a finished job comes back unchanged with its status."""
        sql = f"SELECT {COLUMNS} FROM jobs WHERE id = ?"
        args: list[Any] = [job_id]
        if owner is not None:
            sql += " AND owner = ?"
            args.append(owner)
        with self._tx() as ex:
            found = ex.execute(sql + self.for_update, args).fetchall()
            if not found:
                return None, None
            rec = record(found[0])
            before = rec.status
            if not rec.final:
                row = ex.execute(
                    "UPDATE jobs SET status = 'canceled', finished_at = ?, error = ?, "
                    f"lease_expires = NULL WHERE id = ? RETURNING {COLUMNS}",
                    (time.time(), "canceled by request", job_id),
                ).fetchall()[0]
                rec = record(row)
                if before == "running":
                    self._notify(ex, "tessera_control", f"cancel:{job_id}")
                self._enqueue(ex, job_id, "canceled")
                settled = self._settle_after(ex, job_id)
            else:
                settled = ([], [])
        self._settled(*settled)
        return rec, before

    def reap(self, max_attempts: int) -> tuple[list[str], list[str]]:
        """Jobs whose lease ran out (their server stopped renewing): re-queued, or
        failed when started ``max_attempts`` times. Returns ``(requeued, failed)``."""
        return self._interrupted(max_attempts, expired_only=True)

    def recover(self, max_attempts: int) -> tuple[list[str], list[str]]:
        """At start-up: re-queue the jobs a crash left running (failing those started
        too often). Returns ``(requeued ids, failed ids)``. A store only one server
        uses (SQLite) takes every running job back; a shared one only those whose
        lease ran out (the others' servers are alive)."""
        return self._interrupted(max_attempts, expired_only=not self.single_server, settle_all=True)

    def _interrupted(
        self, max_attempts: int, *, expired_only: bool, settle_all: bool = False
    ) -> tuple[list[str], list[str]]:
        now = time.time()
        sql = "SELECT id, attempts FROM jobs WHERE status = 'running'"
        args: tuple = ()
        if expired_only:
            sql += " AND (lease_expires IS NULL OR lease_expires < ?)"
            args = (now,)
        requeued: list[str] = []
        failed: list[str] = []
        released: list[str] = []
        with self._tx() as ex:
            rows = ex.execute(sql + self.skip_locked, args).fetchall()
            for jid, attempts in rows:
                if attempts >= max_attempts:
                    ex.execute(
                        "UPDATE jobs SET status = 'failed', finished_at = ?, error = ?, "
                        "lease_expires = NULL WHERE id = ?",
                        (
                            now,
                            f"interrupted {attempts} times (the server stopped while it ran)",
                            jid,
                        ),
                    )
                    failed.append(jid)
                    self._enqueue(ex, jid, "failed")
                else:
                    # it may have caused the crash: it runs again alone, after the others
                    ex.execute(
                        f"UPDATE jobs SET status = 'queued', started_at = NULL, {_KEEP_FRAMES}, "
                        "crashes = crashes + 1, lease_owner = NULL, lease_expires = NULL "
                        "WHERE id = ?",
                        (jid,),
                    )
                    requeued.append(jid)
            cascade: list[str] = []
            for jid in failed:
                up, down = self._settle_after(ex, jid)
                released += up
                cascade += down
            if settle_all and self.single_server:  # deliveries a crash left leased
                ex.execute(
                    "UPDATE webhook_events SET lease_owner = NULL, lease_expires = NULL "
                    "WHERE status = 'pending' AND lease_owner IS NOT NULL",
                    (),
                )
            if settle_all:  # start-up: any job left waiting for jobs that have finished
                waiting = ex.execute("SELECT id FROM jobs WHERE status = 'waiting'", ()).fetchall()
                up, down = self._settle(ex, [r[0] for r in waiting])
                released += up
                cascade += down
            if requeued:
                self._notify(ex, "tessera_control", "queued")
        self._settled(released, cascade)
        return requeued, failed

    # ------------------------------------------------------------------ frames

    def frames(self, job_id: str) -> list[FrameRecord]:
        """A sequence job's frames in the order of its frame list (none for other jobs)."""
        return [
            frame_record(r)
            for r in self._read(
                f"SELECT {FRAME_COLUMNS} FROM job_frames WHERE job_id = ? ORDER BY pos", (job_id,)
            )
        ]

    def frame(self, job_id: str, frame: int) -> FrameRecord | None:
        """One frame of a sequence job (by its number), None when not one of its frames."""
        rows = self._read(
            f"SELECT {FRAME_COLUMNS} FROM job_frames WHERE job_id = ? AND frame = ?",
            (job_id, int(frame)),
        )
        return frame_record(rows[0]) if rows else None

    _HELD = "EXISTS (SELECT 1 FROM jobs WHERE id = ? AND status = 'running' AND lease_owner = ?)"

    def start_frames(self, job_id: str, frames: Sequence[int]) -> int | None:
        """A chunk of a job this server runs starts: its frames that are not done are
        running, their attempts + 1. The chunk's attempts (the most of its frames), or
        None when the job is not running here any more."""
        if not frames:
            return 0
        marks = ",".join("?" * len(frames))
        with self._tx() as ex:
            cur = ex.execute(
                "UPDATE job_frames SET status = 'running', attempts = attempts + 1, error = NULL "
                f"WHERE job_id = ? AND frame IN ({marks}) AND status <> 'done' AND {self._HELD}",
                (job_id, *frames, job_id, self.server_id),
            )
            if cur.rowcount == 0:
                return None
            (most,) = ex.execute(
                f"SELECT MAX(attempts) FROM job_frames WHERE job_id = ? AND frame IN ({marks})",
                (job_id, *frames),
            ).fetchone()
        return int(most)

    def finish_frame(
        self,
        job_id: str,
        frame: int,
        status: str,
        *,
        error: str | None = None,
        stats: dict | None = None,
        result_path: str | None = None,
        result_sha256: str | None = None,
    ) -> bool:
        """A frame of a job this server runs is done (its result stored) or failed; the
        job's progress (tiles_done) becomes its frames done. False when the job is not
        running here any more (canceled, or its lease taken over): nothing recorded."""
        assert status in ("done", "failed")
        with self._tx() as ex:
            cur = ex.execute(
                "UPDATE job_frames SET status = ?, error = ?, stats = ?, result_path = ?, "
                f"result_sha256 = ?, finished_at = ? WHERE job_id = ? AND frame = ? AND {self._HELD}",
                (
                    status,
                    error,
                    json.dumps(stats) if stats is not None else None,
                    result_path,
                    result_sha256,
                    time.time(),
                    job_id,
                    int(frame),
                    job_id,
                    self.server_id,
                ),
            )
            if cur.rowcount != 1:
                return False
            ex.execute(
                "UPDATE jobs SET tiles_done = (SELECT COUNT(*) FROM job_frames "
                "WHERE job_id = ? AND status = 'done') WHERE id = ?",
                (job_id, job_id),
            )
        return True

    def rerun_frame(self, job_id: str, frame: int) -> bool:
        """A done frame whose stored result failed its checksum renders again: the frame
        is queued, and its job (done or not) goes back to the queue if it had finished."""
        with self._tx() as ex:
            cur = ex.execute(
                "UPDATE job_frames SET status = 'queued', result_path = NULL, "
                "result_sha256 = NULL, finished_at = NULL, "
                "error = 'the stored result failed its checksum; rendering again' "
                "WHERE job_id = ? AND frame = ? AND status = 'done'",
                (job_id, int(frame)),
            )
            if cur.rowcount != 1:
                return False
            ex.execute(
                "UPDATE jobs SET tiles_done = (SELECT COUNT(*) FROM job_frames "
                "WHERE job_id = ? AND status = 'done') WHERE id = ?",
                (job_id, job_id),
            )
            requeued = ex.execute(
                "UPDATE jobs SET status = 'queued', started_at = NULL, finished_at = NULL "
                "WHERE id = ? AND status = 'done'",
                (job_id,),
            ).rowcount
            if requeued:
                self._notify(ex, "tessera_control", "queued")
        return True

    # ------------------------------------------------------------------ webhooks

    def _enqueue(
        self,
        ex: Executor,
        job_id: str,
        kind: str,
        progress: dict | None = None,
        *,
        rec: JobRecord | None = None,
    ) -> str | None:
        """Inside the transaction that made it: the webhook event ``kind`` of ``job_id``
        into the outbox, when the job's ``notify`` asks for it (its id, else None). The
        body is fixed here (the job as it is now: ``rec`` when the caller has just read
        it back), so every attempt sends the same bytes."""
        if rec is None:
            rows = ex.execute(f"SELECT {COLUMNS} FROM jobs WHERE id = ?", (job_id,)).fetchall()
            if not rows:
                return None
            rec = record(rows[0])
        if not rec.notify or kind not in rec.notify.get("events", ()):
            return None
        if kind == "progress" and rec.status != "running":
            return None  # a tile that landed after the job stopped
        evt, now = new_id("evt"), time.time()
        job = rec.as_api()
        if progress is not None:
            job["progress"] = progress
        body = {"id": evt, "type": f"job.{kind}", "created_at": iso(now), "job": job}
        ex.execute(
            "INSERT INTO webhook_events (id, job_id, owner, kind, url, payload, created_at, "
            "next_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (evt, job_id, rec.owner, kind, rec.notify["url"], json.dumps(body), now, now),
        )
        if self.on_event is not None:
            try:
                self.on_event()
            except Exception:  # noqa: BLE001 - only a wake-up
                log.exception("on_event failed")
        return evt

    def add_progress_event(self, job_id: str, tiles_done: int, tiles_total: int) -> str | None:
        """A ``progress`` webhook event of a running job (when its notify asks for one)."""
        with self._tx() as ex:
            return self._enqueue(
                ex, job_id, "progress", {"tiles_done": tiles_done, "tiles_total": tiles_total}
            )

    def claim_events(self, limit: int, lease_s: float) -> list[WebhookEvent]:
        """Lease up to ``limit`` due events to this server for ``lease_s`` (an event whose
        server died mid-delivery is due again when the lease runs out: at least once)."""
        now = time.time()
        rows, _ = self._write(
            "UPDATE webhook_events SET lease_owner = ?, lease_expires = ? WHERE id IN ("
            "SELECT id FROM webhook_events WHERE status = 'pending' AND next_at <= ? AND "
            "(lease_expires IS NULL OR lease_expires < ?) ORDER BY next_at LIMIT ?"
            f"{self.skip_locked}) RETURNING {EVENT_COLUMNS}",
            (self.server_id, now + lease_s, now, now, int(limit)),
        )
        return sorted((event(r) for r in rows), key=lambda e: (e.created_at, e.id))

    def record_attempt(
        self,
        event_id: str,
        *,
        status_code: int | None,
        error: str | None,
        duration_ms: float,
        delivered: bool,
        next_at: float | None,
    ) -> None:
        """One delivery attempt: delivered (a 2xx), due again at ``next_at``, or given up
        (``next_at`` None)."""
        now = time.time()
        with self._tx() as ex:
            rows = ex.execute(
                "SELECT attempts FROM webhook_events WHERE id = ?" + self.for_update, (event_id,)
            ).fetchall()
            if not rows:
                return
            n = rows[0][0] + 1
            ex.execute(
                "INSERT INTO webhook_attempts (event_id, attempt, at, status_code, error, "
                "duration_ms) VALUES (?, ?, ?, ?, ?, ?)",
                (event_id, n, now, status_code, error, duration_ms),
            )
            status = "delivered" if delivered else "pending" if next_at is not None else "gave_up"
            ex.execute(
                "UPDATE webhook_events SET attempts = ?, status = ?, next_at = ?, "
                "delivered_at = ?, last_error = ?, lease_owner = NULL, lease_expires = NULL "
                "WHERE id = ?",
                (
                    n,
                    status,
                    next_at if next_at is not None else now,
                    now if delivered else None,
                    None if delivered else error,
                    event_id,
                ),
            )

    def prune_events(self, before: float, *, batch: int = 1000) -> int:
        """Delete the outbox's finished events (``delivered`` or ``gave_up``) whose last
        attempt (``next_at``, set to its time when they finished) is older than
        ``before``, with their attempts, ``batch`` events per transaction (a long prune
        never holds the store for long); how many events went. Pending events stay."""
        gone = 0
        while True:
            with self._tx() as ex:
                ids = [
                    r[0]
                    for r in ex.execute(
                        "SELECT id FROM webhook_events WHERE status IN ('delivered', 'gave_up') "
                        f"AND next_at < ? ORDER BY next_at LIMIT ?{self.skip_locked}",
                        (before, int(batch)),
                    ).fetchall()
                ]
                if ids:
                    marks = ",".join("?" * len(ids))
                    ex.execute(f"DELETE FROM webhook_attempts WHERE event_id IN ({marks})", ids)
                    ex.execute(f"DELETE FROM webhook_events WHERE id IN ({marks})", ids)
            gone += len(ids)
            if len(ids) < batch:
                return gone

    def deliveries(self, job_id: str) -> list[tuple[WebhookEvent, list[dict[str, Any]]]]:
        """The job's webhook events, oldest first, each with its attempts."""
        events = [
            event(r)
            for r in self._read(
                f"SELECT {EVENT_COLUMNS} FROM webhook_events WHERE job_id = ? "
                "ORDER BY created_at, id",
                (job_id,),
            )
        ]
        out = []
        for ev in events:
            attempts = [
                {
                    "attempt": a,
                    "at": iso(at),
                    "status_code": code,
                    "error": err,
                    "duration_ms": ms,
                }
                for a, at, code, err, ms in self._read(
                    "SELECT attempt, at, status_code, error, duration_ms FROM webhook_attempts "
                    "WHERE event_id = ? ORDER BY attempt",
                    (ev.id,),
                )
            ]
            out.append((ev, attempts))
        return out

    # ------------------------------------------------------------------ reads

    def get(self, job_id: str, owner: str | None = None) -> JobRecord | None:
        """One job; ``owner`` (a token hash) restricts to that owner's jobs."""
        sql = f"SELECT {COLUMNS} FROM jobs WHERE id = ?"
        args: list[Any] = [job_id]
        if owner is not None:
            sql += " AND owner = ?"
            args.append(owner)
        rows = self._read(sql, args)
        return record(rows[0]) if rows else None

    def page(
        self,
        *,
        owner: str | None = None,
        statuses: Iterable[str] | None = None,
        limit: int = 50,
        offset: int = 0,
    ) -> tuple[list[JobRecord], int]:
        """A page of jobs, newest first, and the total matching."""
        where, args = [], []
        if owner is not None:
            where.append("owner = ?")
            args.append(owner)
        wanted = list(statuses or [])
        if wanted:
            where.append(f"status IN ({','.join('?' * len(wanted))})")
            args.extend(wanted)
        clause = (" WHERE " + " AND ".join(where)) if where else ""
        (total,) = self._read(f"SELECT COUNT(*) FROM jobs{clause}", args)[0]
        rows = self._read(
            f"SELECT {COLUMNS} FROM jobs{clause} ORDER BY seq DESC LIMIT ? OFFSET ?",
            [*args, limit, offset],
        )
        return [record(r) for r in rows], total

    def counts(self) -> dict[str, int]:
        """Jobs per status (every status present, zero when none)."""
        rows = self._read("SELECT status, COUNT(*) FROM jobs GROUP BY status")
        out = dict.fromkeys(STATUSES, 0)
        out.update({s: int(n) for s, n in rows})
        return out

    def has_queued(self) -> bool:
        """Whether any job waits."""
        return bool(self._read("SELECT 1 FROM jobs WHERE status = 'queued' LIMIT 1"))
