"""The tile scheduler behind a small interface: submit a frame's tiles, receive each tile
as it lands, cancel. ``LocalScheduler`` runs one worker thread per local OpenCL device,
all pulling from one shared, lock-guarded repository (dynamic load balancing: a fast
device simply takes more tiles). Tiles of concurrent frames interleave by frame priority,
then submission order. A device that fails is taken out of service and its tile re-queued
for the others; a frame fails only when no device is left.

A cluster backend (Ray) implements the same ``Scheduler`` protocol.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..errors import DeviceError, NoDeviceError, RenderCanceled
from ..scene.compile import CompiledScene
from .tiles import Tile, TileResult

log = logging.getLogger("tessera.schedule")


@dataclass
class WorkItem:
    """One unit of work: a rectangle of the image, or a slice of a pixel list."""

    tile: Tile
    pixel_ids: np.ndarray | None = None  # adaptive refinement: pixel ids of this chunk


@dataclass
class Frame:
    """A set of work items of one compiled scene, with its progress and result."""

    scene: CompiledScene
    items: list[WorkItem]
    samples: int
    tile_size: int
    priority: int = 0
    on_tile: Callable[[TileResult], None] | None = None
    cancel_event: threading.Event = field(default_factory=threading.Event)
    # filled in by the scheduler
    seq: int = 0
    done: int = 0
    rays: int = 0
    results: dict[int, tuple[np.ndarray, str]] = field(default_factory=dict)
    error: BaseException | None = None
    finished: threading.Event = field(default_factory=threading.Event)
    first_start: float | None = None
    last_end: float | None = None
    per_device: dict[str, int] = field(default_factory=dict)

    def cancel(self) -> None:
        self.cancel_event.set()

    def wait(self, timeout: float | None = None) -> None:
        """Block until every item is done; raises the frame's error (or RenderCanceled)."""
        while not self.finished.wait(0.05 if timeout is None else min(timeout, 0.05)):
            if self.cancel_event.is_set():
                break
            if timeout is not None:
                timeout -= 0.05
                if timeout <= 0:
                    raise TimeoutError("frame did not finish in time")
        if self.error is not None:
            raise self.error
        if self.cancel_event.is_set() and self.done < len(self.items):
            raise RenderCanceled("render canceled")


class Scheduler(Protocol):
    """What the engine needs from a tile backend."""

    def submit(self, frame: Frame) -> Frame: ...

    def devices(self) -> list[dict]: ...

    def close(self) -> None: ...


class LocalScheduler:
    """Workers over local ``DeviceRunner``s pulling from one priority queue of tiles."""

    def __init__(self, runners: list) -> None:
        self.runners = runners
        self._heap: list[tuple[int, int, int, Frame]] = []
        self._cv = threading.Condition()
        self._seq = itertools.count()
        self._closed = False
        self._threads = [
            threading.Thread(target=self._worker, args=(r,), name=f"tessera-dev{r.info.index}", daemon=True)
            for r in runners
        ]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ interface
    def submit(self, frame: Frame) -> Frame:
        with self._cv:
            if not any(r.healthy for r in self.runners):
                frame.error = NoDeviceError("no healthy OpenCL device left")
                frame.finished.set()
                return frame
            frame.seq = next(self._seq)
            if not frame.items:
                frame.finished.set()
            for i in range(len(frame.items)):
                heapq.heappush(self._heap, (-frame.priority, frame.seq, i, frame))
            self._cv.notify_all()
        return frame

    def devices(self) -> list[dict]:
        out = []
        for r in self.runners:
            c = r.counters
            out.append({
                "id": r.info.index, "name": r.info.name, "type": r.info.type,
                "platform": r.info.platform, "compute_units": r.info.compute_units,
                "fp64": r.info.fp64, "healthy": r.healthy, "error": r.error,
                "tiles": c.tiles, "rays": c.rays, "busy_seconds": round(c.busy_seconds, 6),
                "failures": c.failures, "program_cache_hits": r.programs.hits,
                "program_cache_misses": r.programs.misses,
            })  # fmt: skip
        return out

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        for t in self._threads:
            t.join(timeout=5)

    # ------------------------------------------------------------------ workers
    def _next(self) -> tuple[int, Frame] | None:
        with self._cv:
            while True:
                if self._closed:
                    return None
                while self._heap:
                    _, _, i, frame = heapq.heappop(self._heap)
                    if frame.cancel_event.is_set() or frame.error is not None:
                        self._finish_if_drained(frame)
                        continue
                    return i, frame
                self._cv.wait()

    def _finish_if_drained(self, frame: Frame) -> None:
        if not any(f is frame for *_, f in self._heap):
            frame.finished.set()

    def _worker(self, runner) -> None:
        while runner.healthy:
            job = self._next()
            if job is None:
                return
            i, frame = job
            item = frame.items[i]
            t0 = time.perf_counter()
            try:
                if item.pixel_ids is not None:
                    pixels, rays = runner.render_pixels(frame.scene, item.pixel_ids, frame.samples)
                else:
                    t = item.tile
                    pixels, rays = runner.render_tile(frame.scene, t.x, t.y, t.w, t.h, frame.tile_size, frame.samples)
            except Exception as e:  # a device fault: take it out, re-run the tile elsewhere
                self._device_failed(runner, e, i, frame)
                return
            t1 = time.perf_counter()
            with runner.counters.lock:
                runner.counters.tiles += 1
                runner.counters.rays += rays
                runner.counters.busy_seconds += t1 - t0
            self._complete(frame, i, item, pixels, rays, runner.info.name, t0, t1)

    def _complete(self, frame, i, item, pixels, rays, device, t0, t1) -> None:
        with self._cv:
            if i in frame.results:
                return
            frame.results[i] = (pixels, device)
            frame.done += 1
            frame.rays += rays
            frame.per_device[device] = frame.per_device.get(device, 0) + 1
            frame.first_start = t0 if frame.first_start is None else min(frame.first_start, t0)
            frame.last_end = t1 if frame.last_end is None else max(frame.last_end, t1)
            done, total = frame.done, len(frame.items)
        if frame.on_tile is not None:
            try:
                frame.on_tile(TileResult(item.tile, pixels, device, t1 - t0, rays, done, total))
            except Exception:  # a listener's bug must not kill a device worker
                log.exception("on_tile callback failed")
        if done == total:
            frame.finished.set()

    def _device_failed(self, runner, exc: BaseException, i: int, frame: Frame) -> None:
        log.error("device %s failed, taking it out of service: %s", runner.info.name, exc)
        with self._cv:
            runner.healthy = False
            runner.error = str(exc)
            runner.counters.failures += 1
            if not isinstance(exc, DeviceError) and not _is_cl_error(exc):
                pass  # still treated as a device fault: the tile is re-run elsewhere
            heapq.heappush(self._heap, (-frame.priority, frame.seq, i, frame))
            if not any(r.healthy for r in self.runners):
                err = NoDeviceError(f"no healthy OpenCL device left (last error: {exc})")
                for *_, f in self._heap:
                    f.error = err
                    f.finished.set()
                self._heap.clear()
            self._cv.notify_all()


def _is_cl_error(exc: BaseException) -> bool:
    try:
        import pyopencl as cl
    except ImportError:  # pragma: no cover
        return False
    return isinstance(exc, cl.Error)
