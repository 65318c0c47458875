"""Multi-device benchmark: throughput on 1 vs 2 devices, tile sizes, scheduler overhead.

``tessera bench-devices`` (or ``python -m tessera.bench.devices``) renders one scene (the
shipped ``bench`` example by default, 1280x720) through the engine's scheduler on each
*device configuration*, at each tile size, ``--repeats`` times, and prints a table of
medians:

* **configurations**: one PoCL CPU device (``--devices 0``); two PoCL devices (``0,1``
  under ``POCL_DEVICES="pthread pthread"``: two devices sharing PoCL's one thread pool);
  two sub-devices of the CPU by device fission (``0/2``: half the compute units each).
  PoCL reads ``POCL_DEVICES`` at platform start, so the measurements run in one child
  process with it set, each configuration an engine of its own, and the runs are
  interleaved (repeat, tile size, configuration): load from other work on the machine
  falls on every configuration alike, not on whichever happened to run last.
* **per run**: wall time (submit to the last tile landed), the process's CPU time over the
  same span (``time.process_time``: every thread, PoCL's workers included, so it stays
  honest when other work shares the machine), Mpixel/s and Mrays/s on wall time and
  Mpixel per CPU-second, the tiles each device took.
* **scheduler overhead** at the default tile size, on one device: the share of the wall
  time the device was *not* inside a tile launch (picking, landing, callbacks, wake-ups);
  the scheduled render against a bare loop calling ``DeviceRunner.render_tile`` over the
  same tiles on a thread (wall and CPU, interleaved run by run: noisy on a loaded
  machine); and the scheduler's own CPU per tile with a device that renders instantly,
  as a share of the real render.

Every number is a median over the repeats; a shared machine is noisy, so compare CPU-time
columns where wall times disagree.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

TILES = (16, 32, 64, 128, 256)
POCL_DEVICES = "pthread pthread"  # the measuring process's PoCL devices: two CPU devices


@dataclass(frozen=True)
class DeviceConfig:
    """A device configuration: a Tessera device spec and what it means."""

    name: str
    spec: str  # TESSERA_DEVICES / --devices, under the measuring process's POCL_DEVICES
    description: str


CONFIGS: dict[str, DeviceConfig] = {
    "one": DeviceConfig("one", "0", "1 PoCL CPU device"),
    "two": DeviceConfig("two", "0,1", "2 PoCL devices (pthread x2, one pool)"),
    "fission": DeviceConfig("fission", "0/2", "2 sub-devices of the CPU (fission)"),
}


def _median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def load_scene_at(scene: str, width: int | None, height: int | None):
    """An example name (``bench``) or a scene file, at ``width`` x ``height`` where given."""
    from importlib import resources

    from ..scene.parse import load_scene, parse_scene

    path = Path(scene)
    if not path.exists():
        path = Path(str(resources.files("tessera.examples").joinpath(f"{scene}.json")))
    sc = load_scene(path)
    if width or height:
        data = sc.model_dump(mode="json", exclude_none=True)
        data["image"].update({k: v for k, v in (("width", width), ("height", height)) if v})
        sc = parse_scene(data)
    return sc


class _NullRunner:
    """A device that renders instantly (zeros): what is left of a render is the scheduler's
    own cost (pick, cut, land, count)."""

    def __init__(self) -> None:
        import numpy as np

        from ..device.info import DeviceCounters, DeviceInfo

        self.info = DeviceInfo(0, "null", "none", "cpu", 1, False)
        self.healthy, self.error = True, None
        self.counters = DeviceCounters()
        self._zeros = np.zeros((1024, 1024, 3), dtype=np.float32)

    def ready(self, features: Any) -> bool:
        return True

    def prepare(self, cs: Any, tile_size: int | None) -> str:
        return "memory"

    def prepare_in_background(self, cs: Any, tile_size: int) -> None:
        pass

    def render(self, cs: Any, item: Any, tile_size: int, samples: int) -> tuple[Any, int, None]:
        t = item.tile
        return self._zeros[: t.h, : t.w], t.w * t.h, None

    def recover(self, error: BaseException) -> bool:
        return False

    def describe(self) -> dict:
        return {}


def scheduler_cost(cs: Any, tile: int, repeats: int = 5) -> dict[str, float]:
    """Seconds of CPU and wall per tile that the scheduler itself spends on a frame of
    ``cs`` at ``tile`` (a null device; medians of ``repeats`` frames)."""
    from ..schedule.scheduler import Frame, LocalScheduler

    sched = LocalScheduler([_NullRunner()])
    try:
        walls, cpus = [], []
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            n = len(sched.submit(Frame(cs, cs.samples, tile_size=tile)).wait())
            walls.append((time.perf_counter() - w0) / n)
            cpus.append((time.process_time() - c0) / n)
        return {"wall_per_tile": _median(walls), "cpu_per_tile": _median(cpus)}
    finally:
        sched.close()


def _timed(engine, cs, tile: int) -> dict[str, float]:
    """One scheduled render of ``cs`` at ``tile``: wall, CPU, busy and kernel seconds."""
    from ..schedule.scheduler import Frame

    w0, c0 = time.perf_counter(), time.process_time()
    h = engine.scheduler.submit(Frame(cs, cs.samples, tile_size=tile))
    results = h.wait()
    w1, c1 = time.perf_counter(), time.process_time()
    return {
        "wall": w1 - w0,
        "cpu": c1 - c0,
        "rays": h.rays,
        "busy": sum(r.seconds for r in results),
        "kernel": h.kernel_seconds,
        "tiles": len(results),
        **{f"dev:{d}": n for d, n in h.tiles_per_device.items()},
    }


def measure(
    specs: dict[str, str],
    scene: str = "bench",
    *,
    width: int | None = None,
    height: int | None = None,
    tiles: tuple[int, ...] = TILES,
    repeats: int = 5,
    overhead: str | None = "one",
) -> dict[str, Any]:
    """Render ``scene`` in this process on each configuration of ``specs`` (name -> device
    spec), every tile size, ``repeats`` times, interleaved; per configuration and tile size
    the medians. With ``overhead`` (a configuration name) also the scheduler's overhead on
    that configuration's first device at the default tile size."""
    from ..engine import DEFAULT_TILE, Engine
    from ..schedule.scheduler import Frame
    from ..schedule.tiles import split_tiles

    engines = {name: Engine(spec) for name, spec in specs.items()}
    try:
        first = next(iter(engines.values()))
        cs = first.compile(load_scene_at(scene, width, height))
        for engine in engines.values():  # build and compile every launch shape before timing
            for tile in (*tiles, DEFAULT_TILE):
                f = Frame(cs, cs.samples, tile_size=tile)
                engine.scheduler.prepare(f)
                engine.scheduler.submit(f).wait()
        runs: dict[tuple[str, int], list[dict[str, float]]] = {
            (n, t): [] for n in engines for t in tiles
        }
        bare: list[tuple[float, float]] = []
        sched: list[tuple[float, float, float]] = []
        probe = engines.get(overhead) if overhead else None
        if probe is not None:
            runner = probe.scheduler.runners[0]  # the local device itself
            bp = runner.program(cs.features)
            default_tiles = split_tiles(cs.width, cs.height, DEFAULT_TILE)
        for _ in range(repeats):
            for tile in tiles:
                for name, engine in engines.items():
                    runs[(name, tile)].append(_timed(engine, cs, tile))
            if probe is not None:
                # The same tiles through a bare loop on a thread of its own (as every device
                # worker is: the main thread runs the same loop a few % faster here), then
                # through the scheduler.
                def loop() -> None:
                    for t in default_tiles:
                        runner.render_tile(cs, t.x, t.y, t.w, t.h, DEFAULT_TILE, cs.samples, bp=bp)
                    runner.collect_launches()

                w0, c0 = time.perf_counter(), time.process_time()
                th = threading.Thread(target=loop)
                th.start()
                th.join()
                bare.append((time.perf_counter() - w0, time.process_time() - c0))
                r = _timed(probe, cs, DEFAULT_TILE)
                sched.append((r["wall"], r["cpu"], r["busy"]))
        out: dict[str, Any] = {
            "scene": scene,
            "width": cs.width,
            "height": cs.height,
            "samples": cs.samples,
            "repeats": repeats,
            "default_tile": DEFAULT_TILE,
            "configs": {},
        }
        for name, engine in engines.items():
            c: dict[str, Any] = {
                "spec": specs[name],
                "tiles": {},
                "devices": [d["label"] for d in engine.devices()],
            }
            for tile in tiles:
                rs = runs[(name, tile)]
                keys = sorted({k for r in rs for k in r})
                c["tiles"][str(tile)] = {k: _median([r.get(k, 0.0) for r in rs]) for k in keys}
            out["configs"][name] = c
        if bare and sched and overhead:
            bw, bc = _median([b[0] for b in bare]), _median([b[1] for b in bare])
            sw, sc = _median([s[0] for s in sched]), _median([s[1] for s in sched])
            own = scheduler_cost(cs, DEFAULT_TILE, repeats)
            n = len(default_tiles)
            out["configs"][overhead]["overhead"] = {
                "bare_wall": bw,
                "bare_cpu": bc,
                "sched_wall": sw,
                "sched_cpu": sc,
                "gap_pct": 100 * _median([(s[0] - s[2]) / s[0] for s in sched]),
                "wall_pct": 100 * (sw - bw) / bw,
                "cpu_pct": 100 * (sc - bc) / bc,
                "own_cpu_per_tile": own["cpu_per_tile"],
                "own_pct": 100 * own["cpu_per_tile"] * n / sw,
            }
        return out
    finally:
        for engine in engines.values():
            engine.close()


def bench(
    configs: list[str] | None = None, *, pocl_devices: str = POCL_DEVICES, **kw: Any
) -> list[dict[str, Any]]:
    """Measure the configurations (default: all of ``CONFIGS``) in one child process with
    ``POCL_DEVICES=pocl_devices``; one result dict per configuration, in order."""
    names = configs or list(CONFIGS)
    env = dict(os.environ)
    env["POCL_DEVICES"] = pocl_devices
    env.pop("TESSERA_DEVICES", None)
    request = json.dumps(
        {
            "specs": {n: CONFIGS[n].spec for n in names},
            **kw,
            "tiles": list(kw.get("tiles", TILES)),
            "overhead": "one" if "one" in names else None,
        }
    )
    p = subprocess.run(
        [sys.executable, "-m", "tessera.bench.devices", "--child", request],
        env=env,
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({p.returncode}):\n{p.stderr[-4000:]}")
    data = json.loads(p.stdout.strip().splitlines()[-1])
    results = []
    for n in names:
        r = {k: v for k, v in data.items() if k != "configs"}
        r.update(data["configs"][n])
        r["config"], r["description"] = n, CONFIGS[n].description
        results.append(r)
    return results


def format_table(results: list[dict[str, Any]]) -> str:
    """The results as a text table (medians), one row per configuration and tile size."""
    if not results:
        return "no results"
    r0 = results[0]
    npix = r0["width"] * r0["height"]
    one = {t: v for t, v in r0["tiles"].items()} if r0["config"] == "one" else None
    lines = [
        f"scene {r0['scene']} {r0['width']}x{r0['height']}, {r0['samples']} spp; "
        f"medians of {r0['repeats']} interleaved runs; wall = submit to last tile, cpu = "
        "process CPU time (all threads)",
        "",
        f"{'configuration':<40} {'tile':>4} {'tiles':>5} {'wall ms':>8} {'cpu ms':>7} "
        f"{'Mpix/s':>7} {'Mray/s':>7} {'Mpix/cpu-s':>10} {'vs 1 (wall)':>11} "
        f"{'vs 1 (cpu)':>10}  tiles per device",
    ]
    for r in results:
        for tile, v in r["tiles"].items():
            rel_w = rel_c = ""
            if one is not None and tile in one and r is not r0:
                rel_w = f"{100 * (one[tile]['wall'] / v['wall'] - 1):+.1f}%"
                rel_c = f"{100 * (one[tile]['cpu'] / v['cpu'] - 1):+.1f}%"
            share = "/".join(str(int(v[k])) for k in sorted(v) if k.startswith("dev:"))
            mark = "*" if int(tile) == r["default_tile"] else " "
            lines.append(
                f"{r['description']:<40} {tile:>4}{mark}{int(v['tiles']):>5} {1e3 * v['wall']:>8.1f} "
                f"{1e3 * v['cpu']:>7.1f} {npix / v['wall'] / 1e6:>7.2f} "
                f"{v['rays'] / v['wall'] / 1e6:>7.2f} {npix / v['cpu'] / 1e6:>10.2f} "
                f"{rel_w:>11} {rel_c:>10}  {share}"
            )
    lines.append("")
    lines.append("* the default tile size; 'vs 1' is throughput against one device (+ is faster)")
    for r in results:
        o = r.get("overhead")
        if o:
            lines.append(
                f"scheduler overhead, {r['description']}, tile {r['default_tile']}: device idle "
                f"between launches {o['gap_pct']:.2f}% of wall; scheduled vs a bare render_tile "
                f"loop: wall {o['wall_pct']:+.2f}% ({1e3 * o['sched_wall']:.1f} vs "
                f"{1e3 * o['bare_wall']:.1f} ms), cpu {o['cpu_pct']:+.2f}% "
                f"({1e3 * o['sched_cpu']:.1f} vs {1e3 * o['bare_cpu']:.1f} ms); the "
                f"scheduler's own CPU (null device) {1e6 * o['own_cpu_per_tile']:.1f} us per "
                f"tile = {o['own_pct']:.2f}% of the render"
            )
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The benchmark's options (shared by the CLI and ``python -m``)."""
    p.add_argument("--scene", default="bench", help="example name or scene file (default bench)")
    p.add_argument("--width", type=int, help="override the image width")
    p.add_argument("--height", type=int, help="override the image height")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per point (default 5)")
    p.add_argument(
        "--tiles",
        default=",".join(map(str, TILES)),
        help="comma list of tile sizes (default 16,32,64,128,256)",
    )
    p.add_argument(
        "--configs",
        default=",".join(CONFIGS),
        help=f"comma list of configurations: {', '.join(CONFIGS)}",
    )
    p.add_argument(
        "--pocl-devices",
        default=POCL_DEVICES,
        help=f"POCL_DEVICES of the measuring process (default {POCL_DEVICES!r})",
    )
    p.add_argument("--quick", action="store_true", help="640x360, 3 repeats")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")


def main_args(args: argparse.Namespace) -> int:
    """Run the benchmark from parsed arguments; prints the table."""
    tiles = tuple(int(t) for t in args.tiles.split(",") if t.strip())
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        print(
            f"unknown configuration(s): {', '.join(unknown)}; known: {', '.join(CONFIGS)}",
            file=sys.stderr,
        )
        return 2
    width, height, repeats = args.width, args.height, args.repeats
    if args.quick:
        width, height, repeats = width or 640, height or 360, min(repeats, 3)
    results = bench(
        configs,
        pocl_devices=args.pocl_devices,
        scene=args.scene,
        width=width,
        height=height,
        tiles=tiles,
        repeats=repeats,
    )
    print(format_table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


def _child(request: str) -> int:
    kw = json.loads(request)
    specs = kw.pop("specs")
    kw["tiles"] = tuple(kw["tiles"])
    print(json.dumps(measure(specs, **kw)))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m tessera.bench.devices``."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return _child(argv[1])
    p = argparse.ArgumentParser(prog="python -m tessera.bench.devices", description=__doc__)
    add_arguments(p)
    return main_args(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
