"""Progressive renders (image.quality / image.budget_ms) in the service, without OpenCL:
the app in-process with an engine whose samples are known exactly, so a job's pass
events, its ``?partial=1`` image between passes, its stats, and the sync pool's limit
can be checked against analytic values.

The engine's image of sample n: the left half of the frame is 0.75 (n = 0), 0.25 (n = 1),
then 0.5; the right half always 0.25. So after pass 2 (samples 0 and 1) the left half's
mean is exactly 0.5; later passes refine only the left half (the right one's halves agree).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from helpers import decode, spec_scene, variant
from tessera.api import create_app
from tessera.engine import compile_with_assets
from tessera.errors import RenderCanceled
from tessera.render_result import RenderResult, RenderStats
from tessera.settings import Settings

W, H = 64, 32


def _sample_and_rect(cs) -> tuple[int, tuple[int, int, int, int]]:
    if "/r2/" in cs.key:
        n, _, rect = cs.key.split("/r2/")[1].partition("/")
        if rect:
            x0, y0, w, h = (int(v) for v in rect.strip("()").split(","))
            return int(n), (x0, y0, w, h)
        return int(n), (0, 0, cs.width, cs.height)
    return 0, (0, 0, cs.width, cs.height)


class SampleEngine:
    """``compile`` is the real host compile; ``render_compiled`` returns the pattern above.
    ``hold``: sample indices whose launch waits for ``release``; ``entered`` is set when
    one waits. ``peak``: the most launches that ran at once."""

    def __init__(self, hold: tuple[int, ...] = (), delay_s: float = 0.0) -> None:
        self.hold = set(hold)
        self.entered = threading.Event()
        self.release = threading.Event()
        self.delay_s = delay_s
        self.lock = threading.Lock()
        self.active = 0
        self.peak = 0

    def compile(self, scene, **_: Any):
        return compile_with_assets(scene)

    def render_compiled(self, cs, *, cancel=None, **_: Any) -> RenderResult:
        n, (x0, _, w, h) = _sample_and_rect(cs)
        with self.lock:
            self.active += 1
            self.peak = max(self.peak, self.active)
        try:
            if n in self.hold:
                self.entered.set()
                self.release.wait(20.0)
            if self.delay_s:
                time.sleep(self.delay_s)
            if cancel is not None and cancel.is_set():
                raise RenderCanceled("canceled")
        finally:
            with self.lock:
                self.active -= 1
        left_value = 0.75 if n == 0 else 0.25 if n == 1 else 0.5
        left = (np.arange(x0, x0 + w) < W // 2)[None, :, None]
        img = np.where(left, np.float32(left_value), np.float32(0.25))
        img = np.broadcast_to(img, (h, w, 3)).astype(np.float32)
        stats = RenderStats(width=w, height=h, samples=1, rays=w * h, tiles=1, devices=["fake"])
        return RenderResult(img, stats)

    def render(self, scene, **_: Any):  # not progressive: nothing here should call it
        raise AssertionError("a progressive scene went to engine.render")

    def devices(self) -> list[dict]:
        return [{"id": 0, "name": "fake", "healthy": True}]


def _scene(k: int, **image: Any) -> dict:
    scene = variant(spec_scene(W, H), k)
    scene["image"].update(image)
    return scene


def _run(tmp_path: Path, engine: SampleEngine, script, **limits: Any) -> Any:
    settings = Settings(data_dir=tmp_path / "data", limits=limits)

    async def main() -> Any:
        app = create_app(settings, engine_factory=lambda s: engine)
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://app") as c:
                deadline = time.monotonic() + 20
                while (await c.get("/readyz")).status_code != 200:
                    assert time.monotonic() < deadline, "the app never became ready"
                    await asyncio.sleep(0.02)
                return await script(c, app.state.tessera)

    return asyncio.run(main())


def _events(text: str) -> list[tuple[str, dict]]:
    out = []
    for block in text.split("\n\n"):
        name = data = None
        for line in block.splitlines():
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                data = json.loads(line[6:])
        if name is not None:
            out.append((name, data))
    return out


def test_job_passes_are_events_partial_shows_the_last_pass_and_stats_say_how(
    tmp_path: Path,
) -> None:
    engine = SampleEngine(hold=(2,))  # the first launch of pass 3 waits
    target = 0.01

    async def script(c: httpx.AsyncClient, state: Any) -> None:
        r = await c.post(
            "/v1/jobs",
            json={
                "scene": _scene(
                    701, encoding="linear", quality={"metric": "rmse", "target": target}
                )
            },
        )
        assert r.status_code == 202, r.text
        job_id = r.json()["jobs"][0]["id"]
        events = asyncio.create_task(c.get(f"/v1/jobs/{job_id}/events"))
        assert await asyncio.to_thread(engine.entered.wait, 20.0)  # passes 1 and 2 done
        deadline = time.monotonic() + 20
        while state.hub.watchers(job_id) == 0:
            assert time.monotonic() < deadline
            await asyncio.sleep(0.01)
        # between pass 2 and pass 3: the partial image is the mean of samples 0 and 1
        p = await c.get(f"/v1/jobs/{job_id}/image?partial=1&format=exr32")
        assert p.status_code == 200 and p.headers["x-passes"] == "2", p.headers
        img = decode(p.content, "exr32")[..., :3]
        assert np.array_equal(img[:, : W // 2], np.full((H, W // 2, 3), 0.5, np.float32))
        assert np.array_equal(img[:, W // 2 :], np.full((H, W // 2, 3), 0.25, np.float32))
        engine.release.set()
        stream = _events((await events).text)
        passes = [d for name, d in stream if name == "pass"]
        done = [d for name, d in stream if name == "done"]
        assert done and done[0]["status"] == "done", stream[-3:]
        stats = done[0]["stats"]
        # every pass from the one running when the stream opened (pass 3 at the latest) to
        # the last, in order, once each
        seen = [p["passes"] for p in passes]
        assert seen and seen[0] <= 3 and seen == list(range(seen[0], stats["passes"] + 1))
        assert all(p["metric"] == "rmse" and p["target"] == target for p in passes)
        means = [p["samples_mean"] for p in passes]
        assert means == sorted(means) and len(set(means)) == len(means)
        assert stats["stop_reason"] == "target" and stats["error_estimate"] <= target
        assert passes[-1]["estimate"] == stats["error_estimate"]
        # the right half never needed more than the first two samples: the mean is below
        # the maximum, which the left half took
        assert stats["samples_max"] > 2 and stats["samples_used"] < stats["samples_max"]
        job = (await c.get(f"/v1/jobs/{job_id}")).json()
        for key in ("passes", "samples_used", "error_metric", "error_estimate", "stop_reason"):
            assert job["stats"][key] == stats[key], key
        final = decode((await c.get(f"/v1/jobs/{job_id}/image?format=exr32")).content, "exr32")
        assert np.array_equal(final[:, W // 2 :, :3], np.full((H, W // 2, 3), 0.25, np.float32))
        # the left half: (0.75 + 0.25 + 0.5 (N - 2)) / N = 0.5 for any sample count N
        assert np.array_equal(final[:, : W // 2, :3], np.full((H, W // 2, 3), 0.5, np.float32))

    _run(tmp_path, engine, script)


def test_progressive_sync_renders_keep_the_sync_pool_limit(tmp_path: Path) -> None:
    engine = SampleEngine(delay_s=0.002)

    async def script(c: httpx.AsyncClient, state: Any) -> None:
        scenes = [_scene(720 + i, quality={"metric": "rmse", "target": 0.02}) for i in range(3)]
        rs = await asyncio.gather(
            *(
                c.post("/v1/render", json=s, headers={"Cache-Control": "no-cache, no-store"})
                for s in scenes
            )
        )
        for r in rs:
            assert r.status_code == 200, r.text
            assert int(r.headers["x-passes"]) >= 3
        assert engine.peak == 1  # limits.max_sync_renders = 1: one render at a time

    _run(tmp_path, engine, script, max_sync_renders=1)
