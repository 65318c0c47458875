"""HTTP overhead of the render service: ``POST /v1/render`` wall time against an in-process
``tessera.render.render`` of the same scene (median of N, both warm).

    python -m tessera.bench.http [--n 15] [--scene bench] [--sizes 64x64,1280x720]
                                 [--server URL] [--json out.json]
    tessera bench-http ...

Without ``--server`` it starts ``tessera serve`` on a free port with a temporary data
directory and default settings (one uvicorn worker, default tile size), so the server
and this process render on the same devices with the same kernels. Requests send
``Cache-Control: no-cache, no-store``: every one is a real render (no result cache).
In-process and HTTP renders alternate, so drift (thermal, other load) hits both.

Reported per size: the in-process render, the same plus PNG encoding, the HTTP request
(render + PNG + transfer), and the overhead of HTTP over the in-process render in ms
and % (with and without the PNG encoding counted as overhead). Two processes render on
one machine, so the last two columns also give, per request, the server's own engine
time (``X-Total-Seconds``) and what the request cost beyond it (validation, hashing,
PNG, HTTP): the overhead without the noise of comparing two processes.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from importlib.resources import files
from pathlib import Path

POVRAY_TRACE_S = 0.32
"""POV-Ray 3.7's trace time for bench_scene (../shared/peers/README.md, 2 cores)."""


@dataclass
class Row:
    """One size's medians, in milliseconds."""

    size: str
    n: int
    inproc_ms: float
    inproc_png_ms: float
    http_ms: float
    http_min_ms: float
    overhead_ms: float
    overhead_pct: float
    overhead_vs_png_ms: float
    overhead_vs_png_pct: float
    server_total_ms: float
    beyond_engine_ms: float  # per request: HTTP wall - the server's own engine time


def load_scene(name: str) -> dict:
    """An example name (``bench``) or a path to a scene file."""
    path = Path(name)
    if path.suffix == ".json" and path.is_file():
        return json.loads(path.read_text())
    return json.loads((files("tessera") / "examples" / f"{name}.json").read_text())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def local_server(timeout: float = 120.0):
    """``tessera serve`` on a free port; yields its URL, stops it afterwards."""
    import httpx

    port = _free_port()
    data = tempfile.mkdtemp(prefix="tessera-bench-http-")
    env = {k: v for k, v in os.environ.items() if not k.startswith("TESSERA_")}
    env["TESSERA_LOG_LEVEL"] = "warning"
    cmd = [sys.executable, "-m", "tessera.cli", "serve", "--port", str(port), "--data-dir", data]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {proc.stderr.read().decode()[-2000:]}")
            try:
                if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("server did not get ready")
            time.sleep(0.05)
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()


def measure(url: str, scene: dict, n: int, token: str | None = None) -> Row:
    """Median timings of ``n`` alternating in-process and HTTP renders of ``scene``."""
    import httpx

    from ..imageio import encode_image
    from ..render import render
    from ..scene import parse_scene

    parsed = parse_scene(scene)
    body = json.dumps(scene).encode()
    headers = {"Content-Type": "application/json", "Cache-Control": "no-cache, no-store"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    inproc, inproc_png, http, server_total = [], [], [], []
    with httpx.Client(base_url=url, timeout=300) as client:
        for _ in range(2):  # warm: kernel variant built and loaded on both sides
            render(parsed)
            client.post("/v1/render", content=body, headers=headers).raise_for_status()
        for _ in range(n):
            t0 = time.perf_counter()
            result = render(parsed)
            t1 = time.perf_counter()
            encode_image(result.image, "png", encoding=parsed.image.encoding)
            t2 = time.perf_counter()
            r = client.post("/v1/render", content=body, headers=headers)
            t3 = time.perf_counter()
            r.raise_for_status()
            inproc.append(t1 - t0)
            inproc_png.append(t2 - t0)
            http.append(t3 - t2)
            server_total.append(float(r.headers.get("x-total-seconds", "nan")))
    med = statistics.median
    a, p, h = med(inproc) * 1e3, med(inproc_png) * 1e3, med(http) * 1e3
    return Row(
        size=f"{parsed.image.width}x{parsed.image.height}",
        n=n,
        inproc_ms=round(a, 3),
        inproc_png_ms=round(p, 3),
        http_ms=round(h, 3),
        http_min_ms=round(min(http) * 1e3, 3),
        overhead_ms=round(h - a, 3),
        overhead_pct=round(100 * (h - a) / a, 2),
        overhead_vs_png_ms=round(h - p, 3),
        overhead_vs_png_pct=round(100 * (h - p) / p, 2),
        server_total_ms=round(med(server_total) * 1e3, 3),
        beyond_engine_ms=round(
            med([w - e for w, e in zip(http, server_total, strict=True)]) * 1e3, 3
        ),
    )


def sized(scene: dict, size: str) -> dict:
    """The scene at ``WxH`` (same camera)."""
    w, _, h = size.lower().partition("x")
    out = json.loads(json.dumps(scene))
    out.setdefault("image", {}).update(width=int(w), height=int(h))
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The benchmark's options (shared by ``python -m`` and ``tessera bench-http``)."""
    p.add_argument("--scene", default="bench", help="example name or scene file (default bench)")
    p.add_argument("--sizes", default="64x64,1280x720", help="comma list of WxH")
    p.add_argument("--n", type=int, default=15, help="timed repetitions per size (median)")
    p.add_argument("--server", help="URL of a running server (default: start one)")
    p.add_argument("--token", help="bearer token for --server")
    p.add_argument("--json", type=Path, help="also write the rows as JSON here")


def main_args(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table."""
    scene = load_scene(args.scene)
    sizes = [s.strip() for s in args.sizes.split(",") if s.strip()]

    def run(url: str) -> list[Row]:
        return [measure(url, sized(scene, s), args.n, args.token) for s in sizes]

    if args.server:
        rows = run(args.server.rstrip("/"))
    else:
        with local_server() as url:
            rows = run(url)
    print(f"scene {args.scene}, median of {args.n}, ms")
    print(
        f"{'size':>10} {'in-proc':>9} {'+png':>9} {'HTTP':>9} {'overhead':>9} {'%':>7} "
        f"{'vs +png':>9} {'%':>7} {'srv eng':>9} {'HTTP-eng':>9}"
    )
    for r in rows:
        print(
            f"{r.size:>10} {r.inproc_ms:9.2f} {r.inproc_png_ms:9.2f} {r.http_ms:9.2f} "
            f"{r.overhead_ms:9.2f} {r.overhead_pct:6.1f}% {r.overhead_vs_png_ms:9.2f} "
            f"{r.overhead_vs_png_pct:6.1f}% {r.server_total_ms:9.2f} {r.beyond_engine_ms:9.2f}"
        )
    for r in rows:
        if r.size == "1280x720" and args.scene == "bench":
            speedup = POVRAY_TRACE_S * 1e3 / r.http_ms
            print(
                f"warm POST /v1/render of bench_scene 1280x720: {r.http_ms:.1f} ms, "
                f"{speedup:.2f}x POV-Ray's {POVRAY_TRACE_S * 1e3:.0f} ms trace"
            )
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in rows], indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m tessera.bench.http``."""
    p = argparse.ArgumentParser(
        prog="python -m tessera.bench.http", description=__doc__.split("\n")[0]
    )
    add_arguments(p)
    return main_args(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
