"""Lights in the normalized camera-relative space (positions (x - eye) / S, attenuation
rescaled to c1, c2 S, c3 S^2): each kind packs its own record (tessera/lights/)."""

from __future__ import annotations

import numpy as np

from ... import abi as L
from ...lights import BY_NAME, CODES


def light_table(lights: list, eye: np.ndarray, S: float) -> np.ndarray:
    out = np.zeros(max(1, len(lights)), dtype=L.LIGHT)
    for i, lt in enumerate(lights):
        rec = out[i]
        rec["type"] = CODES[lt.type]
        BY_NAME[lt.type].pack(lt, rec, eye, S)
    return out
