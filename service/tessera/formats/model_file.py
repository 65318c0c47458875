"""A model file (glTF 2.0, OBJ, PLY) as a whole Tessera scene, for ``tessera render
model.glb`` and ``tessera convert model.glb``: the file as one mesh object (expanded into
its parts, scene/meshes.py), the glTF's first perspective camera or a camera framing the
bounds, the glTF's KHR_lights_punctual lights or a default rig. The defaults are stated in
docs/scene-format-notes.md ("A model file as a scene").
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..scene.model import Scene

SUFFIXES = (".gltf", ".glb", ".obj", ".ply")
DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480
FRAMING_FOV = 40.0  # degrees, the default camera's vertical field of view
FRAMING_DIRECTION = (0.45, 0.35, 1.0)  # from the bounds' centre towards the default eye
BACKGROUND = (0.05, 0.05, 0.07)
AMBIENT = (0.15, 0.15, 0.15)
# The default rig: a key light over the camera's right shoulder and a dimmer fill from
# its left, both directional (in camera terms: right, up, towards the scene).
KEY = ((0.6, 0.8, 1.0), (0.85, 0.85, 0.85))
FILL = ((-0.7, 0.2, 1.0), (0.3, 0.3, 0.3))


def is_model_file(path: str | Path) -> bool:
    return str(path).lower().endswith(SUFFIXES)


def world_bounds(scene: Scene, meshes: list) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) corners of a box holding every mesh as placed by its objects: each
    mesh's own box, its eight corners mapped (exact for axis-aligned placements, a little
    larger otherwise; enough to frame it)."""
    from ..scene.flat import flatten

    flat = flatten(scene)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    bits = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=bool)
    for k in np.unique(flat.mesh[flat.mesh >= 0]):
        v = np.asarray(meshes[int(k)].vertices, dtype=np.float64)
        corners = np.where(bits, v.max(axis=0), v.min(axis=0))  # (8, 3)
        mats = flat.matrices[np.unique(flat.matrix_id[flat.mesh == k])]  # (j, 4, 4)
        w = corners @ mats[:, :3, :3].transpose(0, 2, 1) + mats[:, None, :3, 3]
        lo = np.minimum(lo, w.reshape(-1, 3).min(axis=0))
        hi = np.maximum(hi, w.reshape(-1, 3).max(axis=0))
    return lo, hi


def framing_camera(lo: np.ndarray, hi: np.ndarray, aspect: float) -> dict:
    """A camera on FRAMING_DIRECTION from the centre of the bounds, far enough that their
    bounding sphere fits the narrower field of view."""
    c = (lo + hi) / 2
    r = max(float(np.linalg.norm(hi - lo)) / 2, 1e-6)
    half = math.radians(FRAMING_FOV) / 2
    if aspect < 1:
        half = math.atan(math.tan(half) * aspect)
    d = np.asarray(FRAMING_DIRECTION) / np.linalg.norm(FRAMING_DIRECTION)
    eye = c + d * (r / math.sin(half)) * 1.05
    return {"eye": eye.tolist(), "look_at": c.tolist(), "up": [0, 1, 0], "fov_y": FRAMING_FOV}


def default_lights(camera: dict) -> list[dict]:
    """The key and fill lights, placed relative to the camera."""
    eye = np.asarray(camera["eye"], float)
    w = np.asarray(camera["look_at"], float) - eye
    w /= np.linalg.norm(w)
    u = np.cross(w, np.asarray(camera.get("up", (0, 1, 0)), float))
    u /= np.linalg.norm(u)
    v = np.cross(u, w)
    out = []
    for (x, y, z), colour in (KEY, FILL):
        towards_light = x * u + y * v - z * w
        out.append({"type": "directional", "direction": (-towards_light).tolist(), "color": colour})
    return out


def scene_for_model(
    path: str | Path,
    *,
    width: int | None = None,
    height: int | None = None,
    notes: list[str] | None = None,
) -> Scene:
    """The expanded scene of a model file (its folder is the scene folder: the scene's
    file paths are relative to it)."""
    from ..scene.meshes import expand_mesh_files, load_meshes
    from ..scene.parse import parse_scene

    p = Path(path)
    base = p.resolve().parent
    w = width or DEFAULT_WIDTH
    h = height or DEFAULT_HEIGHT
    stub = parse_scene(
        {
            "camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]},
            "objects": [{"type": "mesh", "file": p.name}],
        }
    )
    scene = expand_mesh_files(stub, base, notes=notes)
    camera = lights = None
    if p.suffix.lower() in (".gltf", ".glb"):
        from ..formats import gltf
        from ..scene.meshes import gltf_file

        g = gltf_file(base / p.name, "objects[0].file")
        got = gltf.first_camera(g, w)
        if got is not None:
            camera, (cw, ch) = got
            if height is None:
                h = ch
        lights = gltf.punctual_lights(g) or None
    if camera is None:
        from ..scene.flat import flatten

        meshes = load_meshes(flatten(scene), scene_dir=base)
        lo, hi = world_bounds(scene, meshes)
        camera = framing_camera(lo, hi, w / h)
    data = scene.model_dump(mode="json")
    data["camera"] = camera
    data["lights"] = lights if lights is not None else default_lights(camera)
    data["ambient"] = list(AMBIENT) if lights is None else [0.05, 0.05, 0.05]
    data["image"] = {**data["image"], "width": w, "height": h, "background": list(BACKGROUND)}
    return parse_scene(data)
