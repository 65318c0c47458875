"""The job runner: a bounded number of worker threads that render queued jobs.

Each worker claims the next job from the store (priority, then submission
order), renders it with ``engine.render`` in its own thread, and on every tile:

* copies the tile into the job's partial image (``GET /v1/jobs/{id}/image?partial=1``),
* publishes a ``tile`` event (SSE),
* writes progress to the job store at most every ``jobs.progress_interval_s``.

A scene with ``image.quality`` / ``image.budget_ms`` renders progressively
(:mod:`tessera.progressive`): the first pass's tiles as above, then after every pass a
``pass`` event (passes, samples, the estimate) and the partial image becomes that
pass's image; the estimate, passes, samples and stop reason go into the job's stats.

Cancellation sets the job's ``threading.Event``; the engine stops between tiles.
At shutdown running jobs are stopped the same way and put back in the queue,
so the next start finishes them (as it does after a crash, via ``store.recover``).

A claimed job is leased to this server (:mod:`tessera.jobs.store.base`). A lease thread
renews the leases of the running jobs every ``lease_s / 3``; a job whose lease the
store no longer gives this server was canceled (on any server: it stops, as for a
cancel here) or was taken over after this server failed to renew in time (it stops and
records nothing). The same thread re-queues the jobs whose servers stopped renewing
(``store.reap``), so the work of a killed server goes on elsewhere.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .. import memory
from ..errors import (
    DeviceError,
    NoDeviceError,
    RenderCanceled,
    RenderTimeout,
    RenderWorkerCrashed,
    TesseraError,
)
from ..progressive import is_progressive, render_progressive
from ..scene import parse_scene
from ..scene.model import Scene
from ..scene.prepared import PreparedScene
from .events import EventHub
from .pending import PendingScenes
from .results import ResultStore, frame_digest
from .store import BaseJobStore, JobRecord, is_storage_fault

log = logging.getLogger("tessera.jobs")


class Engine(Protocol):
    """What the service needs of ``tessera.engine.Engine``."""

    def render(self, scene: Scene | PreparedScene, **kwargs: Any) -> Any: ...  # -> RenderResult

    def devices(self) -> list[dict]: ...


Encoder = Callable[..., bytes]  # (linear image, format, encoding, stats[, scene=, passes=])
RenderObserver = Callable[[str, str, dict | None], None]  # (kind, status, stats)


class EngineSlot:
    """The engine, opened in the background at start-up; users wait for it."""

    def __init__(self) -> None:
        self._ready = threading.Event()
        self.engine: Engine | None = None
        self.error: str | None = None

    def set(self, engine: Engine) -> None:
        """The engine is open."""
        self.engine = engine
        self._ready.set()

    def fail(self, error: str) -> None:
        """Opening the engine failed (no device): renders answer 503."""
        self.error = error
        self._ready.set()

    @property
    def ready(self) -> bool:
        """True once opening finished (successfully or not)."""
        return self._ready.is_set()

    def wait(self, timeout: float | None = None) -> Engine | None:
        """The engine, once open; None on timeout or failure."""
        self._ready.wait(timeout)
        return self.engine


@dataclass(eq=False)
class RunningJob:
    """A job being rendered: its cancel switch, its partial image, its progress."""

    record: JobRecord
    cancel: threading.Event = field(default_factory=threading.Event)
    shutdown: bool = False  # canceled because the server stops: re-queue, don't cancel
    requested: bool = False  # a cancel or a stop asked for (the engine sets cancel on a timeout)
    lost: bool = False  # the lease went to another server: stop, record nothing
    image: np.ndarray | None = None
    tiles_done: int = 0
    tiles_total: int = 0
    passes: int = 0  # progressive jobs: passes finished
    render_passes: dict = field(default_factory=dict)  # image.passes, by name (tessera/passes.py)
    last_write: float = 0.0
    last_event: float = 0.0  # the last progress webhook event (monotonic)
    lock: threading.Lock = field(default_factory=threading.Lock)


class JobRunner:
    """Worker threads that take queued jobs from the store and render them."""

    def __init__(
        self,
        *,
        store: BaseJobStore,
        results: ResultStore,
        engines: EngineSlot,
        hub: EventHub,
        encode: Encoder,
        max_running: int,
        max_attempts: int,
        progress_interval_s: float,
        tile_size: int | None = None,
        texture_dir: Path | None = None,
        observe: RenderObserver | None = None,
        time_limit_s: float | None = None,
        storage_retry_s: float = 2.0,
        on_storage: Callable[[str | None], None] | None = None,
        pending: PendingScenes | None = None,
    ):
        self.store = store
        self.results = results
        self.engines = engines
        self.hub = hub
        self.encode = encode
        self.max_running = max_running
        self.max_attempts = max_attempts
        self.progress_interval_s = progress_interval_s
        self.tile_size = tile_size
        self.texture_dir = texture_dir
        self.observe = observe
        self.time_limit_s = time_limit_s
        self.storage_retry_s = storage_retry_s
        self.on_storage = on_storage
        # scenes prepared at submit (model, decoded assets), taken when their job runs
        self.pending = pending if pending is not None else PendingScenes()
        self._wake = threading.Condition()
        self._stopping = False
        self._threads: list[threading.Thread] = []
        self._running: dict[str, RunningJob] = {}
        self._running_lock = threading.Lock()
        self._active = 0  # jobs claimed and not finished (under _wake)
        self._exclusive = False  # a job suspected of a crash runs: nothing else starts
        self._lease_stop = threading.Event()
        self.progress_event_s = 5.0  # least time between two progress webhooks of a job

    # ------------------------------------------------------------ control

    def start(self) -> None:
        """Start the worker threads and the lease thread."""
        self.store.on_settle = self._settled  # jobs waiting for others moved on
        for i in range(self.max_running):
            t = threading.Thread(target=self._worker, name=f"tessera-job-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        t = threading.Thread(target=self._lease_loop, name="tessera-job-leases", daemon=True)
        t.start()
        self._threads.append(t)

    def wake(self) -> None:
        """A job was queued: let an idle worker look."""
        with self._wake:
            self._wake.notify_all()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop taking jobs; stop running ones between tiles and put them back in the queue."""
        with self._wake:
            self._stopping = True
            self._wake.notify_all()
        self._lease_stop.set()
        with self._running_lock:
            for rj in self._running.values():
                rj.shutdown = True
                rj.requested = True
                rj.cancel.set()
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))

    def cancel(self, job_id: str) -> bool:
        """Stop a running job (the store already says 'canceled'); False if not running here."""
        with self._running_lock:
            rj = self._running.get(job_id)
        if rj is None:
            return False
        rj.requested = True
        rj.cancel.set()
        return True

    def partial(self, job_id: str) -> tuple[np.ndarray, int, int] | None:
        """A copy of a running job's image so far, with tiles done and total."""
        with self._running_lock:
            rj = self._running.get(job_id)
        if rj is None:
            return None
        with rj.lock:
            if rj.image is None:
                return None
            return rj.image.copy(), rj.tiles_done, rj.tiles_total

    def passes(self, job_id: str) -> int:
        """Passes a running progressive job has finished (0: none, or not progressive)."""
        with self._running_lock:
            rj = self._running.get(job_id)
        return 0 if rj is None else rj.passes

    # ------------------------------------------------------------ leases

    def _lease_loop(self) -> None:
        period = max(0.2, self.store.lease_s / 3)
        while not self._lease_stop.wait(period):  # its own clock: wake() is for workers
            try:
                self.renew_leases()
                self.reap()
            except Exception as e:  # noqa: BLE001 - the store is away: try again next period
                log.warning("job leases not renewed: %s", e)

    def renew_leases(self) -> None:
        """Renew this server's leases; stop the jobs it no longer holds."""
        with self._running_lock:
            running = dict(self._running)
        if not running:
            return
        kept = self.store.renew(running)
        for job_id, rj in running.items():
            if job_id in kept or rj.cancel.is_set():
                continue
            rec = self.store.get(job_id)
            if rec is None or (rec.status == "running" and rec.lease_owner == self.store.server_id):
                continue  # finished between the two reads
            if rec.status == "canceled":  # canceled on another server
                self.cancel(job_id)
            elif not rec.final:
                log.warning(
                    "job %s: lease lost (not renewed in time); another server runs it", job_id
                )
                rj.lost = True
                rj.requested = True
                rj.cancel.set()

    def reap(self) -> None:
        """Queue again the jobs whose server stopped renewing their leases."""
        requeued, failed = self.store.reap(self.max_attempts)
        if requeued or failed:
            log.warning(
                "leases ran out (a server stopped): %d job(s) re-queued, %d failed",
                len(requeued),
                len(failed),
            )
        for job_id in failed:
            self._publish_final(job_id)
        if requeued:
            self.wake()

    # ------------------------------------------------------------ workers

    def _worker(self) -> None:
        while True:
            with self._wake:
                if self._stopping:
                    return
            engine = self.engines.wait(timeout=1.0)
            if engine is None:
                if self.engines.ready:  # opening failed: jobs wait for a restart
                    with self._wake:
                        self._wake.wait(5.0)
                continue
            with self._wake:
                if self._stopping:
                    return
                if self._exclusive:
                    self._wake.wait(1.0)
                    continue
                try:
                    # a job that was running when the server died runs alone, so that
                    # if it kills the process again it takes no other job with it
                    job = self.store.claim_next(allow_suspect=self._active == 0)
                except Exception as e:  # noqa: BLE001 - a full disk: wait, do not die
                    log.warning("cannot claim a job: %s", e)
                    self._wake.wait(self.storage_retry_s)
                    continue
                if job is None:
                    self._wake.wait(1.0)
                    continue
                self._active += 1
                suspect = self.store.suspect(job)
                if suspect:
                    self._exclusive = True
                    log.warning(
                        "job %s was running at %d unclean stop(s): it runs alone",
                        job.id,
                        job.crashes,
                    )
            try:
                self._run(engine, job)
            except Exception as e:  # never let a worker die; the job is marked failed
                log.exception("job %s crashed the runner", job.id)
                try:
                    self.store.finish(
                        job.id,
                        "failed",
                        error=f"internal error in the job runner: {type(e).__name__}",
                    )
                    self._publish_final(job.id)
                except Exception:  # noqa: BLE001 - the store is failing: recover() at start
                    log.exception("job %s: could not record the failure", job.id)
            finally:
                with self._wake:
                    self._active -= 1
                    if suspect:
                        self._exclusive = False
                    self._wake.notify_all()

    def _settled(self, released: list[str], failed: list[str]) -> None:
        """Waiting jobs were queued (their ``after`` jobs are done) or failed (one of
        them failed): wake the workers, tell the streams."""
        for job_id in failed:
            self.pending.discard(job_id)
            self._publish_final(job_id)
        if released:
            self.wake()

    def _publish_final(self, job_id: str) -> None:
        rec = self.store.get(job_id)
        if rec is not None:
            self.hub.publish(job_id, "done" if rec.final else "status", rec.as_api())

    def _run(self, engine: Engine, job: JobRecord) -> None:
        rj = RunningJob(job)
        with self._running_lock:
            self._running[job.id] = rj
        try:
            self.hub.publish(job.id, "status", job.as_api())
            self._render(engine, rj)
        finally:
            with self._running_lock:
                self._running.pop(job.id, None)
            self._publish_final(job.id)

    def _on_tile(self, rj: RunningJob, tr: Any) -> None:
        """Engine callback (any render thread): partial image, SSE event, throttled progress."""
        t = tr.tile
        with rj.lock:
            if rj.image is not None:
                rj.image[t.y : t.y + t.h, t.x : t.x + t.w] = tr.pixels
            rj.tiles_done = max(rj.tiles_done, tr.tiles_done)
            rj.tiles_total = tr.tiles_total
            now = time.monotonic()
            write = now - rj.last_write >= self.progress_interval_s
            if write:
                rj.last_write = now
            notify = rj.record.notify
            progress_event = (
                bool(notify)
                and "progress" in notify.get("events", ())
                and now - rj.last_event >= self.progress_event_s
            )
            if progress_event:
                rj.last_event = now
            done, total = rj.tiles_done, rj.tiles_total
        self.hub.publish(
            rj.record.id,
            "tile",
            {
                "x": t.x,
                "y": t.y,
                "w": t.w,
                "h": t.h,
                "tiles_done": done,
                "tiles_total": total,
                "device": tr.device,
            },
        )
        if write:
            try:
                self.store.update_progress(rj.record.id, done, total)
            except Exception as e:  # noqa: BLE001 - a full disk must not stop the render
                log.warning("job %s: progress not recorded: %s", rj.record.id, e)
        if progress_event:
            try:
                self.store.add_progress_event(rj.record.id, done, total)
            except Exception as e:  # noqa: BLE001 - nor a webhook
                log.warning("job %s: progress event not recorded: %s", rj.record.id, e)

    def _on_pass(self, rj: RunningJob, progress: Any, metric: str, target: float | None) -> None:
        """Progressive jobs, after each pass: the partial image is this pass's, a ``pass``
        event."""
        with rj.lock:
            if progress.image is not None:
                rj.image = progress.image
            rj.passes = progress.passes
        self.hub.publish(rj.record.id, "pass", progress.as_event(metric, target))

    def _prepared(self, job: JobRecord) -> PreparedScene:
        """The job's scene as accepted at submit when it is still held (the same canonical
        JSON), else prepared again from the stored JSON (assets loaded by the render)."""
        held = self.pending.take(job.id)
        if held is not None and held.canonical == job.scene_json:
            return held
        scene = parse_scene(job.scene_json)
        return PreparedScene(
            job.scene_json, job.scene_hash, job.width, job.height, scene.image.encoding, scene=scene
        )

    def _render_scene(
        self, engine: Engine, rj: RunningJob, prepared: PreparedScene
    ) -> tuple[np.ndarray, dict]:
        """(linear image, stats) of one render: the engine's, or progressive passes."""
        texture_dir = str(self.texture_dir) if self.texture_dir else None
        scene = prepared.model()
        if is_progressive(scene):
            q = scene.image.quality
            metric, target = (q.metric, q.target) if q is not None else ("rmse", None)
            result = render_progressive(
                engine,
                prepared,
                tile_size=self.tile_size,
                cancel=rj.cancel,
                priority=rj.record.priority,
                timeout=self.time_limit_s,
                texture_dir=texture_dir,
                on_pass=lambda p: self._on_pass(rj, p, metric, target),
                on_tile=lambda tr: self._on_tile(rj, tr),
            )
            return result.image, result.stats
        result = engine.render(
            prepared,
            tile_size=self.tile_size,
            on_tile=lambda tr: self._on_tile(rj, tr),
            cancel=rj.cancel,
            options=None,
            priority=rj.record.priority,
            timeout=self.time_limit_s,
            texture_dir=texture_dir,
        )
        rj.render_passes = result.passes
        return result.image, result.stats.as_dict()

    def _render(self, engine: Engine, rj: RunningJob) -> None:
        job = rj.record
        try:
            prepared = self._prepared(job)
        except TesseraError as e:
            self.store.finish(job.id, "failed", error=str(e))
            return
        # the whole job is admitted to the memory budget (tessera.memory): its render and
        # the encoding of its result, released once the result is stored or the job ends
        # (the engine sees this thread's reservation and does not count it twice)
        budget = getattr(engine, "memory", None)
        with contextlib.ExitStack() as admitted:
            try:
                admitted.enter_context(
                    memory.admit(budget, prepared, wait_s=self.time_limit_s, cancel=rj.cancel)
                )
            except RenderCanceled:
                self._stopped(rj)
                return
            except TesseraError as e:  # larger than the budget, or no room in the time limit
                self.store.finish(job.id, "failed", error=str(e))
                self._observe("failed", None)
                return
            self._render_admitted(engine, rj, prepared)

    def _render_admitted(self, engine: Engine, rj: RunningJob, prepared: PreparedScene) -> None:
        job = rj.record
        if job.frames is not None:
            self._render_frames(engine, rj, prepared)
            return
        scene = prepared.model()
        rj.image = np.zeros((job.height, job.width, 3), dtype=np.float32)
        t0 = time.monotonic()
        try:
            image, stats = self._render_scene(engine, rj, prepared)
        except RenderCanceled:
            self._stopped(rj)
            return
        except RenderWorkerCrashed as e:  # the scene took its worker down: no second try
            log.error("job %s: %s", job.id, e)
            self.store.finish(job.id, "failed", error=f"render crashed: {e}")
            self._observe("failed", None)
            return
        except (DeviceError, NoDeviceError) as e:
            if rj.cancel.is_set():
                self._stopped(rj)
            elif job.attempts < self.max_attempts:
                log.warning("job %s: device error, re-queued: %s", job.id, e)
                self.store.requeue(job.id, error=f"retrying after a device error: {e}")
                self.wake()
            else:
                self.store.finish(job.id, "failed", error=f"device error: {e}")
                self._observe("failed", None)
            return
        except RenderTimeout:
            if rj.requested:
                self._stopped(rj)
                return
            self.store.finish(
                job.id,
                "failed",
                error=f"time limit: the render took longer than this server's job limit of "
                f"{self.time_limit_s:g} s (jobs.time_limit_s)",
            )
            self._observe("failed", None)
            return
        except TesseraError as e:
            self.store.finish(job.id, "failed", error=str(e))
            self._observe("failed", None)
            return
        except Exception as e:
            log.exception("job %s failed", job.id)
            self.store.finish(job.id, "failed", error=f"internal error: {type(e).__name__}: {e}")
            self._observe("failed", None)
            return
        if rj.cancel.is_set() or not self._still_running(job.id):
            # canceled after the last tile (the API marks the store before it sets the
            # switch): the request wins, and the canceled job's result is not stored
            self._stopped(rj)
            return
        stats.setdefault("wall_seconds", time.monotonic() - t0)
        stats.setdefault("max_depth", scene.image.max_depth)  # for the file's metadata
        if rj.render_passes:  # image.passes: a float format keeps them all in the file
            data = self.encode(
                image,
                job.format,
                scene.image.encoding,
                stats,
                scene=scene,
                passes=rj.render_passes,
            )
        else:
            data = self.encode(image, job.format, scene.image.encoding, stats)
        with rj.lock:
            rj.image = np.asarray(image, dtype=np.float32)
        total = stats.get("tiles") or rj.tiles_total
        self._store_result(rj, data, image, stats, total)

    def _store_result(
        self, rj: RunningJob, data: bytes, image: np.ndarray, stats: dict, total: int
    ) -> None:
        """Write the result and mark the job done; while the disk refuses (full, read-only)
        keep the image and try again every ``storage_retry_s`` (the job stays running, a
        stop re-queues it), so space coming back finishes the job instead of failing it."""
        job = rj.record
        failing = False
        while True:
            try:
                rel, digest = self.results.write_job_result(
                    job.scene_hash, job.format, data, image, stats, owner=job.owner
                )
                finished = self.store.finish(
                    job.id,
                    "done",
                    stats=stats,
                    result_path=rel,
                    tiles_done=total,
                    tiles_total=total,
                    result_sha256=digest,
                )
            except Exception as e:
                if not is_storage_fault(e):
                    raise
                if not failing:
                    log.warning("job %s: result not stored (%s); retrying", job.id, e)
                    failing = True
                self._storage(f"results cannot be written: {e}")
                with self._wake:
                    stopping = self._stopping
                if stopping or rj.cancel.wait(self.storage_retry_s):
                    try:
                        self._stopped(rj)
                    except Exception as e2:  # noqa: BLE001 - recover() re-queues it at start
                        log.warning("job %s: could not record the stop: %s", job.id, e2)
                    return
                continue
            if failing:
                log.info("job %s: result stored after the disk recovered", job.id)
                self._storage(None)
            if not finished and rj.lost:
                return  # another server took the job over: it records the result
            if not finished:  # canceled while the result was written: not done
                log.info("job %s: canceled while its result was stored", job.id)
                self._observe("canceled", None)
                return
            self._observe("done", stats)
            return

    # ------------------------------------------------------------ sequence jobs

    def _render_frames(self, engine: Engine, rj: RunningJob, prepared: PreparedScene) -> None:
        """A sequence job (``frames``): its chunks in order, each through
        ``tessera.sequence.render_sequence`` (the scene's assets read once per chunk, each
        frame's host compile overlapped with the render before it), every frame's result
        stored and recorded as it is done, so a re-queued or recovered job resumes at its
        first frame not done. A device error retries the chunk (its attempts, kept per
        frame, up to ``max_attempts``) by putting the job back in the queue; any other
        error fails the job, naming the frame. ``jobs.time_limit_s`` bounds each frame."""
        from ..sequence import render_sequence

        job = rj.record
        chunk = int(job.frames["chunk"])
        rows = self.store.frames(job.id)
        total = len(rows)
        texture_dir = str(self.texture_dir) if self.texture_dir else None
        encoding = prepared.model().image.encoding
        t0 = time.monotonic()
        for start in range(0, total, chunk):
            todo = [r.frame for r in rows[start : start + chunk] if r.status != "done"]
            if not todo:
                continue
            if rj.cancel.is_set():
                self._stopped(rj)
                return
            attempts = self.store.start_frames(job.id, todo)
            if attempts is None:  # canceled (here or elsewhere) or taken over
                self._stopped(rj)
                return
            at = 0  # the frame being rendered: todo[at]
            try:
                for fr in render_sequence(
                    engine,
                    prepared,
                    todo,
                    texture_dir=texture_dir,
                    tile_size=self.tile_size,
                    cancel=rj.cancel,
                    timeout=self.time_limit_s,
                ):
                    if not self._store_frame(rj, fr, encoding, total):
                        return
                    at += 1
            except RenderCanceled:
                self._stopped(rj)
                return
            except (DeviceError, NoDeviceError) as e:
                if rj.cancel.is_set():
                    self._stopped(rj)
                elif attempts < self.max_attempts:
                    log.warning(
                        "job %s: device error on frame %d, re-queued: %s", job.id, todo[at], e
                    )
                    self.store.requeue(
                        job.id, error=f"retrying frame {todo[at]} after a device error: {e}"
                    )
                    self.wake()
                else:
                    self._fail_frame(
                        rj, todo[at], f"device error ({attempts} attempts of its chunk): {e}"
                    )
                return
            except RenderTimeout:
                if rj.requested:
                    self._stopped(rj)
                    return
                self._fail_frame(
                    rj,
                    todo[at],
                    f"time limit: the frame took longer than this server's job limit of "
                    f"{self.time_limit_s:g} s (jobs.time_limit_s)",
                )
                return
            except RenderWorkerCrashed as e:  # the scene took its worker down: no second try
                self._fail_frame(rj, todo[at], f"render crashed: {e}")
                return
            except TesseraError as e:  # a frame's scene invalid (a smooth track overshoots)
                self._fail_frame(rj, todo[at], str(e))
                return
            except Exception as e:
                log.exception("job %s failed on frame %d", job.id, todo[at])
                self._fail_frame(rj, todo[at], f"internal error: {type(e).__name__}: {e}")
                return
        if rj.cancel.is_set() or not self._still_running(job.id):
            self._stopped(rj)
            return
        frames = self.store.frames(job.id)
        per_frame = [f.stats or {} for f in frames]
        stats = {
            "frames": total,
            "wall_seconds": time.monotonic() - t0,  # of this run (a resumed job: since then)
            "rays": sum(int(st.get("rays", 0)) for st in per_frame),
            "render_seconds": sum(float(st.get("render_seconds", 0.0)) for st in per_frame),
            "total_seconds": sum(float(st.get("total_seconds", 0.0)) for st in per_frame),
        }
        if self.store.finish(job.id, "done", stats=stats, tiles_done=total, tiles_total=total):
            self._observe("done", stats)
        elif not rj.lost:
            self._observe("canceled", None)

    def _store_frame(self, rj: RunningJob, fr: Any, encoding: str, total: int) -> bool:
        """One rendered frame: its result written (retried while the disk refuses, as a
        job's is), recorded, announced (a ``frame`` event). False when the job stopped."""
        job = rj.record
        stats = fr.result.stats.as_dict()
        stats["frame"] = fr.frame
        stats.setdefault("max_depth", fr.scene.image.max_depth)
        if fr.result.passes:
            data = self.encode(
                fr.result.image,
                job.format,
                encoding,
                stats,
                scene=fr.scene,
                passes=fr.result.passes,
            )
        else:
            data = self.encode(fr.result.image, job.format, encoding, stats)
        digest = frame_digest(job.scene_hash, fr.frame)
        failing = False
        while True:
            try:
                rel, sha = self.results.write_job_result(
                    digest, job.format, data, fr.result.image, stats, owner=job.owner
                )
                recorded = self.store.finish_frame(
                    job.id, fr.frame, "done", stats=stats, result_path=rel, result_sha256=sha
                )
                break
            except Exception as e:
                if not is_storage_fault(e):
                    raise
                if not failing:
                    log.warning("job %s: frame %d not stored (%s); retrying", job.id, fr.frame, e)
                    failing = True
                self._storage(f"results cannot be written: {e}")
                with self._wake:
                    stopping = self._stopping
                if stopping or rj.cancel.wait(self.storage_retry_s):
                    self._stopped(rj)
                    return False
        if failing:
            self._storage(None)
        if not recorded:  # canceled, or another server holds the job now
            self._stopped(rj)
            return False
        done = self.store.get(job.id)
        frames_done = done.tiles_done if done is not None else 0
        self.hub.publish(
            job.id,
            "frame",
            {"frame": fr.frame, "frames_done": frames_done, "frames_total": total},
        )
        return True

    def _fail_frame(self, rj: RunningJob, frame: int, why: str) -> None:
        """A frame failed for good: it and its job are failed, the error naming it."""
        job = rj.record
        log.error("job %s: frame %d failed: %s", job.id, frame, why)
        self.store.finish_frame(job.id, frame, "failed", error=why)
        self.store.finish(job.id, "failed", error=f"frame {frame}: {why}")
        self._observe("failed", None)

    def _still_running(self, job_id: str) -> bool:
        rec = self.store.get(job_id)
        return (
            rec is not None and rec.status == "running" and rec.lease_owner == self.store.server_id
        )

    def _storage(self, problem: str | None) -> None:
        if self.on_storage is not None:
            try:
                self.on_storage(problem)
            except Exception:  # noqa: BLE001
                log.exception("storage observer failed")

    def _stopped(self, rj: RunningJob) -> None:
        """The render stopped on its cancel switch: re-queue (shutdown) or confirm canceled;
        nothing when another server holds the job now."""
        if rj.lost:
            return
        if rj.shutdown:
            self.store.requeue(rj.record.id)
        else:
            self.store.finish(rj.record.id, "canceled", error="canceled by request")
            self._observe("canceled", None)

    def _observe(self, status: str, stats: dict | None) -> None:
        if self.observe is not None:
            try:
                self.observe("job", status, stats)
            except Exception:
                log.exception("metrics observer failed")
