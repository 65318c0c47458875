"""Real model files (../shared/formats: glTF sample models and OBJ+MTL files from the
trimesh repository) rendered by the OpenCL engine as ``tessera render model.glb`` does
(formats/model_file.py): the silhouette agrees, to within edge pixels, with the float64
reference renderer's ray cast of the same triangles as read by an independent loader
(trimesh), and the materials show their base colours. A glTF whose mesh is used twice is
stored once in the compiled scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tessera.formats.model_file import scene_for_model
from tessera.reference import render_reference
from tessera.scene.parse import parse_scene

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "formats"
HAVE = SHARED.is_dir()
oracle = pytest.mark.oracle(HAVE, f"the real model files are not there ({SHARED} is absent)")
W, H = 96, 72
MAGENTA = (1.0, 0.0, 1.0)  # a background no model material produces


def _scene(name: str):
    s = scene_for_model(SHARED / name, width=W, height=H)
    data = s.model_dump(mode="json")
    data["image"]["background"] = list(MAGENTA)
    return parse_scene(data)


def _mask(img: np.ndarray) -> np.ndarray:
    return np.abs(img - np.asarray(MAGENTA)).max(axis=2) > 1e-3


def _grow(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= out[:, :-1].copy()
    out[:, :-1] |= out[:, 1:].copy()
    return out


def _trimesh_silhouette(name: str, scene) -> np.ndarray:
    """The reference renderer's hit mask of the file's triangles as trimesh reads them."""
    trimesh = pytest.importorskip("trimesh", reason="trimesh (the independent loader)")
    loaded = trimesh.load(SHARED / name, force="scene")
    mesh = loaded.to_geometry() if hasattr(loaded, "to_geometry") else loaded.dump(True)
    data = scene.model_dump(mode="json")
    data["objects"] = [
        {"type": "mesh", "vertices": mesh.vertices.tolist(), "faces": mesh.faces.tolist()}
    ]
    data["materials"], data["textures"] = {}, {}
    data["image"]["max_depth"] = 0
    return _mask(render_reference(parse_scene(data)))


@oracle
@pytest.mark.parametrize("name", ["BoxTextured.glb", "CesiumMilkTruck.glb", "fuze.obj", "box.obj"])
def test_silhouette_matches_an_independent_ray_cast(cl_engine, name: str) -> None:
    scene = _scene(name)
    img = cl_engine.render(scene, scene_dir=str(SHARED)).image
    ours = _mask(img)
    theirs = _trimesh_silhouette(name, scene)
    assert theirs.sum() > 0.05 * theirs.size  # the model fills a good part of the frame
    edge = _grow(theirs) & _grow(~theirs)  # pixels next to the silhouette's boundary
    off = ours ^ theirs
    print(f"{name}: {int(off.sum())} pixels differ, {int((off & ~edge).sum())} off the edge")
    assert not (off & ~edge).any()


def _object_pixels(cl_engine, name: str) -> np.ndarray:
    scene = _scene(name)
    img = cl_engine.render(scene, scene_dir=str(SHARED)).image
    return img[_mask(img)]


@oracle
def test_base_colours_show(cl_engine) -> None:
    px = _object_pixels(cl_engine, "BoxTextured.glb")  # its texture: blue sky, green hills
    r, g, b = px.T
    assert np.mean((g > r + 0.05) & (g > b)) > 0.05
    assert np.mean((b > r + 0.05) & (b > g)) > 0.05
    px = _object_pixels(cl_engine, "fuze.obj")  # its map_Kd: pink and purple
    assert np.mean(px[:, 0] > px[:, 1] + 0.1) > 0.3
    px = _object_pixels(cl_engine, "box.obj")  # two grey Kd 0.8 materials
    assert np.abs(px[:, 0] - px[:, 1]).max() < 0.02 and np.abs(px[:, 1] - px[:, 2]).max() < 0.02
    px = _object_pixels(cl_engine, "CesiumMilkTruck.glb")  # white body, dark green glass
    assert np.mean(px.min(axis=1) > 0.6) > 0.2
    assert np.mean((px[:, 1] > 1.5 * px[:, 0]) & (px.max(axis=1) < 0.3)) > 0.005


@oracle
def test_the_truck_wheels_are_one_mesh_stored_once(cl_engine) -> None:
    scene = _scene("CesiumMilkTruck.glb")
    cs = cl_engine.compile(scene, scene_dir=str(SHARED))
    assert cs.stats["triangles"] == 1744 + 56 + 288 + 768  # the wheel mesh once, drawn twice
