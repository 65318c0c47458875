"""Lights in the normalized camera-relative space (positions (x - eye) / S, attenuation
rescaled to c1, c2 S, c3 S^2)."""

from __future__ import annotations

import math

import numpy as np

from ...device import layout as L
from .. import model as M


def light_table(lights: list, eye: np.ndarray, S: float) -> np.ndarray:
    out = np.zeros(max(1, len(lights)), dtype=L.LIGHT)
    for i, lt in enumerate(lights):
        rec = out[i]
        rec["type"] = L.LIGHT_CODES[lt.type]
        rec["color"][:3] = lt.color
        if isinstance(lt, M.DirectionalLight):
            d = -np.asarray(lt.direction, dtype=np.float64)
            rec["pos"][:3] = d / np.linalg.norm(d)
            continue
        rec["pos"][:3] = (np.asarray(lt.position, dtype=np.float64) - eye) / S
        c1, c2, c3 = lt.attenuation
        rec["atten"][:3] = (c1, c2 * S, c3 * S * S)
        if isinstance(lt, M.SpotLight):
            axis = np.asarray(lt.direction, dtype=np.float64)
            rec["spot"] = (*(axis / np.linalg.norm(axis)), math.radians(lt.angle))
            rec["spot2"][:2] = (math.radians(lt.angle - lt.penumbra), math.radians(lt.penumbra))
    return out
