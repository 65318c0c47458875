"""The memory budget: a limit that follows the compiled size, known before compiling."""

from __future__ import annotations

import numpy as np
import pytest
from tessera.bench.scale import sphere_grid
from tessera.engine import compile_with_assets
from tessera.scene.compile.budget import SceneTooLarge, estimate_bytes
from tessera.scene.parse import parse_scene


def _mesh_scene(n_tri_side: int, copies: int) -> dict:
    k = n_tri_side
    xs, ys = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    v = np.stack([xs.ravel() / k, ys.ravel() / k, np.zeros(xs.size)], axis=1)
    i = np.arange(k)[:, None] * (k + 1) + np.arange(k)[None, :]
    f = np.concatenate(
        [
            np.stack([i, i + k + 1, i + 1], -1).reshape(-1, 3),
            np.stack([i + 1, i + k + 1, i + k + 2], -1).reshape(-1, 3),
        ]
    )
    mesh = {"type": "mesh", "vertices": v.tolist(), "faces": f.tolist()}
    objs = [dict(mesh, transform=[{"translate": [c, 0, 0]}]) for c in range(copies)]
    return {"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "objects": objs}


@pytest.mark.parametrize("n", [2000, 20000])
def test_estimate_follows_the_compiled_size(n: int) -> None:
    scene = parse_scene(sphere_grid(n))
    cs = compile_with_assets(scene)
    est = estimate_bytes(n + 1)
    print(f"{n} spheres: estimate {est / 2**20:.2f} MiB, compiled {cs.nbytes() / 2**20:.2f} MiB")
    assert 0.8 * cs.nbytes() <= est <= 1.5 * cs.nbytes()


def test_estimate_counts_a_shared_mesh_once() -> None:
    scene = parse_scene(_mesh_scene(40, 10))  # 3200 triangles, 10 instances
    cs = compile_with_assets(scene)
    est = estimate_bytes(10, 3200)
    print(f"mesh: estimate {est / 2**10:.0f} KiB, compiled {cs.nbytes() / 2**10:.0f} KiB")
    assert cs.stats["triangles"] == 3200
    assert 0.8 * cs.nbytes() <= est <= 1.5 * cs.nbytes()


def test_a_scene_over_the_budget_is_refused_naming_the_estimate() -> None:
    scene = parse_scene(sphere_grid(5000))
    with pytest.raises(SceneTooLarge) as e:
        compile_with_assets(scene, max_scene_bytes=100_000)
    (err,) = e.value.errors
    assert err.path == "objects" and "KiB" in err.message and "budget" in err.message
    compile_with_assets(scene, max_scene_bytes=None)  # no budget: compiles


def test_mesh_triangles_count_against_the_budget() -> None:
    scene = parse_scene(_mesh_scene(60, 2))  # 7200 triangles
    with pytest.raises(SceneTooLarge):
        compile_with_assets(scene, max_scene_bytes=estimate_bytes(2, 1000))
