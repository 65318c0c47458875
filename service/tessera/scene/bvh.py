"""Bounding-volume hierarchy over boxes, built on the host with NumPy (float64 boxes in,
compact 32-byte float32 nodes out), walked in the kernel (kernels/shapes/dispatch.cl).

A linear BVH: 63-bit Morton codes of the box centroids on one cubic grid, one argsort,
then the hierarchy top-down one *level* at a time: every node covers a range of the
sorted codes and splits where its highest differing bit flips (one vectorised
``searchsorted`` over all nodes of the level; identical codes split the range in the
middle). Leaf boxes come from ``minimum/maximum.reduceat`` over the sorted boxes, inner
boxes from their children, bottom-up by level. Nothing is done per node in Python, so
the cost is a few dozen array passes: no JIT, no compiled dependency.

Why not the previous recursive binned SAH: it cost ~45 numpy reductions per node
(9-13 s at 100k boxes, minutes at 1M); this builder takes ~25 ms at 100k and ~0.4 s at
1M, up to ~0.9 s for the first call of a process (fresh memory pages cost ~3 ms/MB on
the 2-core VM; peak temporaries are ~200 MB at 1M boxes). See scripts/bench_bvh.py.

Quality, measured against that binned SAH (12 bins, widest axis) as SAH cost ratios
(c_trav = c_isect = 1): sphere grids 1.00-1.01; 24 random scenes of 200-500 boxes
(uniform, heavy-tailed, long and thin, dense cluster with outliers) mean 1.065, worst
1.24, some below 1; UV-sphere meshes (20k, 100k triangles) 1.10. The cubic Morton grid (not per-axis) is what
keeps long thin scenes close. Refinements tried and left out because they did not pay:
  * SAH choice among equal-count positions along the Morton order (top 8 levels): worse
    (mean 1.19), the cuts are not cell-aligned and the Morton splits below turn ragged;
  * SAH choice among the Morton cell boundaries 2-6 bits below each node's split, every
    level: random mean 1.065 -> 1.03, but mixed on 20k-box scenes (heavy-tailed 1.03 ->
    0.95, cluster-with-outliers 1.01 -> 1.05, mesh and long scenes unchanged) for 10-50%
    more build time;
  * an exhaustive SAH sweep over small nodes (<= 4..16 boxes): 0.5-1.5% for 1.5-4x time.
The remaining gap sits at the bottom levels (measured per level on the mesh): SAH groups
boxes by size and overlap, which centroid order cannot see.

Depth: a node is split by its Morton bit only while a worst-case child (one primitive
fewer) could still be split in the middle down to leaves within ``MAX_DEPTH`` levels;
otherwise it is split in the middle (balanced), so the depth never exceeds ``MAX_DEPTH``
levels whatever the input (chains of exponentially spaced centroids over identical
clusters), and the kernel's stack (one entry per inner node above the current node)
holds at most ``MAX_DEPTH - 1`` entries.

Split axis and child order: the axis along which the two children's box centres lie
furthest apart; the child with the lower centre on it comes first (records of a pair are
swapped where needed), which is what near-first traversal by the ray's sign wants.
"""

from __future__ import annotations

import numpy as np

from ..abi import BVH_NODE

LEAF_SIZE = 2
MAX_DEPTH = 64  # levels (nodes on the longest root-to-leaf path); the kernel's stack is 64
_MORTON_BITS = 21  # per axis: 63-bit codes
_COUNT_MASK = (1 << 30) - 1


_SPREAD7 = np.array(
    [sum(((i >> b) & 1) << (3 * b) for b in range(7)) for i in range(128)], dtype=np.uint64
)


def _spread3(q: np.ndarray) -> np.ndarray:
    """Spread the 21 bits of ``q`` (int64 in [0, 2^21)) to every third bit (bit i -> 3i),
    seven bits at a time through a 128-entry table."""
    x = _SPREAD7[q & 127]
    x |= _SPREAD7[(q >> 7) & 127] << np.uint64(21)
    x |= _SPREAD7[q >> 14] << np.uint64(42)
    return x


def morton_codes(cols: list[np.ndarray]) -> np.ndarray:
    """63-bit Morton codes of points given as three coordinate columns, quantised on one
    cubic grid over their bounds (a cube, not per-axis scaling, so a long thin scene is
    split along its long axis first). Bit ``3 i + 2 - a`` holds bit ``i`` of axis ``a``."""
    cmin = [float(c.min()) for c in cols]
    cmax = [float(c.max()) for c in cols]
    if not np.isfinite(cmin + cmax).all():
        raise ValueError("boxes must be finite")
    ext = max(b - a for a, b in zip(cmin, cmax, strict=True))
    scale = (2.0**_MORTON_BITS - 1.0) / ext if ext > 0.0 else 0.0
    code = np.zeros(len(cols[0]), dtype=np.uint64)
    for a, c in enumerate(cols):
        q = ((c - cmin[a]) * scale).astype(np.int64)  # in [0, 2^21 - 1]
        np.clip(q, 0, 2**_MORTON_BITS - 1, out=q)
        code |= _spread3(q) << np.uint64(2 - a)
    return code


def _highest_bit(x: np.ndarray) -> np.ndarray:
    """floor(log2(x)) for uint64 x > 0, exact (float64 rounding corrected)."""
    h = np.floor(np.log2(x.astype(np.float64))).astype(np.int64)
    h -= (x >> h.astype(np.uint64)) == 0  # rounded up to the next power of two
    return h


def _levels_needed(m: np.ndarray, leaf_size: int) -> np.ndarray:
    """Levels below a node of ``m`` primitives when split in the middle down to leaves."""
    q = -(-m // leaf_size)  # ceil(m / leaf_size)
    return np.ceil(np.log2(np.maximum(q, 1))).astype(np.int64)


def build_bvh(
    lo: np.ndarray, hi: np.ndarray, *, leaf_size: int = LEAF_SIZE
) -> tuple[np.ndarray, np.ndarray]:
    """Build over boxes ``lo``/``hi`` (n, 3) float64. Returns ``(nodes, order)``.

    ``nodes`` (dtype ``BVH_NODE``): root at 0; an inner node's children sit at ``first``
    and ``first + 1``, the first on the lower side of the node's split axis. ``bmin.w`` holds
    ``first`` as uint32 bits (children for inner nodes, first position in ``order`` for
    leaves); ``bmax.w`` holds uint32 bits: primitive count in the low 30 bits (0 for inner
    nodes), split axis in bits 30-31 (inner nodes). Boxes are float32 rounded outward.
    ``order`` (uint32) lists primitive indices leaf by leaf. Depth <= ``MAX_DEPTH``.
    """
    lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
    hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
    n = len(lo)
    if len(hi) != n:
        raise ValueError(f"lo has {n} boxes, hi {len(hi)}")
    if not 1 <= leaf_size <= _COUNT_MASK:
        raise ValueError(f"leaf_size {leaf_size} is not in [1, {_COUNT_MASK}]")
    if n == 0:
        return np.zeros(0, dtype=BVH_NODE), np.zeros(0, dtype=np.uint32)
    if n >= 2**32:
        raise ValueError(f"{n} boxes: at most 2^32 - 1")

    codes = morton_codes([0.5 * lo[:, a] + 0.5 * hi[:, a] for a in range(3)])
    order = np.argsort(codes)
    k = codes[order]
    del codes

    # Top-down, one level at a time: every node covers a range [s, e) of the sorted codes.
    # Each level's nodes are in increasing s, so the searchsorted keys come sorted.
    lv_s, lv_e, lv_inner = [], [], []
    s = np.zeros(1, dtype=np.int64)
    e = np.full(1, n, dtype=np.int64)
    depth = 1
    one = np.uint64(1)
    while len(s):
        m = e - s
        inner = m > leaf_size
        lv_s.append(s)
        lv_e.append(e)
        lv_inner.append(inner)
        si, ei = s[inner], e[inner]
        if not len(si):
            break
        ks = k[si]
        x = ks ^ k[ei - 1]
        forced = depth + 1 + _levels_needed(m[inner] - 1, leaf_size) > MAX_DEPTH
        mid = (si + ei) // 2  # identical codes, or too deep: split the range in the middle
        morton = (x != 0) & ~forced
        if morton.any():
            h = _highest_bit(x[morton]).astype(np.uint64)
            thr = ((ks[morton] >> (h + one)) << (h + one)) | (one << h)
            mid[morton] = np.searchsorted(k, thr)
        # children of this level's inner nodes, pairwise: [s, mid), [mid, e)
        s = np.stack([si, mid], axis=1).ravel()
        e = np.stack([mid, ei], axis=1).ravel()
        depth += 1
    with np.errstate(over="ignore", invalid="ignore"):  # beyond float32: infinite boxes
        return _assemble(lo, hi, order, lv_s, lv_e, lv_inner)


def _assemble(lo, hi, order, lv_s, lv_e, lv_inner):
    n = len(order)
    offs = np.concatenate([[0], np.cumsum([len(a) for a in lv_s])])
    total = int(offs[-1])
    s_all = np.concatenate(lv_s)
    inner_all = np.concatenate(lv_inner)
    count = np.concatenate(lv_e) - s_all
    count[inner_all] = 0
    first = s_all  # leaves: their first position in order; inner nodes: set below
    inner_lv = [offs[lvl] + np.flatnonzero(inner) for lvl, inner in enumerate(lv_inner)]
    for lvl, idx in enumerate(inner_lv):  # children of level l at offs[l+1] + 2 * rank
        first[idx] = offs[lvl + 1] + 2 * np.arange(len(idx))
    leaf_idx = np.flatnonzero(~inner_all)
    leaf_s = s_all[leaf_idx]
    # Leaves partition [0, n) of the sorted boxes: reduceat over their starts, in order.
    starts = np.sort(leaf_s)
    rank = np.empty(n, dtype=np.int64)
    rank[starts] = np.arange(len(starts))
    r = rank[leaf_s]
    box = np.empty((6, total), dtype=np.float32)  # bmin xyz, bmax xyz
    down, up = np.float32(-np.inf), np.float32(np.inf)
    for a in range(3):
        # Rounding each box outward first gives the same leaf box as rounding the union.
        c = np.nextafter(lo[:, a].astype(np.float32), down)[order]
        box[a, leaf_idx] = np.minimum.reduceat(c, starts)[r]
        c = np.nextafter(hi[:, a].astype(np.float32), up)[order]
        box[a + 3, leaf_idx] = np.maximum.reduceat(c, starts)[r]
    # Inner bounds bottom-up: the union of the children's rounded boxes.
    for idx in reversed(inner_lv):
        if len(idx):
            f = first[idx]
            for a in range(6):
                op = np.minimum if a < 3 else np.maximum
                box[a, idx] = op(box[a, f], box[a, f + 1])

    # Split axis: where the children's centres lie furthest apart; the lower child first.
    inner_idx = np.flatnonzero(inner_all)
    f = first[inner_idx]
    d = np.empty((3, len(f)), dtype=np.float64)
    for a in range(3):  # centre sums as check_bvh computes them, so the signs agree
        c0 = box[a, f].astype(np.float64) + box[a + 3, f]
        d[a] = (box[a, f + 1].astype(np.float64) + box[a + 3, f + 1]) - c0
    axis = np.argmax(np.abs(d), axis=0)
    swap = d[axis, np.arange(len(f))] < 0
    count[inner_idx] = axis << 30

    nodes = np.empty(total, dtype=BVH_NODE)
    uv = nodes.view(np.uint32).reshape(total, 8)
    uv[:, 0:3] = box[0:3].T.view(np.uint32)
    uv[:, 3] = first
    uv[:, 4:7] = box[3:6].T.view(np.uint32)
    uv[:, 7] = count
    sw = f[swap]  # swapped pairs trade places, whole 32-byte records at a time
    if len(sw):
        rec = nodes.view(np.dtype((np.void, BVH_NODE.itemsize)))
        tmp = rec[sw]
        rec[sw] = rec[sw + 1]
        rec[sw + 1] = tmp
    return nodes, order.astype(np.uint32)


def decode(nodes: np.ndarray) -> tuple[np.ndarray, ...]:
    """(bmin (k,3) float32, bmax (k,3) float32, first, count, axis) of ``nodes``."""
    k = len(nodes)
    fv = nodes.view(np.float32).reshape(k, 8)
    uv = nodes.view(np.uint32).reshape(k, 8)
    return (
        fv[:, 0:3],
        fv[:, 4:7],
        uv[:, 3].astype(np.int64),
        (uv[:, 7] & np.uint32(_COUNT_MASK)).astype(np.int64),
        (uv[:, 7] >> np.uint32(30)).astype(np.int64),
    )


def _areas(bmin: np.ndarray, bmax: np.ndarray) -> np.ndarray:
    ex = np.maximum(bmax.astype(np.float64) - bmin, 0.0)
    return ex[:, 0] * ex[:, 1] + ex[:, 1] * ex[:, 2] + ex[:, 2] * ex[:, 0]


def sah_cost(nodes: np.ndarray, c_trav: float = 1.0, c_isect: float = 1.0) -> float:
    """Expected cost of a ray that hits the root box: sum over inner nodes of
    area/area(root) * c_trav plus over leaves of area/area(root) * count * c_isect."""
    if len(nodes) == 0:
        return 0.0
    bmin, bmax, _first, count, _axis = decode(nodes)
    a = _areas(bmin, bmax)
    root = a[0]
    if not root > 0.0:  # infinite or degenerate root: every node counts as hit
        a = np.ones_like(a)
        root = 1.0
    w = np.where(count > 0, count * c_isect, c_trav)
    return float(np.sum(a * w) / root)


def tree_depth(nodes: np.ndarray) -> int:
    """Levels of the tree (a lone leaf root: 1); assumes a well-formed tree."""
    if len(nodes) == 0:
        return 0
    _bmin, _bmax, first, count, _axis = decode(nodes)
    frontier, depth = np.zeros(1, dtype=np.int64), 0
    while len(frontier) and depth <= len(nodes):
        depth += 1
        f = first[frontier[count[frontier] == 0]]
        frontier = np.concatenate([f, f + 1])
    return depth


def check_bvh(nodes: np.ndarray, order: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    """What is wrong with ``(nodes, order)`` as a BVH over boxes ``lo``/``hi``; empty when
    valid: every primitive reachable exactly once, child boxes inside their parent,
    primitive boxes inside their leaf (float32, rounded outward), counts and axis bits well
    formed, inner children ordered along the axis (by box centre), depth <= MAX_DEPTH."""
    lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
    hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
    n = len(lo)
    errs: list[str] = []

    def bad(mask: np.ndarray, what: str) -> None:
        idx = np.flatnonzero(mask)
        if len(idx):
            errs.append(f"{what}: {len(idx)} node(s), e.g. {idx[:5].tolist()}")

    if nodes.dtype != BVH_NODE:
        return [f"nodes have dtype {nodes.dtype}, not BVH_NODE"]
    order = np.asarray(order)
    if order.dtype != np.uint32:
        errs.append(f"order has dtype {order.dtype}, not uint32")
    if n == 0:
        if len(nodes) or len(order):
            errs.append("no boxes but nodes or order are not empty")
        return errs
    if len(nodes) == 0:
        return errs + ["no nodes for a non-empty set of boxes"]
    k = len(nodes)
    bmin, bmax, first, count, axis = decode(nodes)
    leaf = count > 0
    inner = ~leaf
    bad(inner & (axis == 3), "inner node with axis bits 3")
    bad(leaf & (axis != 0), "leaf with axis bits set")
    bad(inner & (first + 1 >= k), "children index out of range")
    bad(leaf & (first + count > len(order)), "leaf range past the end of order")
    bad(np.any(bmin > bmax, axis=1), "empty box (bmin > bmax)")
    if errs:
        return errs

    # Walk level by level from the root: each node reached exactly once, depth bounded.
    seen = np.zeros(k, dtype=np.int64)
    frontier, depth = np.zeros(1, dtype=np.int64), 0
    while len(frontier):
        depth += 1
        if depth > MAX_DEPTH:
            errs.append(f"depth exceeds {MAX_DEPTH} levels")
            break
        np.add.at(seen, frontier, 1)
        if seen.max() > 1:
            errs.append("a node is reachable more than once (shared child or cycle)")
            break
        par = frontier[inner[frontier]]
        f = first[par]
        for j in (0, 1):
            ch = f + j
            out = np.any(bmin[ch] < bmin[par], axis=1) | np.any(bmax[ch] > bmax[par], axis=1)
            if out.any():
                bad(np.isin(np.arange(k), ch[out]), f"child {j} box outside its parent box")
        ax = axis[par]
        c0 = bmin[f, ax].astype(np.float64) + bmax[f, ax]
        c1 = bmin[f + 1, ax].astype(np.float64) + bmax[f + 1, ax]
        if np.any(c0 > c1):
            bad(
                np.isin(np.arange(k), par[c0 > c1]), "first child not on the lower side of the axis"
            )
        frontier = np.concatenate([f, f + 1])
    bad(seen == 0, "unreachable node")
    if errs:
        return errs

    # Leaves' ranges of order: every position once, every primitive once.
    lf = np.flatnonzero(leaf & (seen > 0))
    pos_count = np.zeros(len(order) + 1, dtype=np.int64)
    np.add.at(pos_count, first[lf], 1)
    np.add.at(pos_count, first[lf] + count[lf], -1)
    cover = np.cumsum(pos_count)[:-1]
    if np.any(cover != 1):
        # the leaf of each position below is only defined where they do (issue 26)
        return errs + ["leaf ranges do not cover order exactly once"]
    prim = order.astype(np.int64)
    if len(order) != n or np.any(prim >= n) or np.any(np.bincount(prim, minlength=n) != 1):
        errs.append(f"order is not a permutation of the {n} primitives")
        return errs
    owner = np.repeat(lf, count[lf])  # leaf of each position, positions sorted by first
    starts = np.repeat(first[lf], count[lf]) + (
        np.arange(len(owner)) - np.repeat(np.cumsum(count[lf]) - count[lf], count[lf])
    )
    leaf_of = np.empty(len(order), dtype=np.int64)
    leaf_of[starts] = owner
    p = prim
    outside = np.any(lo[p] < bmin[leaf_of], axis=1) | np.any(hi[p] > bmax[leaf_of], axis=1)
    if outside.any():
        i = np.flatnonzero(outside)[:5]
        errs.append(
            f"primitive box outside its leaf box: {len(np.flatnonzero(outside))} "
            f"primitive(s), e.g. {p[i].tolist()} in leaves {leaf_of[i].tolist()}"
        )
    return errs


# ---------------------------------------------------------------------------------------
# Wide nodes (kernels/shapes/bvh.cl, TESSERA_BVH_WIDTH 4 or 8): the binary tree collapsed
# so one node holds up to W child boxes as structure of arrays. A wide node of width W is
# 8 rows of W 32-bit words, W BVH_NODE records in all (so the node buffer keeps its
# dtype): rows 0-5 the children's xmin, xmax, ymin, ymax, zmin, zmax (float32), row 6
# the child (an inner child: its wide node index; a leaf: its first position in ``order``;
# an empty slot: WIDE_EMPTY), row 7 the leaf's primitive count (0: inner child). Occupied
# slots come first.

WIDTHS = (2, 4, 8)
DEFAULT_WIDTH = 2  # the kernels' node width for small trees (docs/bench/traversal.md: why)
WIDE_WIDTH = 4  # the width chosen for big trees
# A scene whose largest tree (the top level over its objects, or one mesh's triangles)
# holds at least this many primitives is walked 4-wide: on the 1M-sphere grid BVH4 traced
# 44% more rays/s than BVH2 and on the 100k grid 8% more, while at 1k-100k primitives the
# widths measured within noise and on the 7-object bench scene BVH2 was 8% faster
# (docs/bench/traversal.md).
WIDE_MIN_PRIMITIVES = 100_000
WIDE_EMPTY = 0xFFFFFFFF
_ROW_BOX = ((0, 0), (4, 0), (0, 1), (4, 1), (0, 2), (4, 2))  # (bmin/bmax offset, axis)


def auto_width(largest_tree: int) -> int:
    """The node width for a scene whose largest BVH holds ``largest_tree`` primitives."""
    return WIDE_WIDTH if largest_tree >= WIDE_MIN_PRIMITIVES else DEFAULT_WIDTH


def wide_records(width: int) -> int:
    """BVH_NODE records one wide node of ``width`` occupies."""
    return width


def collapse(nodes: np.ndarray, width: int) -> np.ndarray:
    """The binary tree ``nodes`` (build_bvh's) as wide nodes of ``width`` (4 or 8), root
    at wide node 0: every wide node takes the binary nodes log2(width) levels below one
    binary inner node (a leaf met earlier stays a child as it is), breadth first, so the
    wide depth is ceil(binary depth / log2(width)). Vectorised per wide level."""
    if width not in (4, 8):
        raise ValueError(f"wide node width {width} is not 4 or 8")
    k = len(nodes)
    if k == 0:
        return np.zeros(0, dtype=BVH_NODE)
    bmin, bmax, first, count, _axis = decode(nodes)
    leaf = count > 0
    steps = width.bit_length() - 1
    empty = -1
    levels = []  # per wide level: (m, width) binary node ids of the children, -1 empty
    frontier = np.zeros(1, dtype=np.int64)  # binary nodes that become wide nodes
    while len(frontier):
        slots = frontier[:, None]
        for _ in range(steps):  # each occupied inner slot is replaced by its two children
            inner = (slots >= 0) & ~leaf[np.maximum(slots, 0)]
            a = np.where(inner, first[np.maximum(slots, 0)], slots)
            b = np.where(inner, first[np.maximum(slots, 0)] + 1, empty)
            slots = np.stack([a, b], axis=2).reshape(len(slots), -1)
        # occupied slots first, keeping their order (the lower side of each split first)
        key = np.argsort(slots < 0, axis=1, kind="stable")
        slots = np.take_along_axis(slots, key, axis=1)
        levels.append(slots)
        occ = slots[slots >= 0]
        frontier = occ[~leaf[occ]]
    n_wide = sum(len(s) for s in levels)
    out = np.empty((n_wide, 8, width), dtype=np.float32)
    uv = out.view(np.uint32)
    base = 0
    for slots in levels:
        m = len(slots)
        occ = slots >= 0
        s = np.maximum(slots, 0)
        rows = out[base : base + m]
        for r, (half, a) in enumerate(_ROW_BOX):
            src = bmin if half == 0 else bmax
            rows[:, r] = np.where(occ, src[s, a], np.nan)
        child = np.full((m, width), WIDE_EMPTY, dtype=np.uint32)
        cnt = np.zeros((m, width), dtype=np.uint32)
        lf = occ & leaf[s]
        child[lf] = first[s[lf]]
        cnt[lf] = count[s[lf]]
        inn = occ & ~leaf[s]
        # inner children of this level are the next level's wide nodes, in slot order
        child[inn] = base + m + np.arange(int(inn.sum()))
        uv[base : base + m, 6] = child
        uv[base : base + m, 7] = cnt
        base += m
    return out.reshape(-1).view(BVH_NODE)


def wide_decode(wide: np.ndarray, width: int) -> tuple[np.ndarray, ...]:
    """(box (k, W, 2, 3) float32 as (min, max) per child, child (k, W), count (k, W)) of
    wide nodes."""
    f = wide.view(np.float32).reshape(-1, 8, width)
    u = wide.view(np.uint32).reshape(-1, 8, width)
    box = np.stack(
        [np.stack([f[:, 0], f[:, 2], f[:, 4]], -1), np.stack([f[:, 1], f[:, 3], f[:, 5]], -1)],
        axis=2,
    )
    return box, u[:, 6].astype(np.int64), u[:, 7].astype(np.int64)


def check_wide(
    wide: np.ndarray, width: int, order: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> list[str]:
    """What is wrong with wide nodes over boxes ``lo``/``hi`` (empty when valid): every
    wide node reached once from the root, occupied slots first, each primitive in exactly
    one leaf range and inside its leaf's box, every inner child's boxes inside its slot's
    box, and the stack the kernel keeps for this width never overflowing."""
    lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
    hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
    n = len(lo)
    if n == 0:
        return [] if len(wide) == 0 else ["no boxes but wide nodes are not empty"]
    k = len(wide) * BVH_NODE.itemsize // (32 * width)
    if k == 0:
        return ["no wide nodes for a non-empty set of boxes"]
    box, child, cnt = wide_decode(wide, width)
    errs: list[str] = []
    occ = child != WIDE_EMPTY
    if np.any(occ[:, 1:] & ~occ[:, :-1]):
        errs.append("an occupied slot after an empty one")
    if not occ[:, 0].all():
        errs.append("a wide node with no children")
    inner = occ & (cnt == 0)
    if np.any(child[inner] >= k):
        return errs + ["inner child index out of range"]
    if np.any(occ & (cnt > 0) & (child + cnt > len(order))):
        return errs + ["leaf range past the end of order"]
    seen = np.zeros(k, dtype=np.int64)
    depth_of = np.zeros(k, dtype=np.int64)
    frontier = np.zeros(1, dtype=np.int64)
    depth = 0
    while len(frontier):
        depth += 1
        if depth > k:
            return errs + ["a cycle among the wide nodes"]
        np.add.at(seen, frontier, 1)
        depth_of[frontier] = depth
        m = inner[frontier]
        ch = child[frontier][m]
        parent_box = box[frontier][m]  # (j, 2, 3)
        cb = box[ch]  # (j, W, 2, 3) boxes of the child's own children
        cocc = occ[ch]
        below = np.any(cb[:, :, 0] < parent_box[:, None, 0], axis=2) | np.any(
            cb[:, :, 1] > parent_box[:, None, 1], axis=2
        )
        if np.any(below & cocc):
            errs.append("a child box outside its parent's slot box")
        frontier = ch
    if seen.max() > 1:
        errs.append("a wide node reachable more than once")
    if np.any(seen == 0):
        errs.append(f"{int(np.sum(seen == 0))} unreachable wide node(s)")
    if depth > wide_depth_limit(width):
        errs.append(f"wide depth {depth} exceeds {wide_depth_limit(width)}")
    lf = occ & (cnt > 0)
    starts, counts = child[lf], cnt[lf]
    cover = np.zeros(len(order) + 1, dtype=np.int64)
    np.add.at(cover, starts, 1)
    np.add.at(cover, starts + counts, -1)
    if np.any(np.cumsum(cover)[:-1] != 1):
        errs.append("leaf ranges do not cover order exactly once")
        return errs
    pos = np.repeat(starts, counts) + (
        np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    )
    lbox = np.repeat(box[lf], counts, axis=0)
    p = np.asarray(order, dtype=np.int64)[pos]
    if np.any(p >= n) or np.any(np.bincount(p, minlength=n) != 1):
        return errs + [f"order is not a permutation of the {n} primitives"]
    if np.any(lo[p] < lbox[:, 0]) or np.any(hi[p] > lbox[:, 1]):
        errs.append("primitive box outside its leaf's slot box")
    return errs


def wide_depth_limit(width: int) -> int:
    """Wide levels a collapsed tree of at most MAX_DEPTH binary levels can have."""
    steps = width.bit_length() - 1
    return -(-MAX_DEPTH // steps)
