"""FastAPI dependencies: the app state, its parts, and the caller's identity.

Every dependency is ``async def``: they never block, and FastAPI would otherwise run
each plain ``def`` one in the thread pool (a thread hop apiece, on every request).

Authentication: when ``auth.api_keys`` is non-empty every route that depends
on :func:`owner` needs ``Authorization: Bearer <key>``; the caller is then
identified by the sha256 of the key (stored with each job, never the key), and
a caller sees only its own jobs. Without keys the owner is ``None`` and every
job is visible.
"""

from __future__ import annotations

import hashlib
import hmac
from typing import Annotated

from fastapi import Depends, Request

from ..jobs import JobRunner, JobStore, ResultStore
from ..settings import Settings
from .errors import Unauthorized
from .metrics import Metrics
from .state import AppState


async def get_state(request: Request) -> AppState:
    """The app's :class:`AppState`."""
    return request.app.state.tessera


State = Annotated[AppState, Depends(get_state)]


async def get_settings(state: State) -> Settings:
    """The app's settings."""
    return state.settings


async def get_store(state: State) -> JobStore:
    """The job store (open while the app runs)."""
    assert state.store is not None
    return state.store


async def get_results(state: State) -> ResultStore:
    """Result files and the result cache."""
    assert state.results is not None
    return state.results


async def get_runner(state: State) -> JobRunner:
    """The job runner."""
    assert state.runner is not None
    return state.runner


async def get_metrics(state: State) -> Metrics:
    """The app's metrics."""
    return state.metrics


def token_hash(token: str) -> str:
    """What the store keeps of a bearer token."""
    return hashlib.sha256(token.encode()).hexdigest()


async def owner(request: Request, state: State) -> str | None:
    """The caller's owner id (token hash), or None without auth; 401 for a missing/wrong token."""
    keys = state.settings.auth.api_keys
    if not keys:
        return None
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        raise Unauthorized()
    ok = False
    for key in keys:  # compare with every key: no early exit, no timing hint
        ok |= hmac.compare_digest(token.encode(), key.encode())
    if not ok:
        raise Unauthorized("unknown bearer token")
    return token_hash(token)


SettingsDep = Annotated[Settings, Depends(get_settings)]
Store = Annotated[JobStore, Depends(get_store)]
Results = Annotated[ResultStore, Depends(get_results)]
Runner = Annotated[JobRunner, Depends(get_runner)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
Owner = Annotated[str | None, Depends(owner)]
