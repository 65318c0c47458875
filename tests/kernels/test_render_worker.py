"""The render worker process (``schedule.isolated``: the service's default local backend) on
the real PoCL device: images bit-identical to in-process rendering; a worker that dies with
a tile in flight fails that frame at once with the cause, a new worker takes the next
frames; when tiles of several scenes were in flight, each is retried and all finish; a
render past the worker's memory limit fails like a crash, never the API process."""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from tessera.engine import Engine
from tessera.errors import RenderWorkerCrashed
from tessera.examples import load_example
from tessera.schedule.isolated import IsolatedScheduler
from tessera.schedule.tiles import TilePolicy


def sized(name: str, width: int, height: int, samples: int | None = None):
    scene = load_example(name)
    image = {"width": width, "height": height}
    if samples is not None:
        image["samples"] = samples
    return scene.model_copy(update={"image": scene.image.model_copy(update=image)})


@pytest.fixture(scope="module")
def local() -> Iterator[Engine]:
    engine = Engine("cpu")
    yield engine
    engine.close()


@pytest.fixture
def isolated() -> Iterator[Engine]:
    engine = Engine(scheduler=IsolatedScheduler("cpu", policy=TilePolicy(base=32)))
    yield engine
    engine.close()


def worker_pid(engine: Engine) -> int:
    return engine.devices()[0]["worker_pid"]


def new_worker_pid(engine: Engine, old: int, timeout: float = 60.0) -> int:
    """The pid of the worker that replaced ``old``, once it runs (the replacement starts
    on the reader thread after the crash is seen: reading the pid at once races it)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        engine.scheduler.worker.wait_up(max(0.0, deadline - time.monotonic()))
        pid = worker_pid(engine)
        if pid != old:
            return pid
        time.sleep(0.05)
    raise AssertionError(f"no new render worker replaced pid {old} within {timeout} s")


@pytest.mark.parametrize("name", ["spec", "showcase", "bench", "glass_tir"])
def test_images_identical_to_in_process(isolated: Engine, local: Engine, name: str) -> None:
    scene = sized(name, 200, 120)
    assert np.array_equal(isolated.render(scene).image, local.render(scene, tile_size=32).image)
    d = isolated.devices()[0]
    assert d["isolated"] and d["worker_pid"] != os.getpid()


def test_a_worker_killed_mid_frame_fails_that_frame_and_the_next_renders(
    isolated: Engine, local: Engine
) -> None:
    pid = worker_pid(isolated)
    killed = threading.Event()
    t_kill: list[float] = []

    def on_tile(t) -> None:  # a tile has landed: the next ones are in flight
        if not killed.is_set():
            killed.set()
            t_kill.append(time.monotonic())
            os.kill(pid, signal.SIGKILL)

    with pytest.raises(RenderWorkerCrashed, match="SIGKILL"):
        isolated.render(sized("showcase", 320, 192, samples=16), on_tile=on_tile)
    after = sized("spec", 160, 96)
    assert np.array_equal(isolated.render(after).image, local.render(after, tile_size=32).image)
    # issue 27's target: the device renders again within 10 s of its worker's death
    # (the reference render above is in-process and quick; the bound includes it)
    back = time.monotonic() - t_kill[0]
    print(f"[recovery] rendering again {back:.2f} s after the kill")
    assert back < 10.0
    new_worker_pid(isolated, pid)
    assert isolated.devices()[0]["healthy"]


def test_a_crash_with_two_frames_running_never_fails_both(local: Engine) -> None:
    """Two frames share the worker (two tiles in flight) and it is killed. When tiles of
    both scenes were in flight, neither is known to be the cause: both are retried on the
    new worker and both finish; when only one scene's were, that frame fails and the other
    finishes. Never both: a crash takes down at most the frame it was rendering."""
    engine = Engine(
        scheduler=IsolatedScheduler("cpu", policy=TilePolicy(base=32), workers_per_device=2)
    )
    try:
        scenes = {
            "a": sized("showcase", 320, 192, samples=4),
            "b": sized("bench", 320, 192, samples=4),
        }
        pid = worker_pid(engine)
        landed = {"a": 0, "b": 0}
        killed = threading.Event()

        def counter(name):
            def on_tile(t) -> None:
                landed[name] += 1
                if landed["a"] and landed["b"] and not killed.is_set():
                    killed.set()
                    os.kill(pid, signal.SIGKILL)

            return on_tile

        out: dict = {}

        def run(name: str) -> None:
            try:
                out[name] = engine.render(scenes[name], on_tile=counter(name))
            except RenderWorkerCrashed as e:
                out[name] = e

        threads = [threading.Thread(target=run, args=(n,)) for n in scenes]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        assert killed.is_set(), "the frames did not overlap"
        failed = [n for n, r in out.items() if isinstance(r, RenderWorkerCrashed)]
        assert len(failed) <= 1, f"one crash failed both frames: {out}"
        for name, r in out.items():
            if name not in failed:
                assert np.array_equal(r.image, local.render(scenes[name], tile_size=32).image)
        new_worker_pid(engine, pid)
    finally:
        engine.close()


def test_a_render_past_the_memory_limit_fails_like_a_crash(local: Engine) -> None:
    """A worker whose address space is 64 MiB above what a small render needs: a scene that
    needs far more (one 4096 x 4096 tile: a 256 MiB output buffer and as much again to read
    it back) fails like a crash, and the worker that replaces it renders the next frame.
    (At 2048 x 2048, 64 MiB, the need was the margin itself: it passed or not with how
    much address space the worker's threads happened to reserve.)"""
    base = Engine(scheduler=IsolatedScheduler("cpu", memory_bytes=None))
    try:
        small = sized("spec", 64, 64)
        base.render(small)
        import re

        status = open(f"/proc/{worker_pid(base)}/status").read()
        peak = int(re.search(r"VmPeak:\s+(\d+) kB", status).group(1)) * 1024
    finally:
        base.close()
    limit = peak + 64 * 2**20
    engine = Engine(
        scheduler=IsolatedScheduler("cpu", memory_bytes=limit, policy=TilePolicy(base=4096))
    )
    try:
        engine.render(small)  # fits
        big = sized("spec", 4096, 4096)
        with pytest.raises(RenderWorkerCrashed):
            engine.render(big)
        assert np.array_equal(engine.render(small).image, local.render(small).image)
    finally:
        engine.close()


def _peak_of_a_small_render() -> int:
    base = Engine(scheduler=IsolatedScheduler("cpu", memory_bytes=None))
    try:
        base.render(sized("spec", 64, 64))
        import re

        status = open(f"/proc/{worker_pid(base)}/status").read()
        return int(re.search(r"VmPeak:\s+(\d+) kB", status).group(1)) * 1024
    finally:
        base.close()


def test_a_worker_that_dies_receiving_a_scene_is_that_scene_s_crash(local: Engine) -> None:
    """Issue 27: a scene too large for the worker's memory limit kills it while it is being
    received (unpickled). That is a crash of that scene, marked as caused by its size (the
    API answers 413), never a device failure: the device stays in service and the next
    frame renders on the new worker."""
    limit = _peak_of_a_small_render() + 64 * 2**20
    engine = Engine(scheduler=IsolatedScheduler("cpu", memory_bytes=limit))
    try:
        small = sized("spec", 64, 64)
        engine.render(small)
        pid = worker_pid(engine)
        cs = engine.compile(small)
        # the same scene carrying 256 MiB more texels than the worker can take in
        big = dataclasses.replace(
            cs, texels=np.zeros((2**24, 4), np.float32), key="too-large-to-receive"
        )
        t0 = time.monotonic()
        with pytest.raises(RenderWorkerCrashed, match="out of memory") as e:
            engine.render_compiled(big)
        assert e.value.too_large
        assert engine.devices()[0]["healthy"], engine.devices()[0]["error"]
        assert np.array_equal(engine.render(small).image, local.render(small).image)
        print(f"[recovery] rendering again {time.monotonic() - t0:.2f} s after the crash")
        new_worker_pid(engine, pid)
    finally:
        engine.close()


def test_a_device_taken_out_by_a_fault_is_probed_back_into_service(
    local: Engine, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A device whose build fails inside a live worker (a real device fault: here the
    driver's build error, injected once) is taken out of service; it is probed again with
    backoff and comes back once it builds and renders, its error cleared."""
    from tessera.errors import DeviceError, NoDeviceError
    from tessera.schedule import isolated as iso

    engine = Engine(scheduler=IsolatedScheduler("cpu", policy=TilePolicy(base=32)))
    try:
        faults = [DeviceError("clBuildProgram failed: CL_OUT_OF_RESOURCES (injected)")]
        real = iso.ProcessRunner._prepare_call

        def flaky(self, cs, tile_size):
            if faults:
                raise faults.pop()
            return real(self, cs, tile_size)

        monkeypatch.setattr(iso.ProcessRunner, "_prepare_call", flaky)
        scene = sized("spec", 96, 64)
        with pytest.raises(NoDeviceError, match="CL_OUT_OF_RESOURCES"):
            engine.render(scene)
        assert not engine.devices()[0]["healthy"]
        deadline = time.monotonic() + 60
        while not engine.devices()[0]["healthy"] and time.monotonic() < deadline:
            time.sleep(0.1)
        d = engine.devices()[0]
        assert d["healthy"] and d["error"] is None, d
        assert np.array_equal(engine.render(scene).image, local.render(scene, tile_size=32).image)
    finally:
        engine.close()
