"""One scene pipeline (``scene/prepared.py``): a scene is validated, its textures decoded
and its meshes loaded once, when the API accepts it; the render gets that prepared scene.
In process, with a fake engine (no OpenCL): what is counted is work, not time."""

from __future__ import annotations

import base64
from pathlib import Path

import httpx
import numpy as np
import pytest
import tessera.jobs.runner as runner_mod
import tessera.scene.textures as textures
from fake_engine import FakeEngine
from helpers import spec_scene
from tessera.imageio import encode_image
from tessera.scene.prepared import PreparedScene
from tessera.settings import Settings
from test_offline import run_app, until


def _textured_scene() -> dict:
    px = np.zeros((4, 4, 3), np.float32)
    px[::2, ::2] = 1.0
    data = base64.b64encode(encode_image(px, "png", encoding="linear")).decode()
    scene = spec_scene(16, 12)
    scene["textures"] = {"checker": {"data": data}}
    scene["objects"][0]["material"] = {"diffuse": [1, 1, 1], "texture": {"image": "checker"}}
    return scene


@pytest.fixture
def decodes(monkeypatch) -> list[int]:
    """Textures decoded, per call of the decoder (the worker process's or this one's)."""
    calls: list[int] = []
    real = textures._run

    def counted(jobs, budget, want):
        calls.append(sum(1 for j in jobs if j.used))
        return real(jobs, budget, want)

    monkeypatch.setattr(textures, "_run", counted)
    return calls


def test_a_job_renders_the_scene_it_was_accepted_as(tmp_path: Path, decodes, monkeypatch) -> None:
    engine = FakeEngine()

    def no_second_parse(text):
        raise AssertionError("the runner validated the job's scene again")

    monkeypatch.setattr(runner_mod, "parse_scene", no_second_parse)

    async def script(c: httpx.AsyncClient) -> None:
        r = await c.post("/v1/jobs", json={"scene": _textured_scene()})
        assert r.status_code == 202, r.text
        job = await until(c, r.json()["jobs"][0]["id"], ("done", "failed"))
        assert job["status"] == "done", job

    run_app(Settings(data_dir=tmp_path / "data"), lambda s: engine, script)
    assert decodes == [1]  # decoded at submit, not again at render
    prepared = engine.prepared
    assert isinstance(prepared, PreparedScene) and prepared.assets_loaded
    assert prepared.textures["checker"].shape == (4, 4, 3)
    assert (
        prepared.textures["checker"][0, 0, 0] == 1.0
        and prepared.textures["checker"][1, 1, 0] == 0.0
    )


def test_a_sync_render_decodes_its_textures_once(tmp_path: Path, decodes) -> None:
    engine = FakeEngine()

    async def script(c: httpx.AsyncClient) -> None:
        r = await c.post("/v1/render", json=_textured_scene())
        assert r.status_code == 200, r.text

    run_app(Settings(data_dir=tmp_path / "data"), lambda s: engine, script)
    assert decodes == [1]
    assert engine.prepared is not None and engine.prepared.assets_loaded


def test_a_job_whose_prepared_scene_is_gone_is_prepared_again(tmp_path: Path, decodes) -> None:
    """As after a restart: the store's canonical JSON is parsed and the assets loaded by
    the render (the one case of a second decode)."""
    engine = FakeEngine()

    async def script(c: httpx.AsyncClient) -> None:
        r = await c.post("/v1/jobs", json={"scene": _textured_scene()})
        assert r.status_code == 202
        job = await until(c, r.json()["jobs"][0]["id"], ("done", "failed"))
        assert job["status"] == "done", job

    original = runner_mod.PendingScenes

    class Forgetful(original):
        def put(self, job_id, prepared):  # nothing is kept: the runner must prepare again
            return False

    runner_mod.PendingScenes = Forgetful
    try:
        run_app(Settings(data_dir=tmp_path / "data"), lambda s: engine, script)
    finally:
        runner_mod.PendingScenes = original
    prepared = engine.prepared
    assert prepared is not None and not prepared.assets_loaded  # the engine loads them
    assert prepared.model().textures["checker"].data is not None
    assert decodes == [1]  # this fake engine does not compile: only the submit's decode


def test_pending_scenes_are_bounded(tmp_path: Path) -> None:
    from tessera.jobs.pending import PendingScenes, weight
    from tessera.scene.parse import parse_scene
    from tessera.scene.prepared import prepare_scene

    p = prepare_scene(parse_scene(spec_scene(8, 8)))
    w = weight(p)
    pending = PendingScenes(max_bytes=3 * w)
    for k in range(5):
        assert pending.put(f"j{k}", p)
    assert len(pending) == 3 and pending.nbytes <= 3 * w  # the oldest were dropped
    assert pending.take("j0") is None and pending.take("j4") is p
    assert not PendingScenes(max_bytes=w - 1).put("big", p)  # alone above the bound


def test_the_image_route_does_not_parse_the_scene(tmp_path: Path, monkeypatch) -> None:
    """GET .../image encodes with the job's stored image.encoding."""
    import json

    engine = FakeEngine()
    scene = spec_scene(8, 8, encoding="linear")

    async def script(c: httpx.AsyncClient) -> None:
        r = await c.post("/v1/jobs", json={"scene": scene, "format": "png"})
        job = await until(c, r.json()["jobs"][0]["id"], ("done", "failed"))
        loads = json.loads
        parsed: list[int] = []

        def counting(s, *a, **kw):
            if isinstance(s, str) and '"camera"' in s:
                parsed.append(len(s))
            return loads(s, *a, **kw)

        monkeypatch.setattr(json, "loads", counting)
        r = await c.get(job["links"]["image"], params={"format": "tiff"})
        assert r.status_code == 200
        assert parsed == []

    run_app(Settings(data_dir=tmp_path / "data"), lambda s: engine, script)


def test_a_batch_keeps_at_most_the_pending_bound_of_prepared_scenes(monkeypatch) -> None:
    """One POST /v1/jobs of many textured scenes holds at most REQUEST_PREPARED_BYTES of
    models and decoded textures; past it a scene keeps its identity alone (prepared again
    when its job runs), so a batch cannot hold a decoded scene per entry."""
    import json

    import tessera.api.prepare as prep
    from tessera.jobs.pending import weight
    from tessera.settings import Limits

    one = prep.prepare_jobs(json.dumps({"scene": _textured_scene()}).encode(), Limits(), None)
    w = weight(one.scenes[0])
    monkeypatch.setattr(prep, "REQUEST_PREPARED_BYTES", int(2.5 * w))
    body = json.dumps({"scenes": [_textured_scene() for _ in range(5)]}).encode()
    got = prep.prepare_jobs(body, Limits(), None)
    loaded = [s.assets_loaded and s.scene is not None for s in got.scenes]
    assert loaded == [True, True, False, False, False]
    assert all(s.textures is None and s.scene is None for s in got.scenes[2:])
    assert len({s.digest for s in got.scenes}) == 1  # the same identity either way
