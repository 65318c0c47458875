"""The durable job store: one interface (:class:`JobStore`, :mod:`.base`), two backends.

* SQLite (:mod:`.sqlite`): the embedded default, one file in the data folder, one server.
* PostgreSQL (:mod:`.postgres`): ``--database postgresql://...``, shared by several servers
  (the ``postgres`` extra: psycopg 3 and psycopg_pool).

:func:`open_store` picks one from the settings. ``JobStore(path)`` opens an SQLite file,
as it always did.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .base import DEFAULT_LEASE_S, Migration
from .base import JobStore as BaseJobStore
from .quotas import QuotaExceeded, TenantQuotas
from .records import (
    FINAL_STATUSES,
    STATUSES,
    ClientTokenConflict,
    DependencyError,
    FrameRecord,
    JobRecord,
    NewJob,
    QueueFull,
    SchemaTooNew,
    StorageError,
    StoreUnavailable,
    is_storage_fault,
    new_id,
)
from .sqlite import SQLiteJobStore

if TYPE_CHECKING:
    from ...settings import Settings

JobStore = SQLiteJobStore  # the name callers (and tests) open a file with

POSTGRES_SCHEMES = ("postgresql://", "postgres://")
SQLITE_SCHEME = "sqlite:///"

__all__ = [
    "DEFAULT_LEASE_S",
    "FINAL_STATUSES",
    "POSTGRES_SCHEMES",
    "STATUSES",
    "BaseJobStore",
    "ClientTokenConflict",
    "DependencyError",
    "FrameRecord",
    "JobRecord",
    "JobStore",
    "Migration",
    "NewJob",
    "QueueFull",
    "QuotaExceeded",
    "SQLiteJobStore",
    "SchemaTooNew",
    "StorageError",
    "StoreUnavailable",
    "TenantQuotas",
    "is_storage_fault",
    "new_id",
    "open_store",
    "open_url",
]


def open_url(
    url: str | None,
    *,
    sqlite_path: Path,
    lease_s: float = DEFAULT_LEASE_S,
    **postgres: Any,
) -> BaseJobStore:
    """The store at ``url``: None for the SQLite file ``sqlite_path``, ``sqlite:///PATH``
    (relative; ``sqlite:////PATH`` absolute),
    or ``postgresql://...`` (``postgres`` options: ``pool_max``, ``connect_timeout_s``).
    Migrates it; raises :class:`StoreUnavailable` (with what to do) when it cannot."""
    if url is None or url == "sqlite":
        return SQLiteJobStore(sqlite_path, lease_s=lease_s)
    if url.startswith(SQLITE_SCHEME):
        # SQLAlchemy's convention: sqlite:///relative/path, sqlite:////absolute/path
        return SQLiteJobStore(Path(url[len(SQLITE_SCHEME) :]), lease_s=lease_s)
    if url.startswith(POSTGRES_SCHEMES):
        try:
            from .postgres import PostgresJobStore
        except ImportError as e:
            raise StoreUnavailable(
                f"--database postgresql://... needs psycopg 3 and psycopg_pool ({e}): "
                "pip install 'tessera[postgres]'"
            ) from None
        return PostgresJobStore(url, lease_s=lease_s, **postgres)
    raise StoreUnavailable(
        f"unknown database URL {url.split(':', 1)[0]!r}: expected postgresql://... or sqlite:///PATH"
    )


def open_store(settings: Settings) -> BaseJobStore:
    """The store the settings name (``database.url``; default SQLite in the data folder)."""
    db = settings.database
    return open_url(
        db.url,
        sqlite_path=settings.db_path,
        lease_s=db.lease_s,
        pool_max=db.pool_max,
        connect_timeout_s=db.connect_timeout_s,
    )
