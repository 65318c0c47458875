"""Derived scenes (``CompiledScene.derive``: a progressive pass, an estimate's probe) share
their base scene's device buffers instead of uploading the geometry again, in this process
and in the render worker (a ``SceneDelta`` without the shared arrays crosses the pipe),
and render the same pixels as the same scene uploaded whole (its own buffers: bit for
bit); a rectangle of the frame matches that crop of the whole frame within 1e-4
(its camera constants are recomputed for the rectangle in float64)."""

from __future__ import annotations

import dataclasses
import pickle
from collections.abc import Iterator

import numpy as np
import pytest
from tessera.engine import Engine
from tessera.estimate import _rect_scene
from tessera.examples import load_example
from tessera.scene.compile import SHARED_ARRAYS
from tessera.schedule import isolated as iso
from tessera.schedule.isolated import IsolatedScheduler, SceneDelta
from tessera.schedule.tiles import TilePolicy

RECT = (16, 8, 40, 24)  # x0, y0, w, h


def _scene():
    scene = load_example("showcase")
    return scene.model_copy(
        update={"image": scene.image.model_copy(update={"width": 96, "height": 64})}
    )


def _crop(image: np.ndarray, rect) -> np.ndarray:
    x0, y0, w, h = rect
    return image[y0 : y0 + h, x0 : x0 + w]


def _whole(engine: Engine, derived) -> np.ndarray:
    """The derived scene rendered as a scene of its own (its own key, every buffer its own
    upload): what sharing must reproduce bit for bit."""
    own = dataclasses.replace(derived, base_key="", key=derived.key + "/own")
    return engine.render_compiled(own).image


def _same(got: np.ndarray, engine: Engine, derived, full: np.ndarray, rect) -> None:
    assert np.array_equal(got, _whole(engine, derived))
    np.testing.assert_allclose(
        got, _crop(full, rect), rtol=0, atol=1e-4
    )  # far below one 8-bit level


@pytest.fixture(scope="module")
def local() -> Iterator[Engine]:
    engine = Engine("cpu")
    yield engine
    engine.close()


def test_derive_keeps_the_arrays_and_refuses_to_replace_them(local: Engine) -> None:
    cs = local.compile(_scene())
    d = cs.derive(cs.key + "/x", width=8)
    assert d.base_key == cs.key and d.derive(cs.key + "/y").base_key == cs.key
    assert all(getattr(d, a) is getattr(cs, a) for a in SHARED_ARRAYS)
    with pytest.raises(ValueError, match="geometry"):
        cs.derive(cs.key + "/z", geometry=cs.geometry.copy())


def test_a_derived_scene_uploads_only_its_params(local: Engine) -> None:
    runner = local.scheduler.runners[0]
    cs = local.compile(_scene())
    full = local.render_compiled(cs).image
    probe = _rect_scene(cs, RECT, "test")
    assert probe.base_key == cs.key
    got = local.render_compiled(probe).image
    _same(got, local, probe, full, RECT)
    base, sub = runner._scene(cs), runner._scene(probe)
    assert sub is not base and sub.params is not base.params
    assert all(getattr(sub, n) is getattr(base, n) for n in SHARED_ARRAYS)
    # twenty passes later the base is still resident: derived scenes have slots of their own
    for k in range(20):
        local.render_compiled(_rect_scene(cs, (k, 0, 8, 8), "pass"))
    assert runner._scene(cs) is base


def test_a_base_first_met_through_its_derived_scene(local: Engine) -> None:
    """A probe that arrives before its base (its base was evicted) uploads the base's
    arrays once, without the base's camera; the base's own render then adds its params."""
    scene = _scene()
    scene = scene.model_copy(
        update={"image": scene.image.model_copy(update={"background": [0.1, 0.2, 0.3]})}
    )
    cs = local.compile(scene)
    probe = _rect_scene(cs, RECT, "first")
    got = local.render_compiled(probe).image
    full = local.render_compiled(cs).image
    _same(got, local, probe, full, RECT)
    fresh = Engine("cpu")
    try:
        assert np.array_equal(full, fresh.render_compiled(local.compile(scene)).image)
    finally:
        fresh.close()


def test_the_render_worker_gets_a_delta_for_a_derived_scene(monkeypatch) -> None:
    from tessera.bench.scale import sphere_grid
    from tessera.scene.parse import parse_scene

    grid = sphere_grid(3000)  # some 200 kB of arrays: what a probe must not send again
    grid["image"].update(width=96, height=64)
    engine = Engine(scheduler=IsolatedScheduler("cpu", policy=TilePolicy(base=32)))
    try:
        cs = engine.compile(parse_scene(grid))
        full = engine.render_compiled(cs).image
        sent: list = []
        worker = engine.scheduler.worker
        call = worker.call

        def spy(op, *args):
            if op in ("render", "prepare"):
                sent.append(args[2])
            return call(op, *args)

        monkeypatch.setattr(worker, "call", spy)
        probe = _rect_scene(cs, RECT, "worker")
        got = engine.render_compiled(probe).image
        deltas = [s for s in sent if isinstance(s, SceneDelta)]
        assert deltas and not any(isinstance(s, type(cs)) for s in sent)
        small = len(pickle.dumps(deltas[0]))
        assert small < len(pickle.dumps(cs)) // 20 and small < len(pickle.dumps(cs.params)) + 4096
        monkeypatch.setattr(worker, "call", call)
        _same(got, engine, probe, full, RECT)
        monkeypatch.setattr(worker, "call", spy)
        # the worker lost the base (a new worker, an eviction): the scene goes whole
        for h in list(worker_hosts(engine)):
            h._held.discard(cs.key)
        sent.clear()
        probe2 = _rect_scene(cs, (0, 0, 24, 16), "worker2")
        got2 = engine.render_compiled(probe2).image
        assert any(isinstance(s, type(cs)) for s in sent)
        monkeypatch.setattr(worker, "call", call)
        _same(got2, engine, probe2, full, (0, 0, 24, 16))
    finally:
        engine.close()


def worker_hosts(engine: Engine):
    return [r for r in engine.scheduler.runners if isinstance(r, iso.ProcessRunner)]
