"""Meshes over HTTP: files from the server's asset folder (the texture folder), never outside
it; inline meshes; the mesh bytes in the result cache key; the memory budget (413 naming the
estimate) before anything is compiled."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator

import numpy as np
import OpenImageIO as oiio
import pytest
from conftest import CLEAN_EXIT, Server, start_server
from helpers import spec_scene

TETRA_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


@pytest.fixture(scope="module")
def mesh_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, object]]:
    assets = tmp_path_factory.mktemp("assets")
    (assets / "tetra.obj").write_text(TETRA_OBJ)
    (assets / "sub").mkdir()
    (assets / "sub" / "tetra.obj").write_text(TETRA_OBJ)
    srv = start_server(
        tmp_path_factory.mktemp("meshes") / "data",
        env={"TESSERA_TEXTURE_DIR": str(assets), "TESSERA_LIMITS__MAX_SCENE_BYTES": "200000"},
    )
    try:
        yield srv, assets
    finally:
        assert srv.stop() in CLEAN_EXIT


def _scene(mesh: dict) -> dict:
    s = spec_scene(48, 32)
    s["objects"].append(
        {
            "material": {"diffuse": [0.9, 0.3, 0.1]},
            "transform": [{"translate": [-0.5, 0.2, 0.5]}],
            **mesh,
        }
    )
    return s


def _pixels(png: bytes) -> np.ndarray:
    with tempfile.NamedTemporaryFile(suffix=".png") as f:
        f.write(png)
        f.flush()
        return oiio.ImageBuf(f.name).get_pixels(oiio.UINT8)


def test_a_mesh_file_from_the_asset_folder_renders(mesh_server) -> None:
    srv, _ = mesh_server
    with srv.client() as c:
        a = c.post("/v1/render", json=_scene({"type": "mesh", "file": "tetra.obj"}))
        assert a.status_code == 200, a.text
        v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float).tolist()
        inline = {
            "type": "mesh",
            "vertices": v,
            "faces": [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
        b = c.post("/v1/render", json=_scene(inline))
        assert b.status_code == 200, b.text
        plain = c.post("/v1/render", json=spec_scene(48, 32))
        assert np.array_equal(_pixels(a.content), _pixels(b.content))
        assert not np.array_equal(_pixels(a.content), _pixels(plain.content))


@pytest.mark.parametrize(
    ("file", "needle"),
    [
        ("nope.obj", "not found"),
        ("../outside.obj", "'..'"),
        ("/etc/passwd", "relative"),
        ("a\u0000b.obj", "NUL"),
        ("d/" * 2500 + "m.obj", ""),
    ],
)
def test_mesh_files_outside_or_missing_are_422_by_path(mesh_server, file: str, needle: str) -> None:
    srv, _ = mesh_server
    with srv.client() as c:
        r = c.post("/v1/render", json=_scene({"type": "mesh", "file": file}))
    assert r.status_code == 422, r.text
    errs = r.json()["error"]["errors"]
    assert any(e["path"].startswith("objects[") and needle in e["message"] for e in errs), errs
    assert "/tmp" not in r.text  # no server paths in errors


def test_the_cache_key_covers_the_mesh_bytes(mesh_server) -> None:
    srv, assets = mesh_server
    scene = _scene({"type": "mesh", "file": "sub/tetra.obj"})
    with srv.client() as c:
        first = c.post("/v1/render", json=scene)
        assert first.status_code == 200
        for _ in range(100):  # the result is cached after the response went out
            again = c.post("/v1/render", json=scene)
            if again.headers["X-Cache"] == "hit":
                break
            time.sleep(0.05)
        assert again.status_code == 200
        assert again.headers["X-Cache"] == "hit"
        assert again.headers["X-Scene-Hash"] == first.headers["X-Scene-Hash"]
        (assets / "sub" / "tetra.obj").write_text(TETRA_OBJ.replace("v 0 0 1", "v 0 0 1.5"))
        changed = c.post("/v1/render", json=scene)
        assert changed.status_code == 200
        assert changed.headers["X-Cache"] == "miss"
        assert changed.headers["X-Scene-Hash"] != first.headers["X-Scene-Hash"]


def test_a_scene_over_the_memory_budget_is_413_naming_the_estimate(mesh_server) -> None:
    srv, _ = mesh_server
    scene = spec_scene(32, 32)
    scene["objects"] += [
        {"type": "sphere", "center": [i * 0.01, 0, -5], "radius": 0.005} for i in range(2000)
    ]  # 2000 x 132 bytes > the 200000-byte budget
    with srv.client() as c:
        r = c.post("/v1/render", json=scene)
        j = c.post("/v1/jobs", json={"scene": scene})
    assert r.status_code == 413, r.text
    (err,) = r.json()["error"]["errors"]
    assert err["path"] == "objects" and "bytes" in err["message"] and "budget" in err["message"]
    assert j.status_code == 413, j.text


def test_jobs_render_meshes_too(mesh_server) -> None:
    srv, _ = mesh_server
    with srv.client() as c:
        r = c.post("/v1/jobs", json={"scene": _scene({"type": "mesh", "file": "tetra.obj"})})
        assert r.status_code == 202, r.text
        job = r.json()["jobs"][0] if "jobs" in r.json() else r.json()
        jid = job["id"]
        for _ in range(600):
            s = c.get(f"/v1/jobs/{jid}").json()
            if s["status"] in ("done", "failed", "canceled"):
                break
            time.sleep(0.05)
        assert s["status"] == "done", s
        img = c.get(f"/v1/jobs/{jid}/image")
        assert img.status_code == 200 and img.content[:4] == b"\x89PNG"
