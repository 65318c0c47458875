"""Texture coordinates per shape, texel lookup and texture loading (reference renderer).

docs/scene-format.md leaves the per-shape (u, v) formulas to the project ("Brown
CSCI 1230 course convention").  They are written out below; each shape's code is its
``uv`` in the registry (``tessera/shapes/<name>.py``, next to its intersection).

All formulas work on the hit point ``p = (x, y, z)`` in the shape's *object*
space (before its transform) and the ``part`` reported by :mod:`.shapes`.  They
give (u, v) in [0, 1] with **v = 0 at the bottom of the image** and u growing to
the right, as seen from outside the surface with +y up.

Sphere (centre c, radius r; q = (p - c) / r):
    theta = atan2(q_z, q_x)
    u = -theta / (2 pi)        if theta < 0
    u = 1 - theta / (2 pi)     otherwise          (longitude)
    v = 0.5 + asin(q_y) / pi                      (latitude; 0 at the south pole)

Box (s = (p - min) / (max - min) per axis, each in [0, 1]), per face:
    +x: u = 1 - s_z, v = s_y          -x: u = s_z,     v = s_y
    +y: u = s_x,     v = 1 - s_z      -y: u = s_x,     v = s_z
    +z: u = s_x,     v = s_y          -z: u = 1 - s_x, v = s_y

Cylinder and cone side (radius r, heights y0 < y1):
    u as for the sphere with theta = atan2(z, x)
    v = (y - y0) / (y1 - y0)
Caps and discs by planar projection (radius r):
    top disc (y = y1):    u = 0.5 + x / (2 r),  v = 0.5 - z / (2 r)
    bottom disc / base:   u = 0.5 + x / (2 r),  v = 0.5 + z / (2 r)

Plane (point p0, unit normal n): an orthonormal tangent frame (t_u, t_v) with
    h = (0, 0, -1) if |n_y| > max(|n_x|, |n_z|) else (0, 1, 0)
    t_u = normalize(cross(h, n)),  t_v = cross(n, t_u)
    u = (p - p0) . t_u,  v = (p - p0) . t_v      (one texture tile per unit length)
(for n = +y this is u = x, v = -z like the box's top face; for n = +z, u = x, v = y).

Mesh (docs/scene-format.md "Meshes"): the per-vertex (u, v) of the file (or inline ``uvs``)
interpolated with the barycentric weights of the hit point in its triangle (v = 0 at the
bottom of the image, the OBJ ``vt`` convention); a mesh without (u, v) ignores its
material's texture.  Computed in :func:`.mesh.mesh_uv`.

Texel lookup (image of w x h texels, row 0 the top row of the file), with the
material's ``repeat`` (r_u, r_v): U = u r_u, V = v r_v, then
    nearest:  col = floor(U w) mod w,   row = h - 1 - (floor(V h) mod h)
    bilinear: x = U w - 0.5, y = V h - 0.5 (texel centres at integer x, y counted
              from the bottom), the four neighbours wrap (repeat), weights by the
              fractional parts.
    bilinear-corner (the CS1230 course's filter; texel corners on the lookup grid):
              x = U w, y = (1 - V) h counted from the top row; texels
              (floor(x), floor(x) + 1) x (floor(y), floor(y) + 1), wrapping, weights
              by the fractional parts (half a texel from the centre-aligned lookup).
Images are used as stored: 8-bit values / 255, 16-bit / 65535, float as is, no
sRGB decoding; grey images are expanded to RGB and alpha is dropped.
"""

from __future__ import annotations

import base64
import os
import tempfile
from typing import Any

import numpy as np

from ..shapes import get
from ..shapes._num import TWO_PI  # noqa: F401 - re-exported
from ..shapes._num import longitude_u as _longitude_u  # noqa: F401 - re-exported
from ..shapes.box import box_uv  # noqa: F401 - re-exported
from ..shapes.cylinder import revolved_uv  # noqa: F401 - re-exported
from ..shapes.plane import plane_frame, plane_uv  # noqa: F401 - re-exported
from ..shapes.sphere import sphere_uv  # noqa: F401 - re-exported
from .shapes import params_of


def surface_uv(kind: str, params: Any, p_obj: np.ndarray, part: np.ndarray):
    """(u, v) of object-space hit points ``p_obj`` (n, 3) on a shape; see the module docstring
    (each shape's ``uv`` in its module, ``tessera/shapes/<name>.py``)."""
    prm = params_of(kind, params)
    p_obj = np.atleast_2d(np.asarray(p_obj, dtype=np.float64))
    part = np.broadcast_to(np.asarray(part), (len(p_obj),))
    return get(kind).uv(p_obj, prm, part)


# --------------------------------------------------------------------------- lookup


def sample_texture(
    image: np.ndarray, u, v, repeat=(1.0, 1.0), filter: str = "nearest"
) -> np.ndarray:
    """Texel colours (n, 3) at (u, v) with tiling ``repeat``; see the module docstring."""
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    uu = np.asarray(u, dtype=np.float64) * float(repeat[0])
    vv = np.asarray(v, dtype=np.float64) * float(repeat[1])
    if filter == "nearest":
        col = np.mod(np.floor(uu * w), w).astype(np.int64)
        row_b = np.mod(np.floor(vv * h), h).astype(np.int64)
        return img[h - 1 - row_b, col]
    if filter == "bilinear":
        # Texel centres at integer coordinates (x right, y up from the bottom).
        x = uu * w - 0.5
        y = vv * h - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        c0 = np.mod(x0, w).astype(np.int64)
        c1 = np.mod(x0 + 1, w).astype(np.int64)
        r0 = h - 1 - np.mod(y0, h).astype(np.int64)
        r1 = h - 1 - np.mod(y0 + 1, h).astype(np.int64)
    elif filter == "bilinear-corner":
        # The course's: texel corners on the grid, x = U w, y = (1 - V) h from the top.
        x = uu * w
        y = (1.0 - vv) * h
        x0 = np.floor(x)
        y0 = np.floor(y)
        c0 = np.mod(x0, w).astype(np.int64)
        c1 = np.mod(x0 + 1, w).astype(np.int64)
        r0 = np.mod(y0, h).astype(np.int64)
        r1 = np.mod(y0 + 1, h).astype(np.int64)
    else:
        raise ValueError(f"unknown texture filter {filter!r}")
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    return (
        (1 - fx) * (1 - fy) * img[r0, c0]
        + fx * (1 - fy) * img[r0, c1]
        + (1 - fx) * fy * img[r1, c0]
        + fx * fy * img[r1, c1]
    )


# --------------------------------------------------------------------------- loading


def as_rgb(array: np.ndarray) -> np.ndarray:
    """A float64 (h, w, 3) array from (h, w), (h, w, 1), (h, w, 2|3|4) pixel data."""
    a = np.asarray(array)
    if a.dtype == np.uint8:
        a = a.astype(np.float64) / 255.0
    elif a.dtype == np.uint16:
        a = a.astype(np.float64) / 65535.0
    else:
        a = a.astype(np.float64)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.shape[2] in (1, 2):  # grey (+ alpha)
        a = np.repeat(a[:, :, :1], 3, axis=2)
    return np.ascontiguousarray(a[:, :, :3])


_MAGIC = (
    (b"\x89PNG", ".png"),
    (b"\xff\xd8", ".jpg"),
    (b"II*\x00", ".tif"),
    (b"MM\x00*", ".tif"),
    (b"v/1\x01", ".exr"),
)


def read_image_file(path: str) -> np.ndarray:
    """Read an image with OpenImageIO in its stored format, as float64 RGB (no sRGB decoding)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise ValueError(f"cannot read texture {path!r}: {oiio.geterror()}")
    try:
        pixels = inp.read_image(inp.spec().format)  # native type: uint8 stays uint8
    finally:
        inp.close()
    if pixels is None:
        raise ValueError(f"cannot read texture {path!r}")
    return as_rgb(pixels)


def decode_image_bytes(data: bytes) -> np.ndarray:
    """Decode PNG/JPEG/TIFF/EXR bytes (through a temporary file named by the magic number)."""
    suffix = next((ext for magic, ext in _MAGIC if data.startswith(magic)), ".img")
    fd, tmp = tempfile.mkstemp(suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        return read_image_file(tmp)
    finally:
        os.unlink(tmp)


def load_textures(scene, scene_dir: str | None = None) -> dict[str, np.ndarray]:
    """All of ``scene.textures`` as float64 (h, w, 3) arrays; paths relative to ``scene_dir``."""
    out: dict[str, np.ndarray] = {}
    base = scene_dir if scene_dir is not None else os.getcwd()
    for name, tex in scene.textures.items():
        if tex.data is not None:
            out[name] = decode_image_bytes(base64.b64decode(tex.data))
        else:
            out[name] = read_image_file(os.path.join(base, tex.path))
    return out
