"""``compile_scene``: the pure host-side step between the pydantic model and OpenCL.

Flattens groups, composes transforms in float64, inverts them, builds the material table,
chooses the kernel feature set and packs everything into the numpy structured arrays of
``device/layout.py``.  No pyopencl import: unit-testable anywhere.

Precision is the host's job.  Everything is expressed relative to the camera and divided
by a scene scale S (float64), so the kernel always works near the origin at unit scale:
a scene 1e5 from the origin, or scaled by 1e-4 or 1e4, compiles to (nearly) the same
arrays as the original.  Attenuation is rescaled to match (c2 S, c3 S^2).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields

import numpy as np
from legacy_bvh import build_bvh
from tessera.device import layout as L
from tessera.scene import model as M

BVH_MIN_OBJECTS = 4  # below this a brute-force loop is as fast as the BVH walk (bench_scene, 5 bounded objects: the BVH is 1.2x faster)
SRGB_MAX_SLOPE = 12.92  # steepest part of the sRGB curve (linear segment near black)


@dataclass(frozen=True)
class KernelFeatures:
    """The coarse feature set a kernel variant is specialised for (one -D flag each)."""

    has_sphere: bool = True
    has_box: bool = True
    has_cylinder: bool = True
    has_cone: bool = True
    has_plane: bool = True
    has_point: bool = True
    has_directional: bool = True
    has_spot: bool = True
    shadows: bool = True
    reflection: bool = True
    refraction: bool = True
    max_depth: int = 16
    supersample: bool = True
    use_bvh: bool = True
    clamp_bounces: bool = False
    textures: bool = True
    transforms: bool = True
    specular: bool = True
    double: bool = False
    thin_lens: bool = True  # flags added after this compiler (its scenes never need them)
    course_transmission: bool = True

    def defines(self) -> dict[str, int]:
        return {f"TESSERA_{f.name.upper()}": int(getattr(self, f.name)) for f in fields(self)}

    def compiled(self) -> list[str]:
        out = [
            f.name
            for f in fields(self)
            if isinstance(getattr(self, f.name), bool) and getattr(self, f.name)
        ]
        return out + [f"max_depth={self.max_depth}"]

    def skipped(self) -> list[str]:
        return [f.name for f in fields(self) if getattr(self, f.name) is False]

    @classmethod
    def everything(cls, *, clamp_bounces: bool = False, double: bool = False) -> KernelFeatures:
        """The all-features ("generic") variant: every shape, light and effect compiled in,
        depth bounded by 16 and tested at run time. It renders any scene with the same
        ``clamp_bounces`` and precision, bit for bit as the specialised variant does (the
        code it adds is skipped or adds exact zeros)."""
        return cls(max_depth=16, clamp_bounces=clamp_bounces, double=double)

    def generic(self) -> KernelFeatures:
        """The all-features variant that can stand in for this one."""
        return KernelFeatures.everything(clamp_bounces=self.clamp_bounces, double=self.double)


@dataclass(frozen=True)
class RenderOptions:
    """Settings that trade time for error, and overrides of the scene's image settings."""

    samples: int | None = None  # override image.samples
    max_depth: int | None = None  # override image.max_depth
    weight_cutoff: float | str = "auto"  # "auto": cannot change the 8-bit result; 0: off
    use_bvh: bool | None = None  # None: when the scene has >= BVH_MIN_OBJECTS bounded objects
    specialize: bool = True  # False: the all-features kernel
    double: bool = False  # float64 kernels (cl_khr_fp64)
    adaptive: bool = True  # honour image.adaptive


@dataclass
class CompiledScene:
    """Everything a device needs for one scene, as flat arrays (layout.py dtypes)."""

    width: int
    height: int
    samples: int
    adaptive_threshold: float | None
    adaptive_samples: int
    features: KernelFeatures
    params: np.ndarray
    objects: np.ndarray
    materials: np.ndarray
    lights: np.ndarray
    nodes: np.ndarray
    order: np.ndarray
    texels: np.ndarray
    texture_info: np.ndarray
    scale: float
    eye: np.ndarray
    key: str = ""  # content hash, so devices can keep uploaded buffers per scene
    stats: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- flattening


@dataclass
class _Flat:
    shape: M.Primitive
    matrix: np.ndarray  # object -> world, float64 4x4
    path: str


def flatten(scene: M.Scene) -> list[_Flat]:
    """Primitives with their composed object->world matrices (a group's transform applies
    after its children's own)."""
    out: list[_Flat] = []

    def walk(objs: list, parent: np.ndarray, prefix: str) -> None:
        for i, o in enumerate(objs):
            path = f"{prefix}[{i}]"
            m = parent @ M.compose(o.transform)
            if isinstance(o, M.Group):
                walk(o.children, m, f"{path}.children")
            else:
                out.append(_Flat(o, m, path))

    walk(scene.objects, np.eye(4), "objects")
    return out


def _resolve_material(scene: M.Scene, ref: M.MaterialRef | None) -> M.Material:
    if ref is None:
        return M.Material()
    if isinstance(ref, str):
        return scene.materials[ref]
    return ref


def _bounds_object_space(s: M.Primitive) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(s, M.Sphere):
        c = np.asarray(s.center, dtype=np.float64)
        return c - s.radius, c + s.radius
    if isinstance(s, M.Box):
        return np.asarray(s.min, dtype=np.float64), np.asarray(s.max, dtype=np.float64)
    r = s.radius  # cylinder or cone
    return np.array([-r, s.y0, -r]), np.array([r, s.y1, r])


def _transform_box(m: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array(
        [[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    w = corners @ m.T
    return w[:, :3].min(axis=0), w[:, :3].max(axis=0)


def _similarity_scale(a: np.ndarray) -> float | None:
    """s when the linear map a is a rotation times a uniform scale s (> 0), else None."""
    g = a.T @ a
    s2 = float(np.trace(g)) / 3.0
    if s2 <= 0 or np.max(np.abs(g - s2 * np.eye(3))) > 1e-12 * s2:
        return None
    return math.sqrt(s2)


def _plane_uv_maps(rec, s: M.Plane, matrix: np.ndarray, eye: np.ndarray, S: float, repeat) -> None:
    """Texture coordinates of a plane as affine maps of the normalized world point x'
    (world = eye + S x'): u = (world - p0) . t_u with the tangent frame of docs/textures.md,
    in the plane's object space. The constant is reduced modulo the texture period 1/repeat
    in float64, so a plane far from the origin keeps full float32 resolution."""
    n = np.asarray(s.normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    h = (
        np.array([0.0, 0.0, -1.0])
        if abs(n[1]) > max(abs(n[0]), abs(n[2]))
        else np.array([0.0, 1.0, 0.0])
    )
    tu = np.cross(h, n)
    tu /= np.linalg.norm(tu)
    tv = np.cross(n, tu)
    # Object-space coordinates of a world point: inv(matrix) world; u = (obj - p0) . t_u.
    inv = np.linalg.inv(matrix)
    p0 = np.asarray(s.point, dtype=np.float64)
    for row, t, rep in (("m0", tu, repeat[0]), ("m1", tv, repeat[1])):
        g = t @ inv[:3, :3]  # gradient of u with respect to world
        c = float(t @ (inv[:3, :3] @ eye + inv[:3, 3] - p0))
        period = 1.0 / rep
        rec[row] = (*(g * S), c - period * math.floor(c / period))


def scene_scale(scene: M.Scene, flat: list[_Flat]) -> float:
    """S: the median distance from the eye to the far side of each bounded object (the
    size of what the camera sees); |look_at - eye| when there are none."""
    eye = np.asarray(scene.camera.eye, dtype=np.float64)
    reach = []
    for f in flat:
        if isinstance(f.shape, M.Plane):
            continue
        lo, hi = _transform_box(f.matrix, *_bounds_object_space(f.shape))
        centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        reach.append(float(np.linalg.norm(centre - eye)) + radius)
    if reach:
        s = float(np.median(reach))
        if s > 0 and math.isfinite(s):
            return s
    return float(np.linalg.norm(np.subtract(scene.camera.look_at, eye)))


# --------------------------------------------------------------------------- compile


def compile_scene(
    scene: M.Scene,
    *,
    options: RenderOptions | None = None,
    textures: dict[str, np.ndarray] | None = None,
) -> CompiledScene:
    """Compile a validated scene. ``textures`` maps texture names to float arrays (h, w, 3)
    (see ``scene/textures.py``); required when a used material has a texture."""
    opts = options or RenderOptions()
    img = scene.image
    samples = opts.samples or img.samples
    max_depth = img.max_depth if opts.max_depth is None else opts.max_depth
    flat = flatten(scene)
    for f in flat:
        M.check_invertible(f.matrix)  # composition of near-singular groups
    S = scene_scale(scene, flat)
    eye = np.asarray(scene.camera.eye, dtype=np.float64)
    # World -> normalized camera-relative space: x' = (x - eye) / S.
    to_local = np.diag([1.0 / S, 1.0 / S, 1.0 / S, 1.0]) @ np.block(
        [[np.eye(3), -eye[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]
    )

    # Materials: one table entry per distinct material used by an object.
    co = scene.coefficients
    ia = np.asarray(scene.ambient, dtype=np.float64)
    mat_index: dict[tuple, int] = {}
    mat_list: list[M.Material] = []
    tex_names = sorted(scene.textures)
    obj_mats: list[int] = []
    for f in flat:
        mat = _resolve_material(scene, f.shape.material)
        ref = f.shape.material
        # One entry per named material, one for the default, one per inline material.
        key = (
            ("name", ref)
            if isinstance(ref, str)
            else ("default",)
            if ref is None
            else ("inline", id(ref))
        )
        if key not in mat_index:
            mat_index[key] = len(mat_list)
            mat_list.append(mat)
        obj_mats.append(mat_index[key])

    materials = np.zeros(max(1, len(mat_list)), dtype=L.MATERIAL)
    for i, m in enumerate(mat_list):
        # The record as the kernel now lays it out (issue 25: a type tag, Phong's terms
        # in the parameter block: ka O_a I_a, kd O_d, ks O_s, n; ior beside O_t).
        oa = np.asarray(m.ambient if m.ambient is not None else m.diffuse)
        materials[i]["type"] = 0  # Phong, the only model of the old compiler
        materials[i]["param"][0, :3] = co.ka * oa * ia
        materials[i]["param"][1, :3] = co.kd * np.asarray(m.diffuse)
        materials[i]["param"][2, :3] = co.ks * np.asarray(m.specular)
        materials[i]["param"][3, 0] = m.shininess
        materials[i]["reflective"][:3] = m.reflective
        materials[i]["transparent"][:3] = m.transparent
        materials[i]["transparent"][3] = m.ior
        materials[i]["texture"] = -1
        if m.texture is not None:
            materials[i]["texture"] = tex_names.index(m.texture.image)
            materials[i]["tex"] = (m.texture.repeat[0], m.texture.repeat[1], m.texture.blend, co.kd)
            materials[i]["tex_filter"] = 1 if m.texture.filter == "bilinear" else 0

    # Objects: bounded ones first (BVH over them), planes after.
    bounded = [i for i, f in enumerate(flat) if not isinstance(f.shape, M.Plane)]
    planes = [i for i, f in enumerate(flat) if isinstance(f.shape, M.Plane)]
    objects = np.zeros(max(1, len(flat)), dtype=L.OBJECT)
    lo = np.zeros((len(bounded), 3))
    hi = np.zeros((len(bounded), 3))
    any_transform = False
    for slot, fi in enumerate(bounded + planes):
        f = flat[fi]
        s = f.shape
        n = to_local @ f.matrix  # object -> normalized world
        rec = objects[slot]
        rec["type"] = L.SHAPE_CODES[s.type]
        rec["material"] = obj_mats[fi]
        a = n[:3, :3]
        if isinstance(s, M.Plane):
            p = n @ np.append(np.asarray(s.point, dtype=np.float64), 1.0)
            nw = np.linalg.inv(a).T @ np.asarray(s.normal, dtype=np.float64)
            nw /= np.linalg.norm(nw)
            rec["p0"] = (*nw, float(nw @ p[:3]))
            rec["flags"] = L.OBJ_IDENTITY
            mat = mat_list[obj_mats[fi]]
            if mat.texture is not None:
                _plane_uv_maps(rec, s, f.matrix, eye, S, mat.texture.repeat)
            continue
        blo, bhi = _transform_box(n, *_bounds_object_space(s))
        lo[slot], hi[slot] = blo, bhi
        # Bake into world space when the kernel can skip the matrix: spheres under a
        # similarity, boxes under a positive scale + translation. A textured sphere keeps its
        # matrix unless it is not rotated (the texture turns with the object).
        is_diag = np.count_nonzero(a - np.diag(np.diag(a))) == 0 and bool(np.all(np.diag(a) > 0))
        textured = mat_list[obj_mats[fi]].texture is not None
        sim = (
            _similarity_scale(a) if isinstance(s, M.Sphere) and (is_diag or not textured) else None
        )
        diag = isinstance(s, M.Box) and is_diag
        if sim is not None:  # sphere under a similarity: bake into a world-space sphere
            c = n @ np.append(np.asarray(s.center, dtype=np.float64), 1.0)
            rec["p0"] = (*c[:3], s.radius * sim)
            rec["flags"] = L.OBJ_IDENTITY
        elif diag:  # box under scale + translation: bake into a world-space box
            rec["p0"][:3], rec["p1"][:3] = blo, bhi
            rec["flags"] = L.OBJ_IDENTITY
        else:
            inv = np.linalg.inv(n)
            rec["m0"], rec["m1"], rec["m2"] = inv[0], inv[1], inv[2]
            any_transform = True
            if isinstance(s, M.Sphere):
                rec["p0"] = (*s.center, s.radius)
            elif isinstance(s, M.Box):
                rec["p0"][:3], rec["p1"][:3] = s.min, s.max
            else:
                rec["p0"][:3] = (s.radius, s.y0, s.y1)
        if isinstance(s, M.Cylinder) and s.capped:  # Cone subclasses Cylinder
            rec["flags"] |= L.OBJ_CAPPED

    use_bvh = opts.use_bvh if opts.use_bvh is not None else len(bounded) >= BVH_MIN_OBJECTS
    use_bvh = use_bvh and len(bounded) > 0
    nodes = np.zeros(1, dtype=L.BVH_NODE)
    order = np.zeros(1, dtype=np.uint32)
    if use_bvh:
        tree, order = build_bvh(lo, hi)
        nodes = np.zeros(len(tree), dtype=L.BVH_NODE)
        for i, (bmin, bmax, _first, _count) in enumerate(tree):
            # Round outward so float32 boxes still contain the float64 ones.
            nodes[i]["bmin"][:3] = np.nextafter(bmin.astype(np.float32), np.float32(-np.inf))
            nodes[i]["bmax"][:3] = np.nextafter(bmax.astype(np.float32), np.float32(np.inf))
        firsts = np.array([t[2] for t in tree], dtype=np.uint32)
        counts = np.array([t[3] for t in tree], dtype=np.uint32)
        nodes["bmin"][:, 3] = firsts.view(np.float32)
        nodes["bmax"][:, 3] = counts.view(np.float32)

    # Lights, in the normalized space.
    lights = np.zeros(max(1, len(scene.lights)), dtype=L.LIGHT)
    for i, lt in enumerate(scene.lights):
        rec = lights[i]
        rec["type"] = L.LIGHT_CODES[lt.type]
        rec["color"][:3] = lt.color
        if isinstance(lt, M.DirectionalLight):
            d = -np.asarray(lt.direction, dtype=np.float64)
            rec["pos"][:3] = d / np.linalg.norm(d)
            continue
        rec["pos"][:3] = (np.asarray(lt.position, dtype=np.float64) - eye) / S
        c1, c2, c3 = lt.attenuation
        rec["atten"][:3] = (c1, c2 * S, c3 * S * S)
        if isinstance(lt, M.SpotLight):
            axis = np.asarray(lt.direction, dtype=np.float64)
            rec["spot"] = (*(axis / np.linalg.norm(axis)), math.radians(lt.angle))
            rec["spot2"][:2] = (math.radians(lt.angle - lt.penumbra), math.radians(lt.penumbra))

    # Textures: one texel buffer, an info record per texture (sorted by name).
    used_tex = any(m.texture is not None for m in mat_list)
    texture_info = np.zeros(max(1, len(tex_names)), dtype=L.TEXTURE_INFO)
    chunks = []
    offset = 0
    if used_tex:
        if textures is None:
            raise ValueError("compile_scene: the scene uses textures; pass the loaded images")
        for i, name in enumerate(tex_names):
            t = np.asarray(textures[name], dtype=np.float32)
            h, w = t.shape[:2]
            rgba = np.zeros((h * w, 4), dtype=np.float32)
            rgba[:, :3] = t.reshape(h * w, -1)[:, :3]
            chunks.append(rgba)
            texture_info[i] = (offset, w, h, 0)
            offset += h * w
    texels = np.concatenate(chunks) if chunks else np.zeros((1, 4), dtype=np.float32)

    # Which features the scene uses: the kernel variant is specialised to exactly these.
    used = mat_list
    kinds = {flat[i].shape.type for i in range(len(flat))}
    lkinds = {lt.type for lt in scene.lights}
    reflection = max_depth > 0 and any(max(m.reflective) > 0 for m in used)
    refraction = max_depth > 0 and any(max(m.transparent) > 0 for m in used)
    secondary = reflection or refraction
    feats = KernelFeatures(
        has_sphere="sphere" in kinds,
        has_box="box" in kinds,
        has_cylinder="cylinder" in kinds,
        has_cone="cone" in kinds,
        has_plane="plane" in kinds,
        has_point="point" in lkinds,
        has_directional="directional" in lkinds,
        has_spot="spot" in lkinds,
        shadows=img.shadows and bool(scene.lights) and bool(flat),
        reflection=reflection,
        refraction=refraction,
        max_depth=max_depth if secondary else 0,
        supersample=samples > 1 or (img.adaptive is not None and opts.adaptive),
        use_bvh=use_bvh,
        clamp_bounces=img.clamp_bounces and secondary,
        textures=used_tex,
        transforms=any_transform,
        specular=co.ks > 0 and bool(scene.lights) and any(max(m.specular) > 0 for m in used),
        double=opts.double,
        thin_lens=False,
        course_transmission=False,
    )
    if not opts.specialize:
        feats = feats.generic()

    # Ray-weight cutoff: a subtree under weight w adds at most w * B to the pixel, with B
    # the largest radiance any ray can return; below half an 8-bit step it cannot matter.
    cutoff = 0.0
    if opts.weight_cutoff == "auto":
        step = 0.5 / 255.0 / (SRGB_MAX_SLOPE if img.encoding == "srgb" else 1.0)
        if img.clamp_bounces:
            bound = 1.0
        else:
            light_sum = sum(max(lt.color) for lt in scene.lights)
            local = max(
                [
                    max(materials[i]["param"][0, :3])
                    + light_sum
                    * (
                        max(co.kd * max(max(m.diffuse), 1.0 if m.texture else 0.0), 0.0)
                        + co.ks * max(m.specular)
                    )
                    for i, m in enumerate(used)
                ]
                + [max(img.background)]
                + [0.0]
            )
            rmax = max([max(np.add(m.reflective, m.transparent)) for m in used] + [0.0])
            bound = local * sum(rmax**k for k in range(max_depth + 1))
        cutoff = step / bound if bound > 0 else 0.0
    elif isinstance(opts.weight_cutoff, int | float):
        cutoff = float(opts.weight_cutoff)

    # Camera basis (float64), the eye at the origin.
    cam = scene.camera
    w = np.subtract(cam.look_at, cam.eye, dtype=np.float64)
    w /= np.linalg.norm(w)
    u = np.cross(w, np.asarray(cam.up, dtype=np.float64))
    u /= np.linalg.norm(u)
    v = np.cross(u, w)
    params = np.zeros(1, dtype=L.PARAMS)
    p = params[0]
    p["u"][:3], p["v"][:3], p["w"][:3] = u, v, w
    p["background"][:3] = img.background
    p["h"] = math.tan(math.radians(cam.fov_y) / 2.0)
    p["aspect"] = img.width / img.height
    p["weight_cutoff"] = cutoff
    p["width"], p["height"] = img.width, img.height
    p["n_objects"], p["n_planes"] = len(bounded), len(planes)
    p["n_lights"] = len(scene.lights)
    p["n_nodes"] = len(nodes) if use_bvh else 0
    p["max_depth"] = max_depth
    p["shadows"] = int(img.shadows)
    p["samples"], p["grid_n"] = samples, math.isqrt(samples)  # fields added after it

    adaptive = img.adaptive if opts.adaptive else None
    digest = hashlib.sha256()
    for arr in (params, objects, materials, lights, nodes, order, texture_info):
        digest.update(arr.tobytes())
    digest.update(texels.tobytes())
    return CompiledScene(
        width=img.width,
        height=img.height,
        samples=samples,
        adaptive_threshold=adaptive.threshold if adaptive else None,
        adaptive_samples=adaptive.max_samples if adaptive else samples,
        features=feats,
        params=params,
        objects=objects,
        materials=materials,
        lights=lights,
        nodes=nodes,
        order=order,
        texels=texels,
        texture_info=texture_info,
        scale=S,
        eye=eye,
        key=digest.hexdigest(),
        stats={
            "objects": len(flat),
            "planes": len(planes),
            "bvh_nodes": int(p["n_nodes"]),
            "cutoff": cutoff,
        },
    )
