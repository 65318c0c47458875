"""The image formats a Tessera server renders to (``?format=``, a job's ``format``), by
name, with each one's file extension, in the order the server lists them.

A copy, on purpose: this package must not import the service, and its names must be known
without a server (``IMAGE_FORMATS`` is public, for choices offered before connecting). A
test in the service's suite (tests/unit/test_formats_table.py) compares it with the
server's table (``tessera.formats.table``, served at ``GET /v1/formats``) and fails when
they disagree."""

from __future__ import annotations

IMAGE_EXTENSIONS: dict[str, str] = {
    "png": ".png",
    "jpeg": ".jpg",
    "tiff": ".tiff",
    "exr": ".exr",  # 16-bit half
    "exr32": ".exr",  # 32-bit float
    "hdr": ".hdr",
}
"""Format name -> the file extension the server gives it."""

IMAGE_FORMATS: tuple[str, ...] = tuple(IMAGE_EXTENSIONS)
"""The format names, in the server's order."""
