"""Webhooks: a job's delivery attempts (``GET /v1/jobs/{id}/deliveries``) and the
caller's signing secret (``GET /v1/webhooks/secret``); delivery itself is
:mod:`tessera.jobs.webhooks`."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from starlette.concurrency import run_in_threadpool

from ...jobs.store.records import iso
from ...jobs.webhooks import EVENT_ID_HEADER, SIGNATURE_HEADER
from ..deps import Owner, Store, owner
from ..errors import NotFound

router = APIRouter(prefix="/v1", tags=["webhooks"], dependencies=[Depends(owner)])


@router.get("/jobs/{job_id}/deliveries", summary="The job's webhook events and their attempts")
async def deliveries(job_id: str, store: Store, who: Owner) -> dict:
    """Every event of the job's ``notify`` (oldest first): its id, type, status (pending,
    delivered, gave_up), attempts so far and each attempt's answer or error."""
    if await run_in_threadpool(store.get, job_id, who) is None:
        raise NotFound(f"no job {job_id!r}")
    rows = await run_in_threadpool(store.deliveries, job_id)
    return {
        "deliveries": [
            {
                "event_id": ev.id,
                "type": f"job.{ev.kind}",
                "url": ev.url,
                "status": ev.status,
                "attempts": ev.attempts,
                "created_at": iso(ev.created_at),
                "next_attempt_at": iso(ev.next_at) if ev.status == "pending" else None,
                "delivered_at": iso(ev.delivered_at),
                "last_error": ev.last_error,
                "attempt_log": attempts,
            }
            for ev, attempts in rows
        ]
    }


@router.get("/webhooks/secret", summary="The caller's webhook signing secret")
async def secret(request: Request, who: Owner) -> dict:
    """The secret that signs this caller's webhook events (one per bearer token)."""
    deliverer = request.app.state.webhooks
    return {
        "secret": deliverer.secret(who),
        "signature_header": SIGNATURE_HEADER,
        "event_id_header": EVENT_ID_HEADER,
        "scheme": "t=<unix seconds>,v1=<hex HMAC-SHA256(secret, '<t>.' + raw body)>",
    }
