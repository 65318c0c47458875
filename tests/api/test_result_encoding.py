"""One encoder of results: a sync render's PNG, a job's PNG and the CLI's file carry the
same metadata (jobs/results.encode_result, one stats -> metadata picker)."""

from __future__ import annotations

import json
import subprocess
import sys

import httpx
from helpers import spec_scene, submit, variant, wait_job
from tessera.imageio import read_image, read_metadata
from tessera.jobs.results import RESULT_META_KEYS

NO_CACHE = {"Cache-Control": "no-cache, no-store"}
# what differs between two renders of one scene: timings, the kernel cache
VARIES = {"render_seconds", "compile_seconds", "total_seconds", "rays_per_second", "compile_cache"}


def _tessera_meta(png: bytes) -> dict:
    meta = read_metadata(png)
    return {k.removeprefix("tessera:"): v for k, v in meta.items() if k.startswith("tessera:")}


def test_sync_and_job_png_carry_the_same_metadata(client: httpx.Client, tmp_path) -> None:
    scene = variant(spec_scene(48, 32, max_depth=2), 901)
    r = client.post("/v1/render?format=png", json=scene, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    sync = _tessera_meta(r.content)
    job = submit(client, {"scene": scene, "format": "png"})
    wait_job(client, job["id"])
    j = client.get(f"/v1/jobs/{job['id']}/image")
    assert j.status_code == 200
    from_job = _tessera_meta(j.content)
    assert set(sync) == set(from_job)
    for key in ("width", "height", "samples", "max_depth", "rays", "encoding", "features"):
        assert key in sync, key
    assert {k: v for k, v in sync.items() if k not in VARIES} == {
        k: v for k, v in from_job.items() if k not in VARIES
    }
    assert sync["max_depth"] == "2" and sync["width"] == "48" and sync["encoding"] == "srgb"
    assert (read_image(r.content) == read_image(j.content)).all()

    # the CLI writes the same keys, plus the scene's file name
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene))
    out = tmp_path / "s.png"
    subprocess.run(
        [sys.executable, "-m", "tessera.cli", "render", str(path), "-o", str(out), "-q"],
        check=True,
        timeout=300,
    )
    cli = _tessera_meta(out.read_bytes())
    assert set(cli) - {"renderer", "scene"} == set(sync)
    assert cli["scene"] == str(path)
    assert set(sync) - {"tessera_version", "encoding"} <= set(RESULT_META_KEYS)
