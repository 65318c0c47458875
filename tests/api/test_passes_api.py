"""Render passes over HTTP (issue 22) against a real server: ``POST /v1/render?format=exr``
returns every pass of image.passes as named channels, ``?pass=NAME`` one pass (float in
EXR/TIFF, normalised in PNG), and a bad ``pass`` or ``image.passes`` is a 422 naming it."""

from __future__ import annotations

import httpx
import numpy as np
from tessera.imageio import read_channels, read_image, read_metadata
from tessera.reference import render_reference_passes
from tessera.scene.parse import parse_scene

NO_CACHE = {"Cache-Control": "no-cache, no-store"}
PASSES = ["color", "alpha", "depth", "normal", "albedo", "position", "object_id", "material_id"]


def scene(passes=PASSES) -> dict:
    return {
        "camera": {"eye": [0, 1.5, 6], "look_at": [0, 0.7, 0], "fov_y": 45},
        "image": {"width": 40, "height": 30, "passes": passes},
        "lights": [{"type": "point", "position": [3, 5, 4], "color": [1, 1, 1]}],
        "objects": [
            {"type": "plane", "material": {"diffuse": [0.5, 0.5, 0.5]}},
            {"type": "sphere", "name": "ball", "center": [0, 1, 0], "radius": 1},
        ],
    }


def test_exr_holds_every_pass(client: httpx.Client) -> None:
    body = scene()
    r = client.post("/v1/render?format=exr", json=body, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    chans, types = read_channels(r.content)
    assert sorted(chans) == sorted(
        "R G B A Z N.X N.Y N.Z albedo.R albedo.G albedo.B P.X P.Y P.Z object_id material_id".split()
    )
    assert types["Z"] == types["object_id"] == types["P.X"] == "float"
    ref = render_reference_passes(parse_scene(body))
    same = chans["object_id"] == ref["object_id"]
    assert same.mean() >= 0.99 and set(np.unique(ref["object_id"])) == {-1, 0, 1}
    hit = same & (ref["object_id"] >= 0)
    np.testing.assert_allclose(chans["Z"][hit], ref["depth"][hit], rtol=2e-5)
    np.testing.assert_allclose(chans["N.Y"][hit], ref["normal"][hit][:, 1], atol=1e-3)  # half
    meta = read_metadata(r.content)
    assert meta["tessera:render_passes"] == ",".join(PASSES)
    assert '"name": "ball"' in meta["tessera:object_ids"]


def test_one_pass_float_and_png(client: httpx.Client) -> None:
    body = scene()
    r = client.post("/v1/render?format=exr32&pass=depth", json=body, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    chans, types = read_channels(r.content)
    assert list(chans) == ["Z"] and types == {"Z": "float"}
    ref = render_reference_passes(parse_scene(body))["depth"]
    fin = np.isfinite(ref) & np.isfinite(chans["Z"])
    assert fin.mean() > 0.5 and np.isinf(chans["Z"][np.isinf(ref)]).mean() >= 0.99
    np.testing.assert_allclose(chans["Z"][fin], ref[fin], rtol=2e-5)

    png = client.post("/v1/render?pass=normal", json=body, headers=NO_CACHE)
    assert png.status_code == 200, png.text
    assert png.headers["content-type"] == "image/png"
    img = read_image(png.content)
    assert img.shape == (30, 40, 3)
    # the plane's normal (0, 1, 0) maps to (0.5, 1, 0.5); the bottom row sees the plane
    np.testing.assert_allclose(img[-1, 0], [0.5, 1.0, 0.5], atol=1 / 255)


def test_unknown_or_unasked_pass_is_a_422_naming_it(client: httpx.Client) -> None:
    r = client.post("/v1/render", json=scene(["color", "zbuffer"]), headers=NO_CACHE)
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert any(
        "image.passes" in (e["path"] + e["message"]) and "zbuffer" in e["message"]
        for e in err["errors"]
    ), err
    r = client.post("/v1/render?pass=depth", json=scene(["color", "normal"]), headers=NO_CACHE)
    assert r.status_code == 422, r.text
    (e,) = r.json()["error"]["errors"]
    assert e["path"] == "pass" and "image.passes" in e["message"]
    r = client.post("/v1/render?pass=zbuffer", json=scene(), headers=NO_CACHE)
    assert r.status_code == 422 and r.json()["error"]["errors"][0]["path"] == "pass"


def test_progressive_with_passes_is_a_422(client: httpx.Client) -> None:
    body = scene(["depth"])
    body["image"]["budget_ms"] = 200
    r = client.post("/v1/render", json=body, headers=NO_CACHE)
    assert r.status_code == 422, r.text
    assert "image.passes" in r.text and "progressive" in r.text


def test_an_exr_job_keeps_every_pass(client: httpx.Client) -> None:
    from helpers import submit, wait_job

    job = submit(client, {"scene": scene(["color", "depth", "object_id"]), "format": "exr"})
    wait_job(client, job["id"])
    img = client.get(f"/v1/jobs/{job['id']}/image")
    assert img.status_code == 200, img.text
    chans, types = read_channels(img.content)
    assert sorted(chans) == ["B", "G", "R", "Z", "object_id"]
    assert types["Z"] == "float"
    ref = render_reference_passes(parse_scene(scene()))
    same = chans["object_id"] == ref["object_id"]
    assert same.mean() >= 0.99
    hit = same & (ref["object_id"] >= 0)
    np.testing.assert_allclose(chans["Z"][hit], ref["depth"][hit], rtol=2e-5)


def test_a_job_serves_one_pass(client: httpx.Client) -> None:
    from helpers import submit, wait_job

    body = scene(["color", "depth", "normal"])
    job = submit(client, {"scene": body, "format": "exr32"})
    wait_job(client, job["id"])
    url = f"/v1/jobs/{job['id']}/image"
    r = client.get(url + "?pass=depth")
    assert r.status_code == 200, r.text
    chans, types = read_channels(r.content)
    assert list(chans) == ["Z"] and types == {"Z": "float"}
    ref = render_reference_passes(parse_scene(body))["depth"]
    fin = np.isfinite(ref) & np.isfinite(chans["Z"])
    assert fin.mean() > 0.5
    np.testing.assert_allclose(chans["Z"][fin], ref[fin], rtol=2e-5)
    png = client.get(url + "?pass=normal&format=png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    np.testing.assert_allclose(read_image(png.content)[-1, 0], [0.5, 1.0, 0.5], atol=1 / 255)
    r = client.get(url + "?pass=object_id")
    assert r.status_code == 422 and r.json()["error"]["errors"][0]["path"] == "pass"
    assert "image.passes" in r.text
    png_job = submit(client, {"scene": body, "format": "png"})
    wait_job(client, png_job["id"])
    r = client.get(f"/v1/jobs/{png_job['id']}/image?pass=depth")
    assert r.status_code == 422 and "exr" in r.json()["error"]["message"]
