"""The PNG writer of imageio.encode_png against OpenImageIO's own PNG writer and Pillow.

encode_png assembles the file itself (row bands deflated on several threads, joined into
one zlib stream); these tests hold it to the file OpenImageIO writes for the same image:
every chunk but IDAT byte for byte, the decoded pixels equal through OpenImageIO, Pillow
and plain zlib, for one band and for many.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib

import numpy as np
import pytest
from tessera import imageio


def chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, out = 8, []
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n : pos + 12 + n])
        assert crc == zlib.crc32(kind + body), kind
        out.append((kind, body))
        pos += 12 + n
    assert pos == len(data)
    return out


def oiio_png(image: np.ndarray, encoding: str, metadata) -> bytes:
    """The PNG OpenImageIO's writer makes (the path encode_image took before encode_png)."""
    fd, tmp = tempfile.mkstemp(suffix=".png")
    os.close(fd)
    try:
        imageio._write_file(tmp, image, imageio.FORMATS["png"], encoding, metadata)
        with open(tmp, "rb") as fh:
            return fh.read()
    finally:
        os.unlink(tmp)


def radiance(shape, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.random(shape, dtype=np.float32) * np.float32(1.3)
    img.flat[: min(img.size, 7)] = [np.nan, np.inf, -np.inf, -0.0, -1.0, 0.0031308, 1.0][
        : min(img.size, 7)
    ]
    # runs of equal values, as a rendered background has
    img[: shape[0] // 3] = img.flat[11 % img.size]
    return img


META = {
    "tessera_version": "0.1.0",
    "render_seconds": 0.0123,
    "rays": 921600,
    "features": ["sphere", "shadows"],
    "compile_cache": "memory",
    "refined": True,
    "scene": "sc\u00e8ne \u20ac.json",
    "nested": {"a": [1, 2.5]},
}


@pytest.mark.parametrize("encoding", ["srgb", "linear"])
@pytest.mark.parametrize(
    "shape,threads",
    [((1, 1, 3), 1), ((64, 64, 3), 1), ((7, 5), 2), ((300, 301, 1), 3), ((720, 1280, 3), 4)],
)
def test_same_file_as_openimageio_but_idat(shape, threads, encoding):
    img = radiance(shape)
    ours = imageio.encode_png(img, encoding=encoding, metadata=META, threads=threads)
    theirs = oiio_png(img, encoding, META)
    a, b = chunks(ours), chunks(theirs)
    assert [c for c in a if c[0] != b"IDAT"] == [c for c in b if c[0] != b"IDAT"]
    # same pixels: OpenImageIO reads both the same, and the codes are linear_to_u8's
    assert np.array_equal(imageio.read_image(ours), imageio.read_image(theirs))
    raw = zlib.decompress(b"".join(body for kind, body in a if kind == b"IDAT"))
    h, w = shape[:2]
    c = shape[2] if len(shape) == 3 else 1
    rows = np.frombuffer(raw, np.uint8).reshape(h, 1 + w * c)
    assert not rows[:, 0].any()  # filter NONE on every row
    assert np.array_equal(
        rows[:, 1:].reshape(h, w, c), imageio.linear_to_u8(img, encoding).reshape(h, w, c)
    )
    assert imageio.read_metadata(ours) == imageio.read_metadata(theirs)


def test_pillow_decodes_the_same_codes():
    Image = pytest.importorskip("PIL.Image")
    import io

    img = radiance((200, 333, 3), seed=3)
    for threads in (1, 2, 5):
        data = imageio.encode_png(img, threads=threads)
        assert np.array_equal(np.asarray(Image.open(io.BytesIO(data))), imageio.linear_to_u8(img))


def test_bands_many_and_one_give_the_same_pixels(monkeypatch):
    img = radiance((97, 211, 3), seed=5)
    monkeypatch.setattr(imageio, "PNG_BAND_PIXELS", 64)  # one band per row or so
    many = imageio.encode_png(img, threads=3)
    assert sum(1 for k, _ in chunks(many) if k == b"IDAT") == 97
    one = imageio.encode_png(img, threads=1)
    assert sum(1 for k, _ in chunks(one) if k == b"IDAT") == 1
    assert np.array_equal(imageio.read_image(many), imageio.read_image(one))


def test_adler32_combine_is_zlibs():
    rng = np.random.default_rng(2)
    for _ in range(50):
        a = rng.integers(0, 256, rng.integers(0, 5000), dtype=np.uint8).tobytes()
        b = rng.integers(0, 256, rng.integers(0, 70000), dtype=np.uint8).tobytes()
        combined = imageio._adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b))
        assert combined == zlib.adler32(a + b)


def test_encode_image_and_write_image_use_it(tmp_path):
    img = radiance((16, 24, 3))
    data = imageio.encode_image(img, "png", metadata={"k": 1})
    assert data == imageio.encode_png(img, metadata={"k": 1})
    path = tmp_path / "x.png"
    imageio.write_image(path, img, metadata={"k": 1})
    assert path.read_bytes() == data


def test_rgba_still_goes_through_openimageio():
    img = radiance((8, 8, 4))
    img[..., 3] = 0.5
    assert np.array_equal(
        imageio.read_image(imageio.encode_image(img, "png")),
        imageio.read_image(oiio_png(img, "srgb", None)),
    )
    with pytest.raises(ValueError, match="RGBA"):
        imageio.encode_png(img)


def test_bad_metadata_key_refused():
    with pytest.raises(ValueError, match="identifier"):
        imageio.encode_png(radiance((2, 2, 3)), metadata={"bad key": 1})
