"""``tessera bench-cluster``: the Ray backend against the local one, on this machine.

Three configurations render the same compiled scene (the shipped ``bench`` example) at
each size, warm (programs built, launch shapes compiled, scene uploaded), ``repeats``
times each, interleaved round by round so drift in the machine's load hits all alike:

* ``local``: the local backend in this process, one PoCL device over every core;
* ``worker``: the same device in a render worker process (the service's default,
  ``schedule/isolated.py``): what isolation costs;
* ``ray-1``: a one-node Ray cluster (``ray start --head`` over every core), the same
  device behind the node's actor: what the Ray backend costs per tile;
* ``ray-2``: a two-node cluster, each node pinned to one core (``taskset`` and PoCL's
  ``POCL_MAX_PTHREAD_COUNT=1``): tiles split over two machines' worth of devices.

The clusters are real: ``ray start --block`` processes with token authentication (a
fresh token, presented by this process as the driver), stopped at the end. The report
gives medians of wall seconds per frame, rays/s, the Ray backend's loss against local
and its overhead per tile, and which node took how many tiles.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SIZES = ((1280, 720), (3840, 2160))
QUICK_SIZES = ((320, 180),)
START_TIMEOUT_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RayNodes:
    """``ray start --block`` processes (a head, then workers) of one cluster on this
    machine; ``stop`` ends them and everything they started."""

    def __init__(self, token: str, temp_dir: Path) -> None:
        self.token = token
        self.temp_dir = temp_dir
        self.port = _free_port()
        self.procs: list[subprocess.Popen] = []
        self.logs: list[Path] = []
        self.ray = str(Path(sys.executable).with_name("ray"))
        if not Path(self.ray).exists():
            self.ray = shutil.which("ray") or "ray"

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def _start(self, args: list[str], cores: str | None, log: Path) -> None:
        env = dict(os.environ, RAY_AUTH_TOKEN=self.token)
        cmd = [self.ray, "start", "--block", "--disable-usage-stats", *args]
        if cores is not None:
            env["POCL_MAX_PTHREAD_COUNT"] = str(len(cores.split(",")))
            cmd = ["taskset", "-c", cores, *cmd]
        self.logs.append(log)
        with open(log, "ab") as f:
            self.procs.append(
                subprocess.Popen(
                    cmd, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True
                )
            )

    def head(self, cores: str | None = None) -> None:
        self._start(
            [
                "--head",
                f"--port={self.port}",
                "--include-dashboard=false",
                f"--temp-dir={self.temp_dir}",
                "--num-cpus=1",
            ],
            cores,
            self.temp_dir.parent / "head.log",
        )

    def worker(self, cores: str | None = None) -> None:
        n = len(self.procs)
        self._start(
            [f"--address={self.address}", "--num-cpus=1"],
            cores,
            self.temp_dir.parent / f"worker{n}.log",
        )

    def wait_nodes(self, count: int) -> None:
        """Until ``count`` nodes are alive (asked through ``ray status``-free polling)."""
        import ray

        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            for p, log in zip(self.procs, self.logs, strict=True):
                if p.poll() is not None:
                    tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
                    raise RuntimeError(f"a ray node exited ({p.returncode}):\n{tail}")
            try:
                if not ray.is_initialized():
                    ray.init(
                        address=self.address,
                        namespace="tessera",
                        log_to_driver=False,
                        logging_level="WARNING",
                    )
                if sum(1 for n in ray.nodes() if n.get("Alive")) >= count:
                    return
            except Exception:  # noqa: BLE001 - the head is still starting
                pass
            time.sleep(0.5)
        raise RuntimeError(f"{count} ray node(s) did not come up in {START_TIMEOUT_S:.0f} s")

    def stop(self) -> None:
        import ray

        if ray.is_initialized():
            ray.shutdown()
        for p in reversed(self.procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in self.procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)


def _frame(engine, cs) -> dict[str, Any]:
    t0 = time.perf_counter()
    r = engine.render_compiled(cs)
    wall = time.perf_counter() - t0
    return {
        "wall": wall,
        "rays": r.stats.rays,
        "tiles": r.stats.tiles_rendered,
        "per_device": dict(r.stats.tiles_per_device),
    }


def measure(sizes=SIZES, repeats: int = 5, scene: str = "bench") -> dict[str, Any]:
    """Run the three configurations; returns the report (see the module doc)."""
    import numpy as np

    from ..engine import Engine
    from ..schedule.choice import open_scheduler
    from ..settings import Settings
    from .devices import load_scene_at

    def engine(**choice: Any) -> Engine:
        """An engine on the scheduler the service would open for these settings (the CPU
        device; tile_size None: each backend's own tile)."""
        settings = Settings(devices="cpu", tile_size=None, **choice)
        return Engine(scheduler=open_scheduler(settings), stand_in=False)

    token = secrets.token_hex(32)
    os.environ["RAY_AUTH_TOKEN"] = token  # this process is the clusters' driver
    local = engine(backend="local", isolate_renders=False)
    scenes = {f"{w}x{h}": local.compile(load_scene_at(scene, w, h)) for w, h in sizes}
    runs: dict[str, dict[str, list[dict]]] = {}
    images: dict[str, dict[str, Any]] = {}
    work = Path(
        tempfile.mkdtemp(prefix="tbc", dir="/tmp")
    )  # Ray's socket paths must stay < 108 bytes
    try:
        configs = {"ray-1": [None], "ray-2": ["0", "1"]}
        engines: dict[str, Any] = {"local": local}
        # The service's default: the same device in a render worker process.
        worker = engines["worker"] = engine(backend="local", isolate_renders=True)
        for key, cs in scenes.items():
            images.setdefault(key, {})["worker"] = worker.render_compiled(cs).image
            worker.render_compiled(cs)
        for _ in range(repeats):
            for key, cs in scenes.items():
                for cfg in ("local", "worker"):
                    runs.setdefault(cfg, {}).setdefault(key, []).append(_frame(engines[cfg], cs))
        worker.close()
        clusters: dict[str, RayNodes] = {}
        for name, cores in configs.items():  # one cluster at a time (one Ray driver)
            (work / name).mkdir(parents=True)
            nodes = RayNodes(token, work / name / "r")
            clusters[name] = nodes
            try:
                nodes.head(cores[0])
                nodes.wait_nodes(1)  # a worker's ray start needs the head up
                for c in cores[1:]:
                    nodes.worker(c)
                nodes.wait_nodes(len(cores))
                eng = engine(backend="ray", ray_address=nodes.address)
                engines[name] = eng
                for key, cs in scenes.items():  # warm: build, launch shapes, scene upload
                    images.setdefault(key, {})[name] = eng.render_compiled(cs).image
                    eng.render_compiled(cs)
                for _ in range(repeats):
                    for key, cs in scenes.items():
                        for cfg in ("local", name):
                            runs.setdefault(cfg, {}).setdefault(key, []).append(
                                _frame(engines[cfg], cs)
                            )
                eng.close()
            finally:
                nodes.stop()
        for key, cs in scenes.items():
            images[key]["local"] = local.render_compiled(cs).image
    finally:
        local.close()
        shutil.rmtree(work, ignore_errors=True)

    out: dict[str, Any] = {"scene": scene, "repeats": repeats, "sizes": {}}
    for key in scenes:
        row: dict[str, Any] = {}
        base = statistics.median(r["wall"] for r in runs["local"][key])
        for cfg, per in runs.items():
            walls = [r["wall"] for r in per[key]]
            med = statistics.median(walls)
            tiles = per[key][0]["tiles"]
            nodes_tiles: dict[str, int] = {}
            for dev, n in per[key][-1]["per_device"].items():
                node = dev.split("/")[0] if cfg.startswith("ray") else cfg
                nodes_tiles[node] = nodes_tiles.get(node, 0) + n
            row[cfg] = {
                "wall_median_s": round(med, 5),
                "wall_min_s": round(min(walls), 5),
                "mrays_per_s": round(per[key][0]["rays"] / med / 1e6, 2),
                "throughput_vs_local": round(base / med, 4),
                "tiles": tiles,
                "overhead_per_tile_ms": round((med - base) / tiles * 1e3, 3),
                "tiles_per_node": nodes_tiles,
                "bit_identical_to_local": bool(
                    np.array_equal(images[key][cfg], images[key]["local"])
                ),
            }
        out["sizes"][key] = row
    return out


def report_markdown(res: dict[str, Any]) -> str:
    lines = [
        f"Scene `{res['scene']}`, medians of {res['repeats']} warm frames per configuration, interleaved.",
        "",
        "| size | config | wall (s) | Mrays/s | throughput vs local | overhead/tile (ms) | tiles per node | identical |",
        "|---|---|---:|---:|---:|---:|---|---|",
    ]
    for key, row in res["sizes"].items():
        for cfg, r in row.items():
            nodes = ", ".join(f"{n}: {c}" for n, c in r["tiles_per_node"].items())
            lines.append(
                f"| {key} | {cfg} | {r['wall_median_s']:.4f} | {r['mrays_per_s']:.1f} | "
                f"{r['throughput_vs_local']:.3f} | {r['overhead_per_tile_ms']:+.3f} | {nodes} | "
                f"{'yes' if r['bit_identical_to_local'] else 'NO'} |"
            )
    return "\n".join(lines)


def main(out: str | None, quick: bool = False, repeats: int | None = None) -> int:
    try:
        import ray  # noqa: F401
    except ImportError:
        print("tessera bench-cluster: needs Ray: pip install 'tessera[cluster]'", file=sys.stderr)
        return 1
    if shutil.which("taskset") is None:
        print(
            "tessera bench-cluster: needs taskset (util-linux) to pin nodes to cores",
            file=sys.stderr,
        )
        return 1
    load = os.getloadavg()
    res = measure(QUICK_SIZES if quick else SIZES, repeats or (2 if quick else 5))
    res["load_before"] = load
    text = report_markdown(res)
    print(text)
    if out:
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        (d / "cluster.json").write_text(json.dumps(res, indent=2))
        (d / "cluster.md").write_text(text + "\n")
    return 0
