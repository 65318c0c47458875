"""tessera.imageio: every format round-trips through OpenImageIO, 8-bit codes follow the
sRGB formula of docs/scene-format.md exactly, metadata reads back, bad input is rejected.

The oracle for 8-bit codes is the formula written out again here in float64 (not the
module's table): v = 12.92 x below 0.0031308, else 1.055 x^(1/2.4) - 0.055, on x
clamped to [0, 1], then code = floor(255 v + 0.5), on the float32 value of x.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from tessera import __version__
from tessera import imageio as tio


def srgb_codes(x: np.ndarray, encoding: str = "srgb") -> np.ndarray:
    """Independent oracle: 8-bit codes of float32 radiance (NaN -> 0)."""
    x = np.asarray(x, dtype=np.float32).astype(np.float64)
    x = np.where(np.isnan(x), 0.0, x)
    x = np.clip(x, 0.0, 1.0)
    if encoding == "srgb":
        v = np.where(x < 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    else:
        v = x
    return np.floor(v * 255.0 + 0.5).astype(np.int64)


def hard_values() -> np.ndarray:
    """Values where an 8-bit encoder goes wrong: ends, the curve's knee, every code boundary."""
    v = [0.0, -0.0, -1.0, 1.0, 2.0, 1e-45, 1e-30, np.inf, -np.inf, np.nan, 0.0031308, 0.5, 0.999999]
    knee = np.float32(0.0031308)
    v += [np.nextafter(knee, np.float32(0)), np.nextafter(knee, np.float32(1))]
    # Linear values whose sRGB value is exactly a half code, and their float32 neighbours.
    half = (np.arange(256) + 0.5) / 255
    lin = np.where(half < 0.04045, half / 12.92, ((half + 0.055) / 1.055) ** 2.4).astype(np.float32)
    for x in lin:
        v += [x, np.nextafter(x, np.float32(0)), np.nextafter(x, np.float32(2))]
    lin = half.astype(np.float32)  # the same for the linear encoding
    for x in lin:
        v += [x, np.nextafter(x, np.float32(0)), np.nextafter(x, np.float32(2))]
    return np.asarray(v, dtype=np.float32)


def make_image(h: int = 37, w: int = 53) -> np.ndarray:
    rng = np.random.default_rng(1230)
    img = rng.random((h, w, 3), dtype=np.float32) * 1.2 - 0.05
    flat = img.reshape(-1)
    hv = hard_values()
    flat[: hv.size] = hv
    return img


def smooth_image(h: int = 64, w: int = 96) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    return np.stack([x / w, y / h, 0.5 + 0.4 * np.sin(x / 9 + y / 13)], axis=-1).astype(np.float32)


# --------------------------------------------------------------------------- 8-bit codes


@pytest.mark.parametrize("encoding", ["srgb", "linear"])
def test_linear_to_u8_matches_formula(encoding: str) -> None:
    x = np.concatenate(
        [hard_values(), np.random.default_rng(7).random(200_000, dtype=np.float32) * 1.1]
    )
    assert np.array_equal(tio.linear_to_u8(x, encoding).astype(np.int64), srgb_codes(x, encoding))


@pytest.mark.parametrize("encoding", ["srgb", "linear"])
def test_linear_to_u8_every_threshold(encoding: str) -> None:
    """Around each of the 255 places the code changes, the table agrees with the formula."""
    table = tio._table(encoding)
    inner = table.threshold[~np.isnan(table.threshold)]
    starts = (np.arange((0x7F800000 >> 15) + 1, dtype=np.uint32) << 15).view(np.float32)  # to +inf
    probes = np.concatenate(
        [
            inner,
            np.nextafter(inner, np.float32(0)),
            np.nextafter(inner, np.float32(2)),
            starts,
            np.nextafter(starts, np.float32(0)),
        ]
    )
    assert np.array_equal(
        tio.linear_to_u8(probes, encoding).astype(np.int64), srgb_codes(probes, encoding)
    )


@pytest.mark.parametrize("encoding", ["srgb", "linear"])
def test_linear_to_u8_special_bit_patterns(encoding: str) -> None:
    """NaNs of every kind -> 0, negatives (-0.0, denormals, -inf) -> 0, above 1 up to +inf -> 255."""
    bits = np.array(
        [0x7F800001, 0x7F807FFF, 0x7FC00000, 0x7FFFFFFF, 0xFFC00000, 0xFF800001]  # NaNs
        + [0x80000000, 0x80000001, 0xBF800000, 0xFF800000]  # -0.0, -denormal, -1, -inf
        + [0x3F800001, 0x40000000, 0x7F7FFFFF, 0x7F800000],  # just above 1, 2, max, +inf
        dtype=np.uint32,
    )
    expected = [0] * 10 + [255] * 4
    assert tio.linear_to_u8(bits.view(np.float32), encoding).tolist() == expected


@pytest.mark.slow
@pytest.mark.parametrize("encoding", ["srgb", "linear"])
def test_linear_to_u8_exhaustive(encoding: str) -> None:
    """Every float32 in [0, 1] (1.07e9 values, about a minute per encoding)."""
    step = 1 << 24
    for start in range(0, 0x3F800001, step):
        bits = np.arange(start, min(start + step, 0x3F800001), dtype=np.uint32)
        x = bits.view(np.float32)
        got = tio.linear_to_u8(x, encoding)
        assert np.array_equal(got.astype(np.int64), srgb_codes(x, encoding)), hex(start)


def test_linear_to_u8_does_not_modify_input() -> None:
    x = make_image()
    before = x.copy()
    tio.linear_to_u8(x)
    assert np.array_equal(x, before, equal_nan=True)


def test_float64_input_is_rounded_to_float32_first() -> None:
    x = np.random.default_rng(3).random((20, 30, 3))
    assert np.array_equal(tio.linear_to_u8(x), tio.linear_to_u8(x.astype(np.float32)))


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("encoding", ["srgb", "linear"])
def test_png_round_trip_is_exact(encoding: str) -> None:
    img = make_image()
    data = tio.encode_image(img, "png", encoding=encoding)
    assert data.startswith(b"\x89PNG")
    back = tio.read_image(data)
    assert back.shape == img.shape and back.dtype == np.float32
    codes = np.rint(back.astype(np.float64) * 255).astype(np.int64)
    assert np.array_equal(codes, srgb_codes(img, encoding))


def test_linear_png_is_tagged_linear() -> None:
    meta = tio.read_metadata(tio.encode_image(smooth_image(), "png", encoding="linear"))
    assert "lin" in meta.get("oiio:ColorSpace", "").lower()


def test_jpeg_round_trip_is_close() -> None:
    img = smooth_image()
    back = tio.read_image(tio.encode_image(img, "jpeg"))
    assert back.shape == img.shape
    diff = np.abs(np.rint(back * 255).astype(np.int64) - srgb_codes(img))
    # Quality 95, 4:4:4 chroma on smooth content: lossy, but only just.
    assert diff.mean() < 1.0 and diff.max() <= 6


def test_tiff_and_exr32_store_float32_exactly() -> None:
    img = make_image()
    img = np.where(np.isfinite(img), img, 0.5).astype(np.float32)  # finite, with negatives and > 1
    img[0, 0] = [1e30, -1e-30, 123456.789]
    for fmt in ("tiff", "exr32"):
        back = tio.read_image(tio.encode_image(img, fmt))
        assert back.dtype == np.float32
        assert np.array_equal(back, img), fmt


def test_exr_is_half_float() -> None:
    img = np.where(np.isfinite(make_image()), make_image(), 0.25).astype(np.float32)
    img[0, 0] = [70000.0, -3.0, 1e-8]  # overflow to inf, negative, underflow
    data = tio.encode_image(img, "exr")
    back = tio.read_image(data)
    # OpenEXR converts float -> half round-to-nearest-even, as NumPy does.
    with np.errstate(over="ignore"):
        expected = img.astype(np.float16).astype(np.float32)
    assert np.array_equal(back, expected)
    assert tio.read_metadata(data)["oiio:pixel_type"] == "half"


def test_hdr_round_trip_within_rgbe_precision() -> None:
    img = np.abs(np.nan_to_num(make_image(), nan=0.3, posinf=5.0, neginf=0.0)) * 3
    back = tio.read_image(tio.encode_image(img, "hdr"))
    assert back.shape == img.shape
    # RGBE: one 8-bit mantissa per channel on the exponent of the largest channel, so
    # every channel is within 2^-7 of that largest channel (rounding or truncation).
    peak = img.max(axis=2, keepdims=True)
    assert np.all(np.abs(back - img) <= peak * 2.0**-7 + 1e-30)


@pytest.mark.parametrize("fmt", ["png", "tiff", "exr", "exr32"])
def test_channel_counts(fmt: str) -> None:
    for shape in [(5, 7), (5, 7, 1), (5, 7, 4)]:
        img = np.random.default_rng(0).random(shape, dtype=np.float32)
        back = tio.read_image(tio.encode_image(img, fmt))
        assert back.shape == (5, 7, shape[2] if len(shape) == 3 else 1)


def test_encoding_is_deterministic() -> None:
    """Same input, same bytes, except TIFF: OpenImageIO's TIFF writer stamps DateTime."""
    img = smooth_image()
    meta = {"render_seconds": 0.5, "samples": 4}
    for fmt in tio.FORMATS:
        a = tio.encode_image(img, fmt, metadata=meta)
        b = tio.encode_image(img, fmt, metadata=meta)
        if fmt == "tiff":
            assert np.array_equal(tio.read_image(a), tio.read_image(b))
        else:
            assert a == b, fmt


def test_read_from_path_and_bytes_agree(tmp_path) -> None:
    img = smooth_image()
    for fmt, f in tio.FORMATS.items():
        path = tmp_path / f"x{f.extension}"
        assert tio.write_image(path, img, fmt=fmt) == fmt
        assert np.array_equal(tio.read_image(path), tio.read_image(path.read_bytes())), fmt


# --------------------------------------------------------------------------- metadata

META = {
    "render_seconds": 1.25,
    "samples": 4,
    "rays": 12_345_678_901,  # beyond int32: stored as text
    "features": ["has_sphere", "shadows"],
    "compile_cache": "disk",
    "adaptive": True,
}


@pytest.mark.parametrize("fmt", ["png", "jpeg", "tiff", "exr", "exr32"])
def test_metadata_reads_back(fmt: str) -> None:
    meta = tio.read_metadata(tio.encode_image(smooth_image(), fmt, metadata=META))
    assert meta["Software"] == f"Tessera {__version__}"
    description = json.loads(meta["ImageDescription"])
    assert description == {"renderer": f"Tessera {__version__}", **META}
    assert meta["tessera"] == description


def test_exr_keeps_typed_attributes() -> None:
    meta = tio.read_metadata(tio.encode_image(smooth_image(), "exr", metadata=META))
    assert meta["tessera:render_seconds"] == pytest.approx(1.25)
    assert meta["tessera:samples"] == 4
    assert meta["tessera:rays"] == "12345678901"
    assert meta["tessera:features"] == "has_sphere,shadows"
    assert meta["tessera:adaptive"] == 1


def test_png_keeps_attributes_as_text() -> None:
    meta = tio.read_metadata(tio.encode_image(smooth_image(), "png", metadata=META))
    assert meta["tessera:render_seconds"] == "1.25"
    assert meta["tessera:samples"] == "4"
    assert meta["tessera:compile_cache"] == "disk"


def test_write_image_metadata_and_format_from_extension(tmp_path) -> None:
    img = smooth_image()
    for name, expected, pixel_type in [
        ("a.png", "png", "uint8"),
        ("a.jpg", "jpeg", "uint8"),
        ("a.jpeg", "jpeg", "uint8"),
        ("a.tif", "tiff", "float"),
        ("a.tiff", "tiff", "float"),
        ("a.exr", "exr", "half"),
        ("a.hdr", "hdr", "float"),
    ]:
        path = tmp_path / name
        assert tio.write_image(path, img, metadata={"samples": 1}) == expected
        meta = tio.read_metadata(path)
        assert meta["oiio:format"] == tio.FORMATS[expected].oiio_format
        if expected != "hdr":  # OpenImageIO's Radiance writer stores no metadata
            assert meta["oiio:pixel_type"] == pixel_type
            assert meta["Software"].startswith("Tessera ")
    assert tio.write_image(tmp_path / "b.exr", img, fmt="exr32") == "exr32"
    assert tio.read_metadata(tmp_path / "b.exr")["oiio:pixel_type"] == "float"


def test_bad_metadata_key() -> None:
    with pytest.raises(ValueError, match="identifier"):
        tio.encode_image(smooth_image(), "png", metadata={"bad key": 1})


# --------------------------------------------------------------------------- formats and errors


def test_format_tables() -> None:
    assert list(tio.FORMATS) == ["png", "jpeg", "tiff", "exr", "exr32", "hdr"]
    assert set(tio.MEDIA_TYPES) == set(tio.FORMATS)
    assert tio.MEDIA_TYPES["png"] == "image/png"
    assert tio.MEDIA_TYPES["jpeg"] == "image/jpeg"
    assert tio.FORMATS["exr"].pixel_type == "half"
    assert tio.FORMATS["exr32"].pixel_type == "float"
    assert tio.FORMATS["tiff"].pixel_type == "float"
    assert [f for f in tio.FORMATS.values() if f.eight_bit] == [
        tio.FORMATS["png"],
        tio.FORMATS["jpeg"],
    ]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("png", "png"),
        ("PNG", "png"),
        (".png", "png"),
        ("jpg", "jpeg"),
        ("image/jpeg", "jpeg"),
        ("image/jpeg; q=0.9", "jpeg"),
        ("tif", "tiff"),
        ("image/tiff", "tiff"),
        ("image/x-exr", "exr"),
        ("exr-float", "exr32"),
        ("exr32", "exr32"),
        ("image/vnd.radiance", "hdr"),
        (" hdr ", "hdr"),
    ],
)
def test_parse_format(text: str, expected: str) -> None:
    assert tio.parse_format(text) == expected
    assert tio.parse_format(tio.MEDIA_TYPES[expected]) in tio.FORMATS


@pytest.mark.parametrize("text", ["bmp", "image/gif", "", "png2", "text/html"])
def test_unknown_format(text: str) -> None:
    with pytest.raises(ValueError, match="unknown image format") as info:
        tio.parse_format(text)
    assert "png" in str(info.value) and "exr32" in str(info.value)
    with pytest.raises(ValueError, match="unknown image format"):
        tio.encode_image(smooth_image(), text)


def test_format_for_path_errors() -> None:
    with pytest.raises(ValueError, match="no file extension"):
        tio.format_for_path("out")
    with pytest.raises(ValueError, match=r"'\.bmp'"):
        tio.format_for_path("out.bmp")


def test_bad_images() -> None:
    with pytest.raises(ValueError, match="floating-point"):
        tio.encode_image(np.zeros((4, 4, 3), np.uint8), "png")
    with pytest.raises(ValueError, match="shape"):
        tio.encode_image(np.zeros((4, 4, 2), np.float32), "png")
    with pytest.raises(ValueError, match="shape"):
        tio.encode_image(np.zeros((0, 4, 3), np.float32), "png")
    with pytest.raises(ValueError, match="3 channels"):
        tio.encode_image(np.zeros((4, 4, 4), np.float32), "hdr")
    with pytest.raises(ValueError, match="encoding"):
        tio.encode_image(np.zeros((4, 4, 3), np.float32), "png", encoding="gamma22")


def test_read_unknown_bytes() -> None:
    with pytest.raises(ValueError, match="unknown signature"):
        tio.read_image(b"GIF89a....")
