"""``open_scheduler(settings)``: the one place the scheduler is chosen from the settings, for
the service (``api/state.py``) and ``tessera bench-cluster`` (``bench/cluster.py``) alike."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .tiles import TilePolicy

if TYPE_CHECKING:
    from ..settings import Settings
    from .scheduler import Scheduler


def open_scheduler(settings: Settings) -> Scheduler:
    """The scheduler the settings describe, opened: with ``backend`` "ray" every node's
    devices behind its Ray actor (``cluster.RayScheduler`` at ``ray_address``, "auto" by
    default); otherwise this machine's ``devices``, in a render worker process
    (``isolated.IsolatedScheduler``, ``isolate_renders``, within
    ``limits.render_worker_memory_bytes``) or in this process (``LocalScheduler``). The tile
    policy's base is ``tile_size`` where set, else each backend's own (a call to a worker or
    an actor costs more than a launch, so those take larger tiles); the device health policy
    is ``device_health``."""
    base = settings.tile_size
    if settings.backend == "ray":
        from .cluster import REMOTE_TILE, RayScheduler

        scheduler: Scheduler = RayScheduler(
            settings.ray_address or "auto",
            devices=settings.devices,
            policy=TilePolicy(base=base or REMOTE_TILE),
        )
    elif settings.isolate_renders:
        from .isolated import ISOLATED_TILE, IsolatedScheduler

        scheduler = IsolatedScheduler(
            settings.devices,
            policy=TilePolicy(base=base or ISOLATED_TILE),
            memory_bytes=settings.limits.render_worker_memory_bytes,
        )
    else:
        from .scheduler import LocalScheduler

        scheduler = LocalScheduler.open(
            settings.devices, policy=TilePolicy(base=base or TilePolicy.base)
        )
    health = getattr(scheduler, "health", None)
    if health is not None:  # a device failing too often is blocked (schedule/health.py)
        from .health import HealthPolicy

        health.policy = HealthPolicy(**settings.device_health.model_dump())
    return scheduler
