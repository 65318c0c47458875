"""docs/cluster.md's recipe, end to end on this machine: one Ray cluster (a head raylet,
token authentication on), one real PostgreSQL, one shared results folder, and two
``tessera serve --backend ray`` processes, each a driver of the same cluster. Jobs
submitted round-robin to both all finish once (attempts 1), with the images the local
backend renders, and are read from either server.

Without Ray (the ``cluster`` extra) or PostgreSQL it skips, saying so."""

from __future__ import annotations

import importlib.util
import json
import os
import secrets
import time
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("ray") is None:
    pytest.skip(
        "Ray is not installed (pip install '.[cluster]'); make test installs it",
        allow_module_level=True,
    )

from real_servers import servers  # noqa: E402
from tessera.engine import DEFAULT_TILE, Engine  # noqa: E402
from tessera.examples import load_example  # noqa: E402
from tessera.imageio import read_image  # noqa: E402

NODE_ENV = {"TESSERA_DEVICES": "cpu", "POCL_MAX_PTHREAD_COUNT": "1"}


def _scene(name: str, k: int):
    scene = load_example(name)
    image = scene.image.model_copy(
        update={"width": 64, "height": 48, "background": (0.0, 0.0, 0.01 * k)}
    )
    return scene.model_copy(update={"image": image})


def test_two_api_servers_drive_one_ray_cluster_on_one_postgres(pg_server, tmp_path: Path) -> None:
    from ray.cluster_utils import Cluster

    token = secrets.token_hex(32)
    saved = os.environ.get("RAY_AUTH_TOKEN")
    os.environ["RAY_AUTH_TOKEN"] = token
    cluster = Cluster(
        initialize_head=True,
        connect=False,
        enable_token_auth=True,
        head_node_args={"num_cpus": 1, "env_vars": dict(NODE_ENV), "include_dashboard": False},
    )
    env = {
        "RAY_AUTH_TOKEN": token,
        "TESSERA_DATABASE__URL": pg_server.create_database(),
        "TESSERA_SHARED_DIR": str(tmp_path / "shared"),
    }
    args = ["--backend", "ray", "--ray-address", cluster.address]
    started = []
    try:
        for name in ("a", "b"):
            started.append(servers.start_server(tmp_path / name, env=env, args=args))
        clients = [s.client() for s in started]
        scenes = [_scene(n, k) for k, n in enumerate(("spec", "tiny", "spec", "tiny"))]
        ids = []
        for k, scene in enumerate(scenes):
            body = {"scene": json.loads(scene.model_dump_json()), "format": "exr32"}
            r = clients[k % 2].post("/v1/jobs", json=body)
            assert r.status_code == 202, r.text
            ids.append(r.json()["ids"][0])
        deadline = time.monotonic() + 180
        jobs: dict = {}
        while time.monotonic() < deadline:
            jobs = {i: clients[0].get(f"/v1/jobs/{i}").json() for i in ids}
            if all(j["status"] in ("done", "failed", "canceled") for j in jobs.values()):
                break
            time.sleep(0.2)
        assert [j["status"] for j in jobs.values()] == ["done"] * 4, jobs
        assert all(j["attempts"] == 1 for j in jobs.values())  # none started twice
        for c in clients:
            assert c.get("/readyz").json()["database"]["backend"] == "postgresql"
            devices = c.get("/v1/devices").json()["devices"]
            assert devices and all(d["backend"] == "ray" for d in devices)
        local = Engine("cpu")
        try:
            for k, (job_id, scene) in enumerate(zip(ids, scenes, strict=True)):
                got = read_image(clients[(k + 1) % 2].get(f"/v1/jobs/{job_id}/image").content)
                want = local.render(scene, tile_size=DEFAULT_TILE).image
                assert np.array_equal(got[..., :3], want), f"job {k}: the image differs"
        finally:
            local.close()
        for c in clients:
            c.close()
    finally:
        for s in started:
            s.stop()
        cluster.shutdown()
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN", None)
        else:
            os.environ["RAY_AUTH_TOKEN"] = saved
