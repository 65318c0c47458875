"""The one host mirror of the kernel structs (kernels/common/_types.cl).

Each dtype lists its fields with explicit offsets and the struct's size, exactly as the
OpenCL C compiler lays them out (float4 aligned to 16 bytes, uint to 4).  A device test
(tests/kernels/test_layout.py) runs the ``layout_probe`` kernel and compares
``sizeof``/``offsetof`` with these dtypes on every device found.

The ``type`` fields hold the registries' codes (``shapes.CODES``, ``lights.CODES``,
``materials.CODES``: list indices, the kernels' ``SHAPE_*``/``LIGHT_*``/``MATERIAL_*``);
``Object.flags`` holds the bits of ``abi/flags.py``.
"""

from __future__ import annotations

import numpy as np

MATERIAL_PARAMS = 4  # float4s of a model's parameter block (_types.cl: Material.param)

_f4 = (np.float32, 4)


def _struct(fields: list[tuple[str, object]], itemsize: int) -> np.dtype:
    names, formats, offsets = [], [], []
    off = 0
    for name, fmt in fields:
        dt = np.dtype(fmt)
        align = 16 if dt.shape == (4,) else dt.alignment
        off = (off + align - 1) // align * align
        names.append(name)
        formats.append(fmt)
        offsets.append(off)
        off += dt.itemsize
    assert off <= itemsize, (fields, off, itemsize)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": itemsize})


OBJECT = _struct(
    [
        ("m0", _f4),
        ("m1", _f4),
        ("m2", _f4),
        ("p0", _f4),
        ("p1", _f4),
        ("type", np.uint32),
        ("material", np.uint32),
        ("flags", np.uint32),
        ("pad", np.uint32),
    ],
    96,
)
MATERIAL = _struct(
    [
        ("param", (np.float32, (MATERIAL_PARAMS, 4))),
        ("reflective", _f4),
        ("transparent", _f4),
        ("tex", _f4),
        ("type", np.uint32),
        ("texture", np.int32),
        ("tex_filter", np.int32),
        ("pad", np.int32),
    ],
    128,
)
LIGHT = _struct(
    [
        ("pos", _f4),
        ("color", _f4),
        ("atten", _f4),
        ("spot", _f4),
        ("spot2", _f4),
        ("type", np.uint32),
        ("pad0", np.uint32),
        ("pad1", np.uint32),
        ("pad2", np.uint32),
    ],
    96,
)
BVH_NODE = _struct([("bmin", _f4), ("bmax", _f4)], 32)
TEXTURE_INFO = _struct(
    [("offset", np.uint32), ("width", np.uint32), ("height", np.uint32), ("pad", np.uint32)], 16
)
PARAMS = _struct(
    [
        ("u", _f4),
        ("v", _f4),
        ("w", _f4),
        ("background", _f4),
        ("h", np.float32),
        ("aspect", np.float32),
        ("weight_cutoff", np.float32),
        ("pad0", np.float32),
        ("width", np.uint32),
        ("height", np.uint32),
        ("n_objects", np.uint32),
        ("n_planes", np.uint32),
        ("n_lights", np.uint32),
        ("n_nodes", np.uint32),
        ("max_depth", np.uint32),
        ("shadows", np.uint32),
        ("lens_radius", np.float32),
        ("focal_distance", np.float32),
        ("samples", np.uint32),
        ("grid_n", np.uint32),
        ("transmission", np.uint32),
        ("pad1", np.uint32),
        ("pad2", np.uint32),
        ("pad3", np.uint32),
    ],
    144,
)

# What layout_probe writes, in order: (label, expected value from the dtypes above).
PROBE = [
    ("sizeof(Object)", OBJECT.itemsize),
    ("offsetof(Object, p0)", OBJECT.fields["p0"][1]),
    ("offsetof(Object, type)", OBJECT.fields["type"][1]),
    ("sizeof(Material)", MATERIAL.itemsize),
    ("offsetof(Material, tex)", MATERIAL.fields["tex"][1]),
    ("offsetof(Material, texture)", MATERIAL.fields["texture"][1]),
    ("sizeof(Light)", LIGHT.itemsize),
    ("offsetof(Light, type)", LIGHT.fields["type"][1]),
    ("sizeof(BVHNode)", BVH_NODE.itemsize),
    ("sizeof(TextureInfo)", TEXTURE_INFO.itemsize),
    ("sizeof(Params)", PARAMS.itemsize),
    ("offsetof(Params, h)", PARAMS.fields["h"][1]),
    ("offsetof(Params, width)", PARAMS.fields["width"][1]),
    ("offsetof(Params, n_nodes)", PARAMS.fields["n_nodes"][1]),
    ("offsetof(Params, shadows)", PARAMS.fields["shadows"][1]),
    ("offsetof(Params, lens_radius)", PARAMS.fields["lens_radius"][1]),
    ("offsetof(Params, transmission)", PARAMS.fields["transmission"][1]),
]


def layout_mismatches(probe: np.ndarray) -> list[str]:
    """Compare the probe kernel's output with the dtypes; empty when they agree."""
    return [
        f"{label}: kernel {int(got)} != host {want}"
        for (label, want), got in zip(PROBE, probe, strict=False)
        if int(got) != want
    ]
