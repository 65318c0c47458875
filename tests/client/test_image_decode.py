"""The client's decoders (tessera_client._image) on files the service's writers made,
without a server: pixel types, the float scaling, passes by channel name, bad bytes."""

from __future__ import annotations

import numpy as np
import pytest
from tessera.imageio import encode_channels, encode_image
from tessera_client._image import decode_image, decode_passes

# linear 0, 1 and 0.5 in three pixels; 0.5 linear is sRGB code 188 (0.7354 * 255 rounded)
LINEAR = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.5, 0.5, 0.5]]], dtype=np.float32)


def test_png_keeps_its_bytes_and_float_scales_them() -> None:
    data = encode_image(LINEAR, "png")
    got = decode_image(data, "png")
    assert got.dtype == np.uint8 and got.shape == (1, 3, 3)
    assert got[0, :, 0].tolist() == [0, 255, 188]
    as_float = decode_image(data, "png", dtype="float")
    assert as_float.dtype == np.float32
    np.testing.assert_allclose(as_float[0, :, 0], [0.0, 1.0, 188 / 255], atol=1e-6)


def test_exr_is_linear_float() -> None:
    got = decode_image(encode_image(LINEAR, "exr32"), "exr")
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, LINEAR)


@pytest.mark.parametrize("decode", [decode_image, decode_passes])
def test_bytes_that_are_no_image_are_refused(decode) -> None:
    with pytest.raises(ValueError, match="cannot decode exr image"):
        decode(b"not an image at all", "exr")


def test_passes_are_found_by_channel_name() -> None:
    names = ["Z", "R", "G", "B", "object_id"]  # not the order decode_passes lists them in
    pixels = np.arange(2 * 3 * 5, dtype=np.float32).reshape(2, 3, 5)
    got = decode_passes(encode_channels(pixels, names, "exr32"), "exr")
    assert set(got) == {"color", "depth", "object_id"}
    np.testing.assert_array_equal(got["color"], pixels[:, :, 1:4])
    np.testing.assert_array_equal(got["depth"], pixels[:, :, 0])
    np.testing.assert_array_equal(got["object_id"], pixels[:, :, 4])
