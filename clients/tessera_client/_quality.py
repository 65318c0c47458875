"""``quality=`` and ``budget_ms=``: what a request asks of a progressive render.

A scene carries them as ``image.quality = {"metric": ..., "target": ...}`` and
``image.budget_ms`` (docs/scene-format-notes.md); the client and the CLI take friendlier
forms and put them there:

* quality: ``"flip=0.01"``, ``"psnr=40"``, ``"rmse=0.01"`` (also ``"flip:0.01"``), a
  ``(metric, target)`` pair, or the scene format's own ``{"metric": .., "target": ..}``;
* budget: milliseconds as a number, or text with a unit: ``"200ms"``, ``"1.5s"``, ``"200"``
  (milliseconds).

The rules are the scene format's (the server checks them again, and its 422 names the
field): flip and rmse in (0, 1], psnr in (0, 100] dB, a budget in (0, 1 hour].
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping
from typing import Any, Union

METRICS = ("flip", "psnr", "rmse")
MAX_BUDGET_MS = 3_600_000.0

QualityLike = Union[str, tuple, Mapping[str, Any]]  # noqa: UP007
BudgetLike = Union[int, float, str]  # noqa: UP007

_BUDGET_RE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ms|s|)\s*$")


def _target(metric: str, value: Any) -> float:
    try:
        target = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"the {metric} target must be a number, got {value!r}") from None
    if not math.isfinite(target) or target <= 0:
        raise ValueError(f"the {metric} target must be greater than 0, got {value!r}")
    if metric in ("flip", "rmse") and target > 1:
        raise ValueError(f"the {metric} target must be in (0, 1], got {target:g}")
    if metric == "psnr" and target > 100:
        raise ValueError(f"the psnr target must be at most 100 dB, got {target:g}")
    return target


def _metric(value: Any) -> str:
    metric = str(value).strip().lower()
    if metric not in METRICS:
        raise ValueError(f"unknown quality metric {value!r}: expected flip, psnr or rmse")
    return metric


def parse_quality(value: QualityLike) -> dict[str, Any]:
    """``{"metric": .., "target": ..}`` from ``"flip=0.01"``, ``("psnr", 40)`` or that dict
    itself; ``ValueError`` saying what is wrong."""
    if isinstance(value, Mapping):
        extra = set(value) - {"metric", "target"}
        if extra or "metric" not in value or "target" not in value:
            raise ValueError(
                f"a quality mapping has exactly the keys 'metric' and 'target', got {sorted(value)}"
            )
        metric = _metric(value["metric"])
        return {"metric": metric, "target": _target(metric, value["target"])}
    if isinstance(value, tuple):
        if len(value) != 2:
            raise ValueError(f"a quality pair is (metric, target), got {value!r}")
        metric = _metric(value[0])
        return {"metric": metric, "target": _target(metric, value[1])}
    if isinstance(value, str):
        name, sep, number = value.replace(":", "=", 1).partition("=")
        if not sep or not name.strip() or not number.strip():
            raise ValueError(f"expected METRIC=TARGET (e.g. flip=0.01, psnr=40), got {value!r}")
        metric = _metric(name)
        return {"metric": metric, "target": _target(metric, number.strip())}
    raise TypeError(
        f"quality is 'metric=target', a (metric, target) pair or a mapping, not "
        f"{type(value).__name__}"
    )


def parse_budget(value: BudgetLike) -> float:
    """Milliseconds from a number (milliseconds) or ``"200ms"`` / ``"1.5s"`` / ``"200"``;
    ``ValueError`` saying what is wrong."""
    if isinstance(value, bool):
        raise TypeError("a budget is a number of milliseconds or text like '200ms', not a bool")
    if isinstance(value, int | float):
        ms = float(value)
    elif isinstance(value, str):
        m = _BUDGET_RE.match(value)
        if m is None:
            raise ValueError(f"expected a time like 200ms or 1.5s, got {value!r}")
        ms = float(m.group(1)) * (1000.0 if m.group(2) == "s" else 1.0)
    else:
        raise TypeError(f"a budget is a number of milliseconds or text, not {type(value).__name__}")
    if not math.isfinite(ms) or ms <= 0:
        raise ValueError(f"the budget must be greater than 0, got {value!r}")
    if ms > MAX_BUDGET_MS:
        raise ValueError(f"the budget must be at most one hour (3600s), got {value!r}")
    return ms


def with_quality(
    doc: dict[str, Any], quality: QualityLike | None, budget_ms: BudgetLike | None
) -> dict[str, Any]:
    """``doc`` (a scene as a dict) with ``image.quality`` / ``image.budget_ms`` set from the
    arguments that are not None (a copy; ``doc`` itself is left alone)."""
    if quality is None and budget_ms is None:
        return doc
    if "globalData" in doc or "cameraData" in doc:
        raise ValueError(
            "quality and budget_ms apply to Tessera scenes, not CS1230 scenefiles "
            "(convert it first: tessera convert)"
        )
    image = doc.get("image")
    if image is not None and not isinstance(image, Mapping):
        raise ValueError("the scene's 'image' is not an object")
    out = dict(doc)
    out["image"] = copy.deepcopy(dict(image or {}))
    if quality is not None:
        out["image"]["quality"] = parse_quality(quality)
    if budget_ms is not None:
        out["image"]["budget_ms"] = parse_budget(budget_ms)
    return out
