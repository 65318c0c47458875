"""``GET /v1/limits``: what this server accepts, each limit with its setting and variable,
so a client can size its requests (and a person learns what to raise) before sending."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from pydantic import BaseModel

from ...settings import Settings
from ..deps import SettingsDep, owner
from ..errors import setting_env

router = APIRouter(prefix="/v1", tags=["limits"], dependencies=[Depends(owner)])

SECTIONS = ("limits", "http", "jobs", "quotas")
"""The settings groups whose values bound a request (``cache``, ``auth`` and the paths
are not limits)."""


class Limit(BaseModel):
    """One limit: its value now, the setting and environment variable that set it."""

    value: Any
    setting: str
    env: str
    description: str


class Limits(BaseModel):
    """Every limit of this server, keyed by setting name (``limits.max_objects``...)."""

    limits: dict[str, Limit]


def limits_of(settings: Settings) -> dict[str, dict[str, Any]]:
    """The limits of ``settings`` as ``GET /v1/limits`` reports them."""
    out: dict[str, dict[str, Any]] = {}
    for section in SECTIONS:
        group = getattr(settings, section)
        for name, field in type(group).model_fields.items():
            key = f"{section}.{name}"
            out[key] = {
                "value": getattr(group, name),
                "setting": key,
                "env": setting_env(key),
                "description": field.description or "",
            }
    return out


@router.get("/limits", response_model=Limits, summary="What this server accepts")
async def limits(settings: SettingsDep) -> dict:
    """Every request limit (scene counts and sizes, body and header sizes, timeouts, the
    job queue) with the setting and the environment variable that raise it."""
    return {"limits": limits_of(settings)}
