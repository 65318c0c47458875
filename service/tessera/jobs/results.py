"""Result files and the content-addressed result cache.

A scene's identity is the sha256 of its canonical JSON (the validated model
dumped with every default, keys sorted, no whitespace) plus the contents of any
texture files it names, so two requests that mean the same scene share a hash
however they were written. A result is keyed by ``sha256(scene hash, format,
tessera version)``.

Layout under the data directory::

    results/ab/<key>.<fmt>     a finished job's image, in the job's format (kept)
    results/ab/<key>.json      its RenderStats and media type
    results/ab/<hash>.npy      the job's linear float32 image (other formats are encoded from it)
    cache/ab/<key>.<fmt>       synchronous renders (pruned, oldest first, past cache.max_bytes)

Files appear atomically (write a temporary file, fsync, rename), so a crash
never leaves a half-written result behind a 'done' job.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..scene.model import Scene


def canonical_json(scene: Scene) -> str:
    """The scene as canonical JSON: every default spelt out, keys sorted, compact."""
    return json.dumps(
        scene.model_dump(mode="json"), sort_keys=True, separators=(",", ":"), allow_nan=False
    )


def scene_hash(canonical: str, texture_files: list[Path] | None = None) -> str:
    """sha256 of the canonical JSON and of the bytes of the texture files it reads."""
    h = hashlib.sha256(canonical.encode())
    for path in texture_files or []:
        h.update(b"\0texture\0" + str(path).encode() + b"\0")
        try:
            h.update(hashlib.sha256(path.read_bytes()).digest())
        except OSError:
            h.update(b"missing")
    return h.hexdigest()


def result_key(scene_digest: str, fmt: str) -> str:
    """Key of one (scene, format) result; the version is in it so an upgrade misses."""
    return hashlib.sha256(f"{scene_digest}\0{fmt}\0{__version__}".encode()).hexdigest()


def _atomic_write(path: Path, data: bytes, *, durable: bool) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if durable:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


@dataclass
class StoredResult:
    """An encoded image found in the store or the cache."""

    data: bytes
    stats: dict | None
    path: Path


class ResultStore:
    """Reads and writes result files and prunes the synchronous-render cache."""

    def __init__(self, results_dir: Path, cache_dir: Path, *, cache_max_bytes: int):
        self.results_dir = Path(results_dir)
        self.cache_dir = Path(cache_dir)
        self.cache_max_bytes = cache_max_bytes
        self.results_dir.mkdir(parents=True, exist_ok=True)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self._prune_lock = threading.Lock()
        self._clean_temporaries()

    def _clean_temporaries(self) -> None:
        """Remove temporary files a crash left mid-write."""
        for root in (self.results_dir, self.cache_dir):
            for tmp in root.glob("*/.tmp-*"):
                try:
                    tmp.unlink()
                except OSError:
                    pass

    @staticmethod
    def _rel(name: str) -> str:
        return f"{name[:2]}/{name}"

    # ------------------------------------------------------------ job results

    def write_job_result(
        self, scene_digest: str, fmt: str, data: bytes, image: np.ndarray, stats: dict
    ) -> str:
        """Store a finished job's image (encoded and linear) durably; returns the relative path."""
        key = result_key(scene_digest, fmt)
        rel = self._rel(f"{key}.{fmt}")
        _atomic_write(
            self.results_dir / self._rel(f"{scene_digest}.npy"),
            _npy_bytes(image),
            durable=True,
        )
        _atomic_write(
            self.results_dir / self._rel(f"{key}.json"),
            json.dumps({"stats": stats, "format": fmt}).encode(),
            durable=True,
        )
        _atomic_write(self.results_dir / rel, data, durable=True)
        return rel

    def read_job_result(self, rel: str) -> bytes | None:
        """The bytes of a stored job result, None when the file is gone."""
        try:
            return (self.results_dir / rel).read_bytes()
        except OSError:
            return None

    def linear_image(self, scene_digest: str) -> np.ndarray | None:
        """The float32 linear image a job stored for this scene, if any."""
        path = self.results_dir / self._rel(f"{scene_digest}.npy")
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            return None

    # ------------------------------------------------------------ the cache

    def find(self, scene_digest: str, fmt: str) -> StoredResult | None:
        """An encoded result for (scene, format): job results first, then the cache."""
        key = result_key(scene_digest, fmt)
        for root in (self.results_dir, self.cache_dir):
            img = root / self._rel(f"{key}.{fmt}")
            meta = root / self._rel(f"{key}.json")
            try:
                data = img.read_bytes()
            except OSError:
                continue
            try:
                stats = json.loads(meta.read_text())["stats"]
            except (OSError, ValueError, KeyError):
                stats = None
            if root is self.cache_dir:
                try:
                    os.utime(img)  # LRU: a hit keeps an entry young
                except OSError:
                    pass
            return StoredResult(data, stats, img)
        return None

    def write_cache(self, scene_digest: str, fmt: str, data: bytes, stats: dict) -> None:
        """Keep a synchronous render's bytes for later identical requests (then prune)."""
        if self.cache_max_bytes <= 0:
            return
        key = result_key(scene_digest, fmt)
        _atomic_write(
            self.cache_dir / self._rel(f"{key}.json"),
            json.dumps({"stats": stats, "format": fmt}).encode(),
            durable=False,
        )
        _atomic_write(self.cache_dir / self._rel(f"{key}.{fmt}"), data, durable=False)
        self.prune()

    def prune(self) -> None:
        """Drop the oldest cache entries until the folder is under ``cache_max_bytes``."""
        with self._prune_lock:
            entries = []
            total = 0
            for p in self.cache_dir.glob("*/*"):
                if p.suffix == ".json" or p.name.startswith(".tmp-"):
                    continue
                try:
                    st = p.stat()
                except OSError:
                    continue
                entries.append((st.st_mtime, st.st_size, p))
                total += st.st_size
            entries.sort()
            for _, size, p in entries:
                if total <= self.cache_max_bytes:
                    break
                for victim in (p, p.with_suffix(".json")):
                    try:
                        victim.unlink()
                    except OSError:
                        pass
                total -= size


def _npy_bytes(image: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(image, dtype=np.float32), allow_pickle=False)
    return buf.getvalue()
