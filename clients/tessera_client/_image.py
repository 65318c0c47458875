"""Decode image bytes into NumPy arrays with OpenImageIO (imported only when used)."""

from __future__ import annotations

import os
import tempfile
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

_SUFFIX = {
    "png": ".png",
    "jpeg": ".jpg",
    "jpg": ".jpg",
    "tiff": ".tif",
    "exr": ".exr",
    "hdr": ".hdr",
}


def decode_image(data: bytes, format: str, *, dtype: str | None = None) -> np.ndarray:
    """Decode ``data`` (an encoded ``format`` image) to an array (height, width, channels).

    ``dtype`` None keeps the file's own pixel type (uint8 for PNG/JPEG, float for
    EXR/HDR); ``"float"`` converts to float32 (8-bit values scaled to 0..1).
    """
    try:
        import OpenImageIO as oiio
    except ImportError as e:  # pragma: no cover - OpenImageIO is a dependency of tessera
        raise ImportError("render_array() needs OpenImageIO (pip install OpenImageIO)") from e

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
            pixels = inp.read_image(dtype or oiio.UNKNOWN)  # UNKNOWN: the file's own type
        finally:
            inp.close()
        if pixels is None:
            raise ValueError(f"cannot decode {format} image: {oiio.geterror()}")
        return pixels.reshape(spec.height, spec.width, spec.nchannels)
    finally:
        os.unlink(path)
