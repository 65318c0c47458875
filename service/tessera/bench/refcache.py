"""The float64 reference images the bench measures error against: rendered in worker
processes, cached on disk keyed by the scene, its size, the samples and a hash of the
reference renderer's own source (so they expire with it)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..scene import Scene, parse_scene


def _reference_version() -> str:
    """A hash of the reference renderer's source: its cached images expire with it."""
    from .. import reference

    h = hashlib.sha256()
    for p in sorted(Path(reference.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class RefJob:
    """One reference image: the scene (JSON, already sized), samples, cache file."""

    scene_json: str
    samples: int
    path: str
    scene_dir: str | None = None


def _ref_key(scene: Scene, samples: int, version: str) -> str:
    h = hashlib.sha256(version.encode())
    h.update(scene.model_dump_json().encode())
    h.update(f"|samples={samples}".encode())
    return h.hexdigest()[:24]


def render_ref_job(job: RefJob) -> tuple[str, float]:
    """Worker: render one reference image into its cache file; returns (path, seconds)."""
    from ..reference import render_reference

    scene = parse_scene(job.scene_json)
    t0 = time.perf_counter()
    img = render_reference(scene, samples=job.samples, scene_dir=job.scene_dir)
    seconds = time.perf_counter() - t0
    tmp = job.path + ".tmp.npy"
    np.save(tmp, img.astype(np.float32))
    os.replace(tmp, job.path)
    return job.path, seconds


class ReferenceCache:
    """Reference images on disk under ``root``, keyed by scene, size, samples and the
    reference renderer's source hash."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.version = _reference_version()
        self.pending: dict[str, RefJob] = {}
        self.seconds: dict[str, float] = {}

    def path(self, scene: Scene, samples: int) -> Path:
        """Cache file of the reference of ``scene`` (already sized) at ``samples``."""
        return self.root / f"{_ref_key(scene, samples, self.version)}.npy"

    def want(self, scene: Scene, samples: int, scene_dir: str | None = None) -> Path:
        """Register a needed reference; returns its file (rendered by :meth:`render_missing`)."""
        p = self.path(scene, samples)
        if not p.exists() and str(p) not in self.pending:
            self.pending[str(p)] = RefJob(scene.model_dump_json(), samples, str(p), scene_dir)
        return p

    def render_missing(self, jobs: int = 0, log: Callable[[str], None] | None = None) -> float:
        """Render every pending reference (in worker processes); returns wall seconds."""
        todo = list(self.pending.values())
        self.pending.clear()
        if not todo:
            return 0.0
        t0 = time.perf_counter()
        n = jobs or os.cpu_count() or 1
        # Biggest first, for balance: cost ~ pixels x samples.
        todo.sort(key=lambda j: -j.samples * len(j.scene_json))
        if n <= 1 or len(todo) == 1:
            for j in todo:
                p, sec = render_ref_job(j)
                self.seconds[p] = sec
        else:
            # Worker processes (tessera.bench.ref_worker) started fresh (not forked: the
            # caller may hold OpenCL threads), each given a share of the jobs balanced by cost.
            buckets: list[list[RefJob]] = [[] for _ in range(min(n, len(todo)))]
            load = [0.0] * len(buckets)
            for j in todo:
                k = load.index(min(load))
                buckets[k].append(j)
                load[k] += j.samples * len(j.scene_json)
            procs = [
                subprocess.Popen(
                    [sys.executable, "-m", "tessera.bench.ref_worker"],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                )
                for _ in buckets
            ]
            for proc, b in zip(procs, buckets, strict=True):
                assert proc.stdin is not None
                proc.stdin.write(json.dumps([asdict(j) for j in b]))
                proc.stdin.close()
            for proc in procs:
                assert proc.stdout is not None and proc.stderr is not None
                text = proc.stdout.read()
                err = proc.stderr.read()
                if proc.wait() != 0:
                    raise RuntimeError(f"reference worker failed: {err[-800:]}")
                for line in text.splitlines():
                    p, sec = json.loads(line)
                    self.seconds[p] = sec
        wall = time.perf_counter() - t0
        if log:
            log(f"  {len(todo)} reference image(s) rendered in {wall:.1f} s")
        return wall

    @staticmethod
    def load(path: Path) -> np.ndarray:
        """A cached reference image (float32 linear radiance)."""
        return np.load(path)
