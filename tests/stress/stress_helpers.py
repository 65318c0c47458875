"""Shared helpers of the stress suite: an exact (50-digit Decimal) intersection oracle,
surface residuals, random shapes/transforms/rays, and image comparison.

The oracle is independent of both the kernels and the float64 reference renderer: it
solves each shape's equation in ``decimal`` at 50 significant digits from the exact
binary values of the float64 inputs, so its answer is the true nearest hit of the given
float64 ray to within ~1e-45 relative (far below anything float32 or float64 resolve).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from decimal import Decimal, localcontext
from typing import Any

import numpy as np

PREC = 50


def stress_settings(max_examples: int):
    """Hypothesis settings of a stress test: ``max_examples`` derandomized examples (CI is
    reproducible) and no deadline (an example may compile a kernel variant).

    ``TESSERA_STRESS=explore`` switches to random examples, ten times as many, for a
    local bug hunt."""
    from hypothesis import HealthCheck, settings

    explore = os.environ.get("TESSERA_STRESS", "") == "explore"
    return settings(
        max_examples=max_examples * (10 if explore else 1),
        derandomize=not explore,
        deadline=None,
        suppress_health_check=[
            HealthCheck.too_slow,
            HealthCheck.function_scoped_fixture,
            HealthCheck.data_too_large,
        ],
        print_blob=True,
    )


KINDS = ("sphere", "box", "cylinder", "cone", "plane")
CLOSED = {"sphere", "box"}


# --------------------------------------------------------------------------- exact oracle


def _D(x: float) -> Decimal:
    return Decimal(float(x))  # exact binary value of the float


@dataclass(frozen=True)
class OracleHit:
    """Nearest hit t (None on a miss), the part hit, and the unit object-space normal."""

    t: float | None
    part: str = ""
    normal: tuple[float, float, float] | None = None


def _roots(a: Decimal, b: Decimal, c: Decimal) -> list[Decimal]:
    """Real roots of a t^2 + b t + c = 0 (a may be 0), ascending; a double root once."""
    if a == 0:
        return [] if b == 0 else [-c / b]
    disc = b * b - 4 * a * c
    if disc < 0:
        return []
    s = disc.sqrt()
    r = sorted([(-b - s) / (2 * a), (-b + s) / (2 * a)])
    return r if disc > 0 else r[:1]


def oracle(kind: str, p: dict[str, Any], o, d, t_min: float = 0.0) -> OracleHit:
    """Exact nearest hit with t > t_min of the object-space ray (o, d) (d not unit)."""
    with localcontext() as ctx:
        ctx.prec = PREC
        ox, oy, oz = (_D(v) for v in o)
        dx, dy, dz = (_D(v) for v in d)
        tmin = _D(t_min)
        cands: list[tuple[Decimal, str, tuple]] = []
        if kind == "sphere":
            cx, cy, cz = (_D(v) for v in p["center"])
            r = _D(p["radius"])
            fx, fy, fz = ox - cx, oy - cy, oz - cz
            for t in _roots(
                dx * dx + dy * dy + dz * dz,
                2 * (fx * dx + fy * dy + fz * dz),
                fx * fx + fy * fy + fz * fz - r * r,
            ):
                n = (fx + t * dx, fy + t * dy, fz + t * dz)
                cands.append((t, "side", n))
        elif kind == "box":
            lo = [_D(v) for v in p["min"]]
            hi = [_D(v) for v in p["max"]]
            oo, dd = (ox, oy, oz), (dx, dy, dz)
            # Every face plane hit, kept where the point lies on the face (inclusive).
            for ax in range(3):
                if dd[ax] == 0:
                    continue
                for side, plane in ((-1, lo[ax]), (1, hi[ax])):
                    t = (plane - oo[ax]) / dd[ax]
                    ok = True
                    for b in range(3):
                        if b == ax:
                            continue
                        x = oo[b] + t * dd[b]
                        if x < lo[b] or x > hi[b]:
                            ok = False
                            break
                    if ok:
                        n = [Decimal(0)] * 3
                        n[ax] = Decimal(side)
                        cands.append((t, f"face{ax}{'+' if side > 0 else '-'}", tuple(n)))
        elif kind in ("cylinder", "cone"):
            r = _D(p["radius"])
            y0, y1 = _D(p["y0"]), _D(p["y1"])
            if kind == "cylinder":
                a = dx * dx + dz * dz
                b = 2 * (ox * dx + oz * dz)
                c = ox * ox + oz * oz - r * r
                roots = _roots(a, b, c) if a != 0 else []
                for t in roots:
                    y = oy + t * dy
                    if y0 <= y <= y1:
                        cands.append((t, "side", (ox + t * dx, Decimal(0), oz + t * dz)))
                caps = [(y0, -1), (y1, 1)] if p["capped"] else []
            else:
                k = r / (y1 - y0)
                k2 = k * k
                h0 = y1 - oy
                a = dx * dx + dz * dz - k2 * dy * dy
                b = 2 * (ox * dx + oz * dz + k2 * h0 * dy)
                c = ox * ox + oz * oz - k2 * h0 * h0
                for t in _roots(a, b, c):
                    y = oy + t * dy
                    if y0 <= y <= y1:
                        x, z = ox + t * dx, oz + t * dz
                        cands.append((t, "side", (x, k2 * (y1 - y), z)))
                caps = [(y0, -1)] if p["capped"] else []
            for yc, s in caps:
                if dy == 0:
                    continue
                t = (yc - oy) / dy
                x, z = ox + t * dx, oz + t * dz
                if x * x + z * z <= r * r:
                    cands.append(
                        (t, "cap0" if s < 0 else "cap1", (Decimal(0), Decimal(s), Decimal(0)))
                    )
        elif kind == "plane":
            nx, ny, nz = (_D(v) for v in p["normal"])
            px, py, pz = (_D(v) for v in p["point"])
            dn = nx * dx + ny * dy + nz * dz
            if dn != 0:
                t = (nx * (px - ox) + ny * (py - oy) + nz * (pz - oz)) / dn
                cands.append((t, "side", (nx, ny, nz)))
        else:
            raise ValueError(kind)
        cands = [c for c in cands if c[0] > tmin]
        if not cands:
            return OracleHit(None)
        t, part, n = min(cands, key=lambda c: c[0])
        nf = np.array([float(v) for v in n])
        ln = float(np.linalg.norm(nf))
        return OracleHit(float(t), part, tuple(nf / ln) if ln > 0 else None)


# --------------------------------------------------------------------------- residuals


def _seg_dist(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    vx, vy = bx - ax, by - ay
    L2 = vx * vx + vy * vy
    u = 0.0 if L2 == 0 else min(1.0, max(0.0, ((px - ax) * vx + (py - ay) * vy) / L2))
    return math.hypot(px - ax - u * vx, py - ay - u * vy)


def surface_distance(kind: str, p: dict[str, Any], x: np.ndarray) -> float:
    """Distance (object space, float64) from point ``x`` to the shape's surface."""
    x = np.asarray(x, dtype=np.float64)
    if kind == "sphere":
        return abs(float(np.linalg.norm(x - np.asarray(p["center"]))) - p["radius"])
    if kind == "box":
        lo, hi = np.asarray(p["min"], dtype=np.float64), np.asarray(p["max"], dtype=np.float64)
        c, h = (lo + hi) / 2, (hi - lo) / 2
        q = np.abs(x - c) - h
        sd = float(np.linalg.norm(np.maximum(q, 0.0))) + min(float(q.max()), 0.0)
        return abs(sd)
    if kind == "plane":
        n = np.asarray(p["normal"], dtype=np.float64)
        n = n / np.linalg.norm(n)
        return abs(float(n @ (x - np.asarray(p["point"]))))
    rho, y = math.hypot(x[0], x[2]), float(x[1])
    r, y0, y1 = p["radius"], p["y0"], p["y1"]
    if kind == "cylinder":
        segs = [(r, y0, r, y1)] + ([(0, y0, r, y0), (0, y1, r, y1)] if p["capped"] else [])
    else:
        segs = [(r, y0, 0, y1)] + ([(0, y0, r, y0)] if p["capped"] else [])
    return min(_seg_dist(rho, y, *s) for s in segs)


# --------------------------------------------------------------------------- scenes


def rotation(axis, angle_deg: float) -> np.ndarray:
    """Right-handed rotation matrix (3x3) about ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(angle_deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K


def affine(linear: np.ndarray, shift) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = linear
    m[:3, 3] = shift
    return m


def matrix_op(m: np.ndarray) -> dict:
    """A scene ``matrix`` transform operation of a 4x4 affine."""
    return {"matrix": [[float(v) for v in row] for row in m]}


def shape_params(kind: str, rng: np.random.Generator) -> dict[str, Any]:
    """Random object-space parameters of unit-ish size (the oracle's ``p``)."""
    if kind == "sphere":
        return {"center": [0.0, 0.0, 0.0], "radius": float(rng.uniform(0.5, 1.5))}
    if kind == "box":
        h = rng.uniform(0.3, 1.5, size=3)
        return {"min": [float(-v) for v in h], "max": [float(v) for v in h]}
    if kind in ("cylinder", "cone"):
        y0 = float(rng.uniform(-1.5, -0.3))
        return {
            "radius": float(rng.uniform(0.3, 1.5)),
            "y0": y0,
            "y1": float(rng.uniform(0.3, 1.5)),
            "capped": bool(rng.integers(0, 2)),
        }
    return {
        "point": [0.0, 0.0, 0.0],
        "normal": [float(v) for v in rng.normal(size=3) + [0, 0.1, 0]],
    }


def shape_object(kind: str, p: dict[str, Any], m: np.ndarray, material: Any = "m") -> dict:
    """The scene object of an object-space shape under the 4x4 ``m`` (one matrix op)."""
    obj: dict[str, Any] = {"type": kind, **{k: v for k, v in p.items()}, "material": material}
    if not np.array_equal(m, np.eye(4)):
        obj["transform"] = [matrix_op(m)]
    return obj


def random_linear(rng: np.random.Generator, max_stretch: float = 5.0) -> tuple[np.ndarray, float]:
    """A random rotation x non-uniform scale x rotation, and its condition number."""
    s = np.exp(rng.uniform(-math.log(max_stretch), math.log(max_stretch), size=3))
    r1 = rotation(rng.normal(size=3), float(rng.uniform(0, 360)))
    r2 = rotation(rng.normal(size=3), float(rng.uniform(0, 360)))
    a = r1 @ np.diag(s) @ r2
    return a, float(s.max() / s.min())


# --------------------------------------------------------------------------- images


def srgb8(img: np.ndarray) -> np.ndarray:
    """8-bit sRGB-encoded output values as floats in [0, 1] (unquantised)."""
    x = np.clip(np.asarray(img, dtype=np.float64), 0, 1)
    return np.where(
        x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055
    )


def frac_off(a: np.ndarray, b: np.ndarray, tol: float = 1 / 255) -> float:
    """Fraction of pixels whose sRGB-encoded value differs by more than ``tol`` in a channel."""
    return float(np.mean(np.abs(srgb8(a) - srgb8(b)).max(axis=2) > tol))


def worst_pixels(a: np.ndarray, b: np.ndarray, n: int = 3) -> str:
    """The ``n`` worst pixels as text (x, y, got, expected), for failure messages."""
    d = np.abs(srgb8(a) - srgb8(b)).max(axis=2)
    idx = np.argsort(d.ravel())[::-1][:n]
    out = []
    for i in idx:
        y, x = divmod(int(i), d.shape[1])
        out.append(
            f"(x={x}, y={y}) got {np.round(a[y, x], 5).tolist()} expected "
            f"{np.round(b[y, x], 5).tolist()} (sRGB diff {d[y, x]:.4f})"
        )
    return "; ".join(out)


def sized(scene, width: int, height: int, **image):
    """``scene`` with the image size (and other image fields) replaced, validated."""
    from tessera.scene import parse_scene

    data = scene.model_dump(mode="json", exclude_none=True)
    data["image"].update(width=width, height=height, **image)
    return parse_scene(data)
