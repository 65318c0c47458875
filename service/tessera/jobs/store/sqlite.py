"""The embedded job store: one SQLite file (stdlib ``sqlite3``, WAL mode), the default.

A job is committed with ``synchronous=FULL`` before ``POST /v1/jobs`` answers 202, so a
SIGKILL (or a power loss) right after the answer loses nothing. One server uses a file:
at start-up it takes back every job a crash left running.

Thread-safe: one connection, guarded by one lock (every statement is short; the render
itself never holds it).
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .base import DEFAULT_LEASE_S, FRAME_STEPS, WEBHOOK_STEPS, Executor, JobStore, Migration
from .quotas import USAGE_STEPS
from .records import StoreUnavailable

_JOBS = """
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
    request_hash TEXT,                                -- what the client token was used for
    result_sha256 TEXT,
    crashes      INTEGER NOT NULL DEFAULT 0,          -- unclean stops while the job ran
    encoding     TEXT                                 -- image.encoding
)
"""

# Files from before schema versions have the jobs table, perhaps without these columns.
_LATER_COLUMNS = {
    "result_sha256": "TEXT",
    "crashes": "INTEGER NOT NULL DEFAULT 0",
    "encoding": "TEXT",
}


def _jobs_table(ex: Executor) -> None:
    ex.execute(_JOBS, ())
    cols = {row[1] for row in ex.execute("PRAGMA table_info(jobs)", ()).fetchall()}
    for name, decl in _LATER_COLUMNS.items():
        if name not in cols:
            ex.execute(f"ALTER TABLE jobs ADD COLUMN {name} {decl}", ())


MIGRATIONS = (
    Migration(
        "jobs table",
        (
            _jobs_table,
            "CREATE INDEX IF NOT EXISTS jobs_queue ON jobs (status, priority DESC, seq)",
            "CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq)",
            "CREATE UNIQUE INDEX IF NOT EXISTS jobs_client_token "
            "ON jobs (COALESCE(owner, ''), client_token, idx) WHERE client_token IS NOT NULL",
        ),
    ),
    Migration(
        "leases",
        (
            "ALTER TABLE jobs ADD COLUMN lease_owner TEXT",
            "ALTER TABLE jobs ADD COLUMN lease_expires REAL",
        ),
    ),
)


_STATUS_CHECK = "CHECK (status IN ('queued','running','done','failed','canceled'))"
_COPIED = (
    "seq, id, batch, idx, name, status, priority, format, scene, scene_hash, width, height, "
    "created_at, started_at, finished_at, tiles_done, tiles_total, attempts, error, stats, "
    "result_path, cache_hit, owner, client_token, request_hash, result_sha256, crashes, "
    "encoding, lease_owner, lease_expires"
)


def _waiting_status(ex: Executor) -> None:
    """SQLite cannot alter a CHECK constraint: the jobs table is rebuilt with 'waiting'
    among its statuses and the dependency columns (rows, seq and indexes kept)."""
    seq = ex.execute("SELECT seq FROM sqlite_sequence WHERE name = 'jobs'", ()).fetchall()
    new = _JOBS.replace("CREATE TABLE IF NOT EXISTS jobs", "CREATE TABLE jobs_v3").replace(
        _STATUS_CHECK, "CHECK (status IN ('waiting','queued','running','done','failed','canceled'))"
    )
    new = new.rstrip().rstrip(")") + (
        ",\n    lease_owner TEXT,\n    lease_expires REAL,\n"
        "    after_ids TEXT,                              -- JSON list of the jobs it waits for\n"
        "    after_any_outcome INTEGER NOT NULL DEFAULT 0\n)"
    )
    ex.execute(new, ())
    ex.execute(f"INSERT INTO jobs_v3 ({_COPIED}) SELECT {_COPIED} FROM jobs", ())
    ex.execute("DROP TABLE jobs", ())
    ex.execute("ALTER TABLE jobs_v3 RENAME TO jobs", ())
    if seq:
        ex.execute("UPDATE sqlite_sequence SET seq = ? WHERE name = 'jobs'", (seq[0][0],))
    for stmt in _INDEXES:
        ex.execute(stmt, ())


_INDEXES = (
    "CREATE INDEX IF NOT EXISTS jobs_queue ON jobs (status, priority DESC, seq)",
    "CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq)",
    "CREATE UNIQUE INDEX IF NOT EXISTS jobs_client_token "
    "ON jobs (COALESCE(owner, ''), client_token, idx) WHERE client_token IS NOT NULL",
)

MIGRATIONS = (
    *MIGRATIONS,
    Migration(
        "dependencies",
        (
            _waiting_status,
            "CREATE TABLE IF NOT EXISTS job_deps (job_id TEXT NOT NULL, pos INTEGER NOT NULL, "
            "dep_id TEXT NOT NULL, PRIMARY KEY (job_id, pos))",
            "CREATE INDEX IF NOT EXISTS job_deps_dep ON job_deps (dep_id)",
        ),
    ),
    Migration("webhooks", WEBHOOK_STEPS),
    Migration("frames", FRAME_STEPS),
    Migration("tenant usage", USAGE_STEPS),
)


class SQLiteJobStore(JobStore):
    """The job store in one SQLite file."""

    backend = "sqlite"
    migrations = MIGRATIONS
    single_server = True

    def __init__(
        self,
        path: str | Path,
        *,
        lease_s: float = DEFAULT_LEASE_S,
        server_id: str | None = None,
    ):
        super().__init__(lease_s=lease_s, server_id=server_id)
        self.path = Path(path)
        self._lock = threading.RLock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # Autocommit mode: every write is an explicit BEGIN IMMEDIATE ... COMMIT.
            self._db = sqlite3.connect(
                str(self.path), check_same_thread=False, isolation_level=None, timeout=30.0
            )
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")  # a 202'd job survives power loss too
            self._db.execute("PRAGMA busy_timeout=30000")
        except (OSError, sqlite3.Error) as e:
            raise StoreUnavailable(f"cannot open the job store {self.path}: {e}") from None
        try:
            self.migrate()
        except BaseException:
            self._db.close()
            raise

    def where(self) -> str:
        return str(self.path)

    @contextmanager
    def _transaction(self, *, lossy: bool = False) -> Iterator[Executor]:
        # lossy or not, every commit syncs the file (synchronous=FULL)
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                try:
                    self._db.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                raise
            self._db.execute("COMMIT")

    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[tuple]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    def _lock_schema(self, ex: Executor) -> None:
        pass  # BEGIN IMMEDIATE holds the file's write lock

    def close(self) -> None:
        """Close the connection (checkpointing the WAL)."""
        with self._lock:
            self._db.close()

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
