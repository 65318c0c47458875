"""Durable batch jobs: the job store (SQLite or PostgreSQL), result files and cache, SSE
events, the runner.

The names below are loaded on first use (PEP 562): ``tessera render`` imports
``tessera.jobs.results`` for :func:`~tessera.jobs.results.encode_result` without the
runner, the store and asyncio."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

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
_SUBMODULES = frozenset(_WHERE.values())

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


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:  # ``tessera.jobs.runner`` after ``import tessera.jobs``, as before
        return importlib.import_module(f"{__name__}.{name}")
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{where}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
