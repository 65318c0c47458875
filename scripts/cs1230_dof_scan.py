#!/usr/bin/env python3
"""How close can a deterministic thin lens get to the course's depth-of-field image?

    .venv/bin/python scripts/cs1230_dof_scan.py [--samples 64,256] [--grid]

Renders ``illuminate/extra_credit/depth_of_field`` of the course's conformance data
($TESSERA_CS1230_DIR, else ../shared/conformance/cs1230) with the OpenCL kernels at the
image's 1024 x 768 and prints the share of pixels with a channel more than 2/255 off the
course's image: at the scene's own lens (aperture 0.008 as the radius, focal length 3)
for each sample count (does more sampling still help?), and with ``--grid`` over lens
radii x1, x1.25, x1.5, x1.75 and focal distances x1.1 ... x1.4 of the scene's (the best
any thin lens of this model reaches, fitted to the image). docs/cs1230.md has the result.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np
from tessera.formats.cs1230 import conformance as C
from tessera.render import render


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--samples", default="64,256")
    ap.add_argument("--grid", action="store_true")
    args = ap.parse_args(argv)
    try:
        case = next(c for c in C.discover() if c.id.endswith("depth_of_field"))
    except (StopIteration, FileNotFoundError, OSError):
        print(C.missing_data_message(), file=sys.stderr)
        return 2
    ref = C.read_image_u8(case.image_path).astype(np.float64)

    def off(scene) -> float:
        ours = C.to_u8(render(scene).image).astype(np.float64)
        return 100.0 * float((np.abs(ours - ref) > 2).any(axis=2).mean())

    for n in (int(s) for s in args.samples.split(",")):
        scene = C.load_case(dataclasses.replace(case, settings=f"depth-of-field=on,samples={n}"))
        print(f"scene's lens, {n} samples: {off(scene):.2f}% off", flush=True)
    if args.grid:
        base = C.load_case(dataclasses.replace(case, settings="depth-of-field=on,samples=64"))
        a0, f0 = base.camera.aperture, base.camera.focal_distance
        for sa in (1.0, 1.25, 1.5, 1.75):
            for sf in (1.1, 1.2, 1.3, 1.4):
                cam = base.camera.model_copy(
                    update={"aperture": a0 * sa, "focal_distance": f0 * sf}
                )
                pct = off(base.model_copy(update={"camera": cam}))
                print(f"radius {a0 * sa:.4f}, focal {f0 * sf:.2f}: {pct:.2f}% off", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
