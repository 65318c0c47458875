"""Render passes (``image.passes``) of the float64 reference: the same definitions as
docs/scene-format.md "Passes", computed from the reference's own intersection and
texturing (no kernel code, no compiled scene):

* ``alpha``: the fraction of the pixel's samples whose primary ray hits something;
* ``normal``: the mean over the samples of the unit shading normal turned to face the
  ray (a missing sample adds 0);
* ``albedo``: the mean over the samples of kd O_d' (the diffuse colour the Lambert term
  multiplies, textures blended in; a missing sample adds 0);
* ``depth``, ``position``, ``object_id``, ``material_id``: from the pixel's first sample:
  the distance along its primary ray (+inf: miss), the world hit point (0: miss), the
  primitive's index in document order and its material's index in the flattening's
  material table (-1: miss).
"""

from __future__ import annotations

import numpy as np

from ..materials.phong import PhongMaterial
from ..scene.animation import still
from ..scene.flat import flatten
from ..scene.model import Scene
from .render import CHUNK_RAYS, ReferenceTracer, _dot, pixel_rays, sample_offsets


def render_reference_passes(
    scene: Scene,
    *,
    samples: int | None = None,
    textures: dict[str, np.ndarray] | None = None,
    scene_dir: str | None = None,
    meshes=None,
) -> dict[str, np.ndarray]:
    """Every pass but colour, float64: alpha, depth, object_id, material_id (H, W) and
    normal, albedo, position (H, W, 3)."""
    scene = still(scene)
    w, h = scene.image.width, scene.image.height
    s = int(samples if samples is not None else scene.image.samples)
    sample_offsets(s, stratified=scene.image.sampling == "stratified")
    tracer = ReferenceTracer(scene, textures, scene_dir, meshes)
    mat_of = np.asarray(flatten(scene).material, dtype=np.int64)
    n_pix = w * h
    out = {
        "alpha": np.zeros(n_pix),
        "depth": np.full(n_pix, np.inf),
        "normal": np.zeros((n_pix, 3)),
        "albedo": np.zeros((n_pix, 3)),
        "position": np.zeros((n_pix, 3)),
        "object_id": np.full(n_pix, -1.0),
        "material_id": np.full(n_pix, -1.0),
    }
    step = max(1, CHUNK_RAYS // s)
    for start in range(0, n_pix, step):
        pix = np.arange(start, min(start + step, n_pix))
        o, d = pixel_rays(scene, w, h, pix % w, pix // w, s)
        t, k, nrm, _, part = tracer.intersect_full(o, d)
        hit = np.isfinite(t)
        hi = np.nonzero(hit)[0]
        p = o[hi] + t[hi, None] * d[hi]
        view = -d[hi]
        nf = np.where((_dot(nrm[hi], view) >= 0)[:, None], nrm[hi], -nrm[hi])
        normal = np.zeros((len(o), 3))
        normal[hi] = nf
        albedo = np.zeros((len(o), 3))
        od = tracer.column(PhongMaterial, "diffuse", lambda m: m.diffuse)[k[hi]]
        albedo[hi] = tracer.kd * tracer.textured(k[hi], p, part[hi], od.copy())
        m = len(pix)
        out["alpha"][pix] = hit.reshape(m, s).mean(axis=1)
        out["normal"][pix] = normal.reshape(m, s, 3).mean(axis=1)
        out["albedo"][pix] = albedo.reshape(m, s, 3).mean(axis=1)
        first = np.arange(m) * s  # sample 0 of each pixel
        f_hit = hit[first]
        out["depth"][pix] = np.where(f_hit, t[first], np.inf)
        pos = np.zeros((m, 3))
        pos[f_hit] = o[first][f_hit] + t[first][f_hit, None] * d[first][f_hit]
        out["position"][pix] = pos
        out["object_id"][pix] = np.where(f_hit, k[first], -1)
        if len(mat_of):
            out["material_id"][pix] = np.where(f_hit, mat_of[np.maximum(k[first], 0)], -1)
    return {
        name: a.reshape((h, w) + a.shape[1:]) if a.ndim == 2 else a.reshape(h, w)
        for name, a in out.items()
    }
