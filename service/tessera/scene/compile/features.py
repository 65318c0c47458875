"""What a kernel variant is specialised for, and the settings that trade time for error."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class KernelFeatures:
    """The coarse feature set a kernel variant is specialised for (one -D flag each)."""

    has_sphere: bool = True
    has_box: bool = True
    has_cylinder: bool = True
    has_cone: bool = True
    has_plane: bool = True
    has_mesh: bool = True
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
    thin_lens: bool = True  # camera.aperture > 0 (tested at run time: lens_radius > 0)
    course_transmission: bool = True  # image.transmission "course" (tested at run time)

    def defines(self) -> dict[str, int]:
        return {f"TESSERA_{f.name.upper()}": int(getattr(self, f.name)) for f in fields(self)}

    def compiled(self) -> list[str]:
        out = [f.name for f in fields(self) if isinstance(getattr(self, f.name), bool) and getattr(self, f.name)]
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
