"""Job events for Server-Sent Events: published from render threads, read on the event loop.

A subscriber is an ``asyncio.Queue`` bound to its event loop; ``publish`` may be
called from any thread and hands each event over with ``call_soon_threadsafe``.
``close()`` (server shutdown) ends every open stream.

With several servers on one job store the hub has a ``relay`` (the PostgreSQL store's
:class:`~tessera.jobs.store.postgres.Follower`): every event published here is also
sent to the other servers, and theirs arrive through :meth:`EventHub.deliver`, so a
stream on any server sees the events of a job rendering on another.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Event:
    """One SSE event: ``event: <name>`` and ``data: <json of data>``."""

    name: str  # "status", "tile" or "done"
    data: dict[str, Any]


@dataclass(eq=False)
class Subscription:
    """An open event stream of one job."""

    job_id: str
    loop: asyncio.AbstractEventLoop
    queue: asyncio.Queue[Event | None] = field(default_factory=asyncio.Queue)


class EventHub:
    """Fan-out of job events to the streams that watch each job."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: dict[str, set[Subscription]] = {}
        self._closed = False
        # sends each event to the other servers too (set by a shared store's follower)
        self.relay: Callable[[str, str, dict[str, Any]], None] | None = None
        self.on_subscribe: Callable[[str], None] | None = None  # tells the other servers

    def subscribe(self, job_id: str) -> Subscription:
        """Start watching ``job_id`` (call on the event loop)."""
        sub = Subscription(job_id, asyncio.get_running_loop())
        with self._lock:
            if self._closed:
                sub.queue.put_nowait(None)
            else:
                self._subs.setdefault(job_id, set()).add(sub)
        if self.on_subscribe is not None:
            self.on_subscribe(job_id)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Stop watching (idempotent)."""
        with self._lock:
            subs = self._subs.get(sub.job_id)
            if subs is not None:
                subs.discard(sub)
                if not subs:
                    del self._subs[sub.job_id]

    def watchers(self, job_id: str) -> int:
        """How many streams watch ``job_id``."""
        with self._lock:
            return len(self._subs.get(job_id, ()))

    def watched(self) -> list[str]:
        """The jobs some stream here watches."""
        with self._lock:
            return list(self._subs)

    def publish(self, job_id: str, name: str, data: dict[str, Any]) -> None:
        """Send an event to every stream of ``job_id``, here and (with a relay) on the
        other servers; thread-safe, never blocks."""
        self.deliver(job_id, name, data)
        relay = self.relay
        if relay is not None:
            relay(job_id, name, data)

    def deliver(self, job_id: str, name: str, data: dict[str, Any]) -> None:
        """Send an event to the streams of ``job_id`` on this server only."""
        with self._lock:
            subs = list(self._subs.get(job_id, ()))
        if not subs:
            return
        event = Event(name, data)
        for sub in subs:
            try:
                sub.loop.call_soon_threadsafe(sub.queue.put_nowait, event)
            except RuntimeError:  # the loop is closed: the stream is gone
                self.unsubscribe(sub)

    def close(self) -> None:
        """End every stream (server shutdown)."""
        with self._lock:
            self._closed = True
            subs = [s for group in self._subs.values() for s in group]
            self._subs.clear()
        for sub in subs:
            try:
                sub.loop.call_soon_threadsafe(sub.queue.put_nowait, None)
            except RuntimeError:
                pass
