"""``GET /v1/usage``: the calling tenant's use of each quota and its limit (issue 23),
counted in the job store, so every server sharing it answers the same."""

from __future__ import annotations

from datetime import UTC, datetime

from fastapi import APIRouter, Depends
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from ..deps import Owner, State, Store, owner

router = APIRouter(prefix="/v1", tags=["usage"], dependencies=[Depends(owner)])


class QuotaUse(BaseModel):
    """One quota: what the tenant uses now and its limit (null: unlimited)."""

    used: int
    limit: int | None
    setting: str = Field(description="the setting of the limit (quotas.*)")


class PixelsUse(QuotaUse):
    day: str = Field(description="the UTC day counted, YYYY-MM-DD")
    resets_at: str = Field(description="when the count starts again (the next UTC midnight)")


class Usage(BaseModel):
    """``GET /v1/usage``."""

    running: QuotaUse = Field(description="jobs rendering now, on every server")
    queued: QuotaUse = Field(description="jobs queued or waiting for other jobs")
    pixels_per_day: PixelsUse = Field(
        description="width x height of the jobs and synchronous renders accepted this UTC day"
    )


@router.get("/usage", response_model=Usage, summary="This tenant's use of its quotas")
async def usage(state: State, store: Store, who: Owner) -> dict:
    """Running and queued jobs and today's pixels of the caller (its API key; the whole
    server without keys), each with its limit (``quotas.*``; null: unlimited)."""
    u = await run_in_threadpool(store.usage, who)
    q = store.quotas
    resets = datetime.fromtimestamp(u["day_ends_at"], UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    return {
        "running": {"used": u["running"], "limit": q.max_running, "setting": "quotas.max_running"},
        "queued": {"used": u["queued"], "limit": q.max_queued, "setting": "quotas.max_queued"},
        "pixels_per_day": {
            "used": u["pixels_today"],
            "limit": q.pixels_per_day,
            "setting": "quotas.pixels_per_day",
            "day": u["day"],
            "resets_at": resets,
        },
    }
