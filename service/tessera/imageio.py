"""Image output (and input, for tests and textures) through OpenImageIO.

Every file but PNG is written by OpenImageIO's own plugins.  PNG, the format
every HTTP response uses by default, is assembled here (:func:`encode_png`):
the same chunks OpenImageIO's writer produces (a test compares them byte for
byte) around image data deflated in row bands on several threads.  The output
rules are the "Output" section of docs/scene-format.md:

* float formats (``exr``, ``exr32``, ``tiff``, ``hdr``) store linear radiance
  as is (``exr`` rounds to half, ``hdr`` to RGBE's shared 8-bit mantissa);
* 8-bit formats (``png``, ``jpeg``) clamp to [0, 1], apply the exact sRGB
  transfer curve unless ``encoding == "linear"``, and round to the nearest
  code: ``code = floor(255 * v + 0.5)`` (round half up).

The 8-bit conversion is defined on float32 radiance (the engine's precision;
float64 input is rounded to float32 first) and evaluated as if in float64::

    v = 12.92 * x                      if x < 0.0031308
    v = 1.055 * x ** (1 / 2.4) - 0.055 otherwise

It is computed with a table, not with ``pow`` per pixel: for every float32
``x`` in [0, 1] the code only changes at 255 thresholds, so the table holds,
per bucket of 2**15 consecutive float32 bit patterns, the code at the start
of the bucket and the (at most one) threshold inside it.  The result is
bit-for-bit the float64 formula (checked exhaustively by a slow test) and
costs two gathers per value instead of a ``pow``.  NaN encodes as 0,
+Inf as 255.

OpenImageIO's Python binding cannot write to memory (no IOProxy), so
:func:`encode_image` writes the other formats to a temporary file in :func:`tempfile.gettempdir`
(``TMPDIR``) and reads the bytes back; for a 1280x720 PNG that costs well
under a millisecond next to the encoding itself (a tmpfs and the page cache
measured the same here).

Metadata: every file gets ``Software = "Tessera <version>"``, an
``ImageDescription`` holding a JSON object (``{"renderer": "Tessera 0.1.0",
"render_seconds": ..., ...}``) and one ``tessera:<key>`` attribute per
metadata entry.  Which of them survive is the format's business: EXR keeps
all of them typed, PNG keeps all of them as text, JPEG and TIFF keep
``Software`` and ``ImageDescription`` (so the JSON carries everything), and
OpenImageIO's Radiance HDR writer stores no metadata at all.  No timestamp
is written, so the same image gives the same bytes, except TIFF: its writer
stamps ``DateTime`` itself.
"""

from __future__ import annotations

import json
import os
import re
import struct
import tempfile
import threading
import zlib
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:
    import OpenImageIO as oiio
else:

    class _LazyOIIO:
        """OpenImageIO, imported on first use: the PNG writer here needs none of it."""

        def __getattr__(self, name: str) -> Any:
            import OpenImageIO

            globals()["oiio"] = OpenImageIO
            return getattr(OpenImageIO, name)

    oiio = _LazyOIIO()

from . import __version__

__all__ = [
    "DEFAULT_JPEG_QUALITY",
    "DEFAULT_PNG_COMPRESSION",
    "DEFAULT_PNG_FILTER",
    "EXTENSIONS",
    "FORMATS",
    "MEDIA_TYPES",
    "ImageFormat",
    "encode_channels",
    "encode_image",
    "encode_png",
    "format_for_path",
    "linear_to_u8",
    "parse_format",
    "read_channels",
    "read_image",
    "read_metadata",
    "software_name",
    "write_channels",
    "write_image",
]

Encoding = Literal["srgb", "linear"]


@dataclass(frozen=True)
class ImageFormat:
    """One output format: what OpenImageIO calls it and how pixels are stored."""

    name: str  # our name (the ``?format=`` / ``--format`` value)
    oiio_format: str  # OpenImageIO plugin name
    extension: str  # canonical file extension, with the dot
    media_type: str  # MIME type of the file
    pixel_type: str  # OpenImageIO TypeDesc name of the stored channels
    description: str

    @property
    def eight_bit(self) -> bool:
        """True for the display formats that store 8-bit codes (clamped, sRGB or linear)."""
        return self.pixel_type == "uint8"


FORMATS: dict[str, ImageFormat] = {
    f.name: f
    for f in (
        ImageFormat("png", "png", ".png", "image/png", "uint8", "PNG, 8-bit, lossless"),
        ImageFormat("jpeg", "jpeg", ".jpg", "image/jpeg", "uint8", "JPEG, 8-bit, lossy"),
        ImageFormat("tiff", "tiff", ".tiff", "image/tiff", "float", "TIFF, 32-bit float, linear"),
        ImageFormat(
            "exr", "openexr", ".exr", "image/x-exr", "half", "OpenEXR, 16-bit half, linear"
        ),
        ImageFormat(
            "exr32", "openexr", ".exr", "image/x-exr", "float", "OpenEXR, 32-bit float, linear"
        ),
        ImageFormat("hdr", "hdr", ".hdr", "image/vnd.radiance", "float", "Radiance RGBE, linear"),
    )
}
"""Output formats by name, in the order clients see them."""

MEDIA_TYPES: dict[str, str] = {name: f.media_type for name, f in FORMATS.items()}
"""Format name -> MIME type (``exr`` and ``exr32`` share ``image/x-exr``)."""

EXTENSIONS: dict[str, str] = {}
"""File extension -> the format a file of it is (the first format of an extension: ``.exr``
is ``exr``, half float), with the other common spellings of JPEG and TIFF files."""
for _name, _fmt in FORMATS.items():
    EXTENSIONS.setdefault(_fmt.extension, _name)
EXTENSIONS.update({".jpeg": "jpeg", ".tif": "tiff"})

# Other spellings parse_format accepts (names, extensions and MIME types).
_ALIASES: dict[str, str] = {
    "jpg": "jpeg",
    "jpe": "jpeg",
    "tif": "tiff",
    "tiff32": "tiff",
    "openexr": "exr",
    "exr16": "exr",
    "exr-half": "exr",
    "exr-float": "exr32",
    "exr-float32": "exr32",
    "rgbe": "hdr",
    "radiance": "hdr",
    "pic": "hdr",
    "image/jpg": "jpeg",
    "image/pjpeg": "jpeg",
    "image/tiff-fx": "tiff",
    "image/exr": "exr",
    "image/aces": "exr",
    "application/x-exr": "exr",
    "image/x-hdr": "hdr",
    "image/vnd.radiance": "hdr",
    "image/x-radiance": "hdr",
}
for _name, _fmt in FORMATS.items():
    _ALIASES.setdefault(_fmt.media_type, _name)  # first format of a MIME type wins: exr

DEFAULT_PNG_COMPRESSION = 1
"""zlib level for PNG: the HTTP service encodes every response, so speed wins.
CPU time to write 1280x720 renders of the examples (filter NONE; 2-core machine):
showcase level 1 = 21 ms / 286 KiB, level 3 = 23 ms / 267 KiB, level 6 = 42 ms / 198 KiB."""

DEFAULT_PNG_FILTER = 0x08
"""libpng row filter PNG_FILTER_NONE.  On rendered images (flat background, runs of
equal 8-bit values) no filter is both the fastest and about the smallest at level 1:
showcase 21 ms / 286 KiB vs UP 27 ms / 311 KiB, PAETH 38 ms / 308 KiB and libpng's
default adaptive choice 64 ms / 308 KiB (it tries all five filters on every row);
bench 12 ms vs 16 (UP) and 43 (adaptive).  Only synthetic smooth gradients favour UP."""

DEFAULT_JPEG_QUALITY = 95
"""JPEG quality (OpenImageIO ``Compression = "jpeg:95"``), chroma 4:4:4."""

_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_INT32 = (-(2**31), 2**31 - 1)


def software_name() -> str:
    """The ``Software`` attribute every file carries: ``"Tessera <version>"``."""
    return f"Tessera {__version__}"


# --------------------------------------------------------------------------- formats


def parse_format(name_or_mime: str) -> str:
    """Normalise a format name, alias, file extension or MIME type to a key of FORMATS.

    ``"PNG"``, ``".jpg"``, ``"image/jpeg; q=0.9"``, ``"exr-float"`` are all
    accepted; anything else raises ``ValueError`` naming the choices.
    """
    if not isinstance(name_or_mime, str):
        raise ValueError(f"image format must be a string, got {type(name_or_mime).__name__}")
    key = name_or_mime.split(";", 1)[0].strip().lower()
    if key.startswith(".") and "/" not in key:
        key = key[1:]
    if key in FORMATS:
        return key
    if key in _ALIASES:
        return _ALIASES[key]
    choices = ", ".join(FORMATS)
    types = ", ".join(sorted(set(MEDIA_TYPES.values())))
    raise ValueError(
        f"unknown image format {name_or_mime!r}: expected one of {choices} "
        f"(or a file extension, or a media type: {types})"
    )


def format_for_path(path: str | os.PathLike[str]) -> str:
    """The format a file name implies (``out.exr`` -> ``"exr"``, half float)."""
    suffix = Path(path).suffix
    if not suffix:
        raise ValueError(f"cannot tell the image format of {str(path)!r}: no file extension")
    try:
        return parse_format(suffix)
    except ValueError:
        raise ValueError(
            f"cannot tell the image format of {str(path)!r} from its extension {suffix!r}: "
            f"use one of {', '.join(sorted(EXTENSIONS))}"
        ) from None


# --------------------------------------------------------------------------- 8-bit encoding

_BUCKET_SHIFT = 15  # 2**15 float32 bit patterns per bucket: < 1/255 relative width near 1
_ONE_BITS = 0x3F800000  # bit pattern of 1.0f


def srgb_curve(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve of the spec, in float64, on values already clamped to [0, 1]
    (the 8-bit encoder's own, and the bench's error metrics')."""
    return np.where(x < 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def _linear_curve(x: np.ndarray) -> np.ndarray:
    return x


_CURVES = {"srgb": srgb_curve, "linear": _linear_curve}


def _codes_f64(bits: np.ndarray, encoding: str) -> np.ndarray:
    """Reference: 8-bit codes of the float32 values with these bit patterns, via float64."""
    x = np.asarray(bits, dtype=np.uint32).view(np.float32).astype(np.float64)
    v = _CURVES[encoding](x)
    return np.floor(v * 255.0 + 0.5).astype(np.int64)


class _CodeTable:
    """Per-bucket code at the bucket start and the one threshold inside (see module doc)."""

    def __init__(self, encoding: str):
        # Lower-bound search, for k = 1..255 at once, of the first bit pattern with code >= k
        # (the code is non-decreasing in x; code(0) = 0 and code(1.0) = 255).
        k = np.arange(1, 256, dtype=np.int64)
        lo = np.zeros(255, dtype=np.int64)
        hi = np.full(255, _ONE_BITS, dtype=np.int64)
        while np.any(lo < hi):
            mid = (lo + hi) // 2
            up = _codes_f64(mid.astype(np.uint32), encoding) >= k
            hi = np.where(up, mid, hi)
            lo = np.where(up, lo, mid + 1)
        thresholds = lo  # thresholds[k-1]: first pattern with code >= k

        # Buckets cover all 2**32 patterns, so any index is valid: [0, 1] as computed,
        # (1, +inf] 255, and NaNs and negatives (the sign bit set: -0.0, or whatever
        # fmax lets through) 0.
        n_unit = (_ONE_BITS >> _BUCKET_SHIFT) + 1  # buckets that start in [0, 1]
        n_buckets = 1 << (32 - _BUCKET_SHIFT)
        starts = np.arange(n_unit, dtype=np.int64) << _BUCKET_SHIFT
        self.base = np.zeros(n_buckets, dtype=np.uint8)
        self.base[:n_unit] = _codes_f64(starts.astype(np.uint32), encoding)
        self.base[n_unit : (0x7F800000 >> _BUCKET_SHIFT) + 1] = 255  # (1, +inf]
        # A threshold exactly at a bucket start is already in base; others move one bucket's code.
        inner = thresholds[(thresholds & ((1 << _BUCKET_SHIFT) - 1)) != 0]
        buckets = inner >> _BUCKET_SHIFT
        if len(np.unique(buckets)) != len(buckets):
            raise AssertionError("two 8-bit thresholds in one bucket; lower _BUCKET_SHIFT")
        # Threshold per bucket as a float32 value; NaN (every comparison false): none here.
        self.threshold = np.full(n_buckets, np.nan, dtype=np.float32)
        self.threshold[buckets] = inner.astype(np.uint32).view(np.float32)

    def encode(self, x: np.ndarray, out: np.ndarray) -> None:
        """Write the uint8 codes of flat float32 ``x`` into ``out`` (same length).

        ``fmax(x, 0)`` sends NaN and negatives to 0 (-0.0 may stay, and NumPy's
        scalar loop returns a signalling NaN quieted: both land in code-0 buckets);
        values above 1 need no clamp, their buckets hold 255.  Six passes, no ``pow``.
        """
        n = x.size
        y = np.empty(n, dtype=np.float32)
        idx = np.empty(n, dtype=np.intp)
        thr = np.empty(n, dtype=np.float32)
        up = np.empty(n, dtype=np.bool_)
        np.fmax(x, np.float32(0.0), out=y)
        np.right_shift(y.view(np.uint32), _BUCKET_SHIFT, out=idx, casting="unsafe")
        np.take(self.base, idx, out=out)
        np.take(self.threshold, idx, out=thr)
        np.greater_equal(y, thr, out=up)
        np.add(out, up, out=out, casting="unsafe")


_TABLES: dict[str, _CodeTable] = {}


def _table(encoding: str) -> _CodeTable:
    table = _TABLES.get(encoding)
    if table is None:
        table = _TABLES[encoding] = _CodeTable(encoding)
    return table


def linear_to_u8(image: np.ndarray, encoding: Encoding = "srgb") -> np.ndarray:
    """8-bit codes of linear radiance: clamp, sRGB curve (unless ``"linear"``), round half up."""
    _check_encoding(encoding)
    x = np.asarray(image, dtype=np.float32)
    out = np.empty(x.shape, dtype=np.uint8)
    flat_in, flat_out = x.reshape(-1), out.reshape(-1)
    table = _table(encoding)
    step = 1 << 16  # chunks that stay in cache: ~15 ms for 1280x720x3 vs ~30 ms in one pass
    for i in range(0, flat_in.size, step):
        table.encode(flat_in[i : i + step], flat_out[i : i + step])
    return out


def _check_encoding(encoding: str) -> None:
    if encoding not in _CURVES:
        raise ValueError(f"encoding must be 'srgb' or 'linear', got {encoding!r}")


# --------------------------------------------------------------------------- writing


def _as_pixels(image: np.ndarray, fmt: ImageFormat) -> np.ndarray:
    a = np.asarray(image)
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"image must hold floating-point linear radiance, got dtype {a.dtype}")
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(
            f"image must have shape (height, width) or (height, width, 1|3|4), got {a.shape}"
        )
    if fmt.name == "hdr" and a.shape[2] != 3:
        raise ValueError(f"Radiance HDR stores exactly 3 channels, got {a.shape[2]}")
    if fmt.name == "jpeg" and a.shape[2] == 4:
        raise ValueError("JPEG has no alpha channel: pass 1 or 3 channels")
    return a


def _attribute_value(value: Any, typed: bool) -> Any:
    """An OpenImageIO attribute value: int (int32), float or str; text when not ``typed``."""
    if isinstance(value, np.generic):
        value = value.item()
    if typed and isinstance(value, bool):
        return int(value)
    if typed and isinstance(value, int) and _INT32[0] <= value <= _INT32[1]:
        return value
    if typed and isinstance(value, float):
        return value
    if isinstance(value, str):
        return value
    if isinstance(value, list | tuple) and all(isinstance(v, str) for v in value):
        return ",".join(value)
    return json.dumps(value, default=_json_default, allow_nan=True)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, set | frozenset):
        return sorted(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"metadata value of type {type(value).__name__} is not JSON-serialisable")


def _spec(
    height: int,
    width: int,
    channels: int,
    fmt: ImageFormat,
    encoding: str,
    metadata: Mapping[str, Any] | None,
) -> oiio.ImageSpec:
    spec = oiio.ImageSpec(width, height, channels, fmt.pixel_type)
    meta = dict(metadata or {})
    for key in meta:
        if not isinstance(key, str) or not _KEY_RE.match(key):
            raise ValueError(f"metadata key {key!r} must be an identifier (letters, digits, _)")
    spec.attribute("Software", software_name())
    description = {"renderer": software_name(), **meta}
    spec.attribute(
        "ImageDescription", json.dumps(description, default=_json_default, sort_keys=False)
    )
    typed = fmt.oiio_format == "openexr"  # PNG keeps only text attributes, others none
    for key, value in meta.items():
        spec.attribute(f"tessera:{key}", _attribute_value(value, typed))
    if fmt.eight_bit and encoding == "linear":
        # Tag linear codes (PNG: gAMA 1.0 instead of the sRGB chunk). Only here: the tag makes
        # OpenImageIO load its colour configuration, ~150 ms once per process. sRGB is the
        # 8-bit writers' default and linear the float writers', so nothing else needs a tag.
        spec.attribute("oiio:ColorSpace", "lin_rec709_scene")
    if fmt.name == "png":
        spec.attribute("png:compressionLevel", DEFAULT_PNG_COMPRESSION)
        spec.attribute("png:filter", DEFAULT_PNG_FILTER)
    elif fmt.name == "jpeg":
        spec.attribute("Compression", f"jpeg:{DEFAULT_JPEG_QUALITY}")
        spec.attribute("jpeg:subsampling", "4:4:4")
    elif fmt.oiio_format in ("openexr", "tiff"):
        spec.attribute("compression", "zip")
    return spec


def _write_spec(path: str, fmt: ImageFormat, spec: oiio.ImageSpec, data: np.ndarray) -> None:
    """Write ``data`` laid out as ``spec`` to ``path`` with OpenImageIO's ``fmt`` writer."""
    out = oiio.ImageOutput.create(fmt.oiio_format)
    if out is None:
        raise RuntimeError(f"OpenImageIO has no {fmt.oiio_format} writer: {oiio.geterror()}")
    try:
        if not out.open(path, spec):
            raise OSError(f"cannot write {path}: {out.geterror()}")
        if not out.write_image(data):
            raise OSError(f"cannot write {path}: {out.geterror()}")
    finally:
        out.close()


def _file_bytes(fmt: ImageFormat, write: Callable[[str], None]) -> bytes:
    """The bytes ``write`` puts in a temporary file of ``fmt``'s extension (then removed):
    OpenImageIO's writers write files only."""
    fd, tmp = tempfile.mkstemp(prefix="tessera-", suffix=fmt.extension)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb") as fh:
            return fh.read()
    finally:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass


def _write_file(
    path: str,
    image: np.ndarray,
    fmt: ImageFormat,
    encoding: str,
    metadata: Mapping[str, Any] | None,
) -> None:
    _check_encoding(encoding)
    pixels = _as_pixels(image, fmt)
    if fmt.eight_bit:
        data = linear_to_u8(pixels, encoding)
    else:
        data = np.ascontiguousarray(pixels, dtype=np.float32)
    height, width, channels = data.shape
    spec = _spec(height, width, channels, fmt, encoding, metadata)
    _write_spec(path, fmt, spec, data)


def encode_image(
    image: np.ndarray,
    fmt: str,
    *,
    encoding: Encoding = "srgb",
    metadata: Mapping[str, Any] | None = None,
) -> bytes:
    """The bytes of an image file of format ``fmt`` (a name, extension or MIME type).

    ``image`` is linear radiance, float, shape (h, w[, c]).  ``encoding`` only
    matters for 8-bit formats.  ``metadata`` maps identifier keys to str, int,
    float, bool or JSON-serialisable values (see the module doc for where they go).
    """
    f = FORMATS[parse_format(fmt)]
    if f.name == "png" and _png_here(image):
        return encode_png(image, encoding=encoding, metadata=metadata)
    return _file_bytes(f, lambda tmp: _write_file(tmp, image, f, encoding, metadata))


def write_image(
    path: str | os.PathLike[str],
    image: np.ndarray,
    *,
    fmt: str | None = None,
    encoding: Encoding = "srgb",
    metadata: Mapping[str, Any] | None = None,
) -> str:
    """Write ``image`` to ``path``; the format is ``fmt`` or the file extension's. Returns it."""
    name = parse_format(fmt) if fmt is not None else format_for_path(path)
    if name == "png" and _png_here(image):
        data = encode_png(image, encoding=encoding, metadata=metadata)
        try:
            with open(path, "wb") as fh:
                fh.write(data)
        except OSError as e:
            raise OSError(f"cannot write {os.fspath(path)}: {e.strerror or e}") from None
        return name
    _write_file(os.fspath(path), image, FORMATS[name], encoding, metadata)
    return name


# --------------------------------------------------------------------------- named channels


def _write_channels(
    path: str,
    pixels: np.ndarray,
    names: list[str] | tuple[str, ...],
    fmt: ImageFormat,
    full_float: Iterable[str],
    metadata: Mapping[str, Any] | None,
) -> None:
    """A float image of any number of named channels (render passes, tessera/passes.py).
    In a half-float EXR the channels in ``full_float`` are stored as 32-bit float."""
    if fmt.eight_bit or fmt.name == "hdr":
        raise ValueError(f"{fmt.name} cannot hold named float channels: use exr, exr32 or tiff")
    data = np.ascontiguousarray(pixels, dtype=np.float32)
    if data.ndim != 3 or data.shape[2] != len(names):
        raise ValueError(f"pixels {data.shape} do not match {len(names)} channel names")
    height, width, channels = data.shape
    spec = _spec(height, width, channels, fmt, "linear", metadata)
    spec.channelnames = tuple(names)
    for k, name in enumerate(names):  # no alpha channel unless the image has an "A"
        if name == "A":
            spec.alpha_channel = k
            break
    else:
        spec.alpha_channel = -1
    if fmt.oiio_format == "openexr":
        wide = set(full_float)
        types = ["float" if n in wide else fmt.pixel_type for n in names]
        if len(set(types)) == 1:  # one type: the spec's own (per-channel lists of one are lost)
            spec.set_format(oiio.TypeDesc(types[0]))
        else:
            spec.channelformats = tuple(oiio.TypeDesc(t) for t in types)
    _write_spec(path, fmt, spec, data)


def encode_channels(
    pixels: np.ndarray,
    names: list[str] | tuple[str, ...],
    fmt: str = "exr",
    *,
    full_float: Iterable[str] = (),
    metadata: Mapping[str, Any] | None = None,
) -> bytes:
    """The bytes of a float image (EXR or TIFF) whose channels are named ``names``."""
    f = FORMATS[parse_format(fmt)]
    return _file_bytes(f, lambda tmp: _write_channels(tmp, pixels, names, f, full_float, metadata))


def write_channels(
    path: str | os.PathLike[str],
    pixels: np.ndarray,
    names: list[str] | tuple[str, ...],
    *,
    fmt: str | None = None,
    full_float: Iterable[str] = (),
    metadata: Mapping[str, Any] | None = None,
) -> str:
    """Write a float image of named channels to ``path`` (format ``fmt`` or the
    extension's); returns the format."""
    name = parse_format(fmt) if fmt is not None else format_for_path(path)
    _write_channels(os.fspath(path), pixels, names, FORMATS[name], full_float, metadata)
    return name


# --------------------------------------------------------------------------- PNG

try:  # ISA-L's deflate: ~5x zlib's level 1 speed at the same size on renders
    from isal import isal_zlib as _deflate

    PNG_DEFLATE = "isal"
    _PNG_LEVEL = 1  # isal levels 0-3; 1 ~ zlib level 1 in size (bench 1280x720: 139 KB)
except ImportError:  # pragma: no cover - isal is a dependency; zlib keeps PNG working
    _deflate = zlib  # type: ignore[assignment]
    PNG_DEFLATE = "zlib"
    _PNG_LEVEL = DEFAULT_PNG_COMPRESSION

PNG_BAND_PIXELS = 1 << 16
"""Pixels per band below which a PNG is encoded in the calling thread, in one band (a
64x64 render: no thread hand-off); larger images are cut into bands of about this size."""

PNG_THREADS = max(1, min(8, os.cpu_count() or 1))
"""Threads that encode a PNG's bands (numpy's gathers and the deflate release the GIL)."""

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOR_TYPES = {1: 0, 3: 2}  # grey, RGB
# The colour chunks OpenImageIO's PNG writer puts before the metadata: sRGB (intent 3,
# absolute colorimetric) with its gAMA/cHRM fallbacks for sRGB codes, gAMA 1.0 for linear.
_SRGB_CHUNKS = (
    (b"sRGB", b"\x03"),
    (b"gAMA", struct.pack(">I", 45455)),
    (b"cHRM", struct.pack(">8I", 31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000)),
)
_LINEAR_CHUNKS = ((b"gAMA", struct.pack(">I", 100000)),)
_OFFS = (b"oFFs", bytes(9))  # image offset 0, 0 in pixels (OpenImageIO always writes it)
_ADLER_BASE = 65521

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=PNG_THREADS, thread_name_prefix="tessera-png")
        return _pool


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data))
        + kind
        + data
        + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))
    )


def _exif(software: str, description: str) -> bytes:
    """The eXIf chunk OpenImageIO writes: a big-endian TIFF header, the two strings, then
    one IFD with Software (0x0131) and ImageDescription (0x010E), ASCII, NUL-terminated."""
    sw = software.encode() + b"\0"
    desc = description.encode() + b"\0"
    ifd = 8 + len(sw) + len(desc)
    entries = struct.pack(">HHII", 0x0131, 2, len(sw), 8) + struct.pack(
        ">HHII", 0x010E, 2, len(desc), 8 + len(sw)
    )
    return b"MM\0*" + struct.pack(">I", ifd) + sw + desc + struct.pack(">H", 2) + entries + bytes(4)


def _metadata_text(metadata: Mapping[str, Any] | None) -> tuple[str, list[tuple[str, str]]]:
    """(ImageDescription JSON, [(attribute name, text)]) as every writer gets them."""
    meta = dict(metadata or {})
    for key in meta:
        if not isinstance(key, str) or not _KEY_RE.match(key):
            raise ValueError(f"metadata key {key!r} must be an identifier (letters, digits, _)")
    description = json.dumps(
        {"renderer": software_name(), **meta}, default=_json_default, sort_keys=False
    )
    return description, [(f"tessera:{k}", _attribute_value(v, False)) for k, v in meta.items()]


def _png_head(height: int, width: int, channels: int, encoding: str, metadata) -> bytes:
    description, attrs = _metadata_text(metadata)
    software = software_name()
    parts = [
        _PNG_SIGNATURE,
        _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, _COLOR_TYPES[channels], 0, 0, 0)),
    ]
    for kind, data in _LINEAR_CHUNKS if encoding == "linear" else _SRGB_CHUNKS:
        parts.append(_chunk(kind, data))
    parts.append(_chunk(b"eXIf", _exif(software, description)))
    parts.append(_chunk(*_OFFS))
    texts = [("Software", software), ("Description", description), *attrs]
    parts.extend(_chunk(b"tEXt", k.encode("latin-1") + b"\0" + v.encode()) for k, v in texts)
    return b"".join(parts)


def _adler32_combine(a1: int, a2: int, len2: int) -> int:
    """zlib's adler32_combine: the Adler-32 of A + B from those of A and B and len(B)."""
    rem = len2 % _ADLER_BASE
    s1 = a1 & 0xFFFF
    s2 = (rem * s1) % _ADLER_BASE
    s1 = (s1 + (a2 & 0xFFFF) + _ADLER_BASE - 1) % _ADLER_BASE
    s2 = (s2 + (a1 >> 16) + (a2 >> 16) + _ADLER_BASE - rem) % _ADLER_BASE
    return s1 | (s2 << 16)


def _png_band(pixels: np.ndarray, encoding: str, last: bool) -> tuple[bytes, int, int]:
    """One band of rows: 8-bit codes, a filter byte (NONE) per row, raw deflate ended by a
    sync flush (a byte boundary, no final block) or, for the last band, the final block.
    Returns (deflate bytes, Adler-32 of the raw rows, their length)."""
    rows, width, channels = pixels.shape
    raw = np.empty((rows, 1 + width * channels), dtype=np.uint8)
    raw[:, 0] = 0
    raw[:, 1:] = linear_to_u8(pixels, encoding).reshape(rows, -1)  # type: ignore[arg-type]
    view = memoryview(raw).cast("B")
    comp = _deflate.compressobj(_PNG_LEVEL, _deflate.DEFLATED, -15)
    data = comp.compress(view) + comp.flush(_deflate.Z_FINISH if last else _deflate.Z_SYNC_FLUSH)
    return data, zlib.adler32(view), raw.nbytes


def _png_here(image: np.ndarray) -> bool:
    """Whether :func:`encode_png` takes this image: grey or RGB. RGBA goes to OpenImageIO,
    which treats alpha as associated (it divides colour by alpha before writing)."""
    shape = np.shape(image)
    return len(shape) == 2 or (len(shape) == 3 and shape[2] in (1, 3))


def encode_png(
    image: np.ndarray,
    *,
    encoding: Encoding = "srgb",
    metadata: Mapping[str, Any] | None = None,
    threads: int | None = None,
) -> bytes:
    """A PNG file of linear radiance ``image`` (h, w[, 1|3]): 8-bit codes as
    :func:`linear_to_u8`, filter NONE, the chunks OpenImageIO's writer produces.

    The rows are cut into bands deflated independently on ``threads`` threads (default
    :data:`PNG_THREADS`) and joined into one zlib stream: each band but the last ends
    with a sync flush, the Adler-32s are combined. Small images stay in this thread.
    """
    _check_encoding(encoding)
    pixels = _as_pixels(image, FORMATS["png"])
    height, width, channels = pixels.shape
    if channels == 4:
        raise ValueError("encode_png writes grey or RGB; RGBA goes through encode_image")
    head = _png_head(height, width, channels, encoding, metadata)
    n_threads = PNG_THREADS if threads is None else max(1, threads)
    bands = 1
    if height * width > PNG_BAND_PIXELS and n_threads > 1:
        bands = min(height, max(n_threads, (height * width) // PNG_BAND_PIXELS))
    edges = [height * i // bands for i in range(bands + 1)]
    jobs = [(pixels[edges[i] : edges[i + 1]], encoding, i == bands - 1) for i in range(bands)]
    if bands == 1:
        parts = [_png_band(*jobs[0])]
    else:
        parts = list(_executor().map(lambda job: _png_band(*job), jobs))
    adler = 1
    for _, a, n in parts:
        adler = _adler32_combine(adler, a, n)
    datas = [data for data, _, _ in parts]
    # zlib header: deflate, 32 KiB window, FLEVEL 0 ("fastest"), check bits; Adler-32 last
    datas[0] = b"\x78\x01" + datas[0]
    datas[-1] = datas[-1] + struct.pack(">I", adler)
    idat = [_chunk(b"IDAT", data) for data in datas]
    return b"".join([head, *idat, _chunk(b"IEND", b"")])


# --------------------------------------------------------------------------- reading

_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", ".png"),
    (b"\xff\xd8\xff", ".jpg"),
    (b"II*\x00", ".tif"),
    (b"MM\x00*", ".tif"),
    (b"v/1\x01", ".exr"),
    (b"#?", ".hdr"),
)


def _suffix_for(data: bytes) -> str:
    for magic, suffix in _MAGIC:
        if data.startswith(magic):
            return suffix
    raise ValueError("not a PNG, JPEG, TIFF, OpenEXR or Radiance HDR file (unknown signature)")


class _Source:
    """A path to open: the given one, or a temporary file holding the given bytes."""

    def __init__(self, source: str | os.PathLike[str] | bytes | bytearray | memoryview):
        self._tmp: str | None = None
        if isinstance(source, bytes | bytearray | memoryview):
            data = bytes(source)
            fd, self._tmp = tempfile.mkstemp(prefix="tessera-", suffix=_suffix_for(data))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            self.path = self._tmp
        else:
            self.path = os.fspath(source)

    def __enter__(self) -> str:
        return self.path

    def __exit__(self, *exc: object) -> None:
        if self._tmp is not None:
            os.unlink(self._tmp)


def _error_text(source: Any) -> str:
    """OpenImageIO's pending error (of ``source``: the library or an ImageInput); for a
    corrupt file it can hold raw header bytes that the binding fails to decode."""
    try:
        return source.geterror()
    except UnicodeDecodeError:
        return "corrupt data (the reader's message is not text)"


def _open(path: str) -> oiio.ImageInput:
    try:
        inp = oiio.ImageInput.open(path)
    except UnicodeDecodeError:  # the binding decoding its error text: a corrupt header
        inp = None
    if inp is None:
        raise ValueError(f"cannot read image {path}: {_error_text(oiio)}")
    return inp


def read_image(source: str | os.PathLike[str] | bytes | bytearray | memoryview) -> np.ndarray:
    """Pixels of an image file (path or bytes) as float32 (h, w, channels).

    Values are as stored: 8-bit codes become ``code / 255`` (no sRGB decoding),
    half and float channels are returned as float32.
    """
    with _Source(source) as path:
        inp = _open(path)
        try:
            try:
                pixels = inp.read_image(format="float")
            except UnicodeDecodeError:
                pixels = None
            if pixels is None:
                raise ValueError(f"cannot read image {path}: {_error_text(inp)}")
        finally:
            inp.close()
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    return pixels


def read_metadata(
    source: str | os.PathLike[str] | bytes | bytearray | memoryview,
) -> dict[str, Any]:
    """Every attribute OpenImageIO reads back from an image file (path or bytes).

    Added keys: ``"oiio:format"`` (the reading plugin), ``"oiio:pixel_type"``
    (the stored channel type) and ``"tessera"``: the decoded ``ImageDescription``
    JSON when the file has one (``{}`` otherwise).
    """
    with _Source(source) as path:
        inp = _open(path)
        try:
            spec = inp.spec()
            attrs: dict[str, Any] = {a.name: a.value for a in spec.extra_attribs}
            attrs["oiio:format"] = inp.format_name()  # plugin that read it: "png", "openexr", ...
            attrs["oiio:pixel_type"] = str(spec.format)  # stored channel type: "uint8", "half", ...
        finally:
            inp.close()
    description = attrs.get("ImageDescription")
    try:
        decoded = json.loads(description) if isinstance(description, str) else {}
    except ValueError:
        decoded = {}
    attrs["tessera"] = decoded if isinstance(decoded, dict) else {}
    return attrs


def _described_channels(spec, names: list[str]) -> list[str]:
    """The ``channels`` list of a Tessera file's ImageDescription (formats that keep no
    channel names, e.g. TIFF), else ``names``."""
    try:
        described = json.loads(spec.get_string_attribute("ImageDescription") or "{}")
    except ValueError:
        return names
    chans = described.get("channels") if isinstance(described, dict) else None
    if isinstance(chans, list) and len(chans) == len(names):
        if all(isinstance(c, str) for c in chans):
            return list(chans)
    return names


def read_channels(
    source: str | os.PathLike[str] | bytes | bytearray | memoryview,
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The channels of an image file by name: ({name: float32 (h, w)}, {name: stored type
    such as "half" or "float"}), as OpenImageIO reads them back (render passes)."""
    with _Source(source) as path:
        inp = _open(path)
        try:
            spec = inp.spec()
            names = list(spec.channelnames)
            types = [str(t) for t in spec.channelformats] or [str(spec.format)] * len(names)
            if inp.format_name() != "openexr":  # TIFF: the names Tessera recorded, if any
                names = _described_channels(spec, names)
            pixels = inp.read_image(format="float")
            if pixels is None:
                raise ValueError(f"cannot read image {path}: {_error_text(inp)}")
        finally:
            inp.close()
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    chans = {n: pixels[:, :, k] for k, n in enumerate(names)}
    return chans, dict(zip(names, types, strict=True))
