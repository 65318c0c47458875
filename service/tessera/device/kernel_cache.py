"""Upkeep of the kernel cache folder (``device/program.py``'s ``cache_dir()``): PoCL's
kernel cache (``pocl/``) and Tessera's program binaries (``programs/``).

Neither grows without bound any more, and neither keeps litter:

* temporary files: PoCL leaves an empty ``tempfile_XXXXXX`` in its cache root for each
  build it makes (hundreds after a test run), and a ``.tmp`` of ours survives a process
  killed mid-write; both are removed once older than :data:`TEMP_GRACE_S` (a build
  running now may still be writing its own);
* size: past ``kernel_cache_max_bytes`` (``TESSERA_KERNEL_CACHE_MAX_BYTES``) the entries
  used longest ago go first until the folder is within it. An entry is one program binary
  or one PoCL program folder; its last use is its file's (or the folder's newest file's)
  modification time, which a disk hit refreshes (:func:`touch`).

:func:`maybe_prune` runs this at most once per process and once per
:data:`PRUNE_EVERY_S` across processes (a stamp file), so a warm ``tessera render``
pays one ``stat`` for it.
"""

from __future__ import annotations

import logging
import os
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("tessera.device")

TEMP_GRACE_S = 600.0
"""A temporary file younger than this may belong to a build running now: kept."""

PRUNE_EVERY_S = 3600.0
"""Least time between two prunes of one cache folder (the stamp's age)."""

STAMP = ".pruned"

_done: set[Path] = set()
_lock = threading.Lock()


@dataclass(frozen=True)
class Entry:
    """One removable unit of the cache: a program binary or a PoCL program folder."""

    path: Path
    size: int
    used: float  # last use (modification time)


def touch(path: Path) -> None:
    """Mark ``path`` used now (a disk hit), for least-recently-used eviction."""
    try:
        os.utime(path)
    except OSError:
        pass


def _is_temp(p: Path) -> bool:
    return p.name.startswith("tempfile_") or p.name.endswith(".tmp")


def _tree(path: Path) -> tuple[int, float]:
    """Bytes and newest modification time of the files under ``path``."""
    size, newest = 0, 0.0
    for root, _, names in os.walk(path):
        for n in names:
            try:
                st = os.stat(os.path.join(root, n))
            except OSError:
                continue
            size += st.st_size
            newest = max(newest, st.st_mtime)
    return size, newest


def entries(root: Path) -> list[Entry]:
    """Every program binary and PoCL program folder under the cache ``root``."""
    out: list[Entry] = []
    programs = root / "programs"
    if programs.is_dir():
        for p in programs.iterdir():
            if p.suffix == ".bin":
                try:
                    st = p.stat()
                except OSError:
                    continue
                out.append(Entry(p, st.st_size, st.st_mtime))
    pocl = root / "pocl"
    if pocl.is_dir():
        for bucket in pocl.iterdir():  # pocl/XX/<program hash>/...
            if not bucket.is_dir():
                continue
            for prog in bucket.iterdir():
                if prog.is_dir():
                    size, used = _tree(prog)
                    out.append(Entry(prog, size, used))
    return out


def remove_temp_files(root: Path, now: float | None = None) -> int:
    """Delete leftover temporary files (PoCL's ``tempfile_*``, our ``*.tmp``) older than
    :data:`TEMP_GRACE_S`; how many went."""
    now = time.time() if now is None else now
    n = 0
    for folder in (root / "pocl", root / "programs"):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if not (_is_temp(p) and p.is_file()):
                continue
            try:
                if now - p.stat().st_mtime >= TEMP_GRACE_S:
                    p.unlink()
                    n += 1
            except OSError:
                pass
    return n


def prune(root: Path, max_bytes: int, now: float | None = None) -> tuple[int, int]:
    """Remove temporary files, then least recently used entries until the cache is at
    most ``max_bytes``; (temporary files removed, entries removed)."""
    temps = remove_temp_files(root, now)
    found = sorted(entries(root), key=lambda e: e.used)
    total = sum(e.size for e in found)
    evicted = 0
    for e in found:
        if total <= max_bytes:
            break
        try:
            if e.path.is_dir():
                shutil.rmtree(e.path)
            else:
                e.path.unlink()
        except OSError:
            continue
        total -= e.size
        evicted += 1
    for bucket in (root / "pocl").glob("*/"):  # PoCL's two-letter folders left empty
        try:
            bucket.rmdir()
        except OSError:
            pass
    return temps, evicted


def maybe_prune(root: Path, max_bytes: int) -> None:
    """:func:`prune` once per process and at most every :data:`PRUNE_EVERY_S` per folder;
    never raises (the cache is an optimisation)."""
    with _lock:
        if root in _done:
            return
        _done.add(root)
    stamp = root / STAMP
    try:
        if time.time() - stamp.stat().st_mtime < PRUNE_EVERY_S:
            return
    except OSError:
        pass  # never pruned
    try:
        root.mkdir(parents=True, exist_ok=True)
        stamp.touch()
        temps, evicted = prune(root, max_bytes)
    except OSError as e:
        log.info("kernel cache upkeep skipped: %s", e)
        return
    if temps or evicted:
        log.info(
            "kernel cache %s: %d temporary file(s) and %d least recently used entr%s removed",
            root,
            temps,
            evicted,
            "y" if evicted == 1 else "ies",
        )
