"""A stored linear result (``.npy``) whose values changed but whose shape and dtype did not
is refused by its checksum alone (jobs/results.py): the shape check cannot see it, so
without this test turning the checksum off would pass everything."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import Server, start_server
from helpers import decode, spec_scene, submit, wait_job
from tessera.jobs import ResultStore


def _tampered(npy: Path) -> np.ndarray:
    """Rewrite ``npy`` as a valid array of the same shape and dtype, other values."""
    stored = np.load(npy)
    other = (stored + np.float32(0.25)).astype(np.float32)
    assert other.shape == stored.shape and other.dtype == stored.dtype
    np.save(npy, other)
    return other


def test_same_shape_other_values_is_refused_by_the_store(tmp_path: Path) -> None:
    rs = ResultStore(tmp_path / "results", tmp_path / "cache", cache_max_bytes=10**6)
    image = np.full((4, 6, 3), 0.5, np.float32)
    rs.write_job_result("a" * 64, "png", b"img", image, {})
    np.testing.assert_array_equal(rs.linear_image("a" * 64, shape=(4, 6)), image)
    npy = next((tmp_path / "results").glob("*/*.npy"))
    _tampered(npy)
    assert rs.linear_image("a" * 64, shape=(4, 6)) is None
    assert not npy.exists()  # dropped, so the job renders it again


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    srv = start_server(tmp_path_factory.mktemp("checksum") / "data")
    try:
        yield srv
    finally:
        srv.stop()


def test_same_shape_other_values_is_never_served(server: Server) -> None:
    scene = spec_scene(20, 12)
    scene["image"]["background"] = [0.15, 0.3, 0.05]
    with server.client() as c:
        job = wait_job(c, submit(c, {"scene": scene})["id"])
        good = decode(c.get(f"/v1/jobs/{job['id']}/image?format=exr").content, "exr")
        npy = server.data_dir / "results" / job["scene_hash"][:2] / f"{job['scene_hash']}.npy"
        _tampered(npy)
        r = c.get(f"/v1/jobs/{job['id']}/image?format=tiff")  # a format encoded from the .npy
        assert r.status_code == 409 and "checksum" in r.text, r.text
        wait_job(c, job["id"])  # re-rendered from the scene
        r = c.get(f"/v1/jobs/{job['id']}/image?format=exr")
        assert r.status_code == 200
        np.testing.assert_array_equal(decode(r.content, "exr"), good)
