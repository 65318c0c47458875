"""Local devices in a render worker process: a crash or an out-of-memory while rendering
cannot take down the API process or the jobs it holds.

``IsolatedScheduler`` is the shared ``TileScheduler`` whose devices live in one child
process (``_worker_main``, started with ``spawn``: no OpenCL state or threads are forked),
under an address-space limit (``RLIMIT_AS``). The child opens the devices, keeps their
built programs and the last few scenes (sent once per scene key, pickled over a pipe), and
renders each tile it is asked for on a thread of that device, into a shared-memory buffer
of the calling thread (the pixels do not travel through the pipe).

When the child dies (a segfault in a driver, the kernel's OOM killer, the memory limit,
``kill -9``), every call in flight fails with ``RenderWorkerCrashed`` and a new worker is
started at once. When the tiles in flight were all of one scene, its frames fail at once
with the cause (a poisoned scene is failed after its first crash, not retried into the
next worker); when they were of several, each tile is retried (an attempt counted): a
scene that crashes workers again runs out of attempts while the others finish. A device error raised inside a live worker takes that
device out of service as with in-process devices.
"""

from __future__ import annotations

import dataclasses
import errno
import itertools
import logging
import multiprocessing as mp
import os
import signal
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from ..device.info import DeviceCounters, DeviceInfo
from ..errors import DeviceError, NoDeviceError, RenderWorkerCrashed
from ..scene.compile import SHARED_ARRAYS, CompiledScene
from .scheduler import TileScheduler, WorkItem
from .shm import AttachedBuffers, ResultBuffers, pixel_bytes
from .tiles import TilePolicy

log = logging.getLogger("tessera.isolated")

SCENES_KEPT = 4  # compiled scenes the worker keeps (by key) between frames
DERIVED_KEPT = 16  # derived scenes (progressive passes, probes: CompiledScene.derive) kept
START_TIMEOUT_S = 120.0  # opening the devices in a new worker
OUT_OF_MEMORY_EXIT = 70  # the worker's exit status after a MemoryError (EX_SOFTWARE)
RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 5.0, 10.0, 30.0)  # between tries to start a worker
PROBE_BACKOFF_S = (1.0, 2.0, 5.0, 10.0, 30.0, 60.0)  # between probes of a device taken out
DEFAULT_MEMORY_BYTES = 12 * 2**30  # the worker's address-space limit
ISOLATED_TILE = 256  # CPU tile edge: a call to the worker costs ~0.25 ms of CPU (1280x720
# bench: 128-pixel tiles lost 26% against in-process, 256-pixel tiles 4%)


class SceneMissing(Exception):
    """The worker does not hold this scene (it was restarted, or evicted it)."""


@dataclasses.dataclass
class SceneDelta:
    """A derived scene (CompiledScene.derive) sent to a worker that holds its base: without
    the arrays it shares with the base (``scene``'s SHARED_ARRAYS are None), so a
    progressive pass or a probe sends its camera constants, not the geometry again."""

    base_key: str
    scene: CompiledScene

    @classmethod
    def of(cls, cs: CompiledScene) -> SceneDelta:
        return cls(cs.base_key, dataclasses.replace(cs, **dict.fromkeys(SHARED_ARRAYS)))

    def on(self, base: CompiledScene) -> CompiledScene:
        return dataclasses.replace(self.scene, **{a: getattr(base, a) for a in SHARED_ARRAYS})


def _is_derived(cs: CompiledScene) -> bool:
    return bool(cs.base_key) and cs.base_key != cs.key


def _cause(exitcode: int | None) -> str:
    if exitcode is None:
        return "the render worker process stopped answering"
    if exitcode == OUT_OF_MEMORY_EXIT:
        return (
            "the render worker process ran out of memory (limits.render_worker_memory_bytes, "
            "TESSERA_LIMITS__RENDER_WORKER_MEMORY_BYTES)"
        )
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        hint = " (killed: out of memory, or by an operator)" if -exitcode == signal.SIGKILL else ""
        return f"the render worker process died of {name}{hint}"
    return f"the render worker process exited with status {exitcode}"


# ---------------------------------------------------------------------- the child side
class _Host:
    """What the worker process holds: its devices, their threads and the last scenes."""

    def __init__(self, devices: str | None) -> None:
        from ..device.program import configure_environment
        from ..device.runner import DeviceRunner
        from ..device.select import select_devices

        configure_environment()
        self.runners = [DeviceRunner(info, dev) for info, dev in select_devices(devices)]
        self.pools = [
            ThreadPoolExecutor(2, thread_name_prefix=f"tessera-dev{k}")
            for k in range(len(self.runners))
        ]
        self.scenes: OrderedDict[str, CompiledScene] = OrderedDict()
        self.derived: OrderedDict[str, CompiledScene] = OrderedDict()
        self.buffers = AttachedBuffers(untrack=False)  # a spawn child: the parent's tracker
        self.lock = threading.Lock()

    def scene(self, key: str, cs: CompiledScene | SceneDelta | None, features) -> CompiledScene:
        with self.lock:
            if isinstance(cs, SceneDelta):
                base = self.scenes.get(cs.base_key)
                if base is None:
                    raise SceneMissing(cs.base_key)
                self.scenes.move_to_end(cs.base_key)
                cs = cs.on(base)
            if cs is not None:
                slots, bound = (
                    (self.derived, DERIVED_KEPT) if _is_derived(cs) else (self.scenes, SCENES_KEPT)
                )
                slots[key] = cs
                while len(slots) > bound:
                    slots.popitem(last=False)
            slots = self.derived if key in self.derived else self.scenes
            held = slots.get(key)
            if held is None:
                raise SceneMissing(key)
            slots.move_to_end(key)
        return held if held.features == features else dataclasses.replace(held, features=features)

    def describe(self) -> dict:
        return {"pid": os.getpid(), "devices": [dataclasses.asdict(r.info) for r in self.runners]}

    def ready(self, k: int, features) -> bool:
        return self.runners[k].ready(features)

    def prepare(self, k: int, key: str, cs, features, tile_size: int | None) -> str:
        return self.runners[k].prepare(self.scene(key, cs, features), tile_size)

    def render(
        self, k: int, key: str, cs, features, item: WorkItem, tile_size: int, samples: int, out: str
    ):
        """Render into the caller's shared-memory buffer ``out`` (pixels do not travel
        through the pipe); returns (shape, rays, kernel seconds)."""
        pixels, rays, kernel_s = self.runners[k].render(
            self.scene(key, cs, features), item, tile_size, samples
        )
        return self.buffers.write(out, pixels), rays, kernel_s


def _die_with_parent() -> None:
    """End this process when the API process is gone, whatever killed it (a kernel launch
    may hold the main thread for seconds, so the closed pipe alone is not enough)."""
    parent = os.getppid()  # (not PR_SET_PDEATHSIG: it fires when the *thread* that
    # started the worker ends, and the service opens its engine on a passing thread)

    def watch() -> None:
        while True:
            threading.Event().wait(0.5)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, name="tessera-orphan-guard", daemon=True).start()


def _worker_main(conn, devices: str | None, memory_bytes: int | None) -> None:
    """The worker process: answer (id, method, args) requests until the pipe closes."""
    _die_with_parent()
    if memory_bytes:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the API process decides when to stop
    send_lock = threading.Lock()

    def reply(rid: int, ok: bool, value: Any) -> None:
        with send_lock:
            try:
                conn.send((rid, ok, value))
            except (OSError, ValueError):
                pass
            except Exception as e:  # noqa: BLE001 - an exception that does not pickle
                conn.send((rid, False, DeviceError(f"{type(value).__name__}: {value}; ({e})")))

    try:
        host = _Host(devices)
    except BaseException as e:  # noqa: BLE001 - reported to the parent, then exit
        reply(
            0,
            False,
            NoDeviceError(f"the render worker could not open its devices: {type(e).__name__}: {e}"),
        )
        return
    general = ThreadPoolExecutor(4, thread_name_prefix="tessera-worker")
    import pyopencl as cl

    out_of_memory = (MemoryError, cl.MemoryError)  # host allocations, device buffers
    reply(0, True, host.describe())

    def run(rid: int, method: str, args: tuple) -> None:
        try:
            try:
                reply(rid, True, getattr(host, method)(*args))
            except OSError as e:
                if e.errno != errno.ENOMEM:  # mapping a result buffer past the limit
                    raise
                raise MemoryError(str(e)) from e
        except out_of_memory:
            # Past the address-space limit: this render fails like a crash (not a device
            # fault), and the worker ends so that a fresh one serves the next frames.
            limit = f" of {memory_bytes / 2**30:.1f} GiB" if memory_bytes else ""
            crash = RenderWorkerCrashed(
                f"the render worker ran out of memory (its limit{limit}: "
                "limits.render_worker_memory_bytes, TESSERA_LIMITS__RENDER_WORKER_MEMORY_BYTES)"
            )
            crash.too_large = True
            reply(rid, False, crash)
            os._exit(70)
        except BaseException as e:  # noqa: BLE001 - every error goes back to the caller
            reply(rid, False, e)

    while True:
        try:
            rid, method, args = conn.recv()
        except (EOFError, OSError):  # the API process died: stop now, without waiting on
            os._exit(0)  # idle pool threads or the OpenCL driver's exit hooks
        except MemoryError:  # a scene too large to unpickle under the limit: the parent
            os._exit(OUT_OF_MEMORY_EXIT)  # fails what was in flight and starts a new one
        if method == "stop":
            os._exit(0)
        pool = host.pools[args[0]] if method == "render" else general
        pool.submit(run, rid, method, args)


# ---------------------------------------------------------------------- the parent side
class _Worker:
    """The API process's handle of the worker process: calls, their replies, restarts.

    When the worker dies, the calls in flight fail with :class:`RenderWorkerCrashed` and a
    new worker is started at once; calls made meanwhile wait for it."""

    def __init__(self, devices: str | None, memory_bytes: int | None) -> None:
        self.devices = devices
        self.memory_bytes = memory_bytes
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._up = threading.Event()  # a worker is running and answering
        self.generation = 0
        self.closed = False
        self.error: str | None = None  # why no worker runs (a restart that failed)
        self.description: dict = {}
        self.pending: dict[int, tuple[str | None, Future]] = {}
        self._start()

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(
            target=_worker_main,
            args=(child, self.devices, self.memory_bytes),
            daemon=True,
            name="tessera-render-worker",
        )
        proc.start()
        child.close()
        if not parent.poll(START_TIMEOUT_S):
            proc.kill()
            raise NoDeviceError("the render worker did not open its devices in time")
        try:
            _, ok, value = parent.recv()
        except EOFError:
            proc.join(5)
            raise NoDeviceError(_cause(proc.exitcode) + " while opening its devices") from None
        if not ok:
            proc.join(5)
            raise value
        with self._lock:
            self.conn, self.proc = parent, proc
            self.description = value
            self.generation += 1
            gen = self.generation
            self.error = None
            self._up.set()
        threading.Thread(
            target=self._read, args=(parent, proc, gen), daemon=True, name="tessera-worker-reader"
        ).start()
        log.info("render worker %d (pid %d): %d device(s)", gen, proc.pid, len(value["devices"]))

    def _read(self, conn, proc, gen: int) -> None:
        while True:
            try:
                rid, ok, value = conn.recv()
            except (EOFError, OSError):
                break
            with self._lock:
                _, fut = self.pending.pop(rid, (None, None))
                if not ok and isinstance(value, RenderWorkerCrashed):
                    self._up.clear()  # it ran out of memory and is exiting: new calls wait
            if fut is not None:
                if ok:
                    fut.set_result(value)
                else:
                    fut.set_exception(value)
        proc.join(5)
        cause = _cause(proc.exitcode)
        with self._lock:
            self._up.clear()
            stranded, self.pending = self.pending, {}
        # Whose render took the worker down? When every tile in flight belongs to one scene,
        # that scene's frames fail now; with several, each of them is retried (a scene that
        # crashes workers again runs out of attempts, the others finish).
        scenes = {key for key, _ in stranded.values() if key is not None}
        for key, fut in stranded.values():
            e = RenderWorkerCrashed(cause)
            e.fatal_to_frame = key is not None and len(scenes) == 1
            # out of memory with one scene in flight: that scene's size is the cause
            e.too_large = e.fatal_to_frame and proc.exitcode == OUT_OF_MEMORY_EXIT
            fut.set_exception(e)
        if self.closed:
            return
        log.error("%s (pid %d); starting a new one", cause, proc.pid)
        self.restart()

    def restart(self) -> bool:
        """Start a new worker, trying again with backoff (``RESTART_BACKOFF_S``, the last
        step repeated) until one opens its devices or the scheduler closes; calls wait
        meanwhile and fail with :attr:`error` past their wait."""
        for attempt in itertools.count():
            if self.closed:
                return False
            try:
                self._start()
                return True
            except Exception as e:  # noqa: BLE001 - calls fail with this until one starts
                self.error = f"the render worker could not be restarted: {type(e).__name__}: {e}"
                log.error("%s (try %d)", self.error, attempt + 1)
            threading.Event().wait(RESTART_BACKOFF_S[min(attempt, len(RESTART_BACKOFF_S) - 1)])
        return False

    def call(self, method: str, *args: Any) -> Any:
        """Send one request and wait for its reply. While the worker is down (a crash
        being replaced) the request waits for the new one; a request that could not be
        sent is sent again there (it never reached the dead worker)."""
        fut: Future = Future()
        # the scene of a tile in flight, or of a build that carries it
        key = args[1] if method in ("render", "prepare") else None
        for attempt in itertools.count():
            if not self._up.wait(START_TIMEOUT_S) or self.closed:
                raise NoDeviceError(self.error or "the render worker is not running")
            with self._lock:
                if not self._up.is_set():
                    continue
                rid = next(self._ids)
                self.pending[rid] = (key, fut)
                try:
                    self.conn.send((rid, method, args))
                    break
                except (OSError, ValueError):  # it died: the reader starts a new one
                    self.pending.pop(rid, None)
                    self._up.clear()
                    proc = self.proc
            self._refused(proc, attempt)
        return fut.result()

    @staticmethod
    def _refused(proc, attempt: int) -> None:
        """After a send failed because the worker died: the request is sent again to the
        next worker, unless the worker died receiving it (out of memory taking it in) or
        this was the second worker lost to it; then it is the request's crash."""
        proc.join(5)
        too_large = proc.exitcode == OUT_OF_MEMORY_EXIT
        if too_large or attempt >= 1:
            crash = RenderWorkerCrashed(_cause(proc.exitcode) + " while receiving this request")
            crash.fatal_to_frame = True
            crash.too_large = too_large
            raise crash

    def wait_up(self, timeout: float = START_TIMEOUT_S) -> bool:
        """True once a worker runs (after a crash: the new one)."""
        return self._up.wait(timeout) and not self.closed

    def stop(self) -> None:
        self.closed = True
        try:  # the reader thread blocks in recv on this socket: closing it sends no EOF
            with self._lock:
                self.conn.send((0, "stop", ()))
        except (OSError, ValueError):
            pass
        self.proc.join(10)
        try:
            self.conn.close()
        except OSError:
            pass
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5)


class ProcessRunner:
    """One device of the render worker, as the scheduler drives it (a ``TileRunner``)."""

    def __init__(self, worker: _Worker, k: int, info: DeviceInfo) -> None:
        self.worker = worker
        self.k = k
        self.info = info
        self.healthy = True
        self.error: str | None = None
        self.counters = DeviceCounters()
        self._held: set[str] = set()
        self._held_derived: set[str] = set()
        self._ready: set = set()
        self._warm: set = set()
        self._generation = worker.generation
        self.buffers = ResultBuffers()  # each calling thread's result buffer
        self._prep_lock = threading.Lock()
        self._preparing: set = set()  # (variant, tile size) being prepared in the background

    def _sync(self) -> None:
        if self._generation != self.worker.generation:  # a new worker has nothing yet
            self._held.clear()
            self._held_derived.clear()
            self._ready.clear()
            self._warm.clear()
            self._generation = self.worker.generation

    def ready(self, features) -> bool:
        self._sync()
        if features in self._ready:
            return True
        try:
            ready = bool(self.worker.call("ready", self.k, features))
        except Exception:  # noqa: BLE001 - a worker being restarted is not ready
            return False
        if ready:
            self._ready.add(features)
        return ready

    def prepare(self, cs: CompiledScene, tile_size: int | None) -> str:
        """Build the variant (sending the scene the first time). A worker that dies on
        the way is this scene's crash, never the device's: with other scenes in flight
        it is tried once more in the new worker, then raised as fatal to the frame."""
        self._sync()
        if (cs.features, tile_size) in self._warm:
            return "memory"
        try:
            cache = self._prepare_call(cs, tile_size)
        except RenderWorkerCrashed as e:
            if e.fatal_to_frame or not self.worker.wait_up():
                raise
            self._sync()
            try:
                cache = self._prepare_call(cs, tile_size)
            except RenderWorkerCrashed as again:
                again.fatal_to_frame = True
                raise
        self._warm.add((cs.features, tile_size))
        self._ready.add(cs.features)
        return cache

    def _prepare_call(self, cs: CompiledScene, tile_size: int | None) -> str:
        sent = self._scene(cs)
        try:
            cache = self.worker.call("prepare", self.k, cs.key, sent, cs.features, tile_size)
        except SceneMissing:
            if not isinstance(sent, SceneDelta):
                raise
            self._held.discard(cs.base_key)  # the worker let the base go: send it whole
            cache = self.worker.call("prepare", self.k, cs.key, cs, cs.features, tile_size)
        self._hold(cs)
        return cache

    def prepare_in_background(self, cs: CompiledScene, tile_size: int) -> None:
        """``prepare`` on a daemon thread; no-op while one is under way for that variant and
        tile size (every frame of a new kind asks while its variant builds)."""
        key = (cs.features, tile_size)
        with self._prep_lock:
            if key in self._preparing or key in self._warm:
                return
            self._preparing.add(key)
        threading.Thread(
            target=self._quiet_prepare,
            args=(cs, tile_size, key),
            daemon=True,
            name="tessera-prepare",
        ).start()

    def _quiet_prepare(self, cs: CompiledScene, tile_size: int, key: tuple) -> None:
        try:
            self.prepare(cs, tile_size)
        except Exception:  # noqa: BLE001 - a failed build surfaces on the next render
            pass
        finally:
            with self._prep_lock:
                self._preparing.discard(key)

    def _scene(self, cs: CompiledScene) -> CompiledScene | SceneDelta | None:
        """The scene for a call: None once the worker holds it (sent once per key), a
        SceneDelta for a derived scene whose base it holds, else the whole scene."""
        if cs.key in self._held or cs.key in self._held_derived:
            return None
        if _is_derived(cs) and cs.base_key in self._held:
            return SceneDelta.of(cs)
        return cs

    def _hold(self, cs: CompiledScene) -> None:
        """Note that the worker now holds ``cs`` (bounded as the worker bounds its own)."""
        held, bound = (
            (self._held_derived, DERIVED_KEPT) if _is_derived(cs) else (self._held, SCENES_KEPT)
        )
        held.add(cs.key)
        if len(held) > bound:  # the worker evicted some: which, it says (SceneMissing)
            held.clear()
            held.add(cs.key)

    def render(
        self, cs: CompiledScene, item: WorkItem, tile_size: int, samples: int
    ) -> tuple[np.ndarray, int, float | None]:
        self._sync()
        sent = self._scene(cs)
        buf = self.buffers.get(item.pixels * pixel_bytes(cs))  # float32 RGB (+ passes)
        try:
            shape, rays, kernel_s = self.worker.call(
                "render", self.k, cs.key, sent, cs.features, item, tile_size, samples, buf.name
            )
        except SceneMissing:
            if sent is not None and not isinstance(sent, SceneDelta):
                raise
            self._held.discard(cs.key)
            self._held_derived.discard(cs.key)
            if isinstance(sent, SceneDelta):
                self._held.discard(cs.base_key)  # the base went: send the scene whole
            return self.render(cs, item, tile_size, samples)
        self._hold(cs)
        if kernel_s is not None:  # the worker's device time, in this side's counters
            self.counters.record_launches(1, kernel_s)
        return self.buffers.read(buf, shape), rays, kernel_s

    def recover(self, error: BaseException) -> bool:
        """After the worker died: True once the new one runs (the reader thread starts it,
        once for all its devices). A device error inside a live worker: False (the device
        is out, as an in-process device would be)."""
        if not isinstance(error, RenderWorkerCrashed):
            return False
        up = self.worker.wait_up()  # the reader thread starts the new worker
        self._sync()
        return up

    def describe(self) -> dict:
        return {
            "backend": "local",
            "node": os.uname().nodename,
            "isolated": True,
            "worker_pid": self.worker.proc.pid,
        }


class IsolatedScheduler(TileScheduler):
    """This machine's OpenCL devices (``devices``: as ``LocalScheduler.open``) in a render
    worker process limited to ``memory_bytes`` of address space."""

    def __init__(
        self,
        devices: str | None = None,
        *,
        policy: TilePolicy | None = None,
        memory_bytes: int | None = DEFAULT_MEMORY_BYTES,
        workers_per_device: int = 2,
        **kw: Any,
    ) -> None:
        self.worker = _Worker(devices, memory_bytes)
        self._probe_lock = threading.Lock()
        self._probing: set = set()  # devices taken out and being probed again
        runners = [
            ProcessRunner(self.worker, k, DeviceInfo(**d))
            for k, d in enumerate(self.worker.description["devices"])
        ]
        super().__init__(
            runners,
            policy=policy or TilePolicy(base=ISOLATED_TILE),
            workers_per_device=workers_per_device,
            **kw,
        )

    def device_failed(self, runner, exc: BaseException, what: str = "launch") -> None:
        """Take the device out (see ``TileScheduler``), then probe it again with backoff
        (``PROBE_BACKOFF_S``) until it builds and renders a small scene: then it is back
        in service, its error cleared."""
        super().device_failed(runner, exc, what)
        with self._probe_lock:
            if runner in self._probing or self._closed:
                return
            self._probing.add(runner)
        threading.Thread(
            target=self._probe, args=(runner,), daemon=True, name="tessera-device-probe"
        ).start()

    def _probe(self, runner: ProcessRunner) -> None:
        from ..scene.compile import compile_scene
        from ..scene.model import Scene
        from .tiles import Tile

        probe = compile_scene(
            Scene.model_validate(
                {
                    "camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]},
                    "image": {"width": 8, "height": 8},
                }
            )
        )
        probe = dataclasses.replace(probe, key=f"device-probe-{id(self)}")
        try:
            for attempt in itertools.count():
                threading.Event().wait(PROBE_BACKOFF_S[min(attempt, len(PROBE_BACKOFF_S) - 1)])
                if self._closed or runner.healthy:  # closed, or its cooldown ended first
                    return
                if not self.worker.wait_up():  # the reader thread starts new workers
                    continue
                try:
                    runner._sync()
                    runner.prepare(probe, 8)
                    runner.render(probe, WorkItem(Tile(0, 0, 0, 8, 8), nominal=8), 8, 1)
                except Exception as e:  # noqa: BLE001 - still out: the next probe later
                    log.warning("device %s still out of service: %s", runner.info.label, e)
                    continue
                self.health.lift(runner)  # a probe that rendered ends its cooldown
                self._reinstate(runner, "it built and rendered a probe")
                return
        finally:
            with self._probe_lock:
                self._probing.discard(runner)

    def close(self) -> None:
        super().close()
        self.worker.stop()
        for r in self.runners:
            r.buffers.release()
