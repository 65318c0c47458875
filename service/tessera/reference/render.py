"""The float64 reference renderer: docs/scene-format.md written out in vectorised NumPy.

It is the ground truth for the OpenCL kernels and shares no code with them or
with the host compiler: it reads the scene through ``tessera.scene.flat.flatten`` (the
one flattening: primitives in object space, composed object->world matrices, resolved
materials, in document order), so big scenes from the bulk fast path, whose ``objects``
list is empty, render like the same scene validated through the model.  Rays travel as
arrays (a wavefront): each recursion level intersects all its rays against all
objects, shades the hits and traces the spawned reflected/refracted rays as one
batch, so Python loops run over objects, lights and depth, never over pixels.

Numerical choices (where the spec leaves room):

* Hits need ``t > 0``.  Spawned rays (shadow, reflected, refracted) start at the
  hit point moved along the unit normal by ``SPAWN_EPS * max(1, |p|)`` (1e-9
  relative, about 10^6 float64 ulps) to the side the new ray leaves on, so they
  cannot find the surface they start on, yet a refracted ray still finds the far
  side of the same closed shape.  Objects thinner than about 1e-9 |p| are not
  resolved.
* A shadow ray to a point or spot light ends at ``1 - SHADOW_SHORTEN`` of the way
  to the light (objects closer than the light; one touching the light does not
  count); to a directional light it is unbounded.  Shadow rays are traced only
  where N.L > 0 (elsewhere the light's term is 0 whatever S is).
* Lighting uses the hit point itself (not the offset origin) for L, d and V.
* ``max(0, R.V)^n`` with n = 0 is 1 (NumPy's 0**0), as pow() in C.
* The spot angle x is computed as atan2(|a x b|, a . b) (accurate near 0).
* When a material has no ``ambient``, O_a is its ``diffuse`` key, not the
  textured diffuse colour (the texture changes O_d only; tessera/materials/phong.py).
* ``image.adaptive`` is ignored: the reference always takes the base samples.
* ``image.transmission`` "course" (the CS1230 course's rule, a Tessera extension): at the
  inside surface of a closed object no reflected ray is spawned and the refracted ray is
  weighted by 1, so O_t applies once per pass through the object.

Triangle meshes (docs/scene-format.md "Meshes"; intersection and normals in :mod:`.mesh`):

* The surface is two-sided; the lighting normal is the geometric triangle normal, or with
  ``smooth: true`` and vertex normals the interpolated one, turned to face V like every
  normal.  Spawned rays are offset along the *geometric* normal (turned to face V), so a
  smooth normal can never put a spawned ray's origin on the wrong side of the triangle
  (for analytic shapes the two normals are the same vector).
* ``closed: true`` meshes refract like closed shapes; entering or leaving is told by the
  geometric normal, oriented outwards by the sign of the mesh's volume (a consistently
  wound mesh works whichever way it is wound; an inconsistently wound one is the user's
  error and refracts wrongly where its faces point inwards).  Open meshes (the default) are
  thin sheets: the refracted ray goes on unbent.
* Textured materials use the (u, v) interpolated from the per-vertex uvs at the hit point
  (v = 0 at the bottom of the image, as for the other shapes); a mesh without uvs ignores
  its material's texture (its O_d is the plain diffuse).
* Meshes are given as loaded MeshData (``meshes=``, one per ``flatten(scene).meshes``
  entry), or loaded here with ``tessera.scene.meshes.load_meshes`` (``scene_dir``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..abi import OBJ_CAPPED, OBJ_SMOOTH
from ..lights import BY_NAME as LIGHT_KINDS
from ..materials import CODES as MATERIAL_CODES
from ..materials import MATERIALS
from ..scene.animation import still
from ..scene.flat import KINDS, flatten
from ..scene.model import MaterialBase, Scene
from ..shapes import get as get_shape
from .mesh import MeshGeometry, intersect_mesh, mesh_normals, mesh_uv
from .shapes import intersect_shape_parts, is_closed
from .textures import as_rgb, load_textures, sample_texture, surface_uv

SPAWN_EPS = 1e-9
SHADOW_SHORTEN = 1e-9
CHUNK_RAYS = 1 << 17  # primary rays per batch (bounds memory)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(_dot(v, v))[:, None]


def _apply(m: np.ndarray, x: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
    """Rows ``x`` (n, 3) times ``m.T`` (+ shift), column by column (NumPy's small-matrix
    matmul is an order of magnitude slower than this on (n, 3) x (3, 3))."""
    out = np.empty_like(x)
    for i in range(3):
        out[:, i] = x[:, 0] * m[i, 0] + x[:, 1] * m[i, 1] + x[:, 2] * m[i, 2]
        if shift is not None:
            out[:, i] += shift[i]
    return out


# --------------------------------------------------------------------------- scene flattening


@dataclass
class Primitive:
    """One shape of the flattened scene: kind, object-space parameters, world matrix, material.

    For ``kind == "mesh"`` the parameters are ``{"mesh": MeshGeometry, "smooth": bool,
    "closed": bool}`` and ``part`` numbers the triangle hit."""

    kind: str
    params: dict
    matrix: np.ndarray  # object -> world, 4x4
    material: MaterialBase
    inverse: np.ndarray = field(init=False)  # world -> object
    closed: bool = field(init=False)
    identity: bool = field(init=False)

    bound: tuple[np.ndarray, float] | None = field(init=False)  # world bounding sphere

    def __post_init__(self) -> None:
        self.matrix = np.asarray(self.matrix, dtype=np.float64)
        self.inverse = np.linalg.inv(self.matrix)
        self.closed = (
            bool(self.params["closed"])
            if self.kind == "mesh"
            else is_closed(self.kind, self.params)
        )
        self.identity = bool(np.array_equal(self.matrix, np.eye(4)))
        self.bound = self._bounding_sphere()

    @property
    def mesh(self) -> MeshGeometry | None:
        return self.params["mesh"] if self.kind == "mesh" else None

    def _bounding_sphere(self) -> tuple[np.ndarray, float] | None:
        """A world sphere containing the shape (None for the infinite plane): the
        object-space sphere mapped by the matrix, radius times its largest stretch."""
        p = self.params
        if self.kind == "mesh":
            c, r = p["mesh"].bound_centre, p["mesh"].bound_radius
        else:
            b = get_shape(self.kind).bounding_sphere(p)  # tessera/shapes/<kind>.py
            if b is None:
                return None
            c, r = b
        centre = self.matrix[:3, :3] @ c + self.matrix[:3, 3]
        return centre, r * float(np.linalg.norm(self.matrix[:3, :3], 2))

    def candidates(self, o: np.ndarray, d: np.ndarray) -> np.ndarray | None:
        """Indices of the rays that may hit the shape at t > 0 (None: all of them).

        Conservative culling by the bounding sphere, padded by 1e-6 of its radius plus
        1e-9 of the distance to its centre, far above the rounding of this test.
        """
        if self.bound is None:
            return None
        centre, radius = self.bound
        f = o - centre
        a = _dot(d, d)
        b = _dot(f, d)
        ff = _dot(f, f)
        pad = radius * (1 + 1e-6) + 1e-9 * np.sqrt(ff)
        # Closest approach of the line to the centre: |f|^2 - b^2 / a.
        closest2 = ff - b * b / a
        ok = (ff <= pad * pad) | ((b < 0) & (closest2 <= pad * pad))
        return np.nonzero(ok)[0]

    def to_object(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray into object space by the inverse matrix; d is not renormalised (t is kept)."""
        if self.identity:
            return o, d
        a = self.inverse[:3, :3]
        return _apply(a, o, self.inverse[:3, 3]), _apply(a, d)

    def point_to_object(self, p: np.ndarray) -> np.ndarray:
        if self.identity:
            return p
        return _apply(self.inverse[:3, :3], p, self.inverse[:3, 3])

    def normal_to_world(self, n: np.ndarray) -> np.ndarray:
        """Object normals to unit world normals by the inverse transpose."""
        if self.identity:
            return n
        return _normalize(_apply(self.inverse[:3, :3].T, n))

    def hit_object(self, oo: np.ndarray, dd: np.ndarray, t_min: float = 0.0):
        """Object-space nearest hit: ``(t, part)`` and a function of the rows to keep that
        gives their ``(shading normal, geometric normal)`` in object space (the same
        array for analytic shapes)."""
        if self.kind == "mesh":
            geom = self.params["mesh"]
            t, tri = intersect_mesh(geom, oo, dd, t_min)
            smooth = bool(self.params["smooth"])
            return t, tri, lambda rows: mesh_normals(geom, smooth, oo[rows], dd[rows], tri[rows])
        t, n, part = intersect_shape_parts(self.kind, self.params, oo, dd, t_min)

        def normals(rows):
            nr = n[rows]
            return nr, nr

        return t, part.astype(np.int64), normals

    def hit_before(self, oo: np.ndarray, dd: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """Object-space any-hit: True where the shape is hit with 0 < t < t_max."""
        if self.kind == "mesh":
            t, _ = intersect_mesh(self.params["mesh"], oo, dd, 0.0, t_max)
        else:
            t, _, _ = intersect_shape_parts(self.kind, self.params, oo, dd, 0.0)
        return t < t_max

    def intersect(self, origins, dirs, t_min: float = 0.0):
        """World-space nearest hit: ``(t, unit world normal, part)`` (for meshes the
        shading normal, and the triangle index as part)."""
        o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
        d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
        o, d = np.broadcast_arrays(o, d)
        oo, dd = self.to_object(np.ascontiguousarray(o), np.ascontiguousarray(d))
        t, part, normals = self.hit_object(oo, dd, t_min)
        hit = np.isfinite(t)
        nw = np.zeros_like(oo)
        if hit.any():
            nw[hit] = self.normal_to_world(normals(np.nonzero(hit)[0])[0])
        return t, nw, part


def _params(kind: str, p: np.ndarray, capped: bool) -> dict:
    """The shape parameters of one ``FlatScene.params`` row (see ``scene/flat.py``)."""
    return get_shape(kind).ref_params([float(x) for x in p], capped)


def scene_meshes(scene: Scene, meshes=None, scene_dir: str | None = None) -> list[MeshGeometry]:
    """MeshGeometry per ``flatten(scene).meshes`` entry: from the given MeshData list, else
    loaded by ``tessera.scene.meshes.load_meshes`` (files relative to ``scene_dir``)."""
    from ..scene.meshes import meshes_for

    loaded = meshes_for(flatten(scene), meshes, scene_dir=scene_dir)
    return [m if isinstance(m, MeshGeometry) else MeshGeometry(m) for m in loaded]


def flatten_scene(scene: Scene, meshes=None, scene_dir: str | None = None) -> list[Primitive]:
    """Primitives with world matrices (``tessera.scene.flat.flatten``: an object's own
    transform first, then its groups'), in document order; ``meshes`` as for
    :func:`scene_meshes`."""
    flat = flatten(scene)
    geoms = scene_meshes(scene, meshes, scene_dir)
    prims: list[Primitive] = []
    for i in range(len(flat)):
        kind = KINDS[int(flat.kind[i])]
        flags = int(flat.flags[i])
        if kind == "mesh":
            params = {
                "mesh": geoms[int(flat.mesh[i])],
                "smooth": bool(flags & OBJ_SMOOTH),
                "closed": bool(flags & OBJ_CAPPED),
            }
        else:
            params = _params(kind, flat.params[i], bool(flags & OBJ_CAPPED))
        prims.append(Primitive(kind, params, flat.matrix[i], flat.materials[int(flat.material[i])]))
    return prims


# --------------------------------------------------------------------------- camera


def camera_rays(
    scene: Scene, width: int, height: int, xs, ys, lens=None
) -> tuple[np.ndarray, np.ndarray]:
    """Primary rays through film positions x + sx, y + sy (arrays; row 0 at the top).

    ``lens``: (lx, ly) points of the unit disk, one per ray, for a camera with an
    ``aperture`` (thin lens; :func:`lens_samples`); ignored for a pinhole camera."""
    cam = scene.camera
    eye = np.asarray(cam.eye, dtype=np.float64)
    w = np.subtract(cam.look_at, cam.eye, dtype=np.float64)
    dist = float(np.linalg.norm(w))
    w /= dist
    u = np.cross(w, np.asarray(cam.up, dtype=np.float64))
    u /= np.linalg.norm(u)
    v = np.cross(u, w)
    h = math.tan(math.radians(cam.fov_y) / 2)
    a = width / height
    xs = np.asarray(xs, dtype=np.float64).ravel()
    ys = np.asarray(ys, dtype=np.float64).ravel()
    px = (2 * xs / width - 1) * h * a
    py = (1 - 2 * ys / height) * h
    dp = w + px[:, None] * u + py[:, None] * v
    if cam.aperture > 0 and lens is not None:
        # Thin lens: from a point of the lens disk through the point the pinhole ray sees
        # on the plane in focus (dp . w = 1, so that point is focal * dp).
        focal = cam.focal_distance if cam.focal_distance is not None else dist
        lx, ly = (np.asarray(c, dtype=np.float64).ravel() for c in lens)
        off = cam.aperture * (lx[:, None] * u + ly[:, None] * v)
        return eye + off, _normalize(focal * dp - off)
    d = _normalize(dp)
    return np.broadcast_to(eye, d.shape).copy(), d


def pattern(samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The stratified pattern of ``samples`` (docs/scene-format-notes.md "Sampling"): per
    sample its column i, row j and the row's count n_j; and the row count r = isqrt(n).
    The first n % r rows have n // r + 1 samples, the others n // r; for n = m*m it is the
    m x m grid, row by row."""
    rows = math.isqrt(samples)
    base, extra = divmod(samples, rows)
    ii, jj, nn = [], [], []
    for j in range(rows):
        nj = base + (1 if j < extra else 0)
        ii += range(nj)
        jj += [j] * nj
        nn += [nj] * nj
    return np.array(ii), np.array(jj), np.array(nn), rows


def sample_offsets(samples: int, *, stratified: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel offsets: ((i + 0.5) / n, (j + 0.5) / n) of an n x n grid for a perfect
    square; with ``stratified`` any count, in rows (:func:`pattern`)."""
    n = math.isqrt(samples)
    if samples < 1 or (n * n != samples and not stratified):
        raise ValueError(f"samples must be a perfect square, got {samples}")
    i, j, nj, rows = pattern(samples)
    return (i + 0.5) / nj, (j + 0.5) / rows


def _hash32(x: np.ndarray) -> np.ndarray:
    """Chris Wellons' lowbias32 (uint32 arithmetic, as kernels/camera/camera.cl)."""
    x = np.asarray(x, dtype=np.uint32)
    with np.errstate(over="ignore"):
        x = x ^ (x >> np.uint32(16))
        x = x * np.uint32(0x7FEB352D)
        x = x ^ (x >> np.uint32(15))
        x = x * np.uint32(0x846CA68B)
        x = x ^ (x >> np.uint32(16))
    return x


def lens_samples(px, py, k, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Lens points in the unit disk of sample ``k`` (of ``count``) at integer pixels
    (px, py): stratum (k + hash(pixel)) mod count of :func:`pattern` on the unit square,
    jittered in it by a hash of (pixel, k), by the concentric map to the disk. The same
    integers as the kernels' lens_sample, so both see the same lens positions."""
    px = np.asarray(px, dtype=np.int64).astype(np.uint32)
    py = np.asarray(py, dtype=np.int64).astype(np.uint32)
    k = np.asarray(k, dtype=np.int64).astype(np.uint32)
    with np.errstate(over="ignore"):
        hp = _hash32(px ^ _hash32(py ^ np.uint32(0x9E3779B9)))
        s = (k + hp % np.uint32(count)) % np.uint32(count)
        a = _hash32(hp ^ (k * np.uint32(0x85EBCA6B) + np.uint32(1)))
    b = _hash32(a)
    ci, cj, cn, rows = pattern(count)
    s = s.astype(np.int64)
    ux = (ci[s] + (a >> np.uint32(8)).astype(np.float64) / 16777216.0) / cn[s]
    uy = (cj[s] + (b >> np.uint32(8)).astype(np.float64) / 16777216.0) / rows
    ox, oy = 2 * ux - 1, 2 * uy - 1
    xbig = np.abs(ox) > np.abs(oy)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(xbig, ox, oy)
        phi = np.where(
            xbig,
            (np.pi / 4) * (oy / np.where(ox == 0, 1, ox)),
            np.pi / 2 - (np.pi / 4) * (ox / np.where(oy == 0, 1, oy)),
        )
    zero = (ox == 0) & (oy == 0)
    return np.where(zero, 0.0, r * np.cos(phi)), np.where(zero, 0.0, r * np.sin(phi))


def pixel_rays(scene: Scene, width: int, height: int, px, py, samples: int | None = None):
    """Primary rays of every sample of integer pixels (px, py) (arrays of n): (o, d) of
    shape (n * samples, 3), pixel-major, in the image's sampling pattern and, with an
    aperture, its lens samples."""
    s = int(samples if samples is not None else scene.image.samples)
    sx, sy = sample_offsets(s, stratified=True)
    px = np.asarray(px, dtype=np.int64).ravel()
    py = np.asarray(py, dtype=np.int64).ravel()
    x = px[:, None] + sx[None, :]
    y = py[:, None] + sy[None, :]
    lens = None
    if scene.camera.aperture > 0:
        kk = np.broadcast_to(np.arange(s)[None, :], x.shape)
        lens = lens_samples(
            np.broadcast_to(px[:, None], x.shape), np.broadcast_to(py[:, None], x.shape), kk, s
        )
    return camera_rays(scene, width, height, x, y, lens)


# --------------------------------------------------------------------------- shading helpers


def spawn_origin(p: np.ndarray, n: np.ndarray, side=1.0) -> np.ndarray:
    """Origin of a ray spawned at hit points ``p``: moved by SPAWN_EPS * max(1, |p|) along
    the unit normal ``n`` (``side`` +1) or against it (``side`` -1)."""
    eps = SPAWN_EPS * np.maximum(1.0, np.sqrt(_dot(p, p)))
    side = np.broadcast_to(np.asarray(side, dtype=np.float64), (len(p),))
    return p + (side * eps)[:, None] * n


def reflect(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """D - 2 (D.N) N."""
    return d - 2 * _dot(d, n)[:, None] * n


def refract(d: np.ndarray, n: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Snell refraction of unit ``d`` at unit ``n`` facing against d; returns (T, tir mask).

    cos_i = -D.N, k = 1 - eta^2 (1 - cos_i^2); T = eta D + (eta cos_i - sqrt(k)) N.
    Where k < 0 (total internal reflection) T is the reflected direction.
    """
    eta = np.broadcast_to(np.asarray(eta, dtype=np.float64), (len(d),))
    cos_i = -_dot(d, n)
    k = 1 - eta * eta * (1 - cos_i * cos_i)
    tir = k < 0
    t = eta[:, None] * d + (eta * cos_i - np.sqrt(np.maximum(k, 0.0)))[:, None] * n
    t = np.where(tir[:, None], reflect(d, n), t)
    return _normalize(t), tir


# --------------------------------------------------------------------------- the tracer


class ReferenceTracer:
    """Whitted ray tracing of one scene in float64; see the module docstring."""

    def __init__(
        self,
        scene: Scene,
        textures: dict[str, np.ndarray] | None = None,
        scene_dir: str | None = None,
        meshes=None,
    ):
        self.scene = scene
        self.prims = flatten_scene(scene, meshes, scene_dir)
        self.image = scene.image
        self.max_depth = scene.image.max_depth
        self.background = np.asarray(scene.image.background, dtype=np.float64)
        co = scene.coefficients
        self.ka, self.kd, self.ks = float(co.ka), float(co.kd), float(co.ks)
        self.ambient = np.asarray(scene.ambient, dtype=np.float64)
        # Material table, one row per primitive: its model (tessera/materials/, whose
        # ``shade`` is the local term and reads its own columns: ``column``) and what every
        # model has.
        mats = [p.material for p in self.prims]
        self.m_model = np.array([MATERIAL_CODES[m.type] for m in mats], dtype=np.int64)
        self._columns: dict[str, np.ndarray] = {}
        self.m_reflective = np.array([m.reflective for m in mats], dtype=np.float64).reshape(-1, 3)
        self.m_transparent = np.array([m.transparent for m in mats], dtype=np.float64).reshape(
            -1, 3
        )
        self.m_ior = np.array([m.ior for m in mats], dtype=np.float64)
        self.m_closed = np.array([p.closed for p in self.prims], dtype=bool)
        # Textures, only when some material uses one (and, on a mesh, the mesh has uvs).
        self.textured_prims = [
            k
            for k, (m, p) in enumerate(zip(mats, self.prims, strict=True))
            if m.texture is not None and (p.kind != "mesh" or p.mesh.uvs is not None)
        ]
        self.textures: dict[str, np.ndarray] = {}
        if self.textured_prims:
            if textures is None:
                textures = load_textures(scene, scene_dir)
            self.textures = {k: as_rgb(v) for k, v in textures.items()}
            missing = sorted(
                {mats[j].texture.image for j in self.textured_prims} - set(self.textures)
            )
            if missing:
                raise ValueError(f"no image given for texture(s) {', '.join(missing)}")

    # ------------------------------------------------------------------ intersection

    def intersect(self, o: np.ndarray, d: np.ndarray):
        """Nearest hit over all primitives: (t, prim index, unit world normal, part)."""
        t, k, n, _, part = self.intersect_full(o, d)
        return t, k, n, part

    def intersect_full(self, o: np.ndarray, d: np.ndarray):
        """Nearest hit over all primitives: (t, prim index, unit world shading normal,
        unit world geometric normal, part); the two normals differ only on smooth meshes."""
        n = len(o)
        best_t = np.full(n, np.inf)
        best_k = np.full(n, -1, dtype=np.int64)
        best_n = np.zeros((n, 3))
        best_g = np.zeros((n, 3))
        best_part = np.zeros(n, dtype=np.int64)
        for k, prim in enumerate(self.prims):
            cand = prim.candidates(o, d)
            if cand is None:
                oo, dd = prim.to_object(o, d)
            elif len(cand) == 0:
                continue
            else:
                oo, dd = prim.to_object(o[cand], d[cand])
            t, part, normals = prim.hit_object(oo, dd, 0.0)
            rows = np.nonzero(t < (best_t if cand is None else best_t[cand]))[0]
            if len(rows) == 0:
                continue
            idx = rows if cand is None else cand[rows]
            best_t[idx] = t[rows]
            best_k[idx] = k
            n_shade, n_geo = normals(rows)
            nw = prim.normal_to_world(n_shade)
            best_n[idx] = nw
            best_g[idx] = nw if n_geo is n_shade else prim.normal_to_world(n_geo)
            best_part[idx] = part[rows]
        return best_t, best_k, best_n, best_g, best_part

    def occluded(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """True where some object is hit with 0 < t < t_max."""
        occ = np.zeros(len(o), dtype=bool)
        for prim in self.prims:
            idx = np.nonzero(~occ)[0]
            if len(idx) == 0:
                break
            cand = prim.candidates(o[idx], d[idx])
            if cand is not None:
                idx = idx[cand]
                if len(idx) == 0:
                    continue
            oo, dd = prim.to_object(o[idx], d[idx])
            occ[idx[prim.hit_before(oo, dd, t_max[idx])]] = True
        return occ

    # ------------------------------------------------------------------ shading

    dot = staticmethod(_dot)

    def column(self, cls: type, key: str, value, width: int = 3) -> np.ndarray:
        """Per primitive, ``value(material)`` where its material is a ``cls`` (0 elsewhere),
        as float64 (n,) or (n, width); made once per key."""
        col = self._columns.get(key)
        if col is None:
            shape = (len(self.prims), width) if width else (len(self.prims),)
            col = np.zeros(shape, dtype=np.float64)
            for j, prim in enumerate(self.prims):
                if isinstance(prim.material, cls):
                    col[j] = value(prim.material)
            self._columns[key] = col
        return col

    def textured(
        self, k: np.ndarray, p: np.ndarray, part: np.ndarray, od: np.ndarray
    ) -> np.ndarray:
        """``od`` (a colour per hit, e.g. Phong's O_d) with the textures blended in:
        O_d' = (1 - b) O_d + b T(u, v)."""
        for j in self.textured_prims:
            sel = np.nonzero(k == j)[0]
            if len(sel) == 0:
                continue
            prim = self.prims[j]
            tex = prim.material.texture
            if prim.kind == "mesh":
                uu, vv = mesh_uv(prim.mesh, prim.point_to_object(p[sel]), part[sel])
            else:
                uu, vv = surface_uv(prim.kind, prim.params, prim.point_to_object(p[sel]), part[sel])
            texel = sample_texture(self.textures[tex.image], uu, vv, tex.repeat, tex.filter)
            od[sel] = (1 - tex.blend) * od[sel] + tex.blend * texel
        return od

    def direct(self, p, nf, gf, view, term):
        """sum_m S_m f_att I_m term_m per hit, over the lights that reach it; ``gf`` the
        geometric normal facing V (shadow rays start on its side). A material model's
        ``term(lit, N.L, N, L, V)`` is its reflected light of unit intensity at the hits
        ``lit`` (indices), as (len(lit), 3)."""
        out = np.zeros_like(p)
        for light in self.scene.lights:
            kind = LIGHT_KINDS[light.type]
            color = np.asarray(light.color, dtype=np.float64)
            ldir, scale = kind.illuminate(light, p)
            nl = _dot(nf, ldir)
            lit = np.nonzero((nl > 0) & (scale > 0))[0]
            if len(lit) == 0 or not np.any(color > 0):
                continue
            # Shadow rays from the offset point towards the light.
            if self.image.shadows:
                origin = spawn_origin(p[lit], gf[lit])
                sdir, bounded = kind.shadow_ray(light, origin, ldir[lit])
                tmax = np.full(len(lit), 1.0 - SHADOW_SHORTEN if bounded else np.inf)
                lit = lit[~self.occluded(origin, sdir, tmax)]
                if len(lit) == 0:
                    continue
            out[lit] += (
                scale[lit, None]
                * color
                * term(lit, nl[lit][:, None], nf[lit], ldir[lit], view[lit])
            )
        return out

    def trace(self, o: np.ndarray, d: np.ndarray, depth: int = 0) -> np.ndarray:
        """Radiance (n, 3) of rays with unit directions ``d`` at recursion ``depth``."""
        out = np.empty((len(o), 3))
        out[:] = self.background
        if len(o) == 0:
            return out
        t, k, nrm, geo, part = self.intersect_full(o, d)
        hit = np.nonzero(np.isfinite(t))[0]
        if len(hit) == 0:
            return out
        out[hit] = self._shade(o[hit], d[hit], t[hit], k[hit], nrm[hit], geo[hit], part[hit], depth)
        return out

    def _shade(self, o, d, t, k, n, g, part, depth):
        # Hit point, view vector, normals turned to face V: the shading normal n for the
        # lighting and the bounce directions, the geometric normal g for the side (entering
        # or leaving) and the spawn offsets (n and g are equal except on smooth meshes).
        p = o + t[:, None] * d
        view = -d
        nf = np.where((_dot(n, view) >= 0)[:, None], n, -n)
        front = _dot(g, view) >= 0
        gf = np.where(front[:, None], g, -g)
        # The local term, each material model's (tessera/materials/<model>.py: shade).
        color = np.empty((len(k), 3))
        models = self.m_model[k]
        for code, model in enumerate(MATERIALS):
            sel = np.nonzero(models == code)[0]
            if len(sel) == len(k):  # one model: no copies
                color = model.shade(self, k, p, nf, gf, view, part)
            elif len(sel):
                color[sel] = model.shade(
                    self, k[sel], p[sel], nf[sel], gf[sel], view[sel], part[sel]
                )
        if depth >= self.max_depth:
            return color
        # Secondary rays, traced as one batch: reflected, then refracted.
        o_r = self.m_reflective[k]
        o_t = self.m_transparent[k]
        if self.image.transmission == "course":
            # The course's rule: at the inside surface of a closed object no reflected ray,
            # and the ray leaving is weighted by 1 (O_t was applied where it entered).
            inside = self.m_closed[k] & ~front
            o_r = np.where(inside[:, None], 0.0, o_r)
            o_t = np.where((inside & np.any(o_t > 0, axis=1))[:, None], 1.0, o_t)
        ri = np.nonzero(np.any(o_r > 0, axis=1))[0]
        ti = np.nonzero(np.any(o_t > 0, axis=1))[0]
        if len(ri) == 0 and len(ti) == 0:
            return color
        r_dir = reflect(d[ri], nf[ri])
        r_org = spawn_origin(p[ri], gf[ri])
        # Refraction: closed shapes bend (eta = 1/ior entering, ior leaving; TIR -> reflected
        # ray on the near side); thin sheets let the ray go on unbent.
        closed = self.m_closed[k[ti]]
        ior = self.m_ior[k[ti]]
        eta = np.where(front[ti], 1.0 / ior, ior)
        t_dir, tir = refract(d[ti], nf[ti], eta)
        t_dir = np.where(closed[:, None], t_dir, d[ti])
        side = np.where(closed & tir, 1.0, -1.0)
        t_org = spawn_origin(p[ti], gf[ti], side)
        child = self.trace(
            np.concatenate([r_org, t_org]), np.concatenate([r_dir, t_dir]), depth + 1
        )
        if self.image.clamp_bounces:
            child = np.clip(child, 0.0, 1.0)
        color[ri] += o_r[ri] * child[: len(ri)]
        color[ti] += o_t[ti] * child[len(ri) :]
        return color


# --------------------------------------------------------------------------- public entry points


def trace_rays(
    scene: Scene,
    origins,
    dirs,
    *,
    textures: dict[str, np.ndarray] | None = None,
    scene_dir: str | None = None,
    meshes=None,
) -> np.ndarray:
    """Radiance (n, 3) of world rays as primary rays (depth 0); ``dirs`` are normalised here."""
    o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
    d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    o, d = np.broadcast_arrays(o, d)
    tracer = ReferenceTracer(scene, textures, scene_dir, meshes)
    return tracer.trace(np.ascontiguousarray(o), _normalize(np.ascontiguousarray(d)), 0)


def render_reference(
    scene: Scene,
    *,
    width: int | None = None,
    height: int | None = None,
    samples: int | None = None,
    textures: dict[str, np.ndarray] | None = None,
    scene_dir: str | None = None,
    meshes=None,
) -> np.ndarray:
    """Render ``scene`` to float64 (H, W, 3) linear radiance, unclamped.

    ``width``/``height`` override the image size (same camera; the aspect ratio
    follows the new size); ``samples`` overrides ``image.samples`` (a perfect
    square n*n, sub-pixel offsets ((i + 0.5)/n, (j + 0.5)/n), equal weights; any
    count with ``image.sampling`` "stratified": :func:`pattern`).  A camera with an
    ``aperture`` is a thin lens (:func:`lens_samples`, one lens point per sample).
    ``textures`` maps texture names to float (h, w, 3) arrays in [0, 1]; when
    None the scene's textures are loaded (``path`` relative to ``scene_dir``).
    ``meshes``: loaded MeshData, one per ``tessera.scene.flat.flatten(scene).meshes``
    entry; when None they are loaded by ``tessera.scene.meshes.load_meshes`` (files
    relative to ``scene_dir``).
    """
    scene = still(scene)  # an animated scene renders as its first frame
    w = int(width if width is not None else scene.image.width)
    h = int(height if height is not None else scene.image.height)
    s = int(samples if samples is not None else scene.image.samples)
    sample_offsets(s, stratified=scene.image.sampling == "stratified")  # a grid must be square
    tracer = ReferenceTracer(scene, textures, scene_dir, meshes)
    out = np.zeros((h * w, 3))
    px_per_chunk = max(1, CHUNK_RAYS // s)
    for start in range(0, h * w, px_per_chunk):
        pix = np.arange(start, min(start + px_per_chunk, h * w))
        o, d = pixel_rays(scene, w, h, pix % w, pix // w, s)
        rad = tracer.trace(o, d, 0)
        out[pix] = rad.reshape(len(pix), s, 3).sum(axis=1) / s
    return out.reshape(h, w, 3)
