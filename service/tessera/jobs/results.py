"""Result files and the content-addressed result cache.

A scene's identity is its digest (``scene/prepared.py``: the sha256 of its canonical
JSON and of the texture and mesh files it reads), so two requests that mean the same
scene share it however they were written. A result is keyed by ``sha256(scene digest,
format, tessera version)``.

Layout under the data directory::

    results/ab/<key>.<fmt>     a finished job's image, in the job's format (kept)
    results/ab/<key>.json      its RenderStats and media type
    results/ab/<hash>.npy      the job's linear float32 image (other formats are encoded from it)
    results/ab/<hash>.npy.json its sha256 and shape
    cache/ab/<key>.<fmt>       synchronous renders (least recently used go first past
                               cache.max_bytes or cache.max_entries)

With auth, ``<hash>`` and ``<key>`` are per tenant (:func:`scoped`). Every file's
sha256 is kept (the ``.json`` beside it; a job's also in the job store) and checked
on every read: a file that fails is removed and is a cache miss, never served.

Files appear atomically (write a temporary file, fsync, rename), so a crash
never leaves a half-written result behind a 'done' job.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..scene.model import Scene

log = logging.getLogger("tessera.jobs")

STALE_TEMPORARY_S = 3600.0


# --------------------------------------------------------------------------- encoding

RESULT_META_KEYS = (
    "renderer",
    "width",
    "height",
    "samples",
    "max_depth",
    "render_seconds",
    "compile_seconds",
    "total_seconds",
    "rays",
    "rays_per_second",
    "tiles",
    "compile_cache",
    "features",
    "skipped",
    "devices",
    "refined_pixels",
    "course_settings",  # CS1230 scenefiles: the course's switches (tessera.formats.cs1230.settings)
    # progressive renders (image.quality / image.budget_ms; see tessera.progressive)
    "passes",
    "samples_used",
    "error_metric",
    "error_estimate",
    "error_target",
    "budget_ms",
    "stop_reason",
)
"""Render facts an image file carries as metadata (those present in the stats), the same
for ``tessera render``, ``POST /v1/render`` and a job's result."""


def result_metadata(
    stats: dict | None,
    encoding: str,
    *,
    scene: Scene | None = None,
    source: str | None = None,
) -> dict:
    """The metadata of a result file: the tessera version, the stats of
    :data:`RESULT_META_KEYS` that are present, the 8-bit encoding, ``max_depth`` from
    ``scene`` when the stats lack it, and ``scene`` = ``source`` (the CLI's file name)."""
    meta: dict = {"tessera_version": __version__}
    stats = stats or {}
    for key in RESULT_META_KEYS:
        if key in stats and stats[key] is not None:
            meta[key] = stats[key]
    if scene is not None and "max_depth" not in meta:
        meta["max_depth"] = scene.image.max_depth
    meta["encoding"] = encoding
    if source is not None:
        meta["scene"] = source
    return meta


def encode_result(
    image: np.ndarray,
    fmt: str,
    encoding: str,
    stats: dict | None = None,
    *,
    scene: Scene | None = None,
    source: str | None = None,
    passes: dict | None = None,
    only: str | None = None,
) -> bytes:
    """A rendered linear image encoded as ``fmt``, with :func:`result_metadata`: the one
    encoder of results (CLI, synchronous API, jobs, a job's image in another format).
    With render passes (``image.passes``; ``passes`` by name, tessera/passes.py) a float
    format holds them all as named channels, and ``only`` picks one pass."""
    from ..imageio import encode_image

    meta = result_metadata(stats, encoding, scene=scene, source=source)
    if passes or only is not None:
        from ..passes import asked, encode_passes

        names = asked(scene.image) if scene is not None else ("color", *sorted(passes or {}))
        return encode_passes(
            image, passes or {}, names, fmt, encoding, meta, scene=scene, only=only
        )
    return encode_image(image, fmt, encoding=encoding, metadata=meta)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- identity


def result_key(scene_digest: str, fmt: str) -> str:
    """Key of one (scene, format) result; the version is in it so an upgrade misses."""
    return hashlib.sha256(f"{scene_digest}\0{fmt}\0{__version__}".encode()).hexdigest()


def scoped(scene_digest: str, owner: str | None) -> str:
    """The digest results are stored under: per tenant (API key), so one tenant never
    learns from ``X-Cache`` or ``cache_hit`` what another rendered. Without auth
    (owner None) it is the scene digest itself."""
    if owner is None:
        return scene_digest
    return hashlib.sha256(f"{owner}\0{scene_digest}".encode()).hexdigest()


def frame_digest(scene_digest: str, frame: int) -> str:
    """The digest a sequence job's frame is stored under: its image is fixed by the
    animated scene (its digest) and the frame number."""
    return hashlib.sha256(f"{scene_digest}\0frame\0{int(frame)}".encode()).hexdigest()


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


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
    sha256: str | None = None


class ResultStore:
    """Reads and writes result files and prunes the synchronous-render cache."""

    def __init__(
        self,
        results_dir: Path,
        cache_dir: Path,
        *,
        cache_max_bytes: int,
        cache_max_entries: int = 10_000,
    ):
        self.results_dir = Path(results_dir)
        self.cache_dir = Path(cache_dir)
        self.cache_max_bytes = cache_max_bytes
        self.cache_max_entries = cache_max_entries
        self.results_dir.mkdir(parents=True, exist_ok=True)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self._prune_lock = threading.Lock()
        self._clean_temporaries()
        # the cache's entries, least recently used first: image path -> bytes (the folder
        # is read once here; hits and writes keep the order, so no write scans it)
        self._lru: OrderedDict[Path, int] = OrderedDict()
        self._lru_bytes = 0
        self._index_cache()

    def _index_cache(self) -> None:
        entries = []
        for p in self.cache_dir.glob("*/*"):
            if p.suffix == ".json" or p.name.startswith(".tmp-"):
                continue
            try:
                st = p.stat()
            except OSError:
                continue
            entries.append((st.st_mtime, st.st_size, p))
        for _, size, p in sorted(entries):
            self._lru[p] = size
            self._lru_bytes += size
        self.prune()

    def _clean_temporaries(self) -> None:
        """Remove temporary files a crash left mid-write: those an hour old (on a folder
        several servers share, a younger one may be another server's write under way)."""
        for root in (self.results_dir, self.cache_dir):
            for tmp in root.glob("*/.tmp-*"):
                try:
                    if time.time() - tmp.stat().st_mtime > STALE_TEMPORARY_S:
                        tmp.unlink()
                except OSError:
                    pass

    @staticmethod
    def _rel(name: str) -> str:
        return f"{name[:2]}/{name}"

    # ------------------------------------------------------------ job results

    def write_job_result(
        self,
        scene_digest: str,
        fmt: str,
        data: bytes,
        image: np.ndarray,
        stats: dict,
        owner: str | None = None,
    ) -> tuple[str, str]:
        """Store a finished job's image (encoded and linear) durably, with checksums;
        returns (relative path, sha256 of the encoded file). Raises OSError (a full
        disk) with nothing half-written."""
        scope = scoped(scene_digest, owner)
        key = result_key(scope, fmt)
        rel = self._rel(f"{key}.{fmt}")
        npy = _npy_bytes(image)
        _atomic_write(self.results_dir / self._rel(f"{scope}.npy"), npy, durable=True)
        _atomic_write(
            self.results_dir / self._rel(f"{scope}.npy.json"),
            json.dumps({"sha256": sha256_hex(npy), "shape": list(np.shape(image))}).encode(),
            durable=True,
        )
        digest = sha256_hex(data)
        _atomic_write(
            self.results_dir / self._rel(f"{key}.json"),
            json.dumps({"stats": stats, "format": fmt, "sha256": digest}).encode(),
            durable=True,
        )
        _atomic_write(self.results_dir / rel, data, durable=True)
        return rel, digest

    def read_job_result(self, rel: str, sha256: str | None = None) -> bytes | None:
        """The bytes of a stored job result; None when the file is gone or fails its
        checksum (``sha256`` from the job store, else the file's metadata)."""
        path = self.results_dir / rel
        try:
            data = path.read_bytes()
        except (OSError, ValueError):
            return None
        if sha256 is None:
            sha256 = _meta(path.with_suffix(".json")).get("sha256")
        if sha256 is None or sha256_hex(data) != sha256:
            log.warning("result file %s fails its checksum: not served", rel)
            _drop(path)
            return None
        return data

    def linear_image(
        self,
        scene_digest: str,
        owner: str | None = None,
        shape: tuple[int, int] | None = None,
    ) -> np.ndarray | None:
        """The float32 linear image a job stored for this scene, if any, verified: its
        checksum, dtype float32 and shape (height, width, 3)."""
        scope = scoped(scene_digest, owner)
        path = self.results_dir / self._rel(f"{scope}.npy")
        meta = _meta(path.with_name(path.name + ".json"))
        try:
            raw = path.read_bytes()
        except (OSError, ValueError):
            return None
        if meta.get("sha256") != sha256_hex(raw):
            log.warning("linear result %s fails its checksum: not used", path.name)
            _drop(path)
            return None
        try:
            import io

            img = np.load(io.BytesIO(raw), allow_pickle=False)
        except (OSError, ValueError, EOFError):
            return None
        want = (shape[0], shape[1], 3) if shape is not None else None
        if img.dtype != np.float32 or img.ndim != 3 or img.shape[2] != 3:
            return None
        if want is not None and img.shape != want:
            log.warning(
                "linear result %s has shape %s, not %s: not used", path.name, img.shape, want
            )
            return None
        return img

    # ------------------------------------------------------------ the cache

    def find(self, scene_digest: str, fmt: str, owner: str | None = None) -> StoredResult | None:
        """An encoded result for (scene, format, tenant): job results first, then the
        cache. A file that fails its checksum is removed and counts as a miss."""
        key = result_key(scoped(scene_digest, owner), fmt)
        for root in (self.results_dir, self.cache_dir):
            img = root / self._rel(f"{key}.{fmt}")
            meta_path = root / self._rel(f"{key}.json")
            try:
                data = img.read_bytes()
            except (OSError, ValueError):
                continue
            meta = _meta(meta_path)
            if meta.get("sha256") != sha256_hex(data):
                log.warning("result %s fails its checksum: a cache miss", img.name)
                _drop(img)
                if root is self.cache_dir:
                    with self._prune_lock:
                        self._lru_bytes -= self._lru.pop(img, 0)
                continue
            stats = meta.get("stats")
            if root is self.cache_dir:
                with self._prune_lock:  # LRU: a hit keeps an entry young
                    if img in self._lru:
                        self._lru.move_to_end(img)
                try:
                    os.utime(img)  # and across restarts (the index is read by mtime)
                except OSError:
                    pass
            return StoredResult(data, stats, img, meta["sha256"])
        return None

    def write_cache(
        self, scene_digest: str, fmt: str, data: bytes, stats: dict, owner: str | None = None
    ) -> None:
        """Keep a synchronous render's bytes for later identical requests (then prune).
        A full disk only means the result is not kept (logged)."""
        if self.cache_max_bytes <= 0:
            return
        key = result_key(scoped(scene_digest, owner), fmt)
        try:
            _atomic_write(
                self.cache_dir / self._rel(f"{key}.json"),
                json.dumps({"stats": stats, "format": fmt, "sha256": sha256_hex(data)}).encode(),
                durable=False,
            )
            img = self.cache_dir / self._rel(f"{key}.{fmt}")
            _atomic_write(img, data, durable=False)
        except OSError as e:
            log.warning("result cache not written: %s", e.strerror or e)
            return
        with self._prune_lock:
            self._lru_bytes += len(data) - self._lru.pop(img, 0)
            self._lru[img] = len(data)
        self.prune()

    def writable(self) -> str | None:
        """None when results can be written now, else why not (a probe file per folder)."""
        for root in (self.results_dir, self.cache_dir):
            try:
                fd, tmp = tempfile.mkstemp(dir=root, prefix=".tmp-probe-")
                try:
                    os.write(fd, b"x")
                    os.fsync(fd)
                finally:
                    os.close(fd)
                    os.unlink(tmp)
            except OSError as e:
                return f"{root.name}/ is not writable: {e.strerror or e}"
        return None

    def prune(self) -> None:
        """Drop the least recently used cache entries until the cache holds at most
        ``cache_max_bytes`` and ``cache_max_entries``."""
        with self._prune_lock:
            while self._lru and (
                self._lru_bytes > self.cache_max_bytes or len(self._lru) > self.cache_max_entries
            ):
                p, size = self._lru.popitem(last=False)
                self._lru_bytes -= size
                for victim in (p, p.with_suffix(".json")):
                    try:
                        victim.unlink()
                    except OSError:
                        pass

    def cache_usage(self) -> tuple[int, int]:
        """(entries, bytes) the result cache holds."""
        with self._prune_lock:
            return len(self._lru), self._lru_bytes


def _meta(path: Path) -> dict:
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _drop(path: Path) -> None:
    """Remove a corrupt result (so the next render writes it again)."""
    try:
        path.unlink()
    except OSError:
        pass


def _npy_bytes(image: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(image, dtype=np.float32), allow_pickle=False)
    return buf.getvalue()
