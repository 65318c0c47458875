"""Render passes (``image.passes``, docs/scene-format.md "Passes"): what the kernels'
passes buffer holds (kernels/entry/passes.cl), its conversion to world units, the id <->
name tables, and the channel layout of the multi-channel EXR.

The kernel writes, per pixel, 13 floats (:data:`RAW_FIELDS`) in the camera-relative space
at scene scale S the compiled scene uses; :func:`assemble` turns them into named float32
arrays in world units (depth x S, position eye + S p) and the object slots into object
ids (the primitive's index in document order, ``tessera.scene.flat.flatten``).

Channel names follow Blender's OpenEXR multilayer output for the view layer passes
without the layer prefix, the way Nuke and Blender read single-part EXRs: ``R G B A``,
``Z``, ``N.X N.Y N.Z`` (Blender's "Normal" pass), ``albedo.R albedo.G albedo.B`` (Blender's
"DiffCol"), ``P.X P.Y P.Z`` (Blender's "Position"), ``object_id`` and ``material_id``
(Blender's IndexOB and IndexMA: float channels holding whole numbers).
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from .scene import model as M

PASS_NAMES = M.PASS_NAMES
RAW_FIELDS = 13  # floats per pixel in the kernel's passes buffer (passes.cl: PASS_FLOATS)
# passes.cl's layout: name -> slice of the raw record
_RAW = {
    "alpha": slice(0, 1),
    "depth": slice(1, 2),
    "normal": slice(2, 5),
    "albedo": slice(5, 8),
    "position": slice(8, 11),
    "object_id": slice(11, 12),
    "material_id": slice(12, 13),
}
CHANNELS: dict[str, tuple[str, ...]] = {
    "color": ("R", "G", "B"),
    "alpha": ("A",),
    "depth": ("Z",),
    "normal": ("N.X", "N.Y", "N.Z"),
    "albedo": ("albedo.R", "albedo.G", "albedo.B"),
    "position": ("P.X", "P.Y", "P.Z"),
    "object_id": ("object_id",),
    "material_id": ("material_id",),
}
"""EXR channel names of each pass (Blender/OpenEXR conventions, see the module doc)."""
FULL_FLOAT = {"depth", "position", "object_id", "material_id"}
"""Passes stored as 32-bit float even in a half-float EXR (distances and whole numbers)."""
MAX_ID_TABLE = 10_000
"""Objects (or materials) above which the id table is left out of the metadata."""


def asked(image: M.Image) -> tuple[str, ...]:
    """The passes an image asks for, colour first, in the order of PASS_NAMES."""
    return ("color", *image.extra_passes())


def slot_objects(flat) -> np.ndarray:
    """Object id (primitive index) of each kernel tie priority (dispatch.cl object_prio:
    planes first, then the bounded objects in slot order)."""
    kind = np.asarray(flat.kind)
    plane = np.flatnonzero(kind == _plane_kind())
    bounded = np.flatnonzero(kind != _plane_kind())
    return np.concatenate([plane, bounded]).astype(np.int64)


def _plane_kind() -> int:
    from .scene.flat import KIND

    return KIND["plane"]


def assemble(raw: np.ndarray, cs, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The passes ``names`` (not colour) from the kernel's raw (h, w, 13) records, in world
    units: depth (h, w) with +inf where the first sample missed, position (h, w, 3), ids
    (h, w) float32 whole numbers (-1: background)."""
    out: dict[str, np.ndarray] = {}
    for name in names:
        if name == "color":
            continue
        a = raw[..., _RAW[name]]
        # (in place on one float64 copy: frame-sized temporaries are fresh pages each render)
        if name == "depth":
            t = a[..., 0].astype(np.float64)
            miss = t >= np.finfo(np.float32).max
            t *= cs.scale
            t[miss] = np.inf
            out[name] = t.astype(np.float32)
        elif name == "position":
            miss = raw[..., 1] >= np.finfo(np.float32).max
            p = a.astype(np.float64)
            p *= cs.scale
            p += cs.eye
            p[miss] = 0.0
            out[name] = p.astype(np.float32)
        elif name == "object_id":
            slot = a[..., 0].astype(np.int64)
            table = cs.pass_objects if cs.pass_objects is not None else np.zeros(0, np.int64)
            ok = (slot >= 0) & (slot < len(table))
            if len(table):
                ids = np.where(ok, table[np.clip(slot, 0, len(table) - 1)], -1)
            else:  # no objects: every pixel is background
                ids = np.full(slot.shape, -1)
            out[name] = ids.astype(np.float32)
        elif name in ("alpha", "material_id"):
            out[name] = np.ascontiguousarray(a[..., 0], dtype=np.float32)
        else:
            out[name] = np.ascontiguousarray(a, dtype=np.float32)
    return out


# --------------------------------------------------------------------------- id tables

_STEP = re.compile(r"\.?([A-Za-z_]+)\[(\d+)\]")


def _at(scene: M.Scene, path: str):
    """The scene object at a flatten path (``objects[2].children[0]``), or None."""
    node: Any = scene
    for key, idx in _STEP.findall(path):
        items = getattr(node, key, None)
        if not isinstance(items, list) or int(idx) >= len(items):
            return None
        node = items[int(idx)]
    return node


def id_tables(scene: M.Scene) -> dict:
    """The id <-> name tables written into the image metadata: ``objects`` and
    ``materials``, each a list indexed by id of ``{"path": ..., "name": ...}`` (objects: the
    JSON path and the object's ``name`` or null; materials: the name a material was
    referenced by, ``"default"``, or ``"inline"`` with the path of its first object). A
    table of more than MAX_ID_TABLE entries is replaced by its length."""
    from .scene.animation import still
    from .scene.flat import flatten

    scene = still(scene)
    flat = flatten(scene)
    n = len(flat)
    tables: dict[str, Any] = {}
    if n > MAX_ID_TABLE:
        tables["objects"] = {"count": n, "omitted": True}
    else:
        objs = []
        for i in range(n):
            path = flat.path(i)
            o = _at(scene, path) if not flat.bulk else None
            objs.append({"path": path, "name": getattr(o, "name", None)})
        tables["objects"] = objs
    m = len(flat.materials)
    if m > MAX_ID_TABLE or n > MAX_ID_TABLE:
        tables["materials"] = {"count": m, "omitted": True}
        return tables
    mats: list[dict | None] = [None] * m
    for i in range(n):
        j = int(flat.material[i])
        if mats[j] is not None:
            continue
        o = _at(scene, flat.path(i)) if not flat.bulk else None
        ref = getattr(o, "material", None) if o is not None else None
        if isinstance(ref, str):
            mats[j] = {"name": ref}
        elif ref is None and o is not None:
            mats[j] = {"name": "default"}
        else:
            mats[j] = {"name": "inline", "path": flat.path(i)}
    tables["materials"] = mats
    return tables


# --------------------------------------------------------------------------- channels


def channel_stack(
    color: np.ndarray, passes: dict[str, np.ndarray], names: tuple[str, ...]
) -> tuple[np.ndarray, list[str], list[str]]:
    """(h, w, c) float32 pixels, their channel names and the pass each belongs to, for
    ``names`` (colour first where asked), in the order of PASS_NAMES."""
    planes, chans, owner = [], [], []
    for name in PASS_NAMES:
        if name not in names:
            continue
        a = color if name == "color" else passes[name]
        if a.ndim == 2:
            a = a[..., None]
        planes.append(np.asarray(a, dtype=np.float32))
        chans.extend(CHANNELS[name])
        owner.extend([name] * len(CHANNELS[name]))
    return np.concatenate(planes, axis=2), chans, owner


def single_pass(color: np.ndarray, passes: dict[str, np.ndarray], name: str) -> np.ndarray:
    """One pass as an (h, w, c) float image (c = 1 or 3)."""
    a = color if name == "color" else passes[name]
    return a if a.ndim == 3 else a[..., None]


def normalised(a: np.ndarray, name: str) -> np.ndarray:
    """A pass mapped to [0, 1] for an 8-bit image (PNG, docs/api-contract.md): depth from
    the nearest (0) to the farthest hit (1), background 1; normals from [-1, 1]; positions
    by each axis's range; ids as (id + 1) / (largest id + 1), background 0; colour, alpha
    and albedo as they are."""
    a = np.asarray(a, dtype=np.float64)
    if name in ("color", "alpha", "albedo"):
        return a
    if name == "normal":
        return 0.5 * (a + 1.0)
    if name == "depth":
        fin = np.isfinite(a)
        if not fin.any():
            return np.ones_like(a)
        lo, hi = float(a[fin].min()), float(a[fin].max())
        span = hi - lo if hi > lo else 1.0
        return np.where(fin, (a - lo) / span, 1.0)
    if name == "position":
        lo, hi = a.min(axis=(0, 1)), a.max(axis=(0, 1))
        span = np.where(hi > lo, hi - lo, 1.0)
        return (a - lo) / span
    # ids: 0 background, the ids spread over (0, 1]
    top = float(a.max()) if a.size else 0.0
    return np.where(a < 0, 0.0, (a + 1.0) / (top + 1.0 if top >= 0 else 1.0))


# --------------------------------------------------------------------------- files

FLOAT_FORMATS = ("exr", "exr32", "tiff")
"""Formats that hold every pass (named float channels); others get colour only (all
passes) or one normalised pass (``?pass=``)."""
DEPTH_DEFINITION = "distance along the primary ray of the pixel's first sample, world units"


def pass_metadata(scene: M.Scene | None, names: tuple[str, ...]) -> dict:
    """What the file says about its passes: ``render_passes`` (the passes it holds),
    ``depth_pass`` (the definition), ``object_ids`` / ``material_ids`` (id tables)."""
    meta: dict[str, Any] = {"render_passes": list(names)}
    if "depth" in names:
        meta["depth_pass"] = DEPTH_DEFINITION + " (+inf: background)"
    if scene is not None and ({"object_id", "material_id"} & set(names)):
        tables = id_tables(scene)
        if "object_id" in names:
            meta["object_ids"] = tables["objects"]
        if "material_id" in names:
            meta["material_ids"] = tables["materials"]
    return meta


def encode_passes(
    color: np.ndarray,
    passes: dict[str, np.ndarray],
    names: tuple[str, ...],
    fmt: str,
    encoding: str,
    meta: dict,
    *,
    scene: M.Scene | None = None,
    only: str | None = None,
) -> bytes:
    """The image file of a render with passes: every pass of ``names`` as named channels
    (float formats), the colour image (8-bit formats, ``only`` None), or just the pass
    ``only`` (float: its channels as written in the full file; 8-bit: :func:`normalised`)."""
    from .imageio import encode_channels, encode_image, parse_format

    name = parse_format(fmt)
    if only is not None:
        if only not in names:
            raise KeyError(only)
        meta = {**meta, **pass_metadata(scene, (only,))}
        if name in FLOAT_FORMATS:
            a = single_pass(color, passes, only)
            meta["channels"] = list(CHANNELS[only])  # TIFF keeps no channel names of its own
            return encode_channels(a, CHANNELS[only], name, full_float=_wide(only), metadata=meta)
        if only == "color":
            return encode_image(color, name, encoding=encoding, metadata=meta)
        a = normalised(single_pass(color, passes, only), only)
        return encode_image(a, name, encoding="linear", metadata=meta)
    if name not in FLOAT_FORMATS:
        return encode_image(color, name, encoding=encoding, metadata=meta)
    pixels, chans, owner = channel_stack(color, passes, names)
    meta = {**meta, **pass_metadata(scene, names), "channels": chans}
    wide = [c for c, o in zip(chans, owner, strict=True) if o in FULL_FLOAT]
    return encode_channels(pixels, chans, name, full_float=wide, metadata=meta)


def _wide(name: str) -> tuple[str, ...]:
    return CHANNELS[name] if name in FULL_FLOAT else ()


def from_channels(chans: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(colour, passes by name) back from a file's named channels (:func:`channel_stack`'s
    inverse; a pass whose channels are not all there is left out)."""
    h, w = next(iter(chans.values())).shape
    color = np.zeros((h, w, 3), dtype=np.float32)
    for k, c in enumerate(CHANNELS["color"]):
        if c in chans:
            color[..., k] = chans[c]
    passes: dict[str, np.ndarray] = {}
    for name, cs in CHANNELS.items():
        if name == "color" or not all(c in chans for c in cs):
            continue
        a = np.stack([chans[c] for c in cs], axis=2)
        passes[name] = a[..., 0] if len(cs) == 1 else a
    return color, passes
