"""The kernel cache folder stays bounded and clean (device/kernel_cache.py): leftover
temporary files go, and past the size setting the entries used longest ago go first."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from tessera.device import kernel_cache as kc

NOW = time.time() - 60  # the fixture's "now": a minute ago, so a touch is newer


def _file(path: Path, size: int, mtime: float) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x" * size)
    os.utime(path, (mtime, mtime))
    return path


def _pocl_program(root: Path, bucket: str, name: str, size: int, mtime: float) -> Path:
    prog = root / "pocl" / bucket / name
    _file(prog / "program.bc", size - 10, mtime - 100)
    _file(prog / "last_accessed", 10, mtime)  # the newest file says when it was used
    return prog


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    root = tmp_path / "cache"
    _file(root / "programs" / "old.bin", 1000, NOW - 5000)
    _file(root / "programs" / "mid.bin", 1000, NOW - 3000)
    _file(root / "programs" / "new.bin", 1000, NOW - 10)
    _pocl_program(root, "AB", "OLDEST", 1000, NOW - 9000)
    _pocl_program(root, "CD", "RECENT", 1000, NOW - 20)
    _file(root / "pocl" / "tempfile_aaaaaa", 0, NOW - 7200)  # PoCL's litter
    _file(root / "pocl" / "tempfile_bbbbbb", 0, NOW - 5)  # a build running now
    _file(root / "programs" / "k.1234.tmp", 500, NOW - 7200)  # a killed write
    return root


def test_temporary_files_go_once_old(cache: Path) -> None:
    assert kc.remove_temp_files(cache, now=NOW) == 2
    assert not (cache / "pocl" / "tempfile_aaaaaa").exists()
    assert not (cache / "programs" / "k.1234.tmp").exists()
    assert (cache / "pocl" / "tempfile_bbbbbb").exists()  # may be a live build's


def test_least_recently_used_entries_go_first(cache: Path) -> None:
    # 5 entries of 1000 bytes; a 3000-byte bound keeps the three used last
    temps, evicted = kc.prune(cache, 3000, now=NOW)
    assert (temps, evicted) == (2, 2)
    assert not (cache / "pocl" / "AB").exists()  # its only program went: the folder too
    assert not (cache / "programs" / "old.bin").exists()
    for kept in ("programs/mid.bin", "programs/new.bin", "pocl/CD/RECENT/program.bc"):
        assert (cache / kept).exists(), kept
    assert sum(e.size for e in kc.entries(cache)) <= 3000


def test_within_the_bound_nothing_is_evicted(cache: Path) -> None:
    assert kc.prune(cache, 10**9, now=NOW) == (2, 0)
    assert len(kc.entries(cache)) == 5


def test_a_disk_hit_makes_an_entry_recent(cache: Path) -> None:
    kc.touch(cache / "programs" / "old.bin")  # now: newer than every other entry
    kc.prune(cache, 1000, now=time.time())
    assert [e.path.name for e in kc.entries(cache)] == ["old.bin"]


def test_maybe_prune_runs_once_then_waits_for_its_stamp(cache: Path) -> None:
    kc.maybe_prune(cache, 0)
    assert kc.entries(cache) == [] and (cache / kc.STAMP).exists()
    _file(cache / "programs" / "again.bin", 100, NOW)
    kc._done.discard(cache)  # another process: the fresh stamp still says "done lately"
    kc.maybe_prune(cache, 0)
    assert (cache / "programs" / "again.bin").exists()


def test_a_real_program_cache_cleans_its_folder(tmp_path: Path, monkeypatch) -> None:
    pytest.importorskip("pyopencl")
    from tessera.device.program import ProgramCache
    from tessera.device.select import list_devices

    devices = list_devices()
    if not devices:
        pytest.skip("no OpenCL device")
    root = tmp_path / "kc"
    litter = _file(root / "pocl" / "tempfile_zzzzzz", 0, time.time() - 3600)
    stale = _file(root / "programs" / "stale.bin", 4096, time.time() - 86400)
    monkeypatch.setenv("TESSERA_CACHE_DIR", str(root))
    monkeypatch.setenv("TESSERA_KERNEL_CACHE_MAX_BYTES", "1024")
    import pyopencl as cl

    _, dev = devices[0]
    ProgramCache(cl.Context([dev]), dev)
    assert not litter.exists() and not stale.exists()
