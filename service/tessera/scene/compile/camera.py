"""The per-launch constants: the camera basis (float64, the eye at the origin), image
size, background, cutoff and depth."""

from __future__ import annotations

import math

import numpy as np

from ... import abi as L
from .. import model as M


def camera_params(
    scene: M.Scene, cutoff: float, max_depth: int, *, scale: float = 1.0, samples: int | None = None
) -> np.ndarray:
    """The PARAMS record. ``scale`` is the scene scale S (lengths are divided by it);
    ``samples`` the base pass's count (default ``image.samples``)."""
    cam, img = scene.camera, scene.image
    samples = img.samples if samples is None else samples
    w = np.subtract(cam.look_at, cam.eye, dtype=np.float64)
    w /= np.linalg.norm(w)
    u = np.cross(w, np.asarray(cam.up, dtype=np.float64))
    u /= np.linalg.norm(u)
    v = np.cross(u, w)
    params = np.zeros(1, dtype=L.PARAMS)
    p = params[0]
    p["u"][:3], p["v"][:3], p["w"][:3] = u, v, w
    p["background"][:3] = img.background
    p["h"] = math.tan(math.radians(cam.fov_y) / 2.0)
    p["aspect"] = img.width / img.height
    p["weight_cutoff"] = cutoff
    p["width"], p["height"] = img.width, img.height
    p["max_depth"] = max_depth
    p["shadows"] = int(img.shadows)
    p["samples"] = samples
    p["grid_n"] = math.isqrt(samples)
    if cam.aperture > 0:
        dist = np.linalg.norm(np.subtract(cam.look_at, cam.eye, dtype=np.float64))
        focal = cam.focal_distance if cam.focal_distance is not None else float(dist)
        p["lens_radius"] = cam.aperture / scale
        p["focal_distance"] = focal / scale
    p["transmission"] = int(img.transmission == "course")
    return params
