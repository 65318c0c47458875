"""The app's resources, created by ``create_app`` and opened/closed by its lifespan.

Opening order: result folders, the SQLite store (and crash recovery), the job
runner's threads, then the engine in a background thread (OpenCL contexts and
kernel builds can take seconds; ``/healthz`` answers meanwhile and ``/readyz``
says 503 until the engine is open). A render or device listing that arrives while
the engine opens waits for it within its own deadline (``wait_engine``), so a
script that starts the server and renders at once is answered, not refused. Closing reverses it: the runner stops and
re-queues what was running, streams end, the store closes.
"""

from __future__ import annotations

import asyncio
import logging
import shutil
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from .. import memory
from ..assets import AssetStore
from ..errors import RenderCanceled, RenderTimeout, TesseraError
from ..jobs import BaseJobStore, EngineSlot, EventHub, JobRunner, ResultStore, open_store
from ..jobs.results import encode_result
from ..jobs.store.quotas import TenantQuotas
from ..scene.prepared import PreparedScene
from ..scene.textures import TextureBudget, decode_jobs, set_decoder
from ..settings import Settings
from .errors import InternalError, Unavailable, scrub_roots
from .metrics import Metrics
from .partials import PartialCache
from .prepare import REMOTE, prepare_here_or_in_worker
from .scenes import texture_budget
from .workers import Workers

log = logging.getLogger("tessera.api")

EngineFactory = Callable[[Settings], Any]

ENGINE_POLL_S = 0.02
"""How often a request waiting for the engine to open looks again."""

SYNC_PRIORITY = 1_000_000
"""Engine priority of a synchronous render: an interactive request goes before job tiles."""


def default_engine_factory(settings: Settings) -> Any:
    """Open the OpenCL engine the settings describe (``tessera.engine.Engine``) on the
    scheduler they choose (``schedule/choice.open_scheduler``): the local devices in a render
    worker process (default), in this process, or a Ray cluster's."""
    from ..engine import DEFAULT_TILE, Engine
    from ..schedule.choice import open_scheduler

    return Engine(
        settings.devices,
        tile_size=settings.tile_size or DEFAULT_TILE,
        scheduler=open_scheduler(settings),
        max_scene_bytes=settings.limits.max_scene_bytes,
    )


def encode_black(width: int, height: int, fmt: str, encoding: str) -> bytes:
    """A black image of this size, encoded (runs in a worker process)."""
    return encode_result(np.zeros((height, width, 3), np.float32), fmt, encoding)


class AppState:
    """Everything the routes use, reached through ``deps.py``."""

    def __init__(self, settings: Settings, engine_factory: EngineFactory | None = None):
        self.settings = settings
        self.engine_factory = engine_factory or default_engine_factory
        self.engines = EngineSlot()
        self.hub = EventHub()
        mem = settings.memory
        budget = (
            mem.budget_bytes if mem.budget_bytes is not None else memory.available_memory() // 2
        )
        self.memory = memory.MemoryBudget(budget, retry_after_s=mem.retry_after_s)
        self.metrics = Metrics(self._job_counts, self.memory.snapshot)
        self.store: BaseJobStore | None = None
        self.results: ResultStore | None = None
        self.runner: JobRunner | None = None
        self.assets: AssetStore | None = None
        self.started_at = time.time()
        self._sync_pool: ThreadPoolExecutor | None = None
        self._engine_thread: threading.Thread | None = None
        lim = settings.limits
        self.workers = Workers(lim.workers, lim.worker_memory_bytes, texture_budget(lim))
        self.storage_problem: str | None = None  # why results/jobs cannot be written now
        self._storage_checked = 0.0
        self._partials: dict[tuple, bytes] = {}  # black images of queued jobs, by size
        self._partial_lock = threading.Lock()
        self.partial_slots = asyncio.Semaphore(2)  # partial images encoded at once
        self.partials = PartialCache()  # running jobs' partial images, per step

    def _job_counts(self, owner: str | None = None) -> dict[str, int]:
        if self.store is None:
            return {}
        if owner is None:
            return self.store.counts()
        from ..jobs import STATUSES

        return {s: self.store.page(owner=owner, statuses=[s], limit=1)[1] for s in STATUSES}

    # ------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Open the store (recovering after a crash), start the runner and the engine."""
        s = self.settings
        s.data_dir.mkdir(parents=True, exist_ok=True)
        scrub_roots(s.data_dir, s.texture_dir)
        self.assets = AssetStore(s.data_dir / "assets")  # before the workers: they inherit
        self.assets.install()  # where asset:sha256: names resolve (tessera/assets.py)
        # decoding and big bodies in worker processes (a bomb kills a worker, not us)
        self.workers.start()
        set_decoder(self._decode, texture_budget(s.limits))
        self.results = ResultStore(
            s.results_dir,
            s.cache_dir,
            cache_max_bytes=s.cache.max_bytes,
            cache_max_entries=s.cache.max_entries,
        )
        self.store = open_store(s)  # SQLite, or PostgreSQL shared with other servers
        self.store.quotas = TenantQuotas(**s.quotas.model_dump(exclude={"retry_after_s"}))
        self.store.quota_retry_s = s.quotas.retry_after_s
        requeued, failed = self.store.recover(s.jobs.max_attempts)
        if requeued or failed:
            log.warning(
                "recovered after an unclean stop: %d job(s) re-queued, %d failed",
                len(requeued),
                len(failed),
            )
        self._sync_pool = ThreadPoolExecutor(
            max_workers=s.limits.max_sync_renders, thread_name_prefix="tessera-sync"
        )
        self.runner = JobRunner(
            store=self.store,
            results=self.results,
            engines=self.engines,
            hub=self.hub,
            encode=encode_result,
            max_running=s.jobs.max_running,
            max_attempts=s.jobs.max_attempts,
            progress_interval_s=s.jobs.progress_interval_s,
            tile_size=s.tile_size,
            texture_dir=s.texture_dir,
            observe=self.metrics.observe_render,
            time_limit_s=s.jobs.time_limit_s,
            storage_retry_s=s.jobs.storage_retry_s,
            on_storage=self._on_storage,
        )
        # events, cancels and new work from the other servers on a shared store
        self.store.follow(self.hub, cancel=self.runner.cancel, queued=self.runner.wake)
        self.runner.start()
        self._engine_thread = threading.Thread(
            target=self._open_engine, name="tessera-engine-open", daemon=True
        )
        self._engine_thread.start()

    def _open_engine(self) -> None:
        t0 = time.monotonic()
        try:
            engine = self.engine_factory(self.settings)
        except Exception as e:  # no device, no driver: the service stays up and says why
            log.exception("could not open the render engine")
            self.engines.fail(f"{type(e).__name__}: {e}")
            return
        log.info("render engine open in %.2f s", time.monotonic() - t0)
        engine.memory = self.memory  # every render it starts is admitted to the budget
        prewarm = getattr(engine, "prewarm", None)
        if callable(prewarm):  # generic kernels stand in while new variants compile
            try:
                prewarm()
            except Exception:  # noqa: BLE001 - an optimisation only
                log.exception("pre-building the generic kernels failed")
        self.engines.set(engine)

    def close(self) -> None:
        """Stop the runner (re-queueing running jobs), end streams, close the store."""
        if self.runner is not None:
            self.runner.stop(timeout=10.0)
        self.hub.close()
        if self._sync_pool is not None:
            self._sync_pool.shutdown(wait=False, cancel_futures=True)
        if self._engine_thread is not None:
            # an engine still opening must finish first, or it is never closed (and its
            # device threads abort the interpreter at exit)
            self._engine_thread.join(timeout=60.0)
        engine = self.engines.engine
        close = getattr(engine, "close", None)
        if callable(close):
            try:
                close()
            except Exception:
                log.exception("closing the engine failed")
        if self.store is not None:
            self.store.close()
        set_decoder(None, TextureBudget())  # this process's defaults again, not our limits
        self.workers.close()

    # ------------------------------------------------------------ workers, storage

    def _decode(self, jobs: list, budget: Any, want: bool) -> list:
        return self.workers.call(decode_jobs, jobs, budget, want)

    def _on_storage(self, problem: str | None) -> None:
        self.storage_problem = problem

    def check_storage(self, *, max_age_s: float = 1.0) -> str | None:
        """Why results or jobs cannot be written now (None: they can). Probed at most
        every ``max_age_s``: free space against ``min_free_bytes``, then a test write
        in the result folders and the job store. Blocks: call it from a thread."""
        now = time.monotonic()
        if now - self._storage_checked < max_age_s:
            return self.storage_problem
        self._storage_checked = now
        s = self.settings
        problem = None
        try:
            free = shutil.disk_usage(s.data_dir).free
            if free < s.min_free_bytes:
                problem = (
                    f"the data folder has {free} bytes free, under this server's minimum of "
                    f"{s.min_free_bytes}"
                )
        except OSError as e:
            problem = f"the data folder cannot be read: {e.strerror or e}"
        if problem is None and self.results is not None:
            problem = self.results.writable()
        if problem is None and self.store is not None:
            problem = self.store.writable()
        self.storage_problem = problem
        return problem

    async def prepare(self, fn: Callable[..., Any], body: bytes) -> Any:
        """``fn(body, limits, texture_dir)`` (see prepare.py) off the event loop: in a
        worker process for bodies of ``limits.offload_bytes`` and more, else a thread that
        parses the body and hands it to a worker when its document asks for one (CS1230
        scenefiles, meshes: ``prepare.WORKER_WORDS``)."""
        lim, tdir = self.settings.limits, self.settings.texture_dir
        if len(body) >= lim.offload_bytes:
            return await run_in_threadpool(self.workers.call, REMOTE.get(fn, fn), body, lim, tdir)
        return await run_in_threadpool(
            prepare_here_or_in_worker, fn, body, lim, tdir, self.workers.call
        )

    def partial_black(self, width: int, height: int, fmt: str, encoding: str) -> bytes:
        """The encoded black image of a queued job: made once per size and format (a
        4096^2 float image is 192 MB to build), then served from memory."""
        key = (width, height, fmt, encoding)
        with self._partial_lock:
            data = self._partials.get(key)
            if data is None:  # built in a worker process: its memory, not ours
                data = self.workers.call(encode_black, width, height, fmt, encoding)
                if len(self._partials) >= 16:
                    self._partials.pop(next(iter(self._partials)))
                self._partials[key] = data
            return data

    # ------------------------------------------------------------ rendering

    def engine(self) -> Any:
        """The open engine, or 503 ``unavailable``."""
        engine = self.engines.engine
        if engine is None:
            if self.engines.error:
                raise Unavailable(f"no render engine: {self.engines.error}", retry_after=30)
            raise Unavailable("the render engine is starting", retry_after=2)
        return engine

    async def wait_engine(self, timeout: float) -> Any:
        """The open engine, waiting up to ``timeout`` seconds while it opens; 503
        ``unavailable`` when opening failed or it is still opening at the deadline.
        Polls without holding a thread: a burst of early requests costs no pool slots."""
        deadline = time.monotonic() + timeout
        while not self.engines.ready:
            left = deadline - time.monotonic()
            if left <= 0:
                raise Unavailable(
                    f"the render engine is still starting after {timeout:g} s", retry_after=2
                )
            await asyncio.sleep(min(ENGINE_POLL_S, left))
        return self.engine()

    async def render_sync(
        self,
        prepared: PreparedScene,
        fmt: str,
        disconnected=None,
        only: str | None = None,
    ) -> tuple[bytes, dict]:
        """Render and encode on the sync pool within ``limits.sync_timeout_s`` (504 past it;
        waiting for the engine to open counts against it), admitted to the memory budget
        first. Render passes: every pass in a float format, or only the pass ``only``
        (tessera/passes.py)."""
        s = self.settings
        timeout = s.limits.sync_timeout_s
        deadline = time.monotonic() + timeout
        engine = await self.wait_engine(timeout)
        scene = prepared.model()
        cancel = threading.Event()

        def work() -> tuple[bytes, dict]:
            if cancel.is_set():  # timed out while waiting for a free slot
                raise RenderTimeout("the render waited past the time limit")
            result = engine.render(
                prepared,
                tile_size=s.tile_size,
                on_tile=None,
                cancel=cancel,
                options=None,
                priority=SYNC_PRIORITY,
                timeout=max(0.001, deadline - time.monotonic()),
                texture_dir=str(s.texture_dir) if s.texture_dir else None,
            )
            stats = result.stats.as_dict()
            data = encode_result(
                result.image,
                fmt,
                scene.image.encoding,
                stats,
                scene=scene,
                passes=result.passes,
                only=only,
            )
            return data, stats

        left = max(0.001, deadline - time.monotonic())
        need = memory.footprint(prepared)
        return await self.run_sync(
            work,
            cancel,
            left,
            timeout,
            need=need,
            disconnected=disconnected,
            started=time.monotonic(),
        )

    async def run_sync(
        self,
        work,
        cancel: threading.Event,
        left: float,
        timeout: float | None = None,
        *,
        need: memory.Footprint | None = None,
        disconnected=None,
        started: float | None = None,
    ) -> tuple[bytes, dict]:
        """Run ``work`` (render and encode) on the sync pool: at most
        ``limits.max_sync_renders`` at once, whatever the kind of render, each admitted to
        the memory budget first (``need``: waiting up to ``memory.wait_s`` within its
        time, else 429; 413 when it can never fit) and holding its share until ``work``
        really ends. Past ``left`` seconds (+5 for encoding), or when ``disconnected()``
        says the client went away, ``cancel`` is set (a 504 naming ``timeout``, the
        server's limit)."""
        assert self._sync_pool is not None
        timeout = left if timeout is None else timeout
        t0 = time.monotonic() if started is None else started
        res = None
        if need is not None:
            wait = min(self.settings.memory.wait_s, max(0.0, left - 1.0))
            try:
                res = await self.memory.reserve_async(need, wait_s=wait)
            except TesseraError:
                self.metrics.observe_render("sync", "refused", None)
                raise
            left = max(0.001, left - (time.monotonic() - t0))

        def admitted() -> tuple[bytes, dict]:
            try:
                with memory.holding(res):
                    return work()
            finally:  # the buffers are gone once work has returned or raised
                if res is not None:
                    res.release()

        loop = asyncio.get_running_loop()
        try:
            fut = loop.run_in_executor(self._sync_pool, admitted)
        except RuntimeError:  # the pool is shut down (the server stops)
            if res is not None:
                res.release()
            raise
        gone: list[bool] = []  # set when the client went away (the render was stopped)
        try:
            # the engine stops itself at the deadline; the margin covers encoding
            data, stats = await _wait(fut, left + 5.0, cancel, disconnected, gone)
        except RenderCanceled:
            if not gone:
                self.metrics.observe_render("sync", "failed", None)
                raise
            self.metrics.observe_render("sync", "canceled", None)
            raise ClientDisconnect() from None
        except (TimeoutError, RenderTimeout):
            cancel.set()
            fut.add_done_callback(_swallow)
            self.metrics.observe_render("sync", "timeout", None)
            raise RenderTimeout(
                f"the render took longer than this server's limit of {timeout:g} s "
                "(use POST /v1/jobs for long renders)"
            ) from None
        except TesseraError:
            self.metrics.observe_render("sync", "failed", None)
            raise
        except Exception:
            log.exception("synchronous render failed")
            self.metrics.observe_render("sync", "failed", None)
            raise InternalError() from None
        self.metrics.observe_render("sync", "done", stats)
        return data, stats


DISCONNECT_POLL_S = 0.5  # how often a waiting synchronous render looks for its client


async def _wait(
    fut: asyncio.Future, seconds: float, cancel: threading.Event, disconnected, gone: list
):
    """The result of ``fut`` within ``seconds`` (TimeoutError past them); with
    ``disconnected`` (an async predicate) ``cancel`` is set once the client is gone, so
    the render stops and frees its buffers (the answer goes nowhere)."""
    if disconnected is None:
        return await asyncio.wait_for(asyncio.shield(fut), seconds)
    deadline = time.monotonic() + seconds
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        done, _ = await asyncio.wait({fut}, timeout=min(DISCONNECT_POLL_S, left))
        if done:
            return fut.result()
        if not cancel.is_set() and await disconnected():
            gone.append(True)
            cancel.set()


def _swallow(fut: asyncio.Future) -> None:
    """Retrieve the exception of an abandoned render so asyncio does not log it."""
    if not fut.cancelled():
        fut.exception()
