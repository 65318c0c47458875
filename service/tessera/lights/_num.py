"""Float64 light falloff shared by the positional kinds (point, spot)."""

from __future__ import annotations

import numpy as np


def attenuation(coeffs, dist: np.ndarray) -> np.ndarray:
    """f_att = min(1, 1 / (c1 + c2 d + c3 d^2)); 1 where the denominator is 0."""
    c1, c2, c3 = (float(c) for c in coeffs)
    den = c1 + c2 * dist + c3 * dist * dist
    with np.errstate(divide="ignore"):
        return np.where(den > 0, np.minimum(1.0, 1.0 / np.where(den > 0, den, 1.0)), 1.0)


def towards(position, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit directions from the points ``p`` to ``position``, distances)."""
    to_light = np.asarray(position, dtype=np.float64) - p
    dist = np.sqrt(np.einsum("ij,ij->i", to_light, to_light))
    return to_light / np.where(dist > 0, dist, 1.0)[:, None], dist


def pack_positional(light, rec: np.void, eye: np.ndarray, S: float) -> None:
    """Colour, camera-relative position / S and attenuation rescaled to (c1, c2 S, c3 S^2)."""
    rec["color"][:3] = light.color
    rec["pos"][:3] = (np.asarray(light.position, dtype=np.float64) - eye) / S
    c1, c2, c3 = light.attenuation
    rec["atten"][:3] = (c1, c2 * S, c3 * S * S)


def shadow_to(light, origin: np.ndarray, ldir: np.ndarray) -> tuple[np.ndarray, bool]:
    """A shadow ray from ``origin`` that ends at the light (t = 1 at its position)."""
    return np.asarray(light.position, dtype=np.float64) - origin, True
