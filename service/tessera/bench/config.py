"""What ``tessera bench`` runs: the scene set, the sweep of settings that trade time for
error (:class:`Point`, :func:`sweep_points`), the quick and full presets, and the scenes at
the size the bench renders them."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..scene import Scene
from ..scene.compile import BVH_MIN_OBJECTS, RenderOptions

SAMPLES = (1, 4, 9, 16)
QUICK_SAMPLES = (1, 4)
ADAPTIVE_THRESHOLDS = (0.1, 0.03, 0.01)
ADAPTIVE_MAX_SAMPLES = 16
TILE_SIZES = (16, 32, 64, 128, 256)
DEFAULT_TILE = 64
GROUPS = (
    "base",
    "samples",
    "adaptive",
    "depth",
    "cutoff",
    "precision",
    "tile",
    "specialize",
    "bvh",
)
"""Sweep groups, in table order; ``base`` is the scene's own settings."""


@dataclass(frozen=True)
class SceneSpec:
    """One bench scene: an example name, the sweep groups run on it (full and quick)."""

    name: str
    groups: tuple[str, ...]
    quick_groups: tuple[str, ...] = ()
    size_scale: float = 1.0  # sweep size relative to the configured size (heavy scenes)
    truth_samples: int | None = None  # None: the configuration's


SCENES: tuple[SceneSpec, ...] = (
    SceneSpec("showcase", GROUPS, ("base", "samples", "specialize")),
    SceneSpec("bench", GROUPS, ("base", "cutoff")),
    SceneSpec("many", ("base", "samples", "tile", "specialize", "bvh"), (), 0.5, 16),
    SceneSpec("glass_tir", ("base", "samples", "depth", "cutoff", "precision"), (), 0.5, 16),
    SceneSpec("far", ("base", "samples", "precision"), ("base",)),
    SceneSpec("tiny", ("base", "samples", "precision"), ()),
    SceneSpec("huge", ("base", "samples", "precision"), ()),
    SceneSpec("thin", ("base", "samples", "adaptive", "precision", "cutoff")),
)
"""The shipped scene set (examples of :mod:`tessera.examples`)."""


@dataclass(frozen=True)
class BenchConfig:
    """What to run; :meth:`quick` and :meth:`full` give the two presets."""

    out: Path
    quick: bool = False
    scenes: tuple[str, ...] | None = None  # None: every scene of SCENES
    repeat: int = 5
    width: int = 256
    height: int = 144
    truth_samples: int = 64
    speed_width: int = 1280
    speed_height: int = 720
    povray: bool = True  # when installed
    process: bool = True  # whole-process comparison (tessera render vs povray)
    compile_subprocess: bool = True  # cold/disk compile in fresh processes
    plots: bool = True
    jobs: int = 0  # reference worker processes (0: cpu count)
    speed_repeat: int = 5  # timed runs per speed-section render
    peer_repeat: int = 3  # POV-Ray runs per scene, whole-process runs
    log: Callable[[str], None] | None = None

    @classmethod
    def preset(cls, out: str | Path, *, quick: bool, **overrides: Any) -> BenchConfig:
        """The quick (CI, < 1 minute) or full preset, with ``overrides``."""
        if quick:
            base = cls(
                Path(out),
                quick=True,
                repeat=3,
                width=128,
                height=72,
                truth_samples=9,
                speed_width=320,
                speed_height=180,
                speed_repeat=2,
                peer_repeat=1,
            )
        else:
            base = cls(Path(out))
        return replace(base, **{k: v for k, v in overrides.items() if v is not None})


@dataclass(frozen=True)
class Point:
    """One sweep point: render options, tile size and image overrides."""

    group: str
    label: str
    samples: int | None = None
    max_depth: int | None = None
    adaptive: tuple[float, int] | None = None  # (threshold, max_samples)
    weight_cutoff: float | str = "auto"
    double: bool = False
    tile: int = DEFAULT_TILE
    specialize: bool = True
    use_bvh: bool | None = None

    def options(self) -> RenderOptions:
        """The engine options of this point."""
        return RenderOptions(
            samples=self.samples,
            max_depth=self.max_depth,
            weight_cutoff=self.weight_cutoff,
            use_bvh=self.use_bvh,
            specialize=self.specialize,
            double=self.double,
            adaptive=True,
        )

    def scene(self, scene: Scene) -> Scene:
        """``scene`` with this point's adaptive setting (the only one the options lack)."""
        if self.adaptive is None:
            return scene
        threshold, m = self.adaptive
        data = scene.image.model_dump()
        data["adaptive"] = {"threshold": threshold, "max_samples": m}
        return scene.model_copy(update={"image": type(scene.image).model_validate(data)})

    def exact_samples(self, scene: Scene) -> int:
        """Samples of the reference this point should match exactly."""
        if self.adaptive is not None:
            return self.adaptive[1]
        return self.samples or scene.image.samples

    def depth(self, scene: Scene) -> int:
        """The recursion depth this point renders with."""
        return scene.image.max_depth if self.max_depth is None else self.max_depth


def sweep_points(
    scene: Scene, groups: Iterable[str], *, n_bounded: int = 0, samples: Sequence[int] = SAMPLES
) -> list[Point]:
    """The points of ``groups`` for ``scene`` (``base`` always first, no duplicates)."""
    pts: list[Point] = [Point("base", "base")]
    depth = scene.image.max_depth
    base_samples = scene.image.samples
    for g in groups:
        if g == "samples":
            pts += [Point(g, f"samples={s}", samples=s) for s in samples if s != base_samples]
        elif g == "adaptive":
            pts += [
                Point(g, f"adaptive t={t:g}", adaptive=(t, ADAPTIVE_MAX_SAMPLES))
                for t in ADAPTIVE_THRESHOLDS
            ]
        elif g == "depth":
            pts += [
                Point(g, f"max_depth={d}", max_depth=d)
                for d in sorted({0, 1, 2, depth // 2})
                if d < depth
            ]
        elif g == "cutoff":
            pts.append(Point(g, "cutoff=0", weight_cutoff=0.0))
        elif g == "precision":
            pts.append(Point(g, "double", double=True))
        elif g == "tile":
            pts += [Point(g, f"tile={t}", tile=t) for t in TILE_SIZES if t != DEFAULT_TILE]
        elif g == "specialize":
            pts.append(Point(g, "all-features", specialize=False))
        elif g == "bvh":
            on_by_default = n_bounded >= BVH_MIN_OBJECTS
            pts.append(
                Point(g, "bvh=off" if on_by_default else "bvh=on", use_bvh=not on_by_default)
            )
    return pts


def chosen_specs(names: Sequence[str] | None) -> list[SceneSpec]:
    """The bench scenes named (all when None), in table order; ValueError naming the
    unknown ones."""
    if names is None:
        return list(SCENES)
    unknown = set(names) - {s.name for s in SCENES}
    if unknown:
        raise ValueError(
            f"unknown bench scene(s) {sorted(unknown)}: choose from "
            f"{', '.join(s.name for s in SCENES)}"
        )
    return [s for s in SCENES if s.name in names]


def sized_scene(
    scene: Scene,
    width: int,
    height: int,
    *,
    samples: int | None = None,
    max_depth: int | None = None,
) -> Scene:
    """``scene`` at ``width`` x ``height`` (and ``samples``, ``max_depth`` where given)."""
    upd: dict[str, Any] = {"width": width, "height": height}
    if samples is not None:
        upd["samples"] = samples
    if max_depth is not None:
        upd["max_depth"] = max_depth
    return scene.model_copy(update={"image": scene.image.model_copy(update=upd)})


def example_scene(name: str) -> tuple[Scene, str | None]:
    """The shipped example ``name`` and its folder (where its assets are)."""
    from ..examples import example_path, load_example

    return load_example(name), str(example_path(name).parent)
