"""The benchmarks' generated meshes (bench.scale's torus, bench.traversal's bumpy sphere)
read back through the scene's own PLY reader: the triangle count they return, closed
surfaces, the shape each promises, and the binary layout's exact file size."""

from __future__ import annotations

import numpy as np
import pytest
from tessera.bench.scale import torus_ply
from tessera.bench.traversal import displaced_sphere_ply
from tessera.scene.meshio import load_mesh_file


def _closed(faces: np.ndarray) -> bool:
    """Every undirected edge in exactly two triangles."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool((counts == 2).all())


def _check_file(path, written: int) -> np.ndarray:
    mesh = load_mesh_file(path, "objects[0].file")
    assert len(mesh.faces) == written
    assert _closed(mesh.faces)
    header = path.read_bytes().index(b"end_header\n") + len(b"end_header\n")
    # float32 x, y, z per vertex; a uchar count and three int32 indices per face
    assert path.stat().st_size == header + 12 * len(mesh.vertices) + 13 * written
    return mesh.vertices


@pytest.mark.parametrize("triangles", [50, 400])
def test_torus(tmp_path, triangles) -> None:
    path = tmp_path / "t.ply"
    written = torus_ply(path, triangles, R=1.0, r=0.25)
    assert 0.5 * triangles <= written <= 1.5 * triangles
    v = _check_file(path, written)
    tube = (np.hypot(v[:, 0], v[:, 2]) - 1.0) ** 2 + v[:, 1] ** 2
    np.testing.assert_allclose(tube, 0.25**2, rtol=1e-5)
    np.testing.assert_allclose(v[0], [1.25, 0, 0], atol=1e-6)


@pytest.mark.parametrize("triangles", [64, 500])
def test_displaced_sphere(tmp_path, triangles) -> None:
    path = tmp_path / "s.ply"
    written = displaced_sphere_ply(path, triangles)
    assert 0.5 * triangles <= written <= 1.5 * triangles
    v = _check_file(path, written)
    np.testing.assert_array_equal(v[0], [0, 1, 0])
    np.testing.assert_array_equal(v[-1], [0, -1, 0])
    radius = np.linalg.norm(v, axis=1)
    assert radius.min() >= 1 - 0.11 - 1e-6 and radius.max() <= 1 + 0.11 + 1e-6  # 1 +- (0.08 + 0.03)
