"""Multi-device benchmark: throughput on 1 vs 2 devices, tile sizes, scheduler overhead.

``tessera bench-devices`` (or ``python -m tessera.bench_devices``) renders one scene (the
shipped ``bench`` example by default, 1280x720) through the engine's scheduler on each
*device configuration*, at each tile size, ``--repeats`` times, and prints a table of
medians:

* **configurations**: one PoCL CPU device; two PoCL devices (``POCL_DEVICES="pthread
  pthread"``: two devices that share PoCL's one thread pool); two sub-devices of the CPU
  by device fission (``--devices 0/2``: half the compute units each). PoCL reads
  ``POCL_DEVICES`` at platform start, so every configuration runs in its own child process.
* **per run**: wall time (submit to the last tile landed), the process's CPU time over the
  same span (``time.process_time``: every thread, PoCL's workers included, so it stays
  honest when other work shares the machine), Mpixel/s and Mrays/s on wall time and
  Mpixel per CPU-second, the tiles each device took.
* **scheduler overhead** at the default tile size, on one device: the share of the wall
  time the device was *not* inside a tile launch (picking, landing, callbacks, wake-ups),
  and the scheduled render against a bare loop calling ``DeviceRunner.render_tile`` over
  the same tiles (wall and CPU), interleaved run by run.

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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

TILES = (16, 32, 64, 128, 256)


@dataclass(frozen=True)
class DeviceConfig:
    """A device configuration: the PoCL device list and the Tessera device spec."""

    name: str
    pocl_devices: str | None  # POCL_DEVICES for the child (None: PoCL's default)
    spec: str  # TESSERA_DEVICES / --devices
    description: str


CONFIGS: dict[str, DeviceConfig] = {
    "one": DeviceConfig("one", None, "cpu", "1 PoCL CPU device"),
    "two": DeviceConfig("two", "pthread pthread", "all", "2 PoCL devices (pthread x2, one pool)"),
    "fission": DeviceConfig("fission", None, "0/2", "2 sub-devices of the CPU (fission)"),
}


def _median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def _load_scene(scene: str, width: int | None, height: int | None):
    from importlib import resources

    from .scene.parse import load_scene, parse_scene

    path = Path(scene)
    if not path.exists():
        path = Path(str(resources.files("tessera.examples").joinpath(f"{scene}.json")))
    sc = load_scene(path)
    if width or height:
        data = sc.model_dump(mode="json", exclude_none=True)
        data["image"].update({k: v for k, v in (("width", width), ("height", height)) if v})
        sc = parse_scene(data)
    return sc


def measure(spec: str, scene: str = "bench", *, width: int | None = None,
            height: int | None = None, tiles: tuple[int, ...] = TILES, repeats: int = 5,
            overhead: bool = True) -> dict[str, Any]:  # fmt: skip
    """Render ``scene`` on the devices of ``spec`` in this process: per tile size, the
    median wall/CPU time of ``repeats`` scheduled renders (after a warm-up), and with
    ``overhead`` the scheduler's overhead at the default tile size."""
    from .engine import DEFAULT_TILE, Engine
    from .schedule.scheduler import Frame
    from .schedule.tiles import split_tiles

    engine = Engine(spec)
    try:
        cs = engine.compile(_load_scene(scene, width, height))
        for tile in tiles:  # build and compile every launch shape before timing
            f = Frame(cs, cs.samples, tile_size=tile)
            engine.scheduler.prepare(f)
            engine.scheduler.submit(f).wait()
        runs: dict[int, list[dict[str, float]]] = {t: [] for t in tiles}
        bare: list[tuple[float, float]] = []
        sched: list[tuple[float, float, float]] = []
        runner = engine.runners[0]
        bp = runner.program(cs.features)
        default_tiles = split_tiles(cs.width, cs.height, DEFAULT_TILE)
        for _ in range(repeats):
            for tile in tiles:
                w0, c0 = time.perf_counter(), time.process_time()
                h = engine.scheduler.submit(Frame(cs, cs.samples, tile_size=tile))
                results = h.wait()
                w1, c1 = time.perf_counter(), time.process_time()
                runs[tile].append({
                    "wall": w1 - w0, "cpu": c1 - c0, "rays": h.rays,
                    "busy": sum(r.seconds for r in results), "kernel": h.kernel_seconds,
                    "tiles": len(results),
                    **{f"dev:{d}": n for d, n in h.tiles_per_device.items()},
                })  # fmt: skip
            if overhead and len(engine.runners) == 1:
                # The same tiles through a bare loop, then through the scheduler.
                w0, c0 = time.perf_counter(), time.process_time()
                for t in default_tiles:
                    runner.render_tile(cs, t.x, t.y, t.w, t.h, DEFAULT_TILE, cs.samples, bp=bp)
                runner.collect_launches()
                bare.append((time.perf_counter() - w0, time.process_time() - c0))
                w0, c0 = time.perf_counter(), time.process_time()
                h = engine.scheduler.submit(Frame(cs, cs.samples, tile_size=DEFAULT_TILE))
                results = h.wait()
                wall = time.perf_counter() - w0
                sched.append((wall, time.process_time() - c0, sum(r.seconds for r in results)))
        out: dict[str, Any] = {
            "spec": spec, "devices": [d["label"] for d in engine.devices()],
            "scene": scene, "width": cs.width, "height": cs.height, "samples": cs.samples,
            "repeats": repeats, "default_tile": DEFAULT_TILE, "tiles": {},
        }  # fmt: skip
        for tile, rs in runs.items():
            keys = sorted({k for r in rs for k in r})
            out["tiles"][str(tile)] = {k: _median([r.get(k, 0.0) for r in rs]) for k in keys}
        if bare and sched:
            bw, bc = _median([b[0] for b in bare]), _median([b[1] for b in bare])
            sw, sc = _median([s[0] for s in sched]), _median([s[1] for s in sched])
            out["overhead"] = {
                "bare_wall": bw, "bare_cpu": bc, "sched_wall": sw, "sched_cpu": sc,
                "gap_pct": 100 * _median([(s[0] - s[2]) / s[0] for s in sched]),
                "wall_pct": 100 * (sw - bw) / bw, "cpu_pct": 100 * (sc - bc) / bc,
            }  # fmt: skip
        return out
    finally:
        engine.close()


def run_config(config: DeviceConfig, **kw: Any) -> dict[str, Any]:
    """``measure`` in a child process with the configuration's ``POCL_DEVICES``."""
    env = dict(os.environ)
    env.pop("POCL_DEVICES", None)
    if config.pocl_devices:
        env["POCL_DEVICES"] = config.pocl_devices
    request = json.dumps({"spec": config.spec, **kw, "tiles": list(kw.get("tiles", TILES))})
    p = subprocess.run([sys.executable, "-m", "tessera.bench_devices", "--child", request],
                       env=env, capture_output=True, text=True)  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(f"{config.name}: child failed ({p.returncode}):\n{p.stderr[-4000:]}")
    result = json.loads(p.stdout.strip().splitlines()[-1])
    result["config"] = config.name
    result["description"] = config.description
    return result


def bench(configs: list[str] | None = None, **kw: Any) -> list[dict[str, Any]]:
    """Every configuration in turn (one child process each)."""
    return [run_config(CONFIGS[name], **kw) for name in (configs or list(CONFIGS))]


def format_table(results: list[dict[str, Any]]) -> str:
    """The results as a text table (medians), one row per configuration and tile size."""
    if not results:
        return "no results"
    r0 = results[0]
    npix = r0["width"] * r0["height"]
    one = {t: v for t, v in r0["tiles"].items()} if r0["config"] == "one" else None
    lines = [
        f"scene {r0['scene']} {r0['width']}x{r0['height']}, {r0['samples']} spp; "
        f"medians of {r0['repeats']} runs; wall = submit to last tile, cpu = process CPU "
        "time (all threads)",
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
                f"between launches {o['gap_pct']:.2f}% of wall; scheduled vs bare render_tile "
                f"loop: wall {o['wall_pct']:+.2f}% ({1e3 * o['sched_wall']:.1f} vs "
                f"{1e3 * o['bare_wall']:.1f} ms), cpu {o['cpu_pct']:+.2f}% "
                f"({1e3 * o['sched_cpu']:.1f} vs {1e3 * o['bare_cpu']:.1f} ms)"
            )
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The benchmark's options (shared by the CLI and ``python -m``)."""
    p.add_argument("--scene", default="bench", help="example name or scene file (default bench)")
    p.add_argument("--width", type=int, help="override the image width")
    p.add_argument("--height", type=int, help="override the image height")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per point (default 5)")
    p.add_argument("--tiles", default=",".join(map(str, TILES)),
                   help="comma list of tile sizes (default 16,32,64,128,256)")  # fmt: skip
    p.add_argument("--configs", default=",".join(CONFIGS),
                   help=f"comma list of configurations: {', '.join(CONFIGS)}")  # fmt: skip
    p.add_argument("--quick", action="store_true", help="640x360, 3 repeats")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")


def main_args(args: argparse.Namespace) -> int:
    """Run the benchmark from parsed arguments; prints the table."""
    tiles = tuple(int(t) for t in args.tiles.split(",") if t.strip())
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        print(f"unknown configuration(s): {', '.join(unknown)}; known: {', '.join(CONFIGS)}",
              file=sys.stderr)  # fmt: skip
        return 2
    width, height, repeats = args.width, args.height, args.repeats
    if args.quick:
        width, height, repeats = width or 640, height or 360, min(repeats, 3)
    results = bench(configs, scene=args.scene, width=width, height=height, tiles=tiles,
                    repeats=repeats)  # fmt: skip
    print(format_table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


def _child(request: str) -> int:
    kw = json.loads(request)
    spec = kw.pop("spec")
    kw["tiles"] = tuple(kw["tiles"])
    print(json.dumps(measure(spec, **kw)))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m tessera.bench_devices``."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return _child(argv[1])
    p = argparse.ArgumentParser(prog="python -m tessera.bench_devices", description=__doc__)
    add_arguments(p)
    return main_args(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
