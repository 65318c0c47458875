"""Geometry: the object table, the scene scale, the top-level BVH and the triangle meshes,
all as array operations over the flat scene (no Python loop per primitive; planes, which
are few and unbounded, are packed one by one).

Everything is expressed relative to the camera and divided by the scene scale S (float64),
so the kernel works near the origin at unit scale. Norms and dot products are written out
element-wise (not BLAS calls), so the packed arrays do not depend on the BLAS numpy links.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from ... import abi as L
from ...shapes import SHAPES
from .. import model as M
from ..bvh import DEFAULT_WIDTH, WIDE_EMPTY, auto_width, build_bvh, collapse
from ..flat import KIND, FlatScene

BVH_MIN_OBJECTS = 4  # below this a brute-force loop is as fast as the BVH walk (bench_scene, 5 bounded objects: the BVH is 1.2x faster)
# The shapes this module treats apart: spheres and boxes it may bake into world space,
# planes (unbounded, outside the BVH) and meshes (their own arrays); the rest is generic.
_SPHERE, _BOX, _PLANE, _MESH = (KIND[k] for k in ("sphere", "box", "plane", "mesh"))
_CAPPED_CODES = [KIND[s.name] for s in SHAPES if s.capped_flag]  # whose OBJ_CAPPED is kept


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt((v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1]) + v[..., 2] * v[..., 2])


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]) + a[..., 2] * b[..., 2]


def object_bounds(flat: FlatScene, mesh_bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object-space boxes (n, 3) of every primitive (planes: zeros, never used)."""
    k, p = flat.kind, flat.params
    lo = np.zeros((len(k), 3))
    hi = np.zeros((len(k), 3))
    for code, shape in enumerate(SHAPES):  # each analytic shape's own box (shapes/<name>.py)
        if shape.bounds is not None:
            s = k == code
            lo[s], hi[s] = shape.bounds(p[s])
    m = k == _MESH
    if m.any():
        lo[m] = mesh_bounds[flat.mesh[m], 0]
        hi[m] = mesh_bounds[flat.mesh[m], 1]
    return lo, hi


_CORNER_BITS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=bool)


def is_axis_aligned(m: np.ndarray) -> np.ndarray:
    """(n,) True where the linear part of m (n, 4, 4) is diagonal (a scale per axis)."""
    off = m.reshape(len(m), 16)[:, [1, 2, 4, 6, 8, 9]]
    return ~np.any(off != 0.0, axis=1)


def transform_boxes(
    m: np.ndarray,
    ids: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    exact: bool = False,
    aligned: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World boxes of object boxes under affine maps ``m[ids]`` (m: the distinct maps).

    Under an axis-aligned map each world coordinate depends on one object coordinate, so
    the box is x * s + t at lo and hi: the numbers the 8-corner matrix product gives (zero
    terms add exactly). Under other maps the box is centre A c + t, half-extent |A| h,
    element-wise (equal to the corners' box up to rounding; the BVH rounds its float32
    boxes outward, which covers it), or with ``exact`` the 8 corners through the matrix
    product, as the per-object compiler computed them."""
    out_lo = np.empty_like(lo)
    out_hi = np.empty_like(hi)
    ax_u = is_axis_aligned(m) if aligned is None else aligned
    ax = ax_u[ids]
    if ax.any():
        d_u = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
        i_a = ids[ax] if not ax.all() else ids
        d, t = d_u[i_a], m[i_a, :3, 3]
        a, b = (lo[ax], hi[ax]) if not ax.all() else (lo, hi)
        a, b = a * d + t, b * d + t
        if ax.all():
            return np.minimum(a, b), np.maximum(a, b)
        out_lo[ax], out_hi[ax] = np.minimum(a, b), np.maximum(a, b)
    rest = np.flatnonzero(~ax)
    for part in np.array_split(rest, max(1, len(rest) // 262144)):  # bounded temporaries
        mi = ids[part]
        lo_r, hi_r = lo[part], hi[part]
        if exact:
            corners = np.where(_CORNER_BITS[None], hi_r[:, None, :], lo_r[:, None, :])
            c4 = np.concatenate([corners, np.ones((len(lo_r), 8, 1))], axis=2)
            w = np.matmul(c4, np.swapaxes(m[mi], 1, 2))[..., :3]
            out_lo[part], out_hi[part] = w.min(axis=1), w.max(axis=1)
            continue
        a = m[mi, :3, :3]
        c = 0.5 * (lo_r + hi_r)
        h = 0.5 * (hi_r - lo_r)
        cw = (
            (a[:, :, 0] * c[:, 0:1] + a[:, :, 1] * c[:, 1:2])
            + a[:, :, 2] * c[:, 2:3]
            + m[mi, :3, 3]
        )
        hw = (np.abs(a[:, :, 0]) * h[:, 0:1] + np.abs(a[:, :, 1]) * h[:, 1:2]) + np.abs(
            a[:, :, 2]
        ) * h[:, 2:3]
        out_lo[part], out_hi[part] = cw - hw, cw + hw
    return out_lo, out_hi


def to_normalized(to_local: np.ndarray, m: np.ndarray) -> np.ndarray:
    """to_local @ m for every m (k, 4, 4): one 4x4 product each (a broadcast matmul, as
    fast as element-wise code and the same numbers as the per-object product)."""
    return np.matmul(to_local[None], m)


def _reach(matrices, ids, lo, hi, eye, exact: bool, aligned=None) -> np.ndarray:
    wlo, whi = transform_boxes(matrices, ids, lo, hi, exact=exact, aligned=aligned)
    return _norm(0.5 * (wlo + whi) - eye) + 0.5 * _norm(whi - wlo)


def scene_scale(
    camera: M.Camera,
    kind: np.ndarray,
    matrices: np.ndarray,
    ids: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    aligned: np.ndarray | None = None,
) -> float:
    """S: the median distance from the eye to the far side of each bounded object (the
    size of what the camera sees); |look_at - eye| when there are none.

    The reach of every object comes from the element-wise boxes; the few objects whose
    reach is within 1e-9 of the median are recomputed from their exact 8-corner boxes, so
    S is the median of the exact values (the same S whatever the scene's size)."""
    eye = np.asarray(camera.eye, dtype=np.float64)
    b = np.flatnonzero(kind != _PLANE)
    if len(b):
        aligned = is_axis_aligned(matrices) if aligned is None else aligned
        fast = _reach(matrices, ids[b], lo[b], hi[b], eye, exact=False, aligned=aligned)
        med = float(np.median(fast))
        tol = 1e-9 * max(abs(med), 1e-300)
        near = np.abs(fast - med) <= tol
        below = int(np.count_nonzero(fast < med - tol))
        cand = b[near]
        exact = np.sort(
            _reach(matrices, ids[cand], lo[cand], hi[cand], eye, exact=True, aligned=aligned)
        )
        n = len(b)
        want = [(n - 1) // 2, n // 2]  # the middle order statistics np.median averages
        if all(below <= k < below + len(exact) for k in want):
            s = float(np.mean([exact[k - below] for k in want]))
        else:  # cannot happen with finite data; fall back to all exact values
            s = float(np.median(_reach(matrices, ids[b], lo[b], hi[b], eye, exact=True)))
        if s > 0 and math.isfinite(s):
            return s
    return float(math.sqrt(sum((a - c) ** 2 for a, c in zip(camera.look_at, eye, strict=True))))


CHUNK = 131072  # rows per block of temporaries: fresh pages cost ~3 ms/MB on small VMs


def _similarity_scale(a: np.ndarray) -> np.ndarray:  # (k, 3, 3) -> (k,)
    """s (k,) where a linear map is a rotation times a uniform scale s > 0, else NaN (in
    blocks, so the temporaries stay small and their memory is reused)."""
    out = np.empty(len(a))
    for lo in range(0, len(a), CHUNK):
        b = a[lo : lo + CHUNK]
        g = np.matmul(np.swapaxes(b, 1, 2), b)
        s2 = np.trace(g, axis1=1, axis2=2) / 3.0
        dev = np.abs(g - s2[:, None, None] * np.eye(3)).max(axis=(1, 2))
        ok = (s2 > 0) & (dev <= 1e-12 * s2)
        out[lo : lo + CHUNK] = np.where(ok, np.sqrt(np.where(ok, s2, 1.0)), np.nan)
    return out


def _plane_uv_maps(
    rec, point, normal, matrix: np.ndarray, eye: np.ndarray, S: float, repeat
) -> None:
    """Texture coordinates of a plane as affine maps of the normalized world point x'
    (world = eye + S x'): u = (world - p0) . t_u with the tangent frame of docs/textures.md,
    in the plane's object space. The constant is reduced modulo the texture period 1/repeat
    in float64, so a plane far from the origin keeps full float32 resolution."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    h = (
        np.array([0.0, 0.0, -1.0])
        if abs(n[1]) > max(abs(n[0]), abs(n[2]))
        else np.array([0.0, 1.0, 0.0])
    )
    tu = np.cross(h, n)
    tu /= np.linalg.norm(tu)
    tv = np.cross(n, tu)
    inv = np.linalg.inv(matrix)
    p0 = np.asarray(point, dtype=np.float64)
    for row, t, rep in (("m0", tu, repeat[0]), ("m1", tv, repeat[1])):
        g = t @ inv[:3, :3]  # gradient of u with respect to world
        c = float(t @ (inv[:3, :3] @ eye + inv[:3, 3] - p0))
        period = 1.0 / rep
        rec[row] = (*(g * S), c - period * math.floor(c / period))


@dataclass
class MeshPack:
    """Every distinct mesh's triangles (object space, re-centred) and bottom-level BVH."""

    centre: np.ndarray  # (k, 3) float64: subtracted from the vertices
    bounds: np.ndarray  # (k, 2, 3) float64: object-space box
    nodes: list[np.ndarray]  # per mesh: BVH_NODE array (local indices)
    triangles: np.ndarray  # (t, 3, 4) float32: v0, v1, v2 per triangle, BVH order
    attrs: np.ndarray  # (a, 4, 4) float32: normals and (u, v) per triangle corner
    tri_base: np.ndarray  # (k,) first triangle of each mesh
    attr_base: np.ndarray  # (k,) first attribute record, -1: none
    has_normals: np.ndarray  # (k,) bool
    has_uvs: np.ndarray  # (k,) bool


# id(MeshData) -> its packed form, for as long as that MeshData lives: the frames of a
# sequence and repeated renders of a cached mesh file build its BVH once.
_PACKED: dict[int, tuple] = {}


def _packed(md) -> tuple:
    """(centre, (lo, hi), BVH nodes, triangles in leaf order, attributes or None) of one
    loaded mesh, built once per MeshData object."""
    key = id(md)
    hit = _PACKED.get(key)
    if hit is not None:
        return hit
    v = np.asarray(md.vertices, dtype=np.float64)
    f = np.asarray(md.faces, dtype=np.int64)
    vlo, vhi = v.min(axis=0), v.max(axis=0)
    c = 0.5 * (vlo + vhi)
    rel = v - c
    corners = rel[f]  # (m, 3, 3)
    tlo, thi = corners.min(axis=1), corners.max(axis=1)
    tree, order = build_bvh(tlo, thi)
    tri = np.zeros((len(f), 3, 4), dtype=np.float32)
    tri[:, :, :3] = corners[order]
    normals = getattr(md, "normals", None)
    uvs = getattr(md, "uvs", None)
    a = None
    if normals is not None or uvs is not None:
        a = np.zeros((len(f), 4, 4), dtype=np.float32)
        fo = f[order]
        if normals is not None:
            nv = np.asarray(normals, dtype=np.float64)[fo]  # (m, 3, 3)
            a[:, 0, :3], a[:, 1, :3], a[:, 2, :3] = nv[:, 0], nv[:, 1], nv[:, 2]
        if uvs is not None:
            uv = np.asarray(uvs, dtype=np.float64)[fo]  # (m, 3, 2)
            a[:, 0, 3], a[:, 1, 3] = uv[:, 0, 0], uv[:, 0, 1]
            a[:, 2, 3], a[:, 3, 0] = uv[:, 1, 0], uv[:, 1, 1]
            a[:, 3, 1], a[:, 3, 2] = uv[:, 2, 0], uv[:, 2, 1]
    out = (c, (vlo, vhi), tree, tri, a)
    try:
        weakref.finalize(md, _PACKED.pop, key, None)
    except TypeError:  # not weakly referenceable: not cached
        return out
    _PACKED[key] = out
    return out


# (id(binary tree), width) -> the tree collapsed to wide nodes, for as long as the binary
# tree (held by _PACKED) lives: a re-render of a cached 1M-triangle mesh skips the ~0.2 s
# collapse as it skips the build.
_COLLAPSED: dict[tuple[int, int], np.ndarray] = {}


def _collapsed(tree: np.ndarray, width: int) -> np.ndarray:
    """``collapse(tree, width)``, made once per binary tree object and width (read only:
    callers copy before rebasing)."""
    key = (id(tree), width)
    hit = _COLLAPSED.get(key)
    if hit is not None:
        return hit
    out = collapse(tree, width)
    try:
        weakref.finalize(tree, _COLLAPSED.pop, key, None)
    except TypeError:  # not weakly referenceable: not cached
        return out
    _COLLAPSED[key] = out
    return out


def pack_meshes(meshes: list) -> MeshPack:
    """Re-centre each mesh (its vertices relative to its box centre keep float32 precision
    wherever the file places them), build its BVH over triangle boxes and lay out its
    triangles in leaf order."""
    k = len(meshes)
    centre = np.zeros((k, 3))
    bounds = np.zeros((k, 2, 3))
    nodes, tris, attrs = [], [], []
    tri_base = np.zeros(k, dtype=np.int64)
    attr_base = np.full(k, -1, dtype=np.int64)
    has_n = np.zeros(k, dtype=bool)
    has_uv = np.zeros(k, dtype=bool)
    n_tri = n_attr = 0
    for i, md in enumerate(meshes):
        c, box, tree, tri, attr = _packed(md)
        centre[i] = c
        bounds[i] = box
        nodes.append(tree)
        tris.append(tri)
        tri_base[i] = n_tri
        n_tri += len(tri)
        has_n[i] = getattr(md, "normals", None) is not None
        has_uv[i] = getattr(md, "uvs", None) is not None
        if attr is not None:
            attrs.append(attr)
            attr_base[i] = n_attr
            n_attr += len(attr)
    return MeshPack(
        centre=centre,
        bounds=bounds,
        nodes=nodes,
        triangles=np.concatenate(tris) if tris else np.zeros((0, 3, 4), dtype=np.float32),
        attrs=np.concatenate(attrs) if attrs else np.zeros((0, 4, 4), dtype=np.float32),
        tri_base=tri_base,
        attr_base=attr_base,
        has_normals=has_n,
        has_uvs=has_uv,
    )


def _rebase(t: np.ndarray, width: int, node_base: int, tri_base: int) -> np.ndarray:
    """Move a mesh's own BVH (local indices) to where it lands in the shared buffers:
    inner children by ``node_base`` nodes, leaves' first triangles by ``tri_base``."""
    if width > 2:
        u = t.view(np.uint32).reshape(-1, 8, width)
        child, cnt = u[:, 6], u[:, 7]
        occ = child != np.uint32(WIDE_EMPTY)
        child[occ & (cnt > 0)] += np.uint32(tri_base)
        child[occ & (cnt == 0)] += np.uint32(node_base)
        return t
    first = t["bmin"][:, 3].view(np.uint32)
    cw = t["bmax"][:, 3].view(np.uint32)
    leaf = (cw & np.uint32(0x3FFFFFFF)) != 0
    first[:] = np.where(leaf, first + np.uint32(tri_base), first + np.uint32(node_base))
    return t


@dataclass
class Geometry:
    objects: np.ndarray
    nodes: np.ndarray
    order: np.ndarray
    geometry: np.ndarray  # float4 records: triangles, then attributes
    scale: float
    n_bounded: int
    n_planes: int
    n_tlas_nodes: int
    use_bvh: bool
    any_transform: bool
    triangles: int
    bvh_width: int  # the node width the BVHs were laid out in


OBJECT_CHUNK = 262144  # objects packed per block


def _pack_bounded(
    ob, blo, bhi, idb, kb, p, fl, mesh_id, tex, lo, hi, matrices, aligned, to_local, pack
) -> bool:
    """Pack one block of bounded objects into ``ob`` and their normalized boxes into
    ``blo``/``bhi``; True when some keep their matrix. Per distinct matrix of the block:
    the normalized map, whether it is diagonal with a positive scale, its similarity
    scale; per object only gathers."""
    u, local = np.unique(idb, return_inverse=True)
    local = local.reshape(-1)
    N_u = to_normalized(to_local, matrices[u])  # object -> normalized world
    al_u = aligned[u]
    a_u = N_u[:, :3, :3]
    diag_u = al_u & np.all(np.diagonal(a_u, axis1=1, axis2=2) > 0, axis=1)
    sim_u = _similarity_scale(a_u)
    is_diag = diag_u[local]
    sph = kb == _SPHERE
    sim = sim_u[local]
    cand = sph & (is_diag | ~tex)
    bake_s = cand & np.isfinite(sim)
    bake_b = (kb == _BOX) & is_diag
    keep = ~(bake_s | bake_b)
    # Normalized boxes for the BVH: a baked sphere's own (tight under any rotation), the
    # transformed object box for the rest.
    rest = ~bake_s
    if rest.any():
        blo[rest], bhi[rest] = transform_boxes(N_u, local[rest], lo[rest], hi[rest], aligned=al_u)
    if bake_s.any():
        i_s = local[bake_s]
        c = p[bake_s, :3]
        ax = al_u[i_s]
        centre = np.empty_like(c)
        if ax.any():  # x * s + t per axis: the product's numbers
            d_u = np.stack([N_u[:, 0, 0], N_u[:, 1, 1], N_u[:, 2, 2]], axis=1)
            centre[ax] = c[ax] * d_u[i_s[ax]] + N_u[i_s[ax], :3, 3]
        if (~ax).any():
            c4 = np.concatenate([c[~ax], np.ones((int((~ax).sum()), 1))], axis=1)
            centre[~ax] = np.matmul(N_u[i_s[~ax]], c4[..., None])[..., 0][:, :3]
        radius = p[bake_s, 3] * sim[bake_s]
        ob["p0"][bake_s] = np.concatenate([centre, radius[:, None]], axis=1)
        blo[bake_s], bhi[bake_s] = centre - radius[:, None], centre + radius[:, None]
    if bake_b.any():
        ob["p0"][bake_b, :3] = blo[bake_b]
        ob["p1"][bake_b, :3] = bhi[bake_b]
    flags = np.where(bake_s | bake_b, L.OBJ_IDENTITY, 0).astype(np.uint32)
    if keep.any():
        used = np.unique(local[keep])
        inv_u = np.zeros_like(N_u)
        inv_u[used] = np.linalg.inv(N_u[used])
        inv = inv_u[local[keep]]
        ob["m0"][keep], ob["m1"][keep], ob["m2"][keep] = inv[:, 0], inv[:, 1], inv[:, 2]
        pk, kk = p[keep], kb[keep]
        p0 = np.zeros((len(pk), 4))
        p1 = np.zeros((len(pk), 4))
        for code, shape in enumerate(SHAPES):  # each shape's (p0, p1) (shapes/<name>.py)
            if shape.pack is not None:
                s_ = kk == code
                p0[s_], p1[s_] = shape.pack(pk[s_])
        ob["p0"][keep], ob["p1"][keep] = p0, p1
    capped = np.isin(kb, _CAPPED_CODES) & ((fl & L.OBJ_CAPPED) != 0)
    flags |= np.where(capped, L.OBJ_CAPPED, 0).astype(np.uint32)
    mb = kb == _MESH
    if mb.any():
        mi = mesh_id[mb]
        smooth = ((fl[mb] & L.OBJ_SMOOTH) != 0) & pack.has_normals[mi]
        flags[mb] |= np.where(smooth, L.OBJ_SMOOTH, 0).astype(np.uint32)
        flags[mb] |= np.where(pack.has_uvs[mi], L.OBJ_UV, 0).astype(np.uint32)
    ob["flags"] = flags
    return bool(keep.any())


def build_geometry(
    flat: FlatScene,
    camera: M.Camera,
    textured: np.ndarray,
    repeats: list,
    meshes: list,
    use_bvh: bool | None,
    bvh_width: int | None = DEFAULT_WIDTH,
) -> Geometry:
    """Pack the object table (bounded objects first, then planes), the BVHs (binary, or
    collapsed to wide nodes of ``bvh_width``; None: ``auto_width`` of the largest tree) and
    the mesh triangles. ``textured[j]`` says whether material j has a texture (a textured sphere
    keeps its matrix so the texture turns with it); ``repeats[j]`` its repeat."""
    bad = M.singular_rows(flat.matrices)
    if len(bad):
        i = int(np.flatnonzero(np.isin(flat.matrix_id, bad))[0])
        raise ValueError(
            f"{flat.path(i)}.transform: composed with its groups' transforms, "
            "the transform is singular or near-singular"
        )
    pack = pack_meshes(meshes)
    # Meshes are packed re-centred: their object space is shifted by their box centre, so
    # each mesh instance gets a matrix of its own (instances are few).
    lo_obj, hi_obj = object_bounds(flat, pack.bounds - pack.centre[:, None, :])
    is_mesh = flat.kind == _MESH
    matrices, ids = flat.matrices, flat.matrix_id
    if is_mesh.any():
        mi = np.flatnonzero(is_mesh)
        shift = np.tile(np.eye(4), (len(mi), 1, 1))
        shift[:, :3, 3] = pack.centre[flat.mesh[mi]]
        ids = ids.copy()
        ids[mi] = len(matrices) + np.arange(len(mi))
        matrices = np.concatenate([matrices, np.matmul(matrices[flat.matrix_id[mi]], shift)])
    aligned = is_axis_aligned(matrices)  # the normalized maps are aligned where these are
    S = scene_scale(camera, flat.kind, matrices, ids, lo_obj, hi_obj, aligned)
    eye = np.asarray(camera.eye, dtype=np.float64)
    to_local = np.diag([1.0 / S, 1.0 / S, 1.0 / S, 1.0]) @ np.block(
        [[np.eye(3), -eye[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]
    )

    kind = flat.kind
    bounded = np.flatnonzero(kind != _PLANE)
    planes = np.flatnonzero(kind == _PLANE)
    slots = np.concatenate([bounded, planes])
    n = len(slots)
    objects = np.zeros(max(1, n), dtype=L.OBJECT)
    obj = objects[:n]
    obj["type"] = kind[slots].astype(np.uint32)  # flat kinds are the kernel's shape codes
    obj["material"] = flat.material[slots].astype(np.uint32)

    nb = len(bounded)
    ob = obj[:nb]
    blo = np.empty((nb, 3))
    bhi = np.empty((nb, 3))
    tex_all = textured[flat.material[bounded]] if len(textured) else np.zeros(nb, dtype=bool)
    lo_b, hi_b = lo_obj[bounded], hi_obj[bounded]
    any_transform = False
    # In blocks of objects, so the temporaries stay small and their memory is reused (a
    # fresh page costs ~3 ms/MB on a small VM; 2.9 M rotated spheres made ~1 GB of them).
    for s0 in range(0, nb, OBJECT_CHUNK):
        sl = slice(s0, min(nb, s0 + OBJECT_CHUNK))
        b = bounded[sl]
        any_transform |= _pack_bounded(
            ob[sl],
            blo[sl],
            bhi[sl],
            ids[b],
            kind[b],
            flat.params[b],
            flat.flags[b],
            flat.mesh[b],
            tex_all[sl],
            lo_b[sl],
            hi_b[sl],
            matrices,
            aligned,
            to_local,
            pack,
        )

    # Planes: few; packed one by one.
    co_eye = eye
    for slot, fi in zip(range(nb, n), planes, strict=True):
        rec = objects[slot]
        world = flat.matrices[flat.matrix_id[fi]]
        nm = to_local @ world
        pt, nrm = flat.params[fi, :3], flat.params[fi, 3:6]
        pp = nm @ np.append(pt, 1.0)
        nw = np.linalg.inv(nm[:3, :3]).T @ nrm
        nw /= np.linalg.norm(nw)
        rec["p0"] = (*nw, float(nw @ pp[:3]))
        rec["flags"] = L.OBJ_IDENTITY
        j = int(flat.material[fi])
        if len(textured) and textured[j]:
            _plane_uv_maps(rec, pt, nrm, world, co_eye, S, repeats[j])

    # Top-level BVH over the bounded objects; then each mesh's own BVH after it.
    want = use_bvh if use_bvh is not None else nb >= BVH_MIN_OBJECTS
    want = bool(want and nb > 0)
    if bvh_width is None:
        per_mesh = np.diff(np.append(pack.tri_base, len(pack.triangles)))
        bvh_width = auto_width(max([nb if want else 0, *per_mesh.tolist()]))
    if want:
        tlas, order = build_bvh(blo, bhi)
        if bvh_width > 2:
            tlas = collapse(tlas, bvh_width)
    else:
        tlas, order = np.zeros(0, dtype=L.BVH_NODE), np.zeros(0, dtype=np.uint32)
    rec = bvh_width if bvh_width > 2 else 1  # BVH_NODE records per node
    parts = [tlas]
    base = len(tlas) // rec  # in nodes of this width
    roots = np.zeros(len(meshes), dtype=np.int64)
    for i, t in enumerate(pack.nodes):
        # Inner: children move with the block; leaf: triangles are global indices.
        t = _rebase(
            _collapsed(t, bvh_width).copy() if bvh_width > 2 else t.copy(),
            bvh_width,
            base,
            int(pack.tri_base[i]),
        )
        roots[i] = base
        base += len(t) // rec
        parts.append(t)
    nodes = np.concatenate(parts) if base else np.zeros(rec, dtype=L.BVH_NODE)
    if is_mesh.any():
        mb = kind[bounded] == _MESH
        mi = flat.mesh[bounded][mb]
        recs = np.zeros((len(mi), 4), dtype=np.uint32)
        recs[:, 0] = roots[mi]
        recs[:, 1] = pack.tri_base[mi]
        recs[:, 2] = np.where(
            pack.attr_base[mi] >= 0, pack.attr_base[mi] * 4 + 3 * len(pack.triangles), 0xFFFFFFFF
        )
        obj[:nb]["p0"][mb] = recs.view(np.float32)
    geometry = np.concatenate([pack.triangles.reshape(-1, 4), pack.attrs.reshape(-1, 4)])
    if not len(geometry):
        geometry = np.zeros((1, 4), dtype=np.float32)
    return Geometry(
        objects=objects,
        nodes=nodes,
        order=order if len(order) else np.zeros(1, dtype=np.uint32),
        geometry=geometry,
        scale=S,
        n_bounded=nb,
        n_planes=len(planes),
        n_tlas_nodes=len(tlas),
        use_bvh=want,
        any_transform=any_transform or bool(is_mesh.any()),
        triangles=len(pack.triangles),
        bvh_width=bvh_width,
    )
