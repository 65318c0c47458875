"""What a kernel variant is specialised for, and the settings that trade time for error."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, make_dataclass

from ...lights import LIGHTS
from ...materials import MATERIALS
from ...shapes import SHAPES
from ..bvh import DEFAULT_WIDTH


class _FeatureMethods:
    """The coarse feature set a kernel variant is specialised for (one -D flag each): a
    ``has_<shape>`` per shape of the registry (tessera/shapes/, in its order), a
    ``has_<kind>`` per light kind (tessera/lights/), a ``has_<model>`` per material model
    (tessera/materials/), then the effects below."""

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
    def everything(
        cls,
        *,
        clamp_bounces: bool = False,
        double: bool = False,
        bvh_width: int = DEFAULT_WIDTH,
        ray_lanes: int = -1,
        passes: bool = False,
    ) -> KernelFeatures:
        """The all-features ("generic") variant: every shape, light and effect compiled in,
        depth bounded by 16 and tested at run time. It renders any scene with the same
        ``clamp_bounces``, precision and ``passes``, bit for bit as the specialised variant
        does (the code it adds is skipped or adds exact zeros)."""
        return cls(
            max_depth=16,
            clamp_bounces=clamp_bounces,
            double=double,
            bvh_width=bvh_width,
            ray_lanes=ray_lanes,
            passes=passes,
        )

    def generic(self) -> KernelFeatures:
        """The all-features variant that can stand in for this one."""
        return KernelFeatures.everything(
            clamp_bounces=self.clamp_bounces,
            double=self.double,
            bvh_width=self.bvh_width,
            ray_lanes=self.ray_lanes,
            passes=self.passes,
        )


# Shapes, light kinds and material models from their registries, then the rest; all default to on (the all-features variant).
_FIELDS = (
    [(s.flag, bool, field(default=True)) for s in SHAPES]
    + [(k.flag, bool, field(default=True)) for k in LIGHTS]
    + [(m.flag, bool, field(default=True)) for m in MATERIALS]
    + [
        ("shadows", bool, field(default=True)),
        ("reflection", bool, field(default=True)),
        ("refraction", bool, field(default=True)),
        ("max_depth", int, field(default=16)),
        ("supersample", bool, field(default=True)),
        ("use_bvh", bool, field(default=True)),
        ("bvh_width", int, field(default=DEFAULT_WIDTH)),  # BVH node width: 2, 4 or 8
        # wide walks with at most this many active lanes go per ray; -1: by device type
        ("ray_lanes", int, field(default=-1)),
        ("clamp_bounces", bool, field(default=False)),
        ("textures", bool, field(default=True)),
        ("transforms", bool, field(default=True)),
        ("specular", bool, field(default=True)),
        ("double", bool, field(default=False)),
        (
            "thin_lens",
            bool,
            field(default=True),
        ),  # camera.aperture > 0 (tested at run time: lens_radius > 0)
        (
            "course_transmission",
            bool,
            field(default=True),
        ),  # image.transmission "course" (tested at run time)
        # image.passes beyond colour: the first-hit passes buffer (kernels/entry/passes.cl);
        # off by default, so the all-features variant of a colour-only scene is unchanged.
        ("passes", bool, field(default=False)),
    ]
)
KernelFeatures = make_dataclass("KernelFeatures", _FIELDS, bases=(_FeatureMethods,), frozen=True)
KernelFeatures.__module__ = __name__  # picklable (Ray ships it to workers)
KernelFeatures.__doc__ = _FeatureMethods.__doc__


@dataclass(frozen=True)
class RenderOptions:
    """Settings that trade time for error, and overrides of the scene's image settings."""

    samples: int | None = None  # override image.samples
    max_depth: int | None = None  # override image.max_depth
    weight_cutoff: float | str = "auto"  # "auto": cannot change the 8-bit result; 0: off
    use_bvh: bool | None = None  # None: when the scene has >= BVH_MIN_OBJECTS bounded objects
    # BVH node width (2, 4 or 8); None: by the largest tree's size (scene/bvh.py, auto_width)
    bvh_width: int | None = None
    ray_lanes: int = -1  # per-ray traversal at <= this many active lanes; -1: by device type
    specialize: bool = True  # False: the all-features kernel
    double: bool = False  # float64 kernels (cl_khr_fp64)
    adaptive: bool = True  # honour image.adaptive
