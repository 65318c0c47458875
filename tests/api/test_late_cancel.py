"""A cancel that lands after the last tile (in process, fake engine, no OpenCL).

``DELETE /v1/jobs/{id}`` marks the job canceled in the store first and then sets the
runner's cancel switch, so the render can finish between the two: the runner must then
neither store the canceled job's result (a later submit of the same scene would be served
it as a cache hit) nor count it as done. A cancel landing while the result is written
makes ``store.finish`` answer False: that job is canceled, not done."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from fake_engine import FakeEngine
from helpers import spec_scene
from tessera.jobs import EngineSlot, EventHub, JobRunner, JobStore, NewJob, ResultStore


class CancelAfterLastTile(FakeEngine):
    """Renders the whole image, then the API's store.cancel lands before the runner's."""

    def __init__(self, store: JobStore):
        super().__init__()
        self.store = store
        self.job_id = ""

    def render(self, scene, **kw):
        result = super().render(scene, **kw)
        rec, before = self.store.cancel(self.job_id)
        assert before == "running" and rec.status == "canceled"
        return result


class CancelDuringWrite(ResultStore):
    """The cancel lands after the result files are written, before store.finish."""

    store: JobStore
    job_id = ""

    def write_job_result(self, *a, **kw):
        out = super().write_job_result(*a, **kw)
        self.store.cancel(self.job_id)
        return out


def _job() -> NewJob:
    from tessera.api.scenes import accept_scene
    from tessera.settings import Limits

    acc = accept_scene(spec_scene(8, 8), Limits(), None)
    return NewJob(acc.canonical, acc.digest, 8, 8, "png")


def _run(tmp_path: Path, engine: FakeEngine, results: ResultStore, store: JobStore, job_id: str):
    observed: list[tuple[str, str]] = []
    slot = EngineSlot()
    slot.set(engine)
    runner = JobRunner(
        store=store,
        results=results,
        engines=slot,
        hub=EventHub(),
        encode=lambda img, fmt, enc, stats: b"png:" + np.asarray(img).tobytes()[:16],
        max_running=1,
        max_attempts=3,
        progress_interval_s=0.0,
        observe=lambda kind, status, stats: observed.append((kind, status)),
    )
    runner.start()
    try:
        deadline = time.monotonic() + 30
        while not observed and time.monotonic() < deadline:  # the runner's final word
            time.sleep(0.01)
        assert observed, "the runner never finished the job"
    finally:
        runner.stop()
    return observed


def test_cancel_after_the_last_tile_stores_no_result(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "jobs.sqlite3")
    results = ResultStore(tmp_path / "results", tmp_path / "cache", cache_max_bytes=0)
    engine = CancelAfterLastTile(store)
    job = _job()
    (rec,), _ = store.submit([job], max_queued=10)
    engine.job_id = rec.id
    try:
        observed = _run(tmp_path, engine, results, store, rec.id)
        assert engine.calls == 1
        after = store.get(rec.id)
        assert after.status == "canceled" and after.result_path is None
        assert observed == [("job", "canceled")]
        # nothing a later submit of the same scene could be served from
        assert results.find(job.scene_hash, "png") is None
        assert not [p for p in (tmp_path / "results").rglob("*") if p.is_file()]
    finally:
        store.close()


def test_cancel_during_the_result_write_is_not_counted_done(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "jobs.sqlite3")
    results = CancelDuringWrite(tmp_path / "results", tmp_path / "cache", cache_max_bytes=0)
    results.store = store
    (rec,), _ = store.submit([_job()], max_queued=10)
    results.job_id = rec.id
    try:
        observed = _run(tmp_path, FakeEngine(), results, store, rec.id)
        after = store.get(rec.id)
        assert after.status == "canceled" and after.result_path is None
        assert observed == [("job", "canceled")]  # finish() said False: not done
    finally:
        store.close()
