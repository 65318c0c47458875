"""The tile scheduler on fake devices (no OpenCL): per-device tile sizes, progress, fair
interleaving by priority, faults, cancellation, closing.

A ``FakeRunner`` has the interface ``LocalScheduler`` uses of ``DeviceRunner``; its pixels
are a pure function of the pixel (as the kernel's are), so an assembled image is exact
whatever device rendered which tile. The real-device versions of these checks are in
``tests/kernels/test_multidevice.py``.
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from tessera.device.info import DeviceCounters, DeviceInfo
from tessera.errors import DeviceError, NoDeviceError, RenderCanceled
from tessera.schedule.scheduler import Frame, FrameHandle, LocalScheduler, Scheduler
from tessera.schedule.tiles import TilePolicy, TileResult, check_coverage


def expected(width: int, height: int) -> np.ndarray:
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    return np.stack([xs, ys, xs * 1000 + ys], -1)


class FakeRunner:
    """A device: renders the pixel function, optionally slowly, optionally failing."""

    def __init__(
        self,
        index: int,
        type_: str = "cpu",
        delay: float = 0.0,
        fault_after: int | None = None,
        fail_build: bool = False,
        gate: threading.Event | None = None,
    ) -> None:
        self.info = DeviceInfo(index, f"fake{index}", "Fake", type_, 1, True)
        self.healthy = True
        self.error: str | None = None
        self.counters = DeviceCounters()
        self.delay = delay
        self.fault_after = fault_after
        self.fail_build = fail_build
        self.gate = gate
        self.calls: list[tuple] = []  # (x, y, w, h, launch size) or ("ids", n)
        self.warmed: list[int] = []

    def program(self, features):
        if self.fail_build:
            raise DeviceError(f"kernel build failed on fake{self.info.index}")
        return SimpleNamespace(cache="memory")

    def warm_up(self, cs, tile_size: int) -> float:
        self.warmed.append(tile_size)
        return 0.0

    def _step(self) -> None:
        if self.gate is not None:
            self.gate.wait(5)
        if self.delay:
            time.sleep(self.delay)
        if self.fault_after is not None:
            if self.fault_after <= 0:
                raise DeviceError(f"injected fault on fake{self.info.index}")
            self.fault_after -= 1

    def render_tile(self, cs, x, y, w, h, tile_size, samples, bp=None):
        self._step()
        assert w <= tile_size and h <= tile_size, "a device got a tile larger than its size"
        self.calls.append((x, y, w, h, tile_size))
        return expected(cs.width, cs.height)[y : y + h, x : x + w].copy(), w * h * samples

    def render_pixels(self, cs, ids, samples, bp=None):
        self._step()
        self.calls.append(("ids", len(ids)))
        return expected(cs.width, cs.height).reshape(-1, 3)[ids].copy(), len(ids) * samples

    # the TileRunner interface the scheduler drives
    def ready(self, features) -> bool:
        return not self.fail_build

    def prepare(self, cs, tile_size):
        cache = self.program(cs.features).cache
        if tile_size:
            self.warm_up(cs, tile_size)
        return cache

    def prepare_in_background(self, cs, tile_size) -> None:
        pass

    def render(self, cs, item, tile_size, samples):
        if item.pixel_ids is not None:
            pixels, rays = self.render_pixels(cs, item.pixel_ids, samples)
        else:
            t = item.tile
            pixels, rays = self.render_tile(cs, t.x, t.y, t.w, t.h, tile_size, samples)
        return pixels, rays, None

    def recover(self, error) -> bool:
        return False

    def describe(self) -> dict:
        return {}


def scene(width: int = 200, height: int = 120, samples: int = 1):
    return SimpleNamespace(width=width, height=height, samples=samples, features=("f",), key="k")


def assemble(handle: FrameHandle, cs) -> np.ndarray:
    image = np.full((cs.height, cs.width, 3), -1, dtype=np.float32)
    for r in handle.results:
        t = r.tile
        image[t.y : t.y + t.h, t.x : t.x + t.w] = r.pixels
    return image


@pytest.fixture
def make():
    made: list[LocalScheduler] = []

    def factory(runners, **kw) -> LocalScheduler:
        s = LocalScheduler(runners, **kw)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.close()


def test_local_scheduler_is_a_scheduler(make) -> None:
    s: Scheduler = make([FakeRunner(0)])
    assert callable(s.submit) and callable(s.cancel) and callable(s.prepare)


@pytest.mark.parametrize(
    "width,height,tile", [(200, 120, 64), (333, 201, 37), (64, 64, 64), (5, 3, 16)]
)
def test_one_device_renders_every_pixel_once(make, width, height, tile) -> None:
    r = FakeRunner(0)
    s = make([r])
    cs = scene(width, height)
    seen: list[TileResult] = []
    h = s.submit(Frame(cs, 1, tile_size=tile), on_tile=seen.append)
    h.wait(5)
    assert np.array_equal(assemble(h, cs), expected(width, height))
    check_coverage([x.tile for x in h.results], width, height)
    assert [x.tiles_done for x in seen] == list(range(1, len(seen) + 1))
    assert seen[-1].tiles_done == seen[-1].tiles_total == h.tiles_total
    assert r.counters.tiles == len(seen) and r.counters.pixels == width * height


def test_mixed_tile_sizes_share_a_frame(make) -> None:
    """A CPU with 32-pixel tiles and a GPU with 128-pixel tiles: both take tiles of their
    own size from one frame, progress counts 32-pixel grid tiles, every pixel once."""
    cpu, gpu = FakeRunner(0, "cpu", delay=0.002), FakeRunner(1, "gpu", delay=0.004)
    s = make([cpu, gpu], policy=TilePolicy(base=32, gpu_min=128))
    cs = scene(700, 450)
    seen: list[TileResult] = []
    h = s.submit(Frame(cs, 1), on_tile=seen.append)
    h.wait(10)
    assert np.array_equal(assemble(h, cs), expected(700, 450))
    check_coverage([x.tile for x in h.results], 700, 450)
    assert h.tiles_total == 22 * 15 and seen[-1].tiles_done == h.tiles_total
    assert cpu.calls and gpu.calls
    assert {c[4] for c in cpu.calls} == {32} and {c[4] for c in gpu.calls} == {128}
    assert any(c[2] == 128 and c[3] == 128 for c in gpu.calls)  # whole blocks on the GPU
    assert h.tile_sizes == {"fake0": 32, "fake1": 128}
    assert s.devices()[1]["tile_size"] == 128


def test_override_gives_every_device_one_size(make) -> None:
    cpu, gpu = FakeRunner(0, "cpu"), FakeRunner(1, "gpu")
    s = make([cpu, gpu], policy=TilePolicy(base=32, gpu_min=128))
    h = s.submit(Frame(scene(), 1, tile_size=48))
    h.wait(5)
    assert {c[4] for c in cpu.calls + gpu.calls} == {48}


def test_prepare_warms_each_device_at_its_size(make) -> None:
    cpu, gpu = FakeRunner(0, "cpu"), FakeRunner(1, "gpu")
    s = make([cpu, gpu], policy=TilePolicy(base=32, gpu_min=128))
    seconds, cache = s.prepare(Frame(scene(), 1))
    assert cpu.warmed == [32] and gpu.warmed == [128] and cache == "memory" and seconds >= 0


def test_centre_out_first(make) -> None:
    r = FakeRunner(0)
    s = make([r])
    h = s.submit(Frame(scene(640, 480), 1, tile_size=64))
    h.wait(5)
    x, y, w, hh, _ = r.calls[0]
    assert x <= 320 <= x + w and y <= 240 <= y + hh


def test_pixel_list_frame(make) -> None:
    r0, r1 = FakeRunner(0), FakeRunner(1)
    s = make([r0, r1])
    cs = scene(100, 80)
    ids = np.arange(0, 8000, 3, dtype=np.uint32)
    h = s.submit(Frame(cs, 4, pixel_ids=ids, chunk=100))
    results = h.wait(5)
    flat = np.full((8000, 3), -1, dtype=np.float32)
    for x in results:
        flat[x.pixel_ids] = x.pixels
    assert np.array_equal(flat[ids], expected(100, 80).reshape(-1, 3)[ids])
    assert h.tiles_total == len(results) == 27


def test_higher_priority_goes_first(make) -> None:
    gate = threading.Event()
    r = FakeRunner(0, gate=gate)
    s = make([r])
    order: list[str] = []
    low = s.submit(
        Frame(scene(), 1, tile_size=32, priority=0), on_tile=lambda t: order.append("low")
    )
    high = s.submit(
        Frame(scene(), 1, tile_size=32, priority=5), on_tile=lambda t: order.append("high")
    )
    gate.set()
    low.wait(5)
    high.wait(5)
    # The device may already hold one low tile when the high frame arrives; after it, every
    # high tile goes before the remaining low ones.
    rest = order[1:] if order[0] == "low" else order
    assert rest[: high.tiles_total] == ["high"] * high.tiles_total


def test_equal_priority_frames_interleave(make) -> None:
    gate = threading.Event()
    r = FakeRunner(0, gate=gate)
    s = make([r])
    order: list[str] = []
    a = s.submit(Frame(scene(), 1, tile_size=32), on_tile=lambda t: order.append("a"))
    b = s.submit(Frame(scene(), 1, tile_size=32), on_tile=lambda t: order.append("b"))
    gate.set()
    a.wait(5)
    b.wait(5)
    n = a.tiles_total
    assert len(order) == 2 * n
    # Fair share: in every prefix, neither frame is more than two tiles ahead.
    lead = 0
    for who in order:
        lead += 1 if who == "a" else -1
        assert abs(lead) <= 2, order


def test_late_frame_does_not_starve_the_early_one(make) -> None:
    gate = threading.Event()
    r = FakeRunner(0, gate=gate)
    s = make([r])
    order: list[str] = []
    a = s.submit(Frame(scene(), 1, tile_size=16), on_tile=lambda t: order.append("a"))
    gate.set()
    while len(order) < 10:
        time.sleep(0.001)
    b = s.submit(Frame(scene(), 1, tile_size=16), on_tile=lambda t: order.append("b"))
    a.wait(5)
    b.wait(5)
    after = order[order.index("b") :]
    # b starts at a's virtual time (not at zero): the two then alternate.
    assert abs(after[:20].count("a") - after[:20].count("b")) <= 2


def test_device_fault_loses_no_tile(make) -> None:
    bad, good = FakeRunner(0, fault_after=3, delay=0.002), FakeRunner(1, delay=0.002)
    s = make([bad, good])
    cs = scene(333, 201)
    h = s.submit(Frame(cs, 1, tile_size=32))
    h.wait(10)
    assert np.array_equal(assemble(h, cs), expected(333, 201))
    check_coverage([x.tile for x in h.results], 333, 201)
    # it fails every task after its third: three failures (the default max_failures,
    # within the default 60 s window) block it; each failed tile ran on fake1
    assert h.requeued == 3
    d = {x["label"]: x for x in s.devices()}
    assert d["fake0"]["healthy"] is False and "injected fault" in d["fake0"]["error"]
    assert d["fake0"]["failures"] == 3 and d["fake0"]["tiles"] == 3
    assert d["fake0"]["blocked"] is True and d["fake0"]["recent_failures"] == 3
    assert d["fake0"]["block_reason"].startswith("3 failure(s) within 60 s; last: launch")
    assert d["fake1"]["blocked"] is False and d["fake1"]["block_reason"] is None
    assert d["fake1"]["healthy"] is True and d["fake1"]["tiles"] == len(h.results) - 3
    # The next frame runs on what is left.
    h2 = s.submit(Frame(cs, 1, tile_size=64))
    h2.wait(5)
    assert {x.device for x in h2.results} == {"fake1"}


def test_last_device_failing_fails_the_frame_clearly(make) -> None:
    a, b = FakeRunner(0, fault_after=1), FakeRunner(1, fault_after=2)
    # each device is blocked at its third failure; a tile may fail more often than that
    # here (six failures in all), so the frame ends for want of devices, not of one tile
    s = make([a, b], max_attempts=10)
    h = s.submit(Frame(scene(), 1, tile_size=16))
    with pytest.raises(NoDeviceError, match="no OpenCL device is left") as e:
        h.wait(5)
    assert "fake0" in str(e.value) and "fake1" in str(e.value)
    with pytest.raises(NoDeviceError):
        s.submit(Frame(scene(), 1)).wait(1)
    with pytest.raises(NoDeviceError):
        s.prepare(Frame(scene(), 1))


def test_build_failure_takes_a_device_out(make) -> None:
    bad, good = FakeRunner(0, fail_build=True), FakeRunner(1)
    s = make([bad, good])
    f = Frame(scene(), 1, tile_size=32)
    s.prepare(f)
    assert not bad.healthy and "build failed" in bad.error
    h = s.submit(f)
    h.wait(5)
    assert {x.device for x in h.results} == {"fake1"}
    good.fail_build = True
    with pytest.raises(NoDeviceError, match="kernel build failed on every device"):
        s.prepare(f)


def test_a_tile_that_kills_devices_fails_its_frame(make) -> None:
    """A tile that fails on ``max_attempts`` devices fails its frame with that reason."""
    runners = [FakeRunner(k, fault_after=0) for k in range(2)]
    s = make(runners, max_attempts=2)
    h = s.submit(Frame(scene(32, 32), 1, tile_size=32))  # one tile
    with pytest.raises(DeviceError, match="failed on 2 devices"):
        h.wait(5)


def test_cancel_stops_handing_out_tiles(make) -> None:
    runners = [FakeRunner(0, delay=0.01), FakeRunner(1, delay=0.01)]
    s = make(runners)
    landed: list[TileResult] = []
    frame = Frame(scene(640, 480), 1, tile_size=16)  # 1200 tiles
    stop = threading.Event()  # the caller's cancel button

    def on_tile(t: TileResult) -> None:
        landed.append(t)
        if len(landed) == 6:
            stop.set()

    h = s.submit(frame, on_tile=on_tile, cancel=stop)
    with pytest.raises(RenderCanceled):
        h.wait(10)
    time.sleep(0.1)
    rendered = sum(r.counters.tiles for r in runners)
    assert rendered <= 6 + len(runners)  # at most the tiles already running
    assert len(landed) == 6  # tiles landing after the cancel are dropped
    # Devices go on with other work at once.
    h2 = s.submit(Frame(scene(64, 64), 1, tile_size=32))
    h2.wait(5)


def test_cancel_through_the_scheduler(make) -> None:
    gate = threading.Event()
    r = FakeRunner(0, gate=gate)
    s = make([r])
    h = s.submit(Frame(scene(), 1, tile_size=16))
    s.cancel(h)
    gate.set()
    with pytest.raises(RenderCanceled):
        h.wait(5)
    time.sleep(0.05)
    assert r.counters.tiles <= 1


def test_wait_times_out(make) -> None:
    gate = threading.Event()
    s = make([FakeRunner(0, gate=gate)])
    h = s.submit(Frame(scene(), 1, tile_size=16))
    with pytest.raises(TimeoutError):
        h.wait(0.05)
    gate.set()


def test_on_tile_errors_do_not_kill_workers(make) -> None:
    r = FakeRunner(0)
    s = make([r])

    def boom(t: TileResult) -> None:
        raise RuntimeError("listener bug")

    s.submit(Frame(scene(), 1, tile_size=64), on_tile=boom).wait(5)
    assert r.healthy
    s.submit(Frame(scene(), 1, tile_size=64)).wait(5)


def test_close_cancels_queued_frames() -> None:
    gate = threading.Event()
    s = LocalScheduler([FakeRunner(0, gate=gate)])
    h = s.submit(Frame(scene(), 1, tile_size=16))
    closer = threading.Thread(target=s.close)
    closer.start()
    gate.set()
    closer.join(5)
    with pytest.raises(RenderCanceled):
        h.wait(1)
    with pytest.raises(RenderCanceled):
        s.submit(Frame(scene(), 1)).wait(1)


def test_empty_image_finishes_at_once(make) -> None:
    s = make([FakeRunner(0)])
    h = s.submit(Frame(scene(), 1, pixel_ids=np.zeros(0, dtype=np.uint32)))
    assert h.wait(1) == []


def test_on_tile_may_cancel_through_the_scheduler(make) -> None:
    runners = [FakeRunner(0, delay=0.002), FakeRunner(1, delay=0.002, fault_after=4)]
    s = make(runners)
    box: dict[str, FrameHandle] = {}

    def on_tile(t: TileResult) -> None:
        if t.tiles_done >= 8:
            s.cancel(box["h"])  # takes the scheduler's lock from inside a landing

    box["h"] = s.submit(Frame(scene(640, 480), 1, tile_size=16), on_tile=on_tile)
    with pytest.raises(RenderCanceled):
        box["h"].wait(5)
    s.submit(Frame(scene(64, 64), 1, tile_size=32)).wait(5)


def test_two_workers_per_device(make) -> None:
    r0, r1 = FakeRunner(0, delay=0.001), FakeRunner(1, delay=0.001)
    s = make([r0, r1], workers_per_device=2)
    cs = scene(333, 201)
    h = s.submit(Frame(cs, 1, tile_size=16))
    h.wait(10)
    assert np.array_equal(assemble(h, cs), expected(333, 201))
    check_coverage([x.tile for x in h.results], 333, 201)
    assert r0.counters.tiles + r1.counters.tiles == len(h.results)


@pytest.mark.parametrize("dies", ["cpu", "gpu"])
def test_fault_with_mixed_tile_sizes_loses_no_tile(make, dies) -> None:
    """The GPU's block goes back whole and the CPU cuts it; or the CPU's cut pieces are
    left and the GPU renders them (at its own launch size)."""
    cpu = FakeRunner(0, "cpu", delay=0.001, fault_after=6 if dies == "cpu" else None)
    gpu = FakeRunner(1, "gpu", delay=0.002, fault_after=2 if dies == "gpu" else None)
    s = make([cpu, gpu], policy=TilePolicy(base=32, gpu_min=128))
    cs = scene(700, 450)
    h = s.submit(Frame(cs, 1))
    h.wait(10)
    assert np.array_equal(assemble(h, cs), expected(700, 450))
    check_coverage([x.tile for x in h.results], 700, 450)
    # the dead device fails every task from then on: blocked at its third (max_failures)
    assert h.requeued == 3 and h.results[-1].tiles_done == h.tiles_total
    dead, alive = (cpu, gpu) if dies == "cpu" else (gpu, cpu)
    assert not dead.healthy and alive.healthy
    if dies == "cpu":
        assert any(c[2] <= 32 and c[4] == 128 for c in gpu.calls)  # pieces on the GPU


# ------------------------------------------------------------------ device health (issue 23)


class FlakyRunner(FakeRunner):
    """Fails its next ``fail_next`` tasks, then renders again."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.fail_next = 0

    def _step(self) -> None:
        super()._step()
        if self.fail_next > 0:
            self.fail_next -= 1
            raise DeviceError(f"flaky fault on fake{self.info.index}")


def _dev(s, label: str) -> dict:
    return {d["label"]: d for d in s.devices()}[label]


def _render_all(s, cs) -> FrameHandle:
    h = s.submit(Frame(cs, 1, tile_size=16))
    h.wait(10)
    assert np.array_equal(assemble(h, cs), expected(cs.width, cs.height))
    return h


def test_a_device_failing_n_tasks_in_the_window_is_blocked_then_probed(make) -> None:
    from datetime import datetime

    from tessera.schedule.health import HealthPolicy

    bad, good = FlakyRunner(0, delay=0.002), FakeRunner(1, delay=0.002)
    s = make([bad, good], health=HealthPolicy(max_failures=2, window_s=5.0, cooldown_s=0.6))
    cs = scene(160, 96)  # 60 tiles of 16

    bad.fail_next = 1  # one failure, then successes: its count is cleared
    _render_all(s, cs)
    d = _dev(s, "fake0")
    assert d["healthy"] and not d["blocked"] and d["recent_failures"] == 0
    assert d["failures"] == 1 and d["blocks"] == 0

    bad.fail_next = 2  # two in a row within 5 s: blocked for 0.6 s
    t0 = time.time()
    h = _render_all(s, cs)
    t1 = time.time()
    d = _dev(s, "fake0")
    assert not d["healthy"] and d["blocked"] and d["recent_failures"] == 2
    assert d["block_reason"].startswith("2 failure(s) within 5 s; last: launch failed")
    assert "flaky fault on fake0" in d["error"] and d["blocks"] == 1
    until = datetime.fromisoformat(d["blocked_until"].replace("Z", "+00:00")).timestamp()
    assert t0 + 0.6 <= until <= t1 + 0.6
    tiles_before = d["tiles"]
    h = _render_all(s, cs)  # while blocked, everything renders on fake1
    assert {r.device for r in h.results} == {"fake1"}
    assert _dev(s, "fake0")["tiles"] == tiles_before

    deadline = time.monotonic() + 5
    while not bad.healthy and time.monotonic() < deadline:
        time.sleep(0.02)
    assert time.time() >= until - 0.01  # not before its cooldown ended
    d = _dev(s, "fake0")
    assert d["healthy"] and not d["blocked"] and d["probation"] and d["error"] is None

    bad.fail_next = 1  # its probe fails: blocked again at once
    _render_all(s, cs)
    d = _dev(s, "fake0")
    assert d["blocked"] and d["blocks"] == 2
    assert d["block_reason"].startswith("failed its probe after the cooldown")

    deadline = time.monotonic() + 5
    while not bad.healthy and time.monotonic() < deadline:
        time.sleep(0.02)
    h = _render_all(s, cs)  # the probe succeeds: it is in service, its count cleared
    assert "fake0" in {r.device for r in h.results}
    d = _dev(s, "fake0")
    assert d["healthy"] and not d["probation"] and d["recent_failures"] == 0


def test_health_counts_only_failures_within_the_window() -> None:
    from tessera.schedule.health import DeviceHealth, HealthPolicy

    now = [1000.0]
    h = DeviceHealth(HealthPolicy(max_failures=3, window_s=10.0, cooldown_s=30.0), lambda: now[0])
    dev = object()
    for t in (1000.0, 1005.0, 1011.0):  # the first is out of the window at the third
        now[0] = t
        assert h.failed(dev, "x") is None
    now[0] = 1012.0
    assert h.failed(dev, "y") == 1042.0  # 1005, 1011, 1012: three within 10 s
    assert h.describe(dev)["recent_failures"] == 3 and h.blocked_for(dev) == 30.0
    now[0] = 1041.0
    assert not h.release(dev)  # its cooldown has not ended
    now[0] = 1042.0
    assert h.release(dev) and h.describe(dev)["probation"] and not h.describe(dev)["blocked"]
    h.succeeded(dev)
    assert h.describe(dev)["recent_failures"] == 0 and not h.describe(dev)["probation"]
    assert h.failed(dev, "z") is None  # a fresh count
    assert h.failed(dev, "z", usable=True) is None
    assert h.failed(dev, "z") == 1042.0 + 30.0


def test_a_device_whose_node_is_gone_is_blocked_at_its_first_failure(make) -> None:
    class Gone(FlakyRunner):
        def alive(self) -> bool:  # as a Ray device whose node left the cluster
            return False

    bad, good = Gone(0, delay=0.002), FakeRunner(1, delay=0.002)
    s = make([bad, good])  # default max_failures 3
    bad.fail_next = 1
    _render_all(s, scene(160, 96))
    d = _dev(s, "fake0")
    assert d["blocked"] and d["failures"] == 1 and not d["healthy"]
