"""Partial images of running jobs (api/partials.py, issue 27): one encoding per step and
format shared by concurrent pollers, a new pass ends the step, and the cache is bounded
(entries, bytes, nothing kept past its step)."""

from __future__ import annotations

import asyncio

from tessera.api import partials
from tessera.api.partials import PartialCache


def test_concurrent_polls_share_one_encoding() -> None:
    cache = PartialCache()
    calls = []

    async def make():
        calls.append(1)
        await asyncio.sleep(0.05)  # an encoding in flight while the others arrive
        return b"x" * 10, len(calls), 9

    async def main():
        got = await asyncio.gather(*(cache.get(("job", "png", "srgb"), 0, make) for _ in range(8)))
        again = await cache.get(("job", "png", "srgb"), 0, make)  # same step: cached
        other_pass = await cache.get(("job", "png", "srgb"), 1, make)  # a new pass
        return got, again, other_pass

    got, again, other_pass = asyncio.run(main())
    assert len(calls) == 2
    assert {p.done for p in got} == {1} and again.done == 1 and other_pass.done == 2


def test_the_cache_is_bounded_and_keeps_nothing_past_its_step(monkeypatch) -> None:
    cache = PartialCache(max_entries=3, max_bytes=250)

    def maker(n: int):
        async def make():
            return b"x" * n, 1, 1

        return make

    async def fill():
        for k in range(5):
            await cache.get((f"job{k}", "png", "srgb"), 0, maker(100))

    asyncio.run(fill())
    assert cache.nbytes() <= 250 and len(cache._entries) <= 3
    # one image larger than the byte bound alone is kept (its pollers share it)
    asyncio.run(cache.get(("big", "exr", "linear"), 0, maker(1000)))
    assert list(cache._entries) == [("big", "exr", "linear")]
    # once its step is over, the next store drops it
    monkeypatch.setattr(partials, "MIN_STEP_S", 0.0)
    for e in cache._entries.values():
        e.step_s = 0.0
    asyncio.run(cache.get(("small", "png", "srgb"), 0, maker(10)))
    assert ("big", "exr", "linear") not in cache._entries
