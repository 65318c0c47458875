"""Generate ``many.json``: 400 small spheres and boxes on a plane, deterministically.

A 20 x 20 grid with jitter, sizes, rotations and materials drawn from
``random.Random(SEED)`` (Python guarantees the same ``random()`` stream for a
seed on every version and platform).  Run ``python -m tessera.examples.make_many``
to rewrite the file; ``tests/unit/test_examples.py`` checks it is up to date.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path
from typing import Any

from ._dump import clean_number, dumps_scene

SEED = 1230
GRID = 20  # GRID x GRID objects
SPACING = 0.9

MATERIALS: dict[str, dict[str, Any]] = {
    "ground": {"diffuse": [0.5, 0.5, 0.5], "specular": [0.2, 0.2, 0.2], "shininess": 10},
    "red": {"diffuse": [0.8, 0.15, 0.1], "specular": [0.5, 0.5, 0.5], "shininess": 40},
    "orange": {"diffuse": [0.9, 0.5, 0.1], "specular": [0.4, 0.4, 0.4], "shininess": 30},
    "green": {"diffuse": [0.15, 0.7, 0.2], "specular": [0.3, 0.3, 0.3], "shininess": 20},
    "blue": {"diffuse": [0.1, 0.25, 0.85], "specular": [0.5, 0.5, 0.5], "shininess": 60},
    "white": {"diffuse": [0.85, 0.85, 0.85], "specular": [0.2, 0.2, 0.2], "shininess": 10},
    "chrome": {
        "diffuse": [0.05, 0.05, 0.05],
        "specular": [0.8, 0.8, 0.8],
        "shininess": 200,
        "reflective": [0.8, 0.8, 0.8],
    },
    "glass": {
        "diffuse": [0, 0, 0],
        "specular": [0.8, 0.8, 0.8],
        "shininess": 300,
        "transparent": [0.9, 0.9, 0.9],
        "ior": 1.5,
    },
}
_PALETTE = ["red", "orange", "green", "blue", "white", "red", "green", "blue", "chrome", "glass"]


def build() -> dict[str, Any]:
    """The scene as a dict (the same on every run)."""
    rng = random.Random(SEED)
    c = clean_number
    objects: list[dict[str, Any]] = [
        {"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "material": "ground"}
    ]
    half = (GRID - 1) * SPACING / 2
    for i in range(GRID):
        for j in range(GRID):
            x = -half + i * SPACING + (rng.random() - 0.5) * 0.3
            z = -half + j * SPACING + (rng.random() - 0.5) * 0.3
            size = 0.18 + 0.14 * rng.random()
            material = _PALETTE[int(rng.random() * len(_PALETTE))]
            angle = 90 * rng.random()
            if (i + j) % 2 == 0:
                objects.append(
                    {
                        "type": "sphere",
                        "center": [c(x), c(size), c(z)],
                        "radius": c(size),
                        "material": material,
                    }
                )
            else:
                objects.append(
                    {
                        "type": "box",
                        "min": [c(-size), 0, c(-size)],
                        "max": [c(size), c(2 * size), c(size)],
                        "material": material,
                        "transform": [
                            {"rotate": {"axis": [0, 1, 0], "angle": c(angle)}},
                            {"translate": [c(x), 0, c(z)]},
                        ],
                    }
                )
    return {
        "version": 1,
        "camera": {"eye": [0, 7.5, 14], "look_at": [0, 0, 0.5], "up": [0, 1, 0], "fov_y": 50},
        "image": {
            "width": 1280,
            "height": 720,
            "samples": 1,
            "max_depth": 4,
            "background": [0.05, 0.05, 0.08],
        },
        "ambient": [0.1, 0.1, 0.1],
        "lights": [
            {
                "type": "point",
                "position": [6, 12, 8],
                "color": [0.8, 0.8, 0.8],
                "attenuation": [1, 0, 0.001],
            },
            {"type": "directional", "direction": [0.4, -1, -0.6], "color": [0.3, 0.3, 0.3]},
        ],
        "materials": MATERIALS,
        "objects": objects,
    }


def output_path() -> Path:
    return Path(__file__).with_name("many.json")


def main(argv: list[str] | None = None) -> int:
    """Write many.json next to this file (or to the path given)."""
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else output_path()
    path.write_text(dumps_scene(build()), encoding="utf-8")
    print(f"wrote {path} ({len(build()['objects'])} objects)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
