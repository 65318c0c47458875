"""Functions the worker-process tests send to ``tessera.api.workers.Workers`` (they must be
importable by name in the worker)."""

from __future__ import annotations


class NoRoomToSend:
    """A result that cannot be sent back: pickling it runs out of memory."""

    def __reduce__(self):
        raise MemoryError


def result_too_big_to_send() -> NoRoomToSend:
    return NoRoomToSend()
