"""The scheduler boundary: the engine hands a frame to a :class:`Scheduler`, which owns
the devices, the kernel variants, pre-warming, tile dispatch, retries and per-device
statistics. No caller touches a device.

* :class:`Frame` is plain data (compiled scene, samples, tile plan, priority): what a
  backend needs to render it, picklable, no events or callbacks.
* ``Scheduler.submit(frame, on_tile=..., cancel=...)`` returns a :class:`FrameHandle`:
  ``on_tile`` per tile as it lands, ``wait()`` for all of them, ``cancel()``.
* :class:`TileRunner` is what a scheduler drives per device: a local OpenCL device
  (``device.runner.DeviceRunner``) or a device on another node behind a Ray actor
  (``schedule.cluster.RemoteRunner``).

:class:`TileScheduler` is the one tile repository both backends share;
:class:`LocalScheduler` opens the local OpenCL devices and ``schedule.cluster.
RayScheduler`` the devices of a Ray cluster. Worker threads, one per device, pull from
one lock-guarded repository (dynamic load balancing: a fast device simply takes more
tiles; no static split):

* **Per-device tile sizes.** A frame is cut into *blocks* of the largest tile size among
  its devices, in the frame's order (centre-out by default). A device with a smaller tile
  size cuts the next block into tiles of its own size and takes them one by one; a device
  with the block size takes whole blocks. Sizes nest (``TilePolicy``), so every piece lies
  on the grid of the smallest size and progress counts those *grid tiles*.
* **Fair interleaving.** Frames of higher priority go first. Frames of equal priority
  share the devices: each pick goes to the frame that has been given the least work
  (pixels x samples, a virtual clock started at the current minimum when a frame
  arrives), so concurrent jobs progress together instead of first-come-first-served.
* **Faults.** A task (tile or chunk) whose launch raises goes back first in line for
  another device (the same one only when it has failed on every device in service). Its
  device is counted (``schedule.health``): one that has failed ``max_failures`` tasks
  within ``window_s`` is blocked for ``cooldown_s`` (``devices()`` shows it blocked,
  until when and why), then gets work again on probation (a success clears its count, a
  failure blocks it again). A device whose build fails is blocked the same way at once.
  ``TileRunner.recover`` is still asked first (a Ray actor is restarted there). A frame fails only when no device is left (``NoDeviceError``), or when
  one tile has failed on ``max_attempts`` devices (a tile that kills every device it
  touches should not take the whole machine down).
* **Cancellation.** A canceled frame hands out no further tiles on any device; tiles
  already running finish (a kernel launch is not interruptible) and are dropped. ``wait``
  returns at once.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..device.info import DeviceCounters, DeviceInfo
from ..errors import DeviceError, NoDeviceError, RenderCanceled
from ..scene.compile import CompiledScene, KernelFeatures
from .health import DeviceHealth, HealthPolicy
from .tiles import Tile, TilePolicy, TileResult, cells, nested_sizes, split_tiles, subdivide

log = logging.getLogger("tessera.schedule")

WAIT_POLL_S = 0.02  # how often ``FrameHandle.wait`` looks at an external cancel event
MAX_ATTEMPTS = 3  # devices one tile may fail on before its frame fails
WORKERS_PER_DEVICE = 1  # worker threads (tiles in flight) per device


@dataclass
class WorkItem:
    """One unit of work: a rectangle of the image, or a slice of a pixel list."""

    tile: Tile
    pixel_ids: np.ndarray | None = None  # adaptive refinement: pixel ids of this chunk
    nominal: int = 0  # the tile size this rectangle was cut at (0 for a pixel list)
    attempts: int = 0  # times it failed
    failed_on: set[int] = dataclasses.field(default_factory=set)  # devices (indexes) it failed on

    @property
    def pixels(self) -> int:
        """Pixels this item renders."""
        return len(self.pixel_ids) if self.pixel_ids is not None else self.tile.pixels


@dataclass
class Frame:
    """What to render, backend-neutral plain data: an image of ``scene`` (cut into tiles
    by the scheduler) or, with ``pixel_ids``, a list of its pixels (cut into
    ``chunk``-sized items).

    ``tile_size`` is an explicit override: every device uses that edge. ``None`` (the
    normal case) lets each device take its own size from the scheduler's
    :class:`TilePolicy`. The image does not depend on either."""

    scene: CompiledScene
    samples: int
    tile_size: int | None = None
    order: str = "centre"
    pixel_ids: np.ndarray | None = None
    chunk: int = 4096
    priority: int = 0


TileCallback = Callable[[TileResult], None]


class FrameHandle:
    """A submitted frame: its results as they land, its progress and its outcome.

    Backends call :meth:`land` once per finished item and :meth:`fail` on a fatal
    error; ``land`` serialises the frame's ``on_tile`` calls, so ``tiles_done`` grows
    in callback order and ``wait`` returns only after the last callback. ``cancel`` is
    the caller's event (a job's cancel button): setting it stops the frame.
    """

    def __init__(
        self,
        frame: Frame,
        tiles_total: int,
        tile_size: int = 0,
        *,
        on_tile: TileCallback | None = None,
        cancel: threading.Event | None = None,
    ) -> None:
        self.frame = frame
        self.on_tile = on_tile
        self.cancel_event = cancel if cancel is not None else threading.Event()
        self.tiles_total = tiles_total
        self.tile_size = tile_size  # the grid tile that progress counts
        self.tiles_done = 0
        self.results: list[TileResult] = []
        self.error: BaseException | None = None
        self.finished = threading.Event()
        self.first_start: float | None = None
        self.last_end: float | None = None
        self.rays = 0
        self.kernel_seconds = 0.0
        self.requeued = 0  # items re-run after a device fault
        self.tiles_per_device: dict[str, int] = {}
        self.seconds_per_device: dict[str, float] = {}
        self.tile_sizes: dict[str, int] = {}
        self._lock = threading.Lock()
        if tiles_total == 0:
            self.finished.set()

    @property
    def canceled(self) -> bool:
        """The frame was canceled (its remaining tiles are not rendered)."""
        return self.cancel_event.is_set()

    def cancel(self) -> None:
        """Cancel: no further tiles start; ``wait`` raises ``RenderCanceled``."""
        self.cancel_event.set()

    def land(
        self,
        item: WorkItem,
        pixels: np.ndarray,
        device: str,
        t0: float,
        t1: float,
        rays: int,
        grid_tiles: int,
        kernel_seconds: float | None = None,
    ) -> None:
        """Record a finished item and report it (``on_tile``). Ignored once canceled or
        failed."""
        with self._lock:
            if self.finished.is_set() or self.canceled:
                return
            self.tiles_done += grid_tiles
            self.rays += rays
            if kernel_seconds:
                self.kernel_seconds += kernel_seconds
            self.tiles_per_device[device] = self.tiles_per_device.get(device, 0) + 1
            self.seconds_per_device[device] = self.seconds_per_device.get(device, 0.0) + (t1 - t0)
            self.first_start = t0 if self.first_start is None else min(self.first_start, t0)
            self.last_end = t1 if self.last_end is None else max(self.last_end, t1)
            passes = None
            if pixels.shape[-1] > 3:  # a passes variant: colour, then its passes channels
                pixels, passes = pixels[..., :3], pixels[..., 3:]
            result = TileResult(
                item.tile,
                pixels,
                device,
                t1 - t0,
                rays,
                self.tiles_done,
                self.tiles_total,
                item.pixel_ids,
                kernel_seconds,
                passes,
            )
            self.results.append(result)
            if self.on_tile is not None:
                try:
                    self.on_tile(result)
                except Exception:  # a listener's bug must not kill a device worker
                    log.exception("on_tile callback failed")
            if self.tiles_done >= self.tiles_total:
                self.finished.set()

    def fail(self, error: BaseException) -> None:
        """End the frame with ``error`` (the first error wins)."""
        with self._lock:
            if not self.finished.is_set():
                self.error = error
                self.finished.set()

    def wait(self, timeout: float | None = None) -> list[TileResult]:
        """Block until every item has landed; returns the results (landing order).

        Raises the frame's error, ``RenderCanceled`` once canceled (at once: tiles still
        running are dropped) or ``TimeoutError``."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self.canceled and not self.finished.is_set():
                raise RenderCanceled("render canceled")
            wait = WAIT_POLL_S
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError("frame did not finish in time")
                wait = min(wait, left)
            if self.finished.wait(wait):
                break
        if self.error is not None:
            raise self.error
        if self.tiles_done < self.tiles_total:  # pragma: no cover - finished implies done
            raise RenderCanceled("render canceled")
        return self.results


class TileRunner(Protocol):
    """One device as a scheduler drives it: a local OpenCL device (``DeviceRunner``) or a
    device behind a Ray actor on another node (``cluster.RemoteRunner``).

    Each worker thread of the scheduler calls ``render`` for its device; ``healthy`` and
    ``error`` are set by the scheduler when the device is taken out of service."""

    info: DeviceInfo
    healthy: bool
    error: str | None
    counters: DeviceCounters

    def ready(self, features: KernelFeatures) -> bool:
        """The variant is built (or saved on disk): using it would not compile."""
        ...

    def prepare(self, cs: CompiledScene, tile_size: int | None) -> str:
        """Build (or fetch) ``cs.features`` and, with a tile size, compile that launch
        shape; returns the cache level ("memory", "disk" or "miss")."""
        ...

    def prepare_in_background(self, cs: CompiledScene, tile_size: int) -> None:
        """``prepare`` without waiting (no-op while one is under way)."""
        ...

    def render(
        self, cs: CompiledScene, item: WorkItem, tile_size: int, samples: int
    ) -> tuple[np.ndarray, int, float | None]:
        """Render one item: (pixels, rays, kernel seconds or None when not measured)."""
        ...

    def recover(self, error: BaseException) -> bool:
        """After ``render`` raised: True when the device is usable again (its item is
        re-run elsewhere either way; the scheduler counts the failure either way and
        blocks a device that fails too often, ``schedule.health``). A Ray actor is
        restarted here."""
        ...

    def describe(self) -> dict:
        """Extra fields for ``devices()`` (node, program cache counters, ...)."""
        ...


class Scheduler(Protocol):
    """What the engine needs from a tile backend (``LocalScheduler``, ``RayScheduler``)."""

    def variant(self, cs: CompiledScene, *, stand_in: bool) -> tuple[CompiledScene, str | None]:
        """The kernel variant to render ``cs`` with now: ``cs`` itself, or with
        ``stand_in`` the generic variant while the specialised one builds in the background
        (then ``"generic"``; the image is the same)."""
        ...

    def prepare(self, frame: Frame) -> tuple[float, str]:
        """Build what ``frame`` needs on every device; (seconds, coldest cache level)."""
        ...

    def submit(
        self,
        frame: Frame,
        *,
        on_tile: TileCallback | None = None,
        cancel: threading.Event | None = None,
    ) -> FrameHandle:
        """Queue the frame's tiles (cut for the devices healthy now); returns its handle."""
        ...

    def cancel(self, handle: FrameHandle) -> None:
        """Stop the frame's remaining tiles on every device."""
        ...

    def prewarm(self, cs: CompiledScene) -> None:
        """Build the generic variants (``KernelFeatures.everything``) in the background."""
        ...

    def devices(self) -> list[dict]:
        """Each device: identity, health (and why not), tile size and counters."""
        ...

    def close(self) -> None:
        """Stop the workers; frames still queued fail with ``RenderCanceled``."""
        ...


class _FrameState:
    """The repository's view of one frame: its pending items and its share of the devices.

    Pending image work is ``blocks`` (whole tiles of the largest size, in frame order)
    and ``pieces`` (tiles already cut to a smaller size, per size, in frame order).
    Guarded by the scheduler's lock.
    """

    def __init__(self, handle: FrameHandle, seq: int, sizes: dict[int, int], vtime: float) -> None:
        self.handle = handle
        self.frame = handle.frame
        self.seq = seq
        self.sizes = sizes  # runner index -> tile size for this frame
        self.cell = handle.tile_size
        self.vtime = vtime  # work handed out so far (pixels x samples), for fairness
        self.blocks: deque[WorkItem] = deque()
        self.pieces: dict[int, deque[WorkItem]] = {}
        self.retries: deque[WorkItem] = deque()  # items that failed, for another device
        self.in_flight = 0
        self.dispatched = 0
        self._index = itertools.count()

    def pending(self, k: int | None = None, healthy: frozenset[int] = frozenset()) -> bool:
        """Items wait to be handed out (to device ``k`` when given, see :meth:`_retry_for`)."""
        if self.blocks or any(self.pieces.values()):
            return True
        if k is None:
            return bool(self.retries)
        return self._retry_for(k, healthy) is not None

    def _retry_for(self, k: int, healthy: frozenset[int]) -> int | None:
        """The position of the first failed item device ``k`` may take: one that has not
        failed on it, or one that has failed on every device in service (it has nowhere
        else to go: ``max_attempts`` ends it)."""
        for i, item in enumerate(self.retries):
            if k not in item.failed_on or healthy <= item.failed_on:
                return i
        return None

    def clear(self) -> None:
        """Drop every item not handed out."""
        self.blocks.clear()
        self.pieces.clear()
        self.retries.clear()

    def _cut(self, item: WorkItem, size: int) -> WorkItem:
        """Cut ``item`` into ``size`` tiles; keep all but the first for later."""
        cs = self.frame.scene
        parts = [
            WorkItem(
                Tile(-1, t.x, t.y, t.w, t.h),
                nominal=size,
                attempts=item.attempts,
                failed_on=set(item.failed_on),
            )
            for t in subdivide(item.tile, size, cs.width, cs.height, self.frame.order)
        ]
        q = self.pieces.setdefault(size, deque())
        q.extendleft(reversed(parts[1:]))  # before later ones: this block came first
        return parts[0]

    def take(self, size: int, k: int = -1, healthy: frozenset[int] = frozenset()) -> WorkItem:
        """The next item for device ``k``, whose tile size is ``size`` (``pending(k)``
        holds): a failed item first (one that failed on another device), then the
        frame's order."""
        q = self.pieces.get(size)
        i = self._retry_for(k, healthy) if self.retries else None
        if i is not None:
            item = self.retries[i]
            del self.retries[i]
            if item.pixel_ids is None and item.nominal > size:
                item = self._cut(item, size)  # the rest goes with the pieces
        elif q:
            item = q.popleft()
        elif self.blocks:
            item = self.blocks.popleft()
            if item.pixel_ids is None and item.nominal > size:
                item = self._cut(item, size)
        else:  # the frame's tail: another size's pieces
            sizes = [s for s, q in self.pieces.items() if q]
            smaller = [s for s in sizes if s <= size]
            s = max(smaller) if smaller else min(sizes)
            item = self.pieces[s].popleft()
            if item.nominal > size:
                item = self._cut(item, size)
        if item.pixel_ids is None:  # number the tiles of a frame in the order handed out
            t = item.tile
            item.tile = Tile(next(self._index), t.x, t.y, t.w, t.h)
        self.in_flight += 1
        self.dispatched += 1
        self.vtime += item.pixels * max(self.frame.samples, 1)
        return item

    def put_back(self, item: WorkItem, k: int) -> None:
        """A failed item goes back first in line, for a device it has not failed on."""
        item.failed_on.add(k)
        self.retries.append(item)


class TileScheduler:
    r"""Worker threads over :class:`TileRunner`\ s pulling from one shared tile repository:
    the dispatch, fairness, retries and statistics every backend shares.

    ``workers_per_device`` threads pull for each device (``DeviceRunner`` keeps kernels and
    output buffers per thread): with two, a device's next tile is enqueued while the host
    reads back and lands the last one (a remote device uses that to hide the round trip).
    One is the local default: on a shared 2-core PoCL host the gain did not stand out of
    the noise.
    """

    def __init__(
        self,
        runners: list[TileRunner],
        *,
        policy: TilePolicy | None = None,
        max_attempts: int = MAX_ATTEMPTS,
        workers_per_device: int = WORKERS_PER_DEVICE,
        health: HealthPolicy | None = None,
    ) -> None:
        self.runners: list[TileRunner] = []
        self.policy = policy or TilePolicy()
        self.max_attempts = max_attempts
        self.health = DeviceHealth(health)
        self._live: dict[int, int] = {}  # worker threads running per device index
        self._active: list[_FrameState] = []
        self._cv = threading.Condition()
        self._seq = itertools.count()
        self._closed = False
        self.workers_per_device = max(1, workers_per_device)
        self._threads: list[threading.Thread] = []
        for r in runners:
            self.add_runner(r)

    def add_runner(self, runner: TileRunner) -> None:
        """Put one more device to work (a node that joined a cluster): it takes tiles of
        frames queued from now on, and of the frames under way (at their grid size)."""
        with self._cv:
            k = len(self.runners)
            self.runners.append(runner)
            threads = self._worker_threads(k, runner)
            self._cv.notify_all()
        for t in threads:
            t.start()

    def _worker_threads(self, k: int, runner: TileRunner) -> list[threading.Thread]:
        """The worker threads of device ``k`` (under the lock; the caller starts them once
        it is released): on joining, and on coming back into service."""
        n = max(0, self.workers_per_device - self._live.get(k, 0))
        threads = [
            threading.Thread(
                target=self._worker,
                args=(k, runner),
                daemon=True,
                name=f"tessera-dev{runner.info.index}.{j}",
            )
            for j in range(n)
        ]
        self._live[k] = self._live.get(k, 0) + n
        self._threads += threads
        return threads

    # ------------------------------------------------------------------ interface
    def tile_size_for(self, runner: TileRunner, frame: Frame | None = None) -> int:
        """The tile edge ``runner`` renders ``frame`` with (the frame's override, else the
        policy's size for the device's type)."""
        if frame is not None and frame.tile_size:
            return frame.tile_size
        return self.policy.size_for(runner.info.type)

    def variant(
        self, cs: CompiledScene, *, stand_in: bool = True
    ) -> tuple[CompiledScene, str | None]:
        """The specialised variant when every device has it (built or on disk); else the
        generic variant when every device has that, while the specialised one builds in the
        background (the image is the same: see KernelFeatures.everything); else the
        specialised one (built by ``prepare``)."""
        runners = [r for r in self.runners if r.healthy]
        spec = cs.features
        if not stand_in or not runners or all(r.ready(spec) for r in runners):
            return cs, None
        generic = spec.generic()
        if generic != spec and all(r.ready(generic) for r in runners):
            for r in runners:
                r.prepare_in_background(cs, self.tile_size_for(r))
            return dataclasses.replace(cs, features=generic), "generic"
        return cs, None

    def prewarm(self, cs: CompiledScene) -> None:
        """Build the generic (all-features) variants of ``cs`` and their launch shapes in the
        background on every device, so a scene of a new kind renders at once with them while
        its specialised variant compiles."""
        for r in list(self.runners):
            for clamp in (False, True):
                feats = KernelFeatures.everything(
                    clamp_bounces=clamp, bvh_width=cs.features.bvh_width
                )
                generic = dataclasses.replace(cs, features=feats)
                r.prepare_in_background(generic, self.tile_size_for(r))

    def prepare(self, frame: Frame) -> tuple[float, str]:
        """Build the frame's program variant on every healthy device, in parallel, and
        compile the launch shape of each device's tile size, so tile timings are render
        time only. A device whose build fails is taken out of service; raises
        ``NoDeviceError`` when none is left. Returns (seconds, cache) where cache is the
        coldest of "miss", "disk", "memory"."""
        healthy = [r for r in self.runners if r.healthy]
        if not healthy:
            raise NoDeviceError(self._none_left_message())
        t0 = time.perf_counter()
        caches: list[str] = []
        scene_faults: list[BaseException] = []  # the scene's own: the devices stay in
        cs = frame.scene

        def one(r: TileRunner) -> None:
            tile = self.tile_size_for(r, frame) if frame.pixel_ids is None else None
            try:
                caches.append(r.prepare(cs, tile))
                return
            except Exception as e:  # noqa: BLE001 - the device may come back (a new worker)
                error: BaseException = e
            try:
                if r.recover(error):
                    if getattr(error, "fatal_to_frame", False):
                        # the scene alone was in flight when its worker died: its crash,
                        # not the device's fault (and not tried again into the next one)
                        scene_faults.append(error)
                        return
                    caches.append(r.prepare(cs, tile))
                    return
            except Exception as e:  # noqa: BLE001
                error = e
            self.device_failed(r, error, "build")  # a build or first-launch failure: out

        if len(healthy) == 1:
            one(healthy[0])
        else:
            with ThreadPoolExecutor(len(healthy), thread_name_prefix="tessera-build") as ex:
                list(ex.map(one, healthy))
        if scene_faults:
            raise scene_faults[0]
        if not any(r.healthy for r in self.runners):
            raise NoDeviceError(
                "kernel build failed on every device: "
                + "; ".join(f"{r.info.label}: {r.error}" for r in self.runners)
            )
        order = {"miss": 0, "disk": 1, "memory": 2}
        cache = min(caches, key=lambda c: order.get(c, 0)) if caches else "memory"
        return time.perf_counter() - t0, cache

    def submit(
        self,
        frame: Frame,
        *,
        on_tile: TileCallback | None = None,
        cancel: threading.Event | None = None,
    ) -> FrameHandle:
        """Queue the frame's tiles (cut for the devices healthy now); returns its handle."""
        with self._cv:
            closed = self._closed
            healthy = [(k, r) for k, r in enumerate(self.runners) if r.healthy]
            if not closed and healthy:
                return self._enqueue(frame, healthy, on_tile, cancel)
        refused = FrameHandle(frame, 1, on_tile=on_tile, cancel=cancel)
        refused.fail(
            RenderCanceled("the scheduler is closed")
            if closed
            else NoDeviceError(self._none_left_message())
        )
        return refused

    def _enqueue(
        self,
        frame: Frame,
        healthy: list[tuple[int, TileRunner]],
        on_tile: TileCallback | None,
        cancel: threading.Event | None,
    ) -> FrameHandle:
        """Cut ``frame`` into blocks for the ``healthy`` devices and queue it (under the lock)."""
        cs = frame.scene
        sizes = {k: self.tile_size_for(r, frame) for k, r in healthy}
        if not nested_sizes(sizes.values()):  # sizes that do not nest: all use the smallest
            sizes = dict.fromkeys(sizes, min(sizes.values()))
        cell, block = min(sizes.values()), max(sizes.values())
        if frame.pixel_ids is not None:
            ids = frame.pixel_ids
            step = max(frame.chunk, 1)
            items = [
                WorkItem(Tile(k, 0, 0, 0, 0), ids[s : s + step])
                for k, s in enumerate(range(0, len(ids), step))
            ]
            total = len(items)
        else:
            items = [
                WorkItem(t, nominal=block)
                for t in split_tiles(cs.width, cs.height, block, frame.order)
            ]
            total = math.ceil(cs.width / cell) * math.ceil(cs.height / cell)
        handle = FrameHandle(frame, total, cell, on_tile=on_tile, cancel=cancel)
        handle.tile_sizes = {self.runners[k].info.label: s for k, s in sizes.items()}
        if total == 0:
            return handle
        same = [f.vtime for f in self._active if f.frame.priority == frame.priority]
        fs = _FrameState(handle, next(self._seq), sizes, min(same, default=0.0))
        fs.blocks.extend(items)
        self._active.append(fs)
        self._cv.notify_all()
        return handle

    def cancel(self, handle: FrameHandle) -> None:
        """Stop the frame's remaining tiles on every device (running ones finish and are
        dropped)."""
        handle.cancel()
        with self._cv:
            self._drop_canceled()

    def devices(self) -> list[dict]:
        """Each device: id, label, name, type, platform, health and error, tile size,
        counters (tiles, pixels, rays, busy/kernel seconds, launches, failures) and what
        the runner adds (program cache counters; a remote device's node)."""
        out = []
        for r in list(self.runners):
            i = r.info
            out.append(
                {
                    "id": i.index,
                    "label": i.label,
                    "name": i.name,
                    "type": i.type,
                    "platform": i.platform,
                    "vendor": i.vendor,
                    "driver": i.driver,
                    "compute_units": i.compute_units,
                    "fp64": i.fp64,
                    "parent": i.parent,
                    "healthy": r.healthy,
                    "error": r.error,
                    "tile_size": self.tile_size_for(r),
                    **r.counters.snapshot(),
                    **self.health.describe(r),
                    **r.describe(),
                }
            )
        return out

    def close(self) -> None:
        """Stop the workers (each finishes its current tile); queued frames are canceled."""
        with self._cv:
            self._closed = True
            queued = [fs.handle for fs in self._active]
            self._active.clear()
            self._cv.notify_all()
        for h in queued:
            h.fail(RenderCanceled("the scheduler was closed"))
        for t in self._threads:
            t.join(timeout=10)

    def device_failed(self, runner: TileRunner, exc: BaseException, what: str = "launch") -> None:
        """Take ``runner`` out of service: it cannot go on (its build failed, or its runner
        did not recover). It is blocked for the cooldown (``health``), then gets work
        again on probation. When no device is left, every queued frame fails with
        ``NoDeviceError``."""
        message = f"{what} failed: {type(exc).__name__}: {exc}"
        runner.counters.record_failure(message)
        self._block(runner, self.health.block(runner, message), message)

    def _block(self, runner: TileRunner, until: float, message: str) -> None:
        """Out of service until ``until`` (logged; ``devices()`` shows the error and the
        block), then back on probation (a timer)."""
        left = max(0.0, until - self.health.clock())
        log.error("device %s taken out of service for %.0f s: %s", runner.info.label, left, message)
        with self._cv:
            runner.healthy = False
            runner.error = message
            stranded = self._strand_all_if_none_left()
            self._cv.notify_all()
        timer = threading.Timer(left, self._cooldown_over, (runner,))
        timer.daemon = True
        timer.name = f"tessera-dev{runner.info.index}-cooldown"
        timer.start()
        if stranded:
            err = NoDeviceError(self._none_left_message())
            for h in stranded:
                h.fail(err)

    def _cooldown_over(self, runner: TileRunner) -> None:
        """A blocked device's cooldown ended: it gets work again, on probation."""
        if self._closed or runner.healthy:
            return
        left = self.health.blocked_for(runner)
        if left > 0:  # blocked again meanwhile: that block's own timer comes later
            return
        if self.health.release(runner):
            self._reinstate(runner, "its cooldown is over; on probation")

    def _reinstate(self, runner: TileRunner, why: str) -> None:
        """Back in service: healthy again, with its worker threads pulling tiles."""
        k = self.runners.index(runner)
        with self._cv:
            if self._closed or runner.healthy:
                return
            runner.healthy = True
            runner.error = None
            threads = self._worker_threads(k, runner)
            self._cv.notify_all()
        for t in threads:
            t.start()
        log.warning("device %s is back in service (%s)", runner.info.label, why)

    # ------------------------------------------------------------------ repository
    def _none_left_message(self) -> str:
        why = "; ".join(f"{r.info.label}: {r.error}" for r in self.runners if r.error)
        return "no OpenCL device is left in service" + (f" ({why})" if why else "")

    def _strand_all_if_none_left(self) -> list[FrameHandle]:
        """With no device left, drop every queued frame and return their handles (failed
        by the caller once the lock is released: ``land`` holds a handle's lock while it
        calls ``on_tile``, which may call ``cancel``, so handles are never locked under the
        scheduler's lock)."""
        if any(r.healthy for r in self.runners):
            return []
        stranded = [fs.handle for fs in self._active]
        self._active.clear()
        return stranded

    def _drop_canceled(self) -> None:
        keep = []
        for fs in self._active:
            if fs.handle.canceled or fs.handle.finished.is_set():
                if fs.handle.canceled:
                    log.info(
                        "frame %d canceled after %d of %d tiles handed out",
                        fs.seq,
                        fs.dispatched,
                        fs.dispatched + len(fs.blocks),
                    )
                fs.clear()
            else:
                keep.append(fs)
        self._active[:] = keep

    def _pick(
        self, k: int | None = None, healthy: frozenset[int] = frozenset()
    ) -> _FrameState | None:
        """Highest priority first; among equals, the frame given the least work so far
        (with ``k``: a frame with an item device ``k`` may take)."""
        best: _FrameState | None = None
        for fs in self._active:
            if not fs.pending(k, healthy):
                continue
            if best is None or (-fs.frame.priority, fs.vtime, fs.seq) < (
                -best.frame.priority,
                best.vtime,
                best.seq,
            ):
                best = fs
        return best

    def _next(self, k: int, runner: TileRunner) -> tuple[_FrameState, WorkItem] | None:
        with self._cv:
            while True:
                if self._closed or not runner.healthy:
                    return None
                if any(fs.handle.canceled or fs.handle.finished.is_set() for fs in self._active):
                    self._drop_canceled()
                healthy = frozenset(j for j, r in enumerate(self.runners) if r.healthy)
                fs = self._pick(k, healthy)
                if fs is not None:
                    size = fs.sizes.get(k) or min(fs.sizes.values())
                    return fs, fs.take(size, k, healthy)
                self._cv.wait()

    def _retire(self, fs: _FrameState) -> None:
        if fs.in_flight == 0 and not fs.pending() and fs in self._active:
            self._active.remove(fs)

    def _worker(self, k: int, runner: TileRunner) -> None:
        try:
            self._work(k, runner)
        finally:
            with self._cv:
                self._live[k] = self._live.get(k, 1) - 1

    def _work(self, k: int, runner: TileRunner) -> None:
        while True:
            job = self._next(k, runner)
            if job is None:
                return
            fs, item = job
            frame = fs.frame
            size = fs.sizes.get(k) or min(fs.sizes.values())
            t0 = time.perf_counter()
            try:
                pixels, rays, kernel_s = runner.render(frame.scene, item, size, frame.samples)
            except Exception as e:  # a device fault: re-run the tile elsewhere
                if not self._item_failed(k, runner, e, fs, item):
                    return
                continue
            t1 = time.perf_counter()
            self.health.succeeded(runner)
            runner.counters.record_tile(item.pixels, rays, t1 - t0)
            with self._cv:
                fs.in_flight -= 1
                self._retire(fs)
            grid = 1 if item.pixel_ids is not None else cells(item.tile, fs.cell)
            fs.handle.land(item, pixels, runner.info.label, t0, t1, rays, grid, kernel_s)

    def _item_failed(
        self, k: int, runner: TileRunner, exc: BaseException, fs: _FrameState, item: WorkItem
    ) -> bool:
        """Put the item back for another device (or fail its frame once it has failed
        ``max_attempts`` times); then the device recovers and goes on, unless it has
        failed too often (``health``: blocked for the cooldown), or it is taken out. True:
        it goes on working."""
        poisoned = False
        fatal = getattr(exc, "fatal_to_frame", False)  # e.g. its render worker died
        with self._cv:
            fs.in_flight -= 1
            item.attempts += 1
            if fatal or item.attempts >= self.max_attempts:
                poisoned = True
                fs.clear()
                self._retire(fs)
            elif not fs.handle.canceled:
                fs.put_back(item, k)
                fs.handle.requeued += 1
                self._cv.notify_all()
        if poisoned and fatal:
            located = type(exc)(
                f"{exc} while rendering the tile at ({item.tile.x}, "
                f"{item.tile.y}) on {runner.info.label}"
            )
            located.__dict__.update(vars(exc))  # what it says of its cause (too_large)
            fs.handle.fail(located)
        elif poisoned:
            devices = len(item.failed_on | {k})
            where = (
                f"on {devices} devices"
                if devices == item.attempts
                else f"{item.attempts} times on {devices} device(s)"
            )
            fs.handle.fail(
                DeviceError(
                    f"tile at ({item.tile.x}, {item.tile.y}) failed {where}; "
                    f"last: {runner.info.label}: {type(exc).__name__}: {exc}"
                )
            )
        try:
            recovered = runner.recover(exc)
        except Exception:  # noqa: BLE001 - a device that cannot even say is out
            recovered = False
        # Counted either way (a device that did not recover at once, a local device's
        # launch error, is not taken out for good on one failure): blocked once it has
        # failed ``max_failures`` tasks within the window, or its probe failed, or at once
        # when its node has left the cluster (``alive()`` false).
        message = f"launch failed: {type(exc).__name__}: {exc}"
        runner.counters.record_failure(message)
        alive = getattr(runner, "alive", None)  # a remote device: is its node still there?
        gone = not recovered and alive is not None and not alive()
        until = self.health.failed(runner, message, usable=not gone)
        if until is not None:
            self._block(runner, until, message)
            return False
        log.warning(
            "device %s failed a task (%s%s): %s",
            runner.info.label,
            type(exc).__name__,
            "" if recovered else ", not recovered at once",
            exc,
        )
        return True


class LocalScheduler(TileScheduler):
    """The OpenCL devices of this machine (``open``), one worker thread each."""

    @classmethod
    def open(
        cls, devices: str | None = None, *, policy: TilePolicy | None = None, **kw: Any
    ) -> LocalScheduler:
        """The devices ``devices`` selects (``device.select.select_devices``: "cpu", "all",
        "0,1", ...; default the PoCL CPU device)."""
        from ..device.runner import DeviceRunner
        from ..device.select import select_devices

        return cls(
            [DeviceRunner(info, dev) for info, dev in select_devices(devices)], policy=policy, **kw
        )
