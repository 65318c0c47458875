"""The one table of the file formats Tessera reads and writes, by kind: ``scenes`` (the
scene document), ``meshes`` (a mesh object's ``file``), ``textures`` (a texture's ``data``
or ``path``) and ``images`` (what a render gives back: ``?format=``, a job's ``format``,
``tessera render --format``). ``GET /v1/formats`` serves it.

The image rows are ``tessera.imageio.FORMATS`` (the writer's own table, which also holds
how pixels are stored); the others are the readers' choices, kept here beside the code
that makes them (``scene/parse.py`` and ``formats/cs1230``, ``formats/pov.py``,
``scene/meshio.load_mesh_file``, ``scene/textures``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..imageio import FORMATS as IMAGE_FORMATS

KINDS = ("scenes", "meshes", "textures", "images")


@dataclass(frozen=True)
class FileFormat:
    """One file format of one kind."""

    name: str  # the format's short name (for images: the ``?format=`` value)
    extensions: tuple[str, ...]  # file extensions, with the dot; the first is canonical
    media_type: str | None  # Content-Type, where there is one
    reads: bool  # Tessera accepts it as input
    writes: bool  # Tessera produces it
    description: str


SCENES: tuple[FileFormat, ...] = (
    FileFormat(
        "tessera",
        (".json",),
        "application/json",
        True,
        True,
        "Tessera scene JSON (docs/scene-format.md): POST /v1/render, jobs, the CLI",
    ),
    FileFormat(
        "cs1230",
        (".json",),
        "application/json",
        True,
        False,
        "Brown CSCI 1230 scenefile JSON (globalData/cameraData), converted on read; "
        "tessera convert writes it as Tessera JSON",
    ),
    FileFormat(
        "pov",
        (".pov",),
        None,
        False,
        True,
        "POV-Ray 3.7 scene description language: tessera export --pov",
    ),
)

MESHES: tuple[FileFormat, ...] = (
    FileFormat(
        "gltf",
        (".glb", ".gltf"),
        "model/gltf-binary",
        True,
        False,
        "glTF 2.0, binary or JSON + .bin + images: the default scene's mesh primitives, their "
        "node transforms and materials (docs/scene-format-notes.md)",
    ),
    FileFormat(
        "obj",
        (".obj",),
        "model/obj",
        True,
        False,
        "Wavefront OBJ (v, vt, vn, f), with its mtllib/usemtl materials",
    ),
    FileFormat(
        "ply",
        (".ply",),
        None,
        True,
        False,
        "PLY, ASCII or binary; also recognised by its header",
    ),
)

TEXTURES: tuple[FileFormat, ...] = (
    FileFormat("png", (".png",), "image/png", True, False, "PNG"),
    FileFormat("jpeg", (".jpg", ".jpeg"), "image/jpeg", True, False, "JPEG"),
    FileFormat("tiff", (".tiff", ".tif"), "image/tiff", True, False, "TIFF"),
    FileFormat("exr", (".exr",), "image/x-exr", True, False, "OpenEXR, half or float"),
)

IMAGES: tuple[FileFormat, ...] = tuple(
    FileFormat(f.name, (f.extension,), f.media_type, False, True, f.description)
    for f in IMAGE_FORMATS.values()
)

TABLE: dict[str, tuple[FileFormat, ...]] = {
    "scenes": SCENES,
    "meshes": MESHES,
    "textures": TEXTURES,
    "images": IMAGES,
}
"""Every format, by kind (``KINDS``), each kind in the order to offer its formats."""

__all__ = ["IMAGES", "KINDS", "MESHES", "SCENES", "TABLE", "TEXTURES", "FileFormat"]
