"""``GET /v1/examples``: the example scenes shipped in the package (``tessera/examples/*.json``)."""

from __future__ import annotations

import json
import re
from importlib.resources import files
from typing import Any

from fastapi import APIRouter, Depends

from ..deps import owner
from ..errors import NotFound

router = APIRouter(prefix="/v1", tags=["examples"], dependencies=[Depends(owner)])

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def _examples() -> dict[str, Any]:
    root = files("tessera") / "examples"
    out = {}
    try:
        entries = list(root.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return {}
    for entry in entries:
        if entry.name.endswith(".json") and entry.is_file():
            out[entry.name[: -len(".json")]] = entry
    return dict(sorted(out.items()))


@router.get("/examples", summary="Names of the example scenes")
def list_examples() -> dict:
    """``{"examples": [name, ...]}``."""
    return {"examples": list(_examples())}


@router.get("/examples/{name}", summary="One example scene (JSON)")
def get_example(name: str) -> Any:
    """The scene, ready to POST to /v1/render."""
    entry = _examples().get(name) if _NAME.match(name) else None
    if entry is None:
        raise NotFound(f"no example {name!r}")
    return json.loads(entry.read_text())
