"""The Ray backend on a real Ray cluster on this machine (``ray.cluster_utils.Cluster``: a
head and worker nodes as separate raylets, token authentication on, as Ray 2.61 has it by
default). Each node's actor opens its own PoCL CPU device.

What is checked: images bit-identical to the local backend on the shipped examples, tiles
landing on every node, an actor killed mid-frame and a node removed mid-frame losing no
tile (each pixel exactly once), a node added mid-frame taking tiles, and the HTTP API end
to end on ``--backend ray`` (a batch of jobs).

Without Ray installed (the ``cluster`` extra) these tests skip, saying so; ``make test``
installs it, so in CI they run.
"""

from __future__ import annotations

import importlib.util
import os
import secrets
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("ray") is None:
    pytest.skip(
        "Ray is not installed (pip install '.[cluster]'); make test installs it",
        allow_module_level=True,
    )

from tessera.engine import DEFAULT_TILE, Engine  # noqa: E402
from tessera.examples import load_example  # noqa: E402
from tessera.imageio import read_image  # noqa: E402
from tessera.schedule.tiles import TilePolicy, check_coverage  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ("spec", "bench", "showcase", "tiny", "glass_tir")
NODE_ENV = {"TESSERA_DEVICES": "cpu", "POCL_MAX_PTHREAD_COUNT": "1"}  # one PoCL thread per node


def _api_servers():
    """tests/api/conftest.py (the real ``tessera serve`` child process), loaded by path as
    tests/client/live_servers.py does."""
    name = "_tessera_api_servers"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "tests" / "api" / "conftest.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def small(name: str, width: int = 160, height: int = 96):
    scene = load_example(name)
    return scene.model_copy(
        update={"image": scene.image.model_copy(update={"width": width, "height": height})}
    )


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    """A head and one worker node; the test process is the driver (token presented)."""
    import ray
    from ray.cluster_utils import Cluster

    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_TOKEN",)}
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)  # this cluster's token, no file
    c = Cluster(
        initialize_head=True,
        connect=False,
        enable_token_auth=True,
        head_node_args={"num_cpus": 1, "env_vars": dict(NODE_ENV), "include_dashboard": False},
    )
    # The driver joins while the head is the only node: with several raylets on one
    # address it may attach to any of them, and a node it is attached to cannot be removed.
    ray.init(address=c.address, namespace="tessera", log_to_driver=False)
    c.add_node(num_cpus=1, env_vars=dict(NODE_ENV))
    c.wait_for_nodes()
    try:
        yield c
    finally:
        ray.shutdown()
        c.shutdown()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def local() -> Iterator[Engine]:
    engine = Engine("cpu")
    yield engine
    engine.close()


def ray_engine(**kw) -> Engine:
    from tessera.schedule.cluster import RayScheduler

    kw.setdefault("policy", TilePolicy(base=32))
    return Engine(scheduler=RayScheduler("auto", **kw), stand_in=False)


def nodes_of(stats_or_devices) -> set[str]:
    return {label.split("/")[0] for label in stats_or_devices}


def test_images_identical_to_local_and_tiles_on_every_node(cluster, local) -> None:
    engine = ray_engine()
    try:
        devices = engine.devices()
        assert len(devices) == 2 and {d["backend"] for d in devices} == {"ray"}
        assert len({d["node_id"] for d in devices}) == 2, devices
        for name in EXAMPLES:
            scene = small(name)
            want = local.render(scene, tile_size=32).image
            got = engine.render(scene)
            assert np.array_equal(got.image, want), f"{name}: the Ray image differs from local"
            assert got.stats.tiles_rendered == got.stats.tiles  # none lost, none twice
        used = nodes_of(d["label"] for d in engine.devices() if d["tiles"] > 0)
        assert len(used) == 2, f"tiles landed on {used} only"
    finally:
        engine.close()


def test_adaptive_refinement_on_the_cluster(cluster, local) -> None:
    scene = small("bench").model_copy(update={})
    data = scene.model_dump()
    data["image"]["samples"] = 1
    data["image"]["adaptive"] = {"threshold": 0.05, "max_samples": 9}
    from tessera.scene.parse import parse_scene

    scene = parse_scene(data)
    engine = ray_engine()
    try:
        want = local.render(scene, tile_size=32)
        got = engine.render(scene)
        assert got.stats.refined_pixels == want.stats.refined_pixels > 0
        assert np.array_equal(got.image, want.image)
    finally:
        engine.close()


def _render_with_fault(engine: Engine, scene, fault, after: int):
    """Render ``scene`` on a thread; once ``after`` tiles have landed, run ``fault`` here
    (the main thread: Ray's node control installs signal handlers). Returns (result,
    tiles seen)."""
    seen: list = []
    landed = threading.Event()
    out: dict = {}

    def on_tile(t) -> None:
        seen.append(t)
        if len(seen) >= after:
            landed.set()

    def work() -> None:
        try:
            out["result"] = engine.render(scene, on_tile=on_tile)
        except BaseException as e:  # noqa: BLE001 - re-raised below
            out["error"] = e
        finally:
            landed.set()

    th = threading.Thread(target=work, daemon=True)
    th.start()
    landed.wait(120)
    assert "result" not in out and "error" not in out, "the frame ended before the fault"
    fault()
    th.join(300)
    assert not th.is_alive(), "the frame did not finish after the fault"
    if "error" in out:
        raise out["error"]
    return out["result"], seen


def test_actor_killed_mid_frame_loses_nothing(cluster, local) -> None:
    import ray

    scene = small("showcase", 320, 192)
    want = local.render(scene, tile_size=32).image
    engine = ray_engine()
    try:
        victim = engine.scheduler.runners[1]

        def kill() -> None:
            ray.kill(victim.actor, no_restart=False)  # Ray restarts it on its node

        result, seen = _render_with_fault(engine, scene, kill, after=8)
        assert np.array_equal(result.image, want)
        check_coverage([t.tile for t in seen], scene.image.width, scene.image.height)
        assert [t.tiles_done for t in seen] == list(range(1, len(seen) + 1))
        # The restarted actor comes back into service (recover) or is marked out with why.
        d = {x["label"]: x for x in engine.devices()}[victim.info.label]
        assert d["healthy"] or d["error"], d
        again = engine.render(small("spec"))
        assert np.array_equal(again.image, local.render(small("spec"), tile_size=32).image)
    finally:
        engine.close()


def test_node_removed_and_node_added_mid_frame(cluster, local) -> None:
    scene = small("showcase", 320, 192)
    want = local.render(scene, tile_size=32).image
    extra = cluster.add_node(num_cpus=1, env_vars=dict(NODE_ENV))
    cluster.wait_for_nodes()
    engine = ray_engine(poll_s=0.5)
    try:
        assert len(engine.devices()) == 3
        gone = next(r for r in engine.scheduler.runners if r.node["node_id"] == extra.node_id)

        result, seen = _render_with_fault(
            engine, scene, lambda: cluster.remove_node(extra), after=6
        )
        assert np.array_equal(result.image, want), "a node's death changed the image"
        check_coverage([t.tile for t in seen], scene.image.width, scene.image.height)
        deadline = time.monotonic() + 60
        while engine.scheduler.node_alive(extra.node_id) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not engine.scheduler.node_alive(extra.node_id)

        # A node that joins while a batch of frames runs takes tiles of the later frames.
        frames = [small("showcase", 320, 192), small("bench", 320, 192)]
        wants = [local.render(f, tile_size=32).image for f in frames]
        seen_by_frame: list[set[str]] = []
        started, stop = threading.Event(), threading.Event()
        out: dict = {}

        def batch() -> None:  # frames one after another until told to stop (at most 400)
            try:
                for i in range(400):
                    if stop.is_set():
                        break
                    devs: set[str] = set()
                    r = engine.render(
                        frames[i % 2],
                        on_tile=lambda t, devs=devs: (devs.add(t.device), started.set()),
                    )
                    seen_by_frame.append(devs)
                    assert np.array_equal(r.image, wants[i % 2]), f"frame {i} differs"
            except BaseException as e:  # noqa: BLE001 - re-raised below
                out["error"] = e
            finally:
                started.set()

        th = threading.Thread(target=batch, daemon=True)
        th.start()
        started.wait(60)
        node = cluster.add_node(num_cpus=1, env_vars=dict(NODE_ENV))  # here: the main thread
        joined_at = len(seen_by_frame)

        def new_labels() -> set[str]:
            return {
                r.info.label for r in engine.scheduler.runners if r.node["node_id"] == node.node_id
            }

        deadline = time.monotonic() + 90
        while th.is_alive() and time.monotonic() < deadline:
            if new_labels() & set().union(*seen_by_frame[joined_at:]):
                break
            time.sleep(0.1)
        stop.set()
        th.join(120)
        assert "error" not in out, out.get("error")
        assert new_labels(), "the scheduler never found the node that joined"
        later = set().union(*seen_by_frame[joined_at:])
        assert later & new_labels(), f"the node that joined at frame {joined_at} took no tile"
        assert gone.info.label not in later
    finally:
        engine.close()


def test_http_api_batch_on_the_ray_backend(cluster, local, tmp_path: Path) -> None:
    """``tessera serve --backend ray --ray-address ADDRESS`` as its own process (a second
    driver, presenting the token), a batch of jobs through the HTTP API."""
    import json

    start_server = _api_servers().start_server

    server = start_server(
        tmp_path / "data",
        args=["--backend", "ray", "--ray-address", cluster.address],
        env={"RAY_AUTH_TOKEN": os.environ["RAY_AUTH_TOKEN"]},
    )
    try:
        with server.client() as c:
            devices = c.get("/v1/devices").json()["devices"]
            assert len(devices) >= 2 and all(d["backend"] == "ray" and d["node"] for d in devices)
            scenes = [json.loads(small(n, 96, 64).model_dump_json()) for n in EXAMPLES[:4]]
            r = c.post("/v1/jobs", json={"scenes": scenes, "format": "exr32"})
            assert r.status_code == 202, r.text
            ids = [j["id"] for j in r.json()["jobs"]]
            deadline = time.monotonic() + 120
            states: dict[str, str] = {}
            while time.monotonic() < deadline:
                states = {i: c.get(f"/v1/jobs/{i}").json()["status"] for i in ids}
                if all(s in ("done", "failed", "canceled") for s in states.values()):
                    break
                time.sleep(0.2)
            assert set(states.values()) == {"done"}, states
            for i, name in zip(ids, EXAMPLES[:4], strict=True):
                got = read_image(c.get(f"/v1/jobs/{i}/image").content)
                want = local.render(small(name, 96, 64), tile_size=DEFAULT_TILE).image
                assert np.array_equal(got[..., :3], want), f"job {name}: the image differs"
    finally:
        code = server.stop()
        assert code in (0, -15), server.log()[-3000:]
