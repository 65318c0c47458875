"""The request worker pool (``tessera.api.workers``): a result the worker cannot send back
for want of memory is a WorkerCrashed (answered 422 ``limit_exceeded``, naming the
worker's memory), never a bare MemoryError (a 500). Found with a batch of textured scenes
whose decoded textures the worker tried to send back whole."""

from __future__ import annotations

import pytest
from tessera.api.workers import Workers
from tessera.errors import WorkerCrashed
from worker_payloads import result_too_big_to_send


def test_a_result_that_cannot_be_sent_back_is_a_worker_crash() -> None:
    workers = Workers(1, None, None)
    try:
        with pytest.raises(WorkerCrashed, match="more memory than a worker process may use"):
            workers.call(result_too_big_to_send)
        assert workers.call(len, "abc") == 3  # the pool still serves
    finally:
        workers.close()
