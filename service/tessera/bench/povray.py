"""POV-Ray as the bench's peer: a scene exported (:mod:`tessera.formats.pov`), rendered by
``povray`` with its trace time parsed from the statistics on stderr, the image read back."""

from __future__ import annotations

import re
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..scene import Scene
from .timing import median_min_max

_TRACE_RE = re.compile(r"Trace Time:.*?\(\s*([0-9.]+)\s*seconds\)")


def parse_trace_time(stderr: str) -> float | None:
    """POV-Ray 3.7's trace time in seconds from its statistics output, if present."""
    m = _TRACE_RE.search(stderr)
    return float(m.group(1)) if m else None


def povray_executable() -> str | None:
    """``povray`` on the PATH, or None."""
    return shutil.which("povray")


def _read_png(path: Path) -> np.ndarray:
    from ..imageio import read_image

    img = np.asarray(read_image(str(path)), dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return img[..., :3]


def run_povray(
    scene: Scene,
    width: int,
    height: int,
    workdir: Path,
    name: str,
    repeat: int = 1,
    threads: int = 2,
) -> dict[str, Any]:
    """Export ``scene`` and render it with POV-Ray ``repeat`` times (-A, File_Gamma 1).

    Returns trace times (s), process wall times (s), the image (linear, 8-bit) and
    the export's approximations.
    """
    from ..formats.pov import povray_command, write_pov

    workdir.mkdir(parents=True, exist_ok=True)
    pov = workdir / f"{name}.pov"
    png = workdir / f"{name}.png"
    exp = write_pov(scene, pov, width=width, height=height, source=name)
    traces, walls = [], []
    err = ""
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        res = subprocess.run(
            povray_command(pov.name, png.name, width, height, threads),
            cwd=workdir,
            capture_output=True,
            text=True,
            timeout=600,
        )
        walls.append(time.perf_counter() - t0)
        err = res.stderr
        if res.returncode != 0:
            raise RuntimeError(f"povray failed on {pov}: {err[-800:]}")
        t = parse_trace_time(err)
        if t is not None:
            traces.append(t)
    return {
        "trace": median_min_max(traces),
        "process_wall": median_min_max(walls),
        "image": _read_png(png),
        "approximations": exp.approximations,
        "pov": str(pov),
    }
