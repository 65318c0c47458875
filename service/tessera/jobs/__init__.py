"""Durable batch jobs: the job store (SQLite or PostgreSQL), result files and cache, SSE
events, the runner."""

from .events import Event, EventHub
from .results import ResultStore
from .runner import EngineSlot, JobRunner
from .store import (
    FINAL_STATUSES,
    STATUSES,
    BaseJobStore,
    JobRecord,
    JobStore,
    NewJob,
    QueueFull,
    open_store,
)

__all__ = [
    "FINAL_STATUSES",
    "STATUSES",
    "BaseJobStore",
    "EngineSlot",
    "Event",
    "EventHub",
    "JobRecord",
    "JobRunner",
    "JobStore",
    "NewJob",
    "QueueFull",
    "ResultStore",
    "open_store",
]
