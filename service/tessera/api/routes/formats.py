"""``GET /v1/formats``: the file formats Tessera reads and writes (scenes, meshes, textures,
output images), read from the one table, ``tessera.formats.table``."""

from __future__ import annotations

from dataclasses import asdict

from fastapi import APIRouter, Depends

from ...formats.table import TABLE, FileFormat
from ...imageio import FORMATS
from ..deps import owner
from ..schemas import FileFormatInfo, FormatList, ImageFormatInfo

router = APIRouter(prefix="/v1", tags=["formats"], dependencies=[Depends(owner)])


def _info(f: FileFormat) -> dict:
    return {**asdict(f), "extensions": list(f.extensions)}


@router.get("/formats", summary="The file formats read and written", response_model=FormatList)
def list_formats() -> FormatList:
    """Scene, mesh and texture formats accepted, and the image formats ``?format=`` and a
    job's ``format`` accept, each kind in the order to offer them."""
    return FormatList(
        scenes=[FileFormatInfo(**_info(f)) for f in TABLE["scenes"]],
        meshes=[FileFormatInfo(**_info(f)) for f in TABLE["meshes"]],
        textures=[FileFormatInfo(**_info(f)) for f in TABLE["textures"]],
        images=[
            ImageFormatInfo(
                **_info(f),
                pixel_type=FORMATS[f.name].pixel_type,
                eight_bit=FORMATS[f.name].eight_bit,
            )
            for f in TABLE["images"]
        ],
    )
