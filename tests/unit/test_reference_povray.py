"""The reference renderer against an independent peer: POV-Ray 3.7 on the shared bench scene.

``../shared/peers/bench_scene.{json,pov}`` describe the same scene (the .pov
file explains each translation: horizontal FOV, attenuation, POV's opacity and
shadow conventions). POV-Ray's 8-bit output with ``File_Gamma=1.0`` is
round(clamp(v) * 255), so the two agree to 1/255 except where a silhouette
pixel's single sample falls on different sides of an edge in the two float
paths: we allow 0.2% of pixels to differ by more.

Skipped where POV-Ray or the shared peer files are not installed
(``apt-get install -y povray``); this is an extra oracle, not the only one.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from tessera.reference import render_reference
from tessera.scene import load_scene

# ../shared beside the checkout (CI lays a copy of shared/ next to its clone).
PEERS = Path(__file__).resolve().parents[2].parent / "shared" / "peers"

pytestmark = [
    pytest.mark.oracle(
        (PEERS / "bench_scene.pov").exists(),
        f"the peer scene is not at {PEERS} (no ../shared beside this clone)",
    ),
    pytest.mark.oracle(
        shutil.which("povray") is not None,
        "POV-Ray is not installed (make system-deps installs it)",
    ),
]


def test_bench_scene_matches_povray(tmp_path):
    w, h = 320, 180  # the .pov camera fixes the 16:9 aspect; any 16:9 size works
    out = tmp_path / "pov.png"
    subprocess.run(
        [
            "povray",
            f"+I{PEERS / 'bench_scene.pov'}",
            f"+O{out}",
            "+FN",
            f"+W{w}",
            f"+H{h}",
            "-A",
            "+WT2",
            "-D",
            "-V",
            "-P",
            "File_Gamma=1.0",
        ],
        check=True,
        capture_output=True,
        timeout=120,
        cwd=tmp_path,
    )
    pov = oiio.ImageBuf(str(out)).get_pixels(oiio.UINT8)[:, :, :3].astype(np.float64)
    ref = render_reference(load_scene(PEERS / "bench_scene.json"), width=w, height=h)
    ours = np.floor(np.clip(ref, 0, 1) * 255 + 0.5)
    diff = np.abs(ours - pov).max(axis=2)
    assert (diff > 1).mean() <= 0.002, f"{int((diff > 1).sum())} pixels differ by more than 1/255"
    assert np.median(diff) == 0
