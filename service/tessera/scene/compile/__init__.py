"""``compile_scene``: the pure host-side step between the scene and OpenCL.

Split by part, as LuxCore splits its compiled scene: ``geometry`` (object table, scene
scale, BVHs, meshes), ``materials``, ``lights``, ``camera``, ``texels``; ``features`` holds
the kernel feature set and the render options. The input is the one flattening of the
scene (``scene/flat.py``: columns, no Python loop per primitive); the output the numpy
structured arrays of ``abi/records.py``. No pyopencl import: unit-testable anywhere.

Precision is the host's job. Everything is expressed relative to the camera and divided
by a scene scale S (float64), so the kernel always works near the origin at unit scale:
a scene 1e5 from the origin, or scaled by 1e-4 or 1e4, compiles to (nearly) the same
arrays as the original. Attenuation is rescaled to match (c2 S, c3 S^2).
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field

import numpy as np

from ...lights import LIGHTS
from ...materials import BY_NAME as MODEL_OF
from ...materials import MATERIALS
from ...shapes import SHAPES
from .. import model as M
from ..animation import still
from ..flat import flatten
from .camera import camera_params
from .features import KernelFeatures, RenderOptions
from .geometry import BVH_MIN_OBJECTS, build_geometry
from .lights import light_table
from .materials import material_table, weight_cutoff
from .texels import texel_table

__all__ = [
    "BVH_MIN_OBJECTS",
    "CompiledScene",
    "KernelFeatures",
    "RenderOptions",
    "SHARED_ARRAYS",
    "compile_scene",
    "flatten",
]


# A derived scene's arrays that are its base scene's (CompiledScene.derive).
SHARED_ARRAYS = (
    "objects",
    "materials",
    "lights",
    "nodes",
    "order",
    "texels",
    "texture_info",
    "geometry",
)


@dataclass
class CompiledScene:
    """Everything a device needs for one scene, as flat arrays (abi/records.py dtypes)."""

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
    geometry: np.ndarray = field(default_factory=lambda: np.zeros((1, 4), dtype=np.float32))
    key: str = ""  # content hash, so devices can keep uploaded buffers per scene
    stats: dict = field(default_factory=dict)
    passes: tuple[str, ...] = ("color",)  # image.passes asked (tessera/passes.py)
    pass_objects: np.ndarray | None = None  # object id per kernel tie priority (passes only)
    # The key of the scene whose arrays other than ``params`` this one shares ("": its
    # own); set by ``derive``, so a device keeps one copy of the geometry for all of them.
    base_key: str = ""

    def derive(self, key: str, **changes) -> CompiledScene:
        """This scene with other camera constants, size or samples (a progressive pass, an
        estimate's probe): a new ``key``, the same arrays in ``SHARED_ARRAYS``, which a
        device then reuses instead of uploading them again. ``changes`` may not replace
        a shared array."""
        bad = sorted(set(changes) & set(SHARED_ARRAYS))
        if bad:
            raise ValueError(f"derive: {bad} are shared with the base scene")
        return dataclasses.replace(self, key=key, base_key=self.base_key or self.key, **changes)

    def nbytes(self) -> int:
        """Bytes the arrays take on a device."""
        return sum(
            int(a.nbytes)
            for a in (
                self.params,
                self.objects,
                self.materials,
                self.lights,
                self.nodes,
                self.order,
                self.texels,
                self.texture_info,
                self.geometry,
            )
        )


def compile_scene(
    scene: M.Scene,
    *,
    options: RenderOptions | None = None,
    textures: dict[str, np.ndarray] | None = None,
    meshes: list | None = None,
) -> CompiledScene:
    """Compile a validated scene. ``textures`` maps texture names to float arrays (h, w, 3)
    (see ``scene/textures.py``), required when a used material has a texture; ``meshes``
    holds the loaded mesh data (``scene/meshes.py``), one per ``flatten(scene).meshes``
    entry, required when the scene has meshes."""
    scene = still(scene)  # an animated scene compiles as its first frame
    opts = options or RenderOptions()
    img = scene.image
    samples = opts.samples or img.samples
    max_depth = img.max_depth if opts.max_depth is None else opts.max_depth
    flat = flatten(scene)
    if flat.meshes and (meshes is None or len(meshes) != len(flat.meshes)):
        raise ValueError("compile_scene: the scene has meshes; pass the loaded mesh data")
    used = flat.materials

    mats = material_table(scene, used)
    textured = np.array([m.texture is not None for m in used], dtype=bool)
    repeats = [m.texture.repeat if m.texture is not None else (1.0, 1.0) for m in used]
    geo = build_geometry(
        flat, scene.camera, textured, repeats, meshes or [], opts.use_bvh, opts.bvh_width
    )
    S = geo.scale
    eye = np.asarray(scene.camera.eye, dtype=np.float64)
    lights = light_table(scene.lights, eye, S)
    used_tex = bool(textured.any())
    texels, texture_info = texel_table(scene, textures, used_tex)

    kinds = flat.kinds()
    lkinds = {lt.type for lt in scene.lights}
    mkinds = {m.type for m in used}
    reflection = max_depth > 0 and any(max(m.reflective) > 0 for m in used)
    refraction = max_depth > 0 and any(max(m.transparent) > 0 for m in used)
    secondary = reflection or refraction
    co = scene.coefficients
    feats = KernelFeatures(
        **{s.flag: s.name in kinds for s in SHAPES},
        **{k.flag: k.name in lkinds for k in LIGHTS},
        **{m.flag: m.name in mkinds for m in MATERIALS},
        shadows=img.shadows and bool(scene.lights) and len(flat) > 0,
        reflection=reflection,
        refraction=refraction,
        max_depth=max_depth if secondary else 0,
        supersample=samples > 1 or (img.adaptive is not None and opts.adaptive),
        use_bvh=geo.use_bvh,
        bvh_width=geo.bvh_width,
        ray_lanes=opts.ray_lanes,
        clamp_bounces=img.clamp_bounces and secondary,
        textures=used_tex,
        transforms=geo.any_transform,
        specular=co.ks > 0
        and bool(scene.lights)
        and any(MODEL_OF[m.type].specular(m) for m in used),
        double=opts.double,
        thin_lens=scene.camera.aperture > 0,
        course_transmission=refraction and img.transmission == "course",
        passes=bool(img.extra_passes()),
    )
    if not opts.specialize:
        feats = feats.generic()

    cutoff = weight_cutoff(scene, used, mats, max_depth, opts.weight_cutoff)
    params = camera_params(scene, cutoff, max_depth, scale=S, samples=samples)
    p = params[0]
    p["n_objects"], p["n_planes"] = geo.n_bounded, geo.n_planes
    p["n_lights"] = len(scene.lights)
    p["n_nodes"] = geo.n_tlas_nodes if geo.use_bvh else 0

    adaptive = img.adaptive if opts.adaptive else None
    digest = hashlib.sha256()
    for arr in (
        params,
        geo.objects,
        mats,
        lights,
        geo.nodes,
        geo.order,
        texture_info,
        geo.geometry,
    ):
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
        objects=geo.objects,
        materials=mats,
        lights=lights,
        nodes=geo.nodes,
        order=geo.order,
        texels=texels,
        texture_info=texture_info,
        scale=S,
        eye=eye,
        geometry=geo.geometry,
        key=digest.hexdigest(),
        stats={
            "objects": len(flat),
            "planes": geo.n_planes,
            "bvh_nodes": int(p["n_nodes"]),
            "cutoff": cutoff,
            "triangles": geo.triangles,
        },
        passes=("color", *img.extra_passes()),
        pass_objects=_slot_objects(flat) if feats.passes else None,
    )


def _slot_objects(flat) -> np.ndarray:
    from ...passes import slot_objects

    return slot_objects(flat)
