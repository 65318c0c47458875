"""BVH traversal in the kernels: every node width (2, 4, 8) and both traversal modes of the
wide walks (packets, ray by ray: ``ray_lanes`` 0 and 16) give the same hits as brute force.

Oracles, never the traversal under test:

* the top level: the same scene compiled without a BVH (``use_bvh=False``: the kernel's
  brute-force loop over every object, the same object tests), closest hit bit for bit
  (t and normal: the tie rule object_prio makes the closest hit independent of the
  visiting order) and any hit exactly;
* a mesh's own BVH: a float64 brute-force ray-triangle test written here over every
  triangle (hit or miss where the float64 answer is clear of the triangles' edges, t to
  float32 precision), rays aimed exactly at shared vertices and edges of a closed mesh
  from inside (each must hit: a crack in any walk would let one through), and every
  width and mode against each other bit for bit.

Rays include ones through box faces, edges and corners of touching boxes (the slab test's
boundary cases) and random ones; the any-hit walks (shadow rays) are asked for a blocker
before and after the brute-force nearest hit.
"""

from __future__ import annotations

import numpy as np
import pytest
from tessera.scene.compile import RenderOptions
from tessera.scene.parse import parse_scene

# (bvh_width, ray_lanes): the binary walk, then each wide width in packet and per-ray mode
VARIANTS = [(2, 0), (4, 0), (4, 16), (8, 0), (8, 16)]


def _opts(width: int, lanes: int, **kw) -> RenderOptions:
    return RenderOptions(specialize=False, bvh_width=width, ray_lanes=lanes, **kw)


def _objects_scene():
    """Touching unit boxes on a 6 x 6 x 3 grid (shared faces, edges and corners) with
    spheres among them: 130 bounded objects, so the top-level BVH is a few levels deep."""
    objs = []
    for i in range(6):
        for j in range(6):
            for k in range(3):
                lo = [i - 3.0, j - 3.0, k - 1.5]
                if (i + j + k) % 3 == 0:
                    c = [lo[0] + 0.5, lo[1] + 0.5, lo[2] + 0.5]
                    objs.append({"type": "sphere", "center": c, "radius": 0.45})
                elif (i * 7 + j * 3 + k) % 5 != 0:
                    objs.append(
                        {"type": "box", "min": lo, "max": [lo[0] + 1, lo[1] + 1, lo[2] + 1]}
                    )
    return parse_scene({"camera": {"eye": [0, 0, 12], "look_at": [0, 0, 0]}, "objects": objs})


def _object_rays(rng):
    """Random rays from around the grid towards it, and rays aimed at lattice points (box
    corners), edge midpoints and face centres from outside the grid."""
    n = 3000
    o = rng.normal(size=(n, 3))
    o = 9.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    target = rng.uniform(-3.5, 3.5, size=(n, 3))
    lat = np.stack(np.meshgrid(np.arange(-3, 4), np.arange(-3, 4), np.arange(-1.5, 2.0)), -1)
    lat = lat.reshape(-1, 3).astype(np.float64)
    pts = np.concatenate([lat, lat + [0.5, 0, 0], lat + [0.5, 0.5, 0], lat + [0, 0.5, 0.5]])
    o2 = np.broadcast_to([0.25, 0.0, 11.0], pts.shape) + rng.normal(0, 0.5, size=pts.shape)
    axis = np.zeros_like(pts)
    axis[:, 2] = 1.0  # axis-parallel rays along the lattice lines (slabs hit edge on)
    o3 = pts + [0, 0, 10.0]
    origins = np.concatenate([o, o2, o3])
    dirs = np.concatenate([target - o, pts - o2, -axis])
    return origins, dirs


def test_top_level_all_widths_and_modes_match_brute_force(cl_engine):
    scene = _objects_scene()
    runner = cl_engine.scheduler.runners[0]
    origins, dirs = _object_rays(np.random.default_rng(20))
    brute = cl_engine.compile(scene, options=_opts(2, 0, use_bvh=False))
    assert brute.params[0]["n_nodes"] == 0
    t_ref, n_ref = runner.probe_rays(brute, origins, dirs)
    hit = np.isfinite(t_ref)
    assert 0.3 * len(t_ref) < hit.sum() < len(t_ref)  # both hits and misses are tested
    tm = np.where(hit, t_ref, 100.0)
    occ_before_ref = runner.probe_occluded(brute, origins, dirs, 0.999 * tm)
    occ_after_ref = runner.probe_occluded(brute, origins, dirs, 1.001 * tm)
    assert np.array_equal(occ_after_ref, hit)
    for width, lanes in VARIANTS:
        cs = cl_engine.compile(scene, options=_opts(width, lanes, use_bvh=True))
        assert cs.params[0]["n_nodes"] > 0
        t, n = runner.probe_rays(cs, origins, dirs)
        bad = np.flatnonzero((t != t_ref) | np.any(n != n_ref, axis=1) & hit)
        assert len(bad) == 0, f"width {width} lanes {lanes}: {len(bad)} rays differ, e.g. {bad[:5]}"
        for tmax, ref in ((0.999 * tm, occ_before_ref), (1.001 * tm, occ_after_ref)):
            occ = runner.probe_occluded(cs, origins, dirs, tmax)
            assert np.array_equal(occ, ref), f"width {width} lanes {lanes}: any hit differs"


def _closed_mesh(rng, n_theta=24, n_phi=48):
    """A closed, bumpy UV sphere (every edge shared by two triangles)."""
    th = np.linspace(0, np.pi, n_theta + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_phi, endpoint=False)
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(tt) * np.cos(pp), np.cos(tt), np.sin(tt) * np.sin(pp)], -1)
    v = np.concatenate([[[0, 1, 0]], ring.reshape(-1, 3), [[0, -1, 0]]])
    v = v * (1.0 + 0.15 * rng.uniform(-1, 1, size=len(v)))[:, None]
    f = []
    idx = lambda i, j: 1 + i * n_phi + (j % n_phi)  # noqa: E731
    for j in range(n_phi):
        f.append([0, idx(0, j + 1), idx(0, j)])
        f.append([len(v) - 1, idx(n_theta - 2, j), idx(n_theta - 2, j + 1)])
    for i in range(n_theta - 2):
        for j in range(n_phi):
            f.append([idx(i, j), idx(i, j + 1), idx(i + 1, j + 1)])
            f.append([idx(i, j), idx(i + 1, j + 1), idx(i + 1, j)])
    return v, np.asarray(f)


def _brute_triangles(v, f, o, d):
    """float64 nearest hit over every triangle (Moller-Trumbore): t (inf: miss) and the
    smallest barycentric weight at that hit (how far inside the triangle it lies), and
    whether some barycentric weight of any triangle the ray's plane crossing lies near 0
    (the float32 kernel may decide such rays either way)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e1, e2 = b - a, c - a
    t_best = np.full(len(o), np.inf)
    w_best = np.zeros(len(o))
    for s in range(0, len(o), 256):
        oo, dd = o[s : s + 256, None], d[s : s + 256, None]
        p = np.cross(dd, e2)
        det = np.sum(e1 * p, axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = oo - a
            u = np.sum(tv * p, axis=-1) * inv
            q = np.cross(tv, e1)
            w = np.sum(dd * q, axis=-1) * inv
            t = np.sum(e2 * q, axis=-1) * inv
        wmin = np.minimum(np.minimum(u, w), 1 - u - w)
        ok = (wmin >= 0) & (t > 1e-9) & np.isfinite(t)
        t = np.where(ok, t, np.inf)
        k = np.argmin(t, axis=1)
        t_best[s : s + 256] = t[np.arange(len(k)), k]
        w_best[s : s + 256] = wmin[np.arange(len(k)), k]
    return t_best, w_best


def test_mesh_all_widths_and_modes_match_brute_force(cl_engine):
    rng = np.random.default_rng(26)
    v, f = _closed_mesh(rng)
    scene = parse_scene(
        {
            "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
            "objects": [
                {"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "closed": True}
            ],
        }
    )
    runner = cl_engine.scheduler.runners[0]
    n = 2500
    o = rng.normal(size=(n, 3))
    o = 4.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-1.3, 1.3, size=(n, 3)) - o
    t_ref, w_ref = _brute_triangles(v, f, o, d)
    clear = w_ref > 1e-4  # hits well inside a triangle
    miss = ~np.isfinite(t_ref)
    assert clear.sum() > 500 and miss.sum() > 200
    # rays from inside at the shared vertices and edges: every one must hit
    edges = np.unique(
        np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1), axis=0
    )
    targets = np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])])
    inner = np.broadcast_to([0.11, -0.07, 0.05], targets.shape)
    first = None
    for width, lanes in VARIANTS:
        cs = cl_engine.compile(scene, options=_opts(width, lanes))
        t, nrm = runner.probe_rays(cs, o, d)
        assert np.all(np.isfinite(t[clear]))
        assert np.allclose(t[clear], t_ref[clear], rtol=1e-5, atol=1e-6)
        assert not np.any(np.isfinite(t[miss & (np.abs(w_ref) > 1e-4)]))
        te, _ = runner.probe_rays(cs, inner, targets - inner)
        assert np.all(np.isfinite(te)), f"width {width} lanes {lanes}: a ray leaked"
        tm = np.where(np.isfinite(t_ref), t_ref, 10.0)
        before = runner.probe_occluded(cs, o, d, 0.999 * tm)
        after = runner.probe_occluded(cs, o, d, 1.001 * tm)
        assert not np.any(before[clear]) and np.all(after[clear])
        assert not np.any(after[miss & (np.abs(w_ref) > 1e-4)])
        assert np.all(runner.probe_occluded(cs, inner, targets - inner, 2.0))
        if first is None:
            first = (t, nrm)
        else:  # every walk finds the same triangle: the same bits
            assert np.array_equal(t, first[0]) and np.array_equal(nrm, first[1])


@pytest.mark.parametrize("width", [4, 8])
def test_mode_switch_renders_identically(cl_engine, width):
    """Mirror spheres around a mesh: reflected packets lose lanes at every bounce, so a
    threshold between 0 and 16 switches mode mid-frame; every threshold gives the same
    image as packets only and as rays only."""
    rng = np.random.default_rng(5)
    v, f = _closed_mesh(rng, 12, 24)
    objs = [{"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "closed": True}]
    for k in range(6):
        a = k * np.pi / 3
        objs.append(
            {
                "type": "sphere",
                "center": [2.2 * np.cos(a), 0.3 * (k % 2), 2.2 * np.sin(a)],
                "radius": 0.7,
                "material": {"diffuse": [0.2, 0.2, 0.2], "reflective": [0.8, 0.8, 0.8]},
            }
        )
    scene = parse_scene(
        {
            "camera": {"eye": [0.5, 1.5, 6], "look_at": [0, 0, 0]},
            "image": {"width": 96, "height": 64, "max_depth": 4},
            "lights": [{"type": "point", "position": [3, 5, 4], "color": [1, 1, 1]}],
            "objects": objs,
        }
    )
    images = {}
    for lanes in (0, 4, 16):
        cs = cl_engine.compile(scene, options=RenderOptions(bvh_width=width, ray_lanes=lanes))
        images[lanes] = cl_engine.render_compiled(cs).image
    assert np.array_equal(images[0], images[16])
    assert np.array_equal(images[0], images[4])
    assert images[0].std() > 0.01  # an image, not a blank


def test_default_width_follows_the_largest_tree(cl_engine, monkeypatch):
    """Without ``bvh_width`` the node width is chosen from the largest tree (the top level's
    objects or one mesh's triangles): binary below ``WIDE_MIN_PRIMITIVES``, 4-wide at or
    above it, and the image is the binary walk's, bit for bit. The threshold is lowered
    here so the rule is checked on a small scene."""
    from tessera.scene import bvh

    rng = np.random.default_rng(11)
    v, f = _closed_mesh(rng, 12, 24)  # 12 x 24 x 2 = 576 triangles
    scene = parse_scene(
        {
            "camera": {"eye": [0.5, 1.5, 6], "look_at": [0, 0, 0]},
            "image": {"width": 48, "height": 32},
            "lights": [{"type": "point", "position": [3, 5, 4], "color": [1, 1, 1]}],
            "objects": [
                {"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "closed": True},
                {"type": "sphere", "center": [2, 0, 0], "radius": 0.5},
            ],
        }
    )
    assert cl_engine.compile(scene).features.bvh_width == bvh.DEFAULT_WIDTH
    binary = cl_engine.render_compiled(
        cl_engine.compile(scene, options=RenderOptions(bvh_width=2))
    ).image
    monkeypatch.setattr(bvh, "WIDE_MIN_PRIMITIVES", len(f))
    cs = cl_engine.compile(scene)
    assert cs.features.bvh_width == bvh.WIDE_WIDTH
    assert np.array_equal(cl_engine.render_compiled(cs).image, binary)
    monkeypatch.setattr(bvh, "WIDE_MIN_PRIMITIVES", len(f) + 1)
    assert cl_engine.compile(scene).features.bvh_width == bvh.DEFAULT_WIDTH


def test_a_cached_meshs_wide_tree_is_collapsed_once(tmp_path, monkeypatch):
    """Compiling the same mesh file again 4-wide reuses its collapsed tree (as it reuses its
    binary build: the per-process mesh cache hands back the same mesh) and gives the same
    node buffer; another width collapses anew."""
    from tessera.engine import compile_with_assets
    from tessera.scene.compile import geometry

    rng = np.random.default_rng(12)
    v, f = _closed_mesh(rng, 16, 32)
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    (tmp_path / "bumpy.obj").write_text("\n".join(lines) + "\n")
    scene = parse_scene(
        {
            "camera": {"eye": [0.5, 1.5, 6], "look_at": [0, 0, 0]},
            "image": {"width": 32, "height": 24},
            "objects": [{"type": "mesh", "file": "bumpy.obj"}],
        }
    )
    calls = []
    real = geometry.collapse
    monkeypatch.setattr(geometry, "collapse", lambda t, w: calls.append(w) or real(t, w))
    d = str(tmp_path)
    first = compile_with_assets(scene, scene_dir=d, options=RenderOptions(bvh_width=4))
    again = compile_with_assets(scene, scene_dir=d, options=RenderOptions(bvh_width=4))
    assert first.nodes.tobytes() == again.nodes.tobytes()  # (empty slots' words are NaN bits)
    compile_with_assets(scene, scene_dir=d, options=RenderOptions(bvh_width=8))
    assert calls == [4, 8]
