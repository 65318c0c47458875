"""Retries with exponential back-off that honour the server's ``Retry-After``.

What is retried, and why it is safe:

* 429 (queue full) and 503 (unavailable): the server refused the request before doing
  any work, so repeating it cannot duplicate a job or a render;
* connection errors (nothing reached the server), a few times only: a server that is
  down stays down, and the caller should hear about it within seconds.

A read time-out is *not* retried for ``POST``: the server may have accepted the request.
(``submit`` still sends a ``client_token``, so a retry by hand is idempotent.)
"""

from __future__ import annotations

import email.utils
import math
import random
import time
from dataclasses import dataclass

# Statuses that mean "refused before any work; try again later".
RETRY_STATUSES: frozenset[int] = frozenset({429, 503})


@dataclass(frozen=True)
class Retry:
    """How the client retries a refused request.

    The delay before retry ``n`` (0-based) is the server's ``Retry-After`` when it sent one
    (capped by ``max_retry_after``; a longer one is not waited for), else
    ``backoff * 2**n`` with +-``jitter`` (a fraction), capped by ``max_backoff``.
    """

    total: int = 5  # retries after the first try; 0 turns retrying off
    connect: int = 2  # of which at most this many for a failed connection (server down?)
    backoff: float = 0.5  # seconds before the first retry without Retry-After
    max_backoff: float = 30.0
    jitter: float = 0.25  # 0.25: each computed delay is scaled by a factor in [0.75, 1.25]
    max_retry_after: float = 120.0  # longer Retry-After: give up and raise
    statuses: frozenset[int] = RETRY_STATUSES

    def __post_init__(self) -> None:
        if (
            self.total < 0
            or self.connect < 0
            or self.backoff < 0
            or self.max_backoff < 0
            or not 0 <= self.jitter <= 1
        ):
            raise ValueError("Retry: total, backoff and max_backoff must be >= 0, jitter in [0, 1]")

    def delay(
        self, attempt: int, retry_after: str | None = None, *, connect: bool = False
    ) -> float | None:
        """Seconds to wait before retry ``attempt`` (0-based); ``None``: do not retry.

        ``connect``: the try failed to connect (limited by :attr:`connect` as well).
        """
        if attempt >= self.total or (connect and attempt >= self.connect):
            return None
        server = parse_retry_after(retry_after)
        if server is not None:
            return server if server <= self.max_retry_after else None
        base = min(self.max_backoff, self.backoff * (2.0**attempt))
        if self.jitter:
            base *= 1.0 + random.uniform(-self.jitter, self.jitter)
        return max(0.0, base)


def parse_retry_after(value: str | None) -> float | None:
    """``Retry-After`` as seconds from now: delta-seconds or an HTTP date; None when absent/bad."""
    if value is None:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        seconds = when.timestamp() - time.time()
    if not math.isfinite(seconds):
        return None
    return max(0.0, seconds)
