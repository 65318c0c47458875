"""What the job store holds and the errors it raises: the same for every backend."""

from __future__ import annotations

import json
import secrets
import sqlite3
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

from ...errors import TesseraError

STATUSES = ("waiting", "queued", "running", "done", "failed", "canceled")
# waiting: submitted with ``after`` and some of those jobs are not finished yet
FINAL_STATUSES = frozenset({"done", "failed", "canceled"})


class QueueFull(TesseraError):
    """The queue holds ``max_queued`` jobs already."""

    def __init__(self, queued: int, max_queued: int):
        self.queued = queued
        self.max_queued = max_queued
        super().__init__(f"the job queue is full ({queued} of {max_queued} queued)")


class ClientTokenConflict(TesseraError):
    """A client token was reused for a different request."""


class DependencyError(TesseraError):
    """``after`` names a job that does not exist for this caller (422, naming the field)."""

    def __init__(self, path: str, message: str):
        self.path = path
        super().__init__(message)


class StorageError(TesseraError):
    """The store cannot write now (disk full, read-only, I/O error, database gone): 507
    over HTTP."""


class StoreUnavailable(TesseraError):
    """The job store cannot be opened at all (no driver, no connection, a schema newer
    than this server knows): the server does not start."""


class SchemaTooNew(StoreUnavailable):
    """The store was migrated by a newer server than this one."""


_SQLITE_STORAGE_WORDS = ("full", "readonly", "read-only", "disk i/o", "unable to open", "no space")
# SQLSTATE classes of a database that cannot take writes now rather than a bad query:
# connection exceptions, insufficient resources (disk full, out of memory), operator
# intervention (shutdown), system errors; and a read-only transaction (a standby).
_PG_STORAGE_CLASSES = ("08", "53", "57", "58")
_PG_READ_ONLY = "25006"


def is_storage_fault(e: BaseException) -> bool:
    """Whether an error says the store refused a write (rather than a bug)."""
    if isinstance(e, StorageError | OSError):
        return True
    if isinstance(e, sqlite3.OperationalError | sqlite3.DatabaseError):
        text = str(e).lower()
        return any(w in text for w in _SQLITE_STORAGE_WORDS)
    if type(e).__module__.startswith(("psycopg", "psycopg_pool")):
        import psycopg

        state = getattr(e, "sqlstate", None)
        if state is not None:
            return state[:2] in _PG_STORAGE_CLASSES or state == _PG_READ_ONLY
        return isinstance(e, psycopg.OperationalError)  # no answer at all: connection lost
    return False


def iso(t: float | None) -> str | None:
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
    # jobs that must finish first: (the request's path of the entry, a job id or the
    # index of another job of the same batch); the job is ``waiting`` until they are done
    after: list[tuple[str, str | int]] = field(default_factory=list)
    after_any_outcome: bool = False  # start when they finished, failed or canceled too
    notify: dict | None = None  # webhook: {"url": ..., "events": [...]}
    # a sequence job (an animated scene's frames): {"spec": "1-48", "list": [1, ...],
    # "chunk": 8}; one job row, one job_frames row per frame (its state and result)
    frames: dict | None = None


FRAME_STATUSES = ("queued", "running", "done", "failed")


@dataclass
class FrameRecord:
    """One row of the job_frames table: a frame of a sequence job."""

    job_id: str
    pos: int  # its place in the job's frame list (chunk k holds pos k*chunk .. k*chunk+chunk-1)
    frame: int
    status: str  # FRAME_STATUSES
    attempts: int  # times its chunk was started
    error: str | None
    stats: dict | None
    result_path: str | None
    result_sha256: str | None
    finished_at: float | None

    def state(self, job_status: str) -> str:
        """What the API shows: a frame left running or queued by a job that is not running
        any more (re-queued, canceled, failed) is queued, or ends with the job."""
        if self.status in ("done", "failed"):
            return self.status
        if job_status in ("canceled", "failed"):
            return job_status
        if job_status == "running":
            return self.status
        return "queued"

    def as_api(self, job_status: str) -> dict[str, Any]:
        return {"frame": self.frame, "status": self.state(job_status), "attempts": self.attempts}


FRAME_COLUMNS = (
    "job_id, pos, frame, status, attempts, error, stats, result_path, result_sha256, finished_at"
)


def frame_record(row: tuple | Any) -> FrameRecord:
    """A row of ``SELECT {FRAME_COLUMNS}``."""
    job_id, pos, frame, status, attempts, error, stats, path, sha, finished = row
    return FrameRecord(
        job_id, pos, frame, status, attempts, error, json.loads(stats) if stats else None,
        path, sha, finished,
    )  # fmt: skip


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
    crashes: int = 0  # unclean stops of a server while this job ran
    encoding: str | None = None  # image.encoding; None in stores from before the column
    lease_owner: str | None = None  # the server that runs (or last ran) the job
    lease_expires: float | None = None  # while running: the server must renew before this
    after: list[str] = field(default_factory=list)  # the jobs it waits for (ids)
    after_any_outcome: bool = False
    notify: dict | None = None  # webhook: {"url": ..., "events": [...]}
    frames: dict | None = None  # a sequence job: {"spec", "list", "chunk"} (NewJob.frames)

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
        progress: dict[str, Any] = {"tiles_done": self.tiles_done, "tiles_total": self.tiles_total}
        frames = None
        links = {"self": base, "image": f"{base}/image", "events": f"{base}/events"}
        if self.frames is not None:  # a sequence: progress counts frames (tiles_* too)
            progress.update(frames_done=self.tiles_done, frames_total=self.tiles_total)
            frames = {
                "spec": self.frames["spec"],
                "list": list(self.frames["list"]),
                "chunk": self.frames["chunk"],
                "count": len(self.frames["list"]),
            }
            links["image"] = f"{base}/frames/{{frame}}/image"
        return {
            "id": self.id,
            "name": self.name,
            "batch": self.batch,
            "index": self.index,
            "status": self.status,
            "priority": self.priority,
            "format": self.format,
            "created_at": iso(self.created_at),
            "started_at": iso(self.started_at),
            "finished_at": iso(self.finished_at),
            "progress": progress,
            "error": self.error,
            "stats": self.stats,
            "width": self.width,
            "height": self.height,
            "attempts": self.attempts,
            "cache_hit": self.cache_hit,
            "scene_hash": self.scene_hash,
            "after": list(self.after),
            "after_any_outcome": self.after_any_outcome,
            "notify": self.notify,
            "frames": frames,
            "links": links,
        }


COLUMNS = (
    "seq, id, batch, idx, name, status, priority, format, scene, scene_hash, width, height, "
    "created_at, started_at, finished_at, tiles_done, tiles_total, attempts, error, stats, "
    "result_path, cache_hit, owner, client_token, result_sha256, crashes, encoding, "
    "lease_owner, lease_expires, after_ids, after_any_outcome, notify, frames"
)

EVENT_COLUMNS = (
    "id, job_id, owner, kind, url, payload, created_at, next_at, attempts, status, "
    "delivered_at, last_error"
)
EVENT_KINDS = ("done", "failed", "canceled", "progress")


@dataclass
class WebhookEvent:
    """One event of the webhook outbox: POSTed until a 2xx, or given up."""

    id: str
    job_id: str
    owner: str | None
    kind: str
    url: str
    payload: str  # the JSON body, exactly as signed and sent
    created_at: float
    next_at: float
    attempts: int
    status: str  # pending, delivered, gave_up
    delivered_at: float | None
    last_error: str | None


def event(row: tuple | Any) -> WebhookEvent:
    """A row of ``SELECT {EVENT_COLUMNS}``."""
    return WebhookEvent(*row)


def record(row: tuple | Any) -> JobRecord:
    """A row of ``SELECT {COLUMNS}`` as a record."""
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
        lease_owner,
        lease_expires,
        after_ids,
        any_outcome,
        notify,
        frames,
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
        lease_owner=lease_owner,
        lease_expires=lease_expires,
        after=json.loads(after_ids) if after_ids else [],
        after_any_outcome=bool(any_outcome),
        notify=json.loads(notify) if notify else None,
        frames=json.loads(frames) if frames else None,
    )
