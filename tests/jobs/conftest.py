"""Both job-store backends for the contract suite: SQLite in a temporary folder, and a real
PostgreSQL server started once per session (``tessera.bench.pgtemp``: Debian's
``postgresql`` package, initdb into a temporary folder as an unprivileged user, a free
port on 127.0.0.1, stopped at the end) with a new database per test. Where PostgreSQL
cannot be started (no package, no psycopg) its tests skip, saying why."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from tessera.jobs.store import open_url


@pytest.fixture(scope="session")
def pg_server() -> Iterator[Any]:
    """The session's PostgreSQL server (skips the test, with the reason, without one)."""
    try:
        import psycopg  # noqa: F401
        import psycopg_pool  # noqa: F401
    except ImportError as e:
        pytest.skip(f"psycopg 3 / psycopg_pool not installed ({e}): pip install '.[postgres]'")
    from tessera.bench.pgtemp import PostgresUnavailable, TempPostgres

    try:
        pg = TempPostgres(fsync=False).start()  # durability is not what these tests measure
    except PostgresUnavailable as e:
        pytest.skip(f"PostgreSQL cannot be started here: {e}")
    try:
        yield pg
    finally:
        pg.stop()


@dataclass
class Backend:
    """One backend's store location, how to open stores on it and how to break it."""

    name: str
    url: str
    tmp: Path
    pg: Any = None
    opened: list = field(default_factory=list)

    def open(self, **kw: Any):
        store = open_url(self.url, sqlite_path=self.tmp / "jobs.sqlite3", **kw)
        self.opened.append(store)
        return store

    def sql(self, statement: str, *args: Any) -> list[tuple]:
        """Run one statement on the store's database from outside (as an operator would)."""
        if self.pg is None:
            import sqlite3

            con = sqlite3.connect(self.tmp / "jobs.sqlite3", isolation_level=None)
            try:
                return con.execute(statement, args).fetchall()
            finally:
                con.close()
        import psycopg

        with psycopg.connect(self.url, autocommit=True) as conn:
            cur = conn.execute(statement.replace("?", "%s"), args or None)
            return cur.fetchall() if cur.description else []

    @contextlib.contextmanager
    def refusing_writes(self, store) -> Iterator[None]:
        """The store's database refuses writes (real refusals, not stand-ins): SQLite's
        query_only on the store's connection; PostgreSQL read-only by default for new
        sessions, with the store's open sessions ended so its pool reconnects."""
        if self.pg is None:
            store._db.execute("PRAGMA query_only = ON")
            try:
                yield
            finally:
                store._db.execute("PRAGMA query_only = OFF")
            return
        db = self.url.rsplit("/", 1)[1]
        self.pg.admin(f'ALTER DATABASE "{db}" SET default_transaction_read_only = on')
        self.drop_connections()
        try:
            yield
        finally:
            self.pg.admin(f'ALTER DATABASE "{db}" RESET default_transaction_read_only')
            self.drop_connections()

    def drop_connections(self) -> None:
        """End every session on the store's database (PostgreSQL: as a restart would)."""
        db = self.url.rsplit("/", 1)[1]
        self.pg.admin(
            "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
            "WHERE datname = %s AND pid <> pg_backend_pid()",
            db,
        )


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    """Each contract test once per backend."""
    if request.param == "sqlite":
        b = Backend("sqlite", f"sqlite:///{tmp_path / 'jobs.sqlite3'}", tmp_path)
    else:
        pg = request.getfixturevalue("pg_server")
        b = Backend("postgresql", pg.create_database(), tmp_path, pg)
    try:
        yield b
    finally:
        for store in b.opened:
            with contextlib.suppress(Exception):
                store.close()
