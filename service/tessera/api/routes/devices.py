"""``GET /v1/devices``: the OpenCL devices the engine uses and their counters."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from starlette.concurrency import run_in_threadpool

from ..deps import State, owner
from ..schemas import Devices

router = APIRouter(prefix="/v1", tags=["devices"], dependencies=[Depends(owner)])


@router.get("/devices", response_model=Devices, summary="Devices in use and their counters")
async def devices(state: State) -> dict:
    """Each device: id, name, type, platform, health (and why not), tiles, busy seconds, rays.
    While the engine opens this waits for it (up to ``limits.sync_timeout_s``); 503 when it
    could not open."""
    engine = await state.wait_engine(state.settings.limits.sync_timeout_s)
    return {"devices": await run_in_threadpool(engine.devices)}
