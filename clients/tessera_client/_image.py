"""Decode image bytes into NumPy arrays with OpenImageIO (imported only when used)."""

from __future__ import annotations

import os
import tempfile
from typing import TYPE_CHECKING, Any

from ._formats import IMAGE_EXTENSIONS

if TYPE_CHECKING:
    import numpy as np

_SUFFIX = {**IMAGE_EXTENSIONS, "jpg": ".jpg"}  # format -> a temp file's suffix, for the reader


def decode_image(data: bytes, format: str, *, dtype: str | None = None) -> np.ndarray:
    """Decode ``data`` (an encoded ``format`` image) to an array (height, width, channels).

    ``dtype`` None keeps the file's own pixel type (uint8 for PNG/JPEG, float for
    EXR/HDR); ``"float"`` converts to float32 (8-bit values scaled to 0..1).
    """
    try:
        import OpenImageIO as oiio
    except ImportError as e:  # pragma: no cover - OpenImageIO is a dependency of tessera
        raise ImportError("render_array() needs OpenImageIO (pip install OpenImageIO)") from e

    pixels, _ = _decode(data, format, dtype or oiio.UNKNOWN)  # UNKNOWN: the file's own type
    return pixels


def _decode(data: bytes, format: str, pixel_type: Any) -> tuple[np.ndarray, list[str]]:
    """The pixels of ``data`` (an encoded ``format`` image) as ``pixel_type``, shape (height,
    width, channels), and the channels' names (a TIFF's from the server's record)."""
    import OpenImageIO as oiio

    suffix = _SUFFIX.get(format.lower(), "." + format.lower())
    # OpenImageIO's Python binding reads files, not memory: a short-lived temp file.
    fd, path = tempfile.mkstemp(suffix=suffix, prefix="tessera-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        inp = oiio.ImageInput.open(path)
        if inp is None:
            raise ValueError(f"cannot decode {format} image: {oiio.geterror()}")
        try:
            spec = inp.spec()
            names = list(spec.channelnames)
            if inp.format_name() != "openexr":  # TIFF keeps no names: the server's record
                names = _described_channels(spec.get_string_attribute("ImageDescription"), names)
            pixels = inp.read_image(pixel_type)
        finally:
            inp.close()
        if pixels is None:
            raise ValueError(f"cannot decode {format} image: {oiio.geterror()}")
        return pixels.reshape(spec.height, spec.width, spec.nchannels), names
    finally:
        os.unlink(path)


# Render passes (image.passes): the EXR channel names of each pass (docs/api-contract.md).
PASS_CHANNELS = {
    "color": ("R", "G", "B"),
    "alpha": ("A",),
    "depth": ("Z",),
    "normal": ("N.X", "N.Y", "N.Z"),
    "albedo": ("albedo.R", "albedo.G", "albedo.B"),
    "position": ("P.X", "P.Y", "P.Z"),
    "object_id": ("object_id",),
    "material_id": ("material_id",),
}


def decode_passes(data: bytes, format: str = "exr") -> dict[str, np.ndarray]:
    """The render passes of an EXR/TIFF file by pass name, float32: ``color``, ``normal``,
    ``albedo``, ``position`` (height, width, 3); ``alpha``, ``depth``, ``object_id``,
    ``material_id`` (height, width). Channels are looked up by name (readers reorder them)."""
    pixels, names = _decode(data, format, "float")
    index = {n: k for k, n in enumerate(names)}
    out = {}
    for name, chans in PASS_CHANNELS.items():
        if all(c in index for c in chans):
            a = pixels[:, :, [index[c] for c in chans]]
            out[name] = a[:, :, 0] if len(chans) == 1 else a
    return out


def _described_channels(description: str, names: list[str]) -> list[str]:
    """The ``channels`` list the server wrote into the ImageDescription, else ``names``."""
    import json

    try:
        described = json.loads(description or "{}")
    except ValueError:
        return names
    chans = described.get("channels") if isinstance(described, dict) else None
    if (
        isinstance(chans, list)
        and len(chans) == len(names)
        and all(isinstance(c, str) for c in chans)
    ):
        return list(chans)
    return names
