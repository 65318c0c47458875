"""Small glTF 2.0 files for the tests, written byte by byte here (JSON + one BIN buffer,
packed as GLB or as .gltf + .bin), so a test states exactly what the file holds and can
break one rule at a time; independent of the reader under test (pygltflib)."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np

FLOAT, UBYTE, USHORT, UINT, BYTE, SHORT = 5126, 5121, 5123, 5125, 5120, 5122
_NP = {FLOAT: "<f4", UBYTE: "<u1", USHORT: "<u2", UINT: "<u4", BYTE: "<i1", SHORT: "<i2"}
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}


def png(pixels: np.ndarray) -> bytes:
    """A PNG of uint8 (h, w, 3 or 4) pixels (zlib, filter 0): an independent encoder."""
    h, w, c = pixels.shape
    raw = b"".join(b"\0" + pixels[y].astype(np.uint8).tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6 if c == 4 else 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


class Builder:
    """Accumulates buffer views and accessors in one buffer; ``doc`` is the JSON."""

    def __init__(self) -> None:
        self.bin = bytearray()
        self.doc: dict = {
            "asset": {"version": "2.0"},
            "scene": 0,
            "scenes": [{"nodes": []}],
            "nodes": [],
            "meshes": [],
            "accessors": [],
            "bufferViews": [],
            "buffers": [],
        }

    def view(self, data: bytes) -> int:
        while len(self.bin) % 4:
            self.bin.append(0)
        self.doc["bufferViews"].append(
            {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        )
        self.bin += data
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, values, component: int = FLOAT, normalized: bool = False) -> int:
        a = np.asarray(values)
        width = 1 if a.ndim == 1 else a.shape[1]
        v = self.view(a.astype(_NP[component]).tobytes())
        acc = {
            "bufferView": v,
            "componentType": component,
            "count": int(len(a)),
            "type": _TYPE[width],
        }
        if normalized:
            acc["normalized"] = True
        if component == FLOAT and width == 3:
            acc["min"] = a.min(axis=0).tolist()
            acc["max"] = a.max(axis=0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def mesh(
        self,
        vertices,
        faces=None,
        *,
        normals=None,
        uvs=None,
        material: int | None = None,
        mode: int | None = None,
    ) -> int:
        attrs = {"POSITION": self.accessor(vertices)}
        if normals is not None:
            attrs["NORMAL"] = self.accessor(normals)
        if uvs is not None:
            attrs["TEXCOORD_0"] = self.accessor(uvs)
        prim: dict = {"attributes": attrs}
        if faces is not None:
            prim["indices"] = self.accessor(np.asarray(faces).reshape(-1), USHORT)
        if material is not None:
            prim["material"] = material
        if mode is not None:
            prim["mode"] = mode
        self.doc["meshes"].append({"primitives": [prim]})
        return len(self.doc["meshes"]) - 1

    def node(self, root: bool = True, **kw) -> int:
        self.doc["nodes"].append(kw)
        i = len(self.doc["nodes"]) - 1
        if root:
            self.doc["scenes"][0]["nodes"].append(i)
        return i

    def material(self, **kw) -> int:
        self.doc.setdefault("materials", []).append(kw)
        return len(self.doc["materials"]) - 1

    def image_texture(self, data: bytes, sampler: dict | None = None) -> int:
        """An embedded image (bufferView) and a texture using it; the texture's index."""
        self.doc.setdefault("images", []).append(
            {"bufferView": self.view(data), "mimeType": "image/png"}
        )
        tex = {"source": len(self.doc["images"]) - 1}
        if sampler is not None:
            self.doc.setdefault("samplers", []).append(sampler)
            tex["sampler"] = len(self.doc["samplers"]) - 1
        self.doc.setdefault("textures", []).append(tex)
        return len(self.doc["textures"]) - 1

    def glb(self, path: Path) -> Path:
        while len(self.bin) % 4:
            self.bin.append(0)
        doc = dict(self.doc)
        doc["buffers"] = [{"byteLength": len(self.bin)}]
        js = json.dumps(doc).encode()
        js += b" " * (-len(js) % 4)
        body = (
            struct.pack("<I4s", len(js), b"JSON")
            + js
            + struct.pack("<I4s", len(self.bin), b"BIN\0")
        )
        data = struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body + bytes(self.bin)
        path.write_bytes(data)
        return path

    def gltf(self, path: Path, bin_uri: str | None = None) -> Path:
        """``path`` (.gltf) with its buffer in ``bin_uri`` (default: beside it)."""
        uri = bin_uri or path.with_suffix(".bin").name
        doc = dict(self.doc)
        doc["buffers"] = [{"byteLength": len(self.bin), "uri": uri}]
        if bin_uri is None:
            path.with_suffix(".bin").write_bytes(bytes(self.bin))
        path.write_text(json.dumps(doc))
        return path


def quad(z: float = 0.0, size: float = 1.0):
    """A square in the xy plane facing +z: vertices, faces, normals, uvs (glTF's v down)."""
    s = size
    v = np.array([[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float64)
    return v, f, n, uv


def cube(size: float = 0.5):
    """A closed cube centred at the origin (12 triangles, outward winding)."""
    s = size
    v = np.array([[x, y, z] for x in (-s, s) for y in (-s, s) for z in (-s, s)], dtype=np.float64)
    f = np.array(
        [
            [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # -x, +x
            [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # -y, +y
            [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # -z, +z
        ]
    )  # fmt: skip
    return v, f
