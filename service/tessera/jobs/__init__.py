"""Durable batch jobs: the job store (SQLite or PostgreSQL), result files and cache, SSE
events, the runner.

The names below are loaded on first use (PEP 562): ``tessera render`` imports
``tessera.jobs.results`` for :func:`~tessera.jobs.results.encode_result` without the
runner, the store and asyncio."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_exports

if TYPE_CHECKING:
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

_WHERE = {
    "Event": "events",
    "EventHub": "events",
    "ResultStore": "results",
    "EngineSlot": "runner",
    "JobRunner": "runner",
    "FINAL_STATUSES": "store",
    "STATUSES": "store",
    "BaseJobStore": "store",
    "JobRecord": "store",
    "JobStore": "store",
    "NewJob": "store",
    "QueueFull": "store",
    "open_store": "store",
}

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


# ``tessera.jobs.runner`` works after ``import tessera.jobs``, as before the names were lazy
__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__, submodules=True)
