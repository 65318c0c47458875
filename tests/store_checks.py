"""Checks of the job store's contract that more than one test group runs against its own
store (tests/jobs/test_store_contract.py on every backend, tests/api/test_offline.py on
the SQLite JobStore); importable as ``store_checks`` (tests/ is on the path: its
conftest's folder)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from tessera.jobs.store import ClientTokenConflict


def check_owner_and_client_token(store: Any, new: Callable[[int], Any]) -> tuple[Any, Any]:
    """A client token names one job per owner: the same token and request again returns
    that job (not created), the token with another request is a ClientTokenConflict, and
    another owner's same token makes a new job. ``new(k)`` makes the NewJob numbered k.
    Returns alice's and bob's records."""
    (a,), created = store.submit(
        [new(1)], max_queued=10, owner="alice", client_token="t", request_hash="r1"
    )
    assert created
    (again,), created = store.submit(
        [new(1)], max_queued=10, owner="alice", client_token="t", request_hash="r1"
    )
    assert not created and again.id == a.id
    with pytest.raises(ClientTokenConflict):
        store.submit([new(2)], max_queued=10, owner="alice", client_token="t", request_hash="r2")
    (b,), created = store.submit(
        [new(1)], max_queued=10, owner="bob", client_token="t", request_hash="r1"
    )
    assert created and b.id != a.id  # tokens are per owner
    return a, b
