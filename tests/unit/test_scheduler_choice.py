"""``schedule.choice.open_scheduler``: the scheduler the settings choose, as the service and
bench-cluster open it."""

from tessera.schedule.choice import open_scheduler
from tessera.schedule.health import HealthPolicy
from tessera.schedule.scheduler import LocalScheduler
from tessera.settings import Settings


def test_local_in_process_takes_the_tile_size_and_health_settings(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("TESSERA_DEVICE_HEALTH__MAX_FAILURES", "5")
    s = Settings(data_dir=tmp_path, devices="cpu", isolate_renders=False, tile_size=None)
    sched = open_scheduler(s)
    try:
        assert type(sched) is LocalScheduler
        assert sched.policy.base == 128  # the engine's default CPU tile
        assert sched.health.policy == HealthPolicy(5, 60.0, 300.0)
    finally:
        sched.close()
    sched = open_scheduler(s.model_copy(update={"tile_size": 48}))
    try:
        assert sched.policy.base == 48
    finally:
        sched.close()
