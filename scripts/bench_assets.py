"""Benchmarks of issue 21's targets (never run as tests; figures go to the report/docs):

    python scripts/bench_assets.py render [--triangles 1000000]   # whole `tessera render big.glb`
    python scripts/bench_assets.py second-job [--triangles ...]   # host time before the first
                                                                  # tile, first vs second job
    python scripts/bench_assets.py upload [--mib 50]              # API RSS while a PUT streams,
                                                                  # and a repeated PUT
    python scripts/bench_assets.py instances [--count 1000000]    # N instances of a 1k-triangle
                                                                  # mesh: compile time, bytes each
    python scripts/bench_assets.py all

Each prints one line per figure. Timings repeat ``--repeat`` times (default 3) and print
the median and the spread; on a shared machine they are provisional.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def grid_glb(path: Path, triangles: int) -> Path:
    """A glTF binary of one wavy grid of about ``triangles`` triangles (float32 positions,
    uint32 indices), written directly (GLB container, one buffer)."""
    n = max(2, int(round((triangles / 2) ** 0.5)) + 1)
    u, v = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    pos = np.stack([u, 0.1 * np.sin(6 * u) * np.cos(6 * v), v], axis=-1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
    faces = np.stack([np.stack([a, c, b], -1), np.stack([b, c, d], -1)], 2).reshape(-1, 3)
    pb = pos.astype("<f4").tobytes()
    ib = faces.astype("<u4").tobytes()
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "materials": [],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": len(pos),
                "type": "VEC3",
                "min": pos.min(0).tolist(),
                "max": pos.max(0).tolist(),
            },
            {"bufferView": 1, "componentType": 5125, "count": faces.size, "type": "SCALAR"},
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": len(pb)},
            {"buffer": 0, "byteOffset": len(pb), "byteLength": len(ib)},
        ],
        "buffers": [{"byteLength": len(pb) + len(ib)}],
    }
    del doc["materials"]
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary = pb + ib
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(binary), b"BIN\0")
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body) + len(binary)) + body + binary)
    return path


def _median(xs: list[float]) -> str:
    return (
        f"median {statistics.median(xs):.3f} s (min {min(xs):.3f}, max {max(xs):.3f}, n={len(xs)})"
    )


def bench_render(args) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = grid_glb(Path(d) / "big.glb", args.triangles)
        exe = Path(sys.executable).with_name("tessera")
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            subprocess.run(
                [str(exe), "render", str(p), "-o", str(Path(d) / "out.png"), "-q"], check=True
            )
            times.append(time.perf_counter() - t0)
        print(
            f"render: whole `tessera render` of a {args.triangles}-triangle .glb: {_median(times)}"
        )


def _host_pipeline(scene_json: dict):
    """What a server does for one job before its first tile: validate, expand, prepare
    (meshes loaded, digest), compile the host arrays (BVHs)."""
    from tessera.scene.compile import compile_scene
    from tessera.scene.meshes import expand_mesh_files
    from tessera.scene.parse import parse_scene
    from tessera.scene.prepared import prepare_scene

    t = {}
    t0 = time.perf_counter()
    scene = expand_mesh_files(parse_scene(scene_json), None)
    t["expand"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    prepared = prepare_scene(scene)
    t["prepare"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    compile_scene(prepared.model(), textures=prepared.textures or None, meshes=prepared.meshes)
    t["compile"] = time.perf_counter() - t0
    t["total"] = sum(t.values())
    return t


def bench_second_job(args) -> None:
    from tessera.assets import AssetStore

    with tempfile.TemporaryDirectory() as d:
        store = AssetStore(Path(d) / "assets")
        store.install()
        p = grid_glb(Path(d) / "big.glb", args.triangles)
        data = p.read_bytes()
        hex_ = hashlib.sha256(data).hexdigest()
        tmp = store.temp()
        tmp.write_bytes(data)
        store.commit(None, hex_, tmp, ".glb", len(data))
        scene = {
            "camera": {"eye": [0, 2, 3], "look_at": [0, 0, 0]},
            "lights": [{"type": "directional", "direction": [0, -1, -1], "color": [1, 1, 1]}],
            "objects": [{"type": "mesh", "file": f"asset:sha256:{hex_}"}],
        }
        first = _host_pipeline(scene)
        seconds = [_host_pipeline(scene) for _ in range(args.repeat)]
        fmt = lambda t: ", ".join(f"{k} {v:.3f} s" for k, v in t.items())  # noqa: E731
        print(f"second-job: first job's host time before its first tile: {fmt(first)}")
        best = min(seconds, key=lambda t: t["total"])
        print(f"second-job: second job (best of {args.repeat}): {fmt(best)}")
        print(f"second-job: ratio {best['total'] / first['total']:.1%} (target <= 10%)")


def _rss_peak_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return 0


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def bench_upload(args) -> None:
    import httpx

    with tempfile.TemporaryDirectory() as d:
        # A binary PLY of about --mib MiB (a triangle soup): a valid mesh the server reads.
        tris = int(args.mib * 2**20 / (9 * 4 + 13))
        rng = np.random.default_rng(1)
        v = rng.random((tris * 3, 3), dtype=np.float32)
        head = (
            f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {tris}\nproperty list uchar int vertex_indices\nend_header\n"
        ).encode()
        faces = np.zeros(tris, dtype=[("n", "u1"), ("i", "<i4", 3)])
        faces["n"] = 3
        faces["i"] = np.arange(tris * 3).reshape(-1, 3)
        data = head + v.astype("<f4").tobytes() + faces.tobytes()
        digest = hashlib.sha256(data).hexdigest()
        port = 18000 + os.getpid() % 1000
        env = {k: v for k, v in os.environ.items() if not k.startswith("TESSERA_")}
        proc = subprocess.Popen(
            [sys.executable, "-m", "tessera.cli", "serve", "--host", "127.0.0.1", "--port",
             str(port), "--data-dir", str(Path(d) / "data")],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            url = f"http://127.0.0.1:{port}"
            for _ in range(600):
                try:
                    if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.2)
            Path(f"/proc/{proc.pid}/clear_refs").write_text("5")  # reset the peak RSS
            before = _rss_kib(proc.pid)

            def chunks():
                for i in range(0, len(data), 1 << 20):
                    yield data[i : i + (1 << 20)]

            t0 = time.perf_counter()
            r = httpx.put(f"{url}/v1/assets/{digest}", content=chunks(), timeout=300)
            t1 = time.perf_counter() - t0
            peak = _rss_peak_kib(proc.pid)
            print(
                f"upload: {len(data) / 2**20:.1f} MiB PUT -> {r.status_code} in {t1:.2f} s; "
                f"API RSS {before / 1024:.0f} MiB before, peak {peak / 1024:.0f} MiB "
                f"(+{(peak - before) / 1024:.0f} MiB; target <= +64 MiB)"
            )
            t0 = time.perf_counter()
            r = httpx.put(f"{url}/v1/assets/{digest}", content=chunks(), timeout=300)
            print(
                f"upload: repeated PUT -> {r.status_code} {r.json().get('created')} in "
                f"{time.perf_counter() - t0:.2f} s (nothing stored)"
            )
        finally:
            proc.terminate()
            proc.wait(30)


def bench_instances(args) -> None:
    from tessera.scene.compile import compile_scene
    from tessera.scene.meshes import load_meshes
    from tessera.scene.parse import parse_scene

    with tempfile.TemporaryDirectory() as d:
        grid_glb(Path(d) / "m.glb", 1000)
        from tessera.scene.meshes import expand_mesh_files

        one = expand_mesh_files(
            parse_scene(
                {
                    "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
                    "objects": [{"type": "mesh", "file": "m.glb"}],
                }
            ),
            d,
        )
        part = one.objects[0].children[0]
        side = int(np.ceil(args.count ** (1 / 3)))
        k = np.arange(args.count)
        xyz = np.stack([k % side, (k // side) % side, k // side // side], 1) * 2.5
        objs = [
            {
                "type": "mesh",
                "file": part.file,
                "part": part.part,
                "transform": [{"translate": t}],
            }
            for t in xyz.tolist()
        ]
        text = json.dumps({"camera": {"eye": [-5, -5, -5], "look_at": [0, 0, 0]}, "objects": objs})
        t0 = time.perf_counter()
        scene = parse_scene(text)
        t_parse = time.perf_counter() - t0
        from tessera.scene.flat import flatten

        t0 = time.perf_counter()
        meshes = load_meshes(flatten(scene), scene_dir=d)
        cs = compile_scene(scene, meshes=meshes)
        t_compile = time.perf_counter() - t0
        n = cs.nbytes()
        print(
            f"instances: {args.count} instances of a {len(meshes[0].faces)}-triangle mesh: "
            f"parse {t_parse:.2f} s, compile {t_compile:.2f} s (target <= 2 s), compiled "
            f"{n / 2**20:.1f} MiB = {n / args.count:.0f} bytes per instance (target <= 200)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("what", choices=("render", "second-job", "upload", "instances", "all"))
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--mib", type=float, default=50)
    ap.add_argument("--count", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    todo = ("render", "second-job", "upload", "instances") if args.what == "all" else (args.what,)
    for what in todo:
        {
            "render": bench_render,
            "second-job": bench_second_job,
            "upload": bench_upload,
            "instances": bench_instances,
        }[what](args)


if __name__ == "__main__":
    main()
