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
    503 while the engine is still opening."""
    engine = state.engine()
    return {"devices": await run_in_threadpool(engine.devices)}
