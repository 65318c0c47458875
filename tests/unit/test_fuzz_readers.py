"""Fuzzing the file readers: mesh files (OBJ, PLY ASCII and binary) and texture images
(EXR, PNG, TIFF) mutated from small valid files, with a fixed seed and a bounded count
(a few seconds in all). Every input is either read (then the result is checked to be a
consistent mesh or image) or refused with the product's own error (``SceneError`` or
``LimitError``, which the API answers 422); any other exception, a header count turned
into an allocation, or a hang is a failure.

Mutations: a byte changed (mostly in the header, where the counts and types are), bytes
cut off, inserted or removed, a number token replaced by a hostile one (20 digits, past
the type's range, negative, fractional, NaN, infinite, 10^10), a line repeated or
dropped. ``TESSERA_FUZZ_CASES`` raises the count per format for a longer local run.
"""

from __future__ import annotations

import os
import random
import re
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from tessera.errors import LimitError, SceneError
from tessera.scene.meshio import MeshData, load_mesh_file
from tessera.scene.textures import TextureBudget, decode_image_bytes, read_texture_file

CASES = int(os.environ.get("TESSERA_FUZZ_CASES", "150"))
SEED = 27

HOSTILE_NUMBERS = [
    "12345678901234567890",
    "-12345678901234567890",
    "700000000",
    "10000000000",
    "4294967296",
    "256",
    "300",
    "-1",
    "0",
    "3.5",
    "1e999",
    "nan",
    "-inf",
    "",
    "x",
]


# ---------------------------------------------------------------------------- inputs


def _obj() -> bytes:
    lines = ["# a quad and a triangle with texture coordinates and normals"]
    lines += ["v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0", "v 0.5 0.5 1"]
    lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "vn 0 0 1", "vn 0 1 0"]
    lines += ["f 1/1/1 2/2/1 3/3/1 4/4/1", "f 1//2 2//2 5//2", "f -3 -2 -1", "f 1 2 3"]
    return ("\n".join(lines) + "\n").encode()


_VERTS = [(0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 1.0, 0.0), (1.0, 1.0, 0.0, 1.0, 1.0)]
_VERTS += [(0.0, 1.0, 0.5, 0.0, 1.0)]
_FACES = [(0, 1, 2), (0, 2, 3), (0, 1, 2, 3)]


def _ply_head(fmt: str) -> str:
    return (
        f"ply\nformat {fmt} 1.0\ncomment fuzz base\nelement vertex {len(_VERTS)}\n"
        "property float x\nproperty float y\nproperty float z\nproperty float u\n"
        f"property float v\nelement face {len(_FACES)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )


def _ply_ascii() -> bytes:
    body = "".join(" ".join(f"{x:g}" for x in v) + "\n" for v in _VERTS)
    body += "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in _FACES)
    return (_ply_head("ascii") + body).encode()


def _ply_binary() -> bytes:
    out = _ply_head("binary_little_endian").encode()
    out += b"".join(struct.pack("<5f", *v) for v in _VERTS)
    out += b"".join(struct.pack(f"<B{len(f)}i", len(f), *f) for f in _FACES)
    return out


def _image(path: Path, ext: str, **attrs: object) -> bytes:
    px = np.random.default_rng(0).random((6, 8, 3)).astype(np.float32)
    fn = str(path / f"base{ext}")
    out = oiio.ImageOutput.create(fn)
    spec = oiio.ImageSpec(8, 6, 3, oiio.HALF if ext == ".exr" else oiio.UINT8)
    for k, v in attrs.items():
        spec.attribute(k, v)
    assert out.open(fn, spec) and out.write_image(px) and out.close()
    return Path(fn).read_bytes()


# ---------------------------------------------------------------------------- mutations


def _mutate(base: bytes, rng: random.Random, text: bool) -> bytes:
    b = bytearray(base)
    head = base.find(b"end_header")
    head = head + 11 if head > 0 else min(len(base), 400)
    kind = rng.choice(["byte", "byte", "cut", "insert", "delete", "number", "number", "line"])
    if kind == "number" and text:
        nums = list(re.finditer(rb"-?\d+(?:\.\d+)?", base))
        m = rng.choice(nums)
        new = rng.choice(HOSTILE_NUMBERS).encode()
        return base[: m.start()] + new + base[m.end() :]
    if kind == "line" and text:
        lines = base.split(b"\n")
        i = rng.randrange(len(lines))
        if rng.random() < 0.5:
            lines.insert(i, lines[i])
        else:
            del lines[i]
        return b"\n".join(lines)
    at = rng.randrange(head if rng.random() < 0.7 else len(b))
    if kind == "cut":
        return bytes(b[:at])
    if kind == "insert":
        return bytes(b[:at] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 8))) + b[at:])
    if kind == "delete":
        return bytes(b[:at] + b[at + rng.randint(1, 8) :])
    b[at] = rng.randrange(256)
    return bytes(b)


def _fuzz(
    base: bytes, text: bool, read: Callable[[bytes], object], check: Callable[[object], None]
) -> tuple[int, int]:
    """(read, refused) over CASES mutations of ``base``; any other exception fails the
    test naming the case (its seed and index reproduce it)."""
    rng = random.Random(f"{SEED}:{base[:16]!r}")
    read_n = refused = 0
    for i in range(CASES):
        data = _mutate(base, rng, text)
        try:
            got = read(data)
        except (SceneError, LimitError) as e:
            assert e.errors and all(x.message for x in e.errors), e
            # the readers' last resort (an exception their checks missed) is a bug too
            assert not re.search(r"readable (OBJ|PLY) file \(\w+\)", str(e)), (i, str(e), data)
            refused += 1
            continue
        except Exception as e:  # noqa: BLE001 - what this test is for
            pytest.fail(f"case {i}: {type(e).__name__}: {e}\ninput: {data[:600]!r}")
        check(got)
        read_n += 1
    return read_n, refused


# ---------------------------------------------------------------------------- meshes


def _check_mesh(m: object) -> None:
    assert isinstance(m, MeshData)
    assert m.vertices.ndim == 2 and m.vertices.shape[1] == 3
    assert np.isfinite(m.vertices).all()
    assert m.faces.ndim == 2 and m.faces.shape[1] == 3 and len(m.faces) >= 1
    assert m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
    for extra, k in ((m.normals, 3), (m.uvs, 2)):
        assert extra is None or extra.shape == (len(m.vertices), k)


@pytest.mark.parametrize(
    ("name", "make", "text"),
    [("m.obj", _obj, True), ("m.ply", _ply_ascii, True), ("m.ply", _ply_binary, False)],
    ids=["obj", "ply-ascii", "ply-binary"],
)
def test_mutated_mesh_files_are_read_or_refused(tmp_path, name, make, text):
    p = tmp_path / name

    def read(data: bytes) -> object:
        p.write_bytes(data)
        return load_mesh_file(p, "objects[0].file")

    base = make()
    _check_mesh(read(base))  # the base itself is valid
    got, refused = _fuzz(base, text, read, _check_mesh)
    print(f"[fuzz] {name}: {got} read, {refused} refused")
    assert refused > CASES // 10  # the mutations do reach the checks


# ---------------------------------------------------------------------------- images


def _check_image(px: object) -> None:
    assert isinstance(px, np.ndarray) and px.dtype == np.float32
    assert px.ndim == 3 and px.shape[2] == 3 and px.shape[0] >= 1 and px.shape[1] >= 1


@pytest.mark.parametrize(
    ("ext", "attrs"),
    [
        (".exr", {}),
        (".exr", {"compression": "piz"}),
        (".png", {}),
        (".tif", {}),
        (".tif", {"compression": "none"}),
    ],
    ids=["exr-zip", "exr-piz", "png", "tiff-zip", "tiff-none"],
)
def test_mutated_images_are_read_or_refused(tmp_path, ext, attrs):
    base = _image(tmp_path, ext, **attrs)
    budget = TextureBudget(per_texture=64 << 20)
    p = tmp_path / f"t{ext}"

    def from_file(data: bytes) -> object:
        p.write_bytes(data)
        return read_texture_file(p, "textures.t.path", budget)

    _check_image(decode_image_bytes(base, "textures.t.data"))
    got, refused = _fuzz(
        base, False, lambda d: decode_image_bytes(d, "textures.t.data"), _check_image
    )
    print(f"[fuzz] {ext} {attrs}: {got} read, {refused} refused (embedded)")
    _fuzz(base, False, from_file, _check_image)
    assert refused > 0


def test_corrupt_exr_header_names_the_texture(tmp_path):
    """One byte of an EXR header changed so that an attribute name is not UTF-8: the
    decoder's error text cannot be decoded; the texture is refused by its JSON path."""
    base = bytearray(_image(tmp_path, ".exr"))
    at = base.index(b"chlist\x00") + 6  # the NUL ending a type name
    base[at] = 0xAA
    with pytest.raises(SceneError) as ei:
        decode_image_bytes(bytes(base), "textures.wood.data")
    (err,) = ei.value.errors
    assert err.path == "textures.wood.data"
    assert "embedded EXR image" in err.message and "corrupt" in err.message, err.message


def test_header_claiming_more_than_its_bytes_is_refused_before_decoding(tmp_path):
    """A PNG whose header says 4000 x 4000 texels but carries 8 x 6 worth of data."""
    png = bytearray(_image(tmp_path, ".png"))
    import zlib

    ihdr = png.index(b"IHDR")
    png[ihdr + 4 : ihdr + 12] = struct.pack(">II", 4000, 4000)
    crc = zlib.crc32(bytes(png[ihdr : ihdr + 17])) & 0xFFFFFFFF
    png[ihdr + 17 : ihdr + 21] = struct.pack(">I", crc)
    with pytest.raises(SceneError) as ei:
        decode_image_bytes(bytes(png), "textures.big.data")
    msg = ei.value.errors[0].message
    assert "4000 x 4000" in msg and "more than its" in msg, msg
