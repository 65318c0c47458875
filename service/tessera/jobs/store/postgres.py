"""The shared job store: PostgreSQL (psycopg 3, a psycopg_pool connection pool).

Several API servers use one database. What makes that safe:

* **Claims** take the next queued row with ``SELECT ... FOR UPDATE SKIP LOCKED`` inside
  the claiming ``UPDATE``: servers claiming at once lock different rows and never wait
  for each other; the row gets the claimer's lease (see :mod:`.base`).
* **Submits** take a transaction-scoped advisory lock, so the queue bound and client
  tokens hold across servers.
* **Migrations** run under another advisory lock: servers starting together migrate once.
* **Events** (``status``, ``tile``, ``pass``, ``done``) go out with ``NOTIFY`` on
  ``tessera_events`` (JSON, batched by a sender thread; a payload over PostgreSQL's
  8000-byte limit travels as a reference the receiver reads from the table). ``tile``
  events only for jobs a stream on another server watches: a server that opens a stream
  says ``watch:<job id>`` first. Cancels and new work go on ``tessera_control``
  (``cancel:<job id>``, ``queued``), sent in the transaction that made them, so they
  arrive once it has committed. Every server
  ``LISTEN``s on one dedicated connection (:class:`Follower`); after a lost connection it
  listens again and re-reads the jobs its streams watch, so a ``done`` sent meanwhile is
  not missed.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import psycopg
from psycopg import conninfo
from psycopg_pool import ConnectionPool

from .base import DEFAULT_LEASE_S, FRAME_STEPS, WEBHOOK_STEPS, Executor, JobStore, Migration
from .quotas import USAGE_STEPS
from .records import StoreUnavailable

log = logging.getLogger("tessera.jobs")

EVENTS = "tessera_events"
CONTROL = "tessera_control"
NOTIFY_MAX_BYTES = 7900  # PostgreSQL refuses payloads of 8000 bytes and more
_SCHEMA_LOCK = 0x7E55E4A0  # advisory lock keys (any constants, the same on every server)
_SUBMIT_LOCK = 0x7E55E4A1

MIGRATIONS = (
    Migration(
        "jobs table",
        (
            """CREATE TABLE IF NOT EXISTS jobs (
                seq           BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
                id            TEXT NOT NULL UNIQUE,
                batch         TEXT,
                idx           INTEGER NOT NULL DEFAULT 0,
                name          TEXT,
                status        TEXT NOT NULL
                              CHECK (status IN ('queued','running','done','failed','canceled')),
                priority      INTEGER NOT NULL DEFAULT 0,
                format        TEXT NOT NULL,
                scene         TEXT NOT NULL,
                scene_hash    TEXT NOT NULL,
                width         INTEGER NOT NULL,
                height        INTEGER NOT NULL,
                created_at    DOUBLE PRECISION NOT NULL,
                started_at    DOUBLE PRECISION,
                finished_at   DOUBLE PRECISION,
                tiles_done    INTEGER NOT NULL DEFAULT 0,
                tiles_total   INTEGER NOT NULL DEFAULT 0,
                attempts      INTEGER NOT NULL DEFAULT 0,
                error         TEXT,
                stats         TEXT,
                result_path   TEXT,
                cache_hit     INTEGER NOT NULL DEFAULT 0,
                owner         TEXT,
                client_token  TEXT,
                request_hash  TEXT,
                result_sha256 TEXT,
                crashes       INTEGER NOT NULL DEFAULT 0,
                encoding      TEXT
            )""",
            "CREATE INDEX IF NOT EXISTS jobs_queue ON jobs (priority DESC, seq) "
            "WHERE status = 'queued'",
            "CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status)",
            "CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq)",
            "CREATE UNIQUE INDEX IF NOT EXISTS jobs_client_token "
            "ON jobs (COALESCE(owner, ''), client_token, idx) WHERE client_token IS NOT NULL",
        ),
    ),
    Migration(
        "leases",
        (
            "ALTER TABLE jobs ADD COLUMN lease_owner TEXT, "
            "ADD COLUMN lease_expires DOUBLE PRECISION",
            "CREATE INDEX IF NOT EXISTS jobs_leases ON jobs (lease_expires) "
            "WHERE status = 'running'",
        ),
    ),
    Migration(
        "dependencies",
        (
            "ALTER TABLE jobs DROP CONSTRAINT IF EXISTS jobs_status_check, "
            "ADD CONSTRAINT jobs_status_check CHECK "
            "(status IN ('waiting','queued','running','done','failed','canceled')), "
            "ADD COLUMN after_ids TEXT, "
            "ADD COLUMN after_any_outcome INTEGER NOT NULL DEFAULT 0",
            "CREATE TABLE IF NOT EXISTS job_deps (job_id TEXT NOT NULL, pos INTEGER NOT NULL, "
            "dep_id TEXT NOT NULL, PRIMARY KEY (job_id, pos))",
            "CREATE INDEX IF NOT EXISTS job_deps_dep ON job_deps (dep_id)",
        ),
    ),
    Migration("webhooks", WEBHOOK_STEPS),
    Migration("frames", FRAME_STEPS),
    Migration("tenant usage", USAGE_STEPS),
)


def describe(url: str) -> str:
    """``postgresql://user@host:port/dbname`` without the password."""
    try:
        info = conninfo.conninfo_to_dict(url)
    except psycopg.ProgrammingError:
        return "postgresql://(unparsable URL)"
    user = f"{info['user']}@" if info.get("user") else ""
    port = f":{info['port']}" if info.get("port") else ""
    return f"postgresql://{user}{info.get('host', '')}{port}/{info.get('dbname', '')}"


class _Exec:
    """One transaction on a pooled connection, in pipeline mode: each statement is sent
    at once and the client waits for the server only when it needs a result (a row, a
    row count), so ``BEGIN`` travels with the first statements and ``COMMIT`` with the
    last ones. Statements take ``?`` placeholders (:mod:`.base`).

    Until a result has come back nothing of the transaction has run for sure: when that
    first wait finds the connection dropped (a restart, a failover), the statements sent
    so far go again on another connection, as a failed ``BEGIN`` did."""

    def __init__(self, store: PostgresJobStore, *, lossy: bool = False):
        self.store = store
        self.lossy = lossy
        self.conn: psycopg.Connection | None = None
        self.pipe: psycopg.Pipeline | None = None
        self._mode: Any = None  # conn.pipeline(): entered in _open, left by _leave
        self.answered = False  # a result came back on this connection
        self.sent: list[tuple[str, Sequence[Any], _Result]] = []  # until then
        self._open()

    def _open(self) -> None:
        """A pooled connection in pipeline mode, BEGIN sent (another one when sending
        finds it dropped)."""
        for attempt in range(self.store._pool.max_size + 1):
            try:
                return self._open_one()
            except psycopg.OperationalError:
                if attempt == self.store._pool.max_size:
                    raise
        raise AssertionError("unreachable")

    def _open_one(self) -> None:
        self.conn = self.store._pool.getconn()
        try:
            self._mode = self.conn.pipeline()
            self.pipe = self._mode.__enter__()
            self.conn.execute("BEGIN")
            if self.lossy:  # a write that may be lost in a crash of the database (see docs)
                self.conn.execute("SET LOCAL synchronous_commit = off")
        except BaseException:
            self.close()
            raise

    def execute(self, sql: str, args: Sequence[Any] = ()) -> _Result:
        q = sql.replace("?", "%s")
        assert self.conn is not None
        res = _Result(self, self.conn.execute(q, args))  # type: ignore[arg-type]
        if not self.answered:
            self.sent.append((q, args, res))
        return res

    def wait(self) -> None:
        """Send what is pending and read every result."""
        for attempt in range(self.store._pool.max_size + 1):
            assert self.pipe is not None and self.conn is not None
            try:
                self.pipe.sync()
                break
            except psycopg.OperationalError:
                if self.answered or not self.conn.broken or attempt == self.store._pool.max_size:
                    raise
                self._again()
        self.answered = True
        self.sent = []

    def _again(self) -> None:
        """The connection was found dropped before anything ran: all of it on another."""
        self.close()
        self._open()
        assert self.conn is not None
        for q, args, res in self.sent:
            res.cur = self.conn.execute(q, args)  # type: ignore[arg-type]

    def commit(self) -> None:
        assert self.conn is not None and self.pipe is not None
        if not self.answered and not self.lossy:
            # a COMMIT whose answer is lost may have committed: nothing is sent twice
            # unless a result showed the connection alive (lossy writes: idempotent)
            self.wait()
        for attempt in range(self.store._pool.max_size + 1):
            try:
                self.conn.execute("COMMIT")
                self._leave()  # the Sync: one round trip
                return
            except psycopg.OperationalError:
                if self.answered or not self.conn.broken or attempt == self.store._pool.max_size:
                    raise
                self._again()

    def rollback(self) -> None:
        conn = self.conn
        if conn is None:
            return
        try:
            self._leave()
        except psycopg.Error:
            pass
        if not conn.broken and conn.info.transaction_status != psycopg.pq.TransactionStatus.IDLE:
            try:
                conn.execute("ROLLBACK")
            except psycopg.Error:
                pass

    def close(self) -> None:
        """Give the connection back (a broken one is discarded by the pool)."""
        conn, self.conn = self.conn, None
        if conn is None:
            return
        try:
            self._leave()
        except psycopg.Error:
            pass
        self.store._pool.putconn(conn)

    def _leave(self) -> None:
        """Out of pipeline mode: what is pending is sent and its results read."""
        mode, self._mode, self.pipe = self._mode, None, None
        if mode is not None:
            mode.__exit__(None, None, None)


class _Result:
    """A pipelined statement's cursor: reading it waits for the results sent so far."""

    __slots__ = ("cur", "ex")

    def __init__(self, ex: _Exec, cur: psycopg.Cursor):
        self.ex = ex
        self.cur = cur

    def _ready(self) -> psycopg.Cursor:
        if self.cur.pgresult is None:
            self.ex.wait()
        return self.cur

    @property
    def rowcount(self) -> int:
        return self._ready().rowcount

    @property
    def description(self) -> Any:
        return self._ready().description

    def fetchall(self) -> list[tuple]:
        return self._ready().fetchall()

    def fetchone(self) -> tuple | None:
        return self._ready().fetchone()


class PostgresJobStore(JobStore):
    """The job store in a PostgreSQL database, shared by every server pointed at it."""

    backend = "postgresql"
    migrations = MIGRATIONS
    skip_locked = " FOR UPDATE SKIP LOCKED"
    for_update = " FOR UPDATE"
    suspect_crashes = 2

    def __init__(
        self,
        url: str,
        *,
        lease_s: float = DEFAULT_LEASE_S,
        server_id: str | None = None,
        pool_max: int = 8,
        connect_timeout_s: float = 10.0,
    ):
        super().__init__(lease_s=lease_s, server_id=server_id)
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self._follower: Follower | None = None
        self._pool = ConnectionPool(
            url,
            # opened at start: a connection made while a request waits is a submit's
            # slowest moment (its p99); they are checked by use, not pinged (below)
            min_size=min(4, max(2, pool_max)),
            max_size=max(2, pool_max),
            kwargs={"autocommit": True, "connect_timeout": max(1, int(connect_timeout_s))},
            timeout=connect_timeout_s,
            open=False,
            name="tessera-jobs",
        )
        try:
            self._pool.open(wait=True, timeout=connect_timeout_s)
        except Exception as e:  # noqa: BLE001 - PoolTimeout carries no cause: try once to say why
            self._pool.close()
            raise StoreUnavailable(
                f"cannot connect to the job store {self.where()} within "
                f"{connect_timeout_s:g} s: {self._why(e)}"
            ) from None
        try:
            self.migrate()
        except BaseException:
            self._pool.close()
            raise

    def _why(self, e: BaseException) -> str:
        try:
            with psycopg.connect(self.url, connect_timeout=max(1, int(self.connect_timeout_s))):
                pass
        except psycopg.Error as direct:
            return str(direct).strip() or type(direct).__name__
        return str(e) or type(e).__name__

    def where(self) -> str:
        return describe(self.url)

    # Connections the database dropped (a restart, a failover, an idle timeout) are found
    # when used: a statement on one fails with OperationalError and the connection is
    # then ``broken``. The pool discards it when it comes back, and the statement runs
    # again on another, up to once per pooled connection. That is safe for the single
    # statements below (a dropped connection ran nothing; a claim whose answer was lost
    # is a lease that runs out) and for a transaction whose BEGIN failed. A ping before
    # every use would cost a round trip each time.

    def _with_connection(self, fn: Callable[[psycopg.Connection], Any]) -> Any:
        for attempt in range(self._pool.max_size + 1):
            conn = self._pool.getconn()
            try:
                return fn(conn)
            except psycopg.OperationalError:
                if not conn.broken or attempt == self._pool.max_size:
                    raise
            finally:
                self._pool.putconn(conn)
        raise AssertionError("unreachable")

    @contextmanager
    def _transaction(self, *, lossy: bool = False) -> Iterator[Executor]:
        ex = _Exec(self, lossy=lossy)
        try:
            yield ex
            ex.commit()
        except BaseException:
            ex.rollback()
            raise
        finally:
            ex.close()

    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[tuple]:
        return self._with_connection(
            lambda conn: conn.execute(sql.replace("?", "%s"), args).fetchall()  # type: ignore[arg-type]
        )

    def _statement(self, sql: str, args: Sequence[Any]) -> tuple[list[tuple], int]:
        def run(conn: psycopg.Connection) -> tuple[list[tuple], int]:
            cur = conn.execute(sql.replace("?", "%s"), args)  # type: ignore[arg-type]
            return (cur.fetchall() if cur.description else []), cur.rowcount

        return self._with_connection(run)

    def _lock_schema(self, ex: Executor) -> None:
        ex.execute("SELECT pg_advisory_xact_lock(?)", (_SCHEMA_LOCK,))

    def _lock_submit(self, ex: Executor) -> None:
        ex.execute("SELECT pg_advisory_xact_lock(?)", (_SUBMIT_LOCK,))

    def _notify(self, ex: Executor, channel: str, payload: str) -> None:
        ex.execute("SELECT pg_notify(?, ?)", (channel, payload))

    def writable(self) -> str | None:
        """None when the database takes a write now, else why not: an UPDATE of no row,
        which a read-only database (a standby, ``default_transaction_read_only``) or a
        revoked grant refuses like any write, in one round trip, and which writes
        nothing (no WAL, no flush, no ROLLBACK)."""
        try:
            self._statement("UPDATE tessera_schema SET applied_at = applied_at WHERE false", ())
        except Exception as e:  # noqa: BLE001 - any failure is the answer
            return (
                f"the job store {self.where()} cannot write: {str(e).strip() or type(e).__name__}"
            )
        return None

    def follow(self, hub: Any, *, cancel: Callable[[str], Any], queued: Callable[[], Any]) -> None:
        """Relay ``hub``'s events to every server and theirs to ``hub``; call ``cancel``
        for cancels made on any server and ``queued`` when any server queued work."""
        if self._follower is None:
            self._follower = Follower(self, hub, cancel=cancel, queued=queued)
            self._follower.start()

    def notify_many(self, messages: list[tuple[str, str]]) -> None:
        """NOTIFY each (channel, payload), in order, in one round trip."""
        self._statement(
            "SELECT pg_notify(c, p) FROM unnest(?::text[], ?::text[]) "
            "WITH ORDINALITY AS t(c, p, n) ORDER BY n",
            ([c for c, _ in messages], [p for _, p in messages]),
        )

    def close(self) -> None:
        if self._follower is not None:
            self._follower.stop()
            self._follower = None
        self._pool.close()


class Follower:
    """One server's link to the others: a sender thread for its events, a listener
    thread (its own connection) for theirs and for control messages."""

    SEND_BATCH = 200
    MAX_REMOTE_WATCH = 10_000

    def __init__(
        self,
        store: PostgresJobStore,
        hub: Any,
        *,
        cancel: Callable[[str], Any],
        queued: Callable[[], Any],
    ):
        self.store = store
        self.hub = hub
        self.cancel = cancel
        self.queued = queued
        self.origin = store.server_id
        self._out: queue.SimpleQueue[tuple[str, str] | None] = queue.SimpleQueue()
        self._prefix = json.dumps({"o": self.origin})[:-1] + ", "  # '{"o": "<id>", '
        self._remote_watch: dict[str, None] = {}  # jobs streams on other servers watch
        self._stop = threading.Event()
        self._listening = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        self.hub.relay = self.send
        self.hub.on_subscribe = self.watch
        for target, name in ((self._listen, "listen"), (self._send_loop, "notify")):
            t = threading.Thread(target=target, name=f"tessera-pg-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        self._listening.wait(self.store.connect_timeout_s)

    def stop(self) -> None:
        if self.hub.relay == self.send:
            self.hub.relay = None
            self.hub.on_subscribe = None
        self._stop.set()
        self._out.put(None)
        for t in self._threads:
            t.join(5.0)

    # ------------------------------------------------------------ sending

    def send(self, job_id: str, name: str, data: dict[str, Any]) -> None:
        """Queue one event for the other servers (any thread; never blocks). ``tile``
        events go only where a stream watches the job (a ``watch`` message said so):
        there are many, and no other server needs them otherwise."""
        if name == "tile" and job_id not in self._remote_watch:
            return
        if name == "done":
            self._remote_watch.pop(job_id, None)
        payload = self._prefix + json.dumps({"j": job_id, "n": name, "d": data})[1:]
        if len(payload.encode()) > NOTIFY_MAX_BYTES:
            payload = self._prefix + json.dumps({"j": job_id, "n": name, "ref": True})[1:]
        self._out.put((EVENTS, payload))

    def watch(self, job_id: str) -> None:
        """A stream here started watching ``job_id``: the server running it sends its
        tiles too."""
        self._out.put((CONTROL, f"watch:{job_id} {self.origin}"))

    def _send_loop(self) -> None:
        while True:
            item = self._out.get()
            if item is None:
                return
            batch = [item]
            while len(batch) < self.SEND_BATCH:
                try:
                    nxt = self._out.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._out.put(None)
                    break
                batch.append(nxt)
            try:
                self.store.notify_many(batch)
            except Exception as e:  # noqa: BLE001 - streams elsewhere miss these events
                log.warning("%d job event(s) not sent to the other servers: %s", len(batch), e)

    # ------------------------------------------------------------ listening

    def _listen(self) -> None:
        first = True
        while not self._stop.is_set():
            try:
                with psycopg.connect(
                    self.store.url,
                    autocommit=True,
                    connect_timeout=max(1, int(self.store.connect_timeout_s)),
                ) as conn:
                    conn.execute(f"LISTEN {EVENTS}")
                    conn.execute(f"LISTEN {CONTROL}")
                    self._listening.set()
                    if not first:
                        self._catch_up()
                    first = False
                    while not self._stop.is_set():
                        for note in conn.notifies(timeout=0.5):
                            self._handle(note.channel, note.payload)
            except Exception as e:  # noqa: BLE001 - listen again after a pause
                if self._stop.is_set():
                    return
                log.warning("job event listener lost its connection (%s); reconnecting", e)
                self._listening.set()  # start() must not wait for a database that is gone
                self._stop.wait(1.0)

    def _catch_up(self) -> None:
        """After a reconnection: the final state of every job watched here (its ``done``
        may have been sent while this server was not listening), and a look at the queue."""
        for job_id in self.hub.watched():
            self.watch(job_id)
            try:
                rec = self.store.get(job_id)
            except Exception:  # noqa: BLE001
                continue
            if rec is not None:
                self.hub.deliver(job_id, "done" if rec.final else "status", rec.as_api())
        self._call(self.queued)

    def _handle(self, channel: str, payload: str) -> None:
        if channel == CONTROL:
            if payload == "queued":
                self._call(self.queued)
            elif payload.startswith("cancel:"):
                self._call(self.cancel, payload[len("cancel:") :])
            elif payload.startswith("watch:"):
                job_id, _, origin = payload[len("watch:") :].partition(" ")
                if origin != self.origin:
                    self._remote_watch[job_id] = None
                    while len(self._remote_watch) > self.MAX_REMOTE_WATCH:
                        del self._remote_watch[next(iter(self._remote_watch))]
            return
        if payload.startswith(self._prefix):
            return  # this server's own event, delivered here already
        try:
            msg = json.loads(payload)
            job_id, name = msg["j"], msg["n"]
        except (ValueError, KeyError, TypeError):
            return
        if name == "done":
            self._remote_watch.pop(job_id, None)
        if not self.hub.watchers(job_id):
            return
        data = msg.get("d")
        if msg.get("ref"):  # too large to travel: read it here
            if name not in ("status", "done"):
                return
            rec = self.store.get(job_id)
            if rec is None:
                return
            data = rec.as_api()
        self.hub.deliver(job_id, name, data)

    @staticmethod
    def _call(fn: Callable[..., Any], *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - the listener must live on
            log.exception("handling a message from another server failed")
