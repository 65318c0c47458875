"""Bounding-volume hierarchy over the bounded objects, built on the host (float64 boxes),
walked in the kernel (kernels/shapes/dispatch.cl). Planes are unbounded and kept apart.

Binned surface-area heuristic on centroids, leaves of at most ``LEAF_SIZE`` objects.
"""

from __future__ import annotations

import numpy as np

LEAF_SIZE = 2
_BINS = 12


def _area(lo: np.ndarray, hi: np.ndarray) -> float:
    e = np.maximum(hi - lo, 0.0)
    return float(e[0] * e[1] + e[1] * e[2] + e[2] * e[0])


def build_bvh(lo: np.ndarray, hi: np.ndarray) -> tuple[list[tuple], np.ndarray]:
    """Build over boxes ``lo``/``hi`` (n, 3). Returns (nodes, order): each node is
    (bmin, bmax, first, count) with count == 0 for inner nodes whose children are at
    ``first`` and ``first + 1``; ``order`` lists object indices leaf by leaf."""
    centroids = 0.5 * (lo + hi)

    def split(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        if len(idx) <= LEAF_SIZE:
            return None
        c = centroids[idx]
        cmin, cmax = c.min(axis=0), c.max(axis=0)
        extent = cmax - cmin
        axis = int(np.argmax(extent))
        if extent[axis] <= 0.0:  # all centroids coincide: split the list in half
            half = len(idx) // 2
            return idx[:half], idx[half:]
        # Bin centroids along the widest axis; pick the cheapest boundary (SAH).
        b = np.minimum(((c[:, axis] - cmin[axis]) / extent[axis] * _BINS).astype(int), _BINS - 1)
        best_cost, best_k = np.inf, -1
        for k in range(1, _BINS):
            lm = b < k
            if not lm.any() or lm.all():
                continue
            li, ri = idx[lm], idx[~lm]
            cost = _area(lo[li].min(0), hi[li].max(0)) * len(li) + _area(
                lo[ri].min(0), hi[ri].max(0)
            ) * len(ri)
            if cost < best_cost:
                best_cost, best_k = cost, k
        if best_k < 0:
            half = len(idx) // 2
            s = idx[np.argsort(c[:, axis], kind="stable")]
            return s[:half], s[half:]
        return idx[b < best_k], idx[b >= best_k]

    nodes: list[list] = []
    order: list[int] = []

    def emit(slot: int, idx: np.ndarray) -> None:
        nodes[slot] = [lo[idx].min(axis=0), hi[idx].max(axis=0), 0, 0]
        parts = split(idx)
        if parts is None:
            nodes[slot][2], nodes[slot][3] = len(order), len(idx)
            order.extend(int(i) for i in idx)
            return
        first = len(nodes)  # children sit side by side: first and first + 1
        nodes.extend([None, None])  # type: ignore[list-item]
        nodes[slot][2] = first
        emit(first, parts[0])
        emit(first + 1, parts[1])

    if len(lo):
        nodes.append(None)  # type: ignore[arg-type]
        emit(0, np.arange(len(lo)))
    return [tuple(nd) for nd in nodes], np.asarray(order, dtype=np.uint32)
