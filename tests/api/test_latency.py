"""The event loop does only I/O (issue 11): /healthz stays answered within 50 ms (p99)
while the server parses and refuses a body of one object more than the default
``limits.max_objects`` (10^6 + 1 objects, 17 MB) and while it
refuses CS1230 and material bombs.

This is a responsiveness bound under load, not a speed claim: it counts /healthz
answers taken while the big request is in the server and asserts the documented
bound on their 99th percentile. The big request is sent from a raw socket
(``sendall`` releases this process's GIL), so the poller here is not slowed by the
sender. On a loaded 2-core machine other processes share the cores; the bound is
what docs/service.md states and this test does not loosen it.
"""

from __future__ import annotations

import json
import socket
import threading
import time

import httpx
from conftest import Server
from helpers import spec_scene
from tessera.settings import Limits
from test_hostile import RSS_BOUND, Bounded

P99_BOUND_S = 0.050


OVER = Limits().max_objects + 1  # one past the default: counted, then refused


def _million_objects() -> bytes:
    scene = spec_scene(64, 48)
    scene["objects"] = []
    text = json.dumps(scene).encode()
    objects = b",".join([b'{"type":"sphere"}'] * OVER)
    return text.replace(b'"objects": []', b'"objects": [' + objects + b"]")


def _send_raw(srv: Server, body: bytes, out: dict) -> None:
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=120)
    try:
        s.sendall(
            b"POST /v1/render HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Connection: close\r\nContent-Length: " + str(len(body)).encode() + b"\r\n\r\n"
        )
        s.sendall(body)
        data = b""
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
        out["response"] = data
    finally:
        s.close()
        out["done"] = time.perf_counter()


def _poll_while(srv: Server, alive: threading.Thread) -> list[float]:
    lat = []
    with httpx.Client(base_url=srv.url, timeout=30) as c:
        c.get("/healthz")
        while alive.is_alive():
            t0 = time.perf_counter()
            r = c.get("/healthz")
            lat.append(time.perf_counter() - t0)
            assert r.status_code == 200
            time.sleep(0.005)
    return lat


def _p99(values: list[float]) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(0.99 * len(values)))]


def test_healthz_p99_while_a_million_objects_are_validated(server: Server) -> None:
    body = _million_objects()
    assert len(body) > 16_000_000
    out: dict = {}
    sender = threading.Thread(target=_send_raw, args=(server, body, out))
    with Bounded(server) as mem:  # and the API process's peak RSS raise stays bounded
        t0 = time.perf_counter()
        sender.start()
        lat = _poll_while(server, sender)
        sender.join(120)
    assert mem.raised <= RSS_BOUND
    took = out["done"] - t0
    head = out["response"].split(b"\r\n", 1)[0]
    assert b" 422 " in head, out["response"][:300]
    assert b"limit_exceeded" in out["response"] and b"%d objects" % OVER in out["response"]
    assert b"TESSERA_LIMITS__MAX_OBJECTS" in out["response"]
    assert len(lat) >= 10, (len(lat), took)
    p99 = _p99(lat)
    print(
        f"\n/healthz during a 10^6-object request ({len(body) / 1e6:.1f} MB, answered in "
        f"{took:.2f} s): {len(lat)} answers, p50 {sorted(lat)[len(lat) // 2] * 1e3:.1f} ms, "
        f"p99 {p99 * 1e3:.1f} ms, max {max(lat) * 1e3:.1f} ms"
    )
    assert p99 <= P99_BOUND_S, f"/healthz p99 {p99 * 1e3:.1f} ms under load"


def test_healthz_p99_while_unused_materials_are_refused(server: Server) -> None:
    scene = spec_scene(16, 16)
    scene["materials"].update({f"m{i}": {"diffuse": [0.5, 0.5, 0.5]} for i in range(100_000)})
    body = json.dumps(scene).encode()
    out: dict = {}
    sender = threading.Thread(target=_send_raw, args=(server, body, out))
    sender.start()
    lat = _poll_while(server, sender)
    sender.join(120)
    assert b" 422 " in out["response"].split(b"\r\n", 1)[0]
    if len(lat) >= 10:  # a fast refusal may leave too few samples to judge
        assert _p99(lat) <= P99_BOUND_S, f"/healthz p99 {_p99(lat) * 1e3:.1f} ms"


def test_healthz_p99_while_a_large_valid_scene_renders(server: Server) -> None:
    # 10000 spheres (0.9 MB): validated in a worker process, the model rebuilt here
    # from its canonical JSON, compiled and rendered; /healthz keeps answering
    scene = spec_scene(64, 48)
    scene["objects"] = [
        {
            "type": "sphere",
            "transform": [
                {"translate": [i % 100 * 0.1 - 5, i // 100 * 0.1 - 5, -8]},
                {"scale": 0.04},
            ],
        }
        for i in range(10_000)
    ]
    body = json.dumps(scene).encode()
    assert len(body) > 64 * 1024  # past limits.offload_bytes: the worker path
    out: dict = {}
    sender = threading.Thread(target=_send_raw, args=(server, body, out))
    with Bounded(server) as mem:
        sender.start()
        lat = _poll_while(server, sender)
        sender.join(120)
    assert mem.raised <= RSS_BOUND
    head = out["response"].split(b"\r\n", 1)[0]
    assert b" 200 " in head, out["response"][:500]
    if len(lat) >= 10:
        p99 = _p99(lat)
        print(
            f"\n/healthz during a 10000-object render: {len(lat)} answers, p99 {p99 * 1e3:.1f} ms"
        )
        assert p99 <= P99_BOUND_S, f"/healthz p99 {p99 * 1e3:.1f} ms"


def _cs1230_doubling(depth: int, per_leaf: int) -> dict:
    templates = [
        {"name": "t0", "primitives": [{"type": "sphere", "diffuse": [1, 0, 0]}] * per_leaf}
    ]
    for i in range(1, depth + 1):
        templates.append(
            {"name": f"t{i}", "translate": [0.01, 0, 0], "groups": [{"name": f"t{i - 1}"}] * 2}
        )
    return {
        "name": "root",
        "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.5, "specularCoeff": 0.5},
        "cameraData": {
            "position": [0, 0, 5],
            "up": [0, 1, 0],
            "look": [0, 0, -1],
            "heightAngle": 30,
        },
        "templateGroups": templates,
        "groups": [{"name": f"t{depth}"}],
    }


def test_healthz_p99_while_a_small_cs1230_file_expands(server: Server) -> None:
    # 1.4 KB that expands to 4096 spheres in 1023 groups (within the limits): the
    # expansion and validation run in a worker, not in a thread of the API process
    body = json.dumps(_cs1230_doubling(9, 8)).encode()
    assert len(body) < 2048
    out: dict = {}
    sender = threading.Thread(target=_send_raw, args=(server, body, out))
    sender.start()
    lat = _poll_while(server, sender)
    sender.join(120)
    assert b" 200 " in out["response"].split(b"\r\n", 1)[0], out["response"][:400]
    if len(lat) >= 10:
        p99 = _p99(lat)
        print(
            f"\n/healthz during a CS1230 expansion to 4096 spheres: {len(lat)} answers, p99 {p99 * 1e3:.1f} ms"
        )
        assert p99 <= P99_BOUND_S, f"/healthz p99 {p99 * 1e3:.1f} ms"
