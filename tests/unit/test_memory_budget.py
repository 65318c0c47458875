"""Memory admission (tessera.memory): the footprint estimate covers what real renders hold
(numpy's buffers, measured with tracemalloc: classic, adaptive and progressive renders
and their encoding), and the budget admits, queues and refuses as documented."""

from __future__ import annotations

import json
import threading
import time
import tracemalloc

import pytest
from tessera import memory
from tessera.errors import MemoryBusy, MemoryTooLarge
from tessera.jobs.results import encode_result
from tessera.progressive import render_progressive
from tessera.scene import parse_scene


def _scene(width: int, height: int, **image) -> object:
    from importlib.resources import files

    data = json.loads((files("tessera") / "examples" / "spec.json").read_text())
    data["image"].update(width=width, height=height, **image)
    return parse_scene(json.dumps(data))


@pytest.fixture(scope="module")
def engine():
    from tessera.engine import default_engine

    return default_engine()


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize(
    "image",
    [
        {},
        {"adaptive": {"threshold": 0.01, "max_samples": 4}},
        # an unreachable target within a budget: many refinement passes, as a hostile
        # client's {rmse, 1e-12} would run until its time limit
        {"quality": {"metric": "rmse", "target": 1e-12}, "budget_ms": 3000},
    ],
    ids=["classic", "adaptive", "progressive"],
)
def test_the_estimate_covers_what_a_render_and_its_encoding_hold(engine, image) -> None:
    scene = _scene(384, 256, **image)
    engine.render(_scene(8, 8))  # kernels built outside the measurement

    def run() -> None:
        if memory.render_kind(scene) == "progressive":
            result = render_progressive(engine, scene)
            assert result.stats["passes"] >= 3  # the buffers of refinement were exercised
        else:
            result = engine.render(scene)
        encode_result(result.image, "exr32", scene.image.encoding, {}, scene=scene)

    measured = _peak(run)
    estimate = memory.footprint(scene, scene_bytes=0)
    print(f"[memory] {memory.render_kind(scene)}: measured {measured}, estimate {estimate.total}")
    assert measured <= estimate.total, (measured, estimate.parts)
    # and not wildly above it: an estimate many times the truth refuses renders that fit
    assert estimate.total <= 4 * measured + 64 * 1024, (measured, estimate.parts)


def test_progressive_buffers_dominate_the_estimate() -> None:
    plain = memory.footprint(_scene(4096, 4096), scene_bytes=0).total
    prog = memory.footprint(
        _scene(4096, 4096, quality={"metric": "rmse", "target": 1e-12}), scene_bytes=0
    ).total
    # a 4096^2 progressive render holds gigabytes (half sums, counts, estimates)
    assert prog >= 4 * 2**30 > plain


def _need(n: int) -> memory.Footprint:
    return memory.Footprint({"test": n})


def test_too_large_for_the_whole_budget_is_refused_at_once_naming_the_setting() -> None:
    budget = memory.MemoryBudget(1000)
    t = time.monotonic()
    with pytest.raises(MemoryTooLarge) as e:
        budget.reserve(_need(1001), wait_s=30)
    assert time.monotonic() - t < 1
    assert "memory.budget_bytes" in str(e.value) and "TESSERA_MEMORY__BUDGET_BYTES" in str(e.value)


def test_a_busy_budget_queues_then_refuses_and_a_release_admits_the_waiter() -> None:
    budget = memory.MemoryBudget(1000, retry_after_s=7)
    first = budget.reserve(_need(600), wait_s=0)
    with pytest.raises(MemoryBusy) as e:
        budget.reserve(_need(600), wait_s=0.05)
    assert e.value.retry_after_s == 7 and "memory.budget_bytes" in str(e.value)
    got: list[memory.Reservation] = []
    waiter = threading.Thread(target=lambda: got.append(budget.reserve(_need(600), wait_s=10)))
    waiter.start()
    time.sleep(0.1)
    assert not got  # still waiting: 600 + 600 > 1000
    first.release()
    waiter.join(5)
    assert got and budget.snapshot()["used_bytes"] == 600
    got[0].release()
    got[0].release()  # idempotent
    assert budget.snapshot() == {
        "budget_bytes": 1000,
        "used_bytes": 0,
        "renders": 0,
        "peak_bytes": 600,
    }


def test_the_engine_admits_renders_and_releases_them_on_errors(engine) -> None:
    scene = _scene(64, 48)
    need = memory.footprint(scene).total
    engine.memory = memory.MemoryBudget(need - 1)
    try:
        with pytest.raises(MemoryTooLarge):
            engine.render(scene)
        engine.memory = memory.MemoryBudget(10 * need)
        cancel = threading.Event()
        cancel.set()
        with pytest.raises(Exception):  # noqa: B017 - canceled before its first tile
            engine.render(scene, cancel=cancel)
        assert engine.memory.snapshot()["used_bytes"] == 0
        engine.render(scene)
        snap = engine.memory.snapshot()
        assert snap["used_bytes"] == 0 and snap["peak_bytes"] > 0
        # a caller that already holds a reservation is not counted twice
        outer = engine.memory.reserve(memory.footprint(scene), wait_s=0)
        with memory.holding(outer):
            engine.render(scene)
        assert engine.memory.snapshot()["peak_bytes"] <= outer.nbytes + snap["peak_bytes"]
        outer.release()
    finally:
        engine.memory = None


def test_a_canceled_render_stops_waiting_for_room() -> None:
    from tessera.errors import RenderCanceled

    budget = memory.MemoryBudget(1000)
    first = budget.reserve(_need(900), wait_s=0)
    cancel = threading.Event()
    threading.Timer(0.2, cancel.set).start()
    t = time.monotonic()
    with pytest.raises(RenderCanceled):
        budget.reserve(_need(900), wait_s=30, cancel=cancel)
    assert time.monotonic() - t < 2  # not the 30 s wait
    first.release()
    assert budget.snapshot()["used_bytes"] == 0
