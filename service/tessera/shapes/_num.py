"""Numerical helpers the shapes' float64 reference code shares (vectorised over rays).

Moved here from ``reference/shapes.py`` unchanged: the part ids every shape reports, the
cancellation-free quadratic roots (Ray Tracing Gems ch. 7), the disc caps of the
cylinder and the cone and the longitude used by the (u, v) of revolved shapes.
"""

from __future__ import annotations

import numpy as np

# Parts of a surface (the ``part`` array).
PART_SIDE = 0  # sphere, plane, cylinder/cone side
PART_CAP_TOP = 1  # cylinder disc at y1
PART_CAP_BOTTOM = 2  # cylinder disc at y0, cone base
# Box faces: 2 * axis + (0 for the + face, 1 for the - face).
BOX_XPOS, BOX_XNEG, BOX_YPOS, BOX_YNEG, BOX_ZPOS, BOX_ZNEG = range(6)

TWO_PI = 2.0 * np.pi


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def nearest_of_pair(t0: np.ndarray, t1: np.ndarray, ok: np.ndarray, t_min: float) -> np.ndarray:
    """Smallest of two roots that is > t_min, inf where neither is (or ``ok`` is false)."""
    lo = np.minimum(t0, t1)
    hi = np.maximum(t0, t1)
    t = np.where(lo > t_min, lo, np.where(hi > t_min, hi, np.inf))
    return np.where(ok, t, np.inf)


def stable_roots(a, b, c, disc):
    """Roots of a t^2 + 2 b t + c with quarter discriminant ``disc`` (>= 0 where used).

    ``q = -(b + sign(b) sqrt(disc))``; ``t0 = c / q``, ``t1 = q / a``.  Where
    ``q == 0`` (then b = disc = 0 and c = 0 for a real root) both roots are 0.
    """
    sq = np.sqrt(np.maximum(disc, 0.0))
    q = -(b + np.where(b >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = np.where(q != 0, c / np.where(q != 0, q, 1.0), 0.0)
        t1 = np.where((q != 0) & (a != 0), q / np.where(a != 0, a, 1.0), t0)
    return t0, t1


def caps(o, d, radius, heights, parts, t_min):
    """Candidate hits on horizontal discs of ``radius`` at the given heights."""
    out = []
    dy = d[:, 1]
    nz = dy != 0
    safe = np.where(nz, dy, 1.0)
    for yc, part in zip(heights, parts, strict=True):
        t = (yc - o[:, 1]) / safe
        x = o[:, 0] + t * d[:, 0]
        z = o[:, 2] + t * d[:, 2]
        ok = nz & (t > t_min) & (x * x + z * z <= radius * radius)
        out.append((np.where(ok, t, np.inf), part))
    return out


def pick(cands, n_rays):
    """Nearest candidate: (t, index into cands); ties go to the earlier candidate."""
    ts = np.stack([c[0] for c in cands], axis=1)
    k = np.argmin(ts, axis=1)
    t = ts[np.arange(n_rays), k]
    return t, k


def longitude_u(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """u = -theta / 2pi for theta < 0, else 1 - theta / 2pi, theta = atan2(z, x)."""
    theta = np.arctan2(z, x)
    return np.where(theta < 0, -theta / TWO_PI, 1.0 - theta / TWO_PI)
