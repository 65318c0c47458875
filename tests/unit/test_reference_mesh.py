"""Triangle meshes in the float64 reference renderer, against independent answers: the
reference's own analytic box and sphere, a LAPACK solve per (ray, triangle), closed-form
normals, and the scene without the object.

Bounds measured here (this machine, NumPy float64):

* closed 12-triangle cube mesh against the box primitive, same transform, opaque and glass,
  with shadows, reflection and refraction: max |difference| 3.3e-16 (opaque), 2.2e-15
  (glass); bound 1e-12;
* rays at the vertices of an icosphere: |t - t_sphere| at most 6.7e-16 at t = 2 (1.5 ulp);
  bound 4 ulp;
* general rays: t against the nearest LAPACK solve of the 3x3 system per triangle, max
  relative difference ~3e-16; bound 1e-13;
* open glass sheet (O_t = 1, shadows off) against the scene without it: ~1e-10 (the spawn
  offsets move the continuing ray by 1e-9 relative); bound 1e-7.

* the course's bunny (4,968 triangles) against the course solution's image: 57 of 786,432
  pixels (0.007 %, silhouette) off by more than 2/255; bound 0.1 % on every 4th row.

Cost of the reference on a mesh (``reference/mesh.py``; 2-core shared machine): 20 M
(ray, triangle) pairs/s tested brute force; with the cluster cull 46 M pairs/s effective
for 65,536 random rays through the 1,280-triangle icosphere (36 k rays/s), and the bunny at
1024 x 768 in 3 s. Ground truth for meshes of thousands of triangles, not a renderer for
big ones.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from tessera.reference import flatten_scene, intersect_shape, render_reference
from tessera.reference import mesh as RM
from tessera.reference.mesh import MeshGeometry, intersect_mesh
from tessera.reference.render import ReferenceTracer, camera_rays
from tessera.scene import parse_scene
from tessera.scene.flat import flatten
from tessera.scene.model import Scene

# --------------------------------------------------------------------------- meshes


def mesh_data(vertices, faces, normals=None, uvs=None, name="mesh"):
    """A MeshData-like object (``scene/meshio.py``'s attributes)."""
    return SimpleNamespace(
        vertices=np.asarray(vertices, dtype=np.float64),
        faces=np.asarray(faces, dtype=np.int64),
        normals=None if normals is None else np.asarray(normals, dtype=np.float64),
        uvs=None if uvs is None else np.asarray(uvs, dtype=np.float64),
        name=name,
    )


# The cube [-1, 1]^3: vertex index 4 (x > 0) + 2 (y > 0) + (z > 0); quads counter-clockwise
# seen from outside, split into two triangles each.
CUBE_V = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
_QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
CUBE_F = np.array([t for a, b, c, d in _QUADS for t in ((a, b, c), (a, c, d))])


def cube(**kw):
    return mesh_data(CUBE_V, CUBE_F, **kw)


def icosphere(levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: the icosahedron's triangles split ``levels`` times, vertices on the
    unit sphere, faces counter-clockwise seen from outside."""
    t = (1 + 5**0.5) / 2
    raw = [
        (-1, t, 0),
        (1, t, 0),
        (-1, -t, 0),
        (1, -t, 0),
        (0, -1, t),
        (0, 1, t),
        (0, -1, -t),
        (0, 1, -t),
        (t, 0, -1),
        (t, 0, 1),
        (-t, 0, -1),
        (-t, 0, 1),
    ]
    faces = [
        (0, 11, 5),
        (0, 5, 1),
        (0, 1, 7),
        (0, 7, 10),
        (0, 10, 11),
        (1, 5, 9),
        (5, 11, 4),
        (11, 10, 2),
        (10, 7, 6),
        (7, 1, 8),
        (3, 9, 4),
        (3, 4, 2),
        (3, 2, 6),
        (3, 6, 8),
        (3, 8, 9),
        (4, 9, 5),
        (2, 4, 11),
        (6, 2, 10),
        (8, 6, 7),
        (9, 8, 1),
    ]
    verts = [np.array(p, dtype=np.float64) / np.linalg.norm(p) for p in raw]
    mids: dict[tuple[int, int], int] = {}  # edges are never shared between levels

    def mid(i: int, j: int) -> int:
        key = (min(i, j), max(i, j))
        if key not in mids:
            m = verts[i] + verts[j]
            verts.append(m / np.linalg.norm(m))
            mids[key] = len(verts) - 1
        return mids[key]

    for _ in range(levels):
        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.array(verts), np.array(faces, dtype=np.int64)


def edge_midpoints(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    return 0.5 * (v[e[:, 0]] + v[e[:, 1]])


def lapack_nearest(v: np.ndarray, f: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Nearest t > 0 per ray by solving o + t d = A + u (B - A) + w (C - A) with LAPACK for
    every (ray, triangle) pair (an oracle independent of the watertight test)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n, m = len(o), len(f)
    mat = np.empty((n, m, 3, 3))
    mat[..., 0] = -d[:, None, :]
    mat[..., 1] = (b - a)[None]
    mat[..., 2] = (c - a)[None]
    rhs = o[:, None, :] - a[None]
    sol = np.linalg.solve(mat, rhs[..., None])[..., 0]
    t, u, w = sol[..., 0], sol[..., 1], sol[..., 2]
    ok = (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
    return np.where(ok, t, np.inf).min(axis=1)


# --------------------------------------------------------------------------- scenes

MATS = {
    "red": {
        "diffuse": [0.8, 0.2, 0.1],
        "specular": [0.5, 0.5, 0.5],
        "shininess": 20,
        "reflective": [0.3, 0.3, 0.3],
    },
    "glass": {
        "diffuse": [0.05, 0.05, 0.05],
        "specular": [0.6, 0.6, 0.6],
        "transparent": [0.85, 0.85, 0.85],
        "ior": 1.5,
    },
    "floor": {"diffuse": [0.3, 0.6, 0.3], "reflective": [0.2, 0.2, 0.2]},
    "matte": {"diffuse": [0.7, 0.7, 0.7], "specular": [0.4, 0.4, 0.4], "shininess": 30},
}

CUBE_XF = [{"rotate": {"axis": [0, 1, 0], "angle": 25}}, {"translate": [0, 1.25, 0]}]


def scene(objects: list, **over) -> Scene:
    data = {
        "camera": {"eye": [2.5, 3.2, 6], "look_at": [0, 0.8, 0], "fov_y": 40},
        "image": {"width": 96, "height": 72, "max_depth": 4, "background": [0.1, 0.1, 0.2]},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [
            {"type": "point", "position": [4, 6, 3], "color": [0.8, 0.8, 0.8]},
            {"type": "directional", "direction": [-1, -2, -0.5], "color": [0.3, 0.3, 0.3]},
        ],
        "materials": MATS,
        "objects": objects,
    }
    data.update(over)
    return parse_scene(data)


def with_floor(obj: dict) -> list[dict]:
    """The object beside a floor plane and a sphere (reflections and refraction see them)."""
    return [
        {"type": "plane", "material": "floor"},
        obj,
        {"type": "sphere", "center": [-2.2, 0.6, -1.5], "radius": 0.6},
    ]


# --------------------------------------------------------------------------- closed cube = box


@pytest.mark.parametrize("material", ["red", "glass"])
@pytest.mark.parametrize("winding", ["outward", "inward"])
def test_closed_cube_mesh_renders_like_the_box(material: str, winding: str) -> None:
    """A closed 12-triangle cube mesh (either winding: the orientation comes from its
    volume) renders as the reference's box primitive, glass included (measured 2.2e-15)."""
    faces = CUBE_F if winding == "outward" else CUBE_F[:, ::-1]
    box = render_reference(
        scene(with_floor({"type": "box", "material": material, "transform": CUBE_XF}))
    )
    obj = {
        "type": "mesh",
        "file": "cube.obj",
        "closed": True,
        "material": material,
        "transform": CUBE_XF,
    }
    img = render_reference(scene(with_floor(obj)), meshes=[mesh_data(CUBE_V, faces)])
    assert np.abs(img - box).max() <= 1e-12
    assert np.ptp(box) > 0.3  # the scene is not blank


def test_open_glass_cube_is_a_thin_sheet_and_closed_one_refracts() -> None:
    """Open (default) meshes let the refracted ray go on unbent: a fully transmitting
    black open cube with shadows off leaves the image as if it were not there; closed,
    the same cube bends the rays (it renders as the glass box instead)."""
    clear = {"diffuse": [0, 0, 0], "transparent": [1, 1, 1], "ior": 1.5}
    image = {
        "width": 64,
        "height": 48,
        "max_depth": 6,
        "background": [0.1, 0.1, 0.2],
        "shadows": False,
    }
    empty = render_reference(
        scene(with_floor({"type": "sphere", "center": [0, -50, 0], "radius": 1}), image=image)
    )
    obj = {"type": "mesh", "file": "cube.obj", "material": clear, "transform": CUBE_XF}
    sheet = render_reference(scene(with_floor(obj), image=image), meshes=[cube()])
    assert np.abs(sheet - empty).max() <= 1e-7
    closed = render_reference(
        scene(with_floor(dict(obj, closed=True)), image=image), meshes=[cube()]
    )
    box = render_reference(
        scene(with_floor({"type": "box", "material": clear, "transform": CUBE_XF}), image=image)
    )
    assert np.abs(closed - box).max() <= 1e-12
    assert np.abs(closed - empty).max() > 0.1


def test_transformed_instances_of_one_mesh_render_like_transformed_boxes() -> None:
    """One mesh file used by two objects (one in a rotated group, non-uniform scales:
    the normals need the inverse transpose) is one mesh source, and renders as two boxes
    under the same transforms."""
    xf_a = [
        {"scale": [0.5, 1.2, 0.8]},
        {"rotate": {"axis": [1, 1, 0], "angle": 35}},
        {"translate": [-1, 1.6, 0]},
    ]
    xf_b = [{"scale": [1.0, 0.4, 0.6]}, {"translate": [1.4, 0.5, 0.5]}]
    group_xf = [{"rotate": {"axis": [0, 1, 0], "angle": -20}}]

    def objs(a: dict, b: dict) -> list[dict]:
        return [
            {"type": "plane", "material": "floor"},
            dict(a, transform=xf_a, material="red"),
            {
                "type": "group",
                "transform": group_xf,
                "children": [dict(b, transform=xf_b, material="matte")],
            },
        ]

    boxes = render_reference(scene(objs({"type": "box"}, {"type": "box"})))
    m = {"type": "mesh", "file": "cube.obj", "closed": True}
    sc = scene(objs(m, m))
    assert len(flatten(sc).meshes) == 1
    img = render_reference(sc, meshes=[cube()])
    assert np.abs(img - boxes).max() <= 1e-12


# --------------------------------------------------------------------------- icosphere vs sphere


def test_icosphere_vertex_hits_are_on_the_sphere_to_float64_precision() -> None:
    """Rays through the vertices (which lie on the unit sphere) hit the mesh at t = 2, the
    exact answer, to 4 ulp, as they hit the analytic sphere; so the two agree to 8 ulp.
    Measured: 1.5 ulp apart on AVX2 machines; on an AVX-512 one (NumPy's AVX512_ICL
    paths) the mesh is 3 and the sphere 2.5 ulp from 2, 5 ulp apart for one ray."""
    v, f = icosphere(3)
    geom = MeshGeometry(mesh_data(v, f))
    rng = np.random.default_rng(5)
    # From outside, along oblique directions through each vertex (the front half only).
    u = rng.normal(size=v.shape)
    u /= np.linalg.norm(u, axis=1)[:, None]
    u = np.where((np.einsum("ij,ij->i", u, v) > 0.3)[:, None], u, v)
    o = v + 2.0 * u
    d = -u
    t, tri = intersect_mesh(geom, o, d)
    ts, _ = intersect_shape("sphere", {"center": (0, 0, 0), "radius": 1.0}, o, d)
    assert np.all(tri >= 0)
    assert np.all(np.abs(t - 2.0) <= 4 * np.spacing(2.0))
    assert np.all(np.abs(ts - 2.0) <= 4 * np.spacing(2.0))
    assert np.all(np.abs(t - ts) <= 8 * np.spacing(ts))


def test_icosphere_hits_match_a_lapack_solve_and_lie_between_the_spheres() -> None:
    """General rays: t equals the nearest per-triangle LAPACK solve (1e-13 relative), and
    every hit of the inscribed mesh is between its inner and outer spheres."""
    v, f = icosphere(2)
    geom = MeshGeometry(mesh_data(v, f))
    rng = np.random.default_rng(6)
    n = 300
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1)[:, None]
    d = rng.uniform(-1.1, 1.1, size=(n, 3)) - o
    t, tri = intersect_mesh(geom, o, d)
    oracle = lapack_nearest(v, f, o, d)
    assert np.array_equal(np.isfinite(t), np.isfinite(oracle))
    hit = np.isfinite(t)
    assert 100 < hit.sum() < n
    assert np.all(np.abs(t[hit] - oracle[hit]) <= 1e-13 * oracle[hit])
    # Inner radius: the smallest distance from the centre to a face plane.
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    r_in = np.min(
        np.abs(np.einsum("ij,ij->i", nrm / np.linalg.norm(nrm, axis=1)[:, None], v[f[:, 0]]))
    )
    r = np.linalg.norm(o[hit] + t[hit, None] * d[hit], axis=1)
    assert np.all((r >= r_in * (1 - 1e-15)) & (r <= 1 + 1e-15))


def test_rays_through_shared_edges_and_vertices_never_leak() -> None:
    """Watertightness: oblique rays through every vertex and every edge midpoint of a
    closed icosphere, from outside and from the centre, all hit it. (The outside rays
    are within 37 degrees of the radius, so they cross the surface there rather than
    graze it: the faces meet at about 15 degrees.)"""
    v, f = icosphere(2)
    geom = MeshGeometry(mesh_data(v, f))
    pts = np.concatenate([v, edge_midpoints(v, f)])
    radial = pts / np.linalg.norm(pts, axis=1)[:, None]
    rng = np.random.default_rng(7)
    for _ in range(5):
        u = rng.normal(size=pts.shape)
        u /= np.linalg.norm(u, axis=1)[:, None]
        u = np.where((np.einsum("ij,ij->i", u, radial) > 0.8)[:, None], u, radial)
        t, tri = intersect_mesh(geom, pts + 2.5 * u, -u)
        assert np.all(tri >= 0) and np.all(t <= 2.5 * (1 + 1e-12))
    t, tri = intersect_mesh(geom, np.zeros_like(pts), pts)
    assert np.all(tri >= 0) and np.all(np.abs(t - 1) < 1e-12)


def test_rays_exactly_on_the_edges_of_a_grid_hit_it() -> None:
    """A flat 8 x 8 grid of quads (two triangles each) at z = 0, rays through exactly
    representable points on every shared edge, diagonal and vertex, straight and oblique."""
    k = np.arange(9) / 8.0
    gx, gy = np.meshgrid(k, k, indexing="ij")
    verts = np.stack([gx.ravel(), gy.ravel(), np.zeros(81)], axis=1)
    faces = []
    for i in range(8):
        for j in range(8):
            a, b, c, d = 9 * i + j, 9 * (i + 1) + j, 9 * (i + 1) + j + 1, 9 * i + j + 1
            faces += [(a, b, c), (a, c, d)]
    geom = MeshGeometry(mesh_data(verts, faces))
    s = np.arange(1, 64) / 64.0
    inner = (s > 0) & (s < 1)
    pts = [
        np.stack([np.full_like(s, x), s, np.zeros_like(s)], 1) for x in k[1:-1]
    ]  # x = const lines
    pts += [np.stack([s, np.full_like(s, y), np.zeros_like(s)], 1) for y in k[1:-1]]
    pts.append(np.stack([s[inner], s[inner], np.zeros(inner.sum())], 1))  # a diagonal
    p = np.concatenate(pts)
    for slope in ((0.0, 0.0), (0.3, 0.7), (-0.55, 0.2)):
        off = np.array([slope[0], slope[1], 1.0])
        t, tri = intersect_mesh(geom, p + off, np.broadcast_to(-off, p.shape).copy())
        assert np.all(tri >= 0), f"{np.sum(tri < 0)} leaks for slope {slope}"
        assert np.all(np.abs(t - 1) <= 1e-15)


def test_one_triangle_is_two_sided_needs_t_positive_and_degenerate_ones_are_never_hit() -> None:
    """A triangle is hit from both sides at the same t with the same (unflipped) geometric
    normal; a ray starting on it (t = 0) or beside it misses; a zero-area triangle is
    never hit, even by a ray through its points."""
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 0], [3, 3, 0], [4, 4, 0]]
    geom = MeshGeometry(mesh_data(v, [(0, 1, 2), (3, 4, 5)]))
    o = np.array(
        [[0.25, 0.25, 2.0], [0.25, 0.25, -3.0], [0.25, 0.25, 0.0], [0.8, 0.8, 1.0], [3.0, 3.0, 1.0]]
    )
    d = np.array([[0, 0, -1.0], [0, 0, 1.0], [0, 0, 1.0], [0, 0, -1.0], [0, 0, -1.0]])
    t, tri = intersect_mesh(geom, o, d)
    assert t[0] == 2.0 and t[1] == 3.0 and tri[0] == tri[1] == 0
    assert np.all(tri[2:] == -1) and np.all(np.isinf(t[2:]))
    (prim,) = flatten_scene(
        scene([{"type": "mesh", "file": "t.obj"}]), meshes=[mesh_data(v, [(0, 1, 2), (3, 4, 5)])]
    )
    _, n, _ = prim.intersect(o[:2], d[:2])
    assert np.array_equal(n, [[0, 0, 1.0], [0, 0, 1.0]])


# --------------------------------------------------------------------------- normals


def test_flat_normal_is_the_geometric_one_and_smooth_interpolates() -> None:
    """Flat: the normal is the face's cross product (also with ``smooth`` but no vertex
    normals); smooth: the normalised barycentric mix of the vertex normals, which at a
    vertex is that vertex's normal and at a centroid normalise(nA + nB + nC)."""
    v, f = icosphere(1)
    rng = np.random.default_rng(8)
    vn = v + 0.2 * rng.normal(size=v.shape)  # normals that are not the geometric ones
    cen = v[f].mean(axis=1)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    face_n = cross / np.linalg.norm(cross, axis=1)[:, None]
    o, d = 3 * cen, -cen  # along the radius through each centroid
    base = {"type": "mesh", "file": "m.obj", "closed": True}

    def prim(smooth: bool, normals):
        (p,) = flatten_scene(
            scene([dict(base, smooth=smooth)]), meshes=[mesh_data(v, f, normals=normals)]
        )
        return p

    t, n_flat, part = prim(False, vn).intersect(o, d)
    assert np.array_equal(part, np.arange(len(f)))
    assert np.abs(n_flat - face_n).max() <= 1e-15
    _, n_nonorm, _ = prim(True, None).intersect(o, d)
    assert np.abs(n_nonorm - face_n).max() <= 1e-15
    _, n_smooth, _ = prim(True, vn).intersect(o, d)
    mix = vn[f].sum(axis=1)
    assert np.abs(n_smooth - mix / np.linalg.norm(mix, axis=1)[:, None]).max() <= 1e-13
    # Through each vertex (from outside, along its radius): that vertex's normal.
    _, n_v, _ = prim(True, vn).intersect(3 * v, -v)
    assert np.abs(n_v - vn / np.linalg.norm(vn, axis=1)[:, None]).max() <= 1e-9


def test_smooth_normals_of_a_transformed_mesh_use_the_inverse_transpose() -> None:
    """An ellipsoid (icosphere with radial vertex normals, non-uniform scale, rotation):
    at the vertices the smooth normal is the analytic ellipsoid's normal (the transformed
    sphere's), at float64 precision."""
    v, f = icosphere(2)
    xf = [
        {"scale": [2.0, 0.5, 1.0]},
        {"rotate": {"axis": [1, 2, 3], "angle": 40}},
        {"translate": [0.3, -0.2, 0.1]},
    ]
    (mesh,) = flatten_scene(
        scene([{"type": "mesh", "file": "s.obj", "smooth": True, "transform": xf}]),
        meshes=[mesh_data(v, f, normals=v)],
    )
    (ell,) = flatten_scene(scene([{"type": "sphere", "transform": xf}]))
    world_v = v @ mesh.matrix[:3, :3].T + mesh.matrix[:3, 3]
    centre = mesh.matrix[:3, 3]
    o = centre + 3 * (world_v - centre)
    d = world_v - o
    t_m, n_m, _ = mesh.intersect(o, d)
    t_s, n_s, _ = ell.intersect(o, d)
    assert np.all(np.abs(t_m - t_s) <= 1e-14) and np.all(np.abs(t_m - 1) <= 1e-14)
    assert np.abs(n_m - n_s).max() <= 1e-14


def test_smooth_icosphere_shades_like_the_sphere_and_closer_than_flat() -> None:
    """Image of a smooth-shaded icosphere (1,280 triangles) against the analytic sphere,
    shadows off, on pixels well inside the silhouette: within 0.02 (interpolated normals
    are not the sphere's exactly; measured 0.0077), and more than 5 times closer than the
    flat-shaded one (measured 0.124: visible facets). With shadows on, the facets shadow
    themselves along the terminator where the smooth normal still sees the light (measured
    0.034 there): the usual shadow-terminator artefact of smooth normals, left as it is."""
    v, f = icosphere(3)
    objs = lambda o: [dict(o, material="matte")]  # noqa: E731
    image = {"width": 64, "height": 64, "max_depth": 1, "shadows": False}
    cam = {"eye": [0, 0.5, 4], "look_at": [0, 0, 0], "fov_y": 35}
    sph = scene(objs({"type": "sphere"}), image=image, camera=cam)
    ref = render_reference(sph)
    smooth = render_reference(
        scene(objs({"type": "mesh", "file": "s.obj", "smooth": True}), image=image, camera=cam),
        meshes=[mesh_data(v, f, normals=v)],
    )
    flat = render_reference(
        scene(objs({"type": "mesh", "file": "s.obj"}), image=image, camera=cam),
        meshes=[mesh_data(v, f, normals=v)],
    )
    ys, xs = np.mgrid[0:64, 0:64]
    o, d = camera_rays(sph, 64, 64, xs.ravel() + 0.5, ys.ravel() + 0.5)
    # Closest approach of each primary ray to the centre: inside 0.9 it meets both.
    closest = np.linalg.norm(np.cross(o, d), axis=1).reshape(64, 64)
    inner = closest < 0.9
    assert inner.mean() > 0.3
    err_s = np.abs(smooth - ref).max(axis=2)[inner].max()
    err_f = np.abs(flat - ref).max(axis=2)[inner].max()
    assert err_s <= 0.02
    assert err_f > 5 * err_s


# --------------------------------------------------------------------------- textures


def test_textured_mesh_uses_its_uvs_like_the_box_face() -> None:
    """A quad mesh on the box's +z face with uvs ((x + 1) / 2, (y + 1) / 2) (the box's
    +z face mapping) shows the texture exactly as the textured box does, nearest and
    bilinear; without uvs the mesh ignores the texture (plain diffuse)."""
    rng = np.random.default_rng(9)
    tex = rng.uniform(0, 1, size=(8, 8, 3))
    quad_v = np.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64)
    quad_f = [(0, 1, 2), (0, 2, 3)]
    uvs = (quad_v[:, :2] + 1) / 2
    cam = {"eye": [0.1, -0.05, 5], "look_at": [0.1, -0.05, 0], "fov_y": 30}
    image = {"width": 61, "height": 47, "max_depth": 1}
    for filt in ("nearest", "bilinear"):
        mat = {
            "diffuse": [0.2, 0.3, 0.4],
            "texture": {"image": "t", "repeat": [2, 1], "blend": 0.8, "filter": filt},
        }
        over = {"image": image, "camera": cam, "textures": {"t": {"path": "t.png"}}}
        box = render_reference(
            scene([{"type": "box", "material": mat}], **over), textures={"t": tex}
        )
        quad = render_reference(
            scene([{"type": "mesh", "file": "q.obj", "material": mat}], **over),
            textures={"t": tex},
            meshes=[mesh_data(quad_v, quad_f, uvs=uvs)],
        )
        assert np.abs(quad - box).max() <= 1e-12, filt
        plain_box = render_reference(
            scene([{"type": "box", "material": {"diffuse": [0.2, 0.3, 0.4]}}], **over)
        )
        no_uv = render_reference(
            scene([{"type": "mesh", "file": "q.obj", "material": mat}], **over),
            textures={"t": tex},
            meshes=[mesh_data(quad_v, quad_f)],
        )
        assert np.abs(no_uv - plain_box).max() <= 1e-12
        assert np.abs(quad - plain_box).max() > 0.1  # the texture shows


# --------------------------------------------------------------------------- bulk scenes


def _bulk_text(n: int) -> str:
    kids = []
    for i in range(n):
        x, z = i % 25, i // 25
        o: dict = {
            "type": "sphere",
            "center": [x * 0.4 - 5, 0.3, -z * 0.4],
            "radius": 0.15 + 0.05 * (i % 3),
        }
        if i % 7 == 0:
            o["material"] = "red"
        elif i % 7 == 1:
            o["material"] = {"diffuse": [0.1, 0.3, 0.9], "reflective": [0.3, 0.3, 0.3]}
        if i % 50 == 3:
            o["transform"] = [{"scale": [1, 2, 1]}]
        kids.append(o)
    objs = [
        {"type": "plane", "material": "floor"},
        {
            "type": "group",
            "transform": [{"rotate": {"axis": [0, 1, 0], "angle": 10}}],
            "children": kids[: n // 2],
        },
        *kids[n // 2 :],
        {
            "type": "mesh",
            "file": "cube.obj",
            "closed": True,
            "material": "glass",
            "transform": [{"translate": [0, 1, -3]}],
        },
    ]
    data = {
        "camera": {"eye": [0, 4, 6], "look_at": [0, 0, -4]},
        "image": {"width": 40, "height": 30, "max_depth": 3},
        "ambient": [0.1, 0.1, 0.1],
        "lights": [{"type": "point", "position": [3, 8, 4], "color": [0.8, 0.8, 0.8]}],
        "materials": MATS,
        "objects": objs,
    }
    return json.dumps(data)


def test_bulk_path_scene_renders_like_the_model_path_scene() -> None:
    """600 spheres (groups, own transforms, named and inline materials) and a mesh: the
    bulk fast path's scene (no ``objects``) and the model's render bit-identically."""
    text = _bulk_text(600)
    bulk = parse_scene(text)
    model = Scene.model_validate_json(text, strict=True)
    assert bulk.is_bulk and not bulk.objects and not model.is_bulk
    a = render_reference(bulk, meshes=[cube()])
    b = render_reference(model, meshes=[cube()])
    assert np.array_equal(a, b)
    assert np.mean(np.any(a != 0, axis=2)) > 0.5 and len(np.unique(a.reshape(-1, 3), axis=0)) > 200


# --------------------------------------------------------------------------- plumbing


def test_blocking_and_culling_do_not_change_the_hits(monkeypatch) -> None:
    """Tiny clusters and blocks, or no cull at all, give the same (t, triangle) per ray."""
    v, f = icosphere(2)
    rng = np.random.default_rng(10)
    o = rng.normal(size=(500, 3)) * 2
    d = rng.uniform(-1, 1, size=(500, 3)) - o
    t0, tri0 = intersect_mesh(MeshGeometry(mesh_data(v, f)), o, d)
    monkeypatch.setattr(RM, "CLUSTER", 5)
    monkeypatch.setattr(RM, "PAIR_BLOCK", 7)
    t1, tri1 = intersect_mesh(MeshGeometry(mesh_data(v, f)), o, d)
    monkeypatch.setattr(RM, "BOX_PAD", 1e30)
    t2, tri2 = intersect_mesh(MeshGeometry(mesh_data(v, f)), o, d)
    assert np.array_equal(t0, t1) and np.array_equal(tri0, tri1)
    assert np.array_equal(t0, t2) and np.array_equal(tri0, tri2)
    # Any-hit with t_max stops at some hit before t_max (not necessarily the nearest).
    tmax = np.full(len(o), 3.0)
    ta, _ = intersect_mesh(MeshGeometry(mesh_data(v, f)), o, d, 0.0, tmax)
    assert np.array_equal(ta < tmax, t0 < tmax)


def test_mesh_shadows_are_opaque() -> None:
    """A mesh quad between a point light and the floor casts the quad's shadow: floor
    points under it are lit by ambient only, like under an equal box slab."""
    quad_v = np.array([[-1, 2, -1], [1, 2, -1], [1, 2, 1], [-1, 2, 1]], dtype=np.float64)
    lights = [{"type": "point", "position": [0, 6, 0], "color": [1, 1, 1]}]
    cam = {"eye": [0, 8, 0.01], "look_at": [0, 0, 0], "fov_y": 60}
    image = {"width": 32, "height": 32, "max_depth": 1}
    mesh = render_reference(
        scene(
            [
                {"type": "plane", "material": "floor"},
                {"type": "mesh", "file": "q.obj", "material": "matte"},
            ],
            lights=lights,
            camera=cam,
            image=image,
        ),
        meshes=[mesh_data(quad_v, [(0, 1, 2), (0, 2, 3)])],
    )
    # The same square as a box slab seen from above: its top face is the quad.
    slab = render_reference(
        scene(
            [
                {"type": "plane", "material": "floor"},
                {"type": "box", "min": [-1, 1.5, -1], "max": [1, 2, 1], "material": "matte"},
            ],
            lights=lights,
            camera=cam,
            image=image,
        )
    )
    assert np.abs(mesh - slab).max() <= 1e-12


def test_mesh_count_must_match_the_scene() -> None:
    sc = scene([{"type": "mesh", "file": "a.obj"}, {"type": "mesh", "file": "b.obj"}])
    with pytest.raises(ValueError, match="2 distinct meshes, 1 given"):
        ReferenceTracer(sc, meshes=[cube()])


def test_meshes_load_from_the_scene_folder(tmp_path) -> None:
    """Without ``meshes=`` the reference loads them with ``scene.meshes.load_meshes``."""
    pytest.importorskip("tessera.scene.meshio")
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in CUBE_V] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in CUBE_F
    ]
    (tmp_path / "cube.obj").write_text("\n".join(lines) + "\n")
    obj = {
        "type": "mesh",
        "file": "cube.obj",
        "closed": True,
        "material": "red",
        "transform": CUBE_XF,
    }
    sc = scene(with_floor(obj), image={"width": 32, "height": 24, "max_depth": 2})
    loaded = render_reference(sc, scene_dir=str(tmp_path))
    box = render_reference(
        scene(
            with_floor({"type": "box", "material": "red", "transform": CUBE_XF}),
            image={"width": 32, "height": 24, "max_depth": 2},
        )
    )
    assert np.abs(loaded - box).max() <= 1e-12


def _course_dir() -> Path:
    from tessera.formats.cs1230.conformance import default_data_dir

    return default_data_dir()


_COURSE = _course_dir() / "intersect"
BUNNY = _COURSE / "extra_credit" / "bunny_mesh.json"


def _no_bunny() -> str:
    from tessera.formats.cs1230.conformance import missing_data_message

    return missing_data_message(_COURSE.parent)


@pytest.mark.skipif(not BUNNY.is_file(), reason=_no_bunny())
def test_reference_bunny_matches_the_course_image() -> None:
    """An independent renderer's image: the course solution's bunny (4,968 triangles under
    nested transforms), every 4th row at 1024 x 768. Measured over the full image: 57
    pixels of 786,432 (0.007 %, on the silhouette) off by more than 2/255; bound 0.1 %."""
    from tessera.formats.cs1230 import load_any_scene
    from tessera.formats.cs1230.conformance import read_image_u8, render_reference_rows

    scene = load_any_scene(BUNNY.read_bytes(), base_dir=BUNNY.parent, stage="intersect")
    want = read_image_u8(_COURSE / "extra_credit_outputs" / "bunny_mesh.png").astype(np.float64)
    rows = np.arange(0, scene.image.height, 4)
    got = render_reference_rows(scene, rows)
    off = np.abs(got - want[rows]).max(axis=2) > 2
    assert float(np.mean(off)) <= 0.001
    # The bunny is there: ~4 % of the pixels are not the backdrop's colour.
    backdrop = np.array([229.0, 170.0, 178.0])
    assert np.mean(np.abs(got - backdrop).max(axis=2) > 8) > 0.02
