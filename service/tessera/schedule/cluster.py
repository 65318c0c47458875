"""The Ray cluster backend: the same tile repository as the local backend, with devices on
every node of a Ray cluster (``tessera serve --backend ray --ray-address ADDRESS``).

* **One long-lived actor per node** (:class:`NodeWorker`, pinned to its node, taking no
  CPU resource) opens that node's OpenCL devices and keeps their contexts, compiled
  programs and the current scenes' buffers warm between frames.
* **The compiled scene goes to the object store once** (``ray.put``, one reference per
  scene key, kept while frames of it run); it travels to the actors wrapped in a list so
  Ray does not resolve it per call: an actor fetches it once (its node then holds it) and
  keeps it by key.
* **Tiles are pulled dynamically**: each remote device is a :class:`RemoteRunner` (a
  ``TileRunner``) with worker threads of the shared ``TileScheduler``, so a faster device
  takes more tiles, and tiles nest exactly as they do locally: the image is bit-identical
  to the local backend's whatever device took which tile. Several tiles are in flight
  per device (``workers_per_device``), which hides the round trip to the actor.
* **Faults**: a tile whose actor died goes back to the front of its frame and runs on
  another device. Ray restarts a killed actor on its node (``max_restarts``); its device
  comes back once the new actor answers (``RemoteRunner.recover``). A node that is gone
  takes its devices out of service. A tile that has failed on ``max_attempts`` devices
  fails its frame with the cause (a scene that crashes every worker it touches).
* **Nodes that join** are found by a monitor thread (``ray.nodes()`` every
  ``poll_s``) and take tiles from then on, of the frames under way too.

Authentication: Ray 2.61 enables token authentication by default; the driver (this
process) presents the cluster's token like every node does: ``RAY_AUTH_TOKEN`` or the
file ``RAY_AUTH_TOKEN_PATH`` / ``~/.ray/auth_token`` (``ray get-auth-token --generate``).
Nothing here turns it off.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from ..device.info import DeviceCounters, DeviceInfo
from ..errors import NoDeviceError, TesseraError
from ..scene.compile import CompiledScene
from .scheduler import TileScheduler, WorkItem
from .shm import AttachedBuffers, ResultBuffers, pixel_bytes
from .tiles import TilePolicy

log = logging.getLogger("tessera.cluster")

NAMESPACE = "tessera"
SCENES_PER_ACTOR = 4  # compiled scenes an actor keeps (by key) between frames
REMOTE_WORKERS = 2  # tiles in flight per remote device: hides the actor round trip
REMOTE_TILE = 256  # a remote CPU device's tile edge: an actor call costs ~1.5-2 ms of CPU here
POLL_S = 2.0  # how often the monitor looks for nodes that joined
CALL_TIMEOUT_S = 600.0  # one tile (or one build) on a remote device
RECOVER_S = 30.0  # how long a device waits for its restarted actor
INLINE_RESULT_BYTES = 16 * 2**20  # results up to this size travel in the call's reply


class ClusterError(TesseraError):
    """The Ray cluster cannot be reached or has no device."""


class SceneMissing(Exception):
    """The actor does not hold this scene (it was restarted, or evicted it)."""


class NodeWorker:
    """The actor on one node: its OpenCL devices, their programs and scene buffers.

    Plain Python; :func:`_actor_class` wraps it with ``ray.remote``. Calls run on the
    actor's thread pool (several tiles in flight per device; a ``DeviceRunner`` keeps
    kernels and output buffers per thread, and its in-order queue serialises launches)."""

    def __init__(self, devices: str | None) -> None:
        from ..device.program import configure_environment
        from ..device.runner import DeviceRunner
        from ..device.select import select_devices

        configure_environment()
        if devices is None:  # the node's own setting (TESSERA_DEVICES), else the CPU
            from ..settings import Settings

            devices = Settings().devices
        self.runners = [DeviceRunner(info, dev) for info, dev in select_devices(devices)]
        # Each device's launches run on a few threads of its own: a DeviceRunner keeps
        # kernels, bound arguments and output buffers per thread, and Ray's pool would
        # spread calls over all of its threads (each cold the first time).
        self._pools = [
            ThreadPoolExecutor(REMOTE_WORKERS, thread_name_prefix=f"tessera-dev{k}")
            for k in range(len(self.runners))
        ]
        self._scenes: OrderedDict[str, CompiledScene] = OrderedDict()
        self._buffers = AttachedBuffers(untrack=True)  # a Ray worker: its own tracker
        self._lock = threading.Lock()

    def describe(self) -> dict:
        """This node and its devices (``DeviceInfo`` fields each)."""
        import ray

        ctx = ray.get_runtime_context()
        return {
            "node_id": ctx.get_node_id(),
            "host": socket.gethostname(),
            "ip": ray.util.get_node_ip_address(),
            "pid": os.getpid(),
            "devices": [dataclasses.asdict(r.info) for r in self.runners],
        }

    def _scene(self, key: str, box: list | None, features) -> CompiledScene:
        """The scene ``key`` (fetched from the object store the first time), with the
        kernel variant the scheduler chose. Without ``box`` (the caller believes this
        actor has it) and not here: :class:`SceneMissing`, and the caller sends it."""
        with self._lock:
            cs = self._scenes.get(key)
            if cs is not None:
                self._scenes.move_to_end(key)
        if cs is None:
            import ray

            if box is None:
                raise SceneMissing(key)
            cs = ray.get(box[0])
            with self._lock:
                self._scenes[key] = cs
                while len(self._scenes) > SCENES_PER_ACTOR:
                    self._scenes.popitem(last=False)
        return cs if cs.features == features else dataclasses.replace(cs, features=features)

    def ready(self, k: int, features) -> bool:
        return self.runners[k].ready(features)

    def prepare(self, k: int, key: str, box: list | None, features, tile_size: int | None) -> str:
        return self.runners[k].prepare(self._scene(key, box, features), tile_size)

    def render(
        self,
        k: int,
        key: str,
        box: list | None,
        features,
        item: WorkItem,
        tile_size: int,
        samples: int,
        out: str | None = None,
    ):
        """(pixels, rays, kernel seconds); with ``out`` (a shared-memory buffer of a driver
        on this node) the pixels go there and their shape comes back instead."""
        cs = self._scene(key, box, features)
        pixels, rays, kernel_s = (
            self._pools[k].submit(self.runners[k].render, cs, item, tile_size, samples).result()
        )
        if out is None:
            return pixels, rays, kernel_s
        return self._buffers.write(out, pixels), rays, kernel_s


_ACTOR: Any = None


def _actor_class():
    """``NodeWorker`` as a Ray actor class (made once, when Ray is first used)."""
    global _ACTOR
    if _ACTOR is None:
        import ray

        _ACTOR = ray.remote(num_cpus=0, max_restarts=-1, max_task_retries=0, max_concurrency=32)(
            NodeWorker
        )
    return _ACTOR


def _actor_env() -> dict:
    """The actor's environment: a tile's pixels (a 128 x 128 tile is 192 KiB of float32)
    go back inline in the call's reply instead of through the object store (Ray's default
    inlines up to 100 KiB; through the store a tile took 2.6-7 ms here, inline 1.4 ms)."""
    return {"env_vars": {"RAY_max_direct_call_object_size": str(INLINE_RESULT_BYTES)}}


class RemoteRunner:
    """One device of one node's actor, as the scheduler drives it (a ``TileRunner``)."""

    def __init__(
        self, scheduler: RayScheduler, actor, node: dict, k: int, info: DeviceInfo
    ) -> None:
        self.scheduler = scheduler
        self.actor = actor
        self.node = node
        self.k = k
        self.info = info
        self.healthy = True
        self.error: str | None = None
        self.counters = DeviceCounters()
        self._ready: set = set()  # variants known built on the actor (since it started)
        self._warm: set = set()  # (variant, tile size) prepared on the actor
        self._held: set[str] = set()  # scene keys the actor has fetched
        self._background: dict = {}  # (variant, tile size) -> its prepare call in flight
        # An actor on the driver's own node writes pixels into shared memory instead of
        # sending them back through Ray (a copy instead of serialise, send, receive).
        self.local = node["node_id"] == scheduler.driver_node
        self.buffers = ResultBuffers()

    def _get(self, ref, timeout: float = CALL_TIMEOUT_S):
        import ray

        return ray.get(ref, timeout=timeout)

    def ready(self, features) -> bool:
        if features in self._ready:
            return True
        try:
            ready = bool(self._get(self.actor.ready.remote(self.k, features), 30))
        except Exception:  # noqa: BLE001 - an unreachable device is not ready
            return False
        if ready:
            self._ready.add(features)
        return ready

    def prepare(self, cs: CompiledScene, tile_size: int | None) -> str:
        """Build and warm on the actor, once per variant and tile size (a round trip per
        frame would be 1-2 ms of every small render)."""
        if (cs.features, tile_size) in self._warm:
            return "memory"
        box = self.scheduler.scene_box(cs)  # always sent: the actor may have lost it
        cache = self._get(self.actor.prepare.remote(self.k, cs.key, box, cs.features, tile_size))
        self._warm.add((cs.features, tile_size))
        self._ready.add(cs.features)
        return cache

    def prepare_in_background(self, cs: CompiledScene, tile_size: int) -> None:
        """Start ``prepare`` on the actor without waiting; no-op while one is under way
        for that variant and tile size."""
        import ray

        key = (cs.features, tile_size)
        if key in self._warm:
            return
        ref = self._background.get(key)
        if ref is not None and not ray.wait([ref], timeout=0)[0]:
            return
        box = self.scheduler.scene_box(cs)
        self._background[key] = self.actor.prepare.remote(
            self.k, cs.key, box, cs.features, tile_size
        )

    def _box(self, cs: CompiledScene) -> list | None:
        """The scene's reference for a call, or None once the actor holds the scene: a
        reference in a call's arguments makes the actor a borrower (messages to this
        process per call), so it travels only until the actor has the scene."""
        return None if cs.key in self._held else self.scheduler.scene_box(cs)

    def render(
        self, cs: CompiledScene, item: WorkItem, tile_size: int, samples: int
    ) -> tuple[np.ndarray, int, float | None]:
        from ray.exceptions import RayTaskError

        box = self._box(cs)
        buf = self.buffers.get(item.pixels * pixel_bytes(cs)) if self.local else None
        try:
            out = self._get(
                self.actor.render.remote(
                    self.k,
                    cs.key,
                    box,
                    cs.features,
                    item,
                    tile_size,
                    samples,
                    None if buf is None else buf.name,
                )
            )
        except RayTaskError as e:
            if box is not None or not isinstance(e.cause, SceneMissing):
                raise
            self._held.discard(cs.key)  # restarted or evicted: send the scene again
            return self.render(cs, item, tile_size, samples)
        self._held.add(cs.key)
        if len(self._held) > SCENES_PER_ACTOR:
            self._held.clear()  # the actor keeps only the last few: re-send from now on
            self._held.add(cs.key)
        if out[2] is not None:  # the node's device time, in this side's counters
            self.counters.record_launches(1, out[2])
        if buf is None:
            return out
        shape, rays, kernel_s = out
        return self.buffers.read(buf, shape), rays, kernel_s

    def alive(self) -> bool:
        """False once its node has left the cluster: a failure then blocks the device at
        once (``schedule.health``) instead of counting towards max_failures."""
        return self.scheduler.node_alive(self.node["node_id"])

    def recover(self, error: BaseException) -> bool:
        """True once the node's actor answers again (Ray restarted it), within
        ``RECOVER_S``; False when its node is gone or it does not come back."""
        import ray.exceptions as rex

        if not isinstance(
            error, (rex.RayActorError, rex.ActorUnavailableError, rex.GetTimeoutError)
        ):
            return False  # a device error inside a live actor: the device is out
        deadline = time.monotonic() + RECOVER_S
        while time.monotonic() < deadline and not self.scheduler.closed:
            if not self.scheduler.node_alive(self.node["node_id"]):
                return False
            try:
                self._get(self.actor.describe.remote(), 5)
                self._ready.clear()  # a restarted actor has built nothing yet
                self._warm.clear()
                self._held.clear()
                return True
            except Exception:  # noqa: BLE001 - still restarting
                time.sleep(0.5)
        return False

    def describe(self) -> dict:
        return {
            "backend": "ray",
            "node": self.node["ip"],
            "node_id": self.node["node_id"],
            "host": self.node["host"],
            "shared_memory": self.local,
        }


class RayScheduler(TileScheduler):
    """Tiles over the OpenCL devices of every node of a Ray cluster.

    ``address``: ``"auto"`` (a cluster running on this machine), ``host:port`` of a head
    started with ``ray start --head``, or ``"local"`` (a one-node cluster started in this
    process, for tests and trials). ``devices`` is the device selection on each node
    (``None``: each node's own ``TESSERA_DEVICES``, else its CPU). The default tile
    policy gives a remote CPU device 256-pixel tiles (``REMOTE_TILE``): every tile is one
    actor call, which costs ~1.5-2 ms of CPU on the 2-core machine this was measured on
    (``tessera bench-cluster``); the image does not depend on it."""

    def __init__(
        self,
        address: str | None = "auto",
        *,
        devices: str | None = None,
        policy: TilePolicy | None = None,
        workers_per_device: int = REMOTE_WORKERS,
        poll_s: float = POLL_S,
        connect_timeout_s: float = 60.0,
        **kw: Any,
    ) -> None:
        try:
            import ray
        except ImportError as e:  # pragma: no cover - the cluster extra is missing
            raise ClusterError(
                "the Ray backend needs the 'cluster' extra: pip install 'tessera[cluster]'"
            ) from e
        self.closed = False
        self._owns_ray = False
        if not ray.is_initialized():
            init: dict[str, Any] = {
                "namespace": NAMESPACE,
                "log_to_driver": False,
                "logging_level": logging.WARNING,
            }
            if address not in (None, "local"):
                init["address"] = address
            try:
                ray.init(**init)
            except Exception as e:  # noqa: BLE001 - unreachable, refused (token), ...
                raise ClusterError(
                    f"cannot connect to the Ray cluster at {address!r}: {type(e).__name__}: {e}"
                ) from e
            self._owns_ray = True
        self.devices_spec = devices
        self.driver_node = ray.get_runtime_context().get_node_id()
        self._refs: OrderedDict[str, list] = OrderedDict()
        self._refs_lock = threading.Lock()
        self._nodes: dict[str, dict] = {}  # node id -> node (with its actor)
        self._alive: set[str] = set()
        self._next_index = 0
        super().__init__(
            [],
            policy=policy or TilePolicy(base=REMOTE_TILE),
            workers_per_device=workers_per_device,
            **kw,
        )
        deadline = time.monotonic() + connect_timeout_s
        while not self.runners:
            self.discover()
            if self.runners or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        if not self.runners:
            self.close()
            raise NoDeviceError(f"no OpenCL device on any node of the Ray cluster at {address!r}")
        self._stop = threading.Event()
        self._monitor = threading.Thread(
            target=self._watch, args=(poll_s,), daemon=True, name="tessera-ray-monitor"
        )
        self._monitor.start()

    # ------------------------------------------------------------------ nodes
    def node_alive(self, node_id: str) -> bool:
        """The node is alive in the cluster's view (refreshed by the monitor)."""
        return node_id in self._alive

    def discover(self) -> int:
        """Start an actor on each alive node that has none; returns devices added."""
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        alive = {n["NodeID"] for n in ray.nodes() if n.get("Alive")}
        self._alive = alive
        added = 0
        for node_id in sorted(alive - set(self._nodes)):
            actor = (
                _actor_class()
                .options(
                    scheduling_strategy=NodeAffinitySchedulingStrategy(node_id, soft=False),
                    name=f"tessera-node-{node_id[:12]}-{os.getpid()}",
                    runtime_env=_actor_env(),
                )
                .remote(self.devices_spec)
            )
            try:
                desc = ray.get(actor.describe.remote(), timeout=120)
            except Exception as e:  # noqa: BLE001 - a node without a usable device
                log.warning(
                    "node %s has no usable device: %s: %s", node_id[:12], type(e).__name__, e
                )
                ray.kill(actor)
                self._nodes[node_id] = {"node_id": node_id, "actor": None, "error": str(e)}
                continue
            node = {"node_id": node_id, "ip": desc["ip"], "host": desc["host"], "actor": actor}
            self._nodes[node_id] = node
            for k, d in enumerate(desc["devices"]):
                info = DeviceInfo(**d)
                info.index = self._next_index
                info.parent = None
                info.label = f"{desc['ip']}:{node_id[:6]}/{d['label']}"
                self._next_index += 1
                self.add_runner(RemoteRunner(self, actor, node, k, info))
                added += 1
            log.info("node %s (%s): %d device(s)", node_id[:12], desc["ip"], len(desc["devices"]))
        return added

    def _watch(self, poll_s: float) -> None:
        while not self._stop.wait(poll_s):
            try:
                self.discover()
            except Exception:  # noqa: BLE001 - the cluster is unreachable for a moment
                log.exception("looking for new Ray nodes failed")

    # ------------------------------------------------------------------ scenes
    def scene_box(self, cs: CompiledScene) -> list:
        """``[ObjectRef]`` of the compiled scene: put once per scene key (its features do
        not matter: the actor applies the variant of each call)."""
        import ray

        with self._refs_lock:
            box = self._refs.get(cs.key)
            if box is None:
                box = self._refs[cs.key] = [ray.put(cs)]
                while len(self._refs) > SCENES_PER_ACTOR:
                    self._refs.popitem(last=False)
            else:
                self._refs.move_to_end(cs.key)
            return box

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Stop the workers and the monitor, end the actors, leave the cluster."""
        self.closed = True
        stop = getattr(self, "_stop", None)
        if stop is not None:
            stop.set()
        super().close()
        for r in self.runners:
            r.buffers.release()
        try:
            import ray

            for node in self._nodes.values():
                if node.get("actor") is not None:
                    try:
                        ray.kill(node["actor"], no_restart=True)
                    except Exception:  # noqa: BLE001 - already gone
                        pass
            self._refs.clear()
            if self._owns_ray and ray.is_initialized():
                ray.shutdown()
        except ImportError:  # pragma: no cover
            pass
