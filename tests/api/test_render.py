"""POST /v1/render against a real server: every format against the reference renderer,
format negotiation, the render headers, the result cache."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest
from conftest import Server
from helpers import compare_with_reference, decode, spec_scene, submit, variant, wait_job
from tessera.imageio import MEDIA_TYPES

FORMATS = ["png", "jpeg", "tiff", "exr", "exr32", "hdr"]
NO_CACHE = {"Cache-Control": "no-cache, no-store"}


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_matches_the_reference(client: httpx.Client, fmt: str) -> None:
    scene = spec_scene(64, 48)
    r = client.post(f"/v1/render?format={fmt}", json=scene, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == MEDIA_TYPES[fmt]
    compare_with_reference(r.content, fmt, scene)


def test_linear_encoding_and_odd_sizes(client: httpx.Client) -> None:
    # 67 x 41: tiles of 32 px clipped at both edges; encoding "linear" skips the sRGB curve.
    scene = spec_scene(67, 41, encoding="linear")
    r = client.post("/v1/render", json=scene, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    compare_with_reference(r.content, "png", scene)


def test_supersampled_render_matches_the_reference(client: httpx.Client) -> None:
    scene = spec_scene(48, 32, samples=4)
    r = client.post("/v1/render?format=exr32", json=scene, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    assert r.headers["x-samples"] == "4"
    assert int(r.headers["x-rays"]) >= 48 * 32 * 4
    compare_with_reference(r.content, "exr32", scene)


@pytest.mark.parametrize(
    ("accept", "fmt"),
    [
        ("image/png", "png"),
        ("image/jpeg", "jpeg"),
        ("image/tiff", "tiff"),
        ("image/x-exr", "exr"),
        ("image/vnd.radiance", "hdr"),
        ("text/html, image/jpeg;q=0.5, image/tiff;q=0.9", "tiff"),
        ("*/*", "png"),
        ("image/*", "png"),
    ],
)
def test_accept_header_picks_the_format(client: httpx.Client, accept: str, fmt: str) -> None:
    r = client.post("/v1/render", json=spec_scene(16, 16), headers={"Accept": accept})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == MEDIA_TYPES[fmt]
    decode(r.content, fmt)


def test_query_format_wins_over_accept(client: httpx.Client) -> None:
    r = client.post(
        "/v1/render?format=jpg", json=spec_scene(16, 16), headers={"Accept": "image/png"}
    )
    assert r.status_code == 200
    assert r.headers["content-type"] == "image/jpeg"


def test_render_headers(client: httpx.Client) -> None:
    scene = spec_scene(40, 30)
    r = client.post("/v1/render", json=scene, headers=NO_CACHE)
    assert r.status_code == 200
    h = r.headers
    assert float(h["x-render-seconds"]) > 0
    assert float(h["x-rays-per-second"]) > 0
    assert int(h["x-rays"]) >= 40 * 30
    assert h["x-samples"] == "1"
    features = h["x-features"].split(",")
    assert "has_sphere" in features and "has_plane" in features
    assert "has_cone" in h["x-features-skipped"].split(",")
    assert h["x-compile-cache"] in ("memory", "disk", "miss")
    assert h["x-cache"] == "miss"
    assert len(h["x-scene-hash"]) == 64


def test_result_cache_hit_and_bypass(client: httpx.Client) -> None:
    scene = spec_scene(32, 24)
    scene["image"]["background"] = [0.123, 0.0, 0.0]  # a scene no other test renders
    first = client.post("/v1/render", json=scene)
    assert first.status_code == 200
    assert first.headers["x-cache"] == "miss"
    # the same scene written differently (defaults spelt out, keys reordered) is the same scene
    same = dict(reversed(list(scene.items())))
    same["version"] = 1
    same["image"] = {**scene["image"], "max_depth": 5}
    for _ in range(100):  # the cache is written after the response: give it a moment
        second = client.post("/v1/render", json=same)
        if second.headers["x-cache"] == "hit":
            break
        time.sleep(0.05)
    assert second.headers["x-cache"] == "hit"
    assert second.headers["x-scene-hash"] == first.headers["x-scene-hash"]
    # (a miss while the first entry was being written may have stored its own copy: same
    # pixels, its own render time in the metadata)
    assert np.array_equal(decode(second.content, "png"), decode(first.content, "png"))
    assert second.headers["x-rays"] == first.headers["x-rays"]  # stats kept with the entry
    # another format of the same scene is another entry
    other = client.post("/v1/render?format=tiff", json=scene)
    assert other.headers["x-cache"] == "miss"
    # no-cache forces a render
    forced = client.post("/v1/render", json=scene, headers={"Cache-Control": "no-cache"})
    assert forced.headers["x-cache"] == "miss"
    # (the files differ: each carries its own render time as metadata; the pixels do not)
    assert np.array_equal(decode(forced.content, "png"), decode(first.content, "png"))


def test_cs1230_scenefile_body(client: httpx.Client) -> None:
    course = {
        "globalData": {"ambientCoeff": 0.5, "diffuseCoeff": 0.5, "specularCoeff": 0.5},
        "cameraData": {
            "position": [0, 0, 5],
            "focus": [0, 0, 0],
            "up": [0, 1, 0],
            "heightAngle": 45,
        },
        "groups": [
            {
                "lights": [{"type": "directional", "color": [1, 1, 1], "direction": [0, 0, -1]}],
                "primitives": [{"type": "sphere", "diffuse": [1, 0, 0]}],
            }
        ],
    }
    r = client.post("/v1/render", json=course)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"


def test_concurrent_renders_and_a_job(client: httpx.Client, server: Server) -> None:
    """More sync requests than render slots, different kernel variants, a job beside them:
    every request is answered correctly."""
    job = submit(client, {"scene": variant(spec_scene(96, 64, max_depth=2), 301)})
    scenes = [variant(spec_scene(40, 30, max_depth=1 + k % 3), 310 + k) for k in range(8)]

    def one(scene: dict) -> bytes:
        with server.client() as c:
            r = c.post("/v1/render?format=exr32", json=scene, headers=NO_CACHE)
            assert r.status_code == 200, r.text
            return r.content

    with ThreadPoolExecutor(6) as pool:
        images = list(pool.map(one, scenes))
    for data, scene in zip(images, scenes, strict=True):
        compare_with_reference(data, "exr32", scene)
    wait_job(client, job["id"])
