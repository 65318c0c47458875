"""The synchronous-render result cache (jobs/results.py, issue 27): bounded in bytes and in
entries, the least recently used entry goes first (a hit keeps an entry young), and the
bound holds across a restart (the index is rebuilt from the folder by mtime)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from tessera.jobs.results import ResultStore


def _store(tmp: Path, **kw) -> ResultStore:
    kw.setdefault("cache_max_bytes", 10**9)
    return ResultStore(tmp / "results", tmp / "cache", **kw)


def _files(store: ResultStore) -> int:
    return sum(1 for p in store.cache_dir.glob("*/*") if p.suffix == ".png")


def test_entry_bound_evicts_the_least_recently_used(tmp_path: Path) -> None:
    store = _store(tmp_path, cache_max_entries=2)
    store.write_cache("a" * 64, "png", b"A" * 100, {})
    store.write_cache("b" * 64, "png", b"B" * 100, {})
    assert store.find("a" * 64, "png") is not None  # a is now younger than b
    store.write_cache("c" * 64, "png", b"C" * 100, {})
    assert store.find("b" * 64, "png") is None  # the least recently used went
    assert store.find("a" * 64, "png").data == b"A" * 100
    assert store.find("c" * 64, "png").data == b"C" * 100
    assert store.cache_usage() == (2, 200)
    assert _files(store) == 2


def test_byte_bound_evicts_until_it_fits(tmp_path: Path) -> None:
    store = _store(tmp_path, cache_max_bytes=250)
    for k in "abc":
        store.write_cache(k * 64, "png", k.encode() * 100, {})
    # 300 bytes > 250: the oldest (a) went
    assert store.find("a" * 64, "png") is None
    assert store.cache_usage() == (2, 200)
    # rewriting an entry counts its bytes once
    store.write_cache("c" * 64, "png", b"c" * 120, {})
    assert store.cache_usage() == (2, 220)


def test_the_bound_holds_after_a_restart_oldest_first(tmp_path: Path) -> None:
    store = _store(tmp_path)
    for k in "abcd":
        store.write_cache(k * 64, "png", k.encode() * 100, {})
    # give the entries distinct ages (a oldest), as a long-running cache has
    now = time.time()
    for i, p in enumerate(sorted(store.cache_dir.glob("*/*.png"), key=lambda p: p.read_bytes())):
        os.utime(p, (now - 100 + i, now - 100 + i))
    again = _store(tmp_path, cache_max_entries=2)
    assert again.cache_usage() == (2, 200)
    assert again.find("a" * 64, "png") is None and again.find("b" * 64, "png") is None
    assert again.find("d" * 64, "png") is not None
