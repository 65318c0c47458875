"""The host mirror of the kernel structs (device/layout.py) against the kernel itself.

``probe_layout()`` runs the ``layout_probe`` kernel, which writes ``sizeof``/``offsetof``
of the structs as this device's OpenCL C compiler lays them out; every entry must equal
the numpy dtypes (``layout_mismatches`` empty), on every device.
"""

from __future__ import annotations

import numpy as np
from tessera.device import layout as L


def test_probe_matches_dtypes(cl_device):
    probe = cl_device.probe_layout()
    assert len(probe) == len(L.PROBE), "the probe kernel and PROBE list different entries"
    assert L.layout_mismatches(probe) == []
    # Every probed size and offset is non-zero: a probe that wrote nothing would not pass.
    assert all(want > 0 for _, want in L.PROBE) and np.all(probe > 0)


def test_mismatch_is_reported():
    """layout_mismatches names the field and both numbers (so a failure above is legible)."""
    probe = np.array([want for _, want in L.PROBE], dtype=np.uint32)
    assert L.layout_mismatches(probe) == []
    probe[0] += 16
    (msg,) = L.layout_mismatches(probe)
    assert L.PROBE[0][0] in msg and str(L.PROBE[0][1]) in msg and str(L.PROBE[0][1] + 16) in msg


def test_float4_fields_are_16_byte_aligned():
    for dt in (L.OBJECT, L.MATERIAL, L.LIGHT, L.BVH_NODE, L.PARAMS, L.TEXTURE_INFO):
        assert dt.itemsize % 16 == 0, dt
        for name, (fdt, off) in dt.fields.items():
            if fdt.shape == (4,):
                assert off % 16 == 0, (dt, name, off)
