"""Scenes, image decoding (OpenImageIO, independently of tessera.imageio) and the
reference comparison the API tests share."""

from __future__ import annotations

import copy
import json
import os
import tempfile
import time
from importlib.resources import files
from typing import Any

import httpx
import numpy as np
import OpenImageIO as oiio
from tessera.reference import render_reference
from tessera.scene import parse_scene

EXTENSIONS = {
    "png": ".png",
    "jpeg": ".jpg",
    "tiff": ".tif",
    "exr": ".exr",
    "exr32": ".exr",
    "hdr": ".hdr",
}


def spec_scene(width: int = 64, height: int = 48, **image: Any) -> dict:
    """The spec's example scene (plane, mirror sphere, rotated box) at a small size."""
    scene = json.loads((files("tessera") / "examples" / "spec.json").read_text())
    scene["image"].update(width=width, height=height, **image)
    return scene


def long_scene(k: int = 0) -> dict:
    """A scene that renders for many seconds on two CPU cores (2040 tiles of 32 px, 64
    samples); tests that use it cancel it. ``k`` changes only the background (another hash)."""
    scene = spec_scene(1920, 1080, samples=64)
    scene["image"]["background"] = [0.0, 0.0, 0.001 * k]
    return scene


def medium_scene(k: int = 0) -> dict:
    """A scene that renders for a couple of seconds (2040 tiles of 32 px, 16 samples)."""
    scene = spec_scene(1920, 1080, samples=16)
    scene["image"]["background"] = [0.0, 0.001 * k, 0.0]
    return scene


def variant(scene: dict, k: int) -> dict:
    """The same scene with another background: a different hash, the same cost."""
    out = copy.deepcopy(scene)
    out["image"]["background"] = [0.001 * k, 0.0, 0.0]
    return out


def decode(data: bytes, fmt: str) -> np.ndarray:
    """Pixels of an image file as float32 (h, w, c), as OpenImageIO reads them (8-bit: code/255)."""
    fd, path = tempfile.mkstemp(suffix=EXTENSIONS[fmt])
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        inp = oiio.ImageInput.open(path)
        assert inp is not None, oiio.geterror()
        try:
            fmt_name = inp.format_name()
            pixels = inp.read_image(format="float")
        finally:
            inp.close()
    finally:
        os.unlink(path)
    assert pixels is not None
    expected = {
        "png": "png",
        "jpeg": "jpeg",
        "tiff": "tiff",
        "exr": "openexr",
        "exr32": "openexr",
        "hdr": "hdr",
    }
    assert fmt_name == expected[fmt], (fmt_name, fmt)
    return np.asarray(pixels, dtype=np.float32)


def srgb_codes(linear: np.ndarray) -> np.ndarray:
    """The spec's 8-bit encoding, written out here in float64: clamp, sRGB curve, round half up."""
    x = np.clip(linear, 0.0, 1.0)
    v = np.where(x < 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.floor(v * 255.0 + 0.5) / 255.0


def reference(scene: dict) -> np.ndarray:
    """The float64 reference image of ``scene`` (linear radiance)."""
    sc = parse_scene(scene)
    return render_reference(sc, width=sc.image.width, height=sc.image.height)


# Tolerances, per format, on the fraction of pixels whose worst channel is off by more
# than ``atol + rtol * |reference|``. The engine traces in float32 against a float64
# reference, so silhouette pixels may flip (hence a fraction, not all pixels):
#  - 8-bit formats: 2 codes, as the float32 rounding can move a code by one;
#  - JPEG (quality 95, 4:4:4) rings at edges: 16 codes for 99 % of pixels, and a mean
#    error under 1.5 codes;
#  - float formats: 2/255 absolute, plus half's 1e-3 and RGBE's 1/128 relative error.
TOLERANCES = {
    "png": (2 / 255, 0.0, 0.01),
    "jpeg": (16 / 255, 0.0, 0.01),
    "tiff": (2 / 255, 1e-4, 0.01),
    "exr": (2 / 255, 2e-3, 0.01),
    "exr32": (2 / 255, 1e-4, 0.01),
    "hdr": (2 / 255, 1 / 64, 0.01),
}


def compare_with_reference(data: bytes, fmt: str, scene: dict) -> float:
    """Assert the image file matches the reference within the format's tolerance;
    returns the fraction of pixels off."""
    got = decode(data, fmt)
    sc = parse_scene(scene)
    assert got.shape == (sc.image.height, sc.image.width, 3), got.shape
    ref = reference(scene)
    if fmt in ("png", "jpeg"):
        want = (
            srgb_codes(ref)
            if sc.image.encoding == "srgb"
            else np.floor(np.clip(ref, 0, 1) * 255 + 0.5) / 255
        )
    else:
        want = ref
    atol, rtol, max_fraction = TOLERANCES[fmt]
    off = (np.abs(got - want) > atol + rtol * np.abs(want)).any(axis=2)
    fraction = float(off.mean())
    assert fraction <= max_fraction, (
        f"{fmt}: {fraction:.2%} of pixels differ from the reference by more than "
        f"{atol:.4f} + {rtol} x |ref| (allowed {max_fraction:.0%}); "
        f"max |diff| {np.abs(got - want).max():.4f}"
    )
    if fmt == "jpeg":
        mean = float(np.abs(got - want).mean())
        assert mean <= 1.5 / 255, f"jpeg: mean |diff| {mean * 255:.2f} codes (allowed 1.5)"
    return fraction


def wait_job(
    client: httpx.Client,
    job_id: str,
    statuses: tuple[str, ...] = ("done",),
    timeout: float = 120.0,
    **cond: Any,
) -> dict:
    """Poll a job until its status is one of ``statuses`` (and, with ``min_tiles``, it has
    at least that many tiles done); fails on a final status not asked for."""
    deadline = time.monotonic() + timeout
    min_tiles = cond.get("min_tiles", 0)
    job: dict = {}
    while time.monotonic() < deadline:
        r = client.get(f"/v1/jobs/{job_id}")
        assert r.status_code == 200, r.text
        job = r.json()
        if job["status"] in statuses and job["progress"]["tiles_done"] >= min_tiles:
            return job
        if job["status"] in ("done", "failed", "canceled") and job["status"] not in statuses:
            raise AssertionError(f"job {job_id} ended {job['status']}: {job['error']}")
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} not {statuses} after {timeout} s: {job}")


def submit(client: httpx.Client, body: dict) -> dict:
    """POST /v1/jobs expecting 202; the single job or the first of a batch."""
    r = client.post("/v1/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()["jobs"][0]


def tiles_rendered(client: httpx.Client) -> int:
    """Tiles every device has rendered so far (GET /v1/devices)."""
    return sum(d["tiles"] for d in client.get("/v1/devices").json()["devices"])


def settled_tiles(client: httpx.Client, timeout: float = 10.0, step: float = 0.5) -> int:
    """Wait until no tile lands for ``step`` seconds (a tile already on a device may still
    finish after a cancel); the count then. Fails if tiles keep landing for ``timeout``."""
    counts = [tiles_rendered(client)]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(step)
        counts.append(tiles_rendered(client))
        if counts[-1] == counts[-2]:
            return counts[-1]
    raise AssertionError(f"tiles still landing after {timeout} s: {counts}")
