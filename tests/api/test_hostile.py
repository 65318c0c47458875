"""Hostile inputs against a real server (issue 11): every case is a clear 4xx, the
server stays alive and answers /healthz, and no request raises the API process's
resident memory by more than 256 MB (peak, VmHWM, against the RSS before it).

The server here has a texture folder, short header/body timeouts and the default
limits otherwise."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import Server, start_server
from helpers import decode, long_scene, spec_scene, submit, wait_job
from tessera.settings import Limits

MB = 1024 * 1024
RSS_BOUND = 256 * MB


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    root = tmp_path_factory.mktemp("hostile")
    tex = root / "textures"
    tex.mkdir()
    (tex / "small.png").write_bytes(png(4, 4))
    srv = start_server(
        root / "data",
        env={
            "TESSERA_HTTP__HEADER_TIMEOUT_S": "1",
            "TESSERA_HTTP__BODY_TIMEOUT_S": "2",
        },
        args=["--texture-dir", str(tex)],
    )
    try:
        yield srv
    finally:
        srv.stop()


def _status_kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    raise AssertionError(key)


def _reset_peak(pid: int) -> None:
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    except OSError:
        pass


class Bounded:
    """Around one hostile request: the server answers /healthz after it and its peak
    RSS rose by at most RSS_BOUND."""

    def __init__(self, srv: Server):
        self.srv = srv

    def __enter__(self) -> Bounded:
        pid = self.srv.proc.pid
        _reset_peak(pid)
        self.before = _status_kb(pid, "VmRSS")
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is not None:
            return
        assert self.srv.proc.poll() is None, "the server died:\n" + self.srv.log()[-3000:]
        r = httpx.get(self.srv.url + "/healthz", timeout=10)
        assert r.status_code == 200
        peak = _status_kb(self.srv.proc.pid, "VmHWM")
        self.raised = peak - self.before
        print(f"[rss] peak raise {self.raised / MB:.1f} MB")
        assert self.raised <= RSS_BOUND, f"peak RSS rose by {self.raised / MB:.0f} MB"


def png(width: int, height: int, gray: int = 0) -> bytes:
    """A grayscale 8-bit PNG written by hand, row by row (a 16384^2 bomb is 0.3 MB
    compressed and never exists decoded in this process)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    z = zlib.compressobj(9)
    row = b"\0" + bytes([gray]) * width
    parts = [z.compress(row) for _ in range(height)]
    parts.append(z.flush())
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", b"".join(parts))
        + chunk(b"IEND", b"")
    )


def textured(textures: dict, used: str | None) -> dict:
    scene = spec_scene(16, 16)
    scene["textures"] = textures
    if used is not None:
        scene["materials"]["red"]["texture"] = {"image": used}
    return scene


def _error(r: httpx.Response, status: int | tuple[int, ...], path: str | None = None) -> dict:
    statuses = (status,) if isinstance(status, int) else status
    assert r.status_code in statuses, (r.status_code, r.text[:500])
    body = r.json()["error"]
    assert set(body) == {"code", "message", "errors"}
    if path is not None:
        paths = [e["path"] for e in body["errors"]]
        assert any(p.startswith(path) for p in paths), (path, body)
    text = json.dumps(body)
    assert "/tmp" not in text and "/work" not in text, text  # no server paths
    return body


@pytest.fixture(scope="module")
def bomb16k() -> str:
    return base64.b64encode(png(16384, 16384)).decode()


def test_texture_bomb_refused_from_its_header(hostile: Server, bomb16k: str) -> None:
    # 16384^2: 0.3 MB of PNG, 3 GB as float texels; refused before any decoding
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=textured({"t": {"data": bomb16k}}, "t"))
    body = _error(r, 422, "textures.t.data")
    assert body["code"] == "limit_exceeded"
    # the size the header gives (a decode of 3 GB would have been a worker crash instead)
    assert f"decodes to {16384 * 16384 * 3 * 4} bytes" in body["errors"][0]["message"]
    assert "per-texture limit" in body["errors"][0]["message"]


def test_unused_texture_bomb_is_not_decoded(hostile: Server, bomb16k: str) -> None:
    # unused: its header is still read (and is past the per-texture budget)
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/jobs", json={"scene": textured({"t": {"data": bomb16k}}, None)})
    _error(r, 422, "scene.textures.t.data")


def test_many_unused_textures_within_budget_are_not_decoded(hostile: Server) -> None:
    # 40 unused 2048^2 textures (48 MB of texels each, 1.9 GB together) and one used
    # small one: answered, the 40 never decoded
    big = base64.b64encode(png(2048, 2048)).decode()
    textures = {f"u{i}": {"data": big} for i in range(40)}
    textures["s"] = {"path": "small.png"}
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=textured(textures, "s"))
    assert r.status_code == 200, r.text[:300]


def test_used_textures_past_the_scene_budget(hostile: Server) -> None:
    # two used 2048^2 textures: each within the per-texture budget, together past
    # the per-scene one
    big = base64.b64encode(png(2048, 2048, 7)).decode()
    scene = textured({f"t{i}": {"data": big} for i in range(2)}, "t0")
    scene["materials"]["blue"] = {"texture": {"image": "t1"}}
    scene["objects"][0]["material"] = "blue"
    scene["objects"][1]["material"] = "red"
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=scene)
    body = _error(r, 422, "textures")
    assert "per-scene limit" in body["errors"][0]["message"]


def test_a_batch_of_textured_scenes_holds_one_request_s_worth(hostile: Server) -> None:
    # 60 scenes, each with its own used 1900^2 texture (43 MB of texels; 2.6 GB together):
    # accepted, and the server keeps at most REQUEST_PREPARED_BYTES of them decoded (the
    # rest are decoded again when their jobs run). It was a 500 when the worker process
    # tried to send all of them back.
    scenes = []
    for k in range(60):
        scene = textured({"t": {"data": base64.b64encode(png(1900, 1900, k)).decode()}}, "t")
        scene["image"].update(width=8, height=8)
        scenes.append(scene)
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/jobs", json={"scenes": scenes, "priority": -5})
    assert r.status_code == 202, r.text[:300]
    assert len(r.json()["jobs"]) == 60
    with hostile.client() as c:  # not rendered beside the tests that follow
        for job in r.json()["jobs"]:
            c.delete(f"/v1/jobs/{job['id']}")


def test_texture_that_is_not_an_image_names_no_path(hostile: Server) -> None:
    data = base64.b64encode(b"\x89PNG\r\n\x1a\n" + b"garbage" * 100).decode()
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=textured({"t": {"data": data}}, "t"))
    _error(r, 422, "textures.t.data")


@pytest.mark.parametrize(
    "path",
    ["a\0b.png", "x" * 5000, "d/" * 600 + "f.png", "small.png/../../etc/passwd"],
    ids=["nul", "5000 chars", "1200 chars deep", "dotdot"],
)
def test_bad_texture_paths_are_422(hostile: Server, path: str) -> None:
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=textured({"t": {"path": path}}, "t"))
    _error(r, 422, "textures.t")


def _nested(depth: int) -> bytes:
    return b'{"scene": ' + b"[" * depth + b"]" * depth + b"}"


@pytest.mark.parametrize("depth", [200, 900, 5000, 100_000])
def test_deep_nesting_is_422_not_500(hostile: Server, depth: int) -> None:
    with hostile.client() as c, Bounded(hostile):
        for url in ("/v1/jobs", "/v1/render"):
            r = c.post(url, content=_nested(depth), headers={"content-type": "application/json"})
            body = _error(r, 422)
            assert body["code"] in ("limit_exceeded", "scene_invalid")
            assert "nest" in body["message"].lower()


def test_deep_group_nesting_names_the_path(hostile: Server) -> None:
    scene = spec_scene(16, 16)
    node: dict = {"type": "sphere"}
    for _ in range(100):
        node = {"type": "group", "children": [node]}
    scene["objects"] = [node]
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=scene)
    body = _error(r, 422, "objects[0].children[0]")
    assert "limit of 128 levels" in body["errors"][0]["message"]


def test_offset_overflow_is_422(hostile: Server) -> None:
    with hostile.client() as c, Bounded(hostile):
        for q in ("offset=" + str(10**30), "offset=" + str(2**63), "limit=" + str(10**30)):
            _error(c.get("/v1/jobs?" + q), 422)


def _cs1230_bomb(depth: int, lights: bool) -> dict:
    # t0 holds nothing (or one light); t{i} uses t{i-1} twice: 2^depth copies
    templates = [
        {
            "name": "t0",
            "lights": [{"type": "directional", "color": [1, 1, 1], "direction": [0, -1, 0]}]
            if lights
            else [],
        }
    ]
    for i in range(1, depth + 1):
        templates.append({"name": f"t{i}", "groups": [{"name": f"t{i - 1}"}] * 2})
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


@pytest.mark.parametrize("lights", [False, True], ids=["empty templates", "lights only"])
def test_cs1230_template_bomb_is_bounded(hostile: Server, lights: bool) -> None:
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=_cs1230_bomb(24, lights))
    body = _error(r, 422)
    # counted, not expanded: 2^24 instances are refused by the count alone (Bounded checks
    # the memory that an expansion would have taken)
    assert "expands to more than" in json.dumps(body)


def _with(**top: object) -> dict:
    scene = spec_scene(16, 16)
    scene.update(top)
    return scene


LIGHT = {"type": "point", "position": [0, 1, 0], "color": [1, 1, 1]}


@pytest.mark.parametrize(
    ("make", "path", "code"),
    [
        (lambda: _with(lights=[LIGHT] * (2**17)), "lights", "limit_exceeded"),
        (
            lambda: _with(materials={f"m{i}": {} for i in range(100_000)}),
            "materials",
            "limit_exceeded",
        ),
        (
            lambda: _with(textures={f"t{i}": {"path": "small.png"} for i in range(65)}),
            "textures",
            "limit_exceeded",
        ),
        (lambda: _with(materials={"m" * 5000: {}}), "materials", "limit_exceeded"),
        (
            lambda: _with(objects=[{"type": "sphere"}] * (Limits().max_objects + 1)),
            "objects",
            "limit_exceeded",
        ),
    ],
    ids=["2^17 lights", "100000 materials", "65 textures", "5000-char name", "max_objects + 1"],
)
def test_counts_and_lengths_are_capped(hostile: Server, make, path: str, code: str) -> None:
    with hostile.client() as c, Bounded(hostile):
        r = c.post("/v1/render", json=make())
    body = _error(r, 422, path)
    assert body["code"] == code


def test_long_string_value_names_its_path(hostile: Server) -> None:
    scene = spec_scene(16, 16)
    scene["objects"][1]["material"] = "q" * 5000
    with hostile.client() as c:
        body = _error(c.post("/v1/render", json=scene), 422, "objects[1].material")
    assert "1024 characters" in body["errors"][0]["message"]


@pytest.mark.parametrize("priority", ["5", True, 5.0, "high"])
def test_priority_is_strict(hostile: Server, priority: object) -> None:
    with hostile.client() as c:
        r = c.post("/v1/jobs", json={"scene": spec_scene(8, 8), "priority": priority})
    _error(r, 422, "priority")


def test_duplicate_keys_are_rejected_with_their_path(hostile: Server) -> None:
    text = json.dumps(spec_scene(8, 8))
    dup = text.replace('"width": 8', '"width": 8, "width": 4000', 1)
    assert dup != text
    with hostile.client() as c:
        body = _error(
            c.post("/v1/render", content=dup, headers={"content-type": "application/json"}),
            422,
            "image",
        )
        assert "duplicate key 'width'" in body["errors"][0]["message"]
        job = '{"scene": ' + text + ', "priority": 1, "priority": 9}'
        body = _error(
            c.post("/v1/jobs", content=job, headers={"content-type": "application/json"}), 422
        )
        assert "'priority'" in body["errors"][0]["message"]


def test_405_names_every_method(hostile: Server) -> None:
    with hostile.client() as c:
        r = c.put("/v1/jobs/j_0000")
        assert r.status_code == 405
        assert {m.strip() for m in r.headers["allow"].split(",")} >= {"GET", "DELETE"}
        r = c.delete("/v1/jobs")
        assert r.status_code == 405
        assert {m.strip() for m in r.headers["allow"].split(",")} >= {"GET", "POST"}


def _raw(srv: Server) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
    return s


def _closed_within(s: socket.socket, seconds: float) -> bool:
    s.settimeout(seconds)
    try:
        while True:
            data = s.recv(4096)
            if not data:
                return True
    except TimeoutError:
        return False
    except OSError:
        return True


def test_partial_headers_are_cut_off(hostile: Server) -> None:
    # 200 slow-loris connections (bounded here; the probe used 1000): all closed
    # by the server soon after its 1 s header timeout, /healthz answering meanwhile
    socks = []
    for i in range(200):
        s = _raw(hostile)
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow-" + str(i).encode())
        socks.append(s)
    assert httpx.get(hostile.url + "/healthz", timeout=5).status_code == 200
    deadline = time.monotonic() + 15
    closed = 0
    for s in socks:
        if _closed_within(s, max(0.01, deadline - time.monotonic())):
            closed += 1
        s.close()
    assert closed == len(socks)


def test_idle_connection_after_a_request_is_cut_off_mid_headers(hostile: Server) -> None:
    s = _raw(hostile)
    s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
    time.sleep(0.3)
    s.sendall(b"GET /healthz HTTP/1.1\r\nHo")  # a second request that never completes
    assert _closed_within(s, 10)
    s.close()


def test_slow_body_gets_408(hostile: Server) -> None:
    s = _raw(hostile)
    s.sendall(
        b"POST /v1/render HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        b"Content-Length: 1000\r\n\r\n{"
    )
    s.settimeout(15)
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    finally:
        s.close()
    assert data.startswith(b"HTTP/1.1 408"), data[:200]


def test_huge_headers_are_refused(hostile: Server) -> None:
    try:
        r = httpx.get(hostile.url + "/healthz", headers={"X-Big": "a" * 64 * 1024}, timeout=10)
        assert r.status_code in (400, 431), r.status_code
    except (httpx.ReadError, httpx.WriteError, httpx.RemoteProtocolError):
        # The server answered and closed while the client was still sending the 64 KiB
        # header (a loaded machine): refused too, by closing the connection.
        pass
    assert httpx.get(hostile.url + "/healthz", timeout=5).status_code == 200


def test_client_disconnect_mid_body_is_quiet(hostile: Server) -> None:
    before = hostile.log().count("Traceback")
    for _ in range(3):
        s = _raw(hostile)
        s.sendall(
            b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: 100000\r\n\r\n" + b'{"scene": ' + b" " * 5000
        )
        time.sleep(0.1)
        s.close()
    time.sleep(0.5)
    assert httpx.get(hostile.url + "/healthz", timeout=5).status_code == 200
    assert hostile.log().count("Traceback") == before, hostile.log()[-3000:]


def test_corrupt_result_is_never_served(hostile: Server) -> None:
    scene = spec_scene(24, 16)
    scene["image"]["background"] = [0.3, 0.1, 0.2]
    with hostile.client() as c:
        job = wait_job(c, submit(c, {"scene": scene})["id"])
        good = c.get(f"/v1/jobs/{job['id']}/image").content
        target = next(
            p for p in (hostile.data_dir / "results").glob("*/*.png") if p.read_bytes() == good
        )
        bad = good[:-20] + b"\0" * 20  # same size, wrong bytes
        target.write_bytes(bad)
        # a new job of the same scene is not a cache hit on the corrupt file
        again = submit(c, {"scene": scene})
        assert again["cache_hit"] is False
        wait_job(c, again["id"])
        target.write_bytes(bad)
        r = c.get(f"/v1/jobs/{job['id']}/image")
        assert r.status_code == 200 and r.content != bad  # encoded from the linear image
        np.testing.assert_array_equal(decode(r.content, "png"), decode(good, "png"))


def test_wrong_shape_npy_is_not_served(hostile: Server) -> None:
    scene = spec_scene(20, 12)
    scene["image"]["background"] = [0.05, 0.2, 0.4]
    with hostile.client() as c:
        job = wait_job(c, submit(c, {"scene": scene})["id"])
        npy = hostile.data_dir / "results" / job["scene_hash"][:2] / f"{job['scene_hash']}.npy"
        assert npy.is_file()
        np.save(npy, np.zeros((2, 2, 3), np.float32))
        r = c.get(f"/v1/jobs/{job['id']}/image?format=exr")
        assert r.status_code == 409 and "checksum" in r.text, r.text
        wait_job(c, job["id"])  # rendered again
        r = c.get(f"/v1/jobs/{job['id']}/image?format=exr")
        assert r.status_code == 200
        assert decode(r.content, "exr").shape == (12, 20, 3)


def test_sync_cache_hit_is_verified(hostile: Server) -> None:
    scene = spec_scene(16, 8)
    scene["image"]["background"] = [0.7, 0.1, 0.1]
    with hostile.client() as c:
        first = c.post("/v1/render", json=scene)
        assert first.headers["x-cache"] == "miss"
        deadline = time.monotonic() + 10
        while True:  # the cache write is a background task
            hit = c.post("/v1/render", json=scene)
            if hit.headers["x-cache"] == "hit" or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        assert hit.headers["x-cache"] == "hit"
        # The same image; the bytes may be a later miss's (each render's PNG carries its own
        # timings as metadata, and under load a second request can miss before the first
        # write lands).
        np.testing.assert_array_equal(decode(hit.content, "png"), decode(first.content, "png"))
        for p in (hostile.data_dir / "cache").glob("*/*.png"):
            p.write_bytes(b"\0" * p.stat().st_size)
        r = c.post("/v1/render", json=scene)
        assert r.status_code == 200 and r.headers["x-cache"] == "miss"
        np.testing.assert_array_equal(decode(r.content, "png"), decode(first.content, "png"))


def test_partial_of_a_queued_4096_job_is_cheap(hostile: Server) -> None:
    with hostile.client() as c:
        blocker = submit(c, {"scene": long_scene(77), "priority": 1000})
        big = spec_scene(4096, 4096)
        big["image"]["background"] = [0.0, 0.5, 0.0]
        queued = submit(c, {"scene": big, "priority": -1000})
        try:
            with Bounded(hostile) as b:
                out: list[int] = []

                def get() -> None:
                    with hostile.client() as cc:
                        out.append(cc.get(f"/v1/jobs/{queued['id']}/image?partial=1").status_code)

                threads = [threading.Thread(target=get) for _ in range(8)]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join(120)
            assert out == [200] * 8
            # one 4096^2 black image is built once (192 MB float) and then cached
            assert b.raised <= RSS_BOUND
        finally:
            c.delete(f"/v1/jobs/{queued['id']}")
            c.delete(f"/v1/jobs/{blocker['id']}")


def test_server_survived_everything(hostile: Server) -> None:
    assert hostile.proc.poll() is None
    log = hostile.log()
    assert "Traceback" not in log, log[-4000:]
    metrics = httpx.get(hostile.url + "/metrics", timeout=10).text
    five = [
        line
        for line in metrics.splitlines()
        if line.startswith("tessera_http_requests_total")
        and 'status="5' in line
        and 'route="/readyz"' not in line  # 503 until the engine is open: documented
    ]
    assert five == [], five


# ---------------------------------------------------------------- files and bodies (issue 27)


def _asset(srv: Server, name: str, data: bytes | str) -> str:
    """Put a file in the server's asset folder (the texture folder); its name in a scene."""
    folder = srv.data_dir.parent / "textures"
    (folder / name).write_bytes(data.encode() if isinstance(data, str) else data)
    return name


def _mesh_scene(name: str) -> dict:
    scene = spec_scene(16, 16)
    scene["objects"].append({"type": "mesh", "file": name})
    return scene


def _ply_ascii(faces: int, x: str = "float x", face_rows: str = "3 0 1 2\n") -> str:
    return (
        f"ply\nformat ascii 1.0\nelement vertex 3\nproperty {x}\nproperty float y\n"
        f"property float z\nelement face {faces}\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n" + face_rows
    )


@pytest.mark.parametrize("faces", [700_000_000, 900_000_000, 10**10])
def test_ply_count_bomb_is_refused_from_its_header(hostile: Server, faces: int) -> None:
    """A 200-byte PLY whose header claims 7e8..1e10 faces (the API took 71 s and 5.6 GB
    for 7e8, was OOM-killed at 9e8, answered 500 at 1e10): a 422 naming the element,
    bounded memory, /healthz answering."""
    text = _ply_ascii(faces)
    assert len(text) <= 210
    name = _asset(hostile, f"bomb{faces}.ply", text)
    with Bounded(hostile), hostile.client(timeout=60) as c:
        r = c.post("/v1/render", json=_mesh_scene(name))
    body = _error(r, 422, "objects[3].file")
    msg = body["errors"][0]["message"]
    assert f"'element face {faces}'" in msg and "early end-of-file" in msg, msg


@pytest.mark.parametrize(
    ("name", "data", "words"),
    [
        ("uchar.ply", _ply_ascii(1, face_rows="300 0 1 2\n"), "300 is outside the range of uchar"),
        ("listx.ply", _ply_ascii(1, x="list uchar float x"), "vertex property x is a list"),
        (
            "big.obj",
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/12345678901234567890 3/1\n",
            "big.obj line 5: face refers to a missing texture: texture index 12345678901234567890",
        ),
        (
            "bigv.obj",
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -99999999999999999999\n",
            "bigv.obj line 4: face refers to a missing vertex",
        ),
    ],
    ids=["uchar-overflow", "list-coordinate", "obj-20-digit-vt", "obj-20-digit-v"],
)
def test_malformed_mesh_values_are_422_naming_file_and_line(
    hostile: Server, name: str, data: str, words: str
) -> None:
    _asset(hostile, name, data)
    with Bounded(hostile), hostile.client() as c:
        r = c.post("/v1/render", json=_mesh_scene(name))
    body = _error(r, 422, "objects[3].file")
    assert words in body["errors"][0]["message"], body


def _exr(width: int = 8, height: int = 8) -> bytes:
    import tempfile

    import OpenImageIO as oiio

    with tempfile.NamedTemporaryFile(suffix=".exr") as f:
        out = oiio.ImageOutput.create(f.name)
        assert out.open(f.name, oiio.ImageSpec(width, height, 3, oiio.HALF))
        assert out.write_image(np.full((height, width, 3), 0.5, np.float32))
        out.close()
        return Path(f.name).read_bytes()


@pytest.mark.parametrize("source", ["data", "path"])
def test_corrupt_exr_texture_is_422_naming_it(hostile: Server, source: str) -> None:
    """One byte of the header changed so that an attribute name is not UTF-8 (OpenImageIO's
    error text then failed to decode: a 500)."""
    exr = bytearray(_exr())
    exr[exr.index(b"chlist\x00") + 6] = 0xAA  # the NUL ending a type name
    if source == "data":
        tex = {"wood": {"data": base64.b64encode(bytes(exr)).decode()}}
    else:
        tex = {"wood": {"path": _asset(hostile, "corrupt.exr", bytes(exr))}}
    with Bounded(hostile), hostile.client() as c:
        r = c.post("/v1/render", json=textured(tex, "wood"))
    body = _error(r, 422, f"textures.wood.{source}")
    assert "corrupt" in body["errors"][0]["message"], body


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-32", "utf-32-be"])
def test_non_utf8_bodies_are_refused_with_json(hostile: Server, encoding: str) -> None:
    """UTF-16 and UTF-32 bodies (json.loads would decode them, and a rule that read the raw
    bytes would not see their keys): 400 naming the encoding."""
    body = json.dumps(_mesh_scene("tetra.obj")).encode(encoding)
    for route in ("/v1/render", "/v1/jobs"):
        payload = body if route == "/v1/render" else json.dumps({"scene": 1}).encode(encoding)
        with hostile.client() as c:
            r = c.post(route, content=payload, headers={"Content-Type": "application/json"})
        err = _error(r, 400)
        assert err["code"] == "malformed_json" and "must be UTF-8" in err["message"], err


def _loop_cpu_s(pid: int) -> float:
    """CPU seconds the server's main thread (uvicorn's event loop) has used."""
    fields = Path(f"/proc/{pid}/task/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _grid_obj(n: int) -> str:
    """An n x n vertex grid as triangles (2 (n-1)^2 faces)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack([i.ravel() / n, j.ravel() / n, np.zeros(n * n)], 1)
    k = (i[:-1, :-1] * n + j[:-1, :-1]).ravel() + 1
    f = np.concatenate([np.stack([k, k + n, k + 1], 1), np.stack([k + 1, k + n, k + n + 1], 1)])
    lines = [f"v {a:.4f} {b:.4f} 0" for a, b, _ in v.tolist()]
    lines += [f"f {a} {b} {c}" for a, b, c in f.tolist()]
    return "\n".join(lines) + "\n"


def test_escaped_mesh_key_is_still_read_off_the_event_loop(hostile: Server) -> None:
    """A small body whose mesh object is written with JSON escapes ("m\\u0065sh", and the
    "type" key too), naming a 500k-triangle OBJ whose last face is malformed: the reader
    parses the whole file (then names its last line), and the event loop's thread spends
    a fraction of that: the parse ran in a worker process. The /healthz latency during
    the request is printed (a figure, not a bound: the machine is shared)."""
    n = 501
    text = _grid_obj(n) + "f 1 2 x\n"
    lines = text.count("\n")
    _asset(hostile, "grid.obj", text)
    scene = json.dumps(_mesh_scene("grid.obj"))
    scene = scene.replace('"type": "mesh"', '"typ\\u0065": "m\\u0065sh"')
    assert '"mesh"' not in scene and len(scene) < 16 * 1024
    pid = hostile.proc.pid
    worst = [0.0]
    done = threading.Event()

    def poll() -> None:
        with httpx.Client(timeout=30) as c:
            while not done.is_set():
                t0 = time.perf_counter()
                assert c.get(hostile.url + "/healthz").status_code == 200
                worst[0] = max(worst[0], time.perf_counter() - t0)
                time.sleep(0.1)

    before = _loop_cpu_s(pid)
    poller = threading.Thread(target=poll)
    poller.start()
    try:
        with Bounded(hostile), hostile.client(timeout=120) as c:
            r = c.post("/v1/render", content=scene, headers={"Content-Type": "application/json"})
    finally:
        done.set()
        poller.join()
    loop_cpu = _loop_cpu_s(pid) - before
    print(f"[loop] main-thread CPU {loop_cpu:.3f} s, worst /healthz {worst[0] * 1000:.0f} ms")
    body = _error(r, 422, "objects[3].file")
    assert f"grid.obj line {lines}:" in body["errors"][0]["message"], body  # read to the end
    # Reading the file costs most of a second of CPU or more (the fast path over 750k
    # lines, then the line-by-line scan of 500k faces that names the last one), all of it
    # on the loop's thread when the parse ran there; off it, the loop's share (receiving
    # the body, answering /healthz) measured 0.1-0.28 s, the high end with another test
    # file rendering beside this one (make test runs two workers).
    assert loop_cpu < 0.45, loop_cpu


def test_escaped_cs1230_keys_are_bounded_like_plain_ones(hostile: Server) -> None:
    """A CS1230 template bomb whose keys are written with JSON escapes."""
    scene = json.dumps(_cs1230_bomb(24, lights=True))
    scene = scene.replace('"globalData"', '"gl\\u006fbalData"')
    scene = scene.replace('"cameraData"', '"c\\u0061meraData"')
    assert '"globalData"' not in scene and '"cameraData"' not in scene
    with Bounded(hostile), hostile.client(timeout=60) as c:
        r = c.post("/v1/render", content=scene, headers={"Content-Type": "application/json"})
    assert "expands to more than" in json.dumps(_error(r, 422))


def test_server_survived_the_file_cases(hostile: Server) -> None:
    test_server_survived_everything(hostile)
