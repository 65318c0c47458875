"""Per-tenant quotas, counted in the job store so that every server sharing it agrees
(issue 23).

A tenant is an owner id (the sha256 of its bearer token; ``None`` without auth, when
the whole server is one tenant). Three quotas, each unlimited when ``None``:

* ``max_running``: the tenant's jobs rendering at once, over every server. Enforced when
  a server claims a job (:meth:`JobStore.claim_next` passes over the queued jobs of a
  tenant at its limit, so other tenants' jobs run meanwhile); a submit is never refused
  for it: the jobs wait in the queue.
* ``max_queued``: the tenant's jobs queued or waiting. A submit that would take it past
  the limit is refused (:class:`QuotaExceeded`), the whole batch, before anything is
  written.
* ``pixels_per_day``: width x height of every job accepted (cache hits included: a
  quota counts what is asked for, not what happens to be stored) and of every
  synchronous render accepted, per UTC day, in the table ``tenant_usage`` (one row per
  tenant and day). The check and the addition are one transaction (the row locked), so
  two servers cannot both spend the last pixels.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from ...errors import TesseraError

# Schema version 5 on both backends (BIGINT: a day's pixels pass 2**31 quickly).
USAGE_STEPS = (
    "CREATE TABLE IF NOT EXISTS tenant_usage ("
    "owner TEXT NOT NULL, day TEXT NOT NULL, pixels BIGINT NOT NULL DEFAULT 0, "
    "PRIMARY KEY (owner, day))",
)

QUOTA_NAMES = ("max_running", "max_queued", "pixels_per_day")


@dataclass(frozen=True)
class TenantQuotas:
    """The limits every tenant has (``None``: unlimited)."""

    max_running: int | None = None
    max_queued: int | None = None
    pixels_per_day: int | None = None


UNLIMITED = TenantQuotas()


class QuotaExceeded(TesseraError):
    """A submit or render would take its tenant past ``quota`` (429 with Retry-After)."""

    def __init__(self, quota: str, limit: int, used: int, requested: int, retry_after_s: int):
        self.quota = quota
        self.limit = limit
        self.used = used
        self.requested = requested
        self.retry_after_s = max(1, int(retry_after_s))
        what = {
            "max_queued": "jobs queued or waiting",
            "pixels_per_day": "pixels accepted today (UTC)",
        }.get(quota, quota)
        super().__init__(
            f"quota {quota} exceeded: this tenant has {used} {what} of its limit of {limit}, "
            f"and this request asks for {requested} more"
        )


def owner_key(owner: str | None) -> str:
    """The tenant's key in ``tenant_usage`` (no auth: the empty string)."""
    return owner or ""


def utc_day(now: float | None = None) -> str:
    """The UTC day of ``now`` (unix seconds), ``YYYY-MM-DD``."""
    return datetime.fromtimestamp(time.time() if now is None else now, UTC).strftime("%Y-%m-%d")


def day_end(now: float | None = None) -> float:
    """Unix seconds of the next UTC midnight after ``now``."""
    t = datetime.fromtimestamp(time.time() if now is None else now, UTC)
    midnight = datetime(t.year, t.month, t.day, tzinfo=UTC) + timedelta(days=1)
    return midnight.timestamp()


def seconds_to_day_end(now: float | None = None) -> int:
    """Whole seconds (rounded up, at least 1) until the UTC day of ``now`` ends: the
    Retry-After of a ``pixels_per_day`` refusal."""
    now = time.time() if now is None else now
    return max(1, math.ceil(day_end(now) - now))


def charge(
    ex: Any,
    owner: str | None,
    pixels: int,
    limit: int | None,
    *,
    now: float | None = None,
) -> int:
    """Inside a transaction: add ``pixels`` to the tenant's count of today, or raise
    :class:`QuotaExceeded` when that would pass ``limit``; the count after. One
    statement: the row is made or added to (and so locked until the commit: two servers
    charge one after the other); raising rolls the addition back with the transaction."""
    now = time.time() if now is None else now
    key, day = owner_key(owner), utc_day(now)
    (after,) = ex.execute(
        "INSERT INTO tenant_usage (owner, day, pixels) VALUES (?, ?, ?) "
        "ON CONFLICT (owner, day) DO UPDATE SET pixels = tenant_usage.pixels + excluded.pixels "
        "RETURNING pixels",
        (key, day, int(pixels)),
    ).fetchone()
    used = int(after) - int(pixels)
    if limit is not None and used + pixels > limit:
        raise QuotaExceeded("pixels_per_day", limit, used, pixels, seconds_to_day_end(now))
    return used + pixels


def check_queued(queued: int, adding: int, limit: int | None, retry_s: int) -> None:
    """Inside a submit: :class:`QuotaExceeded` when ``adding`` more queued (or waiting)
    jobs would take the tenant (with ``queued`` now) past ``limit``."""
    if limit is None or adding <= 0:
        return
    if int(queued) + adding > limit:
        raise QuotaExceeded("max_queued", limit, int(queued), adding, retry_s)


def running_clause(limit: int | None, alias: str) -> str:
    """SQL for the claim's inner SELECT (over ``jobs`` as ``alias``): the row's tenant has
    fewer than ``limit`` jobs running ("" when unlimited)."""
    if limit is None:
        return ""
    return (
        f" AND (SELECT COUNT(*) FROM jobs r WHERE r.status = 'running' AND "
        f"COALESCE(r.owner, '') = COALESCE({alias}.owner, '')) < {int(limit)}"
    )
