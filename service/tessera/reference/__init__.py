"""Independent float64 reference renderer for Tessera scenes (vectorised NumPy).

The ground truth against which the OpenCL kernels are tested: it follows
docs/scene-format.md to the letter and shares no code with the kernels or the host
scene compiler; it shares the scene model, the one flattening
(``tessera.scene.flat.flatten``, so bulk-path scenes render like the model's) and the
shapes' and lights' registry records (their float64 ``intersect`` and ``illuminate``).

    from tessera.reference import render_reference
    img = render_reference(scene, width=320, height=240)  # float64 (H, W, 3)
    img = render_reference(scene, meshes=[mesh_data])     # triangle meshes, loaded

Also exported for analytic tests: ``intersect_shape`` (one shape in object
space), ``intersect_mesh`` and ``MeshGeometry`` (triangle meshes, :mod:`.mesh`),
``flatten_scene`` (world-space primitives with ``Primitive.intersect``),
``camera_rays``, ``trace_rays`` and the shading helpers.
"""

from ..lights._num import attenuation  # the light kinds' own float64 falloff
from ..lights.spot import spot_factor
from .mesh import MeshGeometry, intersect_mesh
from .passes import render_reference_passes
from .render import (
    SPAWN_EPS,
    Primitive,
    ReferenceTracer,
    camera_rays,
    flatten_scene,
    lens_samples,
    pattern,
    pixel_rays,
    reflect,
    refract,
    render_reference,
    sample_offsets,
    spawn_origin,
    trace_rays,
)
from .shapes import intersect_shape, intersect_shape_parts, is_closed
from .textures import sample_texture, surface_uv

__all__ = [
    "SPAWN_EPS",
    "MeshGeometry",
    "Primitive",
    "ReferenceTracer",
    "attenuation",
    "camera_rays",
    "flatten_scene",
    "intersect_mesh",
    "intersect_shape",
    "intersect_shape_parts",
    "is_closed",
    "lens_samples",
    "pattern",
    "pixel_rays",
    "reflect",
    "refract",
    "render_reference",
    "render_reference_passes",
    "sample_offsets",
    "sample_texture",
    "spawn_origin",
    "spot_factor",
    "surface_uv",
    "trace_rays",
]
