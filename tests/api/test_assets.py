"""Uploaded assets on a real server (``PUT``/``HEAD /v1/assets/{sha256}``, scenes naming
``asset:sha256:<hex>``): the digest is verified (400), the tenant's quota holds (413),
a tenant cannot name another's asset and an unknown one is a 404 naming it, an
interrupted or refused upload leaves nothing behind, a repeated upload is a no-op, and a
scene on an uploaded glTF renders like the same file read from disk by the reference."""

from __future__ import annotations

import hashlib
import socket
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import CLEAN_EXIT, Server, start_server
from helpers import decode

trimesh = pytest.importorskip("trimesh", reason="trimesh writes the test's glTF files")

ALICE, BOB = "alice-asset-key", "bob-asset-key"
QUOTA = 200_000


def glb(size: float = 1.0, colour=(200, 40, 40, 255)) -> bytes:
    """A glTF binary of a box with a base colour, written by trimesh."""
    box = trimesh.creation.box(extents=(size, size, size))
    box.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(
            baseColorFactor=colour, metallicFactor=0.0, roughnessFactor=1.0
        )
    )
    return trimesh.Scene(box).export(file_type="glb")


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(
        tmp_path_factory.mktemp("assets") / "data",
        args=["--api-key", ALICE, "--api-key", BOB],
        env={"TESSERA_LIMITS__ASSET_QUOTA_BYTES": str(QUOTA)},
    )
    try:
        yield s
    finally:
        assert s.stop() in CLEAN_EXIT


def leftovers(s: Server) -> list[str]:
    return [p.name for p in (s.data_dir / "assets" / "tmp").iterdir()]


def scene_on(asset: str) -> dict:
    return {
        "camera": {"eye": [1.5, 1.2, 2.5], "look_at": [0, 0, 0]},
        "image": {"width": 48, "height": 36},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [2, 3, 4], "color": [1, 1, 1]}],
        "objects": [{"type": "mesh", "file": asset}],
    }


def test_upload_head_and_repeat(srv: Server) -> None:
    data = glb(1.0)
    d = sha(data)
    with srv.client(ALICE) as c:
        assert c.head(f"/v1/assets/{d}").status_code == 404
        r = c.put(f"/v1/assets/{d}", content=data)
        assert r.status_code == 201, r.text
        body = r.json()
        assert body["asset"] == f"asset:sha256:{d}" and body["type"] == "glb"
        assert body["triangles"] == 12 and body["size"] == len(data)
        assert c.head(f"/v1/assets/{d}").status_code == 200
        blobs = sorted(p.name for p in (srv.data_dir / "assets" / "blobs").iterdir())
        again = c.put(f"/v1/assets/{d}", content=data)
        assert again.status_code == 200 and again.json()["created"] is False
        assert sorted(p.name for p in (srv.data_dir / "assets" / "blobs").iterdir()) == blobs
    assert leftovers(srv) == []


def test_digest_mismatch_is_400_and_stores_nothing(srv: Server) -> None:
    data = glb(0.7)
    wrong = sha(data + b"x")
    with srv.client(ALICE) as c:
        r = c.put(f"/v1/assets/{wrong}", content=data)
        assert r.status_code == 400
        err = r.json()["error"]
        assert err["code"] == "digest_mismatch" and sha(data) in err["message"]
        assert c.head(f"/v1/assets/{wrong}").status_code == 404
        assert c.put("/v1/assets/NOTHEX", content=data).status_code == 400
    assert leftovers(srv) == []


def test_quota_is_413(srv: Server) -> None:
    big = b"ply\nformat ascii 1.0\ncomment " + b"x" * (QUOTA + 10) + b"\n"
    with srv.client(BOB) as c:
        r = c.put(f"/v1/assets/{sha(big)}", content=big)
        assert r.status_code == 413, r.text
        assert "quota" in r.json()["error"]["message"]

        def chunks():  # no Content-Length: refused while it streams
            for i in range(0, len(big), 16384):
                yield big[i : i + 16384]

        r = c.put(f"/v1/assets/{sha(big)}", content=chunks())
        assert r.status_code == 413
        assert c.head(f"/v1/assets/{sha(big)}").status_code == 404
    assert leftovers(srv) == []


def test_a_bad_type_or_an_unreadable_mesh_is_422(srv: Server) -> None:
    with srv.client(BOB) as c:
        text = b"hello, this is not a mesh\n"
        r = c.put(f"/v1/assets/{sha(text)}", content=text)
        assert r.status_code == 422 and r.json()["error"]["code"] == "asset_invalid"
        broken = glb(1.0)[:60]
        r = c.put(f"/v1/assets/{sha(broken)}", content=broken)
        assert r.status_code == 422, r.text
        assert "glTF" in r.json()["error"]["message"]
        assert c.head(f"/v1/assets/{sha(broken)}").status_code == 404
    assert leftovers(srv) == []


def test_tenants_are_isolated_and_unknown_is_404(srv: Server) -> None:
    data = glb(0.9)
    d = sha(data)
    with srv.client(ALICE) as a, srv.client(BOB) as b:
        assert a.put(f"/v1/assets/{d}", content=data).status_code == 201
        assert b.head(f"/v1/assets/{d}").status_code == 404
        for c, status in ((b, 404), (a, 200)):
            r = c.post("/v1/render", json=scene_on(f"asset:sha256:{d}"))
            assert r.status_code == status, r.text
            if status == 404:
                assert f"asset:sha256:{d}" in r.json()["error"]["message"]
        unknown = "0" * 64
        r = a.post("/v1/render", json=scene_on(f"asset:sha256:{unknown}"))
        assert r.status_code == 404 and unknown in r.json()["error"]["message"]
        r = b.post("/v1/jobs", json={"scene": scene_on(f"asset:sha256:{d}")})
        assert r.status_code == 404
        # Bob uploading the same bytes makes them his too (stored once)
        r = b.put(f"/v1/assets/{d}", content=data)
        assert r.status_code == 201 and r.json()["shared"] is True
        assert b.post("/v1/render", json=scene_on(f"asset:sha256:{d}")).status_code == 200


def test_interrupted_upload_leaves_nothing(srv: Server) -> None:
    data = glb(0.8)
    d = sha(data)
    head = (
        f"PUT /v1/assets/{d} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {ALICE}\r\n"
        f"Content-Length: {len(data)}\r\n\r\n"
    ).encode()
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as s:
        s.sendall(head + data[: len(data) // 2])
    with srv.client(ALICE) as c:
        for _ in range(50):  # the server notices the closed connection
            if not leftovers(srv):
                break
            c.get("/healthz")
        assert c.head(f"/v1/assets/{d}").status_code == 404
    assert leftovers(srv) == []
    assert not any(p.name.startswith(d) for p in (srv.data_dir / "assets" / "blobs").iterdir())


def test_a_scene_on_an_uploaded_gltf_renders_like_the_file(srv: Server, tmp_path) -> None:
    from tessera.reference import render_reference
    from tessera.scene.meshes import expand_mesh_files
    from tessera.scene.parse import parse_scene

    data = glb(1.0)
    d = sha(data)
    with srv.client(ALICE) as c:
        c.put(f"/v1/assets/{d}", content=data)
        r = c.post("/v1/render?format=exr32", json=scene_on(f"asset:sha256:{d}"))
        assert r.status_code == 200, r.text
        img = decode(r.content, "exr32")
    (tmp_path / "m.glb").write_bytes(data)
    local = expand_mesh_files(parse_scene(scene_on("m.glb")), tmp_path)
    ref = render_reference(local, scene_dir=str(tmp_path))
    assert np.count_nonzero(ref[:, :, 0] > 2 * ref[:, :, 1] + 0.05) > 100  # the red box
    off = np.abs(img - ref).max(axis=2) > 2 / 255
    assert off.mean() < 0.01, off.mean()


def test_the_client_uploads_what_the_server_lacks_then_submits(srv: Server, tmp_path) -> None:
    import json

    import httpx
    from tessera_client import Client

    data = glb(0.6, colour=(40, 200, 40, 255))
    (tmp_path / "tree.glb").write_bytes(data)
    (tmp_path / "scene.json").write_text(json.dumps(scene_on("tree.glb")))
    puts: list[str] = []
    transport = httpx.HTTPTransport()

    class Counting(httpx.BaseTransport):
        def handle_request(self, request: httpx.Request) -> httpx.Response:
            if request.method == "PUT":
                puts.append(request.url.path)
            return transport.handle_request(request)

    with Client(srv.url, token=ALICE, transport=Counting()) as c:
        job = c.submit(tmp_path / "scene.json", upload_assets=True)
        assert puts == [f"/v1/assets/{sha(data)}"]
        assert c.has_asset(sha(data))
        job.wait(timeout=120)
        assert job.status == "done", job.error
        again = c.submit(str(tmp_path / "scene.json"), upload_assets=True)
        assert len(puts) == 1  # the server has it: nothing uploaded
        again.wait(timeout=120)
        assert again.status == "done"
