"""Generate ``far.json``, ``tiny.json`` and ``huge.json`` from ``showcase.json``.

Each is the showcase under a similarity ``p -> s * p + t`` of the whole world:
camera, lights and every object, written into the literal numbers of the file
(not as one wrapping transform), so the renderer meets the large or small
coordinates themselves.  Nothing in the image changes, up to float error:

* ``far``: s = 1, t = (1e5, 1e5, 1e5);
* ``tiny``: s = 1e-4, t = 0; ``huge``: s = 1e4, t = 0.

Scaling an object by s about the origin is done by conjugation: its
object-space geometry (centres, radii, box corners, y0/y1, plane points) and
every translation in its transforms (``translate`` ops and the last column of
``matrix`` ops, in groups too) are multiplied by s; rotations and scales
commute with a uniform scale and are kept.  Point and spot attenuation
[c1, c2, c3] becomes [c1, c2 / s, c3 / s^2] so that f_att at the scaled
distance s*d is unchanged.  Directions, fov, colours and materials stay.

Run ``python -m tessera.examples.make_variants`` after editing showcase.json;
``tests/unit/test_examples.py`` checks the files are up to date.
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path
from typing import Any

from ._dump import clean_number, dumps_scene

VARIANTS: dict[str, tuple[float, tuple[float, float, float]]] = {
    "far": (1.0, (1e5, 1e5, 1e5)),
    "tiny": (1e-4, (0.0, 0.0, 0.0)),
    "huge": (1e4, (0.0, 0.0, 0.0)),
}

_HERE = Path(__file__).parent


def _point(p: list[float], s: float, t: tuple[float, float, float]) -> list[float | int]:
    return [clean_number(s * a + b) for a, b in zip(p, t, strict=True)]


def _scale_ops(ops: list[dict[str, Any]], s: float) -> list[dict[str, Any]]:
    out = []
    for op in ops:
        op = copy.deepcopy(op)
        if "translate" in op:
            op["translate"] = [clean_number(s * a) for a in op["translate"]]
        elif "matrix" in op:
            for row in op["matrix"][:3]:
                row[3] = clean_number(s * row[3])
        out.append(op)
    return out


_ZERO = (0.0, 0.0, 0.0)


def _scale_object(obj: dict[str, Any], s: float) -> dict[str, Any]:
    """The object scaled by s about the origin of its parent's space (by conjugation)."""
    o = copy.deepcopy(obj)
    kind = o.get("type")
    if kind == "sphere":
        o["center"] = _point(o.get("center", [0, 0, 0]), s, _ZERO)
        o["radius"] = clean_number(s * o.get("radius", 1))
    elif kind == "box":
        o["min"] = _point(o.get("min", [-1, -1, -1]), s, _ZERO)
        o["max"] = _point(o.get("max", [1, 1, 1]), s, _ZERO)
    elif kind in ("cylinder", "cone"):
        o["radius"] = clean_number(s * o.get("radius", 1))
        o["y0"] = clean_number(s * o.get("y0", -1))
        o["y1"] = clean_number(s * o.get("y1", 1))
    elif kind == "plane":
        o["point"] = _point(o.get("point", [0, 0, 0]), s, _ZERO)
    elif kind == "group":
        o["children"] = [_scale_object(c, s) for c in o.get("children", [])]
    if o.get("transform"):
        o["transform"] = _scale_ops(o["transform"], s)
    return o


def _translate_object(obj: dict[str, Any], t: tuple[float, float, float]) -> dict[str, Any]:
    """The object moved by t: into its literal coordinates, or its last translation."""
    if not any(t):
        return obj
    o = copy.deepcopy(obj)
    ops = o.get("transform") or []
    if ops and "translate" in ops[-1]:
        ops[-1]["translate"] = _point(ops[-1]["translate"], 1.0, t)
    elif ops:
        ops.append({"translate": [clean_number(v) for v in t]})
    elif o["type"] == "sphere":
        o["center"] = _point(o.get("center", [0, 0, 0]), 1.0, t)
    elif o["type"] == "box":
        o["min"] = _point(o.get("min", [-1, -1, -1]), 1.0, t)
        o["max"] = _point(o.get("max", [1, 1, 1]), 1.0, t)
    elif o["type"] == "plane":
        o["point"] = _point(o.get("point", [0, 0, 0]), 1.0, t)
    else:
        ops.append({"translate": [clean_number(v) for v in t]})
    if ops:
        o["transform"] = ops
    return o


def transform_scene(
    scene: dict[str, Any], s: float, t: tuple[float, float, float]
) -> dict[str, Any]:
    """The scene under p -> s * p + t (s > 0), as described in the module doc."""
    out = copy.deepcopy(scene)
    cam = out["camera"]
    cam["eye"] = _point(cam["eye"], s, t)
    cam["look_at"] = _point(cam["look_at"], s, t)
    for light in out.get("lights", []):
        if "position" in light:
            light["position"] = _point(light["position"], s, t)
        if "attenuation" in light:
            c1, c2, c3 = light["attenuation"]
            light["attenuation"] = [
                clean_number(c1),
                clean_number(c2 / s),
                clean_number(c3 / (s * s)),
            ]
    out["objects"] = [_translate_object(_scale_object(o, s), t) for o in out.get("objects", [])]
    return out


def build(name: str) -> dict[str, Any]:
    """Variant ``name`` of the showcase, as a dict."""
    s, t = VARIANTS[name]
    showcase = json.loads((_HERE / "showcase.json").read_text(encoding="utf-8"))
    return transform_scene(showcase, s, t)


def main(argv: list[str] | None = None) -> int:
    """Rewrite far.json, tiny.json and huge.json next to this file."""
    names = (sys.argv[1:] if argv is None else argv) or list(VARIANTS)
    for name in names:
        path = _HERE / f"{name}.json"
        path.write_text(dumps_scene(build(name)), encoding="utf-8")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
