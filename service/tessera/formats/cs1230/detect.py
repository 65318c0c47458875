"""Which format a decoded scene is, without importing the CS1230 importer and its models
(a Tessera scene file renders without them)."""

from __future__ import annotations

from typing import Any


def is_cs1230(data: Any) -> bool:
    """True when ``data`` is a CS1230 scenefile: a dict with ``globalData`` or ``cameraData``.

    A Tessera scene can have neither key (unknown keys are an error there), so
    the test cannot mistake one format for the other.
    """
    return isinstance(data, dict) and ("globalData" in data or "cameraData" in data)
