"""Property tests of ray-shape intersection: the float64 reference renderer's helpers and
the OpenCL kernels, both against the exact 50-digit oracle of ``stress_helpers``.

Random shapes (sphere, box, capped/open cylinder and cone, plane) under random
rotation x non-uniform scale x rotation transforms (condition number kappa up to 25),
scaled by 10^[-4, 4] and moved up to 10^5 from the origin (pbrt-v4's ``Reintersect``
ranges), probed by random rays from outside, from the camera and (closed shapes) from
inside.  Properties:

* a reported hit lies on the surface: its distance to the surface (world units) is at
  most ``RES_TOL * kappa * R`` (kernels, float32) or ``1e-9 * R`` (reference, float64),
  R = max(scene scale, distance from the camera to the ray origin, t);
* the reported t is the nearest: |t - t_exact| within the same bound divided by the
  cosine of incidence (rays grazing at cos < 0.05 are checked for the residual only);
* hit/miss agrees with the oracle except where the oracle itself flips when the ray's
  origin moves by the tolerance (a tangent, an edge, a rim);
* rays tangent to spheres, cylinders and cones, moved inside by 1e-2 or 1e-3 of the
  radius, always hit; exactly tangent rays may hit or miss but never give NaN; rays along
  cylinder and cone axes hit the caps/apex where the oracle says so.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from stress_helpers import (
    CLOSED,
    KINDS,
    affine,
    oracle,
    random_linear,
    shape_object,
    shape_params,
    stress_settings,
    surface_distance,
)
from tessera.reference import intersect_shape_parts
from tessera.scene import parse_scene
from tessera.scene.compile import RenderOptions, compile_scene

RES_TOL = (
    2e-6  # kernels: float32 carries 6e-8; measured worst 1.6e-7 * kappa * R (sphere, box, cylinder)
)
REF_TOL = 1e-9  # reference (float64)
GRAZING_COS = 0.05
APEX_TOL = 2e-3  # a ray through the cone's apex meets a double root: t good to ~sqrt(eps32)
N_RAYS = 48

seeds = st.integers(min_value=0, max_value=2**32 - 1)


class World:
    """One random shape in a random world placement, its camera, and random rays."""

    def __init__(
        self,
        kind: str,
        seed: int,
        *,
        max_stretch: float = 5.0,
        scale_exp: float | None = None,
        offset_exp: float | None = None,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.kind = kind
        self.p = shape_params(kind, rng)
        a, self.kappa = random_linear(rng, max_stretch)
        self.gs = 10.0 ** (rng.uniform(-4, 4) if scale_exp is None else scale_exp)
        off_e = rng.uniform(0, 5) if offset_exp is None else offset_exp
        off = rng.normal(size=3) * 10.0**off_e
        self.m = affine(self.gs * a, off)
        self.inv = np.linalg.inv(self.m)
        self.stretch = float(np.linalg.norm(self.m[:3, :3], 2))
        self.size = 2.0 * self.stretch * 1.5  # world extent of the object-space [-1.5, 1.5]^3
        self.centre = self.m[:3, 3]
        v = rng.normal(size=3)
        self.eye = self.centre + v / np.linalg.norm(v) * self.size * rng.uniform(1.5, 6)

    def scene(self) -> dict:
        return {
            "camera": {"eye": self.eye.tolist(), "look_at": self.centre.tolist()},
            "objects": [shape_object(self.kind, self.p, self.m, None)],
        }

    def to_object(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.inv[:3, :3] @ o + self.inv[:3, 3], self.inv[:3, :3] @ d

    def rays(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """World rays: a third from the camera, a third from random points around, a third
        (closed shapes) from inside; aimed at random points of the object's box x 1.3."""
        rng = self.rng
        tgt = rng.uniform(-1.3, 1.3, size=(n, 3)) * 1.5
        tgt_w = tgt @ self.m[:3, :3].T + self.m[:3, 3]
        o = np.empty((n, 3))
        k = n // 3
        o[:k] = self.eye
        v = rng.normal(size=(n - k, 3))
        v /= np.linalg.norm(v, axis=1)[:, None]
        o[k:] = self.centre + v * self.size * rng.uniform(1.2, 8, size=(n - k, 1))
        if self.kind in CLOSED or self.p.get("capped"):
            inside = rng.uniform(-0.25, 0.25, size=(k, 3))
            if self.kind == "box":
                inside *= np.asarray(self.p["max"])
            elif self.kind == "sphere":
                inside *= self.p["radius"]
            else:
                inside[:, 0] *= self.p["radius"] * 0.5
                inside[:, 2] *= self.p["radius"] * 0.5
                inside[:, 1] = (self.p["y0"] + self.p["y1"]) / 2 + inside[:, 1] * 0.3 * (
                    self.p["y1"] - self.p["y0"]
                )
            o[n - k :] = inside @ self.m[:3, :3].T + self.m[:3, 3]
        d = tgt_w - o
        bad = np.linalg.norm(d, axis=1) == 0
        d[bad] = rng.normal(size=(int(bad.sum()), 3))
        d /= np.linalg.norm(d, axis=1)[:, None]
        return o, d


def _ambiguous(w: World, o: np.ndarray, d: np.ndarray, eps: float) -> bool:
    """Whether the oracle's hit/miss changes when the origin moves by ``eps`` (world)."""
    base = oracle(w.kind, w.p, *w.to_object(o, d)).t is not None
    for axis in range(3):
        for s in (-1.0, 1.0):
            oo = o.copy()
            oo[axis] += s * eps
            if (oracle(w.kind, w.p, *w.to_object(oo, d)).t is not None) != base:
                return True
    return False


def check_hits(
    w: World,
    o: np.ndarray,
    d: np.ndarray,
    t: np.ndarray,
    tol: float,
    scale: float,
    what: str,
    skip: frozenset[int] = frozenset(),
) -> list[str]:
    """Failures of the hit properties for rays (o, d) with reported t (inf: miss)."""
    bad = []
    for i in range(len(o)):
        if i in skip:
            continue
        oo, dd = w.to_object(o[i], d[i])
        h = oracle(w.kind, w.p, oo, dd)
        ti = float(t[i])
        if math.isnan(ti):
            bad.append(f"{what} ray {i}: t is NaN")
            continue
        R = max(
            scale, float(np.linalg.norm(o[i] - w.eye)), h.t or 0.0, ti if math.isfinite(ti) else 0.0
        )
        eps = tol * R
        desc = f"{what} {w.kind} {w.p} ray {i} o={o[i].tolist()} d={d[i].tolist()}"
        if (h.t is None) != (not math.isfinite(ti)):
            if not _ambiguous(w, o[i], d[i], eps):
                bad.append(
                    f"{desc}: exact {'miss' if h.t is None else f't={h.t!r} ({h.part})'}, "
                    f"got {'miss' if not math.isfinite(ti) else f't={ti!r}'}"
                )
            continue
        if h.t is None:
            continue
        p_obj = w.inv[:3, :3] @ (o[i] + ti * d[i]) + w.inv[:3, 3]
        res = surface_distance(w.kind, w.p, p_obj) * w.stretch
        if res > eps:
            bad.append(
                f"{desc}: hit t={ti!r} is {res:.3g} off the surface (> {eps:.3g}); exact t={h.t!r}"
            )
            continue
        n_w = w.inv[:3, :3].T @ np.asarray(h.normal)
        cos = abs(float(n_w @ d[i])) / float(np.linalg.norm(n_w))
        if cos >= GRAZING_COS and abs(ti - h.t) > eps / cos:
            if not _ambiguous(w, o[i], d[i], eps):
                bad.append(
                    f"{desc}: t={ti!r}, nearest exact t={h.t!r} ({h.part}), |dt| "
                    f"{abs(ti - h.t):.3g} > {eps / cos:.3g}"
                )
    return bad


@stress_settings(30)
@given(kind=st.sampled_from(KINDS), seed=seeds)
def test_reference_helpers_match_the_exact_oracle(kind: str, seed: int) -> None:
    """The reference's object-space routines: hits on the surface, nearest t, to 1e-9."""
    rng = np.random.default_rng(seed)
    p = shape_params(kind, rng)
    n = N_RAYS
    o = rng.normal(size=(n, 3)) * rng.uniform(0.1, 30, size=(n, 1))
    d = rng.uniform(-1.5, 1.5, size=(n, 3)) * 1.3 - o
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
    t, _n, _part = intersect_shape_parts(kind, p, o, d)
    w = World.__new__(World)
    w.kind, w.p, w.inv, w.stretch = kind, p, np.eye(4), 1.0
    w.eye = np.zeros(3)
    bad = check_hits(w, o, d, t, REF_TOL, 1.0, "reference")
    assert not bad, "\n".join(bad[:5])


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
@stress_settings(40)
@given(kind=st.sampled_from(KINDS), seed=seeds)
def test_kernel_hits_lie_on_the_surface_and_are_nearest(
    cl_device, double: bool, kind: str, seed: int
) -> None:
    """Kernel hits (``probe_rays``, the render's own ``scene_intersect``) under random
    transforms, scales 1e-4..1e4 and offsets up to 1e5."""
    w = World(kind, seed)
    cs = compile_scene(parse_scene(w.scene()), options=RenderOptions(double=double))
    o, d = w.rays(N_RAYS)
    t, nrm = cl_device.probe_rays(cs, o, d)
    hit = np.isfinite(t)
    assert np.isfinite(nrm[hit]).all(), f"NaN normal at a hit ({kind}, seed {seed})"
    bad = check_hits(w, o, d, t, RES_TOL * w.kappa, cs.scale, "kernel")
    assert not bad, (
        f"{len(bad)} of {len(o)} rays wrong (seed {seed}, kappa {w.kappa:.3g}, scale "
        f"{w.gs:.3g}):\n" + "\n".join(bad[:5])
    )


def _tangent_rays(kind: str, p: dict, rng: np.random.Generator, inset: float, n: int):
    """Object-space rays tangent to the curved surface, moved towards the inside by
    ``inset`` of the radius (0: exactly tangent), from both sides, far and near."""
    o, d = [], []
    for _ in range(n):
        dist = rng.uniform(2, 50)
        if kind == "sphere":
            r = p["radius"] * (1 - inset)
            a = rng.normal(size=3)
            a /= np.linalg.norm(a)
            b = np.cross(a, rng.normal(size=3))
            b /= np.linalg.norm(b)
            foot = r * a  # closest approach to the centre
            o.append(foot - dist * b)
            d.append(b)
        else:
            phi = rng.uniform(0, 2 * math.pi)
            y = rng.uniform(
                p["y0"] + 0.2 * (p["y1"] - p["y0"]), p["y0"] + 0.7 * (p["y1"] - p["y0"])
            )
            rad = (
                p["radius"]
                if kind == "cylinder"
                else p["radius"] * (p["y1"] - y) / (p["y1"] - p["y0"])
            )
            radial = np.array([math.cos(phi), 0, math.sin(phi)])
            tang = np.array([-math.sin(phi), 0, math.cos(phi)])
            foot = radial * rad * (1 - inset) + np.array([0, y, 0])
            o.append(foot - dist * tang)
            d.append(tang)
    return np.array(o), np.array(d)


@stress_settings(25)
@given(
    kind=st.sampled_from(("sphere", "cylinder", "cone")),
    seed=seeds,
    inset=st.sampled_from([1e-2, 1e-3]),
)
def test_kernel_rays_just_inside_a_tangent_always_hit(
    cl_device, kind: str, seed: int, inset: float
) -> None:
    """No missing hits: rays tangent to the side moved inside by 1e-2 or 1e-3 of the
    radius; and no NaN for exactly tangent rays (hit or miss both right)."""
    w = World(kind, seed, max_stretch=2.0)
    if kind != "sphere":
        w.p["capped"] = True
    cs = compile_scene(parse_scene(w.scene()))
    oo, dd = _tangent_rays(kind, w.p, w.rng, inset, 16)
    o = oo @ w.m[:3, :3].T + w.m[:3, 3]
    d = dd @ w.m[:3, :3].T
    t, nrm = cl_device.probe_rays(cs, o, d)
    missing = [i for i in range(len(t)) if not np.isfinite(t[i])]
    assert not missing, (
        f"{len(missing)} of {len(t)} rays {inset:g} inside a tangent missed the "
        f"{kind} {w.p} (seed {seed}): o={o[missing[0]].tolist()} d={d[missing[0]].tolist()}"
    )
    bad = check_hits(w, o, d, t, RES_TOL * w.kappa, cs.scale, "kernel")
    assert not bad, "\n".join(bad[:5])
    oo, dd = _tangent_rays(kind, w.p, w.rng, 0.0, 16)
    t0, n0 = cl_device.probe_rays(cs, oo @ w.m[:3, :3].T + w.m[:3, 3], dd @ w.m[:3, :3].T)
    assert not np.isnan(t0).any(), "exactly tangent ray gave t = NaN"
    assert np.isfinite(n0[np.isfinite(t0)]).all(), "exactly tangent ray gave a NaN normal"


def test_reference_tangent_rays_hit_and_never_nan() -> None:
    rng = np.random.default_rng(7)
    for kind in ("sphere", "cylinder", "cone"):
        p = shape_params(kind, rng)
        p["capped"] = True
        for inset in (1e-3, 1e-6):
            o, d = _tangent_rays(kind, p, rng, inset, 32)
            t, n, _ = intersect_shape_parts(kind, p, o, d)
            assert np.isfinite(t).all(), f"reference missed a ray {inset} inside a {kind} tangent"
        o, d = _tangent_rays(kind, p, rng, 0.0, 32)
        t, n, _ = intersect_shape_parts(kind, p, o, d)
        assert not np.isnan(t).any() and np.isfinite(n[np.isfinite(t)]).all()


def _axis_rays(kind: str, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Object-space rays parallel to the y axis: on the axis and at half the radius, from
    above, from below and (capped) from inside, both ways."""
    r, y0, y1 = p["radius"], p["y0"], p["y1"]
    h = y1 - y0
    o, d = [], []
    # Inside origins at a quarter of the height (the cone is 0.75 r wide there).
    yi = y0 + 0.25 * h
    for rho in (0.0, 0.5 * r, 0.999 * r) if kind == "cylinder" else (0.0, 0.3 * r, 0.6 * r):
        for phi in (0.0, 2.0):
            x, z = rho * math.cos(phi), rho * math.sin(phi)
            for y, dy in ((y1 + 3 * h, -1.0), (y0 - 3 * h, 1.0), (yi, 1.0), (yi, -1.0)):
                o.append((x, y, z))
                d.append((0.0, dy, 0.0))
    return np.array(o), np.array(d)


@pytest.mark.parametrize("capped", [True, False], ids=["capped", "open"])
@pytest.mark.parametrize("kind", ["cylinder", "cone"])
@stress_settings(12)
@given(seed=seeds)
def test_kernel_rays_along_the_axis(cl_device, kind: str, capped: bool, seed: int) -> None:
    """Rays along (and parallel to) cylinder and cone axes: no NaN, no missing hits."""
    w = World(kind, seed, max_stretch=3.0)
    w.p["capped"] = capped
    cs = compile_scene(parse_scene(w.scene()))
    oo, dd = _axis_rays(kind, w.p)
    o = oo @ w.m[:3, :3].T + w.m[:3, 3]
    d = dd @ w.m[:3, :3].T
    t, nrm = cl_device.probe_rays(cs, o, d)
    assert not np.isnan(t).any(), "ray along the axis gave t = NaN"
    assert np.isfinite(nrm[np.isfinite(t)]).all(), "ray along the axis gave a NaN normal"
    on_axis = frozenset(range(8)) if kind == "cone" else frozenset()
    bad = check_hits(w, o, d, t, RES_TOL * w.kappa, cs.scale, "kernel", skip=on_axis)
    # The cone's apex is a single point: a ray exactly along the axis may report it or
    # pass it and report the next hit (the base cap, or nothing).
    for i in on_axis:
        oo_i, dd_i = w.to_object(o[i], d[i])
        h = oracle(kind, w.p, oo_i, dd_i)
        if h.t is None:
            if np.isfinite(t[i]):
                bad.append(f"axis ray {i}: exact miss, got t={t[i]!r}")
            continue
        nxt = oracle(kind, w.p, oo_i, dd_i, t_min=h.t * (1 + 1e-9)).t
        ok = [h.t] + ([nxt] if nxt is not None else [])
        # The apex is a double root: its t is good to ~sqrt(float eps) only.
        eps = APEX_TOL * max(cs.scale, h.t)
        if not (any(abs(t[i] - x) <= eps for x in ok) or (nxt is None and not np.isfinite(t[i]))):
            bad.append(
                f"axis ray {i} o={o[i].tolist()} d={d[i].tolist()}: expected t in {ok} "
                f"(apex or beyond), got {t[i]!r}"
            )
    assert not bad, "\n".join(bad[:5])


@stress_settings(20)
@given(seed=seeds)
def test_kernel_box_rays_in_slab_planes_give_no_nan(cl_device, seed: int) -> None:
    """Rays parallel to a box face with the origin exactly in that face's plane make the
    slab test compute 0 * inf = NaN; fmin/fmax must drop it (hit or miss per the oracle
    where unambiguous, never NaN)."""
    w = World("box", seed, max_stretch=1.0, scale_exp=0.0, offset_exp=0.0)
    w.m = np.eye(4)
    w.inv = np.eye(4)
    w.stretch, w.kappa = 1.0, 1.0
    w.centre = np.zeros(3)
    w.eye = np.array([0.3, 0.4, 6.0])
    cs = compile_scene(parse_scene(w.scene()))
    lo, hi = np.asarray(w.p["min"]), np.asarray(w.p["max"])
    o, d = [], []
    rng = w.rng
    for _ in range(32):
        ax = int(rng.integers(0, 3))
        start = rng.uniform(lo * 1.5, hi * 1.5)
        start[ax] = lo[ax] if rng.integers(0, 2) else hi[ax]  # exactly in a slab plane
        target = rng.uniform(lo * 1.5, hi * 1.5)
        target[ax] = start[ax]  # parallel to the slab
        o.append(start - (target - start) * 3)
        d.append(target - start)
    o, d = np.array(o), np.array(d)
    keep = np.linalg.norm(d, axis=1) > 0
    o, d = o[keep], d[keep] / np.linalg.norm(d[keep], axis=1)[:, None]
    t, nrm = cl_device.probe_rays(cs, o, d)
    assert not np.isnan(t).any(), "slab-plane ray gave t = NaN"
    assert np.isfinite(nrm[np.isfinite(t)]).all()
    bad = check_hits(w, o, d, t, RES_TOL, cs.scale, "kernel")
    assert not bad, "\n".join(bad[:5])
