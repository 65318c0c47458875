"""Partial images of running jobs (``GET /v1/jobs/{id}/image?partial=1``), from a cache.

A running job's image is copied and encoded at most once per *step* and format, however
many clients poll: the first request after a step ends takes the snapshot and encodes it
while the others wait for that encoding (one flight per job and format), and every
request within the step is served the same bytes with the same progress headers. A step
lasts :data:`MIN_STEP_S`, or twice the last encoding's time when that is longer (a
4096^2 image takes seconds to encode: pollers then share it instead of queueing for
their own), and ends early when a progressive job finishes a pass. The cache keeps at
most :data:`MAX_ENTRIES` images and :data:`MAX_BYTES` bytes (least recently used go,
and every image whose step is over, so a finished job's snapshot does not linger).
"""

from __future__ import annotations

import asyncio
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

MIN_STEP_S = 1.0
MAX_ENTRIES = 16
MAX_BYTES = 64 * 1024 * 1024


@dataclass
class Partial:
    """One encoded snapshot and the progress it shows."""

    data: bytes
    done: int
    total: int
    passes: int
    made: float  # time.monotonic() when encoded
    step_s: float  # how long it is served


class PartialCache:
    """Encoded partial images by (job id, format, encoding), shared by concurrent polls."""

    def __init__(self, max_entries: int = MAX_ENTRIES, max_bytes: int = MAX_BYTES):
        self.max_entries = max_entries
        self.max_bytes = max_bytes
        self._entries: OrderedDict[tuple, Partial] = OrderedDict()
        self._flights: dict[tuple, asyncio.Future] = {}
        self.encodes = 0  # snapshots encoded (tests and logs)

    def _fresh(self, key: tuple, passes: int) -> Partial | None:
        p = self._entries.get(key)
        if p is None or p.passes != passes or time.monotonic() - p.made >= p.step_s:
            return None
        self._entries.move_to_end(key)
        return p

    async def get(
        self,
        key: tuple,
        passes: int,
        make: Callable[[], Awaitable[tuple[bytes, int, int] | None]],
    ) -> Partial | None:
        """The snapshot for ``key`` of this step: cached, or being made by another
        request, or made now by ``make()`` ((bytes, done, total), None when the job has
        no image any more)."""
        while True:
            hit = self._fresh(key, passes)
            if hit is not None:
                return hit
            flight = self._flights.get(key)
            if flight is None:
                break
            await asyncio.shield(flight)  # someone else encodes this step: share it
        loop = asyncio.get_running_loop()
        flight = self._flights[key] = loop.create_future()
        try:
            t0 = time.monotonic()
            made = await make()
            if made is None:
                self._entries.pop(key, None)
                return None
            data, done, total = made
            took = time.monotonic() - t0
            self.encodes += 1
            p = Partial(data, done, total, passes, time.monotonic(), max(MIN_STEP_S, 2 * took))
            self._store(key, p)
            return p
        finally:
            del self._flights[key]
            flight.set_result(None)

    def _store(self, key: tuple, p: Partial) -> None:
        """Keep ``p``; drop entries whose step is over (never served again: a finished
        job's last snapshot does not linger), then the least recently used past the
        bounds. The newest stays even when it alone is past ``max_bytes`` (it is what
        the pollers of this step share)."""
        now = time.monotonic()
        for k in [k for k, e in self._entries.items() if now - e.made >= e.step_s]:
            del self._entries[k]
        self._entries[key] = p
        self._entries.move_to_end(key)
        size = sum(len(e.data) for e in self._entries.values())
        while len(self._entries) > 1 and (
            len(self._entries) > self.max_entries or size > self.max_bytes
        ):
            _, old = self._entries.popitem(last=False)
            size -= len(old.data)

    def nbytes(self) -> int:
        """Bytes of the encoded images held."""
        return sum(len(e.data) for e in self._entries.values())
