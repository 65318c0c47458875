"""The durable job store: one SQLite file (stdlib ``sqlite3``, WAL mode).

One row per job (a batch is several rows sharing ``batch``). A job is
committed (``synchronous=FULL``) before ``POST /v1/jobs`` answers 202, so a
SIGKILL right after the answer loses nothing. The runner claims queued jobs in
priority then submission order (``seq``, the rowid); ``recover()`` at start-up
puts the jobs a crash interrupted back in the queue.

All methods are thread-safe: one connection, guarded by one lock (every
statement here is short; the render itself never holds it).
"""

from __future__ import annotations

import json
import secrets
import sqlite3
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..errors import TesseraError

STATUSES = ("queued", "running", "done", "failed", "canceled")
FINAL_STATUSES = frozenset({"done", "failed", "canceled"})

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq          INTEGER PRIMARY KEY AUTOINCREMENT,  -- submission order
    id           TEXT NOT NULL UNIQUE,
    batch        TEXT,
    idx          INTEGER NOT NULL DEFAULT 0,          -- position in the batch
    name         TEXT,
    status       TEXT NOT NULL CHECK (status IN ('queued','running','done','failed','canceled')),
    priority     INTEGER NOT NULL DEFAULT 0,          -- higher runs first
    format       TEXT NOT NULL,
    scene        TEXT NOT NULL,                       -- canonical scene JSON
    scene_hash   TEXT NOT NULL,
    width        INTEGER NOT NULL,
    height       INTEGER NOT NULL,
    created_at   REAL NOT NULL,
    started_at   REAL,
    finished_at  REAL,
    tiles_done   INTEGER NOT NULL DEFAULT 0,
    tiles_total  INTEGER NOT NULL DEFAULT 0,
    attempts     INTEGER NOT NULL DEFAULT 0,          -- times started
    error        TEXT,
    stats        TEXT,                                -- RenderStats.as_dict() as JSON
    result_path  TEXT,                                -- relative to the results folder
    cache_hit    INTEGER NOT NULL DEFAULT 0,
    owner        TEXT,                                -- sha256 of the bearer token, NULL without auth
    client_token TEXT,                                -- idempotent submit
    request_hash TEXT                                 -- what the client token was used for
);
CREATE INDEX IF NOT EXISTS jobs_queue ON jobs (status, priority DESC, seq);
CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq);
CREATE UNIQUE INDEX IF NOT EXISTS jobs_client_token
    ON jobs (COALESCE(owner, ''), client_token, idx) WHERE client_token IS NOT NULL;
"""


class QueueFull(TesseraError):
    """The queue holds ``max_queued`` jobs already."""

    def __init__(self, queued: int, max_queued: int):
        self.queued = queued
        self.max_queued = max_queued
        super().__init__(f"the job queue is full ({queued} of {max_queued} queued)")


class ClientTokenConflict(TesseraError):
    """A client token was reused for a different request."""


class StorageError(TesseraError):
    """The store cannot write now (disk full, read-only, I/O error): 507 over HTTP."""


_STORAGE_WORDS = ("full", "readonly", "read-only", "disk i/o", "unable to open", "no space")


def is_storage_fault(e: BaseException) -> bool:
    """Whether an error says the disk refused a write (rather than a bug)."""
    if isinstance(e, StorageError):
        return True
    if isinstance(e, OSError):
        return True
    if isinstance(e, sqlite3.OperationalError | sqlite3.DatabaseError):
        text = str(e).lower()
        return any(w in text for w in _STORAGE_WORDS)
    return False


def _iso(t: float | None) -> str | None:
    if t is None:
        return None
    return datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="milliseconds")


def new_id(prefix: str) -> str:
    """``j_`` / ``b_`` followed by 16 random hex digits."""
    return f"{prefix}_{secrets.token_hex(8)}"


@dataclass
class NewJob:
    """A job to insert: a validated scene already in canonical JSON."""

    scene_json: str
    scene_hash: str
    width: int
    height: int
    format: str
    priority: int = 0
    name: str | None = None
    # set when the result cache already holds the image: the job is inserted as done
    cached_result: str | None = None
    cached_stats: dict | None = None
    cached_sha256: str | None = None
    encoding: str | None = None  # the scene's image.encoding (its 8-bit results' curve)


@dataclass
class JobRecord:
    """One row of the jobs table."""

    seq: int
    id: str
    batch: str | None
    index: int
    name: str | None
    status: str
    priority: int
    format: str
    scene_json: str
    scene_hash: str
    width: int
    height: int
    created_at: float
    started_at: float | None
    finished_at: float | None
    tiles_done: int
    tiles_total: int
    attempts: int
    error: str | None
    stats: dict | None
    result_path: str | None
    cache_hit: bool
    owner: str | None
    client_token: str | None
    result_sha256: str | None = None
    crashes: int = 0  # unclean stops of the server while this job ran
    encoding: str | None = None  # image.encoding; None in stores from before the column

    def image_encoding(self) -> str:
        """The scene's ``image.encoding`` (read from its JSON for jobs stored before the
        column existed)."""
        if self.encoding is not None:
            return self.encoding
        try:
            return json.loads(self.scene_json)["image"]["encoding"]
        except (ValueError, KeyError, TypeError):
            return "srgb"

    @property
    def final(self) -> bool:
        """Done, failed or canceled: nothing will change any more."""
        return self.status in FINAL_STATUSES

    def as_api(self) -> dict[str, Any]:
        """The Job object of docs/api-contract.md."""
        base = f"/v1/jobs/{self.id}"
        return {
            "id": self.id,
            "name": self.name,
            "batch": self.batch,
            "index": self.index,
            "status": self.status,
            "priority": self.priority,
            "format": self.format,
            "created_at": _iso(self.created_at),
            "started_at": _iso(self.started_at),
            "finished_at": _iso(self.finished_at),
            "progress": {"tiles_done": self.tiles_done, "tiles_total": self.tiles_total},
            "error": self.error,
            "stats": self.stats,
            "width": self.width,
            "height": self.height,
            "attempts": self.attempts,
            "cache_hit": self.cache_hit,
            "scene_hash": self.scene_hash,
            "links": {"self": base, "image": f"{base}/image", "events": f"{base}/events"},
        }


_COLUMNS = (
    "seq, id, batch, idx, name, status, priority, format, scene, scene_hash, width, height, "
    "created_at, started_at, finished_at, tiles_done, tiles_total, attempts, error, stats, "
    "result_path, cache_hit, owner, client_token, result_sha256, crashes, encoding"
)


def _record(row: tuple) -> JobRecord:
    (
        seq,
        id_,
        batch,
        idx,
        name,
        status,
        priority,
        fmt,
        scene,
        scene_hash,
        width,
        height,
        created,
        started,
        finished,
        done,
        total,
        attempts,
        error,
        stats,
        result,
        hit,
        owner,
        token,
        result_sha,
        crashes,
        encoding,
    ) = row
    return JobRecord(
        seq=seq,
        id=id_,
        batch=batch,
        index=idx,
        name=name,
        status=status,
        priority=priority,
        format=fmt,
        scene_json=scene,
        scene_hash=scene_hash,
        width=width,
        height=height,
        created_at=created,
        started_at=started,
        finished_at=finished,
        tiles_done=done,
        tiles_total=total,
        attempts=attempts,
        error=error,
        stats=json.loads(stats) if stats else None,
        result_path=result,
        cache_hit=bool(hit),
        owner=owner,
        client_token=token,
        result_sha256=result_sha,
        crashes=crashes or 0,
        encoding=encoding,
    )


class JobStore:
    """The jobs table and every query the service makes of it."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        # Autocommit mode: every write below is one statement or an explicit
        # BEGIN IMMEDIATE ... COMMIT, so nothing is left half-written.
        self._db = sqlite3.connect(
            str(self.path), check_same_thread=False, isolation_level=None, timeout=30.0
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")  # a 202'd job survives power loss too
        self._db.execute("PRAGMA busy_timeout=30000")
        self._db.executescript(_SCHEMA)
        cols = {row[1] for row in self._db.execute("PRAGMA table_info(jobs)")}
        if "result_sha256" not in cols:  # stores from before result checksums
            self._db.execute("ALTER TABLE jobs ADD COLUMN result_sha256 TEXT")
        if "crashes" not in cols:  # unclean stops while the job ran (see recover)
            self._db.execute("ALTER TABLE jobs ADD COLUMN crashes INTEGER NOT NULL DEFAULT 0")
        if "encoding" not in cols:  # image.encoding, so a result is encoded without the scene
            self._db.execute("ALTER TABLE jobs ADD COLUMN encoding TEXT")

    def close(self) -> None:
        """Close the connection (checkpointing the WAL)."""
        with self._lock:
            self._db.close()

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

        Returns ``(records, created)``; ``created`` is False when ``client_token``
        was already used for the same request (the earlier jobs are returned).
        Raises :class:`QueueFull` or :class:`ClientTokenConflict`.
        """
        now = time.time()
        batch = new_id("b") if len(jobs) > 1 else None
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                if client_token is not None:
                    rows = self._db.execute(
                        f"SELECT {_COLUMNS}, request_hash FROM jobs "
                        "WHERE COALESCE(owner, '') = COALESCE(?, '') AND client_token = ? ORDER BY idx",
                        (owner, client_token),
                    ).fetchall()
                    if rows:
                        self._db.execute("ROLLBACK")
                        if rows[0][-1] != request_hash:
                            raise ClientTokenConflict(
                                "client_token was already used for a different request"
                            )
                        return [_record(r[:-1]) for r in rows], False
                to_queue = sum(1 for j in jobs if j.cached_result is None)
                if to_queue:
                    (queued,) = self._db.execute(
                        "SELECT COUNT(*) FROM jobs WHERE status = 'queued'"
                    ).fetchone()
                    if queued + to_queue > max_queued:
                        self._db.execute("ROLLBACK")
                        raise QueueFull(queued, max_queued)
                ids = []
                for i, j in enumerate(jobs):
                    jid = new_id("j")
                    ids.append(jid)
                    done = j.cached_result is not None
                    self._db.execute(
                        "INSERT INTO jobs (id, batch, idx, name, status, priority, format, scene, "
                        "scene_hash, width, height, created_at, started_at, finished_at, stats, "
                        "result_path, cache_hit, owner, client_token, request_hash, result_sha256, "
                        "encoding) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                        (
                            jid,
                            batch,
                            i,
                            j.name,
                            "done" if done else "queued",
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
                            j.cached_result,
                            1 if done else 0,
                            owner,
                            client_token,
                            request_hash,
                            j.cached_sha256 if done else None,
                            j.encoding,
                        ),
                    )
                self._db.execute("COMMIT")
            except sqlite3.Error as e:
                try:
                    self._db.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                if is_storage_fault(e):
                    raise StorageError(f"the job store cannot write: {e}") from None
                raise
        return [r for r in (self.get(i) for i in ids) if r is not None], True

    def claim_next(self, *, allow_suspect: bool = True) -> JobRecord | None:
        """Mark the next queued job running and return it: jobs that were running when
        the server stopped uncleanly (``crashes`` > 0: perhaps their cause) after every
        other queued job, then highest priority, then oldest. ``allow_suspect`` False
        skips those (the runner starts one only when nothing else runs)."""
        now = time.time()
        with self._lock:
            row = self._db.execute(
                "UPDATE jobs SET status = 'running', started_at = ?, attempts = attempts + 1, "
                "tiles_done = 0, error = NULL "
                "WHERE seq = (SELECT seq FROM jobs WHERE status = 'queued' AND (? OR crashes = 0) "
                "             ORDER BY crashes > 0, priority DESC, seq LIMIT 1) "
                f"RETURNING {_COLUMNS}",
                (now, 1 if allow_suspect else 0),
            ).fetchone()
        return _record(row) if row else None

    def update_progress(self, job_id: str, tiles_done: int, tiles_total: int) -> None:
        """Record progress of a running job."""
        with self._lock:
            self._db.execute(
                "UPDATE jobs SET tiles_done = ?, tiles_total = ? WHERE id = ? AND status = 'running'",
                (tiles_done, tiles_total, job_id),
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
        """Move a running job to a final state; False when it was not running (e.g. canceled)."""
        assert status in FINAL_STATUSES
        with self._lock:
            cur = self._db.execute(
                "UPDATE jobs SET status = ?, finished_at = ?, error = ?, stats = ?, result_path = ?, "
                "tiles_done = COALESCE(?, tiles_done), tiles_total = COALESCE(?, tiles_total), "
                "result_sha256 = ? "
                "WHERE id = ? AND status = 'running'",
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
                ),
            )
            return cur.rowcount == 1

    def requeue(self, job_id: str, *, error: str | None = None) -> bool:
        """Put a running job back in the queue (shutdown, transient device error)."""
        with self._lock:
            cur = self._db.execute(
                "UPDATE jobs SET status = 'queued', started_at = NULL, tiles_done = 0, error = ? "
                "WHERE id = ? AND status = 'running'",
                (error, job_id),
            )
            return cur.rowcount == 1

    def rerun(self, job_id: str) -> bool:
        """Put a done job back in the queue (its stored result failed its checksum)."""
        with self._lock:
            cur = self._db.execute(
                "UPDATE jobs SET status = 'queued', started_at = NULL, finished_at = NULL, "
                "tiles_done = 0, result_path = NULL, result_sha256 = NULL, cache_hit = 0, "
                "error = 'the stored result failed its checksum; rendering again' "
                "WHERE id = ? AND status = 'done'",
                (job_id,),
            )
            return cur.rowcount == 1

    def writable(self) -> str | None:
        """None when the store can write now, else why not (a write in a rolled-back
        transaction: it needs the journal, which a full or read-only disk refuses)."""
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    self._db.execute("CREATE TABLE IF NOT EXISTS _probe (x)")
                    self._db.execute("INSERT INTO _probe VALUES (randomblob(8192))")
                finally:
                    self._db.execute("ROLLBACK")
            except sqlite3.Error as e:
                return f"the job store cannot write: {e}"
        return None

    def cancel(self, job_id: str, owner: str | None = None) -> tuple[JobRecord | None, str | None]:
        """Cancel a queued or running job: ``(record after, status before)``.

        Returns ``(None, None)`` for an unknown (or someone else's) job; a
        finished job comes back unchanged with its status.
        """
        with self._lock:
            rec = self.get(job_id, owner)
            if rec is None:
                return None, None
            before = rec.status
            if not rec.final:
                self._db.execute(
                    "UPDATE jobs SET status = 'canceled', finished_at = ?, error = ? "
                    "WHERE id = ? AND status IN ('queued', 'running')",
                    (time.time(), "canceled by request", job_id),
                )
                rec = self.get(job_id, owner)
            return rec, before

    def recover(self, max_attempts: int) -> tuple[list[str], list[str]]:
        """At start-up: re-queue jobs a crash left 'running' (failing those started too often).

        Returns ``(requeued ids, failed ids)``.
        """
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            rows = self._db.execute(
                "SELECT id, attempts FROM jobs WHERE status = 'running'"
            ).fetchall()
            requeued, failed = [], []
            for jid, attempts in rows:
                if attempts >= max_attempts:
                    self._db.execute(
                        "UPDATE jobs SET status = 'failed', finished_at = ?, error = ? WHERE id = ?",
                        (
                            time.time(),
                            f"interrupted {attempts} times (the server stopped while it ran)",
                            jid,
                        ),
                    )
                    failed.append(jid)
                else:
                    # it may have caused the crash: it runs again alone, after the others
                    self._db.execute(
                        "UPDATE jobs SET status = 'queued', started_at = NULL, tiles_done = 0, "
                        "crashes = crashes + 1 WHERE id = ?",
                        (jid,),
                    )
                    requeued.append(jid)
            self._db.execute("COMMIT")
        return requeued, failed

    # ------------------------------------------------------------------ reads

    def get(self, job_id: str, owner: str | None = None) -> JobRecord | None:
        """One job; ``owner`` (a token hash) restricts to that owner's jobs."""
        sql = f"SELECT {_COLUMNS} FROM jobs WHERE id = ?"
        args: list[Any] = [job_id]
        if owner is not None:
            sql += " AND owner = ?"
            args.append(owner)
        with self._lock:
            row = self._db.execute(sql, args).fetchone()
        return _record(row) if row else None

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
        with self._lock:
            (total,) = self._db.execute(f"SELECT COUNT(*) FROM jobs{clause}", args).fetchone()
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM jobs{clause} ORDER BY seq DESC LIMIT ? OFFSET ?",
                [*args, limit, offset],
            ).fetchall()
        return [_record(r) for r in rows], total

    def counts(self) -> dict[str, int]:
        """Jobs per status (every status present, zero when none)."""
        with self._lock:
            rows = self._db.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall()
        out = dict.fromkeys(STATUSES, 0)
        out.update(dict(rows))
        return out

    def has_queued(self) -> bool:
        """Whether any job waits."""
        with self._lock:
            return (
                self._db.execute("SELECT 1 FROM jobs WHERE status = 'queued' LIMIT 1").fetchone()
                is not None
            )
