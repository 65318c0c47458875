"""Durable batch jobs: the SQLite store, result files and cache, SSE events, the runner."""

from .events import Event, EventHub
from .results import ResultStore
from .runner import EngineSlot, JobRunner
from .store import FINAL_STATUSES, STATUSES, JobRecord, JobStore, NewJob, QueueFull

__all__ = [
    "FINAL_STATUSES",
    "STATUSES",
    "EngineSlot",
    "Event",
    "EventHub",
    "JobRecord",
    "JobRunner",
    "JobStore",
    "NewJob",
    "QueueFull",
    "ResultStore",
]
