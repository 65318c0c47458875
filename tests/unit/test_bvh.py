"""BVH builder (tessera.scene.bvh): validity on random and degenerate scenes, the depth
bound, leaf sizes, the node encoding, check_bvh's own rules, and SAH cost against the
previous recursive binned-SAH builder kept here as the oracle (no timings asserted)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from tessera.device.layout import BVH_NODE
from tessera.scene import bvh

# ---------------------------------------------------------------------------------------
# The oracle: the previous builder (recursive binned SAH over centroids, 12 bins on the
# widest axis, leaves of at most 2), kept verbatim in tests/compile/legacy_bvh.py (the old
# compiler's oracle uses it too); here its nodes are written as BVH_NODE records.

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "compile"))
import legacy_bvh  # noqa: E402


def reference_build(lo: np.ndarray, hi: np.ndarray):
    nodes, order = legacy_bvh.build_bvh(lo, hi)
    out = np.zeros(len(nodes), dtype=BVH_NODE)
    fv = out.view(np.float32).reshape(-1, 8)
    uv = out.view(np.uint32).reshape(-1, 8)
    for i, (bmin, bmax, first, count) in enumerate(nodes):
        fv[i, 0:3] = np.nextafter(bmin.astype(np.float32), np.float32(-np.inf))
        fv[i, 4:7] = np.nextafter(bmax.astype(np.float32), np.float32(np.inf))
        uv[i, 3], uv[i, 7] = first, count
    return out, np.asarray(order, dtype=np.uint32)


# ---------------------------------------------------------------------------------------


def _valid(lo, hi, leaf_size=bvh.LEAF_SIZE):
    nodes, order = bvh.build_bvh(lo, hi, leaf_size=leaf_size)
    assert nodes.dtype == BVH_NODE and order.dtype == np.uint32
    errs = bvh.check_bvh(nodes, order, lo, hi)
    assert errs == []
    _bmin, _bmax, _first, count, _axis = bvh.decode(nodes)
    assert count.max() <= leaf_size
    assert bvh.tree_depth(nodes) <= bvh.MAX_DEPTH
    return nodes, order


def test_empty():
    nodes, order = bvh.build_bvh(np.zeros((0, 3)), np.zeros((0, 3)))
    assert nodes.dtype == BVH_NODE and nodes.shape == (0,)
    assert order.dtype == np.uint32 and order.shape == (0,)
    assert bvh.check_bvh(nodes, order, np.zeros((0, 3)), np.zeros((0, 3))) == []
    assert bvh.sah_cost(nodes) == 0.0


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 64, 1000])
def test_small_sizes(n):
    rng = np.random.default_rng(n)
    lo = rng.random((n, 3))
    _valid(lo, lo + rng.random((n, 3)) * 0.1)


def test_encoding_two_boxes():
    """Root over two leaves: children at 1, 2; lower box first on the split axis x;
    boxes rounded outward to float32; counts and axis in bmax.w."""
    lo = np.array([[5.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    hi = lo + [0.5, 0.1, 0.1]
    nodes, order = bvh.build_bvh(lo, hi, leaf_size=1)
    bmin, bmax, first, count, axis = bvh.decode(nodes)
    assert len(nodes) == 3
    assert (first[0], count[0], axis[0]) == (1, 0, 0)
    assert count[1] == 1 and count[2] == 1
    assert order[first[1]] == 1 and order[first[2]] == 0  # the box at x = 0.1 first
    assert bmin[1, 0] < 0.1 and np.float32(bmin[1, 0]) == np.nextafter(
        np.float32(0.1), np.float32(-1)
    )
    assert bmax[2, 0] > 5.5 and bmin[0, 0] == bmin[1, 0]
    # the raw bits, as the kernel reads them
    u = nodes.view(np.uint32).reshape(-1, 8)
    assert u[0, 3] == 1 and u[0, 7] == 0
    assert u[1, 7] == 1


def test_axis_bits_name_the_split_axis():
    lo = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 9.0]])
    nodes, _ = bvh.build_bvh(lo, lo + 1.0, leaf_size=1)
    u = nodes.view(np.uint32).reshape(-1, 8)
    assert u[0, 7] >> 30 == 2 and u[0, 7] & ((1 << 30) - 1) == 0


@pytest.mark.parametrize("leaf_size", [1, 2, 3, 4, 8, 16])
def test_leaf_sizes(leaf_size):
    rng = np.random.default_rng(leaf_size)
    lo = rng.random((500, 3)) * 10
    nodes, _ = _valid(lo, lo + 0.2, leaf_size=leaf_size)
    count = bvh.decode(nodes)[3]
    assert count[count > 0].sum() == 500


def test_bad_arguments():
    z = np.zeros((3, 3))
    with pytest.raises(ValueError):
        bvh.build_bvh(z, z, leaf_size=0)
    with pytest.raises(ValueError):
        bvh.build_bvh(z, np.zeros((2, 3)))
    with pytest.raises(ValueError):
        bvh.build_bvh(z, np.full((3, 3), np.inf))
    with pytest.raises(ValueError):
        bvh.build_bvh(np.full((3, 3), np.nan), z)


def test_deterministic():
    rng = np.random.default_rng(3)
    lo = rng.random((2000, 3))
    a = bvh.build_bvh(lo, lo + 0.01)
    b = bvh.build_bvh(lo.copy(), lo + 0.01)
    assert a[0].tobytes() == b[0].tobytes() and np.array_equal(a[1], b[1])


# Degenerate and random scenes ---------------------------------------------------------

_coord = st.one_of(
    st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 1.0, -1.0, 1e-300, 3.0e38, -3.0e38, 1e300, 0.1]),
)


@st.composite
def _boxes(draw):
    n = draw(st.integers(1, 200))
    pool = draw(st.integers(1, 8))  # few distinct corners: coincident centroids, flat boxes
    use_pool = draw(st.booleans())
    if use_pool:
        pts = draw(hnp.arrays(np.float64, (pool, 3), elements=_coord))
        lo = pts[draw(hnp.arrays(np.int64, n, elements=st.integers(0, pool - 1)))]
    else:
        lo = draw(hnp.arrays(np.float64, (n, 3), elements=_coord))
    ext = draw(hnp.arrays(np.float64, (n, 3), elements=st.sampled_from([0.0, 1e-9, 0.5, 1e5])))
    return lo, lo + ext


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_boxes(), st.integers(1, 6))
def test_random_scenes_valid(boxes, leaf_size):
    lo, hi = boxes
    _valid(lo, hi, leaf_size=leaf_size)


@pytest.mark.parametrize("leaf_size", [1, 2, 4])
def test_depth_bound_chain_over_identical_cluster(leaf_size):
    """Points at 2^b on each axis peel off one Morton bit per level (a chain ~60 deep);
    below it 100k identical centroids need 17 more levels: the depth guard must split in
    the middle early enough (unguarded this tree is 81 levels deep)."""
    pts = [(2.0**b, 0, 0) for b in range(21)]
    pts += [(0, 2.0**b, 0) for b in range(21)] + [(0, 0, 2.0**b) for b in range(21)]
    p = np.array(pts + [(0.0, 0.0, 0.0)] * 100_000)
    nodes, _ = _valid(p, p, leaf_size=leaf_size)
    assert bvh.tree_depth(nodes) == bvh.MAX_DEPTH  # the guard was needed, and held


def test_depth_bound_exponential_spacing():
    x = np.geomspace(1e-300, 1e300, 5000)
    lo = np.stack([x, x * 0.5, -x], axis=1)
    _valid(lo, lo, leaf_size=1)
    x = 1.0 + np.ldexp(1.0, -np.arange(52))  # distinct in float64, equal after quantising
    lo = np.concatenate([np.stack([x, x, x], axis=1), np.ones((20_000, 3))])
    _valid(lo, lo + 1e-3, leaf_size=1)


def test_all_identical():
    lo = np.full((100_000, 3), 7.0)
    nodes, _ = _valid(lo, lo + 1.0, leaf_size=1)
    assert bvh.tree_depth(nodes) == 18  # balanced: ceil(log2(100000)) + 1


# check_bvh finds what is wrong ----------------------------------------------------------


def _small():
    rng = np.random.default_rng(0)
    lo = rng.random((100, 3))
    hi = lo + 0.05
    nodes, order = bvh.build_bvh(lo, hi)
    return nodes, order, lo, hi


def _set_u(nodes, i, col, value):
    nodes.view(np.uint32).reshape(-1, 8)[i, col] = value


def test_check_finds_shrunk_box():
    nodes, order, lo, hi = _small()
    nodes["bmin"][0, 0] += 0.01
    assert any("outside its parent" in e for e in bvh.check_bvh(nodes, order, lo, hi))
    nodes, order, lo, hi = _small()
    leaf = np.flatnonzero(bvh.decode(nodes)[3] > 0)[0]
    nodes["bmax"][leaf, 1] = nodes["bmin"][leaf, 1]
    assert bvh.check_bvh(nodes, order, lo, hi)


def test_check_finds_unrounded_leaf():
    lo = np.array([[0.1, 0.1, 0.1]])
    hi = lo + 0.1
    nodes, order = bvh.build_bvh(lo, hi)
    nodes["bmin"][0, :3] = lo[0].astype(np.float32)  # rounded to nearest: 0.1f > 0.1
    assert any("outside its leaf" in e for e in bvh.check_bvh(nodes, order, lo, hi))


def test_check_finds_bad_order_and_counts():
    nodes, order, lo, hi = _small()
    o = order.copy()
    o[0] = o[1]
    assert any("permutation" in e for e in bvh.check_bvh(nodes, o, lo, hi))
    n2 = nodes.copy()
    leaf = np.flatnonzero(bvh.decode(n2)[3] > 0)[0]
    _set_u(n2, leaf, 7, (1 << 30) | 1)  # axis bits on a leaf
    assert any("leaf with axis" in e for e in bvh.check_bvh(n2, order, lo, hi))
    n3 = nodes.copy()
    _set_u(n3, 0, 7, 3 << 30)
    assert any("axis bits 3" in e for e in bvh.check_bvh(n3, order, lo, hi))
    n4 = nodes.copy()
    _set_u(n4, 0, 3, len(nodes) - 1)
    assert bvh.check_bvh(n4, order, lo, hi)  # children index out of range / unreachable


def test_check_finds_wrong_child_order():
    nodes, order, lo, hi = _small()
    f = bvh.decode(nodes)[2][0]
    a, b = nodes[f].copy(), nodes[f + 1].copy()
    nodes[f], nodes[f + 1] = b, a
    assert any("lower side" in e for e in bvh.check_bvh(nodes, order, lo, hi))


def test_check_finds_too_deep():
    """A hand-made caterpillar of 70 levels over 71 unit boxes along x."""
    n = 71
    lo = np.arange(n, dtype=np.float64)[:, None] * [1.0, 0.0, 0.0]
    hi = lo + 1.0
    k = 2 * n - 1
    nodes = np.zeros(k, dtype=BVH_NODE)
    fv = nodes.view(np.float32).reshape(-1, 8)
    uv = nodes.view(np.uint32).reshape(-1, 8)
    # inner node i (0..69) covers boxes i..70; children: leaf (box i) at 2i+1, inner at 2i+2
    for i in range(n - 1):
        node, leaf = (0 if i == 0 else 2 * i), 2 * i + 1
        fv[node, 0:3], fv[node, 4:7] = [i, 0, 0], [n, 1, 1]
        uv[node, 3], uv[node, 7] = 2 * i + 1, 0
        fv[leaf, 0:3], fv[leaf, 4:7] = [i, 0, 0], [i + 1, 1, 1]
        uv[leaf, 3], uv[leaf, 7] = i, 1
    last = 2 * (n - 1)
    fv[last, 0:3], fv[last, 4:7] = [n - 1, 0, 0], [n, 1, 1]
    uv[last, 3], uv[last, 7] = n - 1, 1
    fv[:, 0:3] = np.nextafter(fv[:, 0:3], np.float32(-np.inf))
    fv[:, 4:7] = np.nextafter(fv[:, 4:7], np.float32(np.inf))
    order = np.arange(n, dtype=np.uint32)
    errs = bvh.check_bvh(nodes, order, lo, hi)
    assert any("depth" in e for e in errs), errs


# SAH cost ------------------------------------------------------------------------------


def test_sah_cost_by_hand():
    lo = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    hi = lo + 1.0
    nodes, _ = bvh.build_bvh(lo, hi, leaf_size=1)
    # root 4x1x1 (area 9), leaves 1x1x1 (area 3): 1 + 2 * 3/9 (float32 rounding aside)
    assert bvh.sah_cost(nodes) == pytest.approx(1.0 + 2 * 3 / 9, rel=1e-5)
    assert bvh.sah_cost(nodes, c_trav=0.5, c_isect=2.0) == pytest.approx(0.5 + 4 * 3 / 9, rel=1e-5)
    single, _ = bvh.build_bvh(lo, hi, leaf_size=2)
    assert bvh.sah_cost(single) == pytest.approx(2.0)


def _scene(seed: int):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(200, 500))
    kind = seed % 4
    if kind == 0:  # uniform small boxes
        c, s = rng.random((n, 3)), rng.random((n, 3)) * 0.05
    elif kind == 1:  # heavy-tailed centres
        c, s = rng.normal(size=(n, 3)) ** 3, rng.random((n, 3)) * 0.1
    elif kind == 2:  # long thin scene, mixed sizes
        c = rng.random((n, 3)) * [100.0, 1.0, 1.0]
        s = rng.random((n, 3)) * rng.random((n, 1)) * 2
    else:  # a dense cluster and a few far outliers ("teapot in a stadium")
        c = np.concatenate([rng.random((n - 5, 3)) * 0.01, rng.random((5, 3)) * 10])
        s = rng.random((n, 3)) * 0.002
    return c - s, c + s


def test_sah_cost_close_to_binned_sah_reference():
    ratios = []
    for seed in range(24):
        lo, hi = _scene(seed)
        new, order = bvh.build_bvh(lo, hi)
        assert bvh.check_bvh(new, order, lo, hi) == []
        ref, ref_order = reference_build(lo, hi)
        ratios.append(bvh.sah_cost(new) / bvh.sah_cost(ref))
    ratios = np.array(ratios)
    # measured (see the module docstring): mean RATIO_MEAN, worst RATIO_MAX
    assert ratios.mean() <= 1.10, ratios
    assert ratios.max() <= 1.40, ratios


def test_check_reports_leaf_ranges_that_miss_order():
    """Leaf ranges that leave a position of ``order`` uncovered are reported, not an
    IndexError (issue 26)."""
    nodes, order, lo, hi = _small()
    leaf = np.flatnonzero(bvh.decode(nodes)[3] > 0)[0]
    _set_u(nodes, leaf, 3, bvh.decode(nodes)[2][leaf] + 1)  # the leaf skips a position
    errs = bvh.check_bvh(nodes, order, lo, hi)
    assert any("cover order" in e for e in errs)


# ---------------------------------------------------------------------------------------
# Wide nodes (collapse): valid over the same random scenes, the depth bound per width,
# and check_wide's own rules.


@pytest.mark.parametrize("width", [4, 8])
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(boxes=_boxes(), leaf_size=st.integers(1, 4))
def test_collapsed_random_scenes_valid(width, boxes, leaf_size):
    lo, hi = boxes
    nodes, order = bvh.build_bvh(lo, hi, leaf_size=leaf_size)
    wide = bvh.collapse(nodes, width)
    assert wide.dtype == BVH_NODE and len(wide) % bvh.wide_records(width) == 0
    assert bvh.check_wide(wide, width, order, lo, hi) == []


@pytest.mark.parametrize("width", [4, 8])
def test_collapsed_depth_within_the_stack(width):
    """The deepest binary tree the builder makes (the chain over an identical cluster)
    collapses within the wide stack's depth bound."""
    pts = [(2.0**b, 0, 0) for b in range(21)] + [(0, 2.0**b, 0) for b in range(21)]
    lo = np.concatenate([np.array(pts, dtype=np.float64), np.zeros((20_000, 3))])
    nodes, order = bvh.build_bvh(lo, lo + 0.5)
    assert bvh.tree_depth(nodes) > 30
    wide = bvh.collapse(nodes, width)
    assert bvh.check_wide(wide, width, order, lo, lo + 0.5) == []


def test_check_wide_finds_faults():
    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 10, size=(300, 3))
    hi = lo + rng.uniform(0, 1, size=(300, 3))
    nodes, order = bvh.build_bvh(lo, hi)
    wide = bvh.collapse(nodes, 4)
    assert bvh.check_wide(wide, 4, order, lo, hi) == []
    f = wide.view(np.float32).reshape(-1, 8, 4)
    u = wide.view(np.uint32).reshape(-1, 8, 4)
    w = wide.copy()
    w.view(np.float32).reshape(-1, 8, 4)[0, 1, 0] = f[0, 0, 0]  # shrink a root slot's xmax
    assert bvh.check_wide(w, 4, order, lo, hi)
    w = wide.copy()
    leaf = np.argwhere(u[:, 7] > 0)[0]
    w.view(np.uint32).reshape(-1, 8, 4)[leaf[0], 6, leaf[1]] += 1  # a leaf skips a position
    assert any("cover" in e or "past the end" in e for e in bvh.check_wide(w, 4, order, lo, hi))
    w = wide.copy()
    inner = np.argwhere((u[:, 7] == 0) & (u[:, 6] != bvh.WIDE_EMPTY))[0]
    w.view(np.uint32).reshape(-1, 8, 4)[inner[0], 6, inner[1]] = 0  # a cycle to the root
    assert bvh.check_wide(w, 4, order, lo, hi)
    with pytest.raises(ValueError):
        bvh.collapse(nodes, 3)
