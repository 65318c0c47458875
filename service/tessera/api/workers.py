"""Worker processes for the CPU- and memory-heavy parts of a request.

The API process keeps its event loop for I/O. Parsing and validating a large body,
reading texture headers and decoding textures run in a small pool of separate
processes (``limits.workers``), each under an address-space limit
(``limits.worker_memory_bytes``, ``RLIMIT_AS``), so that

* a 20 MB body does not hold the API process's interpreter lock for seconds (a
  thread would: ``json.loads`` and pydantic never release it);
* a decompression bomb or a decoder crash kills a worker, not the service: the
  request that caused it is answered 422 and the pool is replaced.

Processes come from a *forkserver* (a clean interpreter, never a fork of the API
process and its OpenCL threads). When a worker dies every task then in the pool
fails; each is retried once on a fresh pool, and a task that breaks a second pool
is the culprit (:class:`WorkerCrashed`).
"""

from __future__ import annotations

import logging
import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ..errors import FieldError, LimitError, SceneError, SceneTooLarge, TesseraError, WorkerCrashed

log = logging.getLogger("tessera.api")


def _init_worker(memory_bytes: int | None, budget: Any) -> None:
    import resource

    from ._orphan_guard import watch_parent

    watch_parent()  # the forkserver is our parent: it goes when the API process goes

    if memory_bytes:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    from ..scene import textures

    textures.set_decoder(None, budget)


def pack_error(e: BaseException) -> tuple:
    """A picklable form of the errors a request can raise (their __init__ is not args)."""
    from .errors import HTTPError

    if isinstance(e, HTTPError):
        return ("http", e.status, e.code, e.message, [(x.path, x.message) for x in e.errors])
    if isinstance(e, SceneTooLarge):
        return ("too_large", [(x.path, x.message) for x in e.errors])
    if isinstance(e, LimitError):
        return ("limit", [(x.path, x.message) for x in e.errors])
    if isinstance(e, SceneError):
        return ("scene", [(x.path, x.message) for x in e.errors])
    if isinstance(e, MemoryError):
        return ("memory",)
    raise e


def unpack_error(packed: tuple) -> BaseException:
    from .errors import HTTPError

    kind = packed[0]
    if kind == "http":
        _, status, code, message, errors = packed
        return HTTPError(status, code, message, errors=[FieldError(p, m) for p, m in errors])
    if kind == "too_large":
        return SceneTooLarge([FieldError(p, m) for p, m in packed[1]])
    if kind == "limit":
        return LimitError([FieldError(p, m) for p, m in packed[1]])
    if kind == "scene":
        return SceneError([FieldError(p, m) for p, m in packed[1]])
    return WorkerCrashed("the request needed more memory than a worker process may use")


def _call(fn: Any, args: tuple) -> tuple:
    """Runs in the worker: ('ok', result) or ('err', packed error)."""
    try:
        return ("ok", fn(*args))
    except (TesseraError, MemoryError) as e:
        return ("err", pack_error(e))
    except Exception as e:  # an HTTPError is not a TesseraError
        from .errors import HTTPError

        if isinstance(e, HTTPError):
            return ("err", pack_error(e))
        raise


def _noop() -> int:
    return 0


class Workers:
    """A replaceable process pool; :meth:`call` blocks (call it from a thread)."""

    def __init__(self, n: int, memory_bytes: int | None, budget: Any):
        self.n = n
        self.memory_bytes = memory_bytes
        self.budget = budget
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self.crashes = 0

    def _new_pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context("forkserver")
        # the guard first: the forkserver exits when the API process is gone
        ctx.set_forkserver_preload(
            ["tessera.api._orphan_guard", "tessera.api.workers", "tessera.api.scenes"]
        )
        return ProcessPoolExecutor(
            max_workers=self.n,
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(self.memory_bytes, self.budget),
        )

    def start(self) -> None:
        """Create the pool and start its processes (so a first request does not wait)."""
        with self._lock:
            if self._pool is None:
                self._pool = self._new_pool()
            pool = self._pool
        for f in [pool.submit(_noop) for _ in range(self.n)]:
            f.result(timeout=120)

    def close(self) -> None:
        """Stop the pool and wait for its processes: an executor left running at exit
        keeps its queues' semaphores, and the resource tracker warns of them as leaked.
        Queued calls are dropped; the requests that made them are gone with the server."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def _pool_now(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = self._new_pool()
            return self._pool

    def _replace(self, broken: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is broken:
                self.crashes += 1
                log.warning("a worker process died; starting a new pool")
                self._pool = self._new_pool()
        try:
            broken.shutdown(wait=False, cancel_futures=True)
        except Exception:  # noqa: BLE001 - it is broken already
            pass

    def call(self, fn: Any, *args: Any) -> Any:
        """``fn(*args)`` in a worker; its request errors are re-raised here."""
        for attempt in range(2):
            pool = self._pool_now()
            try:
                status, value = pool.submit(_call, fn, args).result()
            except MemoryError:  # raised past _call: sending the result back
                raise WorkerCrashed(
                    "the request needed more memory than a worker process may use"
                ) from None
            except BrokenProcessPool:
                self._replace(pool)
                if attempt == 0:
                    continue
                raise WorkerCrashed(
                    "the worker process handling this request died (out of memory or a "
                    "crash while decoding); the request was refused"
                ) from None
            if status == "err":
                raise unpack_error(value)
            return value
        raise AssertionError("unreachable")
